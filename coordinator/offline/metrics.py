"""Per-phase figures of a trajectory and their table (pure: arrays in, numbers out; the networked
demo uses them too). The formation figures themselves are :mod:`coordinator.law.metrics`."""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from coordinator.law.metrics import centroid_errors, formation_errors, min_distances
from coordinator.offline.core import FORMED_M


@dataclass(frozen=True)
class PhaseMetrics:
    """Figures of one phase (floats, or arrays over the batch). Times from the phase start (s).

    ``time_to_formation_s``: first time after which the swarm's formation error (max over
    vehicles) stays below the threshold to the phase end (NaN: never). Errors in metres, tilt in
    radians; ``final_centroid_m`` is the centroid error at the phase's last sample.
    """

    label: str
    t_start_s: float
    t_end_s: float
    time_to_formation_s: Any
    rms_formation_m: Any
    max_formation_m: Any
    rms_centroid_m: Any
    max_centroid_m: Any
    final_centroid_m: Any
    max_tilt_rad: Any
    min_distance_m: Any


def phase_metrics(
    t_s: ArrayLike,
    pos_m: ArrayLike,
    ref_pos_m: ArrayLike,
    slots_m: ArrayLike,
    weights: ArrayLike,
    phases: Sequence[tuple[str, float, float]],
    tilt_rad: ArrayLike | None = None,
    formed_m: float = FORMED_M,
    *,
    formation_err_m: ArrayLike | None = None,
    centroid_err_m: ArrayLike | None = None,
) -> list[PhaseMetrics]:
    """Per-phase figures from time series.

    ``t_s`` ``(T,)``; ``pos_m`` ``(T, [B,] N, D)`` with the horizontal (paper/NED x, y) first and
    optionally a third column used for the distances; ``ref_pos_m`` ``(T, 2)``; ``tilt_rad``
    ``(T, [B,] N)`` (total tilt ``acos(cos roll cos pitch)``), optional. The swarm's formation
    error is the max over vehicles; RMS is over time. ``formation_err_m`` ``(T, [B,] N)`` and
    ``centroid_err_m`` ``(T, [B])``, when given, replace the errors computed from fixed slots and
    weights (a mission whose formation or graph changes records them as it flies).
    """
    t = np.asarray(t_s, dtype=float)
    pos = np.asarray(pos_m, dtype=float)
    form = (
        formation_errors(pos, slots_m, weights)
        if formation_err_m is None
        else np.asarray(formation_err_m, dtype=float)
    ).max(axis=-1)  # (T, [B])
    cm = (
        centroid_errors(pos, ref_pos_m, weights)
        if centroid_err_m is None
        else np.asarray(centroid_err_m, dtype=float)
    )
    dist = min_distances(pos)
    tilt = None if tilt_rad is None else np.asarray(tilt_rad, dtype=float).max(axis=-1)
    out: list[PhaseMetrics] = []
    for label, t0, t1 in phases:
        sel = (
            (t >= t0 - 1e-9) & (t <= t1 + 1e-9)
            if t1 == phases[-1][2]
            else (t >= t0 - 1e-9) & (t < t1 - 1e-9)
        )
        if not sel.any():
            continue
        tt, f, c = t[sel], form[sel], cm[sel]
        bad = f >= formed_m  # (Tp, [B])
        any_bad = bad.any(axis=0)
        last_bad = np.where(any_bad, len(tt) - 1 - np.argmax(bad[::-1], axis=0), -1)
        after = np.minimum(last_bad + 1, len(tt) - 1)
        ttf = np.where(last_bad == len(tt) - 1, np.nan, np.where(any_bad, tt[after] - t0, 0.0))
        out.append(
            PhaseMetrics(
                label=label,
                t_start_s=float(t0),
                t_end_s=float(t1),
                time_to_formation_s=_scalar(ttf),
                rms_formation_m=_scalar(np.sqrt(np.mean(f**2, axis=0))),
                max_formation_m=_scalar(f.max(axis=0)),
                rms_centroid_m=_scalar(np.sqrt(_nan_reduce(np.nanmean, c**2))),
                max_centroid_m=_scalar(_nan_reduce(np.nanmax, c)),
                final_centroid_m=_scalar(c[-1]),
                max_tilt_rad=_scalar(tilt[sel].max(axis=0)) if tilt is not None else math.nan,
                min_distance_m=_scalar(dist[sel].min(axis=0)),
            )
        )
    return out


def _nan_reduce(fn: Any, a: np.ndarray) -> Any:
    """``fn(a, axis=0)`` over the samples that are not NaN: a networked recording has no
    reference (NaN centroid error) in the samples taken between the mission clock's start and the
    first step that sets one, a few tens of milliseconds; all NaN gives NaN, quietly."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return fn(a, axis=0)


def _scalar(a: Any) -> Any:
    a = np.asarray(a, dtype=float)
    return float(a) if a.ndim == 0 else a


def format_table(metrics: Sequence[PhaseMetrics]) -> str:
    """A plain-text table (one row per phase; errors in cm, tilt in degrees)."""
    head = (
        f"{'phase':<20} {'t0 s':>6} {'t1 s':>6} {'formed s':>9} {'form rms':>9} {'form max':>9}"
        f" {'cm rms':>8} {'cm max':>8} {'cm end':>8} {'tilt max':>9} {'d min':>7}"
    )
    units = (
        f"{'':<20} {'':>6} {'':>6} {'(<5 cm)':>9} {'cm':>9} {'cm':>9} {'cm':>8} {'cm':>8}"
        f" {'cm':>8} {'deg':>9} {'m':>7}"
    )
    rows = [head, units]
    for m in metrics:
        ttf = "never" if not np.isfinite(m.time_to_formation_s) else f"{m.time_to_formation_s:.2f}"
        rows.append(
            f"{m.label[:20]:<20} {m.t_start_s:6.1f} {m.t_end_s:6.1f} {ttf:>9}"
            f" {100 * m.rms_formation_m:9.2f} {100 * m.max_formation_m:9.2f}"
            f" {100 * m.rms_centroid_m:8.2f} {100 * m.max_centroid_m:8.2f}"
            f" {100 * m.final_centroid_m:8.2f} {math.degrees(m.max_tilt_rad):9.2f}"
            f" {m.min_distance_m:7.3f}"
        )
    return "\n".join(rows)
