"""The step executor: the coordinator runs mission steps one at a time, in order.

Who executes what
-----------------
The *coordinator* is the process that hosts the leader's agent. It receives steps on
``formup/<swarm>/mission/command`` (from ``formup mission run``, ``formup cmd``, the Python API or
the dashboard), checks them (the step registry, :meth:`CoordinatorPort.check_step`) and queues
them on the one step interpreter (:class:`~coordinator.mission.interpreter.Interpreter`, whose
docstring gives the semantics: order, durations, waits, failures and their policies). This
module is the interpreter's networked driver:

- intake and replies (``EventMsg`` on ``mission/event``, with the step's ``command_id``):
  ``accepted`` (queued, ``data.queue`` its position), ``rejected`` (invalid: ``detail`` says
  which field and why), ``running``, ``done`` or ``failed`` (``detail`` says why; a step whose
  policy lands replies once the swarm has landed);
- queueing: a step sent while another runs waits its turn (FIFO); an operator's ``hold`` and
  ``land`` preempt (:meth:`Interpreter.preempt`): they end the running step, drop the queue
  (each ``failed: preempted``) and run at once; the coordinator's own steps queue;
- the loop: :meth:`Interpreter.tick` every ``TICK_S`` of the runtime clock, and at once when a
  step arrives, a command completes or a timed step's duration is over; at least every
  ``WALL_TICK_S`` of the wall clock, so that what waits on the autopilots times out even when
  the vehicles' clock stalls;
- :class:`SwarmAdapter`, the steps' :class:`~coordinator.mission.port.SwarmPort` over the
  coordinator (:class:`~coordinator.runtime.port.CoordinatorPort`): plan changes (form,
  topology, law, leader) and flight commands (arm, takeoff, land, disarm) are an ``apply``
  broadcast that every process hosting agents carries out for its own vehicles; the adapter
  queues it and the loop awaits it between ticks (its error fails the step under its policy);
  the leader must be hosted by the coordinator (only it flies the reference); the flight
  steps read every vehicle's flags (armed: ``ARMED``; at altitude: ``OFFBOARD``, the law flies
  it; landed: ``LANDED`` or disarmed); reference steps change the leader's reference; wait
  steps read the swarm's latest states;
- the mission clock starts when a takeoff is done (the recording's t = 0); the timeline
  (:attr:`Executor.timeline`) is on it;
- the first failed step is kept as the port's ``failure``
  (:class:`~coordinator.errors.MissionFailed`, exit status 4; its policy ``land`` or ``hold``).

A step may also fail from outside (:meth:`Executor.fault`): the coordinator does so when a vehicle
stops being flown by the law without a land (its autopilot left the law's mode on its own: a
failsafe, a pilot's switch); the step ends ``failed`` with that reason and its policy applies.

``tests/runtime/test_executor.py`` runs the executor on a manual clock against a small
implementation of :class:`~coordinator.runtime.port.CoordinatorPort`.
"""

from __future__ import annotations

import asyncio
import itertools
import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from coordinator.bus.codec import StateFlags
from coordinator.errors import EXIT_MISSION, FormupError, MissionFailed
from coordinator.law import reference as ref_mod
from coordinator.mission import steps as steps_mod
from coordinator.mission.interpreter import PREEMPTED, Interpreter, Item, Timeouts
from coordinator.mission.port import VehicleState
from coordinator.runtime.port import CoordinatorPort
from coordinator.runtime.vehicleclock import TOLERANCE_S

PREEMPTING = ("hold", "land")
#: the loop's period on the runtime clock (s): how often a wait's condition is read
TICK_S = 0.05
#: the loop's longest sleep on the wall clock (s), whatever the runtime clock does
WALL_TICK_S = 0.5
#: the networked flight steps' timeouts (s, wall clock, from when the broadcast returned: the
#: hosted vehicles have armed, climbed, been told to land); the takeoff's is for every vehicle,
#: other processes' too, to fly the law; a step ends within the vehicle clock's wake-up tolerance
TIMEOUTS = Timeouts(arm_s=15.0, takeoff_s=40.0, land_s=60.0, disarm_s=10.0, early_s=2 * TOLERANCE_S)


class StepFailed(FormupError):
    """A step could not complete; ``str`` is the one-line reason."""

    exit_code = EXIT_MISSION


@dataclass
class Queued:
    """A step accepted, with the id its replies carry and when it started (mission time)."""

    command_id: str
    step: Any
    source: str = ""
    t0_s: float = math.nan


class SwarmAdapter:
    """The steps' :class:`~coordinator.mission.port.SwarmPort` over the coordinator: commands
    are queued here and carried out by :meth:`start` (a task the executor's loop awaits)."""

    def __init__(self, swarm: CoordinatorPort) -> None:
        self.swarm = swarm
        self.commands: deque[tuple[str, dict[str, Any]]] = deque()
        self.task: asyncio.Task[None] | None = None

    # -- the steps' port

    def reference_point(self) -> np.ndarray:
        return self.swarm.reference_point()

    def set_reference(self, reference: ref_mod.Reference) -> None:
        self.swarm.set_reference(reference)

    def apply(self, step: steps_mod.StepBase) -> None:
        if isinstance(step, steps_mod.SetLeader):
            index = self.swarm.index_of(step.vehicle)
            if index not in self.swarm.hosted_indices():
                raise StepFailed(f"vehicle {step.vehicle} is not hosted by the coordinator process")
        self.commands.append((step.kind, step.args()))

    def arm(self) -> None:
        self.commands.append(("arm", {}))

    def takeoff(self, altitude_m: float) -> None:
        self.commands.append(("takeoff", {"altitude_m": altitude_m}))

    def land(self) -> None:
        self.commands.append(("land", {}))

    def disarm(self) -> None:
        self.commands.append(("disarm", {}))

    def pending(self) -> bool:
        return bool(self.commands) or self.task is not None

    def vehicles_not(self, state: VehicleState) -> list[str]:
        ids = self.swarm.ids
        flags = [self.swarm.flags_of(k) or 0 for k in range(len(ids))]
        if state == "armed":
            return [ids[k] for k, f in enumerate(flags) if not f & StateFlags.ARMED]
        if state == "at_altitude":
            return [ids[k] for k, f in enumerate(flags) if not f & StateFlags.OFFBOARD]
        if state == "disarmed":
            return [ids[k] for k, f in enumerate(flags) if f & StateFlags.ARMED]
        if self.swarm.all_landed():
            return []
        up = [
            ids[k]
            for k, f in enumerate(flags)
            if f & StateFlags.ARMED and not f & StateFlags.LANDED
        ]
        return up or list(ids)

    def condition_value(self, condition: str) -> float:
        return self.swarm.condition_value(condition)

    # -- carrying the commands out (the executor's loop)

    def start(self) -> None:
        """Carry out the queued commands, in order, in a task (if none runs)."""
        if self.task is None and self.commands:
            todo = list(self.commands)
            self.commands.clear()
            self.task = asyncio.get_running_loop().create_task(self._carry_out(todo))

    async def _carry_out(self, todo: list[tuple[str, dict[str, Any]]]) -> None:
        for command, args in todo:
            await self.swarm.apply(command, args)

    def collect(self) -> str | None:
        """Once the task is over: why it failed (None: it did not, or it runs still)."""
        task = self.task
        if task is None or not task.done():
            return None
        self.task = None
        if task.cancelled():
            return None
        exc = task.exception()
        if exc is None:
            return None
        if isinstance(exc, FormupError):
            return str(exc)
        raise exc

    def cancel(self) -> None:
        """Drop what the ended step asked for and is not yet carried out."""
        self.commands.clear()
        if self.task is not None:
            self.task.cancel()
            self.task = None


class Executor:
    """Runs steps against a :class:`~coordinator.runtime.port.CoordinatorPort` (the supervisor)
    through the one step interpreter."""

    def __init__(self, swarm: CoordinatorPort, timeouts: Timeouts = TIMEOUTS) -> None:
        self.swarm = swarm
        self.port = SwarmAdapter(swarm)
        self.interp = Interpreter(
            (), self.port, swarm.clock.now_s, wall=swarm.wall.now_s, timeouts=timeouts,
            listener=self._on_item,
        )  # fmt: skip
        self._wake = asyncio.Event()
        self._ids = itertools.count(1)
        self._woke_for = math.nan
        self.timeline: list[tuple[str, float, float, str]] = []  # (label, t0, t1, result)

    # -- intake ------------------------------------------------------------------------------

    def submit(self, command: str, args: Mapping[str, Any], command_id: str = "",
               source: str = "", preempt: bool = True) -> bool:  # fmt: skip
        """Validate and queue one step; returns False (and replies ``rejected``) if invalid.

        ``preempt``: a hold or land cancels what runs and drops the queue (operators' commands);
        the coordinator's own mission steps are queued without it."""
        command_id = command_id or f"local-{next(self._ids)}"
        try:
            step = steps_mod.from_command(command, args)
            self.swarm.check_step(step)
        except FormupError as exc:
            self.swarm.reply("rejected", command_id, str(exc))
            return False
        item = Queued(command_id, step, source)
        label = step.label or command
        if preempt and command in PREEMPTING:
            self.interp.preempt(step, label, item)
        else:
            self.interp.append(step, label, item)
        queued = len(self.interp.pending)
        self.swarm.reply("accepted", command_id, f"{command} queued", {"queue": queued})
        self._wake.set()
        return True

    def fault(self, reason: str) -> bool:
        """Fail the running step from outside (a vehicle's autopilot left the law's mode on its
        own: a failsafe): it ends ``failed: reason`` and the step's policy applies, as if the
        step itself had failed. False when no step runs (nothing to fail)."""
        if not self.interp.fault(reason):
            return False
        self._wake.set()
        return True

    def idle(self) -> bool:
        return self.interp.over()

    @property
    def current(self) -> Queued | None:
        """The running step (its policy's land included)."""
        item = self.interp.active_item
        return None if item is None else item.tag

    @property
    def queue(self) -> list[Queued]:
        """The steps waiting their turn."""
        return [item.tag for item in self.interp.pending]

    # -- replies -----------------------------------------------------------------------------

    def _on_item(self, what: str, item: Item) -> None:
        q: Queued = item.tag
        label, swarm = item.label, self.swarm
        if what == "running":
            q.t0_s = swarm.mission_time_s()
            swarm.reply("running", q.command_id, f"{label} started")
            return
        if what == "skipped":
            swarm.reply("failed", q.command_id, item.reason)
            return
        self.port.cancel()  # the step ended: nothing it asked for is carried out any more
        if what == "policy":
            swarm.say(f"step {label!r} failed: landing every vehicle")
            return
        if what == "done":
            if item.step.kind == "takeoff":
                swarm.start_mission_clock()
            swarm.reply("done", q.command_id, f"{label} done")
            self.timeline.append((label, q.t0_s, swarm.mission_time_s(), "done"))
            return
        swarm.reply("failed", q.command_id, item.reason)
        self.timeline.append((label, q.t0_s, swarm.mission_time_s(), f"failed: {item.reason}"))
        if not item.failure:
            return  # preempted: not a mission failure
        policy = item.step.failure_policy()
        if swarm.failure is None:
            kept = "land" if policy == "land" else "hold"
            swarm.failure = MissionFailed(label, item.reason, kept)
        if item.policy_reason and item.policy_reason != PREEMPTED:  # the policy failed too:
            # say so (land_all tries again)
            swarm.say(f"after step {label!r} failed, {policy} failed too: {item.policy_reason}")

    # -- the loop ----------------------------------------------------------------------------

    async def run(self) -> None:
        """Run queued steps forever (cancel to stop)."""
        try:
            while True:
                error = self.port.collect()
                if error is not None:
                    self.interp.fail(error)
                self._wake.clear()
                self.interp.tick()
                self.port.start()
                await self._next_tick()
        finally:
            self.port.cancel()
            item = self.interp.active_item
            if item is not None:  # stopped mid-step (Ctrl-C, the dashboard's q): its phase
                # counts up to now in the figures
                t1 = self.swarm.mission_time_s()
                self.timeline.append((item.label, item.tag.t0_s, t1, "failed: stopped"))

    async def _next_tick(self) -> None:
        """Until ``TICK_S`` of the runtime clock passed (or the running step's deadline), a
        step arrived, the commands' task ended, or ``WALL_TICK_S`` of the wall clock (its
        ``TICK_S`` while a step waits on the autopilots) passed."""
        clock, wall = self.swarm.clock, self.swarm.wall
        due = clock.now_s() + TICK_S
        deadline = self.interp.deadline_s()
        if deadline is not None and deadline != self._woke_for:  # once (a clock that wakes
            due = min(due, deadline)  # early by more than early_s must not spin here)
            self._woke_for = deadline
        wall_due = wall.now_s() + (TICK_S if self.interp.wall_timed() else WALL_TICK_S)
        waits = [
            asyncio.ensure_future(clock.sleep_until(due)),
            asyncio.ensure_future(wall.sleep_until(wall_due)),
            asyncio.ensure_future(self._wake.wait()),
        ]
        task = self.port.task
        try:
            await asyncio.wait([*waits, *([task] if task else [])],
                               return_when=asyncio.FIRST_COMPLETED)  # fmt: skip
        finally:
            for w in waits:
                w.cancel()
