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
1. Own state: the link's latest LOCAL_POSITION_NED/ATTITUDE, converted once to the paper's axes
   (``ned_to_paper``): horizontal position ``x_i``, velocity ``v_i``, altitude ``up``.
2. Law A (``law_a_agent``): ``e_i = sum_j ((x_i - s_i) - (x_j - s_j))`` minus, for the leader,
   ``u_1 = k_cm sat(x_cm^d - x_cm, M_cm) / w_leader``; law B (``law_b_agent``): the neighbours'
   published xi, and the parent's published xi_dot (followers) or ``u~_l`` (leader).
3. Outer loop (``outer.attitude_target``): the horizontal acceleration command becomes roll and
   pitch targets at the vehicle's heading, and eq. (3) gives ``thrust_norm`` (1 = hover), which
   the autopilot profile scales to the autopilot's thrust field.
4. Publish ``VehicleStateMsg`` (with xi, xi_dot) and ``SetpointMsg`` (q, thrust, law terms).

Loop latency is measured from the receive time of the newest telemetry the cycle used to the
moment its setpoint was handed to the socket (seconds, monotonic clock).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from coordinator.bus.codec import SetpointMsg, StateFlags, VehicleStateMsg
from coordinator.law import laws
from coordinator.law.formation import Formation
from coordinator.law.frames import ned_to_paper
from coordinator.law.graph import Graph
from coordinator.law.outer import OuterGains, attitude_target
from coordinator.law.reference import RefSample
from coordinator.runtime.clock import Clock, Ticker
from coordinator.runtime.store import LatestStore

#: a neighbour's state older than this (s) is not used: the agent holds its last command
STALE_S = 0.5


@dataclass(frozen=True)
class LawSettings:
    """Which law flies and its numbers (the same for every agent of a swarm)."""

    kind: str  # "A" or "B"
    a: laws.LawAGains
    b: laws.LawBGains
    inner: laws.InnerLoop
    outer: OuterGains
    altitude_m: float
    g_mps2: float = 9.81


@dataclass
class AgentStats:
    """Loop figures of one agent (seconds), bounded histories."""

    latency_s: deque[float] = field(default_factory=lambda: deque(maxlen=500))
    lateness_s: deque[float] = field(default_factory=lambda: deque(maxlen=500))
    cycles: int = 0
    skipped_no_state: int = 0
    stale_neighbour: int = 0

    def latency_median_s(self) -> float:
        return float(np.median(self.latency_s)) if self.latency_s else math.nan

    def latency_p99_s(self) -> float:
        return float(np.percentile(self.latency_s, 99)) if self.latency_s else math.nan

    def jitter_s(self) -> float:
        """Spread of the tick lateness: its standard deviation (s)."""
        return float(np.std(self.lateness_s)) if len(self.lateness_s) > 1 else math.nan


class VehicleIO:
    """What an agent needs from its vehicle link: the latest state and a setpoint sink.

    Implemented over ``coordinator.link`` by :func:`io_from_autopilot`; kept as a narrow
    interface so the agent's cycle reads as the maths.
    """

    def __init__(
        self,
        state: Callable[[], object],
        send: Callable[[tuple[float, float, float, float], float], None],
    ) -> None:
        self.state = state
        self.send = send


def io_from_autopilot(autopilot: object) -> VehicleIO:
    """Wrap a ``coordinator.link.profiles.Autopilot``."""
    return VehicleIO(
        state=lambda: autopilot.link.state,  # type: ignore[attr-defined]
        send=autopilot.send_attitude_target,  # type: ignore[attr-defined]
    )


class Agent:
    """The formation agent of vehicle ``index`` (0-based) in ``graph``."""

    def __init__(
        self,
        index: int,
        vehicle_ids: list[str],
        graph: Graph,
        formation: Formation,
        settings: LawSettings,
        io: VehicleIO,
        states: LatestStore[str, VehicleStateMsg],
        clock: Clock,
        publish_state: Callable[[VehicleStateMsg], None],
        publish_setpoint: Callable[[SetpointMsg], None],
        reference: Callable[[float], RefSample] | None = None,
        rate_hz: float = 50.0,
    ) -> None:
        self.index = index
        self.ids = vehicle_ids
        self.vehicle_id = vehicle_ids[index]
        self.graph = graph
        self.settings = settings
        self.io = io
        self.states = states
        self.clock = clock
        self.publish_state = publish_state
        self.publish_setpoint = publish_setpoint
        self.reference = reference
        self.rate_hz = rate_hz
        self.is_leader = index == graph.leader
        self.neighbours = list(graph.neighbours[index])
        self.parent = graph.parent_tree()[index]
        self.weights = np.asarray(graph.centroid_weights(), dtype=float)
        slots = np.asarray(formation.centred(self.weights).slots_m, dtype=float)
        self.slots = slots
        self.stats = AgentStats()
        self.seq = 0
        self.mission_t0_s: float | None = None
        self.yaw_hold_rad: float | None = None
        self.last_ref: RefSample | None = None
        self.last_xi = np.zeros(2)
        self.last_xi_dot = np.zeros(2)
        self.altitude_m = settings.altitude_m
        if settings.kind == "B":
            laws.check_law_b_stability(graph, settings.b)

    @property
    def sources(self) -> list[str]:
        """The vehicle ids whose states this agent reads (neighbours; all, for the leader)."""
        if self.is_leader:
            return [v for k, v in enumerate(self.ids) if k != self.index]
        return [self.ids[j] for j in self.neighbours]

    def start_mission(self, t0_s: float) -> None:
        """The reference's time origin (leader), in clock seconds."""
        self.mission_t0_s = t0_s

    # -- one cycle ---------------------------------------------------------------------------

    def _own(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float] | None:
        s = self.io.state()
        if not (s.has_position and s.has_attitude):  # type: ignore[attr-defined]
            return None
        pos = ned_to_paper(s.pos_ned_m)  # type: ignore[attr-defined]
        vel = ned_to_paper(s.vel_ned_mps)  # type: ignore[attr-defined]
        euler = np.asarray(s.euler_rad, dtype=float)  # type: ignore[attr-defined]
        t_rx = max(s.t_position_s, s.t_attitude_s)  # type: ignore[attr-defined]
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))):
            return None
        return pos, vel, euler, float(t_rx), float(s.pos_ned_m[2])  # type: ignore[attr-defined]

    def _neighbour(self, j: int, now_s: float) -> VehicleStateMsg | None:
        entry = self.states.get(self.ids[j])
        if entry is None or now_s - entry.received_s > STALE_S:
            return None
        return entry.value

    def _ref(self, now_s: float) -> RefSample | None:
        if self.reference is None or self.mission_t0_s is None:
            return None
        return self.reference(now_s - self.mission_t0_s)

    def step(self, now_s: float) -> SetpointMsg | None:
        """One control cycle at clock time ``now_s``; returns the setpoint sent (or None)."""
        own = self._own()
        if own is None:
            self.stats.skipped_no_state += 1
            return None
        pos3, vel3, euler, t_rx, _ = own
        x, v = pos3[:2], vel3[:2]
        if self.yaw_hold_rad is None:
            self.yaw_hold_rad = float(euler[2])
        nbrs = [self._neighbour(j, now_s) for j in self.neighbours]
        if any(m is None for m in nbrs):
            self.stats.stale_neighbour += 1
            nbrs_ok = [m for m in nbrs if m is not None]
            idx_ok = [j for j, m in zip(self.neighbours, nbrs, strict=True) if m is not None]
        else:
            nbrs_ok, idx_ok = nbrs, list(self.neighbours)  # type: ignore[assignment]
        st = self.settings
        ref = self._ref(now_s) if self.is_leader else None
        self.last_ref = ref
        leader_u = np.zeros(2)
        if st.kind == "A":
            nb_pos = np.array([ned_to_paper(m.pos_ned_m)[:2] for m in nbrs_ok]).reshape(-1, 2)
            pull = None
            if self.is_leader and ref is not None:
                cm = self._centroid_pos(x, now_s)
                if cm is not None:
                    pull = laws.leader_pull_a(cm, ref.pos_m, st.a, float(self.weights[self.index]))
                    leader_u = np.asarray(pull, dtype=float)
            out = laws.law_a_agent(
                x, v, self.slots[self.index], nb_pos, self.slots[idx_ok], st.a, st.inner,
                st.g_mps2, leader_pull_m=pull,
            )  # fmt: skip
            xi = v + st.b.kappa * (x - self.slots[self.index])
            xi_dot = np.zeros(2)
        else:
            nb_xi = np.array([m.xi for m in nbrs_ok]).reshape(-1, 2)
            xi_own = v + st.b.kappa * (x - self.slots[self.index])
            if self.is_leader:
                u_l = np.zeros(2)
                if ref is not None:
                    xi_cm = self._centroid_xi(xi_own, now_s)
                    if xi_cm is not None:
                        u_l = laws.leader_input_b(xi_cm, ref, st.b)
                leader_u = np.asarray(u_l, dtype=float)
                out = laws.law_b_agent(
                    x, v, self.slots[self.index], nb_xi, st.b, leader_input_mps2=u_l,
                    tilt_max_rad=st.inner.tilt_max_rad, g_mps2=st.g_mps2,
                )  # fmt: skip
            else:
                parent_msg = self._neighbour(self.parent, now_s)
                parent_xi_dot = np.zeros(2) if parent_msg is None else np.array(parent_msg.xi_dot)
                out = laws.law_b_agent(
                    x, v, self.slots[self.index], nb_xi, st.b,
                    parent_xi_dot_mps2=parent_xi_dot,
                    tilt_max_rad=st.inner.tilt_max_rad, g_mps2=st.g_mps2,
                )  # fmt: skip
            xi = np.asarray(out.xi, dtype=float)
            xi_dot = np.asarray(out.xi_dot, dtype=float)
        self.last_xi, self.last_xi_dot = xi, xi_dot
        target = attitude_target(
            out.acc_cmd_mps2, euler[2], pos3[2], vel3[2], self.altitude_m, euler[0], euler[1],
            st.outer, st.g_mps2, yaw_d_rad=self.yaw_hold_rad,
        )  # fmt: skip
        q = tuple(float(c) for c in np.asarray(target.q_wxyz).reshape(4))
        thrust = float(np.asarray(target.thrust_norm).reshape(()))
        self.io.send(q, thrust)  # type: ignore[arg-type]
        sent_s = self.clock.now_s()
        self.stats.latency_s.append(sent_s - t_rx)
        self.stats.cycles += 1
        self.seq += 1
        flags = StateFlags.LEADER if self.is_leader else 0
        state_msg = VehicleStateMsg(
            self.vehicle_id, self.seq, sent_s,
            tuple(float(c) for c in ned_to_paper(pos3)),  # paper -> NED (involution)
            tuple(float(c) for c in ned_to_paper(vel3)),
            tuple(float(c) for c in euler),
            tuple(float(c) for c in xi), tuple(float(c) for c in xi_dot), int(flags),
        )  # fmt: skip
        self.publish_state(state_msg)
        cons = np.nan_to_num(np.asarray(out.consensus_err_m, dtype=float), nan=0.0)
        sp = SetpointMsg(
            self.vehicle_id, self.seq, sent_s, q, thrust,
            tuple(float(c) for c in cons), tuple(float(c) for c in out.acc_cmd_mps2),
            tuple(float(c) for c in leader_u),
        )  # fmt: skip
        self.publish_setpoint(sp)
        return sp

    def _others(self, now_s: float) -> list[tuple[int, VehicleStateMsg]] | None:
        out = []
        for k, vid in enumerate(self.ids):
            if k == self.index:
                continue
            entry = self.states.get(vid)
            if entry is None or now_s - entry.received_s > STALE_S:
                return None
            out.append((k, entry.value))
        return out

    def _centroid_pos(self, own_x: np.ndarray, now_s: float) -> np.ndarray | None:
        """``sum_i w_i x_i`` from the own position and every other vehicle's latest state."""
        others = self._others(now_s)
        if others is None:
            return None
        cm = self.weights[self.index] * own_x
        for k, m in others:
            cm = cm + self.weights[k] * ned_to_paper(m.pos_ned_m)[:2]
        return cm

    def _centroid_xi(self, own_xi: np.ndarray, now_s: float) -> np.ndarray | None:
        """``sum_i w_i xi_i`` from the own xi and every other vehicle's published xi."""
        others = self._others(now_s)
        if others is None:
            return None
        cm = self.weights[self.index] * own_xi
        for k, m in others:
            cm = cm + self.weights[k] * np.asarray(m.xi, dtype=float)
        return cm

    async def run(self, until: Callable[[], bool] | None = None) -> None:
        """Run cycles at ``rate_hz`` until ``until()`` is true (or the task is cancelled)."""
        ticker = Ticker(self.rate_hz, self.clock)
        while until is None or not until():
            await ticker.wait()
            self.stats.lateness_s.append(ticker.last_lateness_s)
            self.step(self.clock.now_s())
