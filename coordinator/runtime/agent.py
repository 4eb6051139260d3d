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
from coordinator.law.frames import ned_to_paper
from coordinator.law.outer import attitude_target
from coordinator.law.reference import RefSample
from coordinator.runtime.clock import Clock, Ticker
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
    ) -> None:
        self.index = index
        self.ids = vehicle_ids
        self.vehicle_id = vehicle_ids[index]
        self.plan = plan
        self.io = io
        self.states = states
        self.clock = clock
        self.publish_state = publish_state
        self.publish_setpoint = publish_setpoint
        self.rate_hz = rate_hz
        self.stats = AgentStats()
        self.ticker: Ticker | None = None
        self.seq = 0
        self.yaw_hold_rad: float | None = None
        self.last_ref: RefSample | None = None
        self.last_xi = np.zeros(2)
        self.last_xi_dot = np.zeros(2)
        self._version = -1
        self._derive()

    def _derive(self) -> None:
        """What the agent takes from the plan, recomputed once per plan change."""
        g = self.plan.graph
        self.graph = g
        self.is_leader = self.index == g.leader
        self.neighbours = list(g.neighbours[self.index])
        self.parent = g.parent_tree()[self.index]
        self.weights = self.plan.weights()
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

    def _own(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float] | None:
        s = self.io.state()
        if not (s.has_position and s.has_attitude):  # type: ignore[attr-defined]
            return None
        pos_ned = np.asarray(s.pos_ned_m, dtype=float)  # type: ignore[attr-defined]
        vel_ned = np.asarray(s.vel_ned_mps, dtype=float)  # type: ignore[attr-defined]
        np.asarray(s.euler_rad, dtype=float)  # type: ignore[attr-defined]
        t_rx = max(s.t_position_s, s.t_attitude_s)  # type: ignore[attr-defined]
        if not (np.all(np.isfinite(pos_ned)) and np.all(np.isfinite(vel_ned))):
            return None
        return pos_ned, vel_ned, ned_to_paper(pos_ned), ned_to_paper(vel_ned), float(t_rx)

    def _fresh(self, j: int, now_s: float) -> VehicleStateMsg | None:
        entry = self.states.get(self.ids[j])
        if entry is None or now_s - entry.received_s > STALE_S:
            return None
        return entry.value

    def step(self, now_s: float) -> SetpointMsg | None:
        """One control cycle at clock time ``now_s``; returns the setpoint sent (or None)."""
        if self._version != self.plan.version:
            self._derive()
        own = self._own()
        if own is None:
            self.stats.skipped_no_state += 1
            return None
        pos_ned, vel_ned, pos3, vel3, t_rx = own
        euler = np.asarray(self.io.state().euler_rad, dtype=float)  # type: ignore[attr-defined]
        x, v = pos3[:2], vel3[:2]
        if self.yaw_hold_rad is None:
            self.yaw_hold_rad = float(euler[2])
        slots = self.plan.slots_m(now_s)
        nbrs = [(j, self._fresh(j, now_s)) for j in self.neighbours]
        fresh = [(j, m) for j, m in nbrs if m is not None]
        if len(fresh) < len(nbrs):
            self.stats.stale_neighbour += 1
        idx_ok = [j for j, _ in fresh]
        st = self.plan.settings
        ref = self.plan.ref_sample(now_s) if self.is_leader else None
        self.last_ref = ref
        leader_u = np.zeros(2)
        if st.kind == "A":
            nb_pos = np.array([ned_to_paper(m.pos_ned_m)[:2] for _, m in fresh]).reshape(-1, 2)
            pull = None
            if self.is_leader and ref is not None:
                cm = self._centroid(x, now_s, lambda m: ned_to_paper(m.pos_ned_m)[:2])
                if cm is not None:
                    pull = laws.leader_pull_a(cm, ref.pos_m, st.a, float(self.weights[self.index]))
                    leader_u = np.asarray(pull, dtype=float)
            out = laws.law_a_agent(
                x, v, slots[self.index], nb_pos, slots[idx_ok], st.a, st.inner, st.g_mps2,
                leader_pull_m=pull,
            )  # fmt: skip
            xi = v + st.b.kappa * (x - slots[self.index])
            xi_dot = np.zeros(2)
        else:
            nb_xi = np.array([m.xi for _, m in fresh]).reshape(-1, 2)
            common = {"tilt_max_rad": st.inner.tilt_max_rad, "g_mps2": st.g_mps2}
            if self.is_leader:
                u_l = np.zeros(2)
                if ref is not None:
                    xi_own = v + st.b.kappa * (x - slots[self.index])
                    xi_cm = self._centroid(xi_own, now_s, lambda m: np.asarray(m.xi, float))
                    if xi_cm is not None:
                        u_l = laws.leader_input_b(xi_cm, ref, st.b)
                leader_u = np.asarray(u_l, dtype=float)
                out = laws.law_b_agent(
                    x, v, slots[self.index], nb_xi, st.b, leader_input_mps2=u_l, **common
                )
            else:
                parent_msg = self._fresh(self.parent, now_s)
                parent_xi_dot = np.zeros(2) if parent_msg is None else np.array(parent_msg.xi_dot)
                out = laws.law_b_agent(
                    x, v, slots[self.index], nb_xi, st.b, parent_xi_dot_mps2=parent_xi_dot,
                    **common,
                )  # fmt: skip
            xi = np.asarray(out.xi, dtype=float)
            xi_dot = np.asarray(out.xi_dot, dtype=float)
        self.last_xi, self.last_xi_dot = xi, xi_dot
        target = attitude_target(
            out.acc_cmd_mps2, euler[2], pos3[2], vel3[2], st.altitude_m, euler[0], euler[1],
            st.outer, st.g_mps2, yaw_d_rad=self.yaw_hold_rad,
        )  # fmt: skip
        q = tuple(float(c) for c in np.asarray(target.q_wxyz).reshape(4))
        thrust = float(np.asarray(target.thrust_norm).reshape(()))
        self.io.send(q, thrust)  # type: ignore[arg-type]
        sent_s = self.clock.now_s()
        self.stats.latency_s.append(sent_s - t_rx)
        self.stats.cycles += 1
        self.seq += 1
        # OFFBOARD: the formation law flies this vehicle (the coordinator waits for it)
        flags = StateFlags.OFFBOARD | StateFlags.POS_VALID | StateFlags.ATT_VALID
        if self.is_leader:
            flags |= StateFlags.LEADER
        if getattr(self.io.state(), "armed", False):
            flags |= StateFlags.ARMED
        self.publish_state(
            VehicleStateMsg(
                self.vehicle_id,
                self.seq,
                sent_s,
                tuple(pos_ned),
                tuple(vel_ned),
                tuple(euler),
                tuple(xi),
                tuple(xi_dot),
                int(flags),
            )
        )
        cons = np.nan_to_num(np.asarray(out.consensus_err_m, dtype=float), nan=0.0)
        sp = SetpointMsg(
            self.vehicle_id, self.seq, sent_s, q, thrust, tuple(cons),
            tuple(np.asarray(out.acc_cmd_mps2, dtype=float)), tuple(leader_u),
        )  # fmt: skip
        self.publish_setpoint(sp)
        return sp

    def _centroid(
        self, own: np.ndarray, now_s: float, value: Callable[[VehicleStateMsg], np.ndarray]
    ) -> np.ndarray | None:
        """``sum_i w_i q_i`` of the own quantity and every other vehicle's published one (the
        leader's documented exception); None while any vehicle's state is missing or stale."""
        cm = self.weights[self.index] * own
        for k in range(len(self.ids)):
            if k == self.index:
                continue
            m = self._fresh(k, now_s)
            if m is None:
                return None
            cm = cm + self.weights[k] * value(m)
        return cm

    async def run(self, until: Callable[[], bool] | None = None) -> None:
        """Run cycles at ``rate_hz`` until ``until()`` is true (or the task is cancelled)."""
        self.ticker = Ticker(self.rate_hz, self.clock)
        while until is None or not until():
            await self.ticker.wait()
            self.stats.lateness_s.append(self.ticker.last_lateness_s)
            self.step(self.clock.now_s())
