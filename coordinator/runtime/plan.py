"""The swarm's plan: what every agent of a process flies right now, changed by mission steps.

A plan holds the communication graph, the formation (with a bounded transition between two
formations), the law and its gains, the leader, the leader's reference and the altitude. Agents
read it every cycle; each change bumps :attr:`Plan.version` so that what an agent derives from it
(neighbours, parent tree, centroid weights) is recomputed once per change, not per cycle.

Formation transition: a reshape over ``T`` seconds starting at ``t0`` moves every slot along the
straight line between its old and new position, ``s(t) = s_old + clip((t - t0) / T, 0, 1)
(s_new - s_old)``, so no slot moves faster than ``|s_new - s_old| / T``.

Reference: ``reference(t - ref_t0_s)`` in the leader's clock; None means "no reference": the
leader then applies no centroid pull and the formation holds where its centroid is.

Derived numbers: ``Graph.centroid_weights()`` (reachability from every agent: about N^3 list
operations) cannot run once per agent per cycle. :meth:`Plan.derived` computes the weights, the
parent tree and the centred slots of both formations once per :attr:`Plan.version` and keeps
them on the plan (:class:`PlanDerived`); every agent of the process reads the same object.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from coordinator.law.formation import Formation
from coordinator.law.graph import Graph
from coordinator.law.kernel import LawSettings
from coordinator.law.reference import RefSample

__all__ = ["LawSettings", "Plan", "PlanDerived", "derived"]


@dataclass(frozen=True)
class PlanDerived:
    """Numbers of one plan version: centroid weights ``(N,)``, parent tree, slots (read-only).

    ``new_m``/``old_m`` are the two formations' slots ``(N, 2)`` centred on the weighted centroid
    (``old_m`` None without a transition running).
    """

    version: int
    weights: np.ndarray
    parent: tuple[int, ...]
    new_m: np.ndarray
    old_m: np.ndarray | None
    transition_t0_s: float
    transition_s: float

    def slots_m(self, now_s: float) -> np.ndarray:
        """The slots (N, 2) at ``now_s`` along the transition (read-only arrays)."""
        if self.old_m is None:
            return self.new_m
        a = min(1.0, max(0.0, (now_s - self.transition_t0_s) / self.transition_s))
        if a >= 1.0:
            return self.new_m
        return self.old_m + a * (self.new_m - self.old_m)

    def slots_list(self, now_s: float) -> list[list[float]]:
        """The slots as Python floats (an agent's gather reads a few of them)."""
        if self.old_m is None:
            return self._new_list  # type: ignore[attr-defined]
        return self.slots_m(now_s).tolist()

    def __post_init__(self) -> None:
        object.__setattr__(self, "_new_list", self.new_m.tolist())


@dataclass
class Plan:
    """Mutable, owned by the supervisor; agents only read it."""

    graph: Graph
    formation: Formation
    settings: LawSettings
    reference: Callable[[float], RefSample] | None = None
    ref_t0_s: float | None = None
    version: int = 0
    previous_formation: Formation | None = None
    transition_t0_s: float = 0.0
    transition_s: float = 0.0
    _derived: PlanDerived | None = field(default=None, init=False, repr=False, compare=False)

    def derived(self) -> PlanDerived:
        """The :class:`PlanDerived` of the current version (computed once per version)."""
        d = self._derived
        if d is not None and d.version == self.version:
            return d
        w = np.array(self.graph.centroid_weights(), dtype=float)
        new = np.array(self.formation.centred(w).slots_m, dtype=float)
        old = None
        if self.previous_formation is not None and self.transition_s > 0.0:
            old = np.array(self.previous_formation.centred(w).slots_m, dtype=float)
        for arr in (w, new, old):  # shared by every agent: read-only
            if arr is not None:
                arr.setflags(write=False)
        d = PlanDerived(
            self.version,
            w,
            tuple(self.graph.parent_tree()),
            new,
            old,
            self.transition_t0_s,
            self.transition_s,
        )
        self._derived = d
        return d

    def bump(self) -> None:
        self.version += 1

    def set_graph(self, graph: Graph) -> None:
        graph.validate()
        self.graph = graph
        self.bump()

    def set_leader(self, index: int) -> None:
        from coordinator.law import graph as graph_mod

        g = self.graph
        self.graph = graph_mod.Graph(g.n, g.neighbours, index, g.name)
        self.graph.validate()
        self.bump()

    def set_formation(self, formation: Formation, now_s: float, transition_s: float) -> None:
        """Reshape to ``formation`` over ``transition_s`` seconds (0: at once)."""
        self.previous_formation = Formation(self.slots_m(now_s))
        self.formation = formation
        self.transition_t0_s = now_s
        self.transition_s = max(0.0, transition_s)
        self.bump()

    def set_reference(self, reference: Callable[[float], RefSample] | None, t0_s: float) -> None:
        self.reference = reference
        self.ref_t0_s = t0_s
        self.bump()

    def set_settings(self, settings: LawSettings) -> None:
        """A new law, gains or altitude (validated by the caller)."""
        self.settings = settings
        self.bump()

    def weights(self) -> np.ndarray:
        """The graph's centroid weights (read-only), computed once per plan version."""
        return self.derived().weights

    def slots_m(self, now_s: float) -> np.ndarray:
        """The slots (N, 2) at ``now_s`` (read-only), centred on the graph's weighted centroid,
        along the transition in the module docstring."""
        return self.derived().slots_m(now_s)

    def ref_sample(self, now_s: float) -> RefSample | None:
        if self.reference is None or self.ref_t0_s is None:
            return None
        return self.reference(now_s - self.ref_t0_s)


def derived(plan: Plan) -> PlanDerived:
    """``plan.derived()``."""
    return plan.derived()
