"""The offline runner's shared types: its error, the trajectory it returns, the formed threshold."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coordinator.errors import FormupError
from coordinator.law.metrics import centroid_errors, formation_errors

FloatArray = NDArray[np.float64]

FORMED_M = 0.05  # formation error below which the swarm counts as formed


class OfflineError(FormupError):
    """The offline runner cannot fly the requested combination (e.g. bad rates)."""


@dataclass(frozen=True)
class Trajectory:
    """Time series at the law rate. Shapes: ``T`` samples, optional batch ``B``, ``N`` vehicles.

    ``pos_ned_m``/``vel_ned_mps``/``euler_rad`` ``(T, [B,] N, 3)``; ``ref_pos_m``/``ref_vel_mps``
    ``(T, 2)`` (paper axes); ``acc_cmd_mps2`` ``(T, [B,] N, 2)``; ``thrust_norm`` ``(T, [B,] N)``.
    """

    t_s: FloatArray
    pos_ned_m: FloatArray
    vel_ned_mps: FloatArray
    euler_rad: FloatArray
    ref_pos_m: FloatArray
    ref_vel_mps: FloatArray
    acc_cmd_mps2: FloatArray
    thrust_norm: FloatArray
    slots_m: FloatArray
    weights: FloatArray
    phases: tuple[tuple[str, float, float], ...]
    meta: dict[str, Any] = field(default_factory=dict)

    def formation_error_m(self) -> FloatArray:
        """``(T, [B,] N)``: ``||(x_i - x_cm) - s_i||`` (horizontal)."""
        return formation_errors(self.pos_ned_m[..., :2], self.slots_m, self.weights)

    def centroid_error_m(self) -> FloatArray:
        """``(T, [B])``: ``||x_cm - x^d||`` (horizontal)."""
        return centroid_errors(self.pos_ned_m[..., :2], self.ref_pos_m, self.weights)
