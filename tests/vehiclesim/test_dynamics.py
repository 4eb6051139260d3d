"""vehiclesim.dynamics: closed forms (hover, free fall, lag, drag, wind), order, ground, noise."""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from coordinator.errors import ConfigError
from vehiclesim import dynamics as dyn
from vehiclesim.dynamics import ATT, LAG, POS, RATE, STATE_DIM, VEL
from vehiclesim.params import VehicleParams

SI = VehicleParams()
NORMALISED = VehicleParams(g_mps2=1.0, thrust_max_mps2=2.0)
FREE = VehicleParams(ground=False)


def run(state, thrust, cmd, dt, steps, params, rng=None):
    for _ in range(steps):
        state = dyn.step(state, thrust, cmd, dt, params, rng)
    return state


def reference_rk4(state, thrust, cmd, dt, steps, params):
    """Plain RK4 on the whole 15-state with :func:`dyn.derivative` (the textbook scheme)."""
    s = state.copy()
    for _ in range(steps):
        k1 = dyn.derivative(s, thrust, cmd, params)
        k2 = dyn.derivative(s + 0.5 * dt * k1, thrust, cmd, params)
        k3 = dyn.derivative(s + 0.5 * dt * k2, thrust, cmd, params)
        k4 = dyn.derivative(s + dt * k3, thrust, cmd, params)
        s = s + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return s


def test_initial_state_is_at_rest_level_with_the_given_yaw():
    s = dyn.initial_state([[1, 2, -3], [4, 5, 0]], yaw_rad=[0.5, -1.0])
    assert s.shape == (2, STATE_DIM)
    np.testing.assert_array_equal(s[:, POS], [[1, 2, -3], [4, 5, 0]])
    np.testing.assert_array_equal(s[:, ATT], [[0, 0, 0.5], [0, 0, -1.0]])
    assert not s[:, VEL].any() and not s[:, RATE].any() and not s[:, LAG].any()
    assert dyn.initial_state([0, 0, -1]).shape == (1, STATE_DIM)
    with pytest.raises(ValueError):
        dyn.initial_state([1, 2])


@pytest.mark.parametrize("params", [SI, NORMALISED, replace(SI, model="paper")])
def test_hover_is_an_equilibrium_for_10_s(params):
    s0 = dyn.initial_state([[0, 0, -5], [3, -2, -1], [-7, 1, -20]], yaw_rad=[0.0, 1.2, -2.9])
    s = run(s0, params.g_mps2, np.zeros(3), 0.01, 1000, params)
    assert np.max(np.abs(s - s0)) < 1e-12


@pytest.mark.parametrize("params", [SI, NORMALISED])
def test_free_fall_matches_g(params):
    s0 = dyn.initial_state([[0, 0, -1000.0], [5, 5, -800.0]])
    dt, steps = 0.01, 1000
    s = s0
    for k in range(1, steps + 1):
        # thrust below 0 is clipped to 0: free fall
        s = dyn.step(s, [0.0, -5.0], np.zeros(3), dt, params)
        if k % 100 == 0:
            t = k * dt
            np.testing.assert_allclose(s[:, 2], s0[:, 2] + 0.5 * params.g_mps2 * t**2, atol=1e-9)
            np.testing.assert_allclose(s[:, 5], params.g_mps2 * t, atol=1e-9)
    assert np.max(np.abs(s[:, 0:2] - s0[:, 0:2])) == 0.0


def test_thrust_is_clipped_to_thrust_max():
    s0 = dyn.initial_state([0, 0, -5.0])
    s = run(s0, 1e6, np.zeros(3), 0.01, 100, SI)
    up_acc = SI.thrust_max_mps2 - SI.g_mps2
    assert s[0, 2] == pytest.approx(-5.0 - 0.5 * up_acc * 1.0**2, abs=1e-9)


@pytest.mark.parametrize("model", ["zyx", "paper"])
def test_integrator_acceleration_equals_the_reference_form(model):
    rng = np.random.default_rng(3)
    params = VehicleParams(model=model, drag_per_s=0.3, wind_ned_mps=(1.0, -2.0, 0.5))
    s = rng.normal(0.0, 0.7, (64, STATE_DIM))
    f = rng.uniform(0.0, 25.0, 64)
    fast = dyn.Stepper(64).accel_ned(s, f, params)
    np.testing.assert_allclose(fast, dyn.accel_ned(s, f, params), rtol=0, atol=1e-13)


def test_zyx_is_the_rigid_body_thrust_along_body_minus_z():
    # nose down by 0.3 rad heading east: accelerate east by g tan(0.3) when vertical is balanced
    s = dyn.initial_state([0, 0, -5.0], yaw_rad=math.pi / 2)
    s[0, 7] = -0.3
    a = dyn.accel_ned(s, SI.g_mps2 / math.cos(0.3), SI)[0]
    np.testing.assert_allclose(a, [0.0, SI.g_mps2 * math.tan(0.3), 0.0], atol=1e-12)
    # roll right 0.2 heading north: accelerate east
    s = dyn.initial_state([0, 0, -5.0])
    s[0, 6] = 0.2
    a = dyn.accel_ned(s, SI.g_mps2 / math.cos(0.2), SI)[0]
    np.testing.assert_allclose(a, [0.0, SI.g_mps2 * math.tan(0.2), 0.0], atol=1e-12)


def test_paper_and_zyx_agree_to_second_order_at_yaw_zero():
    rng = np.random.default_rng(7)
    dirs = rng.normal(size=(200, 2))
    f = 12.0
    diffs = []
    for eps in (0.2, 0.1, 0.05, 0.025):
        s = dyn.initial_state(np.zeros((200, 3)))
        s[:, 6:8] = eps * dirs
        a_zyx = dyn.accel_ned(s, f, SI)
        a_paper = dyn.accel_ned(s, f, replace(SI, model="paper"))
        diffs.append(np.max(np.abs(a_zyx - a_paper)))
    diffs = np.array(diffs)
    # the difference is O(angle^3): halving the angles divides it by 8
    np.testing.assert_allclose(diffs[:-1] / diffs[1:], 8.0, rtol=0.05)
    assert diffs[-1] < f * (0.025 * np.max(np.abs(dirs))) ** 3


@pytest.mark.parametrize("model", ["zyx", "paper"])
def test_horizontal_acceleration_rotates_with_yaw(model):
    params = VehicleParams(model=model)
    s = dyn.initial_state(np.zeros((1, 3)))
    s[0, 6:8] = [0.15, -0.25]
    a0 = dyn.accel_ned(s, 11.0, params)[0]
    for yaw in (0.7, -2.0, 3.1):
        s[0, 8] = yaw
        a = dyn.accel_ned(s, 11.0, params)[0]
        c, sn = math.cos(yaw), math.sin(yaw)
        np.testing.assert_allclose(
            a, [c * a0[0] - sn * a0[1], sn * a0[0] + c * a0[1], a0[2]], atol=1e-12
        )


@pytest.mark.parametrize(
    "params",
    [
        FREE,
        replace(FREE, model="paper", drag_per_s=0.5, wind_ned_mps=(1.0, 0.0, 0.3)),
        replace(FREE, attitude_lag_s=0.05),
    ],
)
def test_step_is_fourth_order_and_matches_plain_rk4(params):
    rng = np.random.default_rng(11)
    s0 = rng.normal(0.0, 0.3, (4, STATE_DIM))
    f = rng.uniform(5.0, 15.0, 4)
    u = rng.normal(0.0, 3.0, (4, 3))
    truth = reference_rk4(s0, f, u, 0.02 / 64, 64 * 50, params)
    errs = []
    for dt in (0.02, 0.01):
        s = run(s0, f, u, dt, round(1.0 / dt), params)
        errs.append(np.max(np.abs(s - truth)[:, :12]))
    assert errs[0] / errs[1] > 12.0  # 4th order: 16
    assert errs[1] < 1e-7
    plain = reference_rk4(s0, f, u, 0.01, 100, params)
    assert np.max(np.abs(run(s0, f, u, 0.01, 100, params) - plain)[:, :12]) < 1e-7


def test_attitude_lag_follows_its_closed_form():
    lag, c = 0.05, np.array([2.0, -1.0, 0.5])
    params = replace(FREE, attitude_lag_s=lag)
    s0 = dyn.initial_state([0, 0, -50.0])
    for dt in (0.01, 0.2):  # exact also when dt >> T
        s = s0
        for k in range(1, 11):
            s = dyn.step(s, SI.g_mps2, c, dt, params)
            t = k * dt
            e = math.exp(-t / lag)
            np.testing.assert_allclose(s[0, LAG], c * (1 - e), atol=1e-12)
            np.testing.assert_allclose(s[0, RATE], c * (t - lag * (1 - e)), atol=1e-12)
            np.testing.assert_allclose(
                s[0, ATT], c * (t * t / 2 - lag * t + lag * lag * (1 - e)), atol=1e-12
            )


def test_without_lag_the_lag_state_holds_the_command():
    s = dyn.initial_state([0, 0, -5.0])
    s = dyn.step(s, SI.g_mps2, [1.0, 2.0, 3.0], 0.01, SI)
    np.testing.assert_array_equal(s[0, LAG], [1.0, 2.0, 3.0])
    np.testing.assert_allclose(s[0, RATE], [0.01, 0.02, 0.03], atol=1e-15)


def test_terminal_velocity_under_drag_with_tilted_thrust():
    drag, tilt = 0.5, 0.2
    params = replace(FREE, drag_per_s=drag)
    s = dyn.initial_state([0, 0, -50.0])
    s[0, 7] = -tilt  # nose down: accelerate north by g tan(tilt)
    f = SI.g_mps2 / math.cos(tilt)
    v_term = SI.g_mps2 * math.tan(tilt) / drag
    t = 0.0
    for t_next in (1.0, 5.0, 20.0):
        s = run(s, f, np.zeros(3), 0.01, round((t_next - t) / 0.01), params)
        t = t_next
        decay = -math.expm1(-drag * t)
        assert s[0, 3] == pytest.approx(v_term * decay, abs=1e-8)
        assert s[0, 0] == pytest.approx(v_term * (t - decay / drag), abs=1e-7)
        assert abs(s[0, 2] + 50.0) < 1e-9 and abs(s[0, 5]) < 1e-9
    assert s[0, 3] == pytest.approx(v_term, rel=1e-4)


def test_hover_in_wind_drifts_with_the_closed_form():
    drag, wind = 0.4, np.array([2.0, -1.0, 0.0])
    params = replace(FREE, drag_per_s=drag, wind_ned_mps=tuple(wind))
    s = dyn.initial_state([0, 0, -10.0])
    s = run(s, SI.g_mps2, np.zeros(3), 0.01, 1000, params)
    t = 10.0
    decay = -math.expm1(-drag * t)
    np.testing.assert_allclose(s[0, VEL], wind * decay, atol=1e-8)
    np.testing.assert_allclose(s[0, POS], [0, 0, -10.0] + wind * (t - decay / drag), atol=1e-7)


def test_noise_is_seeded_and_has_the_zero_order_hold_variance():
    std, dt, steps = 0.5, 0.01, 100
    params = replace(FREE, accel_noise_std_mps2=std)
    s0 = dyn.initial_state(np.tile([0.0, 0.0, -10.0], (4000, 1)))
    a = run(s0, SI.g_mps2, np.zeros(3), dt, steps, params, np.random.default_rng(42))
    b = run(s0, SI.g_mps2, np.zeros(3), dt, steps, params, np.random.default_rng(42))
    c = run(s0, SI.g_mps2, np.zeros(3), dt, steps, params, np.random.default_rng(43))
    np.testing.assert_array_equal(a, b)
    assert np.max(np.abs(a - c)) > 1e-3
    # v(T) = dt * sum of `steps` held accelerations: std(v) = std * dt * sqrt(steps)
    np.testing.assert_allclose(np.std(a[:, VEL], axis=0), std * dt * math.sqrt(steps), rtol=0.05)
    with pytest.raises(ValueError, match="rng"):
        dyn.step(s0, 9.81, np.zeros(3), dt, params)


def test_step_is_deterministic_and_does_not_modify_its_input():
    rng = np.random.default_rng(5)
    s0 = rng.normal(0.0, 0.5, (10, STATE_DIM))
    s0[:, 2] -= 10.0
    keep = s0.copy()
    f, u = rng.uniform(0, 20, 10), rng.normal(0, 5, (10, 3))
    a = dyn.step(s0, f, u, 0.01, SI)
    b = dyn.step(s0, f, u, 0.01, SI)
    np.testing.assert_array_equal(s0, keep)
    np.testing.assert_array_equal(a, b)
    assert a is not s0


def test_vehicle_at_zero_thrust_rests_on_the_ground():
    s0 = dyn.initial_state([[1.0, 2.0, 0.0]], yaw_rad=0.3)
    s = run(s0, 0.0, np.zeros(3), 0.01, 500, SI)
    np.testing.assert_array_equal(s, s0)
    s = run(s0, 0.9 * SI.g_mps2, np.zeros(3), 0.01, 500, SI)  # thrust below weight
    np.testing.assert_array_equal(s, s0)


def test_falling_vehicle_never_goes_below_ground_and_comes_to_rest_level():
    s = dyn.initial_state([0.0, 0.0, -2.0])
    s[0, VEL] = [3.0, -1.0, 0.0]
    s[0, 6:8] = [0.1, -0.2]
    lowest = -math.inf
    for _ in range(300):
        s = dyn.step(s, 0.0, np.zeros(3), 0.01, SI)
        lowest = max(lowest, s[0, 2])
    assert lowest == 0.0
    np.testing.assert_array_equal(s[0, VEL], 0.0)
    np.testing.assert_array_equal(s[0, 6:8], 0.0)
    np.testing.assert_array_equal(s[0, RATE], 0.0)


def test_lift_off_when_thrust_exceeds_weight():
    s0 = dyn.initial_state([0.0, 0.0, 0.0])
    s = run(s0, 1.2 * SI.g_mps2, np.zeros(3), 0.01, 100, SI)
    assert s[0, 2] == pytest.approx(-0.5 * 0.2 * SI.g_mps2 * 1.0**2, abs=1e-9)


def test_without_ground_a_vehicle_falls_through_down_zero():
    s = run(dyn.initial_state([0.0, 0.0, 0.0]), 0.0, np.zeros(3), 0.01, 100, FREE)
    assert s[0, 2] == pytest.approx(0.5 * SI.g_mps2, abs=1e-9)


def test_shape_errors():
    with pytest.raises(ValueError):
        dyn.step(np.zeros(STATE_DIM), 9.81, np.zeros(3), 0.01, SI)
    with pytest.raises(ValueError):
        dyn.step(np.zeros((2, STATE_DIM)), 9.81, np.zeros(3), 0.0, SI)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("g_mps2", 0.0),
        ("model", "euler"),
        ("thrust_max_mps2", 9.0),
        ("attitude_lag_s", -0.1),
        ("drag_per_s", math.nan),
        ("accel_noise_std_mps2", -1.0),
        ("wind_ned_mps", (1.0, 2.0)),
    ],
)
def test_params_validate_names_the_field(field, value):
    SI.validate()
    NORMALISED.validate()
    with pytest.raises(ConfigError) as info:
        replace(SI, **{field: value}).validate()
    assert info.value.field == field
    assert SI.hover_thrust_norm == pytest.approx(0.5)


def test_vehicle_core_loads_no_io_framework():
    code = (
        "import sys, vehiclesim.params, vehiclesim.dynamics, vehiclesim.attitude, "
        "vehiclesim.position\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in "
        "('asyncio', 'pymavlink', 'zenoh', 'textual') or m.startswith(('coordinator.link', "
        "'coordinator.bus', 'coordinator.runtime'))]\n"
        "print(','.join(bad))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60
    )
    assert out.stdout.strip() == ""


class _PreviousStepper(dyn.Stepper):
    """The step before the one-pass accelerations (three separate evaluations), kept as the
    reference: the current step must be bit-identical to it."""

    def __init__(self, n):
        super().__init__(n)
        self._att_old = [np.empty((3, n)) for _ in range(3)]
        self._a_old = [np.empty((3, n)) for _ in range(3)]

    def _accel_old(self, att, out, model):
        sn, cs, t0, t1 = self._sin, self._cos, self._t0, self._t1
        np.sin(att, out=sn)
        np.cos(att, out=cs)
        sr, sp, sy = sn
        cr, cp, cy = cs
        an, ae, ad = out
        if model == "zyx":
            np.multiply(sp, cr, out=t0)
            np.multiply(cy, t0, out=an)
            np.multiply(sy, sr, out=t1)
            an += t1
            np.multiply(sy, t0, out=ae)
            np.multiply(cy, sr, out=t1)
            ae -= t1
        else:
            np.multiply(cp, sr, out=t0)
            np.multiply(cy, sp, out=an)
            np.multiply(sy, t0, out=t1)
            an += t1
            np.multiply(sy, sp, out=ae)
            np.multiply(cy, t0, out=t1)
            ae -= t1
        np.multiply(cp, cr, out=ad)
        out *= self._neg_f
        out += self._const

    def step(self, state, thrust_mps2, ang_acc_cmd_radps2, dt_s, params, rng=None, out=None):
        n = self.n
        state_arr = np.asarray(state, dtype=float)
        noise = None
        if params.accel_noise_std_mps2 > 0:
            noise = rng.standard_normal((n, 3)) * params.accel_noise_std_mps2
        self._load_inputs(thrust_mps2, ang_acc_cmd_radps2, params, noise)
        h, lag = dt_s, params.attitude_lag_s
        s, new, w = self._s, self._new, self._w
        np.copyto(s, state_arr.reshape(n, 5, 3).transpose(1, 2, 0))
        if lag > 0:
            np.subtract(s[4], self._cmd, out=self._d)
        _, att_m, att1 = self._att_old
        a0, a_m, a1 = self._a_old
        self._accel_old(s[2], a0, params.model)
        self._chain(s, 0.5 * h, lag, att_m)
        self._accel_old(att_m, a_m, params.model)
        self._chain(s, h, lag, att1)
        self._accel_old(att1, a1, params.model)
        p0, v0 = s[0], s[1]
        p1, v1 = new[0], new[1]
        drag = params.drag_per_s
        if drag:
            v2, v3, v4 = self._v
            np.multiply(v0, drag, out=w)
            a0 -= w
            np.multiply(a0, 0.5 * h, out=v2)
            v2 += v0
            np.multiply(v2, drag, out=w)
            np.subtract(a_m, w, out=v1)
            np.multiply(v1, 0.5 * h, out=v3)
            v3 += v0
            np.multiply(v3, drag, out=w)
            a_m -= w
            np.multiply(a_m, h, out=v4)
            v4 += v0
            np.multiply(v4, drag, out=w)
            a1 -= w
            v1 += a_m
            v1 *= 2.0
            v1 += a0
            v1 += a1
            v1 *= h / 6.0
            v1 += v0
            np.add(v2, v3, out=p1)
            p1 *= 2.0
            p1 += v0
            p1 += v4
            p1 *= h / 6.0
            p1 += p0
        else:
            np.multiply(a_m, 2.0, out=w)
            w += a0
            np.multiply(w, h * h / 6.0, out=p1)
            np.multiply(v0, h, out=v1)
            p1 += v1
            p1 += p0
            np.multiply(a_m, 2.0, out=v1)
            v1 += w
            v1 += a1
            v1 *= h / 6.0
            v1 += v0
        np.copyto(new[2], att1)
        r1, l1 = new[3], new[4]
        np.multiply(self._cmd, h, out=r1)
        r1 += s[3]
        if lag > 0:
            e = np.exp(-h / lag)
            np.multiply(self._d, lag * -np.expm1(-h / lag), out=w)
            r1 += w
            np.multiply(self._d, e, out=l1)
            l1 += self._cmd
        else:
            np.copyto(l1, self._cmd)
        if out is None:
            out = np.empty((n, STATE_DIM))
        np.copyto(out.reshape(n, 5, 3), new.transpose(2, 0, 1))
        if params.ground:
            dyn._ground_contact(out, -self._neg_f, self._const[2], params)
        return out


@pytest.mark.parametrize("n", [1, 7, 64, 1000])
@pytest.mark.parametrize(
    "params",
    [
        VehicleParams(),
        VehicleParams(model="paper", attitude_lag_s=0.02),
        VehicleParams(drag_per_s=0.3, wind_ned_mps=(2.0, -1.0, 0.0), accel_noise_std_mps2=0.5),
    ],
    ids=["zyx", "paper-lag", "drag-wind-noise"],
)
def test_one_pass_step_is_bit_identical_to_the_previous_step(n, params):
    rng = np.random.default_rng(n)
    state = dyn.initial_state(np.c_[rng.uniform(-50, 50, (n, 2)), rng.uniform(-20, 0.5, n)])
    state[:, ATT] = rng.normal(0.0, 0.4, (n, 3))
    state[:, RATE] = rng.normal(0.0, 1.0, (n, 3))
    state[:, VEL] = rng.normal(0.0, 3.0, (n, 3))
    new, old = dyn.Stepper(n), _PreviousStepper(n)
    s_new, s_old = state.copy(), state.copy()
    rng_new, rng_old = np.random.default_rng(1), np.random.default_rng(1)
    for k in range(50):
        thrust = rng.uniform(0.0, 30.0, n)
        cmd = rng.normal(0.0, 5.0, (n, 3))
        s_new = new.step(s_new, thrust, cmd, 0.004, params, rng_new)
        s_old = old.step(s_old, thrust, cmd, 0.004, params, rng_old)
        assert np.array_equal(s_new, s_old), k
    assert not np.array_equal(s_new, state)
