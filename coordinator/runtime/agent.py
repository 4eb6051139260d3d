"""One agent per vehicle: its own state in from MAVLink, its neighbours' in from Zenoh, the law,
an attitude target out to the vehicle, its state and law terms out to Zenoh.

What an agent reads (the communication graph, enforced by subscription)
-----------------------------------------------------------------------
Agent i subscribes to ``formup/<swarm>/vehicle/<j>/state`` for exactly the j in N_i, its
in-neighbours in the graph (``Graph.neighbours[i]``), never to a wildcard: a non-neighbour's
state never reaches its process unless another agent hosted there needs it.

The documented exception is the leader's centroid input. Eq. (26) (law A) needs ``x_cm`` and
eq. (39)/(44) (law B) needs ``xi_cm``; the paper notes that for the cyclic graph they are
observable from the leader's own input and output, but gives no observer. formup's leader
therefore subscribes to every vehicle's published state and forms the weighted centroid
``x_cm = sum_i w_i x_i`` (w: ``Graph.centroid_weights()``, uniform for balanced graphs) from the
latest of each; its source is the Zenoh state of every vehicle, named in :attr:`Agent.sources`.

One control cycle (at ``rate_hz``, 50 Hz by default)
----------------------------------------------------
1. Gather (:meth:`Agent.gather`): the link's latest LOCAL_POSITION_NED/ATTITUDE, the plan's
   slots, the fresh neighbours' published positions (law A) or ``xi`` (law B) summed, the
   parent's published ``xi_dot`` (law B), and for the leader every other vehicle's published
   state weighted by its centroid weight and the reference sample: one
   :class:`~coordinator.law.kernel.AgentIn` row.
2. The kernel (:func:`coordinator.law.kernel.run`): law A or B, the leader's centroid input,
   the outer loop to roll and pitch targets at the vehicle's heading, eq. (3)'s ``thrust_norm``
   (1 = hover, which the autopilot profile scales to the autopilot's thrust field) and the
   quaternion. It is called once for every batch of agents a wake-up steps
   (:meth:`Agent.step_many`; :meth:`Agent.step` is a batch of one).
3. Scatter (:meth:`Agent.finish`): the attitude target to the vehicle, then
   ``VehicleStateMsg`` (with xi, xi_dot) every cycle and ``SetpointMsg`` (q, thrust, law terms:
   for the dashboard and logs) every ``setpoint_every``-th cycle (10 Hz in a supervisor).

The plan's weights and slots come from :meth:`coordinator.runtime.plan.Plan.derived` (once per
plan version and process). In a supervisor, one :class:`~coordinator.runtime.batch.AgentGroup`
runs every hosted agent's cycle as soon as its telemetry is in (its timer as the fallback),
through :meth:`Agent.step_many`; :meth:`Agent.run` runs one agent alone on its own timer.

Loop latency is measured from the receive time of the newest telemetry the cycle used to the
moment its setpoint was handed to the socket (seconds, monotonic clock).
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from coordinator.bus.codec import SetpointMsg, StateFlags, VehicleStateMsg, trusted
from coordinator.bus.keys import vehicle_id as canonical_id
from coordinator.law import kernel
from coordinator.law.kernel import AgentIn, AgentOut, LawSettings
from coordinator.law.reference import RefSample
from coordinator.runtime.clock import Clock, Ticker
from coordinator.runtime.plan import Plan
from coordinator.runtime.store import LatestStore

__all__ = ["Agent", "AgentStats", "LawSettings", "VehicleIO", "io_from_autopilot"]

#: a neighbour's state older than this (s) is not used: the agent holds its last command
STALE_S = 0.5
#: the longest cycle-to-cycle gap (s) the law's integral action integrates over and the
#: disturbance observer steps over (longer: the cycle does not integrate, and re-seeds the
#: observer)
MAX_INT_DT_S = 0.2


@dataclass
class AgentStats:
    """Loop figures of one agent (seconds), bounded histories."""

    latency_s: deque[float] = field(default_factory=lambda: deque(maxlen=500))
    lateness_s: deque[float] = field(default_factory=lambda: deque(maxlen=500))
    cycles: int = 0
    skipped_no_state: int = 0
    stale_neighbour: int = 0
    #: since the last :meth:`take_jitter_s`: the tick lateness sum and sum of squares (s, s^2)
    #: and the ticks they cover
    window_late_sum_s: float = 0.0
    window_late_sq_s2: float = 0.0
    window_ticks: int = 0

    def add_lateness(self, lateness_s: float) -> None:
        """One tick's lateness (s; negative: stepped before its tick, on its telemetry)."""
        self.lateness_s.append(lateness_s)
        self.window_late_sum_s += lateness_s
        self.window_late_sq_s2 += lateness_s * lateness_s
        self.window_ticks += 1

    def take_jitter_s(self) -> float:
        """The jitter since the previous call (s), and start a new window: the standard
        deviation of the tick lateness ``sqrt(E[l^2] - E[l]^2)``, O(1) per agent (not a standard
        deviation over the 500-cycle history); NaN below two ticks."""
        m, s1, s2 = self.window_ticks, self.window_late_sum_s, self.window_late_sq_s2
        self.window_ticks, self.window_late_sum_s, self.window_late_sq_s2 = 0, 0.0, 0.0
        return math.sqrt(max(s2 / m - (s1 / m) ** 2, 0.0)) if m > 1 else math.nan

    def recent_latency_median_s(self, cycles: int = 50) -> float:
        """Median latency (s) of the last ``cycles`` cycles (1 s at 50 Hz; NaN before any):
        what the metrics report (a short sort per agent, not the 500-cycle history)."""
        lat = self.latency_s
        if not lat:
            return math.nan
        recent = sorted(itertools.islice(reversed(lat), cycles))
        return recent[len(recent) // 2]


def _no_times() -> tuple[float, float]:
    return (math.nan, math.nan)


class VehicleIO:
    """What an agent needs from its vehicle link: the latest state and a setpoint sink.

    ``times()`` gives the receive times ``(t_position_s, t_attitude_s)`` of the newest
    telemetry without a snapshot, and ``watch(callback)`` registers (None: clears) a callback run
    after each datagram that carried telemetry: with both, the agent group steps an agent as soon
    as its cycle's telemetry is in (:mod:`coordinator.runtime.batch`); without them it steps on
    its timer alone. Implemented over ``coordinator.link`` by :func:`io_from_autopilot`; kept as a
    narrow interface so the agent's cycle reads as the maths.
    """

    def __init__(
        self,
        state: Callable[[], object],
        send: Callable[[tuple[float, float, float, float], float], None],
        times: Callable[[], tuple[float, float]] | None = None,
        watch: Callable[[Callable[[], None] | None], None] | None = None,
    ) -> None:
        self.state = state
        self.send = send
        self.times = times or _no_times
        self.watch = watch


def io_from_autopilot(autopilot: object) -> VehicleIO:
    """Wrap a ``coordinator.link.autopilot.Autopilot``."""
    link = autopilot.link  # type: ignore[attr-defined]

    def watch(callback: Callable[[], None] | None) -> None:
        link.on_telemetry = callback

    send_target = autopilot.send_attitude_target  # type: ignore[attr-defined]
    tracker = link.tracker

    def send(q_wxyz: tuple[float, float, float, float], thrust_norm: float) -> None:
        # stamped with the vehicle time of the telemetry the cycle read (the newest: the cycle
        # runs synchronously between reading it and sending): see Autopilot.send_attitude_target
        send_target(q_wxyz, thrust_norm, None, tracker.time_boot_ms())

    return VehicleIO(
        state=lambda: link.state,
        send=send,
        times=link.tracker.telemetry_times,
        watch=watch,
    )


class Agent:
    """The formation agent of vehicle ``index`` (0-based), flying what ``plan`` says."""

    def __init__(
        self,
        index: int,
        vehicle_ids: list[str],
        plan: Plan,
        io: VehicleIO,
        states: LatestStore[str, VehicleStateMsg],
        clock: Clock,
        publish_state: Callable[[VehicleStateMsg], None],
        publish_setpoint: Callable[[SetpointMsg], None],
        rate_hz: float = 50.0,
        setpoint_rate_hz: float | None = None,
    ) -> None:
        self.index = index
        self.ids = vehicle_ids
        self.vehicle_id = canonical_id(vehicle_ids[index])
        self.plan = plan
        self.io = io
        self.states = states
        self.clock = clock
        self.publish_state = publish_state
        self.publish_setpoint = publish_setpoint
        self.rate_hz = rate_hz
        #: publish the SetpointMsg (law terms, for the dashboard and logs) every this many cycles
        #: (``rate_hz / setpoint_rate_hz``; None: every cycle); the attitude target itself goes
        #: to the vehicle every cycle
        self.setpoint_every = (
            1 if setpoint_rate_hz is None else max(1, round(rate_hz / setpoint_rate_hz))
        )
        self.stats = AgentStats()
        self.ticker: Ticker | None = None
        self.seq = 0
        #: the receive times of that LOCAL_POSITION_NED and that ATTITUDE (clock seconds)
        self.last_t_pos_att_s = (math.nan, math.nan)
        self.yaw_hold_rad: float | None = None
        self.last_ref: RefSample | None = None
        self.last_xi: tuple[float, float] = (0.0, 0.0)
        self.last_xi_dot: tuple[float, float] = (0.0, 0.0)
        #: the disturbance observer's estimates (kernel AgentOut.obs_*): the vehicle's, so a change
        #: of law keeps them
        self.law_obs: tuple[float, ...] = (0.0,) * 6
        #: the law's integral action state (kernel AgentOut.int_x, int_y; 0 while k_int = 0)
        self.law_int: tuple[float, float] = (0.0, 0.0)
        #: the clock time of the cycle that produced law_int and law_obs (NaN: none yet)
        self.last_cycle_s = math.nan
        self._version = -1
        self._derive()

    def _derive(self) -> None:
        """What the agent takes from the plan, recomputed once per plan change (the weights and
        slots once per process: :meth:`coordinator.runtime.plan.Plan.derived`)."""
        g = self.plan.graph
        d = self.plan.derived()
        self._plan_d = d
        self.graph = g
        self.is_leader = self.index == g.leader
        self.neighbours = list(g.neighbours[self.index])
        self.parent = d.parent[self.index]
        self.weights = d.weights
        self._w = [float(w) for w in d.weights]
        self._nbr_ids = [(j, self.ids[j]) for j in self.neighbours]
        self._others = [(k, v) for k, v in enumerate(self.ids) if k != self.index]
        self._w_others = [self._w[k] for k, _ in self._others]
        flags = StateFlags.OFFBOARD | StateFlags.POS_VALID | StateFlags.ATT_VALID
        if self.is_leader:
            flags |= StateFlags.LEADER
        self._flags = int(flags)
        self._flags_armed = int(flags | StateFlags.ARMED)
        self._version = self.plan.version
        # the integral action's state is in the flown law's units (A: tilt, B: acceleration):
        # a change of law starts it from 0; a reshape keeps it (it holds the vehicle's trim)
        kind = self.plan.settings.kind
        if kind != getattr(self, "_int_kind", kind):
            self.law_int = (0.0, 0.0)
        self._int_kind = kind

    @property
    def sources(self) -> list[str]:
        """The vehicle ids whose states this agent reads (neighbours; all, for the leader)."""
        if self._version != self.plan.version:
            self._derive()
        if self.is_leader:
            return [v for k, v in enumerate(self.ids) if k != self.index]
        return [self.ids[j] for j in self.neighbours]

    # -- one cycle ---------------------------------------------------------------------------

    def _fresh(self, j: int, now_s: float) -> VehicleStateMsg | None:
        entry = self.states.get(self.ids[j])
        if entry is None or now_s - entry.received_s > STALE_S:
            return None
        return entry.value

    def gather(self, now_s: float) -> tuple[AgentIn, Any] | None:
        """The kernel's inputs for a cycle at ``now_s`` and the vehicle state they came from;
        None (counted in ``skipped_no_state``) without a finite position, velocity and attitude.
        """
        if self._version != self.plan.version:
            self._derive()
        s: Any = self.io.state()
        if not (s.has_position and s.has_attitude):
            self.stats.skipped_no_state += 1
            return None
        pn, pe, pd = map(float, s.pos_ned_m)
        vn, ve, vd = map(float, s.vel_ned_mps)
        roll, pitch, yaw = map(float, s.euler_rad)
        isf = math.isfinite
        if not (
            isf(pn) and isf(pe) and isf(pd) and isf(vn) and isf(ve) and isf(vd)
            and isf(roll) and isf(pitch) and isf(yaw)
        ):  # fmt: skip
            # (a non-finite attitude would also stay in the disturbance observer's estimate)
            self.stats.skipped_no_state += 1
            return None
        if self.yaw_hold_rad is None:
            self.yaw_hold_rad = yaw
        slots = self._plan_d.slots_list(now_s)
        law_a = self.plan.settings.kind == "A"
        get = self.states.get
        n = 0
        qx = qy = sx = sy = 0.0
        for j, vid in self._nbr_ids:
            entry = get(vid)
            if entry is not None and now_s - entry.received_s <= STALE_S:
                m = entry.value
                n += 1
                if law_a:
                    p, sj = m.pos_ned_m, slots[j]
                    qx += p[0]
                    qy += p[1]
                    sx += sj[0]
                    sy += sj[1]
                else:
                    qx += m.xi[0]
                    qy += m.xi[1]
        if n < len(self._nbr_ids):
            self.stats.stale_neighbour += 1
        own = slots[self.index]
        lead, w_lead, c = 0.0, 1.0, (0.0, 0.0)
        ref = None
        up = (0.0, 0.0)
        if self.is_leader:
            ref = self.plan.ref_sample(now_s)
            vectors = self._published(now_s, "pos_ned_m" if law_a else "xi")
            if ref is not None and vectors is not None:
                lead, w_lead = 1.0, self._w[self.index]
                c = kernel.leader_centroid(
                    self.plan.settings, pn, pe, vn, ve, own[0], own[1], w_lead,
                    self._w_others, vectors,
                )  # fmt: skip
        elif not law_a:
            parent_msg = self._fresh(self.parent, now_s)
            if parent_msg is not None:
                up = parent_msg.xi_dot
        self.last_ref = ref
        rp: Any
        rv: Any
        ra: Any
        if ref is None:
            rp = rv = ra = (0.0, 0.0)
        else:
            rp, rv, ra = ref.pos_m, ref.vel_mps, ref.acc_mps2
        # the integral action and the observer step over the time since the previous cycle; none
        # after a gap longer than MAX_INT_DT_S (or before the first cycle, or a clock step back)
        dt = now_s - self.last_cycle_s
        dt = dt if 0.0 < dt <= MAX_INT_DT_S else 0.0
        self.last_cycle_s = now_s
        row = AgentIn(
            pn, pe, pd, vn, ve, vd, roll, pitch, yaw, self.yaw_hold_rad, own[0], own[1],
            n, qx, qy, sx, sy, lead, w_lead, c[0], c[1],
            float(rp[0]), float(rp[1]), float(rv[0]), float(rv[1]), float(ra[0]), float(ra[1]),
            up[0], up[1], dt, self.law_int[0], self.law_int[1], *self.law_obs,
        )  # fmt: skip
        return row, s

    def step(self, now_s: float, defer: list[tuple[Any, ...]] | None = None) -> bool:
        """One control cycle at clock time ``now_s`` (gather, the kernel on a batch of one,
        scatter): True when it ran (an attitude target went to the vehicle), False when there
        was no usable state to run on. With ``defer`` the state and setpoint messages are not
        published here but queued on it for :meth:`_publish` (a batch sends every attitude
        target first)."""
        got = self.gather(now_s)
        if got is None:
            return False
        row, s = got
        self.finish(s, row, kernel.run(self.plan.settings, [row])[0], defer)
        return True

    @staticmethod
    def step_many(agents: Sequence[Agent], now_s: float) -> list[bool | BaseException]:
        """One cycle of each of ``agents`` at ``now_s`` (what the agent group calls for a flush):
        per agent True (ran), False (no state) or the exception its cycle raised. The agents of
        one plan are gathered, run through the kernel in one call, and scattered. Every
        attitude target goes out before any state or setpoint is published (the loop latency of
        the last agent of a burst is then its share of the sends, not of the Zenoh puts too);
        publishing errors are that agent's result."""
        out: list[bool | BaseException] = [False] * len(agents)
        defer: list[tuple[Any, ...]] = []
        groups: dict[int, tuple[Plan, list[int], list[AgentIn], list[Any]]] = {}  # per plan
        for r, ag in enumerate(agents):
            try:
                got = ag.gather(now_s)
            except Exception as exc:  # this agent's cycle failed; the others go on
                out[r] = exc
                continue
            if got is None:
                continue
            grp = groups.get(id(ag.plan))
            if grp is None:
                grp = groups[id(ag.plan)] = (ag.plan, [], [], [])
            grp[1].append(r)
            grp[2].append(got[0])
            grp[3].append(got[1])
        for plan, rows_at, rows, states in groups.values():
            results = kernel.run(plan.settings, rows)
            for r, s, row, res in zip(rows_at, states, rows, results, strict=True):
                try:
                    agents[r].finish(s, row, res, defer)
                    out[r] = True
                except Exception as exc:  # this agent's link failed; the others go on
                    out[r] = exc
        row_of = {id(ag): r for r, ag in enumerate(agents)}
        for ag, state, setpoint in defer:
            try:
                ag._publish(state, setpoint)
            except Exception as exc:
                out[row_of[id(ag)]] = exc
        return out

    def finish(
        self, s: Any, r: AgentIn, o: AgentOut, defer: list[tuple[Any, ...]] | None = None
    ) -> None:
        """The end of a cycle: the kernel's attitude target to the vehicle, the loop figures,
        then (now, or queued on ``defer``) the state (every cycle) and the setpoint (every
        ``setpoint_every``-th) out. ``s`` is the vehicle state the cycle gathered into ``r``."""
        acc_x, acc_y, xi_x, xi_y, xd_x, xd_y, e_x, e_y, u_x, u_y, qw, qx, qy, qz = o[:14]
        thrust_norm = o.thrust
        xi, xi_dot, q_wxyz = (xi_x, xi_y), (xd_x, xd_y), (qw, qx, qy, qz)
        self.law_int = (o.int_x, o.int_y)
        self.law_obs = (o.obs_px, o.obs_vx, o.obs_dx, o.obs_py, o.obs_vy, o.obs_dy)
        pn, pe, pd, vn, ve, vd, roll, pitch, yaw = r[:9]
        self.last_xi, self.last_xi_dot = xi, xi_dot
        self.io.send(q_wxyz, thrust_norm)
        t_pos_s, t_att_s = float(s.t_position_s), float(s.t_attitude_s)
        t_rx = t_pos_s if t_pos_s > t_att_s else t_att_s
        self.last_t_pos_att_s = (t_pos_s, t_att_s)
        sent_s = self.clock.now_s()
        stats = self.stats
        stats.latency_s.append(sent_s - t_rx)
        stats.cycles += 1
        self.seq += 1
        # OFFBOARD: the formation law flies this vehicle (the coordinator waits for it)
        flags = self._flags_armed if getattr(s, "armed", False) else self._flags
        # stamped with the sample time of its data (the newest telemetry's receive time, as the
        # bus codec's time base says), so a receiver's now - stamp_s includes this loop's latency
        state = trusted(
            VehicleStateMsg,
            (
                self.vehicle_id, self.seq, t_rx, (pn, pe, pd), (vn, ve, vd), (roll, pitch, yaw),
                xi, xi_dot, flags,
            ),
        )  # fmt: skip
        setpoint = None
        if (self.seq - 1) % self.setpoint_every == 0:
            setpoint = trusted(
                SetpointMsg,
                (
                    self.vehicle_id, self.seq, sent_s, q_wxyz, thrust_norm, (e_x, e_y),
                    (acc_x, acc_y), (u_x, u_y),
                ),
            )  # fmt: skip
        if defer is None:
            self._publish(state, setpoint)
        else:
            defer.append((self, state, setpoint))

    def _publish(self, state: VehicleStateMsg, setpoint: SetpointMsg | None) -> None:
        """Publish this cycle's state (and, every ``setpoint_every``-th cycle, its setpoint)."""
        self.publish_state(state)
        if setpoint is not None:
            self.publish_setpoint(setpoint)

    def _published(self, now_s: float, name: str) -> list[Any] | None:
        """Every other vehicle's published ``name`` (the leader's documented exception), in
        vehicle order; None while any vehicle's state is missing or stale."""
        get = self.states.get
        vectors = []
        for _, vid in self._others:
            entry = get(vid)
            if entry is None or now_s - entry.received_s > STALE_S:
                return None
            vectors.append(getattr(entry.value, name))
        return vectors

    async def run(self, until: Callable[[], bool] | None = None) -> None:
        """Run cycles at ``rate_hz`` until ``until()`` is true (or the task is cancelled)."""
        self.ticker = Ticker(self.rate_hz, self.clock)
        while until is None or not until():
            await self.ticker.wait()
            self.stats.add_lateness(self.ticker.last_lateness_s)
            self.step(self.clock.now_s())
