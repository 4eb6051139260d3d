"""Fit a delay + second-order model to a trimmed attitude trace (``trim_ident.py``'s output).

    python tests/data/fit_inner.py tests/data/ardupilot_sitl_attitude.npz

Per axis (roll, pitch, yaw) the realised angle is modelled as the target through a transport
delay ``tau`` and ``wn^2 / (s^2 + 2 zeta wn s + wn^2)`` (:mod:`coordinator.law.margins`'s
``InnerLoopModel``). The targets are held (zero-order) on a 2 ms grid, the model's impulse
response is convolved with them (FFT; the trace is preceded by 5 s of its first target, so it
starts in steady state) and the delay is a whole number of 2 ms steps. ``(tau, wn, zeta)`` minimise
the RMS error over the excitation part of the trace (t < 70 s: doublets, yaw steps, chirps,
thrust pulses) by a grid search refined by coordinate steps; the random-step part (70-89 s) is the
validation, printed separately. The vertical axis: ``-vz' = k F(t) - g - d (-vz)`` with the
thrust target through a delay and a first-order lag (``k`` the vertical acceleration per unit
thrust, ``d`` a linear drag), fitted the same way on the derivative of LOCAL_POSITION_NED's vz.
"""

from __future__ import annotations

import itertools
import sys

import numpy as np

DT = 0.002
PAD_S = 5.0
SPLIT_S = 70.0


def upsample(t: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``u`` held on a DT grid from ``t[0] - PAD_S`` (held at ``u[0]`` before ``t[0]``)."""
    tf = np.arange(t[0] - PAD_S, t[-1] + 0.1, DT)
    i = np.clip(np.searchsorted(t, tf, side="right") - 1, 0, len(u) - 1)
    return tf, u[i]


def second_order(u: np.ndarray, tau: float, wn: float, zeta: float) -> np.ndarray:
    """``u`` (on the DT grid) through the delay and the second-order lag."""
    n = len(u)
    th = np.arange(0, min(n, int(20.0 / DT))) * DT
    if zeta < 1.0:
        wd = wn * np.sqrt(1 - zeta * zeta)
        h = wn * wn / wd * np.exp(-zeta * wn * th) * np.sin(wd * th)
    else:
        z = max(zeta, 1.0 + 1e-6)
        r = wn * np.sqrt(z * z - 1)
        p1, p2 = -zeta * wn + r, -zeta * wn - r
        h = wn * wn / (p1 - p2) * (np.exp(p1 * th) - np.exp(p2 * th))
    h = h * DT
    h /= h.sum()  # unit DC gain on the grid
    k = round(tau / DT)
    ud = np.concatenate([np.full(k, u[0]), u[: n - k]])
    m = 1 << int(np.ceil(np.log2(n + len(h))))
    y = np.fft.irfft(np.fft.rfft(ud - u[0], m) * np.fft.rfft(h, m), m)[:n]
    return y + u[0]


def first_order(u: np.ndarray, tau: float, lag: float) -> np.ndarray:
    k = round(tau / DT)
    ud = np.concatenate([np.full(k, u[0]), u[: len(u) - k]])
    if lag <= 0:
        return ud
    a = 1 - np.exp(-DT / lag)
    out = np.empty_like(ud)
    acc = ud[0]
    for i, v in enumerate(ud):
        acc += a * (v - acc)
        out[i] = acc
    return out


def fit_axes(t, pairs):
    """(tau, wn, zeta), fit rms, validation rms (rad) of one model for the axes ``pairs``
    (``[(target, angle), ...]``; roll and pitch share one model, as in ``InnerLoopModel``)."""
    ups = [(upsample(t, u)[1], y) for u, y in pairs]
    tf = upsample(t, pairs[0][0])[0]
    idx = np.minimum(np.searchsorted(tf, t - 1e-9), len(tf) - 1)
    fit_m, val_m = t < SPLIT_S, t >= SPLIT_S

    def err(p):
        e = np.concatenate([second_order(uf, *p)[idx] - y for uf, y in ups]).reshape(len(ups), -1)
        return (
            float(np.sqrt(np.mean(e[:, fit_m] ** 2))),
            float(np.sqrt(np.mean(e[:, val_m] ** 2))),
        )

    grid = itertools.product(
        np.arange(0.0, 0.21, 0.02), np.arange(3.0, 30.0, 1.5), np.arange(0.4, 2.5, 0.2)
    )
    best = list(min(grid, key=lambda p: err(p)[0]))
    steps = [0.01, 0.75, 0.1]
    for _ in range(7):
        for j in range(3):
            for s in (-steps[j], steps[j]):
                cand = list(best)
                cand[j] = max(1e-3 if j else 0.0, cand[j] + s)
                if err(cand)[0] < err(best)[0]:
                    best = cand
        steps = [max(s / 2, DT / 2) if j == 0 else s / 2 for j, s in enumerate(steps)]
    return tuple(best), *err(best)


def fit_vertical(t, thrust, vz):
    """(delay, lag, k, drag), rms of the vertical acceleration fit (m/s^2)."""
    az = -np.gradient(vz, t)  # up
    w_up = -vz
    tf, uf = upsample(t, thrust)
    idx = np.minimum(np.searchsorted(tf, t - 1e-9), len(tf) - 1)
    fit_m = t < SPLIT_S
    best = None
    for tau in np.arange(0.0, 0.2, 0.01):
        for lag in (0.0, 0.02, 0.05, 0.08, 0.12, 0.2, 0.3):
            f = first_order(uf, tau, lag)[idx]
            # az = k f - g - d w_up: least squares in (k, g_eff, d)
            a = np.stack([f, -np.ones_like(f), -w_up], 1)[fit_m]
            coef, *_ = np.linalg.lstsq(a, az[fit_m], rcond=None)
            r = float(np.sqrt(np.mean((a @ coef - az[fit_m]) ** 2)))
            if best is None or r < best[0]:
                best = (r, tau, lag, *coef)
    return best


def main() -> None:
    tr = np.load(sys.argv[1])["trace"].astype(float)
    t = tr[:, 0]
    for name, axes in (("roll", [1]), ("pitch", [2]), ("roll+pitch", [1, 2]), ("yaw", [3])):
        (tau, wn, zeta), rf, rv = fit_axes(t, [(tr[:, c], tr[:, c + 4]) for c in axes])
        motion = np.degrees(np.std(tr[:, [c + 4 for c in axes]]))
        print(
            f"{name}: delay {tau * 1e3:.0f} ms, wn {wn:.2f} rad/s, zeta {zeta:.2f}; rms "
            f"{np.degrees(rf):.3f} deg (fit, t < {SPLIT_S:g} s), {np.degrees(rv):.3f} deg "
            f"(validation) of {motion:.2f} deg motion; lag {tau + 2 * zeta / wn:.3f} s"
        )
    r, tau, lag, k, g_eff, d = fit_vertical(t, tr[:, 4], tr[:, 13])
    print(
        f"thrust: delay {tau * 1e3:.0f} ms, lag {lag * 1e3:.0f} ms, {k:.2f} m/s^2 per unit "
        f"(hover {g_eff / k:.3f}), g_eff {g_eff:.2f}, drag {d:.2f} /s; rms {r:.3f} m/s^2"
    )


if __name__ == "__main__":
    main()
