"""vehiclesim.attitude and InnerLoopGains: the inner saturated loops on the real dynamics."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from coordinator.errors import GainError
from coordinator.law.margins import InnerLoopModel
from vehiclesim import dynamics as dyn
from vehiclesim import inner
from vehiclesim.attitude import altitude_thrust, attitude_torque
from vehiclesim.params import InnerLoopGains, VehicleParams
from vehiclesim.personality import ARDUPILOT_SITL_VEHICLE, PX4_SITL_VEHICLE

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


# ---------------------------------------------------------------------------------------------
# the px4 and ardupilot inner loops against their SITLs (tests/data/*_sitl_attitude.npz, see the
# README there)

DATA = Path(__file__).resolve().parents[1] / "data"
TRACE = DATA / "px4_sitl_attitude.npz"
AP_TRACE = DATA / "ardupilot_sitl_attitude.npz"
PHYSICS_SUBSTEPS = 5  # 250 Hz physics under the trace's 50 Hz, as vehiclesim's fleet runs


def replay(
    name: str | InnerLoopModel, trace: Path = TRACE, vp: VehicleParams = PX4_SITL_VEHICLE
) -> tuple[np.ndarray, np.ndarray]:
    """vehiclesim's (roll, pitch, yaw, vn, ve, vd) fed the SITL's own targets, and the SITL's
    ((T, 6): rad, m/s); inner loop ``name`` (or a model), airframe ``vp``."""
    tr = np.load(trace)["trace"].astype(float)
    tgt, att, pos, vel = tr[:, 1:5], tr[:, 5:8], tr[:, 8:11], tr[:, 11:14]
    model = inner.model(name) if isinstance(name, str) else name
    gains = inner.inner_gains(GAINS, model)
    dt = 0.02 / PHYSICS_SUBSTEPS
    state = dyn.initial_state(pos[0])
    state[0, dyn.VEL] = vel[0]
    state[0, dyn.ATT] = att[0]
    loop = inner.InnerLoopState(1, model, dt)
    out = np.empty((len(tr), 6))
    for k in range(len(tr)):
        out[k, :3] = state[0, dyn.ATT]
        out[k, 3:] = state[0, dyn.VEL]
        for _ in range(PHYSICS_SUBSTEPS):
            r, p, y, f = loop.step(tgt[k, 0], tgt[k, 1], tgt[k, 2], tgt[k, 3] * vp.thrust_max_mps2)
            state = dyn.step(state, f, attitude_torque(state, r, p, y, gains), dt, vp)
    return out, np.concatenate([att, vel], axis=1)


def replay_attitude(name: str) -> tuple[np.ndarray, np.ndarray]:
    """vehiclesim's attitude (roll, pitch, yaw) fed PX4's own targets, and PX4's (rad, (T, 3))."""
    sim, sitl = replay(name)
    return sim[:, :3], sitl[:, :3]


def test_px4_inner_loop_flies_the_sitl_trace_within_a_quarter_degree():
    """Same targets as PX4 SITL got (89 s: doublets, yaw steps, chirps to 3 Hz, random steps):
    roll and pitch within 0.25 deg RMS, yaw within 0.45 deg, each under 15 % of the motion; the
    paper's ideal loop on the same trace is 1.2 times further off in roll and pitch (its lag,
    2 zeta / wn = 0.25 s, is PX4's 56 ms + 0.19 s) and 3 times in yaw."""
    sim, sitl = replay_attitude("px4")
    rms = np.degrees(np.sqrt(np.mean((sim - sitl) ** 2, axis=0)))
    motion = np.degrees(np.std(sitl, axis=0))
    print(f"px4 model vs SITL: rms {rms.round(3)} deg of motion {motion.round(2)} deg")
    assert rms[0] < 0.25 and rms[1] < 0.25 and rms[2] < 0.45
    assert np.all(rms < 0.15 * motion)
    paper, _ = replay_attitude("paper")
    rms_paper = np.degrees(np.sqrt(np.mean((paper - sitl) ** 2, axis=0)))
    print(f"paper loop vs SITL: rms {rms_paper.round(3)} deg")
    assert np.all(rms_paper[:2] > 1.2 * rms[:2]) and rms_paper[2] > 3 * rms[2]


def _window_rms(sim: np.ndarray, sitl: np.ndarray, window: int = 50) -> float:
    """RMS of a velocity's error over 1 s windows, each re-started on the SITL's velocity (an
    open-loop replay integrates any tilt or thrust offset; the windows hold the response)."""
    err = []
    for k in range(0, len(sim) - window, window):
        err.append((sim[k : k + window] - sim[k]) - (sitl[k : k + window] - sitl[k]))
    return float(np.sqrt(np.mean(np.concatenate(err) ** 2)))


def test_ardupilot_inner_loop_flies_the_sitl_trace_within_a_quarter_degree():
    """Same targets as ArduCopter SITL got (GUIDED_NOGPS, raw thrust; 89 s: doublets, yaw steps,
    chirps to 3 Hz, thrust pulses, random steps): roll and pitch within 0.15 deg RMS (measured
    0.10 / 0.09), yaw within 0.7 deg (0.54), each under 15 % of the motion; the velocity (north,
    east, down) on the SITL's airframe within 1.5 cm/s RMS over 1 s windows (0.6 / 0.6 / 0.8),
    each under 15 % of its own motion there (8 / 8 / 17 cm/s). The placeholder it replaces (the
    paper's loop plus 50 ms) is 5 times further off in roll and pitch, the paper's loop itself
    3 times: ArduPilot's loop (lag 0.18 s) is faster than either."""
    sim, sitl = replay("ardupilot", AP_TRACE, ARDUPILOT_SITL_VEHICLE)
    rms = np.degrees(np.sqrt(np.mean((sim[:, :3] - sitl[:, :3]) ** 2, axis=0)))
    motion = np.degrees(np.std(sitl[:, :3], axis=0))
    v_rms = np.array([_window_rms(sim[:, k], sitl[:, k]) for k in (3, 4, 5)])
    v_motion = np.array([_window_rms(np.zeros(len(sim)), sitl[:, k]) for k in (3, 4, 5)])
    print(f"ardupilot model vs SITL: rms {rms.round(3)} deg of motion {motion.round(2)} deg; "
          f"velocity {(v_rms * 100).round(2)} cm/s of {(v_motion * 100).round(1)} cm/s over 1 s "
          "windows")  # fmt: skip
    assert rms[0] < 0.15 and rms[1] < 0.15 and rms[2] < 0.7
    assert np.all(rms < 0.15 * motion)
    assert np.all(v_rms < 0.015) and np.all(v_rms < 0.15 * v_motion)
    placeholder = replace(inner.model("paper"), name="paper+50ms", delay_s=0.05)
    for other, factor in (("paper", 3.0), (placeholder, 5.0)):
        other_sim, _ = replay(other, AP_TRACE, ARDUPILOT_SITL_VEHICLE)
        rms_other = np.degrees(np.sqrt(np.mean((other_sim[:, :2] - sitl[:, :2]) ** 2, axis=0)))
        print(f"{getattr(other, 'name', other)} loop vs SITL: rms {rms_other.round(3)} deg")
        assert np.all(rms_other > factor * rms[:2])


def test_inner_loop_state_delays_by_whole_steps_and_lags_thrust_first_order():
    m = inner.model("px4")
    dt = 0.004
    loop = inner.InnerLoopState(2, m, dt)
    loop.step(0.0, 0.0, 0.0, 9.81)
    seen, thrust = [], []
    for _ in range(100):
        r, _, _, f = loop.step([0.1, 0.2], 0.0, 0.0, 19.62)
        seen.append(r.copy())
        thrust.append(f[0])
    first = next(k for k, r in enumerate(seen) if r[0] > 0)  # steps after the change
    assert first == round(m.delay_s / dt) == 14
    k_t = round(m.thrust_delay_s / dt)
    k_tau = k_t + round(m.thrust_lag_s / dt)
    assert thrust[k_t - 1] == pytest.approx(9.81)
    assert (thrust[k_tau - 1] - 9.81) / 9.81 == pytest.approx(1 - math.exp(-1), abs=0.03)
    assert seen[-1].tolist() == [0.1, 0.2]


def test_paper_inner_loop_is_the_saturated_loop_itself():
    assert inner.inner_gains(GAINS, inner.model("paper")) is GAINS
    assert inner.InnerLoopState(3, inner.model("paper"), 0.004).passthrough
    g = inner.inner_gains(GAINS, inner.model("px4"))
    assert g.k_angle == pytest.approx(9.5**2) and g.k_rate == pytest.approx(2 * 0.9 * 9.5)
    with pytest.raises(ValueError, match="unknown inner loop"):
        inner.model("betaflight")


def test_the_fleet_flies_its_personalitys_inner_loop_unless_told():
    from vehiclesim.fleet import Fleet
    from vehiclesim.fleetconfig import FleetConfig

    for autopilot, override, want in (
        ("px4", None, "px4"),
        ("px4", "paper", "paper"),
        ("ardupilot", None, "ardupilot"),
    ):
        fleet = Fleet(
            FleetConfig(
                count=2,
                autopilot=autopilot,
                bind_port_base=0,
                remote_port_base=None,
                inner_loop=override,
            )
        )
        try:
            assert fleet.inner_model.name == want
            assert fleet.gains == inner.inner_gains(GAINS, inner.model(want))
        finally:
            fleet.close()
