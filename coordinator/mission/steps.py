"""Mission steps: what a mission file, the Python API and the dashboard ask the swarm to do.

Each step is a frozen dataclass with a class constant ``kind`` (the command name it travels as on
``formup/<swarm>/mission/command``) and an optional ``label``. Vehicle ids are 1-based as in
swarm files; positions are in the paper's axes (x north, y east), metres; times in seconds.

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
from dataclasses import dataclass, fields, replace
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from coordinator.config import FenceConfig, SwarmConfig
from coordinator.errors import ConfigError, FormupError, GainError
from coordinator.law import formation as formation_mod
from coordinator.law import graph as graph_mod
from coordinator.law.graph import Graph
from coordinator.law.laws import InnerLoop, LawAGains, LawBGains, check_law_b_stability
from coordinator.mission.references import (
    ReferenceError,
    Spec,
    check_reference,
    reference_from_spec,
    thaw,
)
from coordinator.tomlread import Table

SHAPES = ("triangle", "line", "v", "polygon", "circle", "grid")
TOPOLOGY_KINDS = ("chain", "directed_cycle", "cycle", "complete", "star", "directed_star", "edges")
LAW_KINDS = ("A", "B")
CONDITIONS = ("formation_below", "centroid_within")
POLICIES = ("hold", "land", "abort")


class StepError(FormupError):
    """A step is malformed or does not fit the swarm: ``step`` (its command name), ``field``
    (dotted, e.g. ``reference.period_s``; ``""`` for the step as a whole) and ``reason``."""

    def __init__(self, step: str, field: str, reason: str) -> None:
        self.step = step
        self.field = field
        self.reason = reason
        super().__init__(f"{step}{'.' + field if field else ''}: {reason}")


# ---------------------------------------------------------------------------------------------
# the steps


@dataclass(frozen=True)
class Arm:
    """Arm every vehicle."""

    kind: ClassVar[str] = "arm"
    label: str = ""


@dataclass(frozen=True)
class Takeoff:
    """Climb to ``altitude_m`` (m, up); the step ends when every vehicle is there."""

    kind: ClassVar[str] = "takeoff"
    altitude_m: float
    label: str = ""


@dataclass(frozen=True)
class Form:
    """Fly the formation ``shape`` of size ``size_m`` (side, spacing or radius, as
    :func:`coordinator.law.formation.make`) rotated by ``rotation_deg`` (yaw sense).

    ``assignment[i]`` is the (0-based) slot of the shape that vehicle ``i + 1`` takes (a
    permutation; ``None``: vehicle i takes slot i). ``transition_s > 0`` moves the slots linearly
    from the old to the new ones over that time, ``s(t) = s_old + (t / T) (s_new - s_old)``, with
    the reference held; 0 switches at once.
    """

    kind: ClassVar[str] = "form"
    shape: str
    size_m: float
    rotation_deg: float = 0.0
    assignment: tuple[int, ...] | None = None
    transition_s: float = 0.0
    label: str = ""


@dataclass(frozen=True)
class Topology:
    """Change the communication graph: a named ``graph_kind`` (:func:`~.graph.make`) or
    ``"edges"`` with 1-based ``edges`` (i, j): i receives from j, ``directed`` or not."""

    kind: ClassVar[str] = "topology"
    graph_kind: str
    edges: tuple[tuple[int, int], ...] = ()
    directed: bool = True
    label: str = ""


@dataclass(frozen=True)
class SetLaw:
    """Fly law ``law_kind`` ("A" or "B") with ``gains`` overriding fields of the swarm's current
    :class:`~coordinator.law.laws.LawAGains` / :class:`~coordinator.law.laws.LawBGains`."""

    kind: ClassVar[str] = "law"
    law_kind: str
    gains: tuple[tuple[str, float], ...] = ()
    label: str = ""


@dataclass(frozen=True)
class SetLeader:
    """Make vehicle ``vehicle`` (1-based id) the leader."""

    kind: ClassVar[str] = "leader"
    vehicle: int
    label: str = ""


@dataclass(frozen=True)
class Hold:
    """Freeze the reference at its current point for ``duration_s`` (None: until the next
    step)."""

    kind: ClassVar[str] = "hold"
    duration_s: float | None = None
    label: str = ""


@dataclass(frozen=True)
class MoveTo:
    """Move the centroid reference from its current point to ``point_m`` in ``duration_s``
    along the quintic ramp (zero velocity and acceleration at both ends)."""

    kind: ClassVar[str] = "move"
    point_m: tuple[float, float]
    duration_s: float
    label: str = ""


@dataclass(frozen=True)
class Track:
    """Track ``reference`` (a frozen spec, :mod:`coordinator.mission.references`) for
    ``duration_s``, in step-local time, starting from the current reference point."""

    kind: ClassVar[str] = "track"
    reference: Spec
    duration_s: float
    label: str = ""


@dataclass(frozen=True)
class WaitUntil:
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


@dataclass(frozen=True)
class Land:
    """Descend to the ground (altitude target 0); the step ends on touchdown."""

    kind: ClassVar[str] = "land"
    label: str = ""


@dataclass(frozen=True)
class Disarm:
    """Disarm every vehicle."""

    kind: ClassVar[str] = "disarm"
    label: str = ""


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

STEP_TYPES: tuple[type, ...] = (
    Arm,
    Takeoff,
    Form,
    Topology,
    SetLaw,
    SetLeader,
    Hold,
    MoveTo,
    Track,
    WaitUntil,
    Land,
    Disarm,
)
#: command name -> step class
COMMANDS: dict[str, type] = {cls.kind: cls for cls in STEP_TYPES}  # type: ignore[attr-defined]


def duration_of(step: Step) -> float | None:
    """The step's planned duration (s): Hold/MoveTo/Track their own, Form its transition, the
    rest None (instantaneous, or ended by the swarm: takeoff, wait, land)."""
    if isinstance(step, Hold | MoveTo | Track):
        return step.duration_s
    if isinstance(step, Form):
        return step.transition_s
    return None


def describe(step: Step) -> str:
    """A short label: ``step.label`` or e.g. ``"track ramp"``, ``"form line"``."""
    if step.label:
        return step.label
    if isinstance(step, Track):
        return f"track {dict(step.reference)['kind']}"
    if isinstance(step, Form):
        return f"form {step.shape}"
    if isinstance(step, Topology):
        return f"topology {step.graph_kind}"
    if isinstance(step, SetLaw):
        return f"law {step.law_kind}"
    if isinstance(step, SetLeader):
        return f"leader {step.vehicle}"
    if isinstance(step, WaitUntil):
        return f"wait {step.condition}"
    return step.kind


# ---------------------------------------------------------------------------------------------
# commands


def to_command(step: Step) -> tuple[str, dict[str, Any]]:
    """``(command, args)``: JSON-able args that :func:`from_command` turns back into ``step``."""
    args: dict[str, Any]
    if isinstance(step, Takeoff):
        args = {"altitude_m": step.altitude_m}
    elif isinstance(step, Form):
        args = {"shape": step.shape, "size_m": step.size_m, "rotation_deg": step.rotation_deg}
        if step.assignment is not None:
            args["assignment"] = list(step.assignment)
        args["transition_s"] = step.transition_s
    elif isinstance(step, Topology):
        args = {"kind": step.graph_kind}
        if step.graph_kind == "edges":
            args["edges"] = [list(e) for e in step.edges]
            args["directed"] = step.directed
    elif isinstance(step, SetLaw):
        args = {"kind": step.law_kind, "gains": dict(step.gains)}
    elif isinstance(step, SetLeader):
        args = {"vehicle": step.vehicle}
    elif isinstance(step, Hold):
        args = {} if step.duration_s is None else {"duration_s": step.duration_s}
    elif isinstance(step, MoveTo):
        args = {"point_m": list(step.point_m), "duration_s": step.duration_s}
    elif isinstance(step, Track):
        args = {"reference": thaw(step.reference), "duration_s": step.duration_s}
    elif isinstance(step, WaitUntil):
        args = {
            "condition": step.condition,
            "value_m": step.value_m,
            "timeout_s": step.timeout_s,
            "policy": step.policy,
        }
    elif isinstance(step, Arm | Land | Disarm):
        args = {}
    else:
        raise StepError(type(step).__name__, "", "not a mission step")
    if step.label:
        args["label"] = step.label
    return step.kind, args


def _int_list(t: Table, key: str) -> list[Any]:
    raw = t.raw(key)
    if not isinstance(raw, list | tuple):
        raise t.error(key, f"expected an array, got {raw!r}")
    return list(raw)


def _is_int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _parse(command: str, t: Table) -> Step:
    label = t.str("label", "")
    step: Step
    if command == "arm":
        step = Arm(label)
    elif command == "disarm":
        step = Disarm(label)
    elif command == "land":
        step = Land(label)
    elif command == "takeoff":
        step = Takeoff(t.num("altitude_m", positive=True), label)
    elif command == "form":
        shape = t.str("shape", choices=SHAPES)
        size_m = t.num("size_m", positive=True)
        rotation_deg = t.num("rotation_deg", 0.0)
        assignment: tuple[int, ...] | None = None
        if t.has("assignment") and t.data["assignment"] is not None:
            raw = _int_list(t, "assignment")
            if not raw or not all(_is_int(x) and x >= 0 for x in raw):
                raise t.error("assignment", f"expected an array of 0-based slot indices, got {raw}")
            if sorted(raw) != list(range(len(raw))):
                raise t.error("assignment", f"{raw} is not a permutation of 0..{len(raw) - 1}")
            assignment = tuple(int(x) for x in raw)
        else:
            t.raw("assignment", None)
        transition_s = t.num("transition_s", 0.0, min_value=0.0)
        step = Form(shape, size_m, rotation_deg, assignment, transition_s, label)
    elif command == "topology":
        kind = t.str("kind", choices=TOPOLOGY_KINDS)
        edges: tuple[tuple[int, int], ...] = ()
        directed = True
        if kind == "edges":
            raw = _int_list(t, "edges")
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
        step = Topology(kind, edges, directed, label)
    elif command == "law":
        kind = t.str("kind", choices=LAW_KINDS)
        cls = LawAGains if kind == "A" else LawBGains
        gt = t.table("gains", {})
        names = [f.name for f in fields(cls)]
        gains = tuple((k, gt.num(k, positive=True)) for k in names if gt.has(k))
        gt.done()
        step = SetLaw(kind, gains, label)
    elif command == "leader":
        step = SetLeader(t.int("vehicle", min_value=1), label)
    elif command == "hold":
        d = t.raw("duration_s", None)
        step = Hold(None if d is None else t.num("duration_s", positive=True), label)
    elif command == "move":
        step = MoveTo(t.vec("point_m", 2), t.num("duration_s", positive=True), label)  # type: ignore[arg-type]
    elif command == "track":
        raw_ref = t.raw("reference")
        if not isinstance(raw_ref, Mapping | tuple):
            raise t.error("reference", f"expected a table with a kind, got {raw_ref!r}")
        try:
            spec = check_reference(raw_ref)
        except ReferenceError as exc:
            raise ConfigError(t.path, exc.field, exc.reason) from None
        step = Track(spec, t.num("duration_s", positive=True), label)
    elif command == "wait":
        step = WaitUntil(
            t.str("condition", choices=CONDITIONS),
            t.num("value_m", positive=True),
            t.num("timeout_s", positive=True),
            t.str("policy", "hold", POLICIES),
            label,
        )
    else:
        raise t.error("", f"unknown step {command!r}; known: {', '.join(COMMANDS)}")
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
        return _parse(command, Table(dict(args), command))
    except ConfigError as exc:
        fld = "" if exc.field == "(top level)" else exc.field
        raise StepError(command, fld, exc.reason) from None


# ---------------------------------------------------------------------------------------------
# the checks that need the swarm


def build_formation(step: Form, n: int) -> formation_mod.Formation:
    """The slots of a Form step for ``n`` vehicles (slot ``assignment[i]`` to vehicle i)."""
    f = formation_mod.make(step.shape, n, step.size_m, math.radians(step.rotation_deg))
    if step.assignment is None:
        return f
    if len(step.assignment) != n or sorted(step.assignment) != list(range(n)):
        raise StepError(
            "form", "assignment", f"{list(step.assignment)} is not a permutation of 0..{n - 1}"
        )
    return formation_mod.Formation(np.asarray(f.slots_m)[list(step.assignment)])


def build_graph(swarm: SwarmConfig) -> Graph:
    """The swarm's current graph (its ``graph`` table), checked (leader reaches everyone)."""
    return swarm.build_graph()


def apply(step: Step, swarm: SwarmConfig) -> SwarmConfig:
    """The swarm configuration after ``step`` (graph, leader, law, formation, altitude).

    Form with an assignment is carried as its shape only (the permutation is the step's)."""
    from coordinator.config import FormationConfig, GraphConfig, LawConfig

    if isinstance(step, Topology):
        return replace(
            swarm, graph=GraphConfig(step.graph_kind, swarm.graph.leader, step.edges, step.directed)
        )
    if isinstance(step, SetLeader):
        return replace(swarm, graph=replace(swarm.graph, leader=step.vehicle))
    if isinstance(step, SetLaw):
        law = swarm.law
        if step.law_kind == "A":
            law = LawConfig("A", replace(law.a, **dict(step.gains)), law.b)
        else:
            law = LawConfig("B", law.a, replace(law.b, **dict(step.gains)))
        return replace(swarm, law=law)
    if isinstance(step, Form):
        return replace(swarm, formation=FormationConfig(step.shape, step.size_m, step.rotation_deg))
    if isinstance(step, Takeoff):
        return replace(swarm, altitude_m=step.altitude_m)
    return swarm


def _graph_checks(swarm: SwarmConfig, field: str, command: str) -> Graph:
    try:
        g = swarm.build_graph()
        g.centroid_weights()
    except FormupError as exc:
        raise StepError(command, field, str(exc)) from None
    return g


def _law_checks(swarm: SwarmConfig, g: Graph, command: str, field: str) -> None:
    try:
        swarm.law.a.validate(InnerLoop(), laplacian_eigs=np.linalg.eigvals(g.laplacian()))
    except GainError as exc:
        raise StepError(command, field or f"gains.{exc.gain}", exc.reason) from None
    if swarm.law.kind == "B":
        try:
            check_law_b_stability(g, swarm.law.b)
        except FormupError as exc:
            raise StepError(command, field or "gains", str(exc)) from None


def _fence_points(
    ref_points_m: np.ndarray, slots_m: np.ndarray, fence: FenceConfig
) -> tuple[float, float] | None:
    """The worst ``(distance, at)`` of a vehicle beyond the fence radius, None if inside."""
    pts = ref_points_m[:, None, :] + slots_m[None, :, :]
    r = np.hypot(pts[..., 0], pts[..., 1])
    worst = float(r.max())
    if worst > fence.radius_m:
        return worst, float(np.argmax(r.max(axis=1)))
    return None


def check_step(
    step: Step,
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
    n = swarm.n
    fence = swarm.fence
    cmd = step.kind
    g = graph if graph is not None else None
    if isinstance(step, Takeoff):
        if not fence.altitude_min_m <= step.altitude_m <= fence.altitude_max_m:
            raise StepError(
                cmd,
                "altitude_m",
                f"{step.altitude_m:g} m is outside the fence "
                f"[{fence.altitude_min_m:g}, {fence.altitude_max_m:g}] m",
            )
    elif isinstance(step, Form):
        if step.assignment is not None and len(step.assignment) != n:
            raise StepError(
                cmd, "assignment", f"has {len(step.assignment)} entries for {n} vehicles"
            )
        try:
            f = build_formation(step, n)
        except StepError:
            raise
        except FormupError as exc:
            fld = "size_m" if "size" in str(exc) or "spacing" in str(exc) else "shape"
            raise StepError(cmd, fld, str(exc)) from None
        sep = f.min_separation_m()
        if not sep > 1e-6:
            raise StepError(cmd, "size_m", f"two slots coincide (min separation {sep:.3g} m)")
        g = g if g is not None else _graph_checks(swarm, "shape", cmd)
        try:
            g.centroid_weights()
        except FormupError as exc:
            raise StepError(cmd, "shape", f"the graph cannot hold it: {exc}") from None
        _fence_check(cmd, "size_m", np.asarray(start_m, float)[None], np.asarray(f.slots_m), fence)
    elif isinstance(step, Topology):
        if step.graph_kind == "edges":
            for e in step.edges:
                if not all(1 <= x <= n for x in e):
                    raise StepError(cmd, "edges", f"edge {list(e)} names ids outside 1..{n}")
        new = apply(step, swarm)
        g2 = _graph_checks(new, "edges" if step.graph_kind == "edges" else "kind", cmd)
        _law_checks(new, g2, cmd, "kind")
    elif isinstance(step, SetLeader):
        if not 1 <= step.vehicle <= n:
            raise StepError(cmd, "vehicle", f"vehicle id {step.vehicle} does not exist (1..{n})")
        new = apply(step, swarm)
        g2 = _graph_checks(new, "vehicle", cmd)
        _law_checks(new, g2, cmd, "vehicle")
    elif isinstance(step, SetLaw):
        new = apply(step, swarm)
        try:
            (new.law.a if step.law_kind == "A" else new.law.b).validate()
        except GainError as exc:
            raise StepError(cmd, f"gains.{exc.gain}", exc.reason) from None
        g2 = g if g is not None else _graph_checks(new, "kind", cmd)
        _law_checks(new, g2, cmd, "")
    elif isinstance(step, MoveTo | Track):
        slots = (
            np.asarray(slots_m, dtype=float)
            if slots_m is not None
            else np.asarray(swarm.build_formation().slots_m)
        )
        if isinstance(step, MoveTo):
            pts = np.array([start_m, step.point_m], dtype=float)
            field = "point_m"
        else:
            try:
                ref = reference_from_spec(step.reference, start_m, step.duration_s)
            except ReferenceError as exc:
                raise StepError(cmd, exc.field, exc.reason) from None
            ts = np.linspace(0.0, step.duration_s, max(2, int(step.duration_s * 10) + 1))
            pts = np.array([ref.sample(float(t)).pos_m for t in ts])
            field = "reference"
        _fence_check(cmd, field, pts, slots, fence)


def _fence_check(
    cmd: str, field: str, ref_points_m: np.ndarray, slots_m: np.ndarray, fence: FenceConfig
) -> None:
    bad = _fence_points(ref_points_m, slots_m, fence)
    if bad is not None:
        raise StepError(
            cmd,
            field,
            f"a vehicle would fly {bad[0]:.2f} m from the origin, beyond the fence radius "
            f"{fence.radius_m:g} m",
        )


__all__ = [
    "COMMANDS",
    "STEP_TYPES",
    "Arm",
    "Disarm",
    "Form",
    "Hold",
    "Land",
    "MoveTo",
    "SetLaw",
    "SetLeader",
    "Step",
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
    "graph_mod",
    "to_command",
]
