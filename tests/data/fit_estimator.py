"""Fit the estimator-error model of :mod:`vehiclesim.estimator` to a recorded trace.

    python tests/data/fit_estimator.py tests/data/px4_sitl_estimator.npz

The trace (``px4_floor.py --out``) holds, per vehicle, the estimate and the simulator's truth of
position and velocity at 50 Hz. Per axis (north, east, down), pooled over the vehicles, with each
vehicle's mean error (its frame offset) removed:

- the position error ``e_p`` as a second-order Gauss-Markov process (a damped oscillator driven
  by white noise, ``e_p'' + 2 zeta wn e_p' + wn^2 e_p = w``): ``sigma_p`` its RMS; ``wn`` and
  ``zeta`` by least squares of its autocorrelation ``exp(-zeta wn t) (cos(wd t) + zeta wn / wd
  sin(wd t))``, ``wd = wn sqrt(1 - zeta^2)``, over lags 0-15 s;
- the velocity error ``e_v = e_p' + b``: ``b`` a first-order Gauss-Markov process, its RMS from
  ``var(e_v) - wn^2 sigma_p^2`` (``e_p'``'s variance in the model), its correlation time ``tau_b``
  from the 1/e lag of ``e_v``'s autocorrelation.

Prints each fitted number and the checks: the 1/e lag of ``e_p``, the correlation between the
1 s-smoothed derivative of ``e_p`` and ``e_v`` (the model's: ``wn sigma_p / sigma_v``), and the
RMS of ``e_p``'s 50 Hz increments (a first-order process of the same 1/e lag would have
``sigma_p sqrt(2 dt / tau)``).
"""

from __future__ import annotations

import sys

import numpy as np

DT_S = 0.02
AXES = ("north", "east", "down")


def acf(x: np.ndarray, lags: int) -> np.ndarray:
    """Autocorrelation of the columns of ``x`` (T, K) at lags 0..lags-1, pooled over K."""
    x = x - x.mean(axis=0)
    v = np.mean(x * x)
    return np.array([np.mean(x[: len(x) - k] * x[k:]) / v for k in range(lags)])


def osc_acf(t: np.ndarray, wn: float, zeta: float) -> np.ndarray:
    """Autocorrelation of the stationary damped oscillator (zeta < 1)."""
    wd = wn * np.sqrt(max(1.0 - zeta**2, 1e-9))
    return np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta * wn / wd * np.sin(wd * t))


def fit_osc(a: np.ndarray) -> tuple[float, float, float]:
    """(wn rad/s, zeta, rms residual) of the oscillator's autocorrelation fitted to ``a``."""
    t = np.arange(len(a)) * DT_S
    best = (np.inf, 0.0, 0.0)
    for wn in np.geomspace(0.05, 10.0, 200):
        for zeta in np.linspace(0.05, 0.99, 95):
            r = float(np.sqrt(np.mean((osc_acf(t, wn, zeta) - a) ** 2)))
            if r < best[0]:
                best = (r, wn, zeta)
    return best[1], best[2], best[0]


def main() -> None:
    d = np.load(sys.argv[1])
    est = d["est"].astype(float) / 1000.0
    tru = d["truth"].astype(float) / 1000.0
    e = est - tru
    e -= e.mean(axis=0)
    print(f"{len(d['t_s'])} samples at {DT_S * 1e3:.0f} ms, {e.shape[1]} vehicles")
    kern = np.ones(50) / 50
    for ax, name in enumerate(AXES):
        ep, ev = e[:, :, ax], e[:, :, 3 + ax]
        sp = float(np.sqrt(np.mean(ep**2)))
        sv = float(np.sqrt(np.mean(ev**2)))
        a = acf(ep, int(15.0 / DT_S))
        wn, zeta, res = fit_osc(a)
        sb = float(np.sqrt(max(sv**2 - (wn * sp) ** 2, 0.0)))
        av = acf(ev, int(15.0 / DT_S))
        tau_b = float(np.argmax(av < np.exp(-1.0)) * DT_S)
        lag_p = float(np.argmax(a < np.exp(-1.0)) * DT_S)
        per = [float(np.sqrt(np.mean(ep[:, i] ** 2))) for i in range(ep.shape[1])]
        corr = np.mean(
            [
                np.corrcoef(
                    np.gradient(np.convolve(ep[:, i], kern, "same"), DT_S)[100:-100],
                    np.convolve(ev[:, i], kern, "same")[100:-100],
                )[0, 1]
                for i in range(ep.shape[1])
            ]
        )
        inc = float(np.sqrt(np.mean(np.diff(ep, axis=0) ** 2)))
        print(
            f"{name:5s}: sigma_p {sp * 100:.1f} cm (per vehicle "
            + " ".join(f"{p * 100:.1f}" for p in per)
            + f"), wn {wn:.3f} rad/s, zeta {zeta:.2f} (acf residual {res:.3f}); 1/e lag "
            f"{lag_p:.2f} s; sigma_v {sv * 100:.1f} cm/s, b: sigma {sb * 100:.1f} cm/s, tau "
            f"{tau_b:.2f} s; corr(e_p', e_v) {corr:.2f} (model {wn * sp / sv:.2f}); 50 Hz "
            f"increments {inc * 1e3:.2f} mm (first order: "
            f"{sp * np.sqrt(2 * DT_S / max(lag_p, DT_S)) * 1e3:.2f})"
        )


if __name__ == "__main__":
    main()
