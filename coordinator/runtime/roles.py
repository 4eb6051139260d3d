"""The two roles a supervisor's process plays: the coordinator, or a follower.

The *coordinator* hosts the leader's agent. It waits until every vehicle's agent is alive (their
liveliness tokens), then runs the steps (:mod:`coordinator.runtime.executor`): by default ``arm``
and ``takeoff`` to the swarm's altitude first, then the mission's steps, then ``land``
(``exit_when_done``). It also watches the flight: a vehicle that stops showing OFFBOARD (the law
no longer flies it) while nobody told it to land fails the running step under that step's policy
(:meth:`~coordinator.runtime.executor.Executor.fault`): that is how a failsafe, a pilot taking
over, or a process stopping its agents reaches the mission. So does a vehicle whose flags show
FAILSAFE (its process landed it for a sensor fault of its own:
:meth:`~coordinator.runtime.vehicles.Fleet.watch_sensors`), from arming on.

A *follower* hosts other vehicles: it flies what the coordinator applies and ends once its
vehicles, told to land, have disarmed.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from coordinator.bus.codec import EventMsg, StateFlags
from coordinator.bus.session import Bus
from coordinator.link.linkerrors import LinkTimeout
from coordinator.runtime.clock import Clock
from coordinator.runtime.executor import Executor
from coordinator.runtime.vehicles import Fleet
from coordinator.runtime.view import SwarmView

#: the liveliness id the coordinator process declares (coordinator.mission.api waits for it)
COORDINATOR_ID = "coordinator"
#: how often (s) the coordinator looks at every vehicle's OFFBOARD flag
WATCH_PERIOD_S = 0.1


class Coordinator:
    """Runs ``steps`` (``(command, args)`` pairs) on ``executor`` once every agent is alive."""

    def __init__(
        self,
        executor: Executor,
        bus: Bus,
        view: SwarmView,
        fleet: Fleet,
        wall: Clock,
        say: Callable[[str], None],
        event: Callable[[str, str], None],
        stop: asyncio.Event,
        *,
        steps: Sequence[tuple[str, Mapping[str, Any]]] = (),
        altitude_m: Callable[[], float],
        auto_takeoff: bool = True,
        exit_when_done: bool = False,
        alive_timeout_s: float = 120.0,
    ) -> None:
        self.executor = executor
        self.bus = bus
        self.view = view
        self.fleet = fleet
        self.wall = wall
        self.say = say
        self.event = event
        self.stop = stop
        self.steps = list(steps)
        self.altitude_m = altitude_m
        self.auto_takeoff = auto_takeoff
        self.exit_when_done = exit_when_done
        self.alive_timeout_s = alive_timeout_s
        #: vehicles seen flown by the law since the last land (:meth:`watch`)
        self.flown: set[int] = set()
        #: a land or disarm was applied and no takeoff since: vehicles leave the law as told
        self.landing_ordered = False
        #: vehicles whose FAILSAFE flag has failed a step (until the flag goes)
        self.faulted: set[int] = set()

    # -- watching the flight -----------------------------------------------------------------

    def landing(self) -> None:
        """Every vehicle is told to land or disarm: losing OFFBOARD is expected from now until
        the next takeoff (a vehicle of another process still shows OFFBOARD for a few cycles
        after the land was sent: it must not count as flown again and then as lost)."""
        self.landing_ordered = True
        self.flown.clear()

    def taking_off(self) -> None:
        """A takeoff was applied: from now a vehicle that leaves the law fails the step."""
        self.landing_ordered = False

    def watch(self) -> None:
        """Fail the running step for each vehicle that lost OFFBOARD since the last look, or
        that shows FAILSAFE."""
        ids = self.view.ids
        for k in range(len(ids)):
            flags = self.view.flags_of(k) or 0
            if not flags & StateFlags.FAILSAFE:
                self.faulted.discard(k)
            elif k not in self.faulted and not self.stop.is_set():
                self.faulted.add(k)
                self.flown.discard(k)  # its landing is this fault, not a second one
                why = self.fleet.faults.get(k) or (
                    f"vehicle {ids[k]}: its process landed it for a fault of its own "
                    "(see that process's output)"
                )
                self.executor.fault(why)
        if self.landing_ordered:
            return
        for k in range(len(ids)):
            if k in self.faulted:
                continue
            if (self.view.flags_of(k) or 0) & StateFlags.OFFBOARD:
                self.flown.add(k)
            elif k in self.flown:
                self.flown.discard(k)
                if self.stop.is_set():
                    continue
                why = self.fleet.left.get(k) or (
                    f"vehicle {ids[k]}: the formation law no longer flies it (its process "
                    "stopped its agent without a land: see that process's output)"
                )
                if not self.executor.fault(why) and k not in self.fleet.autopilots:
                    self.say(why)  # no step to fail; a vehicle hosted here said it already

    async def _watch(self) -> None:
        while True:
            self.watch()
            await asyncio.sleep(WATCH_PERIOD_S)

    # -- the mission -------------------------------------------------------------------------

    async def _wait_alive(self) -> None:
        watch = self.bus.watch_alive()
        t0 = self.wall.now_s()
        ids = set(self.view.ids)
        while not ids <= watch.alive:
            if self.wall.now_s() - t0 > self.alive_timeout_s:
                missing = sorted(ids - watch.alive)
                raise LinkTimeout(f"agents {missing}", self.alive_timeout_s, "liveliness")
            await asyncio.sleep(0.05)

    async def _until_idle(self, runner: asyncio.Task[None]) -> None:
        await asyncio.sleep(0.1)
        while not self.executor.idle():
            if runner.done():
                runner.result()
            await asyncio.sleep(0.1)

    async def run(self) -> None:
        """Queue the steps and run them; with ``exit_when_done``, land and return at the end
        (under a failed step's ``hold``, once an operator has landed the swarm)."""
        await self._wait_alive()
        ex = self.executor
        if self.auto_takeoff:
            ex.submit("arm", {}, preempt=False)
            ex.submit("takeoff", {"altitude_m": self.altitude_m()}, preempt=False)
        for command, args in self.steps:
            ex.submit(command, args, preempt=False)
        runner = asyncio.create_task(ex.run())
        watcher = asyncio.create_task(self._watch())
        try:
            if not self.exit_when_done:
                await runner
                return
            await self._until_idle(runner)
            failure = ex.swarm.failure
            if failure is None:
                self.event("done", "mission done")
            else:
                self.event("failed", str(failure))
                if failure.policy == "hold":  # the operator lands it (formup cmd land, Ctrl-C)
                    self.say("holding: `formup cmd land` or Ctrl-C lands the swarm")
                    while self.view.any_flag("ARMED"):
                        if runner.done():
                            runner.result()
                        await asyncio.sleep(0.2)
            if self.view.any_flag("ARMED"):  # every process lands its vehicles
                ex.submit("land", {}, preempt=False)
                await self._until_idle(runner)
            self.stop.set()
        finally:
            for task in (watcher, runner):
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task


class Follower:
    """A process without the leader: flies what the coordinator applies, until landed."""

    def __init__(
        self, bus: Bus, fleet: Fleet, say: Callable[[str], None], stop: asyncio.Event
    ) -> None:
        self.bus = bus
        self.fleet = fleet
        self.say = say
        self.stop = stop

    def _on_coordinator_event(self, ev: EventMsg) -> None:
        """Echo the coordinator's mission events (clock started, mission done)."""
        if not ev.command_id and ev.state in ("running", "done", "failed"):
            self.say(f"{ev.detail} (coordinator)")

    async def run(self) -> None:
        self.bus.subscribe_events(self._on_coordinator_event)
        fleet = self.fleet
        while True:
            await asyncio.sleep(0.2)
            if fleet.landing and all(not ap.link.state.armed for ap in fleet.autopilots.values()):
                self.stop.set()
                return
