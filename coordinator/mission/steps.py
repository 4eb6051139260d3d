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

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from coordinator.config import SHAPES, SwarmConfig
from coordinator.errors import ConfigError
from coordinator.law import formation as formation_mod
from coordinator.law.graph import Graph
from coordinator.mission.base import Situation, StepBase
from coordinator.mission.checks import StepError
from coordinator.mission.flight import Arm, Disarm, Land, Takeoff
from coordinator.mission.motion import CONDITIONS, POLICIES, Hold, MoveTo, Track, WaitUntil
from coordinator.mission.plansteps import TOPOLOGY_KINDS, Form, SetLaw, SetLeader, Topology
from coordinator.tomlread import Table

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

#: the registry: every step kind, in the order of the table above
STEP_TYPES: tuple[type[StepBase], ...] = (
    Arm, Takeoff, Form, Topology, SetLaw, SetLeader, Hold, MoveTo, Track, WaitUntil, Land, Disarm,
)  # fmt: skip
#: command name -> step class
COMMANDS: dict[str, type[StepBase]] = {cls.kind: cls for cls in STEP_TYPES}
if len(COMMANDS) != len(STEP_TYPES):  # pragma: no cover - a kind registered twice
    raise ImportError("two step classes share a kind")
#: the commands the autopilots carry out (they take seconds, and may land the swarm on failure)
FLIGHT_COMMANDS = tuple(cls.kind for cls in (Arm, Takeoff, Land, Disarm))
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
    "FLIGHT_COMMANDS",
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
    "to_command",
]
