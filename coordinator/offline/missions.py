"""Mission steps offline: a step list becomes a timeline of events, flown by the one step
interpreter (:mod:`coordinator.mission.interpreter`) against the offline closed loop."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from coordinator.law import reference as ref_mod
from coordinator.law.gains import InnerLoop
from coordinator.law.law_a import LawA
from coordinator.law.law_b import LawB
from coordinator.law.metrics import centroid_errors, formation_errors, tilt_rad
from coordinator.law.outer import OuterGains, thrust_norm, tilt_targets
from coordinator.mission.file import MissionConfig
from coordinator.mission.interpreter import StepEvent
from coordinator.offline.core import FloatArray, Trajectory
from coordinator.offline.loop import InnerLoopFast, setup_physics
from coordinator.offline.metrics import PhaseMetrics, phase_metrics
from vehiclesim import dynamics
from vehiclesim.params import InnerLoopGains, VehicleParams


@dataclass(frozen=True)
class MissionRun:
    """A step list flown offline: the trajectory, the timeline and the errors recorded as flown.

    ``formation_err_m`` ``(T, N)`` and ``centroid_err_m`` ``(T,)`` use the slots, weights and
    reference in force at each sample; ``traj.slots_m``/``traj.weights`` are the final ones.
    ``outcome`` is ``completed``, ``held`` / ``landed`` / ``aborted`` (a wait's policy after its
    timeout) or ``failed`` (a step failed).
    """

    traj: Trajectory
    events: tuple[StepEvent, ...]
    formation_err_m: FloatArray
    centroid_err_m: FloatArray
    outcome: str

    @property
    def ok(self) -> bool:
        return self.outcome == "completed"

    def metrics(self) -> list[PhaseMetrics]:
        """Per-phase figures; phases are the steps that took time."""
        e = self.traj.euler_rad
        tilt = tilt_rad(e)
        return phase_metrics(
            self.traj.t_s,
            self.traj.pos_ned_m,
            self.traj.ref_pos_m,
            self.traj.slots_m,
            self.traj.weights,
            self.traj.phases,
            tilt,
            formation_err_m=self.formation_err_m,
            centroid_err_m=self.centroid_err_m,
        )


def format_timeline(events: Sequence[StepEvent]) -> str:
    """A plain-text timeline: one row per step (start, end, result and why)."""
    rows = [f"{'#':>3} {'step':<24} {'start s':>8} {'end s':>8}  result"]
    for ev in events:
        why = f" ({ev.reason})" if ev.reason else ""
        rows.append(
            f"{ev.index:>3} {ev.label[:24]:<24} {ev.t_start_s:8.2f} {ev.t_end_s:8.2f}  "
            f"{ev.result}{why}"
        )
    return "\n".join(rows)


TAKEOFF_TOL_M = 0.10  # takeoff ends when every vehicle is this close to the target altitude...
TAKEOFF_VZ_TOL_MPS = 0.25  # ...and climbing slower than this
LANDED_M = 0.02  # landing ends when every vehicle is this close to the ground


class _SimSwarm:
    """The simulated swarm a step list flies: the interpreter's
    :class:`~coordinator.mission.port.SwarmPort` over the dynamics' state ``(N, 12)``.

    It holds what the steps change: the swarm configuration (graph, law, leader), the formation
    slots (a Form's transition moves them linearly, tick by tick), the law object built from
    them, the centroid reference (sampled at each tick: :attr:`point`), the altitude target and
    the armed / airborne flags. ``k`` is the law tick (set by the loop).
    """

    def __init__(
        self, swarm: Any, state: FloatArray, rate_hz: float, il: InnerLoop, tilt_max_rad: float,
        g_mps2: float, in_the_air: bool,
    ) -> None:  # fmt: skip
        self.cur = swarm
        self.state = state
        self.n = state.shape[0]
        self.ids = [str(k + 1) for k in range(self.n)]
        self.rate_hz = rate_hz
        self.il, self.tilt_max_rad, self.g = il, tilt_max_rad, g_mps2
        self.k = 0
        self.is_armed = self.is_airborne = in_the_air
        self.alt_d = float(swarm.altitude_m) if in_the_air else 0.0
        self.slots = np.asarray(swarm.build_formation().slots_m, dtype=float)
        self.graph = swarm.build_graph()
        self.ctrl = self.build(self.slots)
        self.point = np.zeros(2)
        self.seg_ref: ref_mod.Reference = ref_mod.Constant(self.point)
        self.k_seg = 0
        self.transition: tuple[FloatArray, FloatArray, int, int] | None = None  # old, new, k0, n

    def build(self, slots_m: FloatArray) -> LawA | LawB:
        fm = _Slots(slots_m)
        if self.cur.law.kind == "A":
            return LawA(self.graph, fm, self.cur.law.a, self.il, self.g)
        return LawB(self.graph, fm, self.cur.law.b, self.tilt_max_rad, self.g)

    def up_m(self) -> FloatArray:
        return -self.state[:, dynamics.DOWN]

    # -- the loop

    def end_transition(self) -> None:
        """A Form's transition whose time is up leaves the slots at the new ones exactly."""
        if self.transition is not None and self.k >= self.transition[2] + self.transition[3]:
            self.slots = self.transition[1]
            self.transition = None
            self.ctrl = self.build(self.slots)

    def follow(self) -> ref_mod.RefSample:
        """This tick's slots along a transition, and the reference sample (sets :attr:`point`)."""
        if self.transition is not None:
            old, new, k0, ticks = self.transition
            f = min(1.0, (self.k - k0) / ticks)
            self.slots = old + f * (new - old)
            self.ctrl = self.build(self.slots)
        ref = self.seg_ref.sample((self.k - self.k_seg) / self.rate_hz)
        self.point = np.asarray(ref.pos_m, dtype=float)
        return ref

    # -- SwarmPort

    def reference_point(self) -> FloatArray:
        return self.point

    def set_reference(self, reference: ref_mod.Reference) -> None:
        self.seg_ref, self.k_seg = reference, self.k

    def apply(self, step: Any) -> None:
        self.cur = step.apply(self.cur)
        if step.kind != "form":  # graph, law or leader: the law object anew
            self.graph = self.cur.build_graph()
            self.ctrl = self.build(self.slots)
            return
        new = np.asarray(step.formation(self.n).slots_m, dtype=float)
        ticks = round(step.transition_s * self.rate_hz)
        if ticks <= 0:
            self.slots = new
            self.ctrl = self.build(self.slots)
        else:
            self.transition = (self.slots.copy(), new, self.k, ticks)

    def arm(self) -> None:
        self.is_armed = True

    def disarm(self) -> None:
        self.is_armed = False

    def takeoff(self, altitude_m: float) -> None:
        self.is_airborne = True
        self.alt_d = altitude_m

    def land(self) -> None:
        self.alt_d = 0.0

    def pending(self) -> bool:
        return False  # every command takes effect at once

    def vehicles_not(self, state: str) -> list[str]:
        """Takeoff: within :data:`TAKEOFF_TOL_M` of the altitude and slower than
        :data:`TAKEOFF_VZ_TOL_MPS`; landed: not airborne (airborne from the takeoff until
        every vehicle is below :data:`LANDED_M` after a land, when the motors stop)."""
        if state == "armed":
            return [] if self.is_armed else self.ids
        if state == "disarmed":
            return self.ids if self.is_armed else []
        up = self.up_m()
        if state == "at_altitude":
            vz_up = -self.state[:, 5]
            ok = (np.abs(up - self.alt_d) < TAKEOFF_TOL_M) & (np.abs(vz_up) < TAKEOFF_VZ_TOL_MPS)
            return [self.ids[k] for k in range(self.n) if not ok[k]]
        if self.is_airborne and self.alt_d == 0.0 and np.all(up < LANDED_M):
            self.is_airborne = False
        if not self.is_airborne:
            return []
        return [self.ids[k] for k in range(self.n) if self.alt_d > 0.0 or up[k] >= LANDED_M]

    def condition_value(self, condition: str) -> float:
        xy, w = self.state[:, 0:2], self.ctrl.weights
        if condition == "formation_below":
            return float(formation_errors(xy, self.ctrl.slots_m, w).max())
        return float(centroid_errors(xy[None], self.point[None], w)[0])


def fly_steps(
    swarm: Any,
    steps: Sequence[Any],
    *,
    initial_pos_ned_m: ArrayLike | None = None,
    physics_hz: float = 250.0,
    vehicle: VehicleParams | None = None,
    inner_gains: InnerLoopGains | None = None,
    outer: OuterGains | None = None,
    takeoff_timeout_s: float = 60.0,
    land_timeout_s: float = 60.0,
    max_duration_s: float = 3600.0,
    labels: Sequence[str] | None = None,
) -> MissionRun:
    """Fly a list of :mod:`coordinator.mission.steps` steps on ``swarm`` (a SwarmConfig): the
    law against the dynamics (split inner loop: what flies on the wire), one scenario.

    The steps run in :class:`~coordinator.mission.interpreter.Interpreter` on the law ticks
    (its module docstring gives the semantics) against the simulated swarm: graph, law and
    leader changes rebuild the law objects at once; a Form moves the slots linearly over its
    transition; Takeoff ends when every vehicle is within :data:`TAKEOFF_TOL_M` of the altitude
    and slower than :data:`TAKEOFF_VZ_TOL_MPS`; Land when every vehicle is below
    :data:`LANDED_M`, then the thrust is cut; disarm in the air fails; takeoff needs arming.

    Without a Takeoff step the vehicles are armed and hold ``swarm.altitude_m`` from t = 0 (the
    paper's scenario: they climb while forming). A failed step stops the mission under its
    policy (a flight step's and a wait's ``land`` land the swarm first).
    """
    from coordinator.mission import steps as st
    from coordinator.mission.interpreter import Interpreter, Timeouts

    rate_hz = float(swarm.rate_hz)
    vehicle, inner_gains, outer, substeps, dt, il = setup_physics(
        vehicle, inner_gains, outer, physics_hz, rate_hz
    )
    g = vehicle.g_mps2

    p0 = np.asarray(
        swarm.initial_pos_ned_m() if initial_pos_ned_m is None else initial_pos_ned_m, float
    )
    n = p0.shape[0]
    state = dynamics.initial_state(p0)
    stepper = dynamics.stepper(n)
    fast = InnerLoopFast(n, inner_gains)
    angle_d = fast.target
    angle_d[:, 2] = state[:, dynamics.YAW]
    xy, vxy = state[:, 0:2], state[:, 3:5]
    yaw, roll, pitch = state[:, dynamics.YAW], state[:, dynamics.ROLL], state[:, dynamics.PITCH]

    in_the_air = not any(isinstance(s, st.Takeoff) for s in steps)
    sim = _SimSwarm(swarm, state, rate_hz, il, inner_gains.tilt_max_rad, g, in_the_air)
    interp = Interpreter(
        steps, sim, lambda: sim.k / rate_hz, labels=labels,
        timeouts=Timeouts(takeoff_timeout_s, land_timeout_s),
    )  # fmt: skip

    rec: dict[str, list[Any]] = {
        k: [] for k in ("t", "pos", "vel", "att", "acc", "thr", "ref", "refv", "form", "cm")
    }
    max_ticks = int(max_duration_s * rate_hz)
    k = 0
    zero_acc = np.zeros((n, 2))
    while True:
        t = k / rate_hz
        sim.k = k
        sim.end_transition()
        done = interp.tick() or k >= max_ticks
        ref = sim.follow()
        point, ctrl, alt_d = sim.point, sim.ctrl, sim.alt_d
        up = -state[:, dynamics.DOWN]
        vz_up = -state[:, 5]
        if sim.is_airborne:
            acc = ctrl.acc_cmd(xy, vxy, ref)
            angle_d[:, 0], angle_d[:, 1] = tilt_targets(acc, yaw, outer.tilt_max_rad, g)
            thr = thrust_norm(up, vz_up, alt_d, roll, pitch, outer, g)
            if not isinstance(interp.active, st.Land) and np.all(up < LANDED_M) and alt_d == 0.0:
                thr = np.zeros(n)
        else:
            acc = zero_acc
            angle_d[:, 0:2] = 0.0
            thr = np.zeros(n)
        rec["t"].append(t)
        rec["pos"].append(state[:, 0:3].copy())
        rec["vel"].append(state[:, 3:6].copy())
        rec["att"].append(state[:, 6:9].copy())
        rec["acc"].append(np.array(acc, dtype=float))
        rec["thr"].append(np.asarray(thr, dtype=float).copy())
        rec["ref"].append(point.copy())
        rec["refv"].append(np.asarray(ref.vel_mps, dtype=float))
        rec["form"].append(formation_errors(xy, ctrl.slots_m, ctrl.weights))
        rec["cm"].append(float(centroid_errors(xy[None], point[None], ctrl.weights)[0]))
        if done:
            interp.finish(f"mission longer than max_duration_s {max_duration_s:g} s")
            break
        thrust = np.asarray(thr) * g
        for _ in range(substeps):
            tau = fast(state, angle_d)
            stepper.step(state, thrust, tau, dt, vehicle, None, out=state)
        k += 1

    traj = Trajectory(
        t_s=np.asarray(rec["t"], dtype=float),
        pos_ned_m=np.stack(rec["pos"]),
        vel_ned_mps=np.stack(rec["vel"]),
        euler_rad=np.stack(rec["att"]),
        ref_pos_m=np.asarray(rec["ref"], dtype=float),
        ref_vel_mps=np.asarray(rec["refv"], dtype=float),
        acc_cmd_mps2=np.stack(rec["acc"]),
        thrust_norm=np.stack(rec["thr"]),
        slots_m=np.asarray(sim.ctrl.slots_m),
        weights=np.asarray(sim.ctrl.weights),
        phases=tuple(interp.phases) or (("all", 0.0, float(rec["t"][-1])),),
        meta={
            "law": sim.cur.law.kind,
            "inner": "split",
            "graph": sim.graph.name,
            "rate_hz": rate_hz,
            "physics_hz": physics_hz,
        },
    )
    return MissionRun(
        traj,
        tuple(interp.events),
        np.stack(rec["form"]),
        np.asarray(rec["cm"], dtype=float),
        interp.outcome,
    )


@dataclass(frozen=True, eq=False)
class _Slots:
    """A formation given by its slots only (what the laws read: ``slots_m``)."""

    slots_m: FloatArray


def fly_mission(mission: MissionConfig, **kwargs: Any) -> MissionRun:
    """:func:`fly_steps` of a mission file's steps, labelled ``step[K] <label>``."""
    labels = None
    if mission.step_origin:
        labels = [s.describe() for s in mission.steps]
    return fly_steps(mission.swarm, mission.steps, labels=labels, **kwargs)
