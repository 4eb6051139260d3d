"""What this process publishes about its vehicles besides the agents' own states.

At ``record_hz`` (20 Hz by default) of the wall clock, :meth:`Telemetry.run`:

- publishes the state of each hosted vehicle whose agent is not running (before takeoff, after
  landing), so that the coordinator sees every vehicle armed, airborne or landed; ``StateFlags``
  carry ARMED, LANDED, LEADER and OFFBOARD (= the formation law is flying it);
- watches each flying vehicle's autopilot mode (:meth:`~coordinator.runtime.vehicles.Fleet.
  watch_modes`: a failsafe stops its agent) and its estimate's sensors (``watch_sensors``: a
  sensor fault lands it);
- on the coordinator, publishes the swarm's :class:`~coordinator.bus.codec.MetricsMsg` at
  ``metrics_hz`` up to :data:`METRICS_FULL_N` vehicles and ``metrics_hz * METRICS_FULL_N / N``
  above (one message carries every vehicle and every edge: ~190 kB and ~7 ms of the loop at
  1000 vehicles, so 1 Hz there);
- publishes each hosted vehicle's :class:`~coordinator.bus.codec.StatusMsg` at 2 Hz.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import Callable, Sequence

import numpy as np

from coordinator.bus.codec import MetricsMsg, StatusMsg, VehicleStateMsg
from coordinator.bus.session import Bus
from coordinator.errors import FormupError
from coordinator.law.frames import ned_to_paper
from coordinator.law.metrics import edge_errors, formation_errors, weighted_centroid
from coordinator.runtime.batch import derived
from coordinator.runtime.clock import Clock
from coordinator.runtime.plan import Plan
from coordinator.runtime.vehicles import Fleet, HostedVehicle
from coordinator.runtime.view import SwarmView

#: swarms above this many vehicles get their metrics proportionally less often
METRICS_FULL_N = 100


class Telemetry:
    """Metrics, statuses and idle states of ``fleet``'s vehicles over ``bus``."""

    def __init__(
        self,
        bus: Bus,
        ids: Sequence[str],
        plan: Plan,
        clock: Clock,
        view: SwarmView,
        fleet: Fleet,
        publish_state: Callable[[VehicleStateMsg], None],
        phase: Callable[[], str],
        is_coordinator: Callable[[], bool],
        *,
        record_hz: float = 20.0,
        metrics_hz: float = 10.0,
    ) -> None:
        self.bus = bus
        self.ids = list(ids)
        self.plan = plan
        self.clock = clock
        self.view = view
        self.fleet = fleet
        self.publish_state = publish_state
        self.phase = phase
        self.is_coordinator = is_coordinator
        self.record_hz = record_hz
        self.metrics_hz = metrics_hz
        #: the sequence number of the messages published (one per tick)
        self.seq = 0
        self._lambda2 = (-1, 0.0)

    def _lambda2_cached(self) -> float:
        if self._lambda2[0] != self.plan.version:
            self._lambda2 = (self.plan.version, float(self.plan.graph.lambda2()))
        return self._lambda2[1]

    def metrics(self) -> MetricsMsg:
        """Formation error per vehicle and per edge, centroid error, lambda2, ages, latency."""
        pos, _ = self.view.positions()
        x = ned_to_paper(pos)[:, :2]
        now = self.clock.now_s()
        d = derived(self.plan)  # the plan's weights and slots once per version, not per call
        slots, w, g = d.slots_m(now), d.weights, self.plan.graph
        verr = formation_errors(x, slots, w)
        edges = g.edges()
        eerr = edge_errors(x, slots, edges)
        ref = self.view.leader_ref()
        cm = weighted_centroid(x, w)
        cerr = float(np.linalg.norm(cm - ref)) if np.all(np.isfinite(ref)) else math.nan
        fleet, ids, states = self.fleet, self.ids, self.view.states
        agents = [a for k, a in fleet.agents.items() if k in fleet.agent_tasks]
        return MetricsMsg(
            seq=self.seq,
            stamp_s=now,
            vehicle_err_m={v: float(e) for v, e in zip(ids, verr, strict=True)},
            edge_err_m={(ids[i], ids[j]): float(e) for (i, j), e in zip(edges, eerr, strict=True)},
            centroid_err_m=cerr,
            lambda2=self._lambda2_cached(),
            neighbour_age_s={
                a.vehicle_id: {v: states.age_s(v, now) for v in a.sources} for a in agents
            },
            loop_latency_s={a.vehicle_id: a.stats.recent_latency_median_s() for a in agents},
            loop_jitter_s={a.vehicle_id: a.stats.take_jitter_s() for a in agents},
            centroid_m=(float(cm[0]), float(cm[1])),
            reference_m=(float(ref[0]), float(ref[1])),
            desired_m={
                v: (float(cm[0] + s[0]), float(cm[1] + s[1]))
                for v, s in zip(ids, slots, strict=True)
            },
            edges=tuple((ids[i], ids[j]) for i, j in edges),
            leader=ids[g.leader],
            phase=self.phase(),
        )

    def status(self, h: HostedVehicle) -> StatusMsg | None:
        """Hosted vehicle ``h``'s link health, mode, arming and battery (None: not connected)."""
        ap = self.fleet.autopilots.get(h.index)
        if ap is None:
            return None
        hl = ap.link.health()
        s = ap.link.state
        pct = s.battery_pct
        return StatusMsg(
            h.vehicle_id, self.seq, self.clock.now_s(), s.mode, s.armed, ap.name,
            min(hl.heartbeat_age_s, 1e6), float(sum(hl.rates_hz.values())),
            int(hl.lost_frames + hl.bad_data), pct / 100.0 if pct >= 0 else math.nan,
            s.battery_v,
        )  # fmt: skip

    def publish_idle_states(self) -> None:
        """States of hosted vehicles whose agent is not running (the agent publishes its own)."""
        now = self.clock.now_s()
        for k, ap in self.fleet.autopilots.items():
            if self.fleet.flying(k):
                continue
            s = ap.link.state
            if not s.has_position:
                continue
            roll, pitch, yaw = (0.0 if math.isnan(c) else c for c in s.euler_rad)
            with contextlib.suppress(FormupError, ValueError):
                self.publish_state(VehicleStateMsg(
                    self.ids[k], self.seq, now, s.pos_ned_m, s.vel_ned_mps, (roll, pitch, yaw),
                    (0.0, 0.0), (0.0, 0.0), self.fleet.flags(k),
                ))  # fmt: skip

    async def run(self) -> None:
        """The loop of the module docstring, forever (cancel to stop)."""
        period = 1.0 / self.record_hz
        rate = self.metrics_hz * min(1.0, METRICS_FULL_N / len(self.ids))
        every_metrics = max(1, round(self.record_hz / rate))
        every_status = max(1, round(self.record_hz / 2))
        while True:
            await asyncio.sleep(period)
            self.seq += 1
            self.fleet.watch_modes()
            self.fleet.watch_sensors()
            self.publish_idle_states()
            if self.seq % every_metrics == 0 and self.is_coordinator() and self.fleet.agents:
                with contextlib.suppress(FormupError, ValueError):
                    self.bus.publish_metrics(self.metrics())
            if self.seq % every_status == 0:
                for h in self.fleet.hosted:
                    st = self.status(h)
                    if st is not None:
                        with contextlib.suppress(FormupError):
                            self.bus.publish_status(st)
