r"""What the paper's two laws share over a whole swarm: the graph and reference sample they read,
their output, the neighbour sums, the formation slots about the centroid, tilt from acceleration.

Both laws are pure functions of the swarm's horizontal state (positions ``pos_m`` and velocities
``vel_mps``, shape ``(..., N, 2)``; any leading batch axes broadcast) and of the centroid
reference sample (``pos_m``, ``vel_mps``, ``acc_mps2``, shape ``(2,)`` or ``(..., 2)``). They
return a :class:`LawOutput` whose ``acc_cmd_mps2`` is the horizontal acceleration each vehicle
should fly, already inside the tilt bound ``g tan(tilt_max)``; :mod:`coordinator.law.outer`
turns it into an attitude target and a thrust.

Notation: ``s_i`` is vehicle i's formation slot (relative to the formation centroid), ``L`` the
graph Laplacian (``(L x)_i = sum_{j in N_i} (x_i - x_j)``), ``w`` the graph's centroid weights
(``w >= 0``, ``sum w = 1``, ``w^T L = 0``; uniform ``1/N`` for balanced graphs such as the chain
and the directed cycle), ``x_cm = w^T x`` the centroid, ``l`` the leader.

The terms of both laws, per paper axis on floats or arrays, are :mod:`coordinator.law.terms`;
one agent's cycle is :mod:`coordinator.law.kernel`; :class:`~coordinator.law.law_a.LawA` and
:class:`~coordinator.law.law_b.LawB` evaluate the same terms for a whole swarm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coordinator.errors import GraphError
from coordinator.law.gains import G_MPS2
from coordinator.law.ops import ARRAYS
from coordinator.law.outer import tilt_xy
from coordinator.law.terms import consensus

FloatArray = NDArray[np.float64]


class GraphLike(Protocol):
    @property
    def n(self) -> int: ...
    @property
    def leader(self) -> int: ...

    def laplacian(self) -> FloatArray: ...
    def centroid_weights(self) -> FloatArray: ...
    def parent_tree(self) -> tuple[int, ...]: ...


class RefLike(Protocol):
    @property
    def pos_m(self) -> Any: ...
    @property
    def vel_mps(self) -> Any: ...
    @property
    def acc_mps2(self) -> Any: ...


@dataclass(frozen=True)
class LawOutput:
    """One evaluation of a law for every vehicle (paper axes, shapes ``(..., N, 2)``).

    ``acc_cmd_mps2`` is within ``g tan(tilt_max)``; ``tilt_cmd_rad`` holds the world-frame
    (pitch-like, roll-like) targets for yaw = 0; ``consensus_err_m`` is ``e = L (x - s)``;
    ``xi`` and ``xi_dot`` are set by law B only.
    """

    acc_cmd_mps2: FloatArray
    tilt_cmd_rad: FloatArray
    consensus_err_m: FloatArray
    xi: FloatArray | None = None
    xi_dot: FloatArray | None = None


def lap_apply(lap: FloatArray, x: FloatArray) -> FloatArray:
    """``L x`` over the agent axis of ``x`` (``(..., N, 2)``)."""
    out: FloatArray = np.einsum("ij,...jk->...ik", lap, x)
    return out


def as_float(a: ArrayLike) -> FloatArray:
    return np.asarray(a, dtype=float)


def pair_xy(x: FloatArray, y: FloatArray) -> FloatArray:
    """Two per-axis arrays of one shape -> ``(..., 2)``."""
    out = np.empty((*np.shape(x), 2))
    out[..., 0], out[..., 1] = x, y
    return out


def tilt_from_acc(acc_mps2: ArrayLike, g_mps2: float = G_MPS2) -> FloatArray:
    """World-frame (pitch, roll) for yaw = 0 giving ``acc`` under the ZYX model: the outer loop's
    :func:`~coordinator.law.outer.tilt_xy` at yaw 0, unbounded (``pitch = -atan(a_x/g)``,
    ``roll = atan(a_y cos(pitch)/g)``)."""
    a = as_float(acc_mps2)
    roll, pitch = tilt_xy(ARRAYS, a[..., 0], a[..., 1], 0.0, math.pi / 2, g_mps2)
    return pair_xy(pitch, roll)


class Neighbours:
    """A graph's in-degrees and adjacency (``L = diag(deg) - A``): the swarm form of
    :func:`coordinator.law.terms.consensus`, ``(L q)_i = deg_i q_i - (A q)_i``."""

    def __init__(self, lap: FloatArray) -> None:
        self.deg = np.diag(lap).copy()[:, None]
        self.adj = np.diag(np.diag(lap)) - lap

    def differences(self, q: FloatArray) -> FloatArray:
        """``sum_{j in N_i} (q_i - q_j)`` for every agent, ``(..., N, 2)``."""
        out: FloatArray = consensus(self.deg, q, self.adj @ q)
        return out


def centred_slots(graph: GraphLike, formation: Any) -> tuple[FloatArray, FloatArray]:
    w = np.asarray(graph.centroid_weights(), dtype=float)
    slots = np.asarray(formation.slots_m, dtype=float)
    if slots.shape != (graph.n, 2):
        raise GraphError(f"formation has {slots.shape[0]} slots but the graph has {graph.n} agents")
    return w, slots - w @ slots  # centroid of the slots (weights w) at 0
