"""Mission steps: what a mission file, the Python API and the dashboard ask the swarm to do.

Each step kind is one frozen dataclass, registered in :data:`COMMANDS` under its ``kind`` (the
command name it travels as on ``formup/<swarm>/mission/command``), that owns everything about
it: its parsing (command arguments :meth:`~StepBase.parse`, file tables
:meth:`~StepBase.file_commands`), its serialisation (:meth:`~StepBase.args`), its checks against
the swarm (:meth:`~StepBase.check`), its effect on the swarm's configuration
(:meth:`~StepBase.apply`) and on a running plan (:meth:`~StepBase.apply_to_plan`), the reference
it flies (:meth:`~StepBase.reference`) and how it runs (:meth:`~StepBase.begin` /
:meth:`~StepBase.poll` on a :class:`~coordinator.mission.port.SwarmPort`, driven by
:class:`coordinator.mission.interpreter.Interpreter`). Vehicle
ids are 1-based as in swarm files; positions are in the paper's axes (x north, y east), metres;
times in seconds.

========  ===========  ========================================================================
command   step         args (JSON)
========  ===========  ========================================================================
arm       Arm          ``{}``
takeoff   Takeoff      ``{altitude_m}``
form      Form         ``{shape, size_m, rotation_deg=0, assignment=null, transition_s=0}``
topology  Topology     ``{kind, edges=[], directed=true}`` (edges: kind "edges", [i, j] = i
                       receives from j)
law       SetLaw       ``{kind: "A"|"B", gains={name: value}}``
leader    SetLeader    ``{vehicle}``
hold      Hold         ``{duration_s=null}`` (null: until the next step)
move      MoveTo       ``{point_m: [x, y], duration_s}`` (quintic ramp from the current point)
track     Track        ``{reference: {kind, ...}, duration_s}`` (see :mod:`.references`)
wait      WaitUntil    ``{condition, value_m, timeout_s, policy="hold"}``
land      Land         ``{}``
disarm    Disarm       ``{}``
========  ===========  ========================================================================

Every command may carry ``label``. :func:`to_command` and :func:`from_command` are inverse;
:func:`from_command` checks every field on its own (types, ranges, choices, unknown keys) and
raises :class:`StepError` ``(step, field, reason)``. :func:`check_step` adds the checks that need
the swarm (vehicle ids, the formation the graph can hold, the fence, the gains).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any, ClassVar, Protocol, Self

import numpy as np
from numpy.typing import ArrayLike

from coordinator.config import (
    GRAPH_KINDS,
    LAW_KINDS,
    SHAPES,
    FormationConfig,
    GraphConfig,
    LawConfig,
    SwarmConfig,
    make_graph,
)
from coordinator.errors import ConfigError, FormupError, GainError
from coordinator.law import formation as formation_mod
from coordinator.law import reference as ref_mod
from coordinator.law.graph import Graph
from coordinator.law.laws import LawAGains, LawBGains, check_law_b_stability
from coordinator.mission import checks
from coordinator.mission.checks import StepError
from coordinator.mission.port import Ended, SwarmPort, Timeouts
from coordinator.mission.references import (
    ReferenceError,
    Spec,
    check_reference,
    reference_from_spec,
    thaw,
)
from coordinator.tomlread import Table

#: the graph kinds a topology step names: the swarm file's
TOPOLOGY_KINDS = GRAPH_KINDS

CONDITIONS = ("formation_below", "centroid_within")
POLICIES = ("hold", "land", "abort")


class PlanLike(Protocol):
    """What a plan change needs of the runtime's plan (:class:`coordinator.runtime.plan.Plan`)."""

    graph: Graph
    settings: Any

    def set_graph(self, graph: Graph) -> None: ...
    def set_leader(self, index: int) -> None: ...
    def set_formation(self, formation: Any, now_s: float, transition_s: float) -> None: ...
    def set_settings(self, settings: Any) -> None: ...


@dataclass(frozen=True)
class Situation:
    """The swarm as a step starts, for its checks: the configuration (earlier steps applied),
    its ``graph`` (None: built from ``swarm``), the reference point ``start_m`` (2,) and the
    formation slots ``slots_m`` (N, 2; None: the swarm's formation)."""

    swarm: SwarmConfig
    graph: Graph | None = None
    start_m: np.ndarray = field(default_factory=lambda: np.zeros(2))
    slots_m: np.ndarray | None = None

    def slots(self) -> np.ndarray:
        if self.slots_m is not None:
            return np.asarray(self.slots_m, dtype=float)
        return np.asarray(self.swarm.build_formation().slots_m)


# ---------------------------------------------------------------------------------------------
# the base of every step


class StepBase:
    """What every step kind defines (the defaults suit an instant step with no fields)."""

    kind: ClassVar[str]
    #: the step changes the plan every process flies (broadcast to all of them)
    changes_plan: ClassVar[bool] = False
    #: a file's name for the argument the command calls ``kind`` (a table's ``kind`` is the step)
    file_rename: ClassVar[tuple[str, str] | None] = None
    label: str

    # -- parsing and serialisation

    @classmethod
    def parse(cls, t: Table, label: str) -> Self:
        """The step from its command arguments (``t`` reads them; ``label`` already read)."""
        return cls(label=label)  # type: ignore[call-arg]

    def args(self) -> dict[str, Any]:
        """The JSON-able command arguments (without ``label``) that :meth:`parse` reads back."""
        return {}

    @classmethod
    def file_commands(
        cls, where: str, t: Table, swarm: SwarmConfig
    ) -> list[tuple[str, dict[str, Any]]]:
        """The ``(command, args)`` of a mission file's step table ``t`` (``where``:
        ``step[K] (KIND)``, its field prefix in errors): the table without ``kind``, with
        :attr:`file_rename` undone."""
        args = {key: v for key, v in t.data.items() if key != "kind"}
        if cls.file_rename is not None:
            old, new = cls.file_rename
            if new in args:
                raise ConfigError(
                    t.path, f"{where}.{new}", f"use {old} = ... (kind names the step)"
                )
            if old in args:
                args[new] = args.pop(old)
        return [(cls.kind, args)]

    @classmethod
    def file_field(cls, field: str) -> str:
        """A command argument's name as a file spells it."""
        if cls.file_rename is not None and field == cls.file_rename[1]:
            return cls.file_rename[0]
        return field

    def describe(self) -> str:
        """A short label: ``label`` or e.g. ``"track ramp"``, ``"form line"``."""
        return self.label or self.kind

    def duration(self) -> float | None:
        """The planned duration (s); None: instantaneous, or ended by the swarm."""
        return None

    # -- the swarm

    def check(self, at: Situation) -> None:
        """The checks that need the swarm as the step starts; :class:`StepError`."""

    def apply(self, swarm: SwarmConfig) -> SwarmConfig:
        """The swarm configuration after the step (graph, leader, law, formation, altitude)."""
        return swarm

    def apply_to_plan(self, plan: PlanLike, ids: list[str], now_s: float) -> None:
        """Carry out a plan change on a running plan (the same in every process)."""
        raise StepError(self.kind, "", "not a plan change")

    def reference_from(self, point_m: ArrayLike) -> ref_mod.Reference | None:
        """The centroid reference the step flies from ``point_m`` (step-local time); None if
        it sets none. Hold, Form (during its transition) and WaitUntil: the point held; MoveTo:
        the quintic ramp; Track: its reference."""
        return None

    def end_point(self, point_m: np.ndarray) -> np.ndarray:
        """The reference point when the step ends, from ``point_m`` when it starts."""
        return point_m

    # -- running (coordinator.mission.interpreter)

    def begin(self, port: SwarmPort) -> Ended | None:
        """Start on ``port``; an :class:`~.interpreter.Ended` if the step ends at once."""
        return Ended()

    def poll(self, port: SwarmPort, elapsed_s: float, limits: Timeouts) -> Ended | None:
        """Whether the running step ends now, ``elapsed_s`` after it began."""
        d = self.duration()
        if d is not None and elapsed_s >= d - 1e-9:
            return Ended()
        return None


def _hold_here(port: SwarmPort) -> None:
    port.set_reference(ref_mod.Constant(np.array(port.reference_point(), dtype=float)))


def _is_int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _array(t: Table, key: str) -> list[Any]:
    raw = t.raw(key)
    if not isinstance(raw, list | tuple):
        raise t.error(key, f"expected an array, got {raw!r}")
    return list(raw)


#: command name -> step class, in the order of the table above
COMMANDS: dict[str, type[StepBase]] = {}


def register(cls: type[StepBase]) -> type[StepBase]:
    """Add a step class to :data:`COMMANDS` under its ``kind``."""
    if cls.kind in COMMANDS:
        raise ValueError(f"step kind {cls.kind!r} registered twice")
    COMMANDS[cls.kind] = cls
    return cls


# ---------------------------------------------------------------------------------------------
# the steps


@register
@dataclass(frozen=True)
class Arm(StepBase):
    """Arm every vehicle."""

    kind: ClassVar[str] = "arm"
    label: str = ""

    def begin(self, port: SwarmPort) -> Ended | None:
        port.arm()
        return Ended()


@register
@dataclass(frozen=True)
class Takeoff(StepBase):
    """Climb to ``altitude_m`` (m, up); the step ends when every vehicle is there."""

    kind: ClassVar[str] = "takeoff"
    altitude_m: float
    label: str = ""

    @classmethod
    def parse(cls, t: Table, label: str) -> Self:
        return cls(t.num("altitude_m", positive=True), label)

    def args(self) -> dict[str, Any]:
        return {"altitude_m": self.altitude_m}

    def check(self, at: Situation) -> None:
        checks.altitude_check(self.kind, "altitude_m", self.altitude_m, at.swarm.fence)

    def apply(self, swarm: SwarmConfig) -> SwarmConfig:
        return replace(swarm, altitude_m=self.altitude_m)

    def begin(self, port: SwarmPort) -> Ended | None:
        if not port.armed():
            return Ended("failed", "not armed (arm first)", outcome="failed")
        port.takeoff(self.altitude_m)
        _hold_here(port)
        return None

    def poll(self, port: SwarmPort, elapsed_s: float, limits: Timeouts) -> Ended | None:
        if port.at_altitude():
            return Ended()
        if elapsed_s >= limits.takeoff_s - 1e-9:
            reason = f"not at {self.altitude_m:g} m after {limits.takeoff_s:g} s"
            return Ended("failed", reason, outcome="failed")
        return None


@register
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
            raw = _array(t, "assignment")
            if not raw or not all(_is_int(x) and x >= 0 for x in raw):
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
        _hold_here(port)
        return None


@register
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
            raw = _array(t, "edges")
            if not raw:
                raise t.error("edges", "expected a non-empty array of [i, j] pairs (1-based ids)")
            pairs = []
            for e in raw:
                if (
                    not isinstance(e, list | tuple)
                    or len(e) != 2
                    or not all(_is_int(x) and x >= 1 for x in e)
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


@register
@dataclass(frozen=True)
class SetLaw(StepBase):
    """Fly law ``law_kind`` ("A" or "B") with ``gains`` overriding fields of the swarm's current
    :class:`~coordinator.law.laws.LawAGains` / :class:`~coordinator.law.laws.LawBGains`. A file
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
        gains = tuple((k, gt.num(k, positive=True)) for k in names if gt.has(k))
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
            (new.law.a if self.law_kind == "A" else new.law.b).validate()
        except GainError as exc:
            raise StepError(self.kind, f"gains.{exc.gain}", exc.reason) from None
        g = at.graph if at.graph is not None else checks.graph_checks(new, "kind", self.kind)
        checks.law_checks(new, g, self.kind, "")

    def apply(self, swarm: SwarmConfig) -> SwarmConfig:
        a, b = self._gains(swarm.law.a, swarm.law.b)
        return replace(swarm, law=LawConfig(self.law_kind, a, b))

    def apply_to_plan(self, plan: PlanLike, ids: list[str], now_s: float) -> None:
        st = plan.settings
        a, b = self._gains(st.a, st.b)
        lap_eigs = np.linalg.eigvals(np.asarray(plan.graph.laplacian(), dtype=float))
        a.validate(st.inner, st.g_mps2, lap_eigs)
        b.validate()
        if self.law_kind == "B":
            check_law_b_stability(plan.graph, b)
        plan.set_settings(replace(st, kind=self.law_kind, a=a, b=b))

    def begin(self, port: SwarmPort) -> Ended | None:
        port.apply(self)
        return Ended()


@register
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


@register
@dataclass(frozen=True)
class Hold(StepBase):
    """Freeze the reference at its current point for ``duration_s`` (None: until the next
    step; a mission file must give it)."""

    kind: ClassVar[str] = "hold"
    duration_s: float | None = None
    label: str = ""

    @classmethod
    def parse(cls, t: Table, label: str) -> Self:
        d = t.raw("duration_s", None)
        return cls(None if d is None else t.num("duration_s", positive=True), label)

    def args(self) -> dict[str, Any]:
        return {} if self.duration_s is None else {"duration_s": self.duration_s}

    @classmethod
    def file_commands(
        cls, where: str, t: Table, swarm: SwarmConfig
    ) -> list[tuple[str, dict[str, Any]]]:
        if "duration_s" not in t.data:
            raise ConfigError(t.path, f"{where}.duration_s", "required key is missing (in a file)")
        return super().file_commands(where, t, swarm)

    def duration(self) -> float | None:
        return self.duration_s

    def reference_from(self, point_m: ArrayLike) -> ref_mod.Reference | None:
        return ref_mod.Constant(point_m)

    def begin(self, port: SwarmPort) -> Ended | None:
        _hold_here(port)
        return None if self.duration_s else Ended()


@register
@dataclass(frozen=True)
class MoveTo(StepBase):
    """Move the centroid reference from its current point to ``point_m`` in ``duration_s``
    along the quintic ramp (zero velocity and acceleration at both ends)."""

    kind: ClassVar[str] = "move"
    point_m: tuple[float, float]
    duration_s: float
    label: str = ""

    @classmethod
    def parse(cls, t: Table, label: str) -> Self:
        point = t.vec("point_m", 2)
        return cls((point[0], point[1]), t.num("duration_s", positive=True), label)

    def args(self) -> dict[str, Any]:
        return {"point_m": list(self.point_m), "duration_s": self.duration_s}

    def duration(self) -> float | None:
        return self.duration_s

    def check(self, at: Situation) -> None:
        pts = np.array([at.start_m, self.point_m], dtype=float)  # a ramp stays on its segment
        checks.fence_check(self.kind, "point_m", pts, at.slots(), at.swarm.fence)

    def reference_from(self, point_m: ArrayLike) -> ref_mod.Reference:
        return ref_mod.Ramp(np.asarray(point_m, float), self.point_m, self.duration_s, True)

    def end_point(self, point_m: np.ndarray) -> np.ndarray:
        return np.asarray(self.point_m, dtype=float)

    def begin(self, port: SwarmPort) -> Ended | None:
        port.set_reference(self.reference_from(np.array(port.reference_point(), dtype=float)))
        return None


@register
@dataclass(frozen=True)
class Track(StepBase):
    """Track ``reference`` (a frozen spec, :mod:`coordinator.mission.references`) for
    ``duration_s``, in step-local time, starting from the current reference point."""

    kind: ClassVar[str] = "track"
    reference: Spec
    duration_s: float
    label: str = ""

    @classmethod
    def parse(cls, t: Table, label: str) -> Self:
        raw_ref = t.raw("reference")
        if not isinstance(raw_ref, Mapping | tuple):
            raise t.error("reference", f"expected a table with a kind, got {raw_ref!r}")
        try:
            spec = check_reference(raw_ref)
        except ReferenceError as exc:
            raise ConfigError(t.path, exc.field, exc.reason) from None
        return cls(spec, t.num("duration_s", positive=True), label)

    def args(self) -> dict[str, Any]:
        return {"reference": thaw(self.reference), "duration_s": self.duration_s}

    def describe(self) -> str:
        return self.label or f"track {dict(self.reference)['kind']}"

    def duration(self) -> float | None:
        return self.duration_s

    def reference_from(self, point_m: ArrayLike) -> ref_mod.Reference:
        """The reference flown from ``point_m`` (:class:`ReferenceError` if the law refuses)."""
        return reference_from_spec(self.reference, point_m, self.duration_s)

    def check(self, at: Situation) -> None:
        try:
            ref = self.reference_from(at.start_m)
        except ReferenceError as exc:
            raise StepError(self.kind, exc.field, exc.reason) from None
        ts = np.linspace(0.0, self.duration_s, max(2, int(self.duration_s * 10) + 1))
        pts = np.array([ref.sample(float(t)).pos_m for t in ts])
        checks.fence_check(self.kind, "reference", pts, at.slots(), at.swarm.fence)

    def end_point(self, point_m: np.ndarray) -> np.ndarray:
        ref = self.reference_from(point_m)
        return np.asarray(ref.sample(self.duration_s).pos_m, dtype=float)

    def begin(self, port: SwarmPort) -> Ended | None:
        port.set_reference(self.reference_from(np.array(port.reference_point(), dtype=float)))
        return None


@register
@dataclass(frozen=True)
class WaitUntil(StepBase):
    """Hold the reference until ``condition`` holds, at most ``timeout_s``.

    ``formation_below``: the swarm's formation error ``max_i ||(x_i - x_cm) - s_i||`` is below
    ``value_m``; ``centroid_within``: ``||x_cm - x^d|| <= value_m``. On timeout the step fails and
    ``policy`` applies: ``hold`` (stay, run no further step), ``land`` (land, then stop),
    ``abort`` (stop the mission at once; the runtime's abort brings the vehicles down).
    """

    kind: ClassVar[str] = "wait"
    condition: str
    value_m: float
    timeout_s: float
    policy: str = "hold"
    label: str = ""

    @classmethod
    def parse(cls, t: Table, label: str) -> Self:
        return cls(
            t.str("condition", choices=CONDITIONS),
            t.num("value_m", positive=True),
            t.num("timeout_s", positive=True),
            t.str("policy", "hold", POLICIES),
            label,
        )

    def args(self) -> dict[str, Any]:
        return {
            "condition": self.condition,
            "value_m": self.value_m,
            "timeout_s": self.timeout_s,
            "policy": self.policy,
        }

    def describe(self) -> str:
        return self.label or f"wait {self.condition}"

    def holds(self, value_m: float) -> bool:
        """Whether the condition's value (m) meets the bound (strictly below for the
        formation error, within for the centroid)."""
        if self.condition == "formation_below":
            return value_m < self.value_m
        return value_m <= self.value_m

    def reference_from(self, point_m: ArrayLike) -> ref_mod.Reference | None:
        return ref_mod.Constant(point_m)

    def begin(self, port: SwarmPort) -> Ended | None:
        _hold_here(port)
        return None

    def poll(self, port: SwarmPort, elapsed_s: float, limits: Timeouts) -> Ended | None:
        value = port.condition_value(self.condition)
        if self.holds(value):
            return Ended()
        if elapsed_s < self.timeout_s - 1e-9:
            return None
        what = "formation error" if self.condition == "formation_below" else "centroid error"
        reason = (
            f"timeout after {self.timeout_s:g} s: {what} {value:.3f} m, bound "
            f"{self.value_m:g} m; policy {self.policy}"
        )
        if self.policy == "land":
            return Ended("failed", reason, then=Land(label="land (policy)"))
        return Ended("failed", reason, outcome="held" if self.policy == "hold" else "aborted")


@register
@dataclass(frozen=True)
class Land(StepBase):
    """Descend to the ground (altitude target 0); the step ends on touchdown."""

    kind: ClassVar[str] = "land"
    label: str = ""

    def begin(self, port: SwarmPort) -> Ended | None:
        port.land()
        _hold_here(port)
        return None

    def poll(self, port: SwarmPort, elapsed_s: float, limits: Timeouts) -> Ended | None:
        if port.landed():
            return Ended()
        if elapsed_s >= limits.land_s - 1e-9:
            return Ended("failed", f"not on the ground after {limits.land_s:g} s", outcome="failed")
        return None


@register
@dataclass(frozen=True)
class Disarm(StepBase):
    """Disarm every vehicle (on the ground only)."""

    kind: ClassVar[str] = "disarm"
    label: str = ""

    def begin(self, port: SwarmPort) -> Ended | None:
        if port.airborne():
            return Ended("failed", "the vehicles are airborne (land first)", outcome="failed")
        port.disarm()
        return Ended()


Step = (
    Arm
    | Takeoff
    | Form
    | Topology
    | SetLaw
    | SetLeader
    | Hold
    | MoveTo
    | Track
    | WaitUntil
    | Land
    | Disarm
)

STEP_TYPES: tuple[type[StepBase], ...] = tuple(COMMANDS.values())
#: the commands that change the plan every process flies
PLAN_COMMANDS = tuple(c for c, cls in COMMANDS.items() if cls.changes_plan)


# ---------------------------------------------------------------------------------------------
# the registry's entry points


def duration_of(step: StepBase) -> float | None:
    """The step's planned duration (s): Hold/MoveTo/Track their own, Form its transition, the
    rest None (instantaneous, or ended by the swarm: takeoff, wait, land)."""
    return step.duration()


def describe(step: StepBase) -> str:
    """A short label: ``step.label`` or e.g. ``"track ramp"``, ``"form line"``."""
    return step.describe()


def to_command(step: StepBase) -> tuple[str, dict[str, Any]]:
    """``(command, args)``: JSON-able args that :func:`from_command` turns back into ``step``."""
    if not isinstance(step, StepBase) or COMMANDS.get(step.kind) is not type(step):
        raise StepError(type(step).__name__, "", "not a mission step")
    args = step.args()
    if step.label:
        args["label"] = step.label
    return step.kind, args


def parse_table(command: str, t: Table) -> StepBase:
    """The step of command ``command`` whose arguments ``t`` reads; ConfigError naming the
    field otherwise."""
    cls = COMMANDS.get(command)
    if cls is None:
        raise t.error("", f"unknown step {command!r}; known: {', '.join(COMMANDS)}")
    label = t.str("label", "")
    step = cls.parse(t, label)
    t.done()
    return step


def from_command(command: str, args: Mapping[str, Any] | None = None) -> Step:
    """The step of a command; :class:`StepError` ``(command, field, reason)`` if it is bad."""
    if command not in COMMANDS:
        raise StepError(command, "", f"unknown step {command!r}; known: {', '.join(COMMANDS)}")
    if args is None:
        args = {}
    if not isinstance(args, Mapping):
        raise StepError(command, "", f"arguments must be an object, got {args!r}")
    try:
        return parse_table(command, Table(dict(args), command))  # type: ignore[return-value]
    except ConfigError as exc:
        fld = "" if exc.field == "(top level)" else exc.field
        raise StepError(command, fld, exc.reason) from None


def build_formation(step: Form, n: int) -> formation_mod.Formation:
    """The slots of a Form step for ``n`` vehicles (:meth:`Form.formation`)."""
    return step.formation(n)


def apply(step: StepBase, swarm: SwarmConfig) -> SwarmConfig:
    """The swarm configuration after ``step`` (:meth:`StepBase.apply`)."""
    return step.apply(swarm)


def check_step(
    step: StepBase,
    swarm: SwarmConfig,
    graph: Graph | None = None,
    *,
    start_m: ArrayLike = (0.0, 0.0),
    slots_m: ArrayLike | None = None,
) -> None:
    """The checks of ``step`` that need the swarm (its state before the step); StepError.

    ``graph`` is the swarm's current graph (built from ``swarm`` when None); ``start_m`` the
    reference point when the step starts; ``slots_m`` the current formation slots (from the
    swarm's formation when None), for the fence check of moves and tracks: every vehicle's
    ``x^d(t) + s_i`` must stay within ``fence.radius_m`` of the origin.
    """
    slots = None if slots_m is None else np.asarray(slots_m, dtype=float)
    step.check(Situation(swarm, graph, np.asarray(start_m, dtype=float), slots))


__all__ = [
    "COMMANDS",
    "CONDITIONS",
    "PLAN_COMMANDS",
    "POLICIES",
    "SHAPES",
    "STEP_TYPES",
    "TOPOLOGY_KINDS",
    "Arm",
    "Disarm",
    "Form",
    "Hold",
    "Land",
    "MoveTo",
    "SetLaw",
    "SetLeader",
    "Situation",
    "Step",
    "StepBase",
    "StepError",
    "Takeoff",
    "Topology",
    "Track",
    "WaitUntil",
    "apply",
    "build_formation",
    "check_step",
    "describe",
    "duration_of",
    "from_command",
    "parse_table",
    "register",
    "to_command",
]
