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
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from coordinator.law import laws
from coordinator.law.formation import Formation
from coordinator.law.graph import Graph
from coordinator.law.outer import OuterGains
from coordinator.law.reference import RefSample
from coordinator.runtime.batch import derived


@dataclass(frozen=True)
class LawSettings:
    """Which law flies and its numbers (the same for every agent of a swarm)."""

    kind: str  # "A" or "B"
    a: laws.LawAGains
    b: laws.LawBGains
    inner: laws.InnerLoop
    outer: OuterGains
    altitude_m: float
    g_mps2: float = 9.81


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
        return derived(self).weights

    def slots_m(self, now_s: float) -> np.ndarray:
        """The slots (N, 2) at ``now_s`` (read-only), centred on the graph's weighted centroid,
        along the transition in the module docstring."""
        return derived(self).slots_m(now_s)

    def ref_sample(self, now_s: float) -> RefSample | None:
        if self.reference is None or self.ref_t0_s is None:
            return None
        return self.reference(now_s - self.ref_t0_s)
