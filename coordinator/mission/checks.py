"""The checks of mission steps that need the swarm: its graph, its law's gains, its fence.

Each raises :class:`StepError` ``(step, field, reason)``. The steps
(:mod:`coordinator.mission.steps`) call them from their ``check`` methods.
"""

from __future__ import annotations

import numpy as np

from coordinator.config import FenceConfig, SwarmConfig
from coordinator.errors import FormupError, GainError
from coordinator.law.graph import Graph
from coordinator.law.law_b import check_law_b_stability


class StepError(FormupError):
    """A step is malformed or does not fit the swarm: ``step`` (its command name), ``field``
    (dotted, e.g. ``reference.period_s``; ``""`` for the step as a whole) and ``reason``."""

    def __init__(self, step: str, field: str, reason: str) -> None:
        self.step = step
        self.field = field
        self.reason = reason
        super().__init__(f"{step}{'.' + field if field else ''}: {reason}")


def graph_checks(swarm: SwarmConfig, field: str, command: str) -> Graph:
    """The swarm's graph, built and checked (the leader reaches everyone, centroid weights)."""
    try:
        g = swarm.build_graph()
        g.centroid_weights()
    except FormupError as exc:
        raise StepError(command, field, str(exc)) from None
    return g


def law_checks(swarm: SwarmConfig, g: Graph, command: str, field: str) -> None:
    """Law A's condition (8) on graph ``g`` and, when law B flies, its stability."""
    try:
        swarm.law.a.validate(swarm.law.inner, laplacian_eigs=np.linalg.eigvals(g.laplacian()))
    except GainError as exc:
        raise StepError(command, field or f"gains.{exc.gain}", exc.reason) from None
    if swarm.law.kind == "B":
        try:
            check_law_b_stability(g, swarm.law.b)
        except FormupError as exc:
            raise StepError(command, field or "gains", str(exc)) from None


def fence_check(
    command: str, field: str, ref_points_m: np.ndarray, slots_m: np.ndarray, fence: FenceConfig
) -> None:
    """Every vehicle's target ``x^d + s_i`` (reference points ``(P, 2)``, slots ``(N, 2)``, m)
    within ``fence.radius_m`` of the origin."""
    pts = ref_points_m[:, None, :] + slots_m[None, :, :]
    worst = float(np.hypot(pts[..., 0], pts[..., 1]).max())
    if worst > fence.radius_m:
        raise StepError(
            command,
            field,
            f"a vehicle would fly {worst:.2f} m from the origin, beyond the fence radius "
            f"{fence.radius_m:g} m",
        )


def altitude_check(command: str, field: str, altitude_m: float, fence: FenceConfig) -> None:
    """``altitude_m`` inside the fence's band."""
    if not fence.altitude_min_m <= altitude_m <= fence.altitude_max_m:
        raise StepError(
            command,
            field,
            f"{altitude_m:g} m is outside the fence "
            f"[{fence.altitude_min_m:g}, {fence.altitude_max_m:g}] m",
        )
