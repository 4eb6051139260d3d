"""The step executor: the coordinator runs mission steps one at a time, in order.

Who executes what
-----------------
The *coordinator* is the process that hosts the leader's agent. It receives steps on
``formup/<swarm>/mission/command`` (from ``formup mission run``, ``formup cmd``, the Python API or
the dashboard), queues them, and runs them one at a time:

- plan changes (form, topology, law, leader) and flight commands (arm, takeoff, land, disarm)
  are broadcast as an ``apply`` command that every process hosting agents carries out for its own
  vehicles (the coordinator applies it directly);
- reference steps (hold, move, track) change the leader's reference, which only the leader needs;
- wait steps evaluate their condition on the swarm's latest states (the coordinator reads every
  vehicle's state, as the leader does).

Replies (``EventMsg`` on ``mission/event``, with the step's ``command_id``): ``accepted`` (queued,
``data.queue`` its position), ``rejected`` (invalid: ``detail`` says which field and why),
``running``, ``done`` or ``failed`` (``detail`` says why).

Queueing: a step sent while another runs waits its turn (FIFO); ``hold`` and ``land`` preempt:
they cancel the running step, drop the queue (each dropped step gets ``failed: preempted``) and run
at once.

A failed step stops the mission: the queue is dropped (each step in it gets ``failed: not run:
step ... failed``, so no later step reports done for work that did not happen) and the swarm does
what the step's policy says. A wait step has its own (``hold``: freeze the reference and stay;
``land``: land every vehicle; ``abort``: as hold); ``arm`` and ``takeoff`` land (some vehicles
may be armed or in the air); any other step holds. The first failure is kept as the
supervisor's ``failure`` (:class:`~coordinator.errors.MissionFailed`, exit status 4).

A step may also fail from outside (:meth:`Executor.fault`): the coordinator does so when a vehicle
stops being flown by the law without a land (its autopilot left the law's mode on its own: a
failsafe, a pilot's switch); the step ends ``failed`` with that reason and its policy applies as
above (a wait step's own policy included).

The executor reaches the swarm only through :class:`~coordinator.runtime.port.SwarmPort`
(``tests/runtime/test_executor.py`` runs it on a manual clock against a small implementation).
"""

from __future__ import annotations

import asyncio
import itertools
import math
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from coordinator.bus.codec import StateFlags
from coordinator.errors import EXIT_MISSION, FormupError, MissionFailed
from coordinator.law import reference as ref_mod
from coordinator.law.frames import ned_to_paper
from coordinator.law.metrics import formation_errors, weighted_centroid
from coordinator.mission import steps as steps_mod
from coordinator.runtime.clock import Clock, sleep_for
from coordinator.runtime.port import SwarmPort

PREEMPTING = ("hold", "land")


class StepFailed(FormupError):
    """A step could not complete; ``str`` is the one-line reason."""

    exit_code = EXIT_MISSION


#: the policy a failed step applies when it has none of its own (a wait step has one)
FAILURE_POLICY = {"arm": "land", "takeoff": "land", "land": "land", "disarm": "land"}


@dataclass
class Queued:
    """A step waiting to run, with the id its replies carry."""

    command_id: str
    step: Any
    source: str = ""


class Executor:
    """Runs steps against a :class:`~coordinator.runtime.port.SwarmPort` (the supervisor)."""

    def __init__(self, swarm: SwarmPort) -> None:
        self.swarm = swarm
        self.queue: deque[Queued] = deque()
        self.current: Queued | None = None
        self._task: asyncio.Task[None] | None = None
        self._wake = asyncio.Event()
        self._ids = itertools.count(1)
        #: why the running step was failed from outside (:meth:`fault`), None: it was not
        self._fault: str | None = None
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
        if preempt and command in PREEMPTING:
            self._preempt()
            self.queue.appendleft(item)
        else:
            self.queue.append(item)
        self.swarm.reply("accepted", command_id, f"{command} queued", {"queue": len(self.queue)})
        self._wake.set()
        return True

    def _preempt(self) -> None:
        for q in self.queue:
            self.swarm.reply("failed", q.command_id, "preempted")
        self.queue.clear()
        self._fault = None  # the operator's hold or land runs, whatever failed the step
        if self._task is not None and not self._task.done():
            self._task.cancel()

    def fault(self, reason: str) -> bool:
        """Fail the running step from outside (a vehicle's autopilot left the law's mode on its
        own: a failsafe): it ends ``failed: reason`` and the step's policy applies, as if the
        step itself had failed. False when no step runs (nothing to fail)."""
        if self.current is None or self._task is None or self._task.done():
            return False
        if self._fault is None:
            self._fault = reason
            self._task.cancel()
        return True

    def idle(self) -> bool:
        return self.current is None and not self.queue

    # -- the loop ----------------------------------------------------------------------------

    async def run(self) -> None:
        """Run queued steps forever (cancel to stop)."""
        while True:
            while not self.queue:
                self._wake.clear()
                await self._wake.wait()
            item = self.queue.popleft()
            self.current = item
            self._fault = None
            name = steps_mod.to_command(item.step)[0]
            label = getattr(item.step, "label", "") or name
            t0 = self.swarm.mission_time_s()
            self.swarm.reply("running", item.command_id, f"{label} started")
            self._task = asyncio.create_task(self.execute(item.step))
            result = "done"
            failed: FormupError | None = None
            try:
                await self._task
                self.swarm.reply("done", item.command_id, f"{label} done")
            except asyncio.CancelledError:
                runner_cancelled = asyncio.current_task().cancelling()  # type: ignore[union-attr]
                if self._fault is not None and not runner_cancelled:
                    failed = StepFailed(self._fault)
                else:
                    result = "failed: preempted"
                    self.swarm.reply("failed", item.command_id, "preempted")
                    if runner_cancelled:
                        raise
            except FormupError as exc:
                failed = exc
            finally:
                if self.current is item and failed is None:
                    self.timeline.append((label, t0, self.swarm.mission_time_s(), result))
                    self.current = None
            if failed is not None:
                self.swarm.reply("failed", item.command_id, str(failed))
                self.timeline.append((label, t0, self.swarm.mission_time_s(), f"failed: {failed}"))
                self.current = None
                await self._stop_mission(item.step, label, failed, self._fault is not None)

    async def _stop_mission(
        self, step: Any, label: str, exc: FormupError, faulted: bool = False
    ) -> None:
        """After a failed step: drop the queue and apply the step's policy (module docstring).
        ``faulted``: failed from outside (:meth:`fault`), so a wait step did not apply its own."""
        kind = steps_mod.to_command(step)[0]
        policy = getattr(step, "policy", None) or FAILURE_POLICY.get(kind, "hold")
        for q in self.queue:
            self.swarm.reply("failed", q.command_id, f"not run: step {label!r} failed")
        self.queue.clear()
        if self.swarm.failure is None:
            kept = "land" if policy == "land" else "hold"
            self.swarm.failure = MissionFailed(label, str(exc), kept)
        if kind == "wait" and not faulted:
            return  # _do_wait applied its policy before it raised
        try:
            if policy == "land" and (kind != "land" or faulted):
                self.swarm.say(f"step {label!r} failed: landing every vehicle")
                await self._do_land(step)
            elif policy != "land":  # hold, and a wait's abort (the queue is already dropped)
                self.swarm.set_reference(ref_mod.Constant(self.swarm.reference_point()))
        except FormupError as e2:  # the policy itself failed: say so, land_all tries again
            self.swarm.say(f"after step {label!r} failed, {policy} failed too: {e2}")

    # -- one step ----------------------------------------------------------------------------

    async def execute(self, step: Any) -> None:
        kind = steps_mod.to_command(step)[0]
        handler = getattr(self, f"_do_{kind}")
        await handler(step)

    async def _do_arm(self, step: Any) -> None:
        await self.swarm.apply("arm", {})
        await self._until_all("ARMED", 15.0, "armed")

    async def _do_takeoff(self, step: Any) -> None:
        await self.swarm.apply("takeoff", {"altitude_m": step.altitude_m})
        await self._until_all("OFFBOARD", 40.0, f"at {step.altitude_m} m with the law on",
                              self.swarm.clock)  # fmt: skip
        self.swarm.start_mission_clock()

    async def _until_all(
        self, flag: str, timeout_s: float, what: str, clock: Clock | None = None
    ) -> None:
        """Every vehicle's state shows ``flag`` within ``timeout_s`` (of ``clock``, as
        :meth:`_until`); else name those that do not (hosted elsewhere: their process said why
        in its own output)."""
        try:
            await self._until(lambda: self.swarm.all_flag(flag), timeout_s, what, clock)
        except StepFailed:
            ids = self.swarm.ids
            missing = [ids[k] for k in range(len(ids)) if not (self.swarm.flags_of(k) or 0)
                       & StateFlags[flag]]  # fmt: skip
            names = ", ".join(missing)
            raise StepFailed(f"vehicle {names} not {what} within {timeout_s:g} s") from None

    async def _do_land(self, step: Any) -> None:
        await self.swarm.apply("land", {})
        await self._until(lambda: self.swarm.all_landed(), 60.0, "every vehicle landed")

    async def _do_disarm(self, step: Any) -> None:
        await self.swarm.apply("disarm", {})
        await self._until(lambda: not self.swarm.any_flag("ARMED"), 10.0, "every vehicle disarmed")

    async def _do_form(self, step: Any) -> None:
        await self.swarm.apply("form", steps_mod.to_command(step)[1])
        await sleep_for(self.swarm.clock, float(step.transition_s or 0.0))

    async def _do_topology(self, step: Any) -> None:
        await self.swarm.apply("topology", steps_mod.to_command(step)[1])

    async def _do_law(self, step: Any) -> None:
        await self.swarm.apply("law", steps_mod.to_command(step)[1])

    async def _do_leader(self, step: Any) -> None:
        index = self.swarm.index_of(step.vehicle)
        if index not in self.swarm.hosted_indices():
            raise StepFailed(f"vehicle {step.vehicle} is not hosted by the coordinator process")
        await self.swarm.apply("leader", {"vehicle": step.vehicle})

    async def _do_hold(self, step: Any) -> None:
        self.swarm.set_reference(ref_mod.Constant(self.swarm.reference_point()))
        if step.duration_s is not None:
            await sleep_for(self.swarm.clock, step.duration_s)

    async def _do_move(self, step: Any) -> None:
        self.swarm.set_reference(step.reference_from(self.swarm.reference_point()))
        await sleep_for(self.swarm.clock, step.duration_s)

    async def _do_track(self, step: Any) -> None:
        self.swarm.set_reference(step.reference_from(self.swarm.reference_point()))
        await sleep_for(self.swarm.clock, step.duration_s)

    async def _do_wait(self, step: Any) -> None:
        def holds() -> bool:
            value = self.swarm.condition_value(step.condition)
            return math.isfinite(value) and value < step.value_m

        try:
            await self._until(
                holds, step.timeout_s, f"{step.condition} < {step.value_m} m", self.swarm.clock
            )
        except StepFailed:
            if step.policy == "land":
                await self._do_land(step)
            else:
                self.swarm.set_reference(ref_mod.Constant(self.swarm.reference_point()))
                if step.policy == "abort":
                    for q in self.queue:
                        self.swarm.reply("failed", q.command_id, "mission aborted")
                    self.queue.clear()
            raise

    async def _until(
        self, pred: Callable[[], bool], timeout_s: float, what: str, clock: Clock | None = None
    ) -> None:
        """Poll ``pred`` every 0.05 s of ``clock`` (a mission condition: the runtime clock; by
        default the wall clock, for what waits on the autopilots: arming, landing)."""
        clock = clock or self.swarm.wall
        t0 = clock.now_s()
        while not pred():
            if clock.now_s() - t0 > timeout_s:
                raise StepFailed(f"{what}: not within {timeout_s:g} s")
            await sleep_for(clock, 0.05)


def apply_to_plan(plan: Any, n: int, ids: list[str], command: str, args: Mapping[str, Any],
                  now_s: float) -> None:  # fmt: skip
    """Apply a plan change (form, topology, law, leader) to ``plan``: the same in every process
    (the step's own :meth:`~coordinator.mission.steps.StepBase.apply_to_plan`).

    Raises :class:`FormupError` if the change is invalid for this swarm (the coordinator checks
    before it broadcasts, so a follower process raising here means mismatched swarm files).
    """
    if command not in steps_mod.PLAN_COMMANDS:
        raise StepFailed(f"not a plan command: {command}")
    steps_mod.from_command(command, args).apply_to_plan(plan, ids, now_s)


def swarm_condition(plan: Any, pos_ned_m: np.ndarray, now_s: float, ref_m: np.ndarray,
                    condition: str) -> float:  # fmt: skip
    """The value a wait step compares: max formation error or centroid distance (m)."""
    x = ned_to_paper(pos_ned_m)[:, :2]
    if not np.all(np.isfinite(x)):
        return math.inf
    w = plan.weights()
    if condition == "formation_below":
        return float(np.max(formation_errors(x, plan.slots_m(now_s), w)))
    if condition == "centroid_within":
        if not np.all(np.isfinite(ref_m)):
            return math.inf
        return float(np.linalg.norm(weighted_centroid(x, w) - ref_m))
    raise StepFailed(f"unknown condition {condition!r}")
