"""The step interpreter: a queue of steps run, one at a time, against a clock and a swarm.

The swarm is a :class:`SwarmPort`: what a step may ask of the vehicles (arm, take off, land,
disarm, a plan change, a centroid reference) and what it may read (the reference point, which
vehicles are not yet armed / up / down, a wait's condition). What each step does is the
step's own (:meth:`~coordinator.mission.base.StepBase.begin` and
:meth:`~coordinator.mission.base.StepBase.poll`); the interpreter owns the order, the time, the
failures and their policies. Two drivers call :meth:`Interpreter.tick`:

- the offline runner (:func:`coordinator.offline.fly_steps`), at every law tick of the
  simulated swarm, on a fixed step list (every command takes effect at once);
- the networked executor (:class:`coordinator.runtime.executor.Executor`), every 0.05 s of the
  runtime clock (and at each deadline, command completion and intake), on a live queue: steps
  arrive (:meth:`~Interpreter.append`) while others run, an operator's hold or land
  :meth:`~Interpreter.preempt` s, a failsafe :meth:`~Interpreter.fault` s the running step, and
  a command is a broadcast that takes time (:meth:`SwarmPort.pending`).

Semantics, at each :meth:`~Interpreter.tick` (time ``t`` from the runtime clock, s):

1. a fault from outside (:meth:`~Interpreter.fault`) fails the running step with its reason;
2. the running step is polled, once its commands have been carried out (``port.pending()``
   false), with the time since then (``elapsed``; since it began if it gave none); it may end
   (done or failed). Steps that wait on the autopilots (arm, takeoff, land, disarm:
   :attr:`~coordinator.mission.base.StepBase.wall_timed`) count ``elapsed`` on the wall clock,
   the rest (durations, wait conditions) on the runtime clock;
3. while no step runs, the next one begins; an instant one (a plan change, a Form without
   transition, a Hold without duration, an arm offline) ends at once and the one after it
   begins at the same ``t``; a step whose begin said done but whose commands are still being
   carried out is polled at the tick they are (so a networked arm ends once every vehicle,
   every process's, shows armed).

A timed step (Form's transition, Hold, MoveTo, Track) ends at the first tick with
``elapsed >= duration_s`` (to :attr:`Timeouts.early_s`; :meth:`~Interpreter.deadline_s` lets a
driver tick then). A wait is first read at the tick after it began and holds on a strict
``<``. Takeoff, land, arm and disarm end when every vehicle is so (``port.vehicles_not``) and
fail after :class:`Timeouts`; the networked takeoff ends once every vehicle flies the law
(OFFBOARD), the offline one once every vehicle is within 10 cm of the altitude and slower
than 0.25 m/s.

A failed step (its own poll or begin, a :class:`~coordinator.errors.FormupError` from the port,
:meth:`~Interpreter.fail`, :meth:`~Interpreter.fault`) stops the mission: the steps queued
behind it are dropped (``skipped``: ``not run: step 'L' failed``, or ``mission aborted`` under a
wait's ``abort``) and its policy (:meth:`~coordinator.mission.base.StepBase.failure_policy`)
runs in its place: ``hold`` and ``abort`` freeze the reference where it is; ``land`` runs a Land
step (labelled ``land (policy)``), except for a land that failed on its own (it would repeat
what just failed; a land failed from outside lands again). The item (the step with its
policy) ends ``failed`` once the policy's land has ended. :attr:`~Interpreter.outcome` is
``completed``, or at the first failure ``failed`` (a wait: ``held`` / ``landed`` /
``aborted``). Steps appended after a failure run (an operator lands a held swarm).

A preempting step (:meth:`~Interpreter.preempt`) ends whatever runs (a policy's land too)
``failed: preempted`` with no policy and no mission failure, drops the queue (``preempted``)
and runs next; a fault not yet seen by a tick is forgotten.

The timeline is :attr:`Interpreter.events` (every step, the policies' and the dropped ones'
too) and :attr:`Interpreter.phases` (the steps that took time); a driver follows each queued
item (running / policy / done / failed / skipped) through ``listener``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from coordinator.errors import FormupError
from coordinator.mission.base import hold_here
from coordinator.mission.flight import Land
from coordinator.mission.port import Ended, SwarmPort, Timeouts
from coordinator.mission.steps import StepBase

__all__ = ["PREEMPTED", "Ended", "Interpreter", "Item", "StepEvent", "SwarmPort", "Timeouts"]

#: the reason of a step ended, or dropped, by a preempting one
PREEMPTED = "preempted"


@dataclass(frozen=True)
class StepEvent:
    """One step as it ran: ``index`` of its item (the step list's index offline), times from
    the runtime clock (s), ``result`` ``done`` | ``failed`` | ``skipped`` and, when not done,
    why (one line)."""

    index: int
    label: str
    kind: str
    t_start_s: float
    t_end_s: float
    result: str
    reason: str = ""


@dataclass(eq=False)
class Item:
    """A queued step and its fate: ``state`` ``queued`` -> ``running`` -> ``done`` | ``failed``
    (or ``skipped``), ``reason`` why not done; ``failure``: the step failed (its policy ran,
    not a preemption); ``policy_reason``: why its policy's land failed too. ``tag`` is the
    driver's (the executor: the command id)."""

    step: StepBase
    label: str
    index: int
    tag: Any = None
    state: str = "queued"
    reason: str = ""
    failure: bool = False
    policy_reason: str = ""
    t_start_s: float = math.nan


#: ``listener(what, item)``: ``running`` (it began), ``policy`` (it failed, its policy's land
#: begins), ``done`` / ``failed`` (it is over, its policy too), ``skipped`` (dropped unrun)
Listener = Callable[[str, Item], None]


@dataclass
class _Running:
    item: Item
    step: StepBase
    t0_s: float
    #: when its commands had been carried out (runtime, wall clock); None: not yet
    settled: tuple[float, float] | None
    policy: bool = False


class Interpreter:
    """Runs ``steps`` (and those appended later) on ``port`` by ``clock`` (s, the runtime's
    time) and ``wall`` (s, for what waits on the autopilots; default ``clock``);
    :meth:`tick` at every control tick."""

    def __init__(
        self,
        steps: Sequence[StepBase],
        port: SwarmPort,
        clock: Callable[[], float],
        *,
        labels: Sequence[str] | None = None,
        timeouts: Timeouts | None = None,
        wall: Callable[[], float] | None = None,
        listener: Listener | None = None,
    ) -> None:
        self.port = port
        self.clock = clock
        self.wall = wall or clock
        self.timeouts = timeouts or Timeouts()
        self.listener = listener
        self.events: list[StepEvent] = []
        self.phases: list[tuple[str, float, float]] = []
        #: ``completed``, or (the first failure's) ``failed`` / ``held`` / ``aborted`` / ``landed``
        self.outcome = "completed"
        self.pending: deque[Item] = deque()
        self._count = 0
        self._run: _Running | None = None
        self._fault: str | None = None
        self._first_failure: Item | None = None
        labs = list(labels) if labels is not None else [s.describe() for s in steps]
        for step, label in zip(steps, labs, strict=True):
            self.append(step, label)

    # -- intake ------------------------------------------------------------------------------

    def append(self, step: StepBase, label: str | None = None, tag: Any = None) -> Item:
        """Queue ``step`` behind the others (``label``: default :meth:`StepBase.describe`)."""
        item = Item(step, step.describe() if label is None else label, self._count, tag)
        self._count += 1
        self.pending.append(item)
        return item

    def preempt(self, step: StepBase, label: str | None = None, tag: Any = None) -> Item:
        """End the running step ``failed: preempted`` (no policy), drop the queue and run
        ``step`` next (at the next :meth:`tick`)."""
        self._fault = None
        if self._run is not None:
            policy = self._run.policy
            self._close("failed", PREEMPTED, self.clock())
            item = self._run_item_done()
            if policy:  # the policy's land ends: the item stays failed for its step's reason
                item.policy_reason = PREEMPTED
                self._finish_item(item, "failed", item.reason)
            else:
                self._finish_item(item, "failed", PREEMPTED)
        self._drop(PREEMPTED)
        return self.append(step, label, tag)

    def fault(self, reason: str) -> bool:
        """Fail the running step from outside (a failsafe) for ``reason`` at the next
        :meth:`tick`, under its policy. False when no step runs (or only a policy's land)."""
        if self._run is None or self._run.policy:
            return False
        if self._fault is None:
            self._fault = reason
        return True

    def fail(self, reason: str) -> None:
        """The running step's commands failed (the swarm raised ``reason``): it fails now."""
        if self._run is not None:
            self._failed(reason, self.clock(), external=False)

    # -- state -------------------------------------------------------------------------------

    @property
    def active(self) -> StepBase | None:
        """The running step (a policy's land too; None between steps)."""
        return None if self._run is None else self._run.step

    @property
    def active_item(self) -> Item | None:
        return None if self._run is None else self._run.item

    def over(self) -> bool:
        """No step runs and none is queued."""
        return self._run is None and not self.pending

    def deadline_s(self) -> float | None:
        """When (runtime clock, s) the running timed step's duration is over; None: it has
        none, or its commands are still being carried out."""
        r = self._run
        if r is None or r.settled is None or r.step.wall_timed:
            return None
        d = r.step.duration()
        return None if d is None else r.settled[0] + d

    def wall_timed(self) -> bool:
        """The running step waits on the autopilots (its time runs on the wall clock)."""
        return self._run is not None and self._run.step.wall_timed

    # -- the tick ----------------------------------------------------------------------------

    def tick(self) -> bool:
        """Apply a fault, poll the running step, begin the next ones; :meth:`over` after."""
        now = self.clock()
        r = self._run
        if self._fault is not None:
            reason, self._fault = self._fault, None
            if r is not None and not r.policy:
                self._failed(reason, now, external=True)
                r = None  # its policy's land (if any) is polled from the next tick
        if r is not None:
            ended: Ended | None = None
            if r.settled is None:
                if not self.port.pending():
                    r.settled = (now, self.wall())
                    ended = self._poll(r, 0.0)
            else:
                t0 = r.settled[1] if r.step.wall_timed else r.settled[0]
                elapsed = (self.wall() if r.step.wall_timed else now) - t0
                ended = self._poll(r, elapsed)
            if ended is not None:
                self._ended(ended, now)
        while self._run is None and self.pending:
            item = self.pending.popleft()
            item.state, item.t_start_s = "running", now
            self._emit("running", item)
            self._begin(item, item.step, now, policy=False)
        return self.over()

    def finish(self, reason: str) -> None:
        """Stop here: the running step fails for ``reason`` (no policy), the rest are skipped."""
        now = self.clock()
        if self._run is not None:
            self._close("failed", reason, now)
            item = self._run_item_done()
            item.failure = True
            if self._first_failure is None:
                self._first_failure, self.outcome = item, "failed"
            self._finish_item(item, "failed", reason)
        self._drop(f"mission {self.outcome}")

    # -- inside ------------------------------------------------------------------------------

    def _poll(self, r: _Running, elapsed_s: float) -> Ended | None:
        try:
            return r.step.poll(self.port, elapsed_s, self.timeouts)
        except FormupError as exc:
            return Ended("failed", str(exc))

    def _begin(self, item: Item, step: StepBase, now: float, policy: bool) -> None:
        self._run = r = _Running(item, step, now, None, policy)
        try:
            ended = step.begin(self.port)
        except FormupError as exc:
            ended = Ended("failed", str(exc))
        if ended is not None and ended.result != "done":
            self._ended(ended, now)
        elif not self.port.pending():
            r.settled = (now, self.wall())
            if ended is not None:
                self._ended(ended, now)

    def _ended(self, ended: Ended, now: float) -> None:
        assert self._run is not None
        if ended.result == "done":
            policy = self._run.policy
            self._close("done", "", now)
            item = self._run_item_done()
            if policy:  # the policy's land is over: the item failed for its step's reason
                self._finish_item(item, "failed", item.reason)
            else:
                self._finish_item(item, "done", "")
        else:
            self._failed(ended.reason, now, external=False)

    def _failed(self, reason: str, now: float, external: bool) -> None:
        """The running step failed: drop the queue, apply its policy (module docstring)."""
        assert self._run is not None
        r = self._run
        self._close("failed", reason, now)
        item = self._run_item_done()
        if r.policy:  # the policy's own land failed: the item is over
            item.policy_reason = reason
            if self._first_failure is item:
                self.outcome = "failed"
            self._finish_item(item, "failed", item.reason)
            return
        item.failure, item.reason = True, reason
        step = item.step
        if self._first_failure is None:
            self._first_failure, self.outcome = item, step.failure_outcome()
        policy = step.failure_policy()
        self._drop(
            "mission aborted" if policy == "abort" else f"not run: step {item.label!r} failed"
        )
        if policy == "land" and (external or step.kind != "land"):
            self._emit("policy", item)
            self._begin(item, Land(label="land (policy)"), now, policy=True)
            return
        if policy != "land":
            try:
                hold_here(self.port)
            except FormupError as exc:
                item.policy_reason = str(exc)
        self._finish_item(item, "failed", reason)

    def _run_item_done(self) -> Item:
        assert self._run is not None
        item, self._run = self._run.item, None
        return item

    def _finish_item(self, item: Item, state: str, reason: str) -> None:
        item.state, item.reason = state, reason
        self._emit(state, item)

    def _close(self, result: str, reason: str, now: float) -> None:
        """Record the running step's end (it stays running until the caller clears it)."""
        assert self._run is not None
        r = self._run
        label = r.step.describe() if r.policy else r.item.label
        ev = StepEvent(r.item.index, label, r.step.kind, r.t0_s, now, result, reason)
        if r.policy:  # right after its failed step, before the steps dropped then
            at = max(k for k, e in enumerate(self.events) if e.index == r.item.index)
            self.events.insert(at + 1, ev)
        else:
            self.events.append(ev)
        if now > r.t0_s:
            self.phases.append((f"{len(self.phases) + 1} {label}", r.t0_s, now))

    def _drop(self, reason: str) -> None:
        now = self.clock()
        while self.pending:
            item = self.pending.popleft()
            self.events.append(
                StepEvent(item.index, item.label, item.step.kind, now, now, "skipped", reason)
            )
            item.state, item.reason = "skipped", reason
            self._emit("skipped", item)

    def _emit(self, what: str, item: Item) -> None:
        if self.listener is not None:
            self.listener(what, item)
