"""The supervisor: hosts some (or all) agents of a swarm in one process and owns their tasks.

Start-up choreography, per hosted vehicle and concurrently for all of them
--------------------------------------------------------------------------
1. wait for the vehicle's HEARTBEAT (``connect_vehicle``: the profile, PX4 or ArduPilot, is
   chosen from it or from the configuration);
2. message intervals for what the law needs (ATTITUDE and LOCAL_POSITION_NED at 50 Hz);
3. enter the attitude-target mode with setpoints already streaming (PX4: setpoints first, then
   OFFBOARD; ArduPilot: GUID_OPTIONS for raw thrust, then GUIDED_NOGPS), level at zero thrust;
4. arm, and take off to the formation altitude at once (inside PX4's 10 s pre-flight disarm);
5. hand over to the formation law (:class:`~coordinator.runtime.agent.Agent`).

The mission clock (the reference's t = 0) starts when every hosted agent has handed over and
every vehicle of the swarm has published a state (agents hosted elsewhere included).

Shutdown (the mission's end, Ctrl-C, or a lost vehicle's policy): every vehicle is brought to a
hold (PX4 AUTO.LOITER; ArduPilot level hover, kept alive) and then landed; setpoints never stop
while a vehicle is in the air in an attitude-target mode.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from coordinator.bus.codec import EventMsg, MetricsMsg, StatusMsg, VehicleStateMsg
from coordinator.bus.session import Bus
from coordinator.law.formation import Formation
from coordinator.law.frames import ned_to_paper
from coordinator.law.graph import Graph
from coordinator.law.metrics import edge_errors, formation_errors, weighted_centroid
from coordinator.law.reference import RefSample
from coordinator.link.profiles import AttitudeTarget, Autopilot, FlightConfig, connect_vehicle
from coordinator.link.vehicle import LinkConfig
from coordinator.runtime.agent import Agent, LawSettings, io_from_autopilot
from coordinator.runtime.clock import Clock, MonotonicClock
from coordinator.runtime.store import LatestStore

log = logging.getLogger("formup.supervisor")


@dataclass(frozen=True)
class HostedVehicle:
    """A vehicle whose agent runs here: its bus id, connection and flight configuration."""

    index: int
    vehicle_id: str
    connection: str
    system_id: int
    flight: FlightConfig
    link: LinkConfig = field(default_factory=LinkConfig)


@dataclass
class Recording:
    """Time series the supervisor records at ``record_hz`` (mission time base, seconds).

    ``pos_ned_m`` ``(T, N, 3)`` from the vehicles' published states; ``ref_m`` ``(T, 2)`` the
    leader's reference in the paper's axes (NaN where not known here).
    """

    t_s: list[float] = field(default_factory=list)
    pos_ned_m: list[np.ndarray] = field(default_factory=list)
    euler_rad: list[np.ndarray] = field(default_factory=list)
    ref_m: list[np.ndarray] = field(default_factory=list)


class Supervisor:
    """Runs the agents of ``hosted`` vehicles (indices into ``vehicle_ids``) over ``bus``."""

    def __init__(
        self,
        bus: Bus,
        vehicle_ids: list[str],
        hosted: Sequence[HostedVehicle],
        graph: Graph,
        formation: Formation,
        settings: LawSettings,
        reference: Callable[[float], RefSample] | None,
        mission_duration_s: float | None,
        rate_hz: float = 50.0,
        phases: Sequence[tuple[str, float, float]] = (),
        clock: Clock | None = None,
        on_line: Callable[[str], None] = print,
        record_hz: float = 20.0,
        metrics_hz: float = 10.0,
    ) -> None:
        self.bus = bus
        self.ids = vehicle_ids
        self.hosted = list(hosted)
        self.graph = graph
        self.formation = formation
        self.settings = settings
        self.reference = reference
        self.mission_duration_s = mission_duration_s
        self.phases = list(phases)
        self.rate_hz = rate_hz
        self.clock = clock or MonotonicClock()
        self.say = on_line
        self.record_hz = record_hz
        self.metrics_hz = metrics_hz
        self.states: LatestStore[str, VehicleStateMsg] = LatestStore()
        self.autopilots: dict[int, Autopilot] = {}
        self.agents: dict[int, Agent] = {}
        self.recording = Recording()
        self.mission_t0_s: float | None = None
        self.lost: set[str] = set()
        self.events: list[str] = []
        self._stop = asyncio.Event()
        self._handed_over: set[int] = set()
        self.weights = np.asarray(graph.centroid_weights(), dtype=float)
        self.slots = np.asarray(formation.centred(self.weights).slots_m, dtype=float)

    # -- subscriptions -----------------------------------------------------------------------

    def sources(self) -> list[str]:
        """The vehicle ids this process subscribes to: the union of its agents' sources."""
        wanted: set[str] = set()
        for h in self.hosted:
            idx = h.index
            if idx == self.graph.leader:
                wanted.update(v for v in self.ids if v != h.vehicle_id)
            else:
                wanted.update(self.ids[j] for j in self.graph.neighbours[idx])
        return sorted(wanted)

    def _subscribe(self) -> None:
        for vid in self.sources():
            self.bus.subscribe_state(vid, self._on_state)

    def _on_state(self, msg: VehicleStateMsg) -> None:
        self.states.put(msg.vehicle_id, msg, self.clock.now_s())

    def event(self, state: str, detail: str) -> None:
        """Log a line, keep it, and publish it as an EventMsg."""
        self.events.append(detail)
        self.say(detail)
        with contextlib.suppress(Exception):
            self.bus.publish_event(EventMsg(state, "", detail, {}, self.clock.now_s()))

    # -- the choreography --------------------------------------------------------------------

    async def _bring_up(self, h: HostedVehicle) -> None:
        ap = await connect_vehicle(
            h.connection, h.flight, h.link, name=f"vehicle {h.vehicle_id}",
            timeout_s=15.0,
        )  # fmt: skip
        self.autopilots[h.index] = ap
        ap.link.lost_callbacks.append(lambda link, lost, vid=h.vehicle_id: self._on_lost(vid, lost))
        self.say(f"vehicle {h.vehicle_id}: {ap.name} on {h.connection}")
        await ap.request_streams(max(50.0, self.rate_hz))
        await self._wait_position(ap)
        await ap.prepare_offboard(AttitudeTarget(thrust_norm=0.0))
        await ap.arm()
        await ap.takeoff(self.settings.altitude_m)
        self.say(f"vehicle {h.vehicle_id}: at {self.settings.altitude_m:.1f} m, formation law on")

    async def _wait_position(self, ap: Autopilot, timeout_s: float = 10.0) -> None:
        t0 = self.clock.now_s()
        while not (ap.link.state.has_position and ap.link.state.has_attitude):
            if self.clock.now_s() - t0 > timeout_s:
                from coordinator.link.vehicle import LinkTimeout

                raise LinkTimeout(ap.link.name, timeout_s, "LOCAL_POSITION_NED and ATTITUDE")
            await asyncio.sleep(0.05)

    def _on_lost(self, vid: str, lost: bool) -> None:
        if lost and vid not in self.lost:
            self.lost.add(vid)
            self.event("info", f"vehicle {vid}: LOST (no heartbeat)")

    def _make_agent(self, h: HostedVehicle) -> Agent:
        ap = self.autopilots[h.index]
        return Agent(
            h.index, self.ids, self.graph, self.formation, self.settings, io_from_autopilot(ap),
            self.states, self.clock, self.bus.publish_state, self.bus.publish_setpoint,
            self.reference if h.index == self.graph.leader else None, self.rate_hz,
        )  # fmt: skip

    async def _fly(self, h: HostedVehicle) -> None:
        self.bus.declare_alive(h.vehicle_id)
        await self._bring_up(h)
        agent = self._make_agent(h)
        self.agents[h.index] = agent
        self._handed_over.add(h.index)
        await agent.run(until=self._stop.is_set)

    def _all_present(self) -> bool:
        hosted_ids = {h.vehicle_id for h in self.hosted}
        others = [v for v in self.ids if v not in hosted_ids]
        if len(self._handed_over) < len(self.hosted):
            return False
        # agents hosted elsewhere: the leader's process sees every state; others wait for theirs
        return all(v in self.states for v in others if v in self.sources())

    async def _mission_clock(self) -> None:
        while not self._all_present():
            await asyncio.sleep(0.05)
        self.mission_t0_s = self.clock.now_s()
        for agent in self.agents.values():
            agent.start_mission(self.mission_t0_s)
        self.event("running", "mission clock started")
        if self.mission_duration_s is not None:
            await self.clock.sleep_until(self.mission_t0_s + self.mission_duration_s)
            self.event("done", f"mission done after {self.mission_duration_s:.0f} s")
            self._stop.set()

    # -- telemetry out: metrics, status, recording ---------------------------------------------

    def _positions(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Latest (N, 3) NED positions and (N, 3) Euler angles of every vehicle, or None."""
        pos = np.full((len(self.ids), 3), np.nan)
        eul = np.full((len(self.ids), 3), np.nan)
        for k, vid in enumerate(self.ids):
            agent = self.agents.get(k)
            if agent is not None:
                s = agent.io.state()
                pos[k], eul[k] = s.pos_ned_m, s.euler_rad  # type: ignore[attr-defined]
                continue
            e = self.states.get(vid)
            if e is not None:
                pos[k], eul[k] = e.value.pos_ned_m, e.value.euler_rad
        return pos, eul

    def _leader_ref(self) -> np.ndarray:
        agent = self.agents.get(self.graph.leader)
        if agent is None or agent.last_ref is None:
            return np.full(2, np.nan)
        return np.asarray(agent.last_ref.pos_m, dtype=float)

    def metrics(self) -> MetricsMsg:
        """Formation error per vehicle and per edge, centroid error, lambda2, ages, latency."""
        pos, _ = self._positions()  # type: ignore[misc]
        x = ned_to_paper(pos)[:, :2]
        now = self.clock.now_s()
        verr = formation_errors(x, self.slots, self.weights)
        edges = self.graph.edges()
        eerr = edge_errors(x, self.slots, edges)
        ref = self._leader_ref()
        cm = weighted_centroid(x, self.weights)
        cerr = float(np.linalg.norm(cm - ref)) if np.all(np.isfinite(ref)) else math.nan
        ages = {
            a.vehicle_id: {vid: self.states.age_s(vid, now) for vid in a.sources}
            for a in self.agents.values()
        }
        return MetricsMsg(
            seq=len(self.recording.t_s),
            stamp_s=now,
            vehicle_err_m={v: float(e) for v, e in zip(self.ids, verr, strict=True)},
            edge_err_m={
                (self.ids[i], self.ids[j]): float(e) for (i, j), e in zip(edges, eerr, strict=True)
            },
            centroid_err_m=cerr,
            lambda2=float(self.graph.lambda2()),
            neighbour_age_s=ages,
            loop_latency_s={a.vehicle_id: a.stats.latency_median_s() for a in self.agents.values()},
            loop_jitter_s={a.vehicle_id: a.stats.jitter_s() for a in self.agents.values()},
            centroid_m=(float(cm[0]), float(cm[1])),
            reference_m=(float(ref[0]), float(ref[1])),
            desired_m={
                v: (float(cm[0] + s[0]), float(cm[1] + s[1]))
                for v, s in zip(self.ids, self.slots, strict=True)
            },
            edges=tuple((self.ids[i], self.ids[j]) for i, j in edges),
            leader=self.ids[self.graph.leader],
            phase=self.phase_name(),
        )

    def phase_name(self) -> str:
        """The current mission step's label ("" before the mission clock starts)."""
        if self.mission_t0_s is None:
            return ""
        t = self.clock.now_s() - self.mission_t0_s
        for label, t0, t1 in self.phases:
            if t0 <= t < t1:
                return label
        return "done" if self.phases else "flying"

    def _status(self, h: HostedVehicle, seq: int) -> StatusMsg | None:
        ap = self.autopilots.get(h.index)
        if ap is None:
            return None
        hl = ap.link.health()
        s = ap.link.state
        pct = s.battery_pct
        return StatusMsg(
            h.vehicle_id, seq, self.clock.now_s(), s.mode, s.armed, ap.name,
            min(hl.heartbeat_age_s, 1e6), float(sum(hl.rates_hz.values())),
            int(hl.lost_frames + hl.bad_data),
            pct / 100.0 if pct >= 0 else math.nan, s.battery_v,
        )  # fmt: skip

    async def _telemetry(self) -> None:
        """Record at ``record_hz``; metrics at ``metrics_hz``; statuses at 2 Hz."""
        period = 1.0 / self.record_hz
        k = 0
        while True:
            await asyncio.sleep(period)
            k += 1
            if self.mission_t0_s is not None and self._all_present():
                pos, eul = self._positions()  # type: ignore[misc]
                rec = self.recording
                rec.t_s.append(self.clock.now_s() - self.mission_t0_s)
                rec.pos_ned_m.append(pos)
                rec.euler_rad.append(eul)
                rec.ref_m.append(self._leader_ref())
            if k % max(1, round(self.record_hz / self.metrics_hz)) == 0 and self.agents:
                with contextlib.suppress(Exception):
                    self.bus.publish_metrics(self.metrics())
            if k % max(1, round(self.record_hz / 2)) == 0:
                for h in self.hosted:
                    st = self._status(h, k)
                    if st is not None:
                        self.bus.publish_status(st)

    # -- run and shutdown ------------------------------------------------------------------------

    def stop(self) -> None:
        """Ask the agents to stop; :meth:`run` then holds and lands every vehicle."""
        self._stop.set()

    async def run(self) -> None:
        """Fly until the mission ends or :meth:`stop`; then hold and land everything."""
        self._subscribe()
        tasks: list[asyncio.Task[None]] = []
        try:
            async with asyncio.TaskGroup() as tg:
                for h in self.hosted:
                    tasks.append(tg.create_task(self._fly(h)))
                tasks.append(tg.create_task(self._mission_clock()))
                telemetry = tg.create_task(self._telemetry())
                stopper = tg.create_task(self._stop.wait())
                await stopper
                telemetry.cancel()
                for t in tasks:
                    t.cancel()
        finally:
            await asyncio.shield(self.land_all())

    async def land_all(self, timeout_s: float = 30.0) -> None:
        """Hold, then land every connected vehicle, then wait for it to disarm (best effort)."""

        async def one(ap: Autopilot) -> None:
            name = ap.link.name
            try:
                with contextlib.suppress(Exception):
                    await ap.hold()
                await ap.land()
                t0 = self.clock.now_s()
                while ap.link.state.armed and self.clock.now_s() - t0 < timeout_s:
                    await asyncio.sleep(0.1)
                self.say(f"{name}: landed" + ("" if not ap.link.state.armed else " (still armed)"))
            except Exception as exc:  # report and go on with the others: never stop halfway
                self.say(f"{name}: landing failed: {exc}")
            finally:
                with contextlib.suppress(Exception):
                    await ap.close()

        await asyncio.gather(*(one(ap) for ap in self.autopilots.values()))
