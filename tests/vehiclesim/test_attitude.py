"""vehiclesim.attitude and InnerLoopGains: the inner saturated loops on the real dynamics."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from coordinator.errors import GainError
from vehiclesim import dynamics as dyn
from vehiclesim.attitude import altitude_thrust, attitude_torque
from vehiclesim.params import InnerLoopGains, VehicleParams

GAINS = InnerLoopGains()
SI = VehicleParams()


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("k_rate", 10.0),  # 100 < 2 * 64
        ("m_rate", 40.0),  # not above m_angle
        ("k_yaw_rate", 5.0),
        ("m_yaw_rate", 5.0),
        ("k_z_vel", 1.9),
        ("m_z_vel", 4.0),
        ("k_xy_vel", 1.0),
        ("m_xy_vel", 1.5),
        ("k_angle", -1.0),
        ("m_z_pos", math.inf),
        ("tilt_max_rad", 1.6),
    ],
)
def test_validate_rejects_gains_that_break_condition_8_naming_the_field(field, value):
    GAINS.validate()
    with pytest.raises(GainError) as info:
        replace(GAINS, **{field: value}).validate()
    assert info.value.gain == field


def test_condition_8_boundary_is_accepted():
    replace(GAINS, k_rate=8.0, k_angle=32.0).validate()  # 64 == 2 * 32


def fly_attitude(state, roll_d, pitch_d, yaw_d, dt, seconds, gains=GAINS, params=SI):
    states, taus = [], []
    for _ in range(round(seconds / dt)):
        tau = attitude_torque(state, roll_d, pitch_d, yaw_d, gains)
        f = altitude_thrust(state, -10.0, gains, params.g_mps2)
        state = dyn.step(state, f, tau, dt, params)
        states.append(state)
        taus.append(tau)
    return np.array(states), np.array(taus)


def test_attitude_step_of_0p2_rad_is_tracked_without_overshoot():
    s0 = dyn.initial_state([[0, 0, -10.0], [0, 0, -10.0]])
    target = np.array([0.2, -0.2])
    dt = 0.002
    states, taus = fly_attitude(s0, target, -target, 0.0, dt, 1.5)
    roll, pitch = states[:, :, 6], states[:, :, 7]
    assert np.max(np.abs(roll[-1] - target)) < 1e-3
    assert np.max(np.abs(pitch[-1] + target)) < 1e-3
    # no overshoot: |angle| never beyond |target|
    assert np.max(np.abs(roll)) <= 0.2 + 1e-12
    assert np.max(np.abs(pitch)) <= 0.2 + 1e-12
    # unsaturated, so it is the linear double pole (s + 8)^2: 0.2 (1 - (1 + 8t) e^{-8t}), up to
    # the half-step delay of the held command (peak rate 0.59 rad/s * dt / 2 = 6e-4 rad)
    t = dt * np.arange(1, len(states) + 1)
    closed = 0.2 * (1 - (1 + 8 * t) * np.exp(-8 * t))
    assert np.max(np.abs(roll[:, 0] - closed)) < 0.59 * dt / 2 * 1.05
    assert np.max(np.abs(taus[:, :, 0:2])) <= GAINS.m_rate + GAINS.m_angle


def test_large_attitude_step_saturates_within_bounds_and_converges():
    s0 = dyn.initial_state([0, 0, -10.0])
    states, taus = fly_attitude(s0, 1.0, 0.0, 0.0, 0.002, 3.0, params=replace(SI, ground=False))
    roll = states[:, 0, 6]
    assert np.max(np.abs(taus[:, 0, 0])) == pytest.approx(GAINS.m_angle)  # s3 saturated at start
    assert np.max(np.abs(taus[:, 0, 0:2])) <= GAINS.m_rate + GAINS.m_angle
    assert abs(roll[-1] - 1.0) < 1e-4
    assert np.max(roll) <= 1.0 + 1e-9


def test_yaw_takes_the_short_way_across_pi():
    s0 = dyn.initial_state([0, 0, -10.0], yaw_rad=3.0)
    states, taus = fly_attitude(s0, 0.0, 0.0, -3.0, 0.004, 4.0)
    yaw = states[:, 0, 8]
    assert taus[0, 0, 2] > 0  # turns through +pi, not back through 0
    err = (yaw[-1] - (-3.0) + math.pi) % (2 * math.pi) - math.pi
    assert abs(err) < 1e-3
    assert np.max(np.abs(taus[:, 0, 2])) <= GAINS.m_yaw + GAINS.m_yaw_rate


def test_hover_thrust_and_tilt_compensation():
    s = dyn.initial_state([[0, 0, -10.0], [0, 0, -10.0]])
    s[1, 6:8] = [0.2, -0.1]
    f = altitude_thrust(s, -10.0, GAINS, 9.81)
    np.testing.assert_allclose(f, [9.81, 9.81 / (math.cos(0.2) * math.cos(0.1))], rtol=1e-14)
    # far above the target: the thrust asks for -(m_z_pos) m/s^2 but never goes negative
    np.testing.assert_allclose(altitude_thrust(s[:1], 0.0, GAINS, 9.81), 9.81 - 4.0)
    s[0, 5] = -10.0  # climbing fast, far above: g - 6 - 4 < 0
    assert altitude_thrust(s[:1], 0.0, GAINS, 9.81)[0] == 0.0


NORMALISED_Z = replace(GAINS, k_z_vel=1.0, k_z_pos=0.25, m_z_vel=0.6, m_z_pos=0.4)


@pytest.mark.parametrize(
    ("params", "gains", "height_m", "seconds"),
    [
        (SI, GAINS, 10.0, 20.0),
        (VehicleParams(g_mps2=1.0, thrust_max_mps2=2.0), NORMALISED_Z, 3.0, 40.0),
    ],
)
def test_altitude_loop_takes_off_reaches_and_holds_a_height(params, gains, height_m, seconds):
    s = dyn.initial_state([0, 0, 0.0])
    dt = 0.01
    downs = []
    for _ in range(round(seconds / dt)):
        f = altitude_thrust(s, -height_m, gains, params.g_mps2)
        assert f[0] >= 0.0
        s = dyn.step(s, f, np.zeros(3), dt, params)
        downs.append(s[0, 2])
    downs = np.array(downs)
    assert abs(downs[-1] + height_m) < 1e-3
    assert np.max(np.abs(downs[-300:] + height_m)) < 2e-3  # holds
    assert np.max(downs) <= 0.0 and np.min(downs) > -height_m - 0.01 * height_m


def test_separated_saturation_double_integrator_converges_from_100_m():
    """Altitude loop (a double integrator) 100 m from its target: far outside the linear region.

    After T1 the speed is bounded by M_z_pos / k_z_vel (the paper's |chi2| <= M_b1 / k2); it then
    converges to the target.
    """
    params = replace(SI, ground=False)
    s = dyn.initial_state([0, 0, -110.0])
    dt = 0.02
    speeds, downs = [], []
    for _ in range(round(100.0 / dt)):
        f = altitude_thrust(s, -10.0, GAINS, params.g_mps2)
        s = dyn.step(s, f, np.zeros(3), dt, params)
        speeds.append(s[0, 5])
        downs.append(s[0, 2])
    speeds = np.array(speeds)
    v_bound = GAINS.m_z_pos / GAINS.k_z_vel
    assert np.max(np.abs(speeds)) <= v_bound + 1e-9
    assert np.max(np.abs(speeds[round(10 / dt) : round(60 / dt)] - v_bound)) < 1e-6  # cruising
    assert abs(downs[-1] + 10.0) < 1e-4
    assert np.min(downs) >= -110.0 - 1e-9 and np.max(downs) <= -10.0 + 1e-6  # no overshoot


def test_vertical_velocity_hold_with_nan_height():
    s = dyn.initial_state([0, 0, -10.0])
    for _ in range(500):
        f = altitude_thrust(s, math.nan, GAINS, 9.81, vel_down_d_mps=-1.0)
        s = dyn.step(s, f, np.zeros(3), 0.01, SI)
    assert s[0, 5] == pytest.approx(-1.0, abs=1e-6)
