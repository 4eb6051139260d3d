"""The elementwise primitives of the control kernel, bound to Python floats or to numpy arrays.

The kernel (:mod:`coordinator.law.kernel`) and the functions it composes (the laws' terms in
:mod:`coordinator.law.terms`, the outer loop in :mod:`coordinator.law.outer`, the quaternion in
:mod:`coordinator.law.frames`) are written once, per paper axis, on values that are either Python
floats (one agent) or numpy arrays of any shape (k agents, or a batch of swarms): Python's
operators ``+ - * /`` serve both, and the few functions they need come from an :class:`Ops`,
:data:`FLOATS` (``math``) or :data:`ARRAYS` (numpy). On floats one agent's cycle costs the
interpreter's few microseconds; on arrays numpy's fixed cost per call is shared by k agents.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from coordinator.law.saturation import clamp_array, clamp_float, sat_array, sat_float

__all__ = ["ARRAYS", "FLOATS", "Ops", "ops_of"]

_F = Callable[..., Any]


@dataclass(frozen=True)
class Ops:
    """``tan``, ``atan``, ``cos``, ``sin``, ``sqrt``; ``sat(s, bound)`` the linear saturation
    (:mod:`coordinator.law.saturation`) for a validated scalar bound, ``clamp(s, lo, hi)`` its
    asymmetric form; ``lo``/``hi`` the elementwise minimum/maximum of two values; ``inside(s,
    bound)`` 1.0 where ``|s| < bound`` and 0.0 elsewhere (the integral action's gate)."""

    tan: _F
    atan: _F
    cos: _F
    sin: _F
    sqrt: _F
    sat: _F
    clamp: _F
    lo: _F
    hi: _F
    inside: _F


def _inside_float(s: float, bound: float) -> float:
    return 1.0 if -bound < s < bound else 0.0


def _inside_array(s: Any, bound: Any) -> Any:
    return (np.abs(s) < bound).astype(float)


FLOATS = Ops(
    math.tan, math.atan, math.cos, math.sin, math.sqrt, sat_float, clamp_float, min, max,
    _inside_float,
)  # fmt: skip
ARRAYS = Ops(
    np.tan, np.arctan, np.cos, np.sin, np.sqrt, sat_array, clamp_array, np.minimum, np.maximum,
    _inside_array,
)  # fmt: skip


def ops_of(value: object) -> Ops:
    """:data:`FLOATS` for a Python float or int, else :data:`ARRAYS`."""
    return FLOATS if isinstance(value, (float, int)) else ARRAYS
