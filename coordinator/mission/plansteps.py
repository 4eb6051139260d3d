"""The plan changes: form, topology, law, leader (every process applies them to its plan)."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any, ClassVar, Self

import numpy as np
from numpy.typing import ArrayLike

from coordinator.config import (
    GRAPH_KINDS,
    LAW_KINDS,
    SHAPES,
    FormationConfig,
    GraphConfig,
    SwarmConfig,
    make_graph,
)
from coordinator.errors import FormupError, GainError
from coordinator.law import formation as formation_mod
from coordinator.law import reference as ref_mod
from coordinator.law.gains import LawAGains, LawBGains, gain_range
from coordinator.law.law_b import check_law_b_stability
from coordinator.mission import checks
from coordinator.mission.base import PlanLike, Situation, StepBase, array_of, hold_here, is_int
from coordinator.mission.checks import StepError
from coordinator.mission.port import Ended, SwarmPort
from coordinator.tomlread import Table

#: the graph kinds a topology step names: the swarm file's
TOPOLOGY_KINDS = GRAPH_KINDS


@dataclass(frozen=True)
class Form(StepBase):
    """Fly the formation ``shape`` of size ``size_m`` (side, spacing or radius, as
    :func:`coordinator.law.formation.make`) rotated by ``rotation_deg`` (yaw sense).

    ``assignment[i]`` is the (0-based) slot of the shape that vehicle ``i + 1`` takes (a
    permutation; ``None``: vehicle i takes slot i). ``transition_s > 0`` moves the slots linearly
    from the old to the new ones over that time, ``s(t) = s_old + (t / T) (s_new - s_old)``, with
    the reference held; 0 switches at once.

    In a mission file the paper's form step keeps its meaning: ``duration_s`` (and optional
    ``centroid_m``, default [0, 0]) hold the formation (the swarm's, or the shape given) with the
    centroid reference at ``centroid_m`` for ``duration_s``: a Form when a shape is given, then
    a Track of a constant reference labelled ``form``.
    """

    kind: ClassVar[str] = "form"
    changes_plan: ClassVar[bool] = True
    shape: str
    size_m: float
    rotation_deg: float = 0.0
    assignment: tuple[int, ...] | None = None
    transition_s: float = 0.0
    label: str = ""

    @classmethod
    def parse(cls, t: Table, label: str) -> Self:
        shape = t.str("shape", choices=SHAPES)
        size_m = t.num("size_m", positive=True)
        rotation_deg = t.num("rotation_deg", 0.0)
        assignment: tuple[int, ...] | None = None
        if t.has("assignment") and t.data["assignment"] is not None:
            raw = array_of(t, "assignment")
            if not raw or not all(is_int(x) and x >= 0 for x in raw):
                raise t.error("assignment", f"expected an array of 0-based slot indices, got {raw}")
            if sorted(raw) != list(range(len(raw))):
                raise t.error("assignment", f"{raw} is not a permutation of 0..{len(raw) - 1}")
            assignment = tuple(int(x) for x in raw)
        else:
            t.raw("assignment", None)
        transition_s = t.num("transition_s", 0.0, min_value=0.0)
        return cls(shape, size_m, rotation_deg, assignment, transition_s, label)

    def args(self) -> dict[str, Any]:
        args: dict[str, Any] = {
            "shape": self.shape,
            "size_m": self.size_m,
            "rotation_deg": self.rotation_deg,
        }
        if self.assignment is not None:
            args["assignment"] = list(self.assignment)
        args["transition_s"] = self.transition_s
        return args

    @classmethod
    def file_commands(
        cls, where: str, t: Table, swarm: SwarmConfig
    ) -> list[tuple[str, dict[str, Any]]]:
        args = {key: v for key, v in t.data.items() if key != "kind"}
        if not ("duration_s" in args or "centroid_m" in args or "shape" not in args):
            return [(cls.kind, args)]
        # the paper's form: hold the formation with the centroid at centroid_m for duration_s
        ft = Table(args, t.path, where)
        duration = ft.num("duration_s", positive=True)
        centroid = list(ft.vec("centroid_m", 2, [0.0, 0.0]))
        label = ft.str("label", "form")
        out: list[tuple[str, dict[str, Any]]] = []
        if ft.has("shape"):
            form_args = {key: args[key] for key in args if key not in ("duration_s", "centroid_m")}
            form_args.setdefault("size_m", swarm.formation.size_m)
            out.append((cls.kind, form_args))
            for key in form_args:
                ft.raw(key, None)
        ft.done()
        ref = {"kind": "constant", "point_m": centroid}
        out.append(("track", {"reference": ref, "duration_s": duration, "label": label}))
        return out

    def describe(self) -> str:
        return self.label or f"form {self.shape}"

    def duration(self) -> float | None:
        return self.transition_s

    def formation(self, n: int) -> formation_mod.Formation:
        """The slots for ``n`` vehicles (slot ``assignment[i]`` to vehicle i)."""
        f = formation_mod.make(self.shape, n, self.size_m, math.radians(self.rotation_deg))
        if self.assignment is None:
            return f
        if len(self.assignment) != n or sorted(self.assignment) != list(range(n)):
            raise StepError(
                "form", "assignment", f"{list(self.assignment)} is not a permutation of 0..{n - 1}"
            )
        return formation_mod.Formation(np.asarray(f.slots_m)[list(self.assignment)])

    def check(self, at: Situation) -> None:
        n, cmd = at.swarm.n, self.kind
        if self.assignment is not None and len(self.assignment) != n:
            raise StepError(
                cmd, "assignment", f"has {len(self.assignment)} entries for {n} vehicles"
            )
        try:
            f = self.formation(n)
        except StepError:
            raise
        except FormupError as exc:
            fld = "size_m" if "size" in str(exc) or "spacing" in str(exc) else "shape"
            raise StepError(cmd, fld, str(exc)) from None
        sep = f.min_separation_m()
        if not sep > 1e-6:
            raise StepError(cmd, "size_m", f"two slots coincide (min separation {sep:.3g} m)")
        g = at.graph if at.graph is not None else checks.graph_checks(at.swarm, "shape", cmd)
        try:
            g.centroid_weights()
        except FormupError as exc:
            raise StepError(cmd, "shape", f"the graph cannot hold it: {exc}") from None
        start = np.asarray(at.start_m, float)[None]
        checks.fence_check(cmd, "size_m", start, np.asarray(f.slots_m), at.swarm.fence)

    def apply(self, swarm: SwarmConfig) -> SwarmConfig:
        """The formation becomes the shape (the assignment is the step's, not the swarm's)."""
        return replace(swarm, formation=FormationConfig(self.shape, self.size_m, self.rotation_deg))

    def apply_to_plan(self, plan: PlanLike, ids: list[str], now_s: float) -> None:
        plan.set_formation(self.formation(len(ids)), now_s, float(self.transition_s or 0.0))

    def reference_from(self, point_m: ArrayLike) -> ref_mod.Reference | None:
        return ref_mod.Constant(point_m)

    def begin(self, port: SwarmPort) -> Ended | None:
        port.apply(self)
        if not self.transition_s:
            return Ended()
        hold_here(port)
        return None


@dataclass(frozen=True)
class Topology(StepBase):
    """Change the communication graph: a named ``graph_kind`` (:func:`~.graph.make`) or
    ``"edges"`` with 1-based ``edges`` (i, j): i receives from j, ``directed`` or not. A file
    names the kind ``graph`` (``kind = "topology"`` + ``graph = "chain"``)."""

    kind: ClassVar[str] = "topology"
    changes_plan: ClassVar[bool] = True
    file_rename: ClassVar[tuple[str, str] | None] = ("graph", "kind")
    graph_kind: str
    edges: tuple[tuple[int, int], ...] = ()
    directed: bool = True
    label: str = ""

    @classmethod
    def parse(cls, t: Table, label: str) -> Self:
        kind = t.str("kind", choices=TOPOLOGY_KINDS)
        edges: tuple[tuple[int, int], ...] = ()
        directed = True
        if kind == "edges":
            raw = array_of(t, "edges")
            if not raw:
                raise t.error("edges", "expected a non-empty array of [i, j] pairs (1-based ids)")
            pairs = []
            for e in raw:
                if (
                    not isinstance(e, list | tuple)
                    or len(e) != 2
                    or not all(is_int(x) and x >= 1 for x in e)
                    or e[0] == e[1]
                ):
                    raise t.error("edges", f"expected [i, j] pairs of two different ids, got {e!r}")
                pairs.append((int(e[0]), int(e[1])))
            edges = tuple(pairs)
            directed = t.bool("directed", True)
        else:
            for key in ("edges", "directed"):
                if t.has(key) and t.data[key] not in ([], (), None, True):
                    raise t.error(key, f'only allowed with kind = "edges" (kind is {kind!r})')
                t.raw(key, None)
        return cls(kind, edges, directed, label)

    def args(self) -> dict[str, Any]:
        args: dict[str, Any] = {"kind": self.graph_kind}
        if self.graph_kind == "edges":
            args["edges"] = [list(e) for e in self.edges]
            args["directed"] = self.directed
        return args

    def describe(self) -> str:
        return self.label or f"topology {self.graph_kind}"

    def check(self, at: Situation) -> None:
        n = at.swarm.n
        if self.graph_kind == "edges":
            for e in self.edges:
                if not all(1 <= x <= n for x in e):
                    raise StepError(self.kind, "edges", f"edge {list(e)} names ids outside 1..{n}")
        new = self.apply(at.swarm)
        field = "edges" if self.graph_kind == "edges" else "kind"
        checks.law_checks(new, checks.graph_checks(new, field, self.kind), self.kind, "kind")

    def apply(self, swarm: SwarmConfig) -> SwarmConfig:
        graph = GraphConfig(self.graph_kind, swarm.graph.leader, self.edges, self.directed)
        return replace(swarm, graph=graph)

    def apply_to_plan(self, plan: PlanLike, ids: list[str], now_s: float) -> None:
        g = make_graph(self.graph_kind, len(ids), plan.graph.leader, self.edges, self.directed)
        if plan.settings.kind == "B":
            check_law_b_stability(g, plan.settings.b)
        plan.set_graph(g)

    def begin(self, port: SwarmPort) -> Ended | None:
        port.apply(self)
        return Ended()


@dataclass(frozen=True)
class SetLaw(StepBase):
    """Fly law ``law_kind`` ("A" or "B") with ``gains`` overriding fields of the swarm's current
    :class:`~coordinator.law.gains.LawAGains` / :class:`~coordinator.law.gains.LawBGains`. A file
    names the kind ``law`` (``kind = "law"`` + ``law = "B"`` + ``[step.gains]``)."""

    kind: ClassVar[str] = "law"
    changes_plan: ClassVar[bool] = True
    file_rename: ClassVar[tuple[str, str] | None] = ("law", "kind")
    law_kind: str
    gains: tuple[tuple[str, float], ...] = ()
    label: str = ""

    @classmethod
    def parse(cls, t: Table, label: str) -> Self:
        kind = t.str("kind", choices=LAW_KINDS)
        gains_cls = LawAGains if kind == "A" else LawBGains
        gt = t.table("gains", {})
        names = [f.name for f in fields(gains_cls)]
        gains = tuple((k, gt.num(k, **gain_range(k))) for k in names if gt.has(k))
        gt.done()
        return cls(kind, gains, label)

    def args(self) -> dict[str, Any]:
        return {"kind": self.law_kind, "gains": dict(self.gains)}

    def describe(self) -> str:
        return self.label or f"law {self.law_kind}"

    def _gains(self, a: LawAGains, b: LawBGains) -> tuple[LawAGains, LawBGains]:
        """Both laws' gains after the step (only the flown law's are overridden)."""
        if self.law_kind == "A":
            return replace(a, **dict(self.gains)), b
        return a, replace(b, **dict(self.gains))

    def check(self, at: Situation) -> None:
        new = self.apply(at.swarm)
        try:
            (new.law.a if self.law_kind == "A" else new.law.b).validate(new.law.inner)
        except GainError as exc:
            raise StepError(self.kind, f"gains.{exc.gain}", exc.reason) from None
        g = at.graph if at.graph is not None else checks.graph_checks(new, "kind", self.kind)
        checks.law_checks(new, g, self.kind, "")

    def apply(self, swarm: SwarmConfig) -> SwarmConfig:
        a, b = self._gains(swarm.law.a, swarm.law.b)
        return replace(swarm, law=replace(swarm.law, kind=self.law_kind, a=a, b=b))

    def apply_to_plan(self, plan: PlanLike, ids: list[str], now_s: float) -> None:
        st = plan.settings
        a, b = self._gains(st.a, st.b)
        lap_eigs = np.linalg.eigvals(np.asarray(plan.graph.laplacian(), dtype=float))
        a.validate(st.inner, st.g_mps2, lap_eigs)
        b.validate(st.inner)
        if self.law_kind == "B":
            check_law_b_stability(plan.graph, b)
        plan.set_settings(replace(st, kind=self.law_kind, a=a, b=b))

    def begin(self, port: SwarmPort) -> Ended | None:
        port.apply(self)
        return Ended()


@dataclass(frozen=True)
class SetLeader(StepBase):
    """Make vehicle ``vehicle`` (1-based id) the leader."""

    kind: ClassVar[str] = "leader"
    changes_plan: ClassVar[bool] = True
    vehicle: int
    label: str = ""

    @classmethod
    def parse(cls, t: Table, label: str) -> Self:
        return cls(t.int("vehicle", min_value=1), label)

    def args(self) -> dict[str, Any]:
        return {"vehicle": self.vehicle}

    def describe(self) -> str:
        return self.label or f"leader {self.vehicle}"

    def check(self, at: Situation) -> None:
        n = at.swarm.n
        if not 1 <= self.vehicle <= n:
            raise StepError(
                self.kind, "vehicle", f"vehicle id {self.vehicle} does not exist (1..{n})"
            )
        new = self.apply(at.swarm)
        checks.law_checks(new, checks.graph_checks(new, "vehicle", self.kind), self.kind, "vehicle")

    def apply(self, swarm: SwarmConfig) -> SwarmConfig:
        return replace(swarm, graph=replace(swarm.graph, leader=self.vehicle))

    def apply_to_plan(self, plan: PlanLike, ids: list[str], now_s: float) -> None:
        plan.set_leader(ids.index(str(self.vehicle)))

    def begin(self, port: SwarmPort) -> Ended | None:
        port.apply(self)
        return Ended()
