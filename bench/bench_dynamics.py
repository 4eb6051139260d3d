"""Vehicle dynamics step: numpy (vectorised over N) against a plain per-vehicle Python loop.

Both integrate the same model (``zyx``, no lag, drag or noise, ground contact on) with one fixed
step, from the same hovering, slightly tilted states. The baseline is textbook RK4 on the 12-state
of each vehicle with scalar ``math`` functions, measured in the same run. Figures are medians of
repeats: microseconds per step and nanoseconds per vehicle-step.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from bench.reference import per_call_us
from vehiclesim import dynamics as dyn
from vehiclesim.params import VehicleParams

SIZES = (1, 3, 10, 100, 1000)
DT_S = 0.004
PARAMS = VehicleParams()


def _scalar_deriv(x: list[float], f: float, u: list[float], g: float) -> list[float]:
    """d/dt of [pos(3), vel(3), att(3), rate(3)] for one vehicle (zyx, no lag)."""
    sr, cr = math.sin(x[6]), math.cos(x[6])
    sp, cp = math.sin(x[7]), math.cos(x[7])
    sy, cy = math.sin(x[8]), math.cos(x[8])
    return [
        x[3],
        x[4],
        x[5],
        -f * (cy * sp * cr + sy * sr),
        -f * (sy * sp * cr - cy * sr),
        g - f * cp * cr,
        x[9],
        x[10],
        x[11],
        u[0],
        u[1],
        u[2],
    ]


def scalar_step(states: list[list[float]], thrust: list[float], cmd: list[list[float]]) -> None:
    """In place: one RK4 step per vehicle, then the ground clamp, in plain Python."""
    g, h, fmax = PARAMS.g_mps2, DT_S, PARAMS.thrust_max_mps2
    for i, x in enumerate(states):
        f = min(max(thrust[i], 0.0), fmax)
        u = cmd[i]
        k1 = _scalar_deriv(x, f, u, g)
        k2 = _scalar_deriv([a + 0.5 * h * b for a, b in zip(x, k1, strict=True)], f, u, g)
        k3 = _scalar_deriv([a + 0.5 * h * b for a, b in zip(x, k2, strict=True)], f, u, g)
        k4 = _scalar_deriv([a + h * b for a, b in zip(x, k3, strict=True)], f, u, g)
        for j in range(12):
            x[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        if x[2] >= 0.0:
            x[2] = 0.0
            x[3] = x[4] = 0.0
            x[5] = min(x[5], 0.0)


def _median_us(fn: Callable[[], object], steps: int, repeats: int) -> float:
    return per_call_us(fn, steps, repeats)


def _setup(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(n)
    state = dyn.initial_state(np.c_[rng.uniform(-50, 50, (n, 2)), np.full(n, -10.0)])
    state[:, dyn.ATT] = rng.normal(0.0, 0.1, (n, 3))
    thrust = np.full(n, PARAMS.g_mps2)
    cmd = rng.normal(0.0, 1.0, (n, 3))
    return state, thrust, cmd


def main() -> None:
    print(f"dynamics step (dt = {DT_S} s, model {PARAMS.model}), medians of repeats")
    print(
        f"{'N':>6} {'numpy us/step':>14} {'ns/veh-step':>12} {'python us/step':>15} "
        f"{'ns/veh-step':>12} {'speed-up':>9} {'veh-steps/s':>12}"
    )
    for n in SIZES:
        state, thrust, cmd = _setup(n)
        stepper = dyn.stepper(n)
        out = np.empty_like(state)

        def numpy_step(
            state: np.ndarray = state,
            thrust: np.ndarray = thrust,
            cmd: np.ndarray = cmd,
            stepper: dyn.Stepper = stepper,
            out: np.ndarray = out,
        ) -> None:
            stepper.step(state, thrust, cmd, DT_S, PARAMS, out=out)

        steps = max(20, 20000 // n)
        _median_us(numpy_step, max(5, steps // 10), 1)  # warm up
        np_us = _median_us(numpy_step, steps, 7)
        xs = [list(row[:12]) for row in state]
        fs = list(thrust)
        us = [list(row) for row in cmd]
        py_steps = max(3, 2000 // n)
        py_us = _median_us(lambda xs=xs, fs=fs, us=us: scalar_step(xs, fs, us), py_steps, 5)
        print(
            f"{n:>6} {np_us:>14.1f} {np_us * 1e3 / n:>12.0f} {py_us:>15.1f} "
            f"{py_us * 1e3 / n:>12.0f} {py_us / np_us:>8.2f}x {n / np_us * 1e6:>12.3g}"
        )
    print("accelerations at t, t + h/2, t + h: one pass over (3, 3, N) vs three (3, N) passes")
    print(f"{'N':>6} {'one pass us':>12} {'three us':>9} {'ratio':>6}")
    for n in SIZES:
        state, thrust, cmd = _setup(n)
        st = dyn.stepper(n)
        st.step(state, thrust, cmd, DT_S, PARAMS)  # loads the inputs
        att3 = np.stack([state[:, dyn.ATT].T] * 3)
        a3 = np.empty_like(att3)

        def one(st: dyn.Stepper = st, att3: np.ndarray = att3, a3: np.ndarray = a3) -> None:
            st._accel(att3, a3, PARAMS.model, st._scratch3)

        def three(st: dyn.Stepper = st, att3: np.ndarray = att3, a3: np.ndarray = a3) -> None:
            for k in range(3):
                st._accel(att3[k], a3[k], PARAMS.model)

        steps = max(50, 20000 // n)
        one_us = _median_us(one, steps, 7)
        three_us = _median_us(three, steps, 7)
        print(f"{n:>6} {one_us:>12.1f} {three_us:>9.1f} {three_us / one_us:>5.2f}x")
    n = 1000
    state, thrust, cmd = _setup(n)
    fresh_us = _median_us(lambda: dyn.step(state, thrust, cmd, DT_S, PARAMS), 200, 7)
    print(f"dyn.step (new array each call) at N = {n}: {fresh_us:.1f} us/step")


if __name__ == "__main__":
    main()
