"""The supervisor: hosts some (or all) agents of a swarm in one process and owns their tasks.

It composes one-job parts and wires them to the bus:

- :mod:`coordinator.runtime.vehicles` (:class:`Fleet`): the hosted vehicles' lifecycle: connect,
  readiness, arm, takeoff, the formation agents, land; the link/autopilot factory is injectable;
- :mod:`coordinator.runtime.view` (:class:`SwarmView`): every vehicle's flags and position as
  known here, and the leader's reference;
- :mod:`coordinator.runtime.roles`: the coordinator (the process hosting the leader: it runs the
  mission's steps through :mod:`coordinator.runtime.executor`, and fails the running step when a
  vehicle leaves the law on its own) or a follower;
- :mod:`coordinator.runtime.telemetry`: idle states, metrics, statuses;
- :mod:`coordinator.runtime.recording`: the 20 Hz recording (t = 0 when the mission clock
  starts, at the first takeoff's end);
- :mod:`coordinator.runtime.origin`: the swarm frame's origin across processes.

The supervisor itself holds what they share: the plan, the latest states and their
subscriptions, the replies and events, the ``apply`` broadcast (a plan change or flight command
that every process carries out for its own vehicles), the vehicle claims, and the run and
shutdown. It is the executor's :class:`~coordinator.runtime.port.CoordinatorPort`.

A failed step stops the mission (:mod:`coordinator.runtime.executor`): the later steps are
dropped (each replied ``failed: not run``), the swarm holds or lands as the step's policy says,
and :attr:`Supervisor.failure` holds the :class:`~coordinator.errors.MissionFailed` that the
CLI reports (exit 4). Under ``hold`` a mission run (``exit_when_done``) keeps the swarm in the
air until an operator lands it (``formup cmd land``, Ctrl-C).

Shutdown (the mission's end, Ctrl-C, SIGTERM): the agents stop, and every vehicle is brought to a
hold (PX4 AUTO.LOITER; ArduPilot a level hover, kept alive) and then landed; setpoints never stop
while a vehicle is in the air in an attitude-target mode.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from coordinator.bus.codec import CommandMsg, EventMsg, MetricsMsg, VehicleStateMsg
from coordinator.bus.session import Bus
from coordinator.errors import FormupError, MissionFailed, VehicleError
from coordinator.link.autopilot import Autopilot
from coordinator.runtime import claims
from coordinator.runtime.agent import Agent
from coordinator.runtime.batch import AgentGroup, derived
from coordinator.runtime.broadcast import ApplyBroadcast
from coordinator.runtime.clock import Clock, MonotonicClock
from coordinator.runtime.executor import Executor
from coordinator.runtime.origin import SWARM_ORIGIN_COMMAND, SWARM_ORIGIN_REQUEST, OriginExchange
from coordinator.runtime.plan import Plan
from coordinator.runtime.port import Reference
from coordinator.runtime.recording import RECORD_BUDGET_BYTES, Recorder, Recording
from coordinator.runtime.roles import COORDINATOR_ID, Coordinator, Follower
from coordinator.runtime.states import StateExchange
from coordinator.runtime.telemetry import METRICS_FULL_N, Telemetry
from coordinator.runtime.vehicleclock import VehicleClock
from coordinator.runtime.vehicles import (
    HOVER_THRUST_PARAMS,
    SETPOINT_RATE_HZ,
    STREAM_REQUESTS,
    Connect,
    Fleet,
    HostedVehicle,
    autopilot_hover_thrust,
    connect_hosted,
)
from coordinator.runtime.view import SwarmView

__all__ = [  # the names other packages import from here
    "COORDINATOR_ID", "HOVER_THRUST_PARAMS", "METRICS_FULL_N", "RECORD_BUDGET_BYTES",
    "SETPOINT_RATE_HZ", "STREAM_REQUESTS", "SWARM_ORIGIN_COMMAND", "SWARM_ORIGIN_REQUEST",
    "HostedVehicle", "Recording", "Supervisor", "autopilot_hover_thrust",
]  # fmt: skip


class Supervisor:
    """Runs the agents of ``hosted`` vehicles (indices into ``vehicle_ids``) over ``bus``.

    ``steps`` are ``(command, args)`` pairs the coordinator runs after ``arm`` and ``takeoff``
    (``auto_takeoff``); ``exit_when_done`` lands and returns once they have run. ``connect``
    reaches a hosted vehicle (default: its MAVLink link and autopilot profile).
    """

    def __init__(
        self,
        bus: Bus,
        vehicle_ids: list[str],
        hosted: Sequence[HostedVehicle],
        plan: Plan,
        steps: Sequence[tuple[str, Mapping[str, Any]]] = (),
        *,
        auto_takeoff: bool = True,
        exit_when_done: bool = False,
        rate_hz: float = 50.0,
        clock: Clock | None = None,
        on_line: Callable[[str], None] = print,
        record_hz: float = 20.0,
        metrics_hz: float = 10.0,
        check_step: Callable[[Any], None] | None = None,
        alive_timeout_s: float | None = None,
        ready_timeout_s: float = 90.0,
        host_free_only: bool = False,
        command: str = "formup",
        connect: Connect = connect_hosted,
    ) -> None:
        self.bus = bus
        self.ids = vehicle_ids
        self.plan = plan
        self.initial_steps = list(steps)
        self.auto_takeoff = auto_takeoff
        self.exit_when_done = exit_when_done
        self.rate_hz = rate_hz
        self.clock = clock or MonotonicClock()
        #: protocol timeouts (connection, liveliness, landing) stay on the wall clock whatever
        #: the time base (:mod:`coordinator.runtime.vehicleclock`)
        self.wall: Clock = MonotonicClock()
        self.vehicle_time = isinstance(self.clock, VehicleClock)
        #: the log line sink (replaceable: the parts call it through the supervisor)
        self.say = on_line
        self._check_step = check_step
        #: True: host only the vehicles no other process claims (``formup run`` without
        #: ``--vehicles``); False: a vehicle claimed elsewhere stops this process
        self.host_free_only = host_free_only
        self.command = command
        #: called (in a thread: it may block) once the claims are settled, before any port
        #: opens: the command's recording starts there, so a process that stops at its claim
        #: records nothing and prints only its one line
        self.on_claimed: Callable[[], None] | None = None
        #: how long the coordinator waits for every agent (others may still wait for readiness)
        self.alive_timeout_s = alive_timeout_s or ready_timeout_s + 30.0
        #: why the mission stopped early (None: it did not), set by the executor
        self.failure: MissionFailed | None = None
        self.process_id = f"p{os.getpid()}-{id(self) & 0xFFFF:x}"
        self.exchange = StateExchange(bus, vehicle_ids, plan, self.clock)
        #: the latest state of every vehicle this process reads
        self.states = self.exchange.store
        self.mission_t0_s: float | None = None
        self.events: list[str] = []
        self._stop = asyncio.Event()

        def say(line: str) -> None:  # the parts log through whatever ``self.say`` is then
            self.say(line)

        self._log = say

        hosted = list(hosted)
        frame = next((h.link.frame for h in hosted if h.link.frame is not None), None)
        self.origin = OriginExchange(bus, self.process_id, frame, self.clock, say)
        self.fleet = Fleet(
            vehicle_ids, hosted, plan, self.clock, self.wall, self.states, bus, self.origin,
            self.publish_state, say, self.event, self._stop, rate_hz=rate_hz,
            ready_timeout_s=ready_timeout_s, connect=connect,
        )  # fmt: skip
        self.view = SwarmView(vehicle_ids, plan, self.clock, self.fleet, self.states)
        self.recorder = Recorder(record_hz, self.clock, len(vehicle_ids),
                                 lambda: self.mission_t0_s, self._sample)  # fmt: skip
        if self.vehicle_time:
            self.fleet.agent_group.after_batch = self.recorder.record_at
        self.telemetry = Telemetry(
            bus, vehicle_ids, plan, self.clock, self.view, self.fleet, self.publish_state,
            self.phase_name, lambda: self.is_coordinator, record_hz=record_hz,
            metrics_hz=metrics_hz,
        )  # fmt: skip
        self.broadcast = ApplyBroadcast(
            bus, self.process_id, vehicle_ids, plan, self.clock, self.fleet, say,
            lambda: self.is_coordinator, self._resubscribe,
        )  # fmt: skip
        self.executor = Executor(self)
        self.coordinator: Coordinator | None = None
        #: this process hosts the leader (at the start, after the claims): it coordinates
        self.is_coordinator = any(h.index == plan.graph.leader for h in hosted)

    # -- the parts, as the commands, the benchmarks and the tests read them -------------------

    @property
    def hosted(self) -> list[HostedVehicle]:
        return self.fleet.hosted

    @property
    def autopilots(self) -> dict[int, Autopilot]:
        return self.fleet.autopilots

    @property
    def agents(self) -> dict[int, Agent]:
        return self.fleet.agents

    @property
    def agent_tasks(self) -> dict[int, asyncio.Task[None]]:
        return self.fleet.agent_tasks

    @property
    def agent_group(self) -> AgentGroup:
        return self.fleet.agent_group

    @property
    def lost(self) -> set[str]:
        return self.fleet.lost

    @property
    def recording(self) -> Recording:
        return self.recorder.recording

    @property
    def slots(self) -> np.ndarray:
        return derived(self.plan).slots_m(self.clock.now_s()).copy()

    @property
    def weights(self) -> np.ndarray:
        return derived(self.plan).weights.copy()

    @property
    def settings(self) -> Any:
        return self.plan.settings

    def start_agent(self, index: int) -> None:
        """Hand connected vehicle ``index`` to its agent now (:meth:`Fleet.start_agent`)."""
        self.fleet.start_agent(index)

    def metrics(self) -> MetricsMsg:
        return self.telemetry.metrics()

    def phase_name(self) -> str:
        """The running step's label (or kind); empty when none runs."""
        cur = self.executor.current
        if cur is None:
            return ""
        from coordinator.mission import steps as steps_mod

        return getattr(cur.step, "label", "") or steps_mod.to_command(cur.step)[0]

    def _sample(self, now: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        pos, eul = self.view.positions()
        return pos, eul, self.view.leader_ref(), derived(self.plan).slots_m(now).copy()

    # -- the executor's port (coordinator.runtime.port.CoordinatorPort) ----------------------

    def hosted_indices(self) -> set[int]:
        return {h.index for h in self.fleet.hosted}

    def index_of(self, vehicle: int | str) -> int:
        vid = str(vehicle)
        if vid not in self.ids:
            raise FormupError(f"no vehicle {vid} in this swarm (have {self.ids})")
        return self.ids.index(vid)

    def mission_time_s(self) -> float:
        """Seconds since the mission clock started (NaN before: arm and the first takeoff)."""
        if self.mission_t0_s is None:
            return math.nan
        return self.clock.now_s() - self.mission_t0_s

    def start_mission_clock(self) -> None:
        if self.mission_t0_s is None:
            self.mission_t0_s = self.clock.now_s()
            self.event("running", "mission clock started")

    def flags_of(self, index: int) -> int | None:
        return self.view.flags_of(index)

    def all_flag(self, name: str) -> bool:
        return self.view.all_flag(name)

    def any_flag(self, name: str) -> bool:
        return self.view.any_flag(name)

    def all_landed(self) -> bool:
        return self.view.all_landed()

    def reference_point(self) -> np.ndarray:
        return self.view.reference_point()

    def set_reference(self, reference: Reference) -> None:
        self.view.set_reference(reference)

    def condition_value(self, condition: str) -> float:
        return self.view.condition_value(condition)

    def check_step(self, step: Any) -> None:
        if self._check_step is not None:
            self._check_step(step)

    def reply(self, state: str, command_id: str, detail: str,
              data: Mapping[str, Any] | None = None) -> None:  # fmt: skip
        """An event for a step (published by the coordinator only) and a log line."""
        if state in ("running", "done", "failed", "rejected"):
            self.say(f"step {command_id}: {state}: {detail}")
        if self.is_coordinator:
            with contextlib.suppress(FormupError):
                self.bus.publish_event(
                    EventMsg(state, command_id, detail, dict(data or {}), self.clock.now_s())
                )

    def event(self, state: str, detail: str) -> None:
        """An unsolicited event (lost vehicles, mission clock) and a log line."""
        self.events.append(detail)
        self.say(detail)
        with contextlib.suppress(FormupError):
            self.bus.publish_event(EventMsg(state, "", detail, {}, self.clock.now_s()))

    async def apply(self, command: str, args: Mapping[str, Any]) -> None:
        """Broadcast a plan or flight command to every process and carry it out here
        (:mod:`coordinator.runtime.broadcast`)."""
        if command in ("land", "disarm") and self.coordinator is not None:
            self.coordinator.landing()  # the vehicles leaving the law are told to
        elif command == "takeoff" and self.coordinator is not None:
            self.coordinator.taking_off()
        await self.broadcast.send(command, args)

    # -- states in and out (coordinator.runtime.states) -------------------------------------

    def sources(self) -> list[str]:
        """Vehicle ids this process subscribes to (:meth:`StateExchange.sources`)."""
        return self.exchange.sources(sorted(self.hosted_indices()), self.is_coordinator)

    def publish_state(self, msg: VehicleStateMsg) -> None:
        """A hosted vehicle's state, to this process's agents and every other process."""
        self.exchange.publish(msg)

    def _resubscribe(self, force: bool = False) -> None:
        self.exchange.resubscribe(self.sources, force)

    # -- commands from the bus ---------------------------------------------------------------

    def _on_command(self, msg: CommandMsg) -> None:
        if self.origin.on_command(msg) or self.broadcast.on_command(msg):
            return
        if self.is_coordinator:  # a step from `formup cmd`, the API, the dashboard
            self.executor.submit(msg.command, msg.args, msg.command_id, msg.source)

    # -- run and shutdown --------------------------------------------------------------------

    def stop(self) -> None:
        """Ask the agents to stop; :meth:`run` then holds and lands every vehicle."""
        self._stop.set()

    async def _claim(self) -> None:
        """Claim the hosted vehicles before any port opens (:mod:`coordinator.runtime.claims`):
        drop those another process flies (``host_free_only``), else stop naming it."""
        fleet = self.fleet
        lost = await claims.claim(self.bus, [h.vehicle_id for h in fleet.hosted], self.command)
        if not lost:
            return
        if not self.host_free_only:
            raise VehicleError("; ".join(
                f"vehicle {v} is already flown by {c.describe()}: this process opened no port"
                for v, c in sorted(lost.items())
            ))  # fmt: skip
        for v, c in sorted(lost.items()):
            self.say(f"vehicle {v}: flown by {c.describe()}, not here")
        fleet.hosted = [h for h in fleet.hosted if h.vehicle_id not in lost]
        if not fleet.hosted:
            raise VehicleError("every vehicle of the swarm is flown by another process")
        self.is_coordinator = any(h.index == self.plan.graph.leader for h in fleet.hosted)
        self._resubscribe(force=True)

    def _role(self) -> Coordinator | Follower:
        if not self.is_coordinator:
            return Follower(self.bus, self.fleet, self._log, self._stop)
        self.coordinator = Coordinator(
            self.executor, self.bus, self.view, self.fleet, self.wall, self._log, self.event,
            self._stop, steps=self.initial_steps,
            altitude_m=lambda: self.plan.settings.altitude_m, auto_takeoff=self.auto_takeoff,
            exit_when_done=self.exit_when_done, alive_timeout_s=self.alive_timeout_s,
        )  # fmt: skip
        return self.coordinator

    async def run(self) -> None:
        """Fly until the steps are done (``exit_when_done``) or :meth:`stop`; then land all."""
        await self._claim()
        if self.on_claimed is not None:
            await asyncio.to_thread(self.on_claimed)
        self._resubscribe()
        self.bus.subscribe_commands(self._on_command)
        if self.is_coordinator:  # `formup cmd` and the API wait for this token
            self.bus.declare_alive(COORDINATOR_ID)
        try:
            async with asyncio.TaskGroup() as tg:
                await self.fleet.connect_all()
                telemetry = tg.create_task(self.telemetry.run())
                record = tg.create_task(self.recorder.run())
                role = tg.create_task(self._role().run())
                stopper = tg.create_task(self._stop.wait())
                done, _ = await asyncio.wait({role, stopper}, return_when=asyncio.FIRST_COMPLETED)
                if role in done:
                    role.result()
                self._stop.set()
                telemetry.cancel()
                record.cancel()
                role.cancel()
        finally:
            if self.is_coordinator:  # Ctrl-C or an error: the other processes land theirs too
                with contextlib.suppress(FormupError):
                    self.bus.publish_command(CommandMsg(
                        "apply", f"{self.process_id}-land", {"command": "land", "args": {}},
                        self.process_id, self.clock.now_s(),
                    ))  # fmt: skip
            await asyncio.shield(self.land_all())

    async def land_all(self, timeout_s: float = 40.0) -> None:
        """Stop the agents, hold, land every connected vehicle, wait for it to disarm."""
        await self.fleet.land_all(timeout_s)
