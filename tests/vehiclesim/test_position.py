"""vehiclesim.position: the vehicle's own AUTO-mode / SET_POSITION_TARGET controller, flown."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from vehiclesim import dynamics as dyn
from vehiclesim.params import InnerLoopGains, VehicleParams
from vehiclesim.position import position_control, position_hold, tilt_for_accel

GAINS = InnerLoopGains()
SI = VehicleParams()
NAN = math.nan


def fly(state, pos_d, vel_d, yaw_d, seconds, params=SI, gains=GAINS, dt=0.005):
    traj = []
    for _ in range(round(seconds / dt)):
        f, tau = position_control(state, pos_d, vel_d, yaw_d, gains, params)
        state = dyn.step(state, f, tau, dt, params)
        traj.append(state)
    return np.array(traj)


@pytest.mark.parametrize(("model", "yaw"), [("zyx", 0.0), ("zyx", 2.0), ("paper", -0.8)])
def test_position_hold_flies_to_a_point_and_settles_within_5_cm(model, yaw):
    params = VehicleParams(model=model)
    s0 = dyn.initial_state([0.0, 0.0, -5.0], yaw_rad=yaw)
    target = np.array([10.0, -5.0, -5.0])
    traj = fly(s0, target, np.zeros(3), yaw, 20.0, params)
    err = np.linalg.norm(traj[:, 0, 0:3] - target, axis=1)
    settled = np.flatnonzero(err > 0.05)[-1] + 1
    assert settled * 0.005 < 14.0  # inside 5 cm after 14 s and stays there
    assert err[-1] < 1e-3
    assert np.max(np.abs(traj[:, 0, 6:8])) <= GAINS.tilt_max_rad
    assert np.max(np.abs(traj[:, 0, 2] + 5.0)) < 0.05  # altitude held during the move
    speed = np.linalg.norm(traj[:, 0, 3:5], axis=1)
    assert np.max(speed) < math.sqrt(2) * GAINS.m_xy_pos / GAINS.k_xy_vel * 1.05


@pytest.mark.parametrize("model", ["zyx", "paper"])
def test_tilt_mapping_produces_the_requested_acceleration(model):
    params = VehicleParams(model=model)
    rng = np.random.default_rng(2)
    acc = rng.uniform(-2.0, 2.0, (50, 2))
    yaw = rng.uniform(-math.pi, math.pi, 50)
    roll, pitch = tilt_for_accel(acc, yaw, GAINS, params)
    s = dyn.initial_state(np.zeros((50, 3)), yaw_rad=yaw)
    s[:, 6], s[:, 7] = roll, pitch
    f = params.g_mps2 / (np.cos(roll) * np.cos(pitch))  # vertical balanced
    a = dyn.accel_ned(s, f, params)
    np.testing.assert_allclose(a[:, 0:2], acc, atol=1e-12)
    np.testing.assert_allclose(a[:, 2], 0.0, atol=1e-12)


def test_tilt_targets_are_clipped_to_tilt_max():
    roll, pitch = tilt_for_accel([[50.0, -50.0]], [0.3], GAINS, SI)
    assert abs(roll[0]) == pytest.approx(GAINS.tilt_max_rad)
    assert abs(pitch[0]) == pytest.approx(GAINS.tilt_max_rad)
    s = dyn.initial_state([0.0, 0.0, -5.0])
    roll, pitch, f = position_hold(s, [1000.0, 1000.0, -5.0], np.zeros(3), 0.0, GAINS, SI)
    assert max(abs(roll[0]), abs(pitch[0])) <= GAINS.tilt_max_rad
    assert 0.0 <= f[0] <= SI.thrust_max_mps2


def test_velocity_only_target_holds_a_velocity_and_the_altitude():
    s0 = dyn.initial_state([0.0, 0.0, -5.0])
    vel_d = np.array([1.5, -0.5, 0.0])
    traj = fly(s0, [NAN, NAN, -5.0], vel_d, 0.0, 10.0)
    np.testing.assert_allclose(traj[-1, 0, 3:6], vel_d, atol=1e-4)
    assert abs(traj[-1, 0, 2] + 5.0) < 1e-3


def test_takeoff_then_land_on_the_ground():
    s0 = dyn.initial_state([2.0, 3.0, 0.0])
    up = fly(s0, [2.0, 3.0, -3.0], np.zeros(3), 0.0, 10.0)
    np.testing.assert_allclose(up[-1, 0, 0:3], [2.0, 3.0, -3.0], atol=1e-3)
    assert np.max(up[:, 0, 2]) <= 0.0
    down = fly(up[-1], [2.0, 3.0, NAN], [0.0, 0.0, 0.5], 0.0, 12.0)
    assert np.max(down[:, 0, 2]) <= 0.0  # never below the ground
    assert np.max(np.abs(down[:, 0, 5])) <= 0.5 + 1e-3  # descends at the commanded speed
    np.testing.assert_array_equal(down[-1, 0, 2:6], 0.0)  # resting on the ground
    np.testing.assert_allclose(down[-1, 0, 0:2], [2.0, 3.0], atol=1e-3)


def test_swarm_call_equals_per_vehicle_calls():
    rng = np.random.default_rng(9)
    s = dyn.initial_state(rng.uniform(-10, 0, (5, 3)), yaw_rad=rng.uniform(-3, 3, 5))
    s[:, 3:12] = rng.normal(0, 0.3, (5, 9))
    pos_d = rng.uniform(-10, 0, (5, 3))
    pos_d[1, 0] = NAN
    vel_d = rng.normal(0, 1, (5, 3))
    yaw_d = rng.uniform(-3, 3, 5)
    gains = replace(GAINS, tilt_max_rad=0.4)
    f, tau = position_control(s, pos_d, vel_d, yaw_d, gains, SI)
    for i in range(5):
        fi, taui = position_control(s[i : i + 1], pos_d[i], vel_d[i], yaw_d[i], gains, SI)
        np.testing.assert_allclose(f[i], fi[0], rtol=1e-15)
        np.testing.assert_allclose(tau[i], taui[0], rtol=1e-15)
