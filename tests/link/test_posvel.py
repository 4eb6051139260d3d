"""The horizontal velocity from the vehicle's own position (coordinator.link.posvel), fed through
the tracker as real LOCAL_POSITION_NED messages (packed and parsed by pymavlink: float32 on the
wire), and once on a real link against vehiclesim."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from coordinator import swarmfile
from coordinator.law import geodesy as geo
from coordinator.link.flight import AttitudeTarget, FlightConfig
from coordinator.link.linkconfig import LinkConfig
from coordinator.link.posvel import PositionDerivative, noise_gain_per_s
from coordinator.link.profiles import autopilot_for
from coordinator.link.translate import StateTracker, euler_to_q_wxyz
from coordinator.link.vehicle import VehicleLink
from tests.link.test_against_vehiclesim import vehiclesim

ROOT = Path(__file__).resolve().parents[2]
TAU_S = 0.1
_mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)


def _wire(msg: object) -> object:
    """The message as it arrives: packed, then parsed (float32 fields)."""
    out = _mav.parse_char(msg.pack(_mav))  # type: ignore[attr-defined]
    assert out is not None
    return out


def _fold_local(
    tr: StateTracker, t_ms: int, xy: tuple[float, float], v_ap: tuple[float, float]
) -> tuple[float, float, float]:
    m = _wire(mavlink.MAVLink_local_position_ned_message(t_ms, xy[0], xy[1], -2.0, *v_ap, 0.05))
    assert tr.fold("LOCAL_POSITION_NED", m, t_ms / 1e3)
    return tr.state.vel_ned_mps


def _times_ms(n: int, t0_ms: int = 1000, seed: int = 1) -> list[int]:
    """``n`` time_boot_ms stamps ~50 Hz, each step 15..25 ms (PX4's stream jitters)."""
    rng = np.random.default_rng(seed)
    return list(t0_ms + np.cumsum(rng.integers(15, 26, n)))


def test_a_constant_velocity_ramp_is_estimated_within_1_percent_not_the_autopilots_biased_one():
    tr = StateTracker(1, velocity_source="position", velocity_tau_s=TAU_S)
    v = (1.5, -0.7)
    v_biased = (v[0] + 0.3, v[1] - 0.4)  # what PX4's EKF says while its position moves at v
    est = (0.0, 0.0, 0.0)
    for k, t_ms in enumerate(_times_ms(60)):
        t = t_ms / 1e3
        est = _fold_local(tr, t_ms, (3.0 + v[0] * t, -1.0 + v[1] * t), v_biased)
        if k == 0:
            assert est[:2] == pytest.approx(v_biased, abs=1e-6)  # seeded by the autopilot's
    # 60 samples ~ 1.2 s ~ 12 tau: the seed's error (0.3, 0.4 m/s) has decayed below 1 %
    assert est[0] == pytest.approx(v[0], rel=0.01)
    assert est[1] == pytest.approx(v[1], rel=0.01)
    assert est[2] == pytest.approx(0.05, abs=1e-6)  # the vertical velocity is the autopilot's
    assert tr.state.vel_local_ned_mps[:2] == pytest.approx(v_biased, abs=1e-6)  # as received
    # the default source passes the autopilot's velocity through unchanged
    plain = StateTracker(1)
    assert _fold_local(plain, 1000, (0.0, 0.0), v_biased)[:2] == pytest.approx(v_biased, abs=1e-6)


def test_in_a_swarm_frame_the_derivative_is_the_swarm_frame_positions():
    """Vehicle 2's origin 5 m east of the swarm's: its positions are shifted, its velocity not."""
    swarm = geo.Geodetic(47.397742, 8.545594, 488.0)
    own = geo.shift(swarm, (0.0, 5.0, 0.0))
    tr = StateTracker(2, frame=geo.SwarmFrame("global_origin", swarm), velocity_source="position")
    e7 = (round(own.lat_deg * 1e7), round(own.lon_deg * 1e7), round(own.alt_m * 1000))
    assert tr.fold("GPS_GLOBAL_ORIGIN", _wire(mavlink.MAVLink_gps_global_origin_message(*e7, 0)), 0)
    v = (0.4, 0.9)
    pos, t_prev = [], None
    for t_ms in _times_ms(80):
        t = t_ms / 1e3
        est = _fold_local(tr, t_ms, (v[0] * t, v[1] * t), (0.0, 0.0))
        pos.append((t, *tr.state.pos_ned_m[:2]))
        t_prev = t
    assert t_prev is not None and tr.state.origin_known
    p = np.array(pos)
    assert p[-1, 2] - v[1] * p[-1, 0] == pytest.approx(5.0, abs=0.02)  # shifted 5 m east
    d = np.polyfit(p[:, 0], p[:, 1:], 1)[0]  # the swarm-frame position's own slope
    assert est[0] == pytest.approx(d[0], rel=0.01) and est[1] == pytest.approx(d[1], rel=0.01)
    assert est[:2] == pytest.approx(v, rel=0.01)


def test_a_velocity_step_is_followed_with_the_time_constant():
    """Still, then moving at 1 m/s from t0: the error decays as (1 - a)^k, a = dt / (tau + dt),
    and 63 % of the step is reached between tau and tau + dt after it."""
    dt_ms = 20
    tr = StateTracker(1, velocity_source="position", velocity_tau_s=TAU_S)
    t0_ms, x, t_ms = 2000, 0.0, 1000
    while t_ms <= t0_ms:
        assert _fold_local(tr, t_ms, (x, 0.0), (0.0, 0.0))[0] == pytest.approx(0.0, abs=1e-9)
        t_ms += dt_ms
    a = (dt_ms / 1e3) / (TAU_S + dt_ms / 1e3)
    crossed_s = None
    for k in range(1, 40):
        x += dt_ms / 1e3  # 1 m/s
        vx = _fold_local(tr, t0_ms + k * dt_ms, (x, 0.0), (0.0, 0.0))[0]
        assert vx == pytest.approx(1.0 - (1.0 - a) ** k, abs=2e-4)  # float32 positions
        if crossed_s is None and vx >= 1.0 - math.exp(-1.0):
            crossed_s = k * dt_ms / 1e3
    assert crossed_s is not None and TAU_S <= crossed_s <= TAU_S + dt_ms / 1e3
    assert vx == pytest.approx(1.0, rel=1e-3)


def test_time_going_backwards_resets_the_filter_and_a_repeated_stamp_changes_nothing():
    tr = StateTracker(1, velocity_source="position", velocity_tau_s=TAU_S)
    for t_ms in range(60_000, 61_000, 20):  # moving north at 2 m/s, an hour... a minute up
        est = _fold_local(tr, t_ms, (2.0 * t_ms / 1e3, 0.0), (2.0, 0.0))
    assert est[0] == pytest.approx(2.0, rel=1e-3)
    again = _fold_local(tr, 60_980, (500.0, 0.0), (2.0, 0.0))  # same time_boot_ms: a repeat
    assert again == est
    # the autopilot rebooted: time_boot_ms 500, the vehicle still at 3 m, its velocity 0.2 m/s.
    # A filter that did not reset would see -119 m over -60 s (+2 m/s) or a huge spike.
    after = _fold_local(tr, 500, (3.0, 0.0), (0.2, -0.1))
    assert after[:2] == pytest.approx((0.2, -0.1), abs=1e-6)  # restarted from the autopilot's
    for t_ms in range(520, 1500, 20):  # now still at 3 m
        after = _fold_local(tr, t_ms, (3.0, 0.0), (0.2, -0.1))
    assert abs(after[0]) < 0.002 and abs(after[1]) < 0.001
    assert tr._deriv is not None and tr._deriv.resets == 1


def test_white_position_noise_gives_the_documented_noise_gain():
    rng = np.random.default_rng(7)
    sigma_p, dt = 0.002, 0.02
    d = PositionDerivative(TAU_S)
    vs = []
    for k in range(20_000):
        vs.append(d.update(k * dt, rng.normal(0, sigma_p), rng.normal(0, sigma_p))[0])
    measured = float(np.std(vs[200:]))
    gain = noise_gain_per_s(TAU_S, dt)
    assert measured == pytest.approx(sigma_p * gain, rel=0.05)
    assert gain == pytest.approx(8.70, abs=0.01)  # 1/s, at 50 Hz and tau 0.1 s
    assert noise_gain_per_s(TAU_S, 0.001) == pytest.approx(1.0 / TAU_S, rel=0.01)  # dt << tau
    with pytest.raises(ValueError, match="tau_s must be a positive"):
        PositionDerivative(0.0)


def test_px4_vehicles_default_to_the_position_derivative_others_to_the_autopilots_velocity():
    px4 = swarmfile.load_swarm(ROOT / "configs/swarms/paper-triangle-px4.toml")
    assert {v.velocity_source for v in px4.vehicles} == {"position"}
    auto = swarmfile.load_swarm(ROOT / "configs/swarms/paper-triangle.toml")
    assert {v.velocity_source for v in auto.vehicles} == {"autopilot"}
    with pytest.raises(ValueError, match="velocity_source must be one of"):
        StateTracker(1, velocity_source="gps")


@pytest.mark.integration
@pytest.mark.timeout(40)
async def test_against_vehiclesim_the_derivative_tracks_its_velocity_through_an_acceleration():
    """vehiclesim's LOCAL_POSITION_NED velocity is its simulated truth. The vehicle takes off, is
    pitched forward (accelerating north), then levelled: the position-derived estimate follows
    the truth within the filter's lag (acc * (tau + dt / 2)) and matches it once the speed
    settles."""
    with vehiclesim("px4", 1) as base:
        link = VehicleLink(f"udpout:127.0.0.1:{base}", LinkConfig(velocity_source="position"))
        await asyncio.wait_for(link.connect(8.0), 10.0)
        ap = autopilot_for(link, FlightConfig(hover_thrust=0.4))
        samples: list[tuple[float, float, float]] = []

        def sample() -> None:
            s = link.state
            samples.append((s.time_boot_ms / 1e3, s.vel_ned_mps[0], s.vel_local_ned_mps[0]))

        try:
            await asyncio.wait_for(ap.request_streams(50.0), 5.0)
            await asyncio.wait_for(ap.prepare_offboard(AttitudeTarget(thrust_norm=0.0)), 5.0)
            await asyncio.wait_for(ap.arm(), 5.0)
            await asyncio.wait_for(ap.takeoff(1.5, climb_rate_mps=1.0, timeout_s=12.0), 15.0)
            link.on_telemetry = sample
            n_accel0 = len(samples)
            pitch = -0.08  # nose down: accelerate north (~0.8 m/s^2)
            for target_pitch, duration_s in ((pitch, 1.5), (0.0, 2.5)):
                q = euler_to_q_wxyz(0.0, target_pitch, 0.0)
                ap.start_keepalive(AttitudeTarget(q, 1.0 / math.cos(target_pitch)))
                await asyncio.sleep(duration_s)
                if target_pitch:
                    n_level = len(samples)
            link.on_telemetry = None
        finally:
            await ap.close()
    s = np.array(samples)
    accel, level = s[n_accel0:n_level], s[n_level:]
    v_peak = float(np.max(accel[:, 2]))
    assert v_peak > 0.6, v_peak  # it did accelerate
    acc = float(np.polyfit(accel[len(accel) // 2 :, 0], accel[len(accel) // 2 :, 2], 1)[0])
    lag_err = abs(acc) * (TAU_S + 0.01)
    err = accel[:, 1] - accel[:, 2]
    # measured: acc 0.78 m/s^2, max error 0.086 m/s = acc (tau + dt / 2) to 1e-6; a copy of the
    # autopilot's velocity would have no lag at all
    assert 0.7 * lag_err < float(np.max(np.abs(err[10:]))) < 1.2 * lag_err + 0.01, (acc, err)
    tail = level[-50:]  # the last second, speed settled
    assert float(np.max(np.abs(tail[:, 1] - tail[:, 2]))) < 0.02
