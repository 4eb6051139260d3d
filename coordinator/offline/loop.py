"""The offline closed loop: the law against :mod:`vehiclesim.dynamics` with its inner loops, at
``physics_hz``, the law at ``rate_hz`` with a zero-order hold (the package docstring: the split
and torque forms)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from coordinator.law import reference as ref_mod
from coordinator.law.gains import InnerLoop, LawAGains, LawBGains
from coordinator.law.graph import Graph
from coordinator.law.law_a import LawA, law_a_torque_feed
from coordinator.law.law_b import LawB
from coordinator.law.metrics import tilt_rad
from coordinator.law.outer import OuterGains, thrust_norm, tilt_targets
from coordinator.mission.file import MissionConfig
from coordinator.offline.core import FloatArray, OfflineError, Trajectory
from coordinator.offline.metrics import PhaseMetrics, phase_metrics
from vehiclesim import dynamics
from vehiclesim.attitude import altitude_thrust
from vehiclesim.params import InnerLoopGains, VehicleParams


def inner_loop_numbers(gains: InnerLoopGains) -> InnerLoop:
    """vehiclesim's inner-loop gains as the numbers law A needs (law never imports vehiclesim)."""
    return InnerLoop(
        k_rate=gains.k_rate,
        k_angle=gains.k_angle,
        m_rate=gains.m_rate,
        m_angle=gains.m_angle,
        tilt_max_rad=gains.tilt_max_rad,
    )


class InnerLoopFast:
    """:func:`vehiclesim.attitude.attitude_torque` with preallocated buffers (same maths).

    Roll/pitch ``-sat(k_rate rate, m_rate) - sat(k_angle (angle - angle_d), m_angle)`` plus an
    optional extra term (law A's torque form feeds ``+-p`` with angle_d = 0); yaw eq. (4) with the
    error wrapped to [-pi, pi). Tested equal to vehiclesim's function.

    Hot path: the state's angle and rate columns (6:12) are contiguous, so the angle error and the
    rate are one ``(n, 6)`` block ``[angle - angle_d, rate - 0]``, scaled by the negated gains and
    clipped once (``-sat(k x, m) = sat(-k x, m)`` exactly); the torque is the sum of its halves.
    Callers that write the targets into :attr:`target` (a view of the block's offsets) skip a copy.
    """

    def __init__(self, n: int, gains: InnerLoopGains) -> None:
        self.neg_k = -np.array(
            [
                gains.k_angle,
                gains.k_angle,
                gains.k_yaw,
                gains.k_rate,
                gains.k_rate,
                gains.k_yaw_rate,
            ]
        )
        self.m_hi = np.array(
            [
                gains.m_angle,
                gains.m_angle,
                gains.m_yaw,
                gains.m_rate,
                gains.m_rate,
                gains.m_yaw_rate,
            ]
        )
        if not np.all(self.m_hi > 0):
            raise OfflineError(f"inner-loop saturation levels must be positive: {self.m_hi}")
        self.m_lo = -self.m_hi
        self.offset = np.zeros((n, 6))  # [angle_d, 0, 0, 0]
        self.target = self.offset[:, 0:3]
        self.buf = np.empty((n, 6))
        self.col = np.empty(n)
        self.tau = np.empty((n, 3))

    def __call__(
        self, state: FloatArray, angle_d: FloatArray, extra: FloatArray | None = None
    ) -> FloatArray:
        """``angle_d`` ``(n, 3)`` (roll, pitch, yaw targets); returns the (n, 3) command."""
        buf, col, tau = self.buf, self.col, self.tau
        if angle_d is not self.target:
            np.copyto(self.target, angle_d)
        np.subtract(state[:, 6:12], self.offset, out=buf)
        np.add(buf[:, 2], math.pi, out=col)
        np.mod(col, 2.0 * math.pi, out=col)
        np.subtract(col, math.pi, out=buf[:, 2])
        buf *= self.neg_k
        np.maximum(buf, self.m_lo, out=buf)
        np.minimum(buf, self.m_hi, out=buf)
        np.add(buf[:, 3:6], buf[:, 0:3], out=tau)
        if extra is not None:
            tau[:, 0:2] += extra
        return tau


def simulate_swarm(
    graph: Graph,
    formation: Any,
    reference: ref_mod.Reference,
    duration_s: float,
    initial_pos_ned_m: ArrayLike,
    *,
    altitude_m: float = 2.0,
    law: Literal["A", "B"] = "A",
    gains_a: LawAGains | None = None,
    gains_b: LawBGains | None = None,
    inner: Literal["split", "torque"] = "split",
    rate_hz: float = 50.0,
    physics_hz: float = 250.0,
    vehicle: VehicleParams | None = None,
    inner_gains: InnerLoopGains | None = None,
    outer: OuterGains | None = None,
    phases: Sequence[tuple[str, float, float]] | None = None,
    record: bool = True,
    rng: np.random.Generator | None = None,
) -> Trajectory | None:
    """Fly ``reference`` for ``duration_s`` and return the time series (None if not ``record``).

    ``initial_pos_ned_m`` is ``(N, 3)`` or ``(B, N, 3)`` (a batch of scenarios); vehicles start
    at rest, level, heading north, and hold ``altitude_m`` (up) and their initial heading.
    """
    vehicle, inner_gains, outer, substeps, dt, il = setup_physics(
        vehicle, inner_gains, outer, physics_hz, rate_hz
    )
    g = vehicle.g_mps2
    if law == "A":
        ctrl: LawA | LawB = LawA(graph, formation, gains_a, il, g)
    elif law == "B":
        ctrl = LawB(graph, formation, gains_b, inner_gains.tilt_max_rad, g)
    else:
        raise OfflineError(f"unknown law {law!r} (A or B)")
    if inner not in ("split", "torque"):
        raise OfflineError(f"unknown inner-loop form {inner!r} (split or torque)")

    p0 = np.asarray(initial_pos_ned_m, dtype=float)
    batched = p0.ndim == 3
    p0 = p0 if batched else p0[None]
    nb, n = p0.shape[0], p0.shape[1]
    if n != graph.n:
        raise OfflineError(f"{n} initial positions for a graph of {graph.n} vehicles")
    state = dynamics.initial_state(p0.reshape(-1, 3))
    yaw_d = state[:, dynamics.YAW].copy()
    down_d = np.full(nb * n, -altitude_m)
    stepper = dynamics.stepper(nb * n)

    n_ticks = math.floor(duration_s * rate_hz + 1e-9) + 1
    rec: dict[str, list[FloatArray]] = {k: [] for k in ("t", "pos", "vel", "att", "acc", "thr")}
    ref_pos, ref_vel = [], []

    # views into the state (stepper.step writes the state in place, out=state): no copies
    xy = state[:, 0:2].reshape(nb, n, 2)
    vxy = state[:, 3:5].reshape(nb, n, 2)
    yaw, roll, pitch = state[:, dynamics.YAW], state[:, dynamics.ROLL], state[:, dynamics.PITCH]
    up, vz_up = np.empty(nb * n), np.empty(nb * n)
    tilt_max = outer.tilt_max_rad
    fast = InnerLoopFast(nb * n, inner_gains)
    angle_d = fast.target
    angle_d[:, 2] = yaw_d
    thrust: Any = g
    split = inner == "split"
    for k in range(n_ticks):
        t = k / rate_hz
        ref = reference.sample(t)
        acc = ctrl.acc_cmd(xy, vxy, ref).reshape(-1, 2)
        if split:
            # coordinator.law.outer.attitude_target without the quaternion (same numbers)
            np.negative(state[:, dynamics.DOWN], out=up)
            np.negative(state[:, 5], out=vz_up)
            angle_d[:, 0], angle_d[:, 1] = tilt_targets(acc, yaw, tilt_max, g)
            thr_rec = thrust_norm(up, vz_up, altitude_m, roll, pitch, outer, g)
            thrust = thr_rec * g
        else:
            thr_rec = altitude_thrust(state, down_d, inner_gains, g) / g
        if record:
            rec["t"].append(np.array(t))
            rec["pos"].append(state[:, 0:3].copy())
            rec["vel"].append(state[:, 3:6].copy())
            rec["att"].append(state[:, 6:9].copy())
            rec["acc"].append(acc)
            rec["thr"].append(np.asarray(thr_rec, dtype=float).copy())
            ref_pos.append(ref.pos_m)
            ref_vel.append(ref.vel_mps)
        if k == n_ticks - 1:
            break
        for sub in range(substeps):
            if split:
                tau = fast(state, angle_d)
            else:
                r = ref if sub == 0 else reference.sample(t + sub * dt)
                if isinstance(ctrl, LawA):
                    angle_d[:, 0:2] = 0.0
                    feed = law_a_torque_feed(ctrl.p(xy, vxy, r), yaw.reshape(nb, n), il).reshape(
                        -1, 2
                    )
                    tau = fast(state, angle_d, feed)
                else:
                    a_cmd = ctrl.acc_cmd(xy, vxy, r).reshape(-1, 2)
                    angle_d[:, 0], angle_d[:, 1] = tilt_targets(
                        a_cmd, yaw, inner_gains.tilt_max_rad, g
                    )
                    tau = fast(state, angle_d)
                thrust = altitude_thrust(state, down_d, inner_gains, g)
            stepper.step(state, thrust, tau, dt, vehicle, rng, out=state)

    if not record:
        return None

    def stack(key: str, last: int) -> FloatArray:
        a = np.stack(rec[key])
        return (
            a.reshape((a.shape[0], nb, n) + ((last,) if last else ()))
            if batched
            else (a.reshape((a.shape[0], n) + ((last,) if last else ())))
        )

    w, slots = ctrl.weights, ctrl.slots_m
    return Trajectory(
        t_s=np.asarray(rec["t"], dtype=float),
        pos_ned_m=stack("pos", 3),
        vel_ned_mps=stack("vel", 3),
        euler_rad=stack("att", 3),
        ref_pos_m=np.asarray(ref_pos, dtype=float),
        ref_vel_mps=np.asarray(ref_vel, dtype=float),
        acc_cmd_mps2=stack("acc", 2),
        thrust_norm=stack("thr", 0),
        slots_m=np.asarray(slots),
        weights=np.asarray(w),
        phases=tuple(phases or (("all", 0.0, float(duration_s)),)),
        meta={
            "law": law,
            "inner": inner,
            "graph": graph.name,
            "rate_hz": rate_hz,
            "physics_hz": physics_hz,
        },
    )


def setup_physics(
    vehicle: VehicleParams | None,
    inner_gains: InnerLoopGains | None,
    outer: OuterGains | None,
    physics_hz: float,
    rate_hz: float,
) -> tuple[VehicleParams, InnerLoopGains, OuterGains, int, float, InnerLoop]:
    """What both runners derive first: the defaults (the outer tilt bound from the inner loop's),
    the validated outer gains, the physics sub-steps per law step (``physics_hz`` must be an
    integer multiple of ``rate_hz``), the physics time step (s) and the inner-loop numbers."""
    vehicle = vehicle or VehicleParams()
    inner_gains = inner_gains or InnerLoopGains()
    outer = outer or OuterGains(tilt_max_rad=inner_gains.tilt_max_rad)
    outer.validate()
    substeps = physics_hz / rate_hz
    if abs(substeps - round(substeps)) > 1e-9 or substeps < 1:
        raise OfflineError(f"physics_hz {physics_hz:g} must be a multiple of rate_hz {rate_hz:g}")
    return (
        vehicle,
        inner_gains,
        outer,
        round(substeps),
        1.0 / physics_hz,
        inner_loop_numbers(inner_gains),
    )


def simulate(
    mission: MissionConfig,
    *,
    law: Literal["A", "B"] | None = None,
    inner: Literal["split", "torque"] = "split",
    topology: str | None = None,
    duration_s: float | None = None,
    initial_pos_ned_m: ArrayLike | None = None,
    physics_hz: float = 250.0,
    vehicle: VehicleParams | None = None,
    inner_gains: InnerLoopGains | None = None,
    record: bool = True,
) -> Trajectory | None:
    """Fly a mission file's scenario (its swarm, law, gains and steps); CLI-style overrides."""
    swarm = mission.swarm
    graph = swarm.build_graph(topology)
    total = mission.duration_s if duration_s is None else float(duration_s)
    phases = [(lbl, t0, min(t1, total)) for lbl, t0, t1 in mission.phases() if t0 < total]
    return simulate_swarm(
        graph,
        swarm.build_formation(),
        mission.reference,
        total,
        swarm.initial_pos_ned_m() if initial_pos_ned_m is None else initial_pos_ned_m,
        altitude_m=swarm.altitude_m,
        law=law or swarm.law.kind,  # type: ignore[arg-type]
        gains_a=swarm.law.a,
        gains_b=swarm.law.b,
        inner=inner,
        rate_hz=swarm.rate_hz,
        physics_hz=physics_hz,
        vehicle=vehicle,
        # the swarm's tilt limit (law.tilt_max_deg) bounds the paper vehicle's targets too
        inner_gains=inner_gains or InnerLoopGains(tilt_max_rad=swarm.law.inner.tilt_max_rad),
        phases=phases,
        record=record,
    )


def metrics_of(traj: Trajectory) -> list[PhaseMetrics]:
    """:func:`phase_metrics` of a trajectory (paper horizontal axes; 3D distances)."""
    pos = traj.pos_ned_m
    e = traj.euler_rad
    tilt = tilt_rad(e)
    return phase_metrics(
        traj.t_s, pos, traj.ref_pos_m, traj.slots_m, traj.weights, traj.phases, tilt
    )
