"""The vehicles this process hosts: connect, arm, take off, fly the law, land, and their flags.

:class:`Fleet` owns each hosted vehicle's :class:`~coordinator.link.autopilot.Autopilot` and its
formation :class:`~coordinator.runtime.agent.Agent`. It reaches the vehicles only through
``connect`` (default :func:`connect_hosted`: the MAVLink link and its autopilot profile), which a
test or a benchmark may replace.

1. :meth:`Fleet.connect_all`: every hosted vehicle at once: wait for its HEARTBEAT (the PX4 or
   ArduPilot profile from it or from the configuration), read the hover thrust unless the swarm
   file sets it, request the streams the law needs (ATTITUDE and LOCAL_POSITION_NED at 50 Hz),
   wait for the autopilot's own readiness (EKF origin, position estimate, pre-arm checks, GPS; at
   most ``ready_timeout_s``), announce the agent with a liveliness token. A vehicle that fails
   here (port in use) stops the start at once; several not ready are each named.
2. :meth:`Fleet.arm`: enter the attitude-target mode with setpoints already streaming (PX4:
   setpoints first, then OFFBOARD; ArduPilot: GUID_OPTIONS for raw thrust, then GUIDED_NOGPS),
   level at zero thrust, arm. :meth:`Fleet.takeoff`: climb at once (inside PX4's 10 s pre-flight
   disarm), then hand over to the formation law (:meth:`Fleet.start_agent`).
3. :meth:`Fleet.watch_modes`: a vehicle whose autopilot leaves the mode the law flies it in on its
   own (a failsafe: offboard loss, datalink loss, a pilot's switch) is no longer flown by the law:
   its agent stops, its flags lose OFFBOARD, and ``on_left`` says so (the coordinator fails the
   running step: :mod:`coordinator.runtime.roles`).
   :meth:`Fleet.watch_sensors`: a vehicle in the air whose autopilot reports a sensor of its
   estimate unhealthy (:mod:`coordinator.link.sensorwatch`) is landed at once, its agent stopped,
   its flags carry FAILSAFE and ``faults`` says why (the coordinator fails the running step: a
   vehicle that flies on a dead-reckoned estimate drags the formation after it).
4. :meth:`Fleet.land_all` (shutdown): every vehicle to a hold (PX4 AUTO.LOITER; ArduPilot a level
   hover, kept alive), then landed; setpoints never stop while a vehicle is in the air in an
   attitude-target mode.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from coordinator.bus.codec import StateFlags, VehicleStateMsg
from coordinator.bus.session import Bus
from coordinator.errors import EXIT_VEHICLE, ConfigError, FormupError, VehicleError, exit_code
from coordinator.link.autopilot import Autopilot
from coordinator.link.flight import AttitudeTarget, FlightConfig
from coordinator.link.linkconfig import LinkConfig
from coordinator.link.linkerrors import CommandTimeout
from coordinator.link.profiles import VehicleUnreachable, connect_vehicle
from coordinator.link.readiness import NotReady
from coordinator.link.sensorwatch import SensorWatch, sensor_names
from coordinator.runtime.agent import Agent, io_from_autopilot
from coordinator.runtime.batch import AgentGroup
from coordinator.runtime.clock import Clock
from coordinator.runtime.origin import OriginExchange
from coordinator.runtime.plan import Plan
from coordinator.runtime.store import LatestStore
from coordinator.runtime.vehicleclock import VehicleClock

_LANDED_STATES = (1,)  # MAV_LANDED_STATE_ON_GROUND
#: connection failures that are bounded waits: every vehicle's is waited for and reported
_WAITS = (NotReady, VehicleUnreachable)
#: how often (Hz) an agent publishes its SetpointMsg (law terms, for the dashboard and logs)
SETPOINT_RATE_HZ = 10.0
#: rounds of message-interval requests before a vehicle's connection fails (each round is the
#: link's own retries: 3 sends in 1.5 s; seen unanswered once with 500 vehicles on one host)
STREAM_REQUESTS = 3
#: the parameter that holds an autopilot's hover thrust (0..1), by profile name
HOVER_THRUST_PARAMS = {"px4": "MPC_THR_HOVER", "ardupilot": "MOT_THST_HOVER"}


@dataclass(frozen=True)
class HostedVehicle:
    """A vehicle whose agent runs here: its bus id, connection and flight configuration."""

    index: int
    vehicle_id: str
    connection: str
    system_id: int
    flight: FlightConfig
    link: LinkConfig = field(default_factory=LinkConfig)


#: how a hosted vehicle is reached: its connected autopilot (HEARTBEAT heard, profile chosen)
Connect = Callable[[HostedVehicle], Awaitable[Autopilot]]


async def connect_hosted(h: HostedVehicle) -> Autopilot:
    """The MAVLink link to ``h`` and its autopilot profile (the first HEARTBEAT within the
    flight config's ``connect_timeout_s``)."""
    return await connect_vehicle(h.connection, h.flight, h.link, name=f"vehicle {h.vehicle_id}",
                                 timeout_s=h.flight.connect_timeout_s)  # fmt: skip


async def autopilot_hover_thrust(ap: Autopilot) -> tuple[str, float]:
    """Read the autopilot's hover thrust (PARAM_REQUEST_READ of :data:`HOVER_THRUST_PARAMS`)
    into ``ap.hover``; returns ``(parameter, value)``. ConfigError when it is outside
    (0.05, 0.95), LinkTimeout when unanswered."""
    name = HOVER_THRUST_PARAMS[ap.name]
    value = await ap.link.param_get(name)
    if not 0.05 < value < 0.95:
        raise ConfigError(ap.link.name, name, f"hover thrust {value:g} is not in (0.05, 0.95)")
    ap.hover.hover_thrust = value
    return name, value


class Fleet:
    """The hosted vehicles (``hosted``, indices into ``ids``) of one process."""

    def __init__(
        self,
        ids: Sequence[str],
        hosted: Sequence[HostedVehicle],
        plan: Plan,
        clock: Clock,
        wall: Clock,
        states: LatestStore[str, VehicleStateMsg],
        bus: Bus,
        origin: OriginExchange,
        publish_state: Callable[[VehicleStateMsg], None],
        say: Callable[[str], None],
        event: Callable[[str, str], None],
        stop: asyncio.Event,
        *,
        rate_hz: float = 50.0,
        ready_timeout_s: float = 90.0,
        connect: Connect = connect_hosted,
    ) -> None:
        self.ids = list(ids)
        self.hosted = list(hosted)
        self.plan = plan
        self.clock = clock
        self.wall = wall
        self.states = states
        self.bus = bus
        self.origin = origin
        self.publish_state = publish_state
        self.say = say
        self.event = event
        self.stop = stop
        self.rate_hz = rate_hz
        self.ready_timeout_s = ready_timeout_s
        self.connect = connect
        self.autopilots: dict[int, Autopilot] = {}
        self.agents: dict[int, Agent] = {}
        self.agent_tasks: dict[int, asyncio.Task[None]] = {}
        #: vehicles told to land (by a land command or at shutdown)
        self.landing: set[int] = set()
        #: vehicle ids whose heartbeat is lost
        self.lost: set[str] = set()
        #: the autopilot mode each flying agent took its vehicle over in (:meth:`watch_modes`):
        #: HEARTBEAT's custom_mode (what identifies it; its name depends on whether the profile's
        #: decoder was installed when the HEARTBEAT came) and its name then
        self.law_modes: dict[int, tuple[int, str]] = {}
        #: vehicles whose autopilot left the law's mode on its own, with what it did
        self.left: dict[int, str] = {}
        #: called with (index, why) when a vehicle leaves the law's mode on its own
        self.on_left: Callable[[int, str], None] | None = None
        #: vehicles landed for a sensor fault of their own (:meth:`watch_sensors`), with why;
        #: kept until the vehicle arms again
        self.faults: dict[int, str] = {}
        self._sensor_watch: dict[int, SensorWatch] = {}
        self._fault_landings: dict[int, asyncio.Task[None]] = {}
        # on vehicle time the agents step on the clock alone, at their telemetry's instant (no
        # margin): the swarm clock passes it once every vehicle's telemetry of that instant is in,
        # so one batch steps every agent on the states of one instant (deterministic in sim time)
        self.vehicle_time = isinstance(clock, VehicleClock)
        self.agent_group = (
            AgentGroup(rate_hz, clock, on_telemetry=False, margin_s=0.0)
            if self.vehicle_time
            else AgentGroup(rate_hz, clock)
        )

    # -- connecting --------------------------------------------------------------------------

    async def connect_all(self) -> None:
        """Connect every hosted vehicle at once. The first failure that is not a bounded wait (a
        port in use) cancels the others at once; vehicles that do not answer or are not ready
        are all waited for and raised together (one line each)."""
        tasks = [asyncio.create_task(self._connect(h)) for h in self.hosted]
        errors: list[BaseException] = []
        pending: set[asyncio.Task[None]] = set(tasks)
        try:
            while pending:
                done, pending = await asyncio.wait(pending, return_when=asyncio.FIRST_EXCEPTION)
                for t in done:
                    exc = t.exception()
                    if exc is not None:
                        errors.append(exc)
                if any(not isinstance(e, _WAITS) for e in errors):
                    break
        finally:
            for t in pending:
                t.cancel()
            for t in pending:
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await t
        if errors:
            first = next((e for e in errors if not isinstance(e, _WAITS)), errors[0])
            if isinstance(first, _WAITS) and len(errors) > 1:
                raise ExceptionGroup("vehicles not ready", errors)  # type: ignore[type-var]
            raise first

    async def _connect(self, h: HostedVehicle) -> None:
        ap = await self.connect(h)
        self.autopilots[h.index] = ap
        if isinstance(self.clock, VehicleClock):  # states stamped with the vehicle's own time
            ap.link.tracker.stamp = self.clock.stamper(ap.link.key)
        if h.flight.hover_thrust == 0.0:  # no override in the swarm file: the autopilot's own
            name, value = await autopilot_hover_thrust(ap)
            self.say(f"vehicle {h.vehicle_id}: hover thrust {value:.3f} ({name})")
        vid = h.vehicle_id

        def on_lost(_link: object, lost: bool) -> None:
            self._on_lost(vid, lost)

        def on_moved(old: Any, new: Any) -> None:  # issue 16: the link moved to a new address
            self.event("info", f"vehicle {vid}: link moved from {old and old[:2]} to {new[:2]}")

        ap.link.lost_callbacks.append(on_lost)
        ap.link.transport.peer_callbacks.append(on_moved)
        self.say(f"vehicle {h.vehicle_id}: {ap.name} on {h.connection}")
        for attempt in range(1, STREAM_REQUESTS + 1):  # a busy link may miss one round of acks
            try:
                await ap.request_streams(max(50.0, self.rate_hz))
                break
            except CommandTimeout:
                if attempt == STREAM_REQUESTS:
                    raise
                self.say(f"vehicle {h.vehicle_id}: stream request unanswered, again ({attempt})")
        # positions enter the law in the swarm frame: the origin is one of the readiness checks;
        # a process not hosting vehicle 1 asks for the swarm origin while it waits
        asker = None
        if self.origin.waiting():
            asker = asyncio.create_task(self.origin.ask_until_known(ap))
        try:
            # progress lines also go out as events: the dashboard's log shows what each waits for
            await ap.wait_ready(self.ready_timeout_s, lambda line: self.event("info", line))
        finally:
            if asker is not None:
                asker.cancel()
        self.say(f"vehicle {h.vehicle_id}: {ap.link.origin_status}")
        if h.link.adopt_origin and self.origin.announces():
            self.origin.publish()  # once; then on request (SWARM_ORIGIN_REQUEST)
        self.bus.declare_alive(h.vehicle_id)

    def _on_lost(self, vid: str, lost: bool) -> None:
        if lost and vid not in self.lost:
            self.lost.add(vid)
            self.event("info", f"vehicle {vid}: LOST (no heartbeat)")
        elif not lost and vid in self.lost:
            self.lost.discard(vid)
            self.event("info", f"vehicle {vid}: regained")

    # -- flight commands on every vehicle here -----------------------------------------------

    async def command(self, command: str, args: dict[str, Any]) -> None:
        """A flight command (arm, takeoff, land, disarm) on every vehicle here at once."""
        if command == "arm":
            await self.each(self.arm)
        elif command == "takeoff":
            alt = float(args["altitude_m"])
            await self.each(lambda i: self.takeoff(i, alt))
        elif command == "land":
            await self.each(self.land)
        elif command == "disarm":
            await self.each(self.disarm)

    async def each(self, op: Callable[[int], Awaitable[None]]) -> None:
        """``op(index)`` on every vehicle here at once, waiting for all of them (none is left
        running, e.g. climbing, after another failed); the failures as one error naming each."""
        ks = list(self.autopilots)
        results = await asyncio.gather(*(op(k) for k in ks), return_exceptions=True)
        errors = [r for r in results if isinstance(r, BaseException)]
        for e in errors:
            if not isinstance(e, Exception):
                raise e
        if len(errors) == 1 or (errors and not all(isinstance(e, FormupError) for e in errors)):
            raise errors[0]
        if errors:  # one line naming each vehicle, with the first one's exit status
            several = VehicleError if exit_code(errors[0]) == EXIT_VEHICLE else FormupError
            raise several("; ".join(str(e) for e in errors))

    async def arm(self, index: int) -> None:
        ap = self.autopilots[index]
        if ap.link.state.armed:
            return
        self.landing.discard(index)
        self.faults.pop(index, None)
        await ap.prepare_offboard(AttitudeTarget(thrust_norm=0.0))
        await ap.arm()

    async def takeoff(self, index: int, altitude_m: float) -> None:
        ap = self.autopilots[index]
        if self.flying(index):
            return  # already flying the law: the new altitude is in the plan
        await ap.takeoff(altitude_m)
        self.say(f"vehicle {self.ids[index]}: at {altitude_m:.1f} m, formation law on")
        self.start_agent(index)

    async def land(self, index: int) -> None:
        ap = self.autopilots[index]
        self.landing.add(index)
        await self.stop_agent(index)
        with contextlib.suppress(FormupError):
            await ap.hold()
        await ap.land()

    async def disarm(self, index: int) -> None:
        ap = self.autopilots[index]
        if ap.link.state.armed:
            await ap.disarm(force=False)

    # -- the formation law on a vehicle ------------------------------------------------------

    def flying(self, index: int) -> bool:
        """The formation law flies vehicle ``index`` (its agent's task runs)."""
        task = self.agent_tasks.get(index)
        return task is not None and not task.done()

    def start_agent(self, index: int) -> None:
        """Hand the connected hosted vehicle ``index`` to its formation agent now (no arming, no
        take-off: :meth:`takeoff` calls it once the vehicle is at altitude; a benchmark calls it
        on parked vehicles to measure the loop alone)."""
        if self.flying(index):
            return
        ap = self.autopilots[index]
        agent = Agent(
            index, self.ids, self.plan, io_from_autopilot(ap), self.states, self.clock,
            self.publish_state, self.bus.publish_setpoint, self.rate_hz,
            setpoint_rate_hz=SETPOINT_RATE_HZ,
        )  # fmt: skip
        self.agents[index] = agent
        self.law_modes[index] = (ap.link.state.custom_mode, ap.link.state.mode)
        self.left.pop(index, None)
        # one group steps every hosted agent on its telemetry (coordinator.runtime.batch)
        self.agent_tasks[index] = asyncio.create_task(self.agent_group.fly(agent, self.stop))

    async def stop_agent(self, index: int) -> None:
        self.law_modes.pop(index, None)
        task = self.agent_tasks.pop(index, None)
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task

    def watch_modes(self) -> None:
        """Stop the agent of every vehicle whose autopilot left, on its own, the mode the law
        took it over in (nobody here told it to land), and say so (``on_left``)."""
        for k, (custom_mode, mode) in list(self.law_modes.items()):
            if not self.flying(k):
                self.law_modes.pop(k, None)
                continue
            state = self.autopilots[k].link.state
            now = state.mode
            if state.custom_mode == custom_mode or k in self.landing or self.stop.is_set():
                continue
            self.law_modes.pop(k, None)
            task = self.agent_tasks.pop(k, None)
            if task is not None:
                task.cancel()
            why = f"vehicle {self.ids[k]}: the autopilot left {mode} for {now} on its own " \
                  "(a failsafe?): the formation law no longer flies it"  # fmt: skip
            self.left[k] = why
            self.event("info", why)
            if self.on_left is not None:
                self.on_left(k, why)

    def watch_sensors(self) -> None:
        """Land every armed vehicle here whose autopilot reports a sensor of its estimate
        unhealthy (:class:`~coordinator.link.sensorwatch.SensorWatch`), once per flight: its
        agent stops, it is told to land, and ``faults`` and an event say why. Timed on the wall
        clock, as link liveness is (SYS_STATUS's arrival, whatever the vehicles' time base)."""
        now = self.wall.now_s()
        for k, ap in self.autopilots.items():
            s = ap.link.state
            watch = self._sensor_watch.setdefault(k, SensorWatch())
            bad = watch.update(s.sensors_enabled, s.sensors_health, now, s.armed)
            if not bad or k in self.faults or k in self.landing or self.stop.is_set():
                continue
            why = (
                f"vehicle {self.ids[k]}: its autopilot reports {', '.join(sensor_names(bad))} "
                "unhealthy (SYS_STATUS): landing it"
            )
            self.faults[k] = why
            self.event("info", why)
            self._fault_landings[k] = asyncio.create_task(self._land_faulty(k))

    async def _land_faulty(self, index: int, timeout_s: float = 60.0) -> None:
        """Land vehicle ``index`` for its fault and say when it has disarmed."""
        ap = self.autopilots[index]
        try:
            await self.land(index)
        except FormupError as exc:
            self.event("info", f"vehicle {self.ids[index]}: landing after its fault: {exc}")
            return
        t0 = self.wall.now_s()
        while ap.link.state.armed and self.wall.now_s() - t0 < timeout_s:
            await asyncio.sleep(0.1)
        state = "landed" if not ap.link.state.armed else "still armed"
        self.event("info", f"vehicle {self.ids[index]}: {state} after its fault")

    # -- flags -------------------------------------------------------------------------------

    def flags(self, index: int) -> int:
        """StateFlags of hosted vehicle ``index``: ARMED, OFFBOARD (= the law flies it),
        LANDED, LEADER, FAILSAFE (landed for a sensor fault: :meth:`watch_sensors`)."""
        s = self.autopilots[index].link.state
        f = 0
        if s.armed:
            f |= StateFlags.ARMED
        if self.flying(index):
            f |= StateFlags.OFFBOARD
        if s.landed_state in _LANDED_STATES or (not s.armed and -s.pos_local_ned_m[2] < 0.2):
            f |= StateFlags.LANDED
        if index == self.plan.graph.leader:
            f |= StateFlags.LEADER
        if index in self.faults:
            f |= StateFlags.FAILSAFE
        return f

    # -- shutdown ----------------------------------------------------------------------------

    async def land_all(self, timeout_s: float = 40.0) -> None:
        """Stop the agents, hold, land every connected vehicle, wait for it to disarm."""

        async def one(index: int, ap: Autopilot) -> None:
            name = ap.link.name
            try:
                fault_landing = self._fault_landings.pop(index, None)
                if fault_landing is not None and not fault_landing.done():
                    fault_landing.cancel()  # landing for its fault: told to land again here
                    with contextlib.suppress(asyncio.CancelledError, FormupError):
                        await fault_landing
                    with contextlib.suppress(FormupError):
                        await ap.land()
                if ap.link.state.armed:
                    await self.stop_agent(index)
                    if index not in self.landing:
                        with contextlib.suppress(FormupError):
                            await ap.hold()
                        await ap.land()
                    t0 = self.wall.now_s()
                    while ap.link.state.armed and self.wall.now_s() - t0 < timeout_s:
                        await asyncio.sleep(0.1)
                state = "landed" if not ap.link.state.armed else "still armed"
                self.say(f"{name}: {state}")
            except Exception as exc:  # report and go on with the others: never stop halfway
                self.say(f"{name}: landing failed: {exc}")
            finally:
                with contextlib.suppress(Exception):
                    await ap.close()

        await asyncio.gather(*(one(k, ap) for k, ap in self.autopilots.items()))
