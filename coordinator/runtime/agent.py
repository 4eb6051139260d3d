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
1. Own state: the link's latest LOCAL_POSITION_NED/ATTITUDE in the paper's axes (NED with down
   flipped): horizontal position ``x_i``, velocity ``v_i``, altitude ``up``.
2. Law A (``law_a_agent``): ``e_i = sum_j ((x_i - s_i) - (x_j - s_j))`` minus, for the leader,
   ``u_1 = k_cm sat(x_cm^d - x_cm, M_cm) / w_leader``; law B (``law_b_agent``): the neighbours'
   published xi, and the parent's published xi_dot (followers) or ``u~_l`` (leader).
3. Outer loop (``outer.attitude_target``): the horizontal acceleration command becomes roll and
   pitch targets at the vehicle's heading, and eq. (3) gives ``thrust_norm`` (1 = hover), which
   the autopilot profile scales to the autopilot's thrust field.
4. Publish ``VehicleStateMsg`` (with xi, xi_dot) every cycle and ``SetpointMsg`` (q, thrust,
   law terms: for the dashboard and logs) every ``setpoint_every``-th cycle (10 Hz in a
   supervisor).

The cycle computes on plain floats (one agent's 2-vectors: numpy's per-call overhead is larger
than the maths), the formulas of ``coordinator.law`` term for term; the plan's weights and slots
come from :func:`coordinator.runtime.batch.derived` (once per plan version and process). In a
supervisor, one :class:`~coordinator.runtime.batch.AgentGroup` runs every hosted agent's cycle
as soon as its telemetry is in (its timer as the fallback), through :meth:`Agent.step_many`: a
batch of at least ``VECTOR_MIN`` followers runs on arrays (:mod:`coordinator.runtime.many`),
the same maths; :meth:`Agent.run` runs one agent alone on its own timer.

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
from coordinator.law.outer import OuterGains
from coordinator.law.reference import RefSample
from coordinator.runtime.batch import derived
from coordinator.runtime.clock import Clock, Ticker
from coordinator.runtime.many import VECTOR_MIN, step_followers
from coordinator.runtime.plan import LawSettings, Plan
from coordinator.runtime.store import LatestStore

__all__ = ["Agent", "AgentStats", "LawSettings", "VehicleIO", "io_from_autopilot"]

#: a neighbour's state older than this (s) is not used: the agent holds its last command
STALE_S = 0.5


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
        deviation of the tick lateness ``sqrt(E[l^2] - E[l]^2)``, O(1) per agent (a std over the
        500-cycle history costs ~15 us per agent per report); NaN below two ticks."""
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
    """Wrap a ``coordinator.link.profiles.Autopilot``."""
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


def _sat(s: float, bound: float) -> float:
    """``clip(s, -bound, bound)`` on floats (the law's ``_sat``; bounds are validated gains)."""
    return min(max(s, -bound), bound)


def _attitude_target(
    ax: float,
    ay: float,
    yaw_rad: float,
    alt_up_m: float,
    vz_up_mps: float,
    alt_d_m: float,
    roll_meas_rad: float,
    pitch_meas_rad: float,
    gains: OuterGains,
    g_mps2: float,
    yaw_d_rad: float,
) -> tuple[tuple[float, float, float, float], float]:
    """:func:`coordinator.law.outer.attitude_target` for one vehicle on floats: ``(q_wxyz,
    thrust_norm)``.

    ``a_fwd = cos(psi) a_x + sin(psi) a_y``, ``a_right = -sin(psi) a_x + cos(psi) a_y``;
    ``pitch_d = sat(-atan(a_fwd/g))``, ``roll_d = sat(atan(a_right cos(pitch_d)/g))`` (tilt_max);
    ``thrust = clip((1 + u_z/g) / (cos(roll) cos(pitch)), 0, thrust_max)`` with
    ``u_z = -sat(k_z_vel vz, m_z_vel) - sat(k_z_pos (up - up_d), m_z_pos)``; q from ZYX Euler.
    """
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    a_fwd = c * ax + s * ay
    a_right = -s * ax + c * ay
    tilt = gains.tilt_max_rad
    pitch = _sat(-math.atan(a_fwd / g_mps2), tilt)
    roll = _sat(math.atan(a_right * math.cos(pitch) / g_mps2), tilt)
    u_z = -_sat(gains.k_z_vel * vz_up_mps, gains.m_z_vel) - _sat(
        gains.k_z_pos * (alt_up_m - alt_d_m), gains.m_z_pos
    )
    cos_tilt = math.cos(roll_meas_rad) * math.cos(pitch_meas_rad)
    thrust = min(max((1.0 + u_z / g_mps2) / cos_tilt, 0.0), gains.thrust_max_norm)
    hr, hp, hy = 0.5 * roll, 0.5 * pitch, 0.5 * yaw_d_rad
    cr, sr, cp, sp = math.cos(hr), math.sin(hr), math.cos(hp), math.sin(hp)
    cy, sy = math.cos(hy), math.sin(hy)
    q = (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )
    return q, thrust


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
        self._version = -1
        self._derive()

    def _derive(self) -> None:
        """What the agent takes from the plan, recomputed once per plan change (the weights and
        slots once per process: :func:`coordinator.runtime.batch.derived`)."""
        g = self.plan.graph
        d = derived(self.plan)
        self._plan_d = d
        self.graph = g
        self.is_leader = self.index == g.leader
        self.neighbours = list(g.neighbours[self.index])
        self.parent = d.parent[self.index]
        self.weights = d.weights
        self._w = [float(w) for w in d.weights]
        self._nbr_ids = [(j, self.ids[j]) for j in self.neighbours]
        self._others = [(k, v) for k, v in enumerate(self.ids) if k != self.index]
        flags = StateFlags.OFFBOARD | StateFlags.POS_VALID | StateFlags.ATT_VALID
        if self.is_leader:
            flags |= StateFlags.LEADER
        self._flags = int(flags)
        self._flags_armed = int(flags | StateFlags.ARMED)
        self._version = self.plan.version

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

    def step(self, now_s: float, defer: list[tuple[Any, ...]] | None = None) -> bool:
        """One control cycle at clock time ``now_s``: True when it ran (an attitude target went
        to the vehicle), False when there was no usable state to run on. With ``defer`` the
        state and setpoint messages are not published here but queued on it for
        :meth:`publish_deferred` (a batch sends every attitude target first).

        Scalar arithmetic on one agent's 2-vectors (plain floats: numpy on 2-element arrays costs
        more than the maths); the formulas are :func:`coordinator.law.laws.law_a_agent`,
        :func:`~coordinator.law.laws.leader_pull_a`, :func:`~coordinator.law.laws.law_b_agent`,
        :func:`~coordinator.law.laws.leader_input_b` and
        :func:`coordinator.law.outer.attitude_target`, term for term (the tests hold the agent
        to the vectorised laws to 1e-9).
        """
        if self._version != self.plan.version:
            self._derive()
        s = self.io.state()
        if not (s.has_position and s.has_attitude):  # type: ignore[attr-defined]
            self.stats.skipped_no_state += 1
            return False
        pn, pe, pd = map(float, s.pos_ned_m)  # type: ignore[attr-defined]
        vn, ve, vd = map(float, s.vel_ned_mps)  # type: ignore[attr-defined]
        roll_m, pitch_m, yaw_m = map(float, s.euler_rad)  # type: ignore[attr-defined]
        t_pos, t_att = float(s.t_position_s), float(s.t_attitude_s)  # type: ignore[attr-defined]
        isf = math.isfinite
        if not (isf(pn) and isf(pe) and isf(pd) and isf(vn) and isf(ve) and isf(vd)):
            self.stats.skipped_no_state += 1
            return False
        # paper axes: x north, y east, z up
        x, y, z_up, vx, vy, vz_up = pn, pe, -pd, vn, ve, -vd
        if self.yaw_hold_rad is None:
            self.yaw_hold_rad = yaw_m
        slots = self._plan_d.slots_list(now_s)
        sx, sy = slots[self.index]
        get = self.states.get
        fresh: list[tuple[int, VehicleStateMsg]] = []
        for j, vid in self._nbr_ids:
            entry = get(vid)
            if entry is not None and now_s - entry.received_s <= STALE_S:
                fresh.append((j, entry.value))
        if len(fresh) < len(self._nbr_ids):
            self.stats.stale_neighbour += 1
        st = self.plan.settings
        ref = self.plan.ref_sample(now_s) if self.is_leader else None
        self.last_ref = ref
        g = st.g_mps2
        kappa = st.b.kappa
        lux = luy = 0.0
        if st.kind == "A":
            a, inner = st.a, st.inner
            # e_i = sum_j ((x_i - s_i) - (x_j - s_j)) [- u_1 for the leader]
            dx, dy = x - sx, y - sy
            ex = ey = 0.0
            for j, m in fresh:
                p, sj = m.pos_ned_m, slots[j]
                ex += dx - (p[0] - sj[0])
                ey += dy - (p[1] - sj[1])
            if self.is_leader and ref is not None:
                cm = self._centroid(x, y, now_s, "pos_ned_m")
                if cm is not None:  # u_1 = k_cm sat(x_cm^d - x_cm, m_cm) / w_leader
                    rx, ry = (float(c) for c in ref.pos_m)
                    w_l = self._w[self.index]
                    lux = a.k_cm * _sat(rx - cm[0], a.m_cm) / w_l
                    luy = a.k_cm * _sat(ry - cm[1], a.m_cm) / w_l
                    ex, ey = ex - lux, ey - luy
            # p = sat(k_vel v, m_vel) + sat(k_pos e, m_pos); acc = -g tan(sat(p / k3, tilt_max))
            # (sat inlined as min(max(.)): this runs 50 times a second per vehicle)
            mv, mp, tilt = a.m_vel, a.m_pos, inner.tilt_max_rad
            px = min(max(a.k_vel * vx, -mv), mv) + min(max(a.k_pos * ex, -mp), mp)
            py = min(max(a.k_vel * vy, -mv), mv) + min(max(a.k_pos * ey, -mp), mp)
            ax = -g * math.tan(min(max(px / inner.k_angle, -tilt), tilt))
            ay = -g * math.tan(min(max(py / inner.k_angle, -tilt), tilt))
            xi = (vx + kappa * (x - sx), vy + kappa * (y - sy))
            xi_dot = (0.0, 0.0)
            cons = (ex, ey)
        else:
            b = st.b
            xix, xiy = vx + kappa * (x - sx), vy + kappa * (y - sy)
            nx = ny = 0.0
            for _, m in fresh:
                nx += xix - m.xi[0]
                ny += xiy - m.xi[1]
            if self.is_leader:
                if ref is not None:
                    xi_cm = self._centroid(xix, xiy, now_s, "xi")
                    if xi_cm is not None:  # u~_l = -k_cm sat(xi_cm - xi_d, m_cm) + xi_d'
                        rp, rv, ra = ref.pos_m, ref.vel_mps, ref.acc_mps2
                        for k in range(2):
                            xi_d = float(rv[k]) + kappa * float(rp[k])
                            xi_d_dot = float(ra[k]) + kappa * float(rv[k])
                            u = -b.k_cm * _sat(xi_cm[k] - xi_d, b.m_cm) + xi_d_dot
                            if k == 0:
                                lux = u
                            else:
                                luy = u
                utx, uty = lux, luy
            else:
                parent_msg = self._fresh(self.parent, now_s)
                utx, uty = (0.0, 0.0) if parent_msg is None else parent_msg.xi_dot[:2]
            # ubar = -gamma sum_j (xi_i - xi_j) + u~; acc = clip_norm(ubar - kappa v, g tan tilt)
            bx = -b.gamma * nx + utx - kappa * vx
            by = -b.gamma * ny + uty - kappa * vy
            lim = g * math.tan(st.inner.tilt_max_rad)
            scale = min(1.0, lim / max(math.sqrt(bx * bx + by * by), 1e-300))
            ax, ay = bx * scale, by * scale
            xi = (xix, xiy)
            xi_dot = (ax + kappa * vx, ay + kappa * vy)
            cons = (0.0, 0.0)  # the neighbours' xi carry no positions (law_b_agent: NaN)
        q, thrust = _attitude_target(
            ax, ay, yaw_m, z_up, vz_up, st.altitude_m, roll_m, pitch_m, st.outer, g,
            self.yaw_hold_rad,
        )  # fmt: skip
        self._finish(
            (pn, pe, pd), (vn, ve, vd), (roll_m, pitch_m, yaw_m), getattr(s, "armed", False),
            t_pos, t_att, xi, xi_dot, q, thrust, cons, (ax, ay), (lux, luy), defer,
        )  # fmt: skip
        return True

    @staticmethod
    def step_many(agents: Sequence[Agent], now_s: float) -> list[bool | BaseException]:
        """One cycle of each of ``agents`` at ``now_s`` (what the agent group calls for a flush):
        per agent True (ran), False (no state) or the exception its cycle raised. With at least
        ``VECTOR_MIN`` followers of one plan over one store, those run on arrays
        (:func:`coordinator.runtime.many.step_followers`); the rest (the leader, small batches)
        run :meth:`step` one by one. Every attitude target goes out before any state or
        setpoint is published (the loop latency of the last agent of a burst is then its share of
        the sends, not of the Zenoh puts too); publishing errors are that agent's result."""
        out: list[bool | BaseException] = [False] * len(agents)
        defer: list[tuple[Any, ...]] = []
        batch: list[int] = []
        if len(agents) >= VECTOR_MIN:
            first = agents[0]
            for r, ag in enumerate(agents):
                if ag._version != ag.plan.version:
                    ag._derive()
                if not ag.is_leader and ag.plan is first.plan and ag.states is first.states:
                    batch.append(r)
            if len(batch) < VECTOR_MIN:
                batch = []
        results = step_followers([agents[r] for r in batch], now_s, defer)
        for r, res in zip(batch, results, strict=True):
            out[r] = res
        in_batch = set(batch)
        for r, ag in enumerate(agents):
            if r in in_batch:
                continue
            try:
                out[r] = ag.step(now_s, defer)
            except Exception as exc:  # this agent's cycle failed; the others go on
                out[r] = exc
        row = {id(ag): r for r, ag in enumerate(agents)}
        for ag, state, setpoint in defer:
            try:
                ag._publish(state, setpoint)
            except Exception as exc:
                out[row[id(ag)]] = exc
        return out

    def _finish(
        self,
        pos_ned_m: tuple[float, float, float],
        vel_ned_mps: tuple[float, float, float],
        euler_rad: tuple[float, float, float],
        armed: bool,
        t_pos_s: float,
        t_att_s: float,
        xi: tuple[float, float],
        xi_dot: tuple[float, float],
        q_wxyz: tuple[float, float, float, float],
        thrust_norm: float,
        consensus_err_m: tuple[float, float],
        acc_cmd_mps2: tuple[float, float],
        leader_u_mps2: tuple[float, float],
        defer: list[tuple[Any, ...]] | None = None,
    ) -> None:
        """The end of a cycle, whoever computed it (:meth:`step`, or
        :func:`coordinator.runtime.many.step_followers` for a batch): the attitude target to the
        vehicle, the loop figures, then (now, or queued on ``defer``) the state (every cycle) and
        the setpoint (every ``setpoint_every``-th) out. Python floats only."""
        self.last_xi, self.last_xi_dot = xi, xi_dot
        self.io.send(q_wxyz, thrust_norm)
        t_rx = t_pos_s if t_pos_s > t_att_s else t_att_s
        self.last_t_pos_att_s = (t_pos_s, t_att_s)
        sent_s = self.clock.now_s()
        stats = self.stats
        stats.latency_s.append(sent_s - t_rx)
        stats.cycles += 1
        self.seq += 1
        # OFFBOARD: the formation law flies this vehicle (the coordinator waits for it)
        flags = self._flags_armed if armed else self._flags
        # stamped with the sample time of its data (the newest telemetry's receive time, as the
        # bus codec's time base says), so a receiver's now - stamp_s includes this loop's latency
        state = trusted(
            VehicleStateMsg,
            (
                self.vehicle_id, self.seq, t_rx, pos_ned_m, vel_ned_mps, euler_rad, xi, xi_dot,
                flags,
            ),
        )  # fmt: skip
        setpoint = None
        if (self.seq - 1) % self.setpoint_every == 0:
            setpoint = trusted(
                SetpointMsg,
                (
                    self.vehicle_id, self.seq, sent_s, q_wxyz, thrust_norm, consensus_err_m,
                    acc_cmd_mps2, leader_u_mps2,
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

    def _centroid(
        self, own_x: float, own_y: float, now_s: float, name: str
    ) -> tuple[float, float] | None:
        """``sum_i w_i q_i`` of the own quantity and every other vehicle's published ``name``
        (its first two components; the leader's documented exception); None while any vehicle's
        state is missing or stale."""
        w = self._w
        cx, cy = w[self.index] * own_x, w[self.index] * own_y
        get = self.states.get
        for k, vid in self._others:
            entry = get(vid)
            if entry is None or now_s - entry.received_s > STALE_S:
                return None
            v = getattr(entry.value, name)
            cx += w[k] * v[0]
            cy += w[k] * v[1]
        return cx, cy

    async def run(self, until: Callable[[], bool] | None = None) -> None:
        """Run cycles at ``rate_hz`` until ``until()`` is true (or the task is cancelled)."""
        self.ticker = Ticker(self.rate_hz, self.clock)
        while until is None or not until():
            await self.ticker.wait()
            self.stats.add_lateness(self.ticker.last_lateness_s)
            self.step(self.clock.now_s())
