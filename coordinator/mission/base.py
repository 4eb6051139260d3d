"""The base of every mission step (:class:`StepBase`): what a step kind defines, and the
swarm as a step starts (:class:`Situation`). The kinds are :mod:`.flight` (arm, takeoff,
land, disarm), :mod:`.plansteps` (form, topology, law, leader) and :mod:`.motion` (hold, move,
track, wait); :mod:`.steps` registers them."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol, Self

import numpy as np
from numpy.typing import ArrayLike

from coordinator.config import SwarmConfig
from coordinator.errors import ConfigError
from coordinator.law import reference as ref_mod
from coordinator.law.graph import Graph
from coordinator.mission.checks import StepError
from coordinator.mission.port import Ended, SwarmPort, Timeouts
from coordinator.tomlread import Table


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
    #: what the swarm does when the step fails (:meth:`failure_policy`): ``hold`` (freeze the
    #: reference where it is) or ``land`` (every vehicle)
    on_failure: ClassVar[str] = "hold"
    #: the step waits on the autopilots (arm, takeoff, land, disarm): its timeout runs on the
    #: wall clock, which goes on when the vehicles' clock stalls (a lost link)
    wall_timed: ClassVar[bool] = False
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
        """Start on ``port``; an :class:`~.port.Ended` if the step ends at once (a ``done``
        counts only if the commands given are carried out at once: :meth:`SwarmPort.pending`)."""
        return Ended()

    def poll(self, port: SwarmPort, elapsed_s: float, limits: Timeouts) -> Ended | None:
        """Whether the running step ends now, ``elapsed_s`` after its commands were carried out
        (after it began, when it gave none); by default once its duration is over."""
        if elapsed_s >= (self.duration() or 0.0) - limits.early_s:
            return Ended()
        return None

    def failure_policy(self) -> str:
        """What the swarm does when the step fails: ``hold``, ``land`` or (a wait's) ``abort``
        (as hold; the mission's later steps are dropped as aborted)."""
        return self.on_failure

    def failure_outcome(self) -> str:
        """The mission's outcome when the step fails: ``failed`` (a wait: its policy's)."""
        return "failed"


def hold_here(port: SwarmPort) -> None:
    """Freeze the reference at its current point."""
    port.set_reference(ref_mod.Constant(np.array(port.reference_point(), dtype=float)))


def is_int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def array_of(t: Table, key: str) -> list[Any]:
    raw = t.raw(key)
    if not isinstance(raw, list | tuple):
        raise t.error(key, f"expected an array, got {raw!r}")
    return list(raw)
