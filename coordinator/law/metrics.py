"""Formation figures from positions: per-vehicle, per-edge and centroid errors (pure numpy).

Positions are in the paper's horizontal axes (x north, y east), metres, shape ``(..., N, 2)``;
``w`` are the graph's centroid weights (uniform for balanced graphs) and ``s`` the formation's
slots. With the weighted centroid ``x_cm = sum_i w_i x_i`` and slots re-centred so that
``sum_i w_i s_i = 0``:

- vehicle error ``||(x_i - x_cm) - s_i||``;
- edge error ``||(x_i - x_j) - (s_i - s_j)||`` for each edge (i receives from j);
- centroid error ``||x_cm - x^d||``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def weighted_centroid(pos_m: ArrayLike, weights: ArrayLike) -> FloatArray:
    """``sum_i w_i x_i`` over the agent axis (``(..., N, D)`` -> ``(..., D)``)."""
    w = np.asarray(weights, dtype=float)
    x_cm: FloatArray = np.einsum("i,...ik->...k", w, np.asarray(pos_m, float))
    return x_cm


def formation_errors(pos_m: ArrayLike, slots_m: ArrayLike, weights: ArrayLike) -> FloatArray:
    """Per-vehicle formation error ``||(x_i - x_cm) - s_i||``, ``(..., N)``; the slots are taken
    about their own weighted centroid, and may be ``(N, 2)`` or one set per sample
    ``(..., N, 2)`` (a formation that changes during the run)."""
    x = np.asarray(pos_m, dtype=float)[..., :2]
    w = np.asarray(weights, dtype=float)
    s = np.asarray(slots_m, dtype=float)
    s = s - weighted_centroid(s, w)[..., None, :]
    x_cm = weighted_centroid(x, w)
    err: FloatArray = np.linalg.norm(x - x_cm[..., None, :] - s, axis=-1)
    return err


def edge_errors(
    pos_m: ArrayLike, slots_m: ArrayLike, edges: Sequence[tuple[int, int]]
) -> FloatArray:
    """``||(x_i - x_j) - (s_i - s_j)||`` per edge, ``(..., E)``."""
    x = np.asarray(pos_m, dtype=float)[..., :2]
    s = np.asarray(slots_m, dtype=float)
    if not edges:
        return np.zeros((*x.shape[:-2], 0))
    i, j = (np.array(k) for k in zip(*edges, strict=True))
    err: FloatArray = np.linalg.norm((x[..., i, :] - x[..., j, :]) - (s[i] - s[j]), axis=-1)
    return err


def centroid_errors(pos_m: ArrayLike, ref_pos_m: ArrayLike, weights: ArrayLike) -> FloatArray:
    """``||x_cm - x^d||`` for ``pos_m`` ``(T, ..., N, 2)`` and ``ref_pos_m`` ``(T, 2)``."""
    x_cm = weighted_centroid(np.asarray(pos_m, dtype=float)[..., :2], weights)
    ref = np.asarray(ref_pos_m, dtype=float)
    ref = ref.reshape(ref.shape[:1] + (1,) * (x_cm.ndim - 2) + (2,))
    err: FloatArray = np.linalg.norm(x_cm - ref, axis=-1)
    return err


def tilt_rad(euler_rad: ArrayLike) -> FloatArray:
    """Tilt of the body z axis from the vertical, ``arccos(cos(roll) cos(pitch))`` (ZYX Euler
    angles ``(..., 3)`` -> ``(...)``, radians; yaw does not enter)."""
    e = np.asarray(euler_rad, dtype=float)
    tilt: FloatArray = np.arccos(np.clip(np.cos(e[..., 0]) * np.cos(e[..., 1]), -1.0, 1.0))
    return tilt


def min_distances(pos_m: ArrayLike) -> FloatArray:
    """Smallest distance between two vehicles, ``(...)`` for ``pos_m`` ``(..., N, D)``."""
    x = np.asarray(pos_m, dtype=float)
    n = x.shape[-2]
    if n < 2:
        return np.full(x.shape[:-2], np.inf)
    i, j = np.triu_indices(n, 1)
    d: FloatArray = np.min(np.linalg.norm(x[..., i, :] - x[..., j, :], axis=-1), axis=-1)
    return d
