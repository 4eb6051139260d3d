"""The supervisor: hosts some (or all) agents of a swarm in one process and owns their tasks.

Start-up choreography
---------------------
1. Every hosted vehicle: wait for its HEARTBEAT (``connect_vehicle`` picks the PX4 or ArduPilot
   profile from it or from the configuration), request the streams the law needs (ATTITUDE and
   LOCAL_POSITION_NED at 50 Hz), wait for the autopilot's own readiness
   (:meth:`~coordinator.link.profiles.Autopilot.wait_ready`: EKF origin, position estimate,
   pre-arm checks, GPS; at most ``ready_timeout_s``, one progress line per change), announce
   the agent with a liveliness token. A vehicle that fails here (port in use, no heartbeat, not
   ready) stops the start at once; several not ready are each named.
2. The coordinator (the process hosting the leader) waits until every vehicle's agent is alive,
   then runs its steps (:mod:`coordinator.runtime.executor`): by default ``arm`` and ``takeoff``
   to the swarm's altitude first, then the mission's steps, then ``land``.
3. ``arm``: enter the attitude-target mode with setpoints already streaming (PX4: setpoints
   first, then OFFBOARD; ArduPilot: GUID_OPTIONS for raw thrust, then GUIDED_NOGPS), level at zero
   thrust, and arm; ``takeoff``: climb at once (inside PX4's 10 s pre-flight disarm), then hand
   over to the formation law (one :class:`~coordinator.runtime.agent.Agent` per vehicle).

The mission clock (t = 0 of the recording and the per-phase table) starts when the first takeoff
completes.

A failed step stops the mission (:mod:`coordinator.runtime.executor`): the later steps are
dropped (each replied ``failed: not run``), the swarm holds or lands as the step's policy says,
and :attr:`Supervisor.failure` holds the :class:`~coordinator.errors.MissionFailed` that the
CLI reports (exit 4). Under ``hold`` a mission run (``exit_when_done``) keeps the swarm in the
air until an operator lands it (``formup cmd land``, Ctrl-C).

Before its agent runs, a hosted vehicle's state is still published (at ``record_hz``) so that the
coordinator sees every vehicle armed, airborne or landed; ``StateFlags`` carry ARMED, LANDED,
LEADER and OFFBOARD (= the formation law is flying it).

Shutdown (the mission's end, Ctrl-C, SIGTERM): the agents stop, and every vehicle is brought to a
hold (PX4 AUTO.LOITER; ArduPilot a level hover, kept alive) and then landed; setpoints never stop
while a vehicle is in the air in an attitude-target mode.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from coordinator.bus.codec import (
    CommandMsg,
    EventMsg,
    MetricsMsg,
    StateFlags,
    StatusMsg,
    VehicleStateMsg,
)
from coordinator.bus.session import Bus
from coordinator.errors import (
    EXIT_VEHICLE,
    ConfigError,
    FormupError,
    MissionFailed,
    VehicleError,
    exit_code,
)
from coordinator.law.frames import ned_to_paper
from coordinator.law.geodesy import Geodetic
from coordinator.law.metrics import edge_errors, formation_errors, weighted_centroid
from coordinator.link.profiles import (
    AttitudeTarget,
    Autopilot,
    FlightConfig,
    NotReady,
    VehicleUnreachable,
    connect_vehicle,
)
from coordinator.link.vehicle import CommandTimeout, LinkConfig, LinkTimeout
from coordinator.runtime import claims
from coordinator.runtime.agent import Agent, io_from_autopilot
from coordinator.runtime.batch import AgentGroup, derived
from coordinator.runtime.clock import Clock, MonotonicClock, Ticker
from coordinator.runtime.executor import Executor, apply_to_plan, swarm_condition
from coordinator.runtime.plan import Plan
from coordinator.runtime.store import LatestStore
from coordinator.runtime.vehicleclock import VehicleClock

log = logging.getLogger("formup.supervisor")

FLIGHT_COMMANDS = ("arm", "takeoff", "land", "disarm")
PLAN_COMMANDS = ("form", "topology", "law", "leader")
_LANDED_STATES = (1,)  # MAV_LANDED_STATE_ON_GROUND
#: connection failures that are bounded waits: every vehicle's is waited for and reported
_WAITS = (NotReady, VehicleUnreachable)
#: the liveliness id the coordinator process declares (coordinator.mission.api waits for it)
COORDINATOR_ID = "coordinator"
#: how often (Hz) an agent publishes its SetpointMsg (law terms, for the dashboard and logs)
SETPOINT_RATE_HZ = 10.0
#: swarms above this many vehicles get their metrics proportionally less often (_telemetry)
METRICS_FULL_N = 100
#: rounds of message-interval requests before a vehicle's connection fails (each round is the
#: link's own retries: 3 sends in 1.5 s; seen unanswered once with 500 vehicles on one host)
STREAM_REQUESTS = 3


@dataclass(frozen=True)
class HostedVehicle:
    """A vehicle whose agent runs here: its bus id, connection and flight configuration."""

    index: int
    vehicle_id: str
    connection: str
    system_id: int
    flight: FlightConfig
    link: LinkConfig = field(default_factory=LinkConfig)


#: the parameter that holds an autopilot's hover thrust (0..1), by profile name
HOVER_THRUST_PARAMS = {"px4": "MPC_THR_HOVER", "ardupilot": "MOT_THST_HOVER"}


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


#: the bus command that carries vehicle 1's origin to the processes hosting the other vehicles
#: (sent once when known, then in answer to SWARM_ORIGIN_REQUEST, which a process waiting for
#: the swarm origin sends once a second: no traffic once every process has it)
SWARM_ORIGIN_COMMAND = "swarm_origin"
SWARM_ORIGIN_REQUEST = "swarm_origin?"

#: the recording's memory budget (bytes of sample arrays): past it, see :class:`Recording`
RECORD_BUDGET_BYTES = 256 * 1024 * 1024


@dataclass
class Recording:
    """Time series recorded at ``record_hz`` (mission time base, seconds).

    ``pos_ned_m`` ``(T, N, 3)`` from the vehicles' states; ``ref_m`` ``(T, 2)`` the leader's
    reference in the paper's axes (NaN where not known here); ``slots_m`` ``(T, N, 2)``.

    Bounded: once ``max_samples`` samples are held, every other one is dropped and the recording
    goes on at half its rate (``stride``, in record ticks, doubles), so a flight of any length
    keeps its whole span in bounded memory, at a coarser rate the longer it runs.
    :class:`Supervisor` sizes ``max_samples`` to :data:`RECORD_BUDGET_BYTES` (at 20 Hz: 5.6 h
    for 3 vehicles, 33 min for 100, 3.5 min for 1000 before the first halving).
    """

    t_s: list[float] = field(default_factory=list)
    pos_ned_m: list[np.ndarray] = field(default_factory=list)
    euler_rad: list[np.ndarray] = field(default_factory=list)
    ref_m: list[np.ndarray] = field(default_factory=list)
    slots_m: list[np.ndarray] = field(default_factory=list)
    max_samples: int = 1 << 20
    stride: int = 1
    ticks: int = 0

    @staticmethod
    def samples_for(n_vehicles: int, budget_bytes: int = RECORD_BUDGET_BYTES) -> int:
        """``max_samples`` for ``n_vehicles`` within ``budget_bytes`` (8 floats per vehicle and
        3 per sample, plus ~100 bytes of array header for each of the 4 arrays); at least 1000."""
        per_sample = 8 * (8 * n_vehicles + 3) + 4 * 112
        return max(1000, budget_bytes // per_sample)

    def due(self) -> bool:
        """Count one record tick; True when this tick's sample is to be taken: ticks ``0,
        stride, 2 stride, ...`` (so after a halving the samples kept, at even multiples of the
        old stride, and the new ones are all multiples of the new one: evenly spaced)."""
        k = self.ticks
        self.ticks += 1
        return k % self.stride == 0

    def append(
        self, t_s: float, pos_ned_m: np.ndarray, euler_rad: np.ndarray, ref_m: np.ndarray,
        slots_m: np.ndarray,
    ) -> None:  # fmt: skip
        """Add one sample; at ``max_samples`` halve the samples held and the rate."""
        self.t_s.append(t_s)
        self.pos_ned_m.append(pos_ned_m)
        self.euler_rad.append(euler_rad)
        self.ref_m.append(ref_m)
        self.slots_m.append(slots_m)
        if len(self.t_s) >= self.max_samples:
            for series in (self.t_s, self.pos_ned_m, self.euler_rad, self.ref_m, self.slots_m):
                del series[1::2]
            self.stride *= 2


class Supervisor:
    """Runs the agents of ``hosted`` vehicles (indices into ``vehicle_ids``) over ``bus``.

    ``steps`` are ``(command, args)`` pairs the coordinator runs after ``arm`` and ``takeoff``
    (``auto_takeoff``); ``exit_when_done`` lands and returns once they have run.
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
    ) -> None:
        self.bus = bus
        self.ids = vehicle_ids
        self.hosted = list(hosted)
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
        self.say = on_line
        self.record_hz = record_hz
        self.metrics_hz = metrics_hz
        self._check_step = check_step
        self.ready_timeout_s = ready_timeout_s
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
        self.is_coordinator = any(h.index == plan.graph.leader for h in self.hosted)
        self.states: LatestStore[str, VehicleStateMsg] = LatestStore()
        self.autopilots: dict[int, Autopilot] = {}
        self.agents: dict[int, Agent] = {}
        self.agent_tasks: dict[int, asyncio.Task[None]] = {}
        # on vehicle time the agents step on the clock alone, at their telemetry's instant (no
        # margin): the swarm clock passes it once every vehicle's telemetry of that instant is in,
        # so one batch steps every agent on the states of one instant (deterministic in sim time)
        self.agent_group = (
            AgentGroup(rate_hz, self.clock, on_telemetry=False, margin_s=0.0)
            if self.vehicle_time
            else AgentGroup(rate_hz, self.clock)
        )
        self.recording = Recording(max_samples=Recording.samples_for(len(vehicle_ids)))
        self._record_due_s = math.nan
        if self.vehicle_time:
            self.agent_group.after_batch = self._record_at
        self.mission_t0_s: float | None = None
        self.lost: set[str] = set()
        self.events: list[str] = []
        self.executor = Executor(self)
        self._subs: dict[str, Any] = {}
        self._sub_version = -1
        self._stop = asyncio.Event()
        self._landing: set[int] = set()
        self._alive: Any = None
        self._seq = 0
        self._lambda2 = (-1, 0.0)
        #: the swarm frame this process's links share (coordinator.law.geodesy.SwarmFrame)
        self._frame = next((h.link.frame for h in self.hosted if h.link.frame is not None), None)
        self._origin_clash = False

    # -- identity ----------------------------------------------------------------------------

    @property
    def slots(self) -> np.ndarray:
        return derived(self.plan).slots_m(self.clock.now_s()).copy()

    @property
    def weights(self) -> np.ndarray:
        return derived(self.plan).weights.copy()

    @property
    def settings(self) -> Any:
        return self.plan.settings

    def hosted_indices(self) -> set[int]:
        return {h.index for h in self.hosted}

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

    # -- subscriptions -----------------------------------------------------------------------

    def sources(self) -> list[str]:
        """Vehicle ids this process subscribes to: its agents' in-neighbours, and every vehicle
        when it hosts the leader (the centroid) or coordinates (the steps' conditions); never a
        vehicle hosted here, whose state its agent hands over in-process
        (:meth:`publish_state`)."""
        g = self.plan.graph
        hosted = {h.vehicle_id for h in self.hosted}
        if self.is_coordinator or any(h.index == g.leader for h in self.hosted):
            return [v for v in self.ids if v not in hosted]
        wanted: set[str] = set()
        for h in self.hosted:
            wanted.update(self.ids[j] for j in g.neighbours[h.index])
        return sorted(wanted - hosted)

    def publish_state(self, msg: VehicleStateMsg) -> None:
        """A hosted vehicle's state: into this process's store as it is (the in-process
        hand-over: no encode, no Zenoh round trip, no thread hop), and onto Zenoh for every other
        process. An agent here reads a hosted neighbour's state exactly as published."""
        self.states.put(msg.vehicle_id, msg, self.clock.now_s())
        self.bus.publish_state(msg)

    def _resubscribe(self) -> None:
        """Match the state subscriptions to :meth:`sources` (after a plan change)."""
        if self._sub_version == self.plan.version:
            return
        self._sub_version = self.plan.version
        want = set(self.sources())
        for vid in list(self._subs):
            if vid not in want:
                self._subs.pop(vid).close()
        for vid in want:
            if vid not in self._subs:
                self._subs[vid] = self.bus.subscribe_state(vid, self._on_state)

    def _on_state(self, msg: VehicleStateMsg) -> None:
        self.states.put(msg.vehicle_id, msg, self.clock.now_s())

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

    # -- commands ----------------------------------------------------------------------------

    def check_step(self, step: Any) -> None:
        if self._check_step is not None:
            self._check_step(step)

    def _on_command(self, msg: CommandMsg) -> None:
        if msg.command == SWARM_ORIGIN_COMMAND:
            self._on_swarm_origin(msg)
            return
        if msg.command == SWARM_ORIGIN_REQUEST:
            if msg.source != self.process_id and self._announces_origin():
                self._publish_swarm_origin()
            return
        if msg.command == "apply":
            if msg.source != self.process_id:
                asyncio.get_running_loop().create_task(
                    self._apply_local(str(msg.args.get("command")), msg.args.get("args", {}))
                )
            return
        if self.is_coordinator:
            self.executor.submit(msg.command, msg.args, msg.command_id, msg.source)

    # -- the swarm frame's origin across processes ------------------------------------------

    def _announces_origin(self) -> bool:
        """This process took the swarm origin from a vehicle it hosts (vehicle 1's origin, no
        origin in the swarm file): it tells the processes hosting the others."""
        f = self._frame
        return f is not None and f.origin is not None and f.origin_source.startswith("vehicle")

    def _publish_swarm_origin(self) -> None:
        o = self._frame.origin  # type: ignore[union-attr]
        args = {"lat_deg": o.lat_deg, "lon_deg": o.lon_deg, "alt_m": o.alt_m}
        self._publish_origin_command(SWARM_ORIGIN_COMMAND, args)

    def _publish_origin_command(self, command: str, args: dict[str, Any]) -> None:
        with contextlib.suppress(FormupError):
            cid = f"{self.process_id}-{command}"
            now = self.clock.now_s()
            self.bus.publish_command(CommandMsg(command, cid, args, self.process_id, now))

    def _on_swarm_origin(self, msg: CommandMsg) -> None:
        f = self._frame
        if f is None or f.shared_local or msg.source == self.process_id:
            return
        try:
            origin = Geodetic(float(msg.args["lat_deg"]), float(msg.args["lon_deg"]),
                              float(msg.args["alt_m"]))  # fmt: skip
        except (KeyError, TypeError, ValueError):
            return
        if not f.adopt(origin, "vehicle 1's origin (announced)") and not self._origin_clash:
            self._origin_clash = True
            self.say(f"swarm origin: another process announces {origin}, this one has {f.origin} "
                     f"({f.origin_source}); keeping this one")  # fmt: skip

    async def apply(self, command: str, args: Mapping[str, Any]) -> None:
        """Broadcast a plan or flight command to every process and carry it out here."""
        with contextlib.suppress(FormupError):
            self.bus.publish_command(
                CommandMsg(
                    "apply",
                    f"{self.process_id}-{command}",
                    {"command": command, "args": dict(args)},
                    self.process_id,
                    self.clock.now_s(),
                )
            )
        await self._apply_local(command, args)

    async def _apply_local(self, command: str, args: Mapping[str, Any]) -> None:
        try:
            if command in PLAN_COMMANDS:
                apply_to_plan(self.plan, len(self.ids), self.ids, command, args, self.clock.now_s())
                self._resubscribe()
                self.say(f"plan: {command} {dict(args)}")
            elif command == "arm":
                await self._each(self._arm)
            elif command == "takeoff":
                alt = float(args["altitude_m"])
                self.plan.set_settings(replace(self.plan.settings, altitude_m=alt))
                await self._each(lambda i: self._takeoff(i, alt))
            elif command == "land":
                await self._each(self._land)
            elif command == "disarm":
                await self._each(self._disarm)
        except FormupError as exc:
            self.say(f"{command}: {exc}")
            if not self.is_coordinator:
                return
            raise

    async def _each(self, op: Callable[[int], Any]) -> None:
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

    # -- flight operations on this process's vehicles ----------------------------------------

    async def _connect(self, h: HostedVehicle) -> None:
        ap = await connect_vehicle(h.connection, h.flight, h.link, name=f"vehicle {h.vehicle_id}",
                                   timeout_s=h.flight.connect_timeout_s)  # fmt: skip
        self.autopilots[h.index] = ap
        if isinstance(self.clock, VehicleClock):  # states stamped with the vehicle's own time
            ap.link.tracker.stamp = self.clock.stamper(ap.link.key)
        if h.flight.hover_thrust == 0.0:  # no override in the swarm file: the autopilot's own
            name, value = await autopilot_hover_thrust(ap)
            self.say(f"vehicle {h.vehicle_id}: hover thrust {value:.3f} ({name})")
        ap.link.lost_callbacks.append(lambda _l, lost, vid=h.vehicle_id: self._on_lost(vid, lost))
        ap.link.transport.peer_callbacks.append(  # issue 16: the link moved to a new address
            lambda old, new, vid=h.vehicle_id: self.event(
                "info", f"vehicle {vid}: link moved from {old and old[:2]} to {new[:2]}"
            )
        )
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
        if self._frame is not None and self._frame.origin is None:
            asker = asyncio.create_task(self._ask_swarm_origin(ap))
        try:
            # progress lines also go out as events: the dashboard's log shows what each waits for
            await ap.wait_ready(self.ready_timeout_s, lambda line: self.event("info", line))
        finally:
            if asker is not None:
                asker.cancel()
        self.say(f"vehicle {h.vehicle_id}: {ap.link.origin_status}")
        if h.link.adopt_origin and self._announces_origin():
            self._publish_swarm_origin()  # once; then on request (SWARM_ORIGIN_REQUEST)
        self.bus.declare_alive(h.vehicle_id)

    async def _ask_swarm_origin(self, ap: Autopilot) -> None:
        """Once a second until the vehicle's origin is known: ask for the swarm origin (the
        process hosting vehicle 1 answers with it)."""
        while not ap.link.origin_known and self._frame is not None and self._frame.origin is None:
            self._publish_origin_command(SWARM_ORIGIN_REQUEST, {})
            await asyncio.sleep(1.0)

    async def _connect_all(self) -> None:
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
                    if t.exception() is not None:
                        errors.append(t.exception())  # type: ignore[arg-type]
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
                raise ExceptionGroup("vehicles not ready", errors)  # type: ignore[arg-type]
            raise first

    async def _arm(self, index: int) -> None:
        ap = self.autopilots[index]
        if ap.link.state.armed:
            return
        self._landing.discard(index)
        await ap.prepare_offboard(AttitudeTarget(thrust_norm=0.0))
        await ap.arm()

    async def _takeoff(self, index: int, altitude_m: float) -> None:
        ap = self.autopilots[index]
        if index in self.agent_tasks and not self.agent_tasks[index].done():
            return  # already flying the law: the new altitude is in the plan
        await ap.takeoff(altitude_m)
        self.say(f"vehicle {self.ids[index]}: at {altitude_m:.1f} m, formation law on")
        self.start_agent(index)

    def start_agent(self, index: int) -> None:
        """Hand the connected hosted vehicle ``index`` to its formation agent now (no arming, no
        take-off: :meth:`_takeoff` calls it once the vehicle is at altitude; a benchmark calls it
        on parked vehicles to measure the loop alone)."""
        if index in self.agent_tasks and not self.agent_tasks[index].done():
            return
        ap = self.autopilots[index]
        agent = Agent(
            index, self.ids, self.plan, io_from_autopilot(ap), self.states, self.clock,
            self.publish_state, self.bus.publish_setpoint, self.rate_hz,
            setpoint_rate_hz=SETPOINT_RATE_HZ,
        )  # fmt: skip
        self.agents[index] = agent
        # one group steps every hosted agent on its telemetry (coordinator.runtime.batch)
        self.agent_tasks[index] = asyncio.create_task(self.agent_group.fly(agent, self._stop))

    async def _stop_agent(self, index: int) -> None:
        task = self.agent_tasks.pop(index, None)
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task

    async def _land(self, index: int) -> None:
        ap = self.autopilots[index]
        self._landing.add(index)
        await self._stop_agent(index)
        with contextlib.suppress(FormupError):
            await ap.hold()
        await ap.land()

    async def _disarm(self, index: int) -> None:
        ap = self.autopilots[index]
        if ap.link.state.armed:
            await ap.disarm(force=False)

    def _on_lost(self, vid: str, lost: bool) -> None:
        if lost and vid not in self.lost:
            self.lost.add(vid)
            self.event("info", f"vehicle {vid}: LOST (no heartbeat)")
        elif not lost and vid in self.lost:
            self.lost.discard(vid)
            self.event("info", f"vehicle {vid}: regained")

    # -- what every vehicle looks like from here ----------------------------------------------

    def _flags(self, index: int) -> int:
        ap = self.autopilots[index]
        s = ap.link.state
        f = 0
        if s.armed:
            f |= StateFlags.ARMED
        if index in self.agent_tasks and not self.agent_tasks[index].done():
            f |= StateFlags.OFFBOARD
        if s.landed_state in _LANDED_STATES or (not s.armed and -s.pos_local_ned_m[2] < 0.2):
            f |= StateFlags.LANDED
        if index == self.plan.graph.leader:
            f |= StateFlags.LEADER
        return f

    def _flags_of(self, k: int) -> int | None:
        if k in self.autopilots:
            return self._flags(k)
        e = self.states.get(self.ids[k])
        return None if e is None else e.value.flags

    def all_flag(self, name: str) -> bool:
        bit = StateFlags[name]
        flags = [self._flags_of(k) for k in range(len(self.ids))]
        return all(f is not None and f & bit for f in flags)

    def any_flag(self, name: str) -> bool:
        bit = StateFlags[name]
        return any((f or 0) & bit for f in (self._flags_of(k) for k in range(len(self.ids))))

    def all_landed(self) -> bool:
        return self.all_flag("LANDED") or not self.any_flag("ARMED")

    def _positions(self) -> tuple[np.ndarray, np.ndarray]:
        """Latest (N, 3) NED positions and (N, 3) Euler angles of every vehicle (NaN unknown)."""
        nan3 = (math.nan, math.nan, math.nan)
        rows: list[tuple[Any, Any]] = []  # one np.array per call, not two row writes per vehicle
        aps, get = self.autopilots, self.states.get
        for k, vid in enumerate(self.ids):
            ap = aps.get(k)
            if ap is not None:
                s = ap.link.state
                rows.append((s.pos_ned_m, s.euler_rad))
                continue
            e = get(vid)
            rows.append((nan3, nan3) if e is None else (e.value.pos_ned_m, e.value.euler_rad))
        both = np.array(rows, dtype=float).reshape(len(self.ids), 2, 3)
        return both[:, 0], both[:, 1]

    def reference_point(self) -> np.ndarray:
        """Where the reference is now, else the swarm's centroid, else the origin (paper, m)."""
        now = self.clock.now_s()
        ref = self.plan.ref_sample(now)
        if ref is not None:
            return np.asarray(ref.pos_m, dtype=float)
        x = ned_to_paper(self._positions()[0])[:, :2]
        if np.all(np.isfinite(x)):
            return weighted_centroid(x, derived(self.plan).weights)
        return np.zeros(2)

    def set_reference(self, reference: Any) -> None:
        """The leader's reference from now on (``reference.sample(t)``, t from now)."""
        self.plan.set_reference(reference.sample, self.clock.now_s())

    def _leader_ref(self) -> np.ndarray:
        ref = self.plan.ref_sample(self.clock.now_s())
        return np.full(2, np.nan) if ref is None else np.asarray(ref.pos_m, dtype=float)

    def condition_value(self, condition: str) -> float:
        return swarm_condition(
            self.plan, self._positions()[0], self.clock.now_s(), self._leader_ref(), condition
        )

    def start_mission_clock(self) -> None:
        if self.mission_t0_s is None:
            self.mission_t0_s = self.clock.now_s()
            self.event("running", "mission clock started")

    # -- telemetry out: states before the law, metrics, status, recording -----------------------

    def _lambda2_cached(self) -> float:
        if self._lambda2[0] != self.plan.version:
            self._lambda2 = (self.plan.version, float(self.plan.graph.lambda2()))
        return self._lambda2[1]

    def metrics(self) -> MetricsMsg:
        """Formation error per vehicle and per edge, centroid error, lambda2, ages, latency."""
        pos, _ = self._positions()
        x = ned_to_paper(pos)[:, :2]
        now = self.clock.now_s()
        d = derived(self.plan)  # the plan's weights and slots once per version, not per call
        slots, w, g = d.slots_m(now), d.weights, self.plan.graph
        verr = formation_errors(x, slots, w)
        edges = g.edges()
        eerr = edge_errors(x, slots, edges)
        ref = self._leader_ref()
        cm = weighted_centroid(x, w)
        cerr = float(np.linalg.norm(cm - ref)) if np.all(np.isfinite(ref)) else math.nan
        agents = [a for k, a in self.agents.items() if k in self.agent_tasks]
        return MetricsMsg(
            seq=self._seq,
            stamp_s=now,
            vehicle_err_m={v: float(e) for v, e in zip(self.ids, verr, strict=True)},
            edge_err_m={
                (self.ids[i], self.ids[j]): float(e) for (i, j), e in zip(edges, eerr, strict=True)
            },
            centroid_err_m=cerr,
            lambda2=self._lambda2_cached(),
            neighbour_age_s={
                a.vehicle_id: {v: self.states.age_s(v, now) for v in a.sources} for a in agents
            },
            loop_latency_s={a.vehicle_id: a.stats.recent_latency_median_s() for a in agents},
            loop_jitter_s={a.vehicle_id: a.stats.take_jitter_s() for a in agents},
            centroid_m=(float(cm[0]), float(cm[1])),
            reference_m=(float(ref[0]), float(ref[1])),
            desired_m={
                v: (float(cm[0] + s[0]), float(cm[1] + s[1]))
                for v, s in zip(self.ids, slots, strict=True)
            },
            edges=tuple((self.ids[i], self.ids[j]) for i, j in edges),
            leader=self.ids[g.leader],
            phase=self.phase_name(),
        )

    def phase_name(self) -> str:
        cur = self.executor.current
        if cur is None:
            return ""
        from coordinator.mission import steps as steps_mod

        return getattr(cur.step, "label", "") or steps_mod.to_command(cur.step)[0]

    def _status(self, h: HostedVehicle) -> StatusMsg | None:
        ap = self.autopilots.get(h.index)
        if ap is None:
            return None
        hl = ap.link.health()
        s = ap.link.state
        pct = s.battery_pct
        return StatusMsg(
            h.vehicle_id, self._seq, self.clock.now_s(), s.mode, s.armed, ap.name,
            min(hl.heartbeat_age_s, 1e6), float(sum(hl.rates_hz.values())),
            int(hl.lost_frames + hl.bad_data), pct / 100.0 if pct >= 0 else math.nan,
            s.battery_v,
        )  # fmt: skip

    def _publish_idle_states(self) -> None:
        """States of hosted vehicles whose agent is not running (the agent publishes its own)."""
        now = self.clock.now_s()
        for k, ap in self.autopilots.items():
            if k in self.agent_tasks and not self.agent_tasks[k].done():
                continue
            s = ap.link.state
            if not s.has_position:
                continue
            with contextlib.suppress(FormupError, ValueError):
                self.publish_state(VehicleStateMsg(
                    self.ids[k], self._seq, now, s.pos_ned_m, s.vel_ned_mps,
                    tuple(0.0 if math.isnan(c) else c for c in s.euler_rad), (0.0, 0.0),
                    (0.0, 0.0), self._flags(k),
                ))  # fmt: skip

    def _record_at(self, now: float) -> None:
        """Take the recording's sample if its tick (``record_hz`` of the runtime clock, from the
        mission clock's start) has come by ``now``. Called by the agent group after each batch
        (on the vehicles' time base: at the telemetry instant every agent just read, whatever
        the load) and by :meth:`_record` (the wall time base, and while no agent runs)."""
        if self.mission_t0_s is None:
            return
        period = 1.0 / self.record_hz
        due = self._record_due_s
        if due != due:
            due = self.mission_t0_s
        if now < due - 1e-4:
            return
        self._record_due_s = due + period * (math.floor((now + 1e-4 - due) / period) + 1)
        if self.recording.due():
            pos, eul = self._positions()
            self.recording.append(
                now - self.mission_t0_s, pos, eul, self._leader_ref(),
                derived(self.plan).slots_m(now).copy(),
            )  # fmt: skip

    async def _record(self) -> None:
        """The recording at ``record_hz`` of the runtime clock (vehicle time on that time base:
        a slow or fast vehicle clock gives the same samples per second of its own time)."""
        ticker = Ticker(self.record_hz, self.clock)
        while True:
            await ticker.wait()
            self._record_at(self.clock.now_s())

    async def _telemetry(self) -> None:
        """Idle states at ``record_hz`` (the recording: :meth:`_record`); metrics at
        ``metrics_hz`` up to ``METRICS_FULL_N`` vehicles
        and ``metrics_hz * METRICS_FULL_N / N`` above (one metrics message carries every vehicle
        and every edge: ~190 kB and ~7 ms of the loop at 1000 vehicles, so 1 Hz there);
        statuses at 2 Hz."""
        period = 1.0 / self.record_hz
        rate = self.metrics_hz * min(1.0, METRICS_FULL_N / len(self.ids))
        every_metrics = max(1, round(self.record_hz / rate))
        every_status = max(1, round(self.record_hz / 2))
        while True:
            await asyncio.sleep(period)
            self._seq += 1
            self._publish_idle_states()
            if self._seq % every_metrics == 0 and self.is_coordinator and self.agents:
                with contextlib.suppress(FormupError, ValueError):
                    self.bus.publish_metrics(self.metrics())
            if self._seq % every_status == 0:
                for h in self.hosted:
                    st = self._status(h)
                    if st is not None:
                        with contextlib.suppress(FormupError):
                            self.bus.publish_status(st)

    # -- run and shutdown ------------------------------------------------------------------------

    def stop(self) -> None:
        """Ask the agents to stop; :meth:`run` then holds and lands every vehicle."""
        self._stop.set()

    async def _wait_alive(self) -> None:
        watch = self.bus.watch_alive()
        t0 = self.wall.now_s()
        while not set(self.ids) <= watch.alive:
            if self.wall.now_s() - t0 > self.alive_timeout_s:
                missing = sorted(set(self.ids) - watch.alive)
                raise LinkTimeout(f"agents {missing}", self.alive_timeout_s, "liveliness")
            await asyncio.sleep(0.05)

    async def _coordinate(self) -> None:
        await self._wait_alive()
        if self.auto_takeoff:
            self.executor.submit("arm", {}, preempt=False)
            alt = self.plan.settings.altitude_m
            self.executor.submit("takeoff", {"altitude_m": alt}, preempt=False)
        for command, args in self.initial_steps:
            self.executor.submit(command, args, preempt=False)
        runner = asyncio.create_task(self.executor.run())
        try:
            if not self.exit_when_done:
                await runner
                return
            await self._until_idle(runner)
            failure = self.failure
            if failure is None:
                self.event("done", "mission done")
            else:
                self.event("failed", str(failure))
                if failure.policy == "hold":  # the operator lands it (formup cmd land, Ctrl-C)
                    self.say("holding: `formup cmd land` or Ctrl-C lands the swarm")
                    while self.any_flag("ARMED"):
                        if runner.done():
                            runner.result()
                        await asyncio.sleep(0.2)
            if self.any_flag("ARMED"):  # every process lands its vehicles
                self.executor.submit("land", {}, preempt=False)
                await self._until_idle(runner)
            self._stop.set()
        finally:
            runner.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await runner

    def _on_coordinator_event(self, ev: EventMsg) -> None:
        """Followers echo the coordinator's mission events (clock started, mission done)."""
        if not ev.command_id and ev.state in ("running", "done", "failed"):
            self.say(f"{ev.detail} (coordinator)")

    async def _until_idle(self, runner: asyncio.Task[None]) -> None:
        await asyncio.sleep(0.1)
        while not self.executor.idle():
            if runner.done():
                runner.result()
            await asyncio.sleep(0.1)

    async def _follow(self) -> None:
        """A process without the leader: fly what the coordinator applies, until landed."""
        self.bus.subscribe_events(self._on_coordinator_event)
        while True:
            await asyncio.sleep(0.2)
            if self._landing and all(not ap.link.state.armed for ap in self.autopilots.values()):
                self._stop.set()
                return

    async def _claim(self) -> None:
        """Claim the hosted vehicles before any port opens (:mod:`coordinator.runtime.claims`):
        drop those another process flies (``host_free_only``), else stop naming it."""
        lost = await claims.claim(self.bus, [h.vehicle_id for h in self.hosted], self.command)
        if not lost:
            return
        if not self.host_free_only:
            raise VehicleError("; ".join(
                f"vehicle {v} is already flown by {c.describe()}: this process opened no port"
                for v, c in sorted(lost.items())
            ))  # fmt: skip
        for v, c in sorted(lost.items()):
            self.say(f"vehicle {v}: flown by {c.describe()}, not here")
        self.hosted = [h for h in self.hosted if h.vehicle_id not in lost]
        if not self.hosted:
            raise VehicleError("every vehicle of the swarm is flown by another process")
        self.is_coordinator = any(h.index == self.plan.graph.leader for h in self.hosted)
        self._sub_version = -1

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
                await self._connect_all()
                telemetry = tg.create_task(self._telemetry())
                record = tg.create_task(self._record())
                role = tg.create_task(self._coordinate() if self.is_coordinator else self._follow())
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

        async def one(index: int, ap: Autopilot) -> None:
            name = ap.link.name
            try:
                if ap.link.state.armed:
                    await self._stop_agent(index)
                    if index not in self._landing:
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
