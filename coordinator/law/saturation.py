"""Saturation functions with explicit bounds, and the separated and nested forms.

A saturation ``sigma_M`` is any function with ``|sigma_M(s)| <= M`` and ``sigma_M(s) = s`` for
``|s| <= M``; formup uses the linear saturation ``sigma_M(s) = clip(s, -M, M)``.

Separated saturations (the paper's eqs. 3, 4, 11, 12)::

    u = -sum_i sigma_{M_i}(k_i x_i)

Nested saturations (Teel; Castillo et al. 2005)::

    u = -sigma_{M_n}(k_n x_n + sigma_{M_{n-1}}(k_{n-1} x_{n-1} + ...))

Condition (8) for the double integrator chi1' = chi2, chi2' = u with
``u = -sigma_{b2}(k2 chi2) - sigma_{b1}(k1 chi1)``: the velocity gain k2 and the position gain k1
must satisfy ``k2**2 >= 2 k1`` and the inner (velocity) level must exceed the outer one,
``M_b2 > M_b1``. Then after a finite time T2 neither saturation is active and the loop is the
linear u = -k1 chi1 - k2 chi2 (eq. 9).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coordinator.errors import GainError

FloatArray = NDArray[np.float64]


def sat(s: ArrayLike, bound: ArrayLike) -> FloatArray:
    """Linear saturation ``clip(s, -bound, bound)``; ``bound`` must be positive (broadcasts)."""
    b = np.asarray(bound, dtype=float)
    if np.any(~(b > 0)):
        raise ValueError(f"saturation bound must be positive, got {bound!r}")
    out: FloatArray = np.clip(np.asarray(s, dtype=float), -b, b)
    return out


def sat_array(s: ArrayLike, bound: float) -> FloatArray:
    """:func:`sat` for a scalar ``bound`` (a gain's level): the same clip, bit for bit, with a
    scalar check instead of an array one (the control kernel calls it several times a cycle)."""
    if not bound > 0:
        raise ValueError(f"saturation bound must be positive, got {bound!r}")
    return np.minimum(np.maximum(s, -bound), bound)


def sat_float(s: float, bound: float) -> float:
    """:func:`sat_array` on one Python float (the control kernel's per-agent form): the same
    value, NaN passed through, by comparisons (cheaper than ``min(max())`` on floats)."""
    return -bound if s < -bound else (bound if s > bound else s)


def clamp_array(s: ArrayLike, lo: float, hi: float) -> FloatArray:
    """``clip(s, lo, hi)`` for scalar bounds ``lo <= hi`` (an asymmetric saturation)."""
    return np.minimum(np.maximum(s, lo), hi)


def clamp_float(s: float, lo: float, hi: float) -> float:
    """:func:`clamp_array` on one Python float (same value, NaN passed through)."""
    return lo if s < lo else (hi if s > hi else s)


def separated(
    states: Sequence[ArrayLike], gains: Sequence[float], bounds: Sequence[float]
) -> FloatArray:
    """``-sum_i sigma_{M_i}(k_i x_i)``: the separated-saturation feedback (eqs. 3, 4, 11, 12)."""
    if not len(states) == len(gains) == len(bounds):
        raise ValueError("states, gains and bounds must have the same length")
    total = np.zeros(np.broadcast_shapes(*(np.shape(x) for x in states)))
    for x, k, m in zip(states, gains, bounds, strict=True):
        total = total - sat(k * np.asarray(x, dtype=float), m)
    return total


def nested(
    states: Sequence[ArrayLike], gains: Sequence[float], bounds: Sequence[float]
) -> FloatArray:
    """``-sigma_{M_n}(k_n x_n + sigma_{M_{n-1}}(... + sigma_{M_1}(k_1 x_1)))``.

    ``states[0]`` is the outermost variable (position) and ``states[-1]`` the innermost (rate),
    as in :func:`separated`; the saturation of ``states[-1]`` is applied last.
    """
    if not len(states) == len(gains) == len(bounds):
        raise ValueError("states, gains and bounds must have the same length")
    acc: FloatArray = np.zeros(np.broadcast_shapes(*(np.shape(x) for x in states)))
    for x, k, m in zip(states, gains, bounds, strict=True):
        acc = sat(k * np.asarray(x, dtype=float) + acc, m)
    return -acc


def check_pair(
    k_pos: float,
    k_vel: float,
    m_pos: float,
    m_vel: float,
    names: tuple[str, str, str, str] = ("k_pos", "k_vel", "m_pos", "m_vel"),
) -> None:
    """Raise :class:`GainError` naming the gain when condition (8) or ``M_vel > M_pos`` fails.

    ``names`` are the names of (k_pos, k_vel, m_pos, m_vel) as the caller's configuration spells
    them, so the error names the field the user must change.
    """
    for name, value in zip(names, (k_pos, k_vel, m_pos, m_vel), strict=True):
        if not (np.isfinite(value) and value > 0):
            raise GainError(name, f"must be a positive finite number, got {value!r}")
    if k_vel**2 < 2.0 * k_pos:
        raise GainError(
            names[1],
            f"condition (8) needs {names[1]}**2 >= 2 {names[0]}: "
            f"{k_vel:g}**2 = {k_vel**2:g} < {2.0 * k_pos:g}",
        )
    if m_vel <= m_pos:
        raise GainError(
            names[3], f"saturation levels need {names[3]} > {names[2]}: {m_vel:g} <= {m_pos:g}"
        )
