"""The offline closed loop: a law against the vehicle dynamics in one process, no network.

Physics at ``physics_hz`` (250 Hz by default): :mod:`vehiclesim.dynamics` (RK4) with the vehicle's
inner loops (:mod:`vehiclesim.attitude`). The law runs at the swarm's ``rate_hz`` with a
zero-order hold, in one of two forms (DESIGN.md, "The split of the paper's law across the wire"):

* ``inner="split"`` -- what flies on the wire: the law's acceleration command becomes an attitude
  target and a normalised thrust (:func:`coordinator.law.outer.attitude_target`, as an autopilot
  receives SET_ATTITUDE_TARGET), held between law ticks; the vehicle's inner loop
  ``tau = -sat(k4 rate) - sat(k3 (angle - angle_d))`` tracks it at physics rate.
* ``inner="torque"`` -- the paper's law as printed: for law A the full per-axis torque
  ``tau = -sat(k4 rate) - sat(k3 angle) +- p`` ((23)-(24), (27)-(28)), for law B the inner loop on
  law B's tilt, both evaluated at physics rate, with eq. (3) for the thrust at physics rate.

Everything is vectorised over a batch of ``B`` independent scenarios of ``N`` vehicles (same
graph, formation and reference; different initial positions), for Monte-Carlo runs and the
benchmark. :func:`phase_metrics` is pure (arrays in, numbers out) and serves the networked demo
too; the formation figures themselves (:func:`formation_errors`, :func:`centroid_errors`,
:func:`min_distances`) are :mod:`coordinator.law.metrics`, re-exported here.
"""

from __future__ import annotations

import csv
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coordinator.errors import FormupError
from coordinator.law import reference as ref_mod
from coordinator.law.graph import Graph
from coordinator.law.laws import InnerLoop, LawA, LawAGains, LawB, LawBGains, law_a_torque_feed
from coordinator.law.metrics import centroid_errors, formation_errors, min_distances, tilt_rad
from coordinator.law.outer import OuterGains, thrust_norm, tilt_targets
from coordinator.mission.file import MissionConfig
from coordinator.mission.interpreter import StepEvent
from vehiclesim import dynamics
from vehiclesim.attitude import altitude_thrust
from vehiclesim.params import InnerLoopGains, VehicleParams

FloatArray = NDArray[np.float64]

FORMED_M = 0.05  # formation error below which the swarm counts as formed


class OfflineError(FormupError):
    """The offline runner cannot fly the requested combination (e.g. bad rates)."""


@dataclass(frozen=True)
class Trajectory:
    """Time series at the law rate. Shapes: ``T`` samples, optional batch ``B``, ``N`` vehicles.

    ``pos_ned_m``/``vel_ned_mps``/``euler_rad`` ``(T, [B,] N, 3)``; ``ref_pos_m``/``ref_vel_mps``
    ``(T, 2)`` (paper axes); ``acc_cmd_mps2`` ``(T, [B,] N, 2)``; ``thrust_norm`` ``(T, [B,] N)``.
    """

    t_s: FloatArray
    pos_ned_m: FloatArray
    vel_ned_mps: FloatArray
    euler_rad: FloatArray
    ref_pos_m: FloatArray
    ref_vel_mps: FloatArray
    acc_cmd_mps2: FloatArray
    thrust_norm: FloatArray
    slots_m: FloatArray
    weights: FloatArray
    phases: tuple[tuple[str, float, float], ...]
    meta: dict[str, Any] = field(default_factory=dict)

    def formation_error_m(self) -> FloatArray:
        """``(T, [B,] N)``: ``||(x_i - x_cm) - s_i||`` (horizontal)."""
        return formation_errors(self.pos_ned_m[..., :2], self.slots_m, self.weights)

    def centroid_error_m(self) -> FloatArray:
        """``(T, [B])``: ``||x_cm - x^d||`` (horizontal)."""
        return centroid_errors(self.pos_ned_m[..., :2], self.ref_pos_m, self.weights)


# ---------------------------------------------------------------------------------------------
# metrics (the formation figures live in coordinator.law.metrics, shared with the runtime)


@dataclass(frozen=True)
class PhaseMetrics:
    """Figures of one phase (floats, or arrays over the batch). Times from the phase start (s).

    ``time_to_formation_s``: first time after which the swarm's formation error (max over
    vehicles) stays below the threshold to the phase end (NaN: never). Errors in metres, tilt in
    radians; ``final_centroid_m`` is the centroid error at the phase's last sample.
    """

    label: str
    t_start_s: float
    t_end_s: float
    time_to_formation_s: Any
    rms_formation_m: Any
    max_formation_m: Any
    rms_centroid_m: Any
    max_centroid_m: Any
    final_centroid_m: Any
    max_tilt_rad: Any
    min_distance_m: Any


def phase_metrics(
    t_s: ArrayLike,
    pos_m: ArrayLike,
    ref_pos_m: ArrayLike,
    slots_m: ArrayLike,
    weights: ArrayLike,
    phases: Sequence[tuple[str, float, float]],
    tilt_rad: ArrayLike | None = None,
    formed_m: float = FORMED_M,
    *,
    formation_err_m: ArrayLike | None = None,
    centroid_err_m: ArrayLike | None = None,
) -> list[PhaseMetrics]:
    """Per-phase figures from time series.

    ``t_s`` ``(T,)``; ``pos_m`` ``(T, [B,] N, D)`` with the horizontal (paper/NED x, y) first and
    optionally a third column used for the distances; ``ref_pos_m`` ``(T, 2)``; ``tilt_rad``
    ``(T, [B,] N)`` (total tilt ``acos(cos roll cos pitch)``), optional. The swarm's formation
    error is the max over vehicles; RMS is over time. ``formation_err_m`` ``(T, [B,] N)`` and
    ``centroid_err_m`` ``(T, [B])``, when given, replace the errors computed from fixed slots and
    weights (a mission whose formation or graph changes records them as it flies).
    """
    t = np.asarray(t_s, dtype=float)
    pos = np.asarray(pos_m, dtype=float)
    form = (
        formation_errors(pos, slots_m, weights)
        if formation_err_m is None
        else np.asarray(formation_err_m, dtype=float)
    ).max(axis=-1)  # (T, [B])
    cm = (
        centroid_errors(pos, ref_pos_m, weights)
        if centroid_err_m is None
        else np.asarray(centroid_err_m, dtype=float)
    )
    dist = min_distances(pos)
    tilt = None if tilt_rad is None else np.asarray(tilt_rad, dtype=float).max(axis=-1)
    out: list[PhaseMetrics] = []
    for label, t0, t1 in phases:
        sel = (
            (t >= t0 - 1e-9) & (t <= t1 + 1e-9)
            if t1 == phases[-1][2]
            else (t >= t0 - 1e-9) & (t < t1 - 1e-9)
        )
        if not sel.any():
            continue
        tt, f, c = t[sel], form[sel], cm[sel]
        bad = f >= formed_m  # (Tp, [B])
        any_bad = bad.any(axis=0)
        last_bad = np.where(any_bad, len(tt) - 1 - np.argmax(bad[::-1], axis=0), -1)
        after = np.minimum(last_bad + 1, len(tt) - 1)
        ttf = np.where(last_bad == len(tt) - 1, np.nan, np.where(any_bad, tt[after] - t0, 0.0))
        out.append(
            PhaseMetrics(
                label=label,
                t_start_s=float(t0),
                t_end_s=float(t1),
                time_to_formation_s=_scalar(ttf),
                rms_formation_m=_scalar(np.sqrt(np.mean(f**2, axis=0))),
                max_formation_m=_scalar(f.max(axis=0)),
                rms_centroid_m=_scalar(np.sqrt(_nan_reduce(np.nanmean, c**2))),
                max_centroid_m=_scalar(_nan_reduce(np.nanmax, c)),
                final_centroid_m=_scalar(c[-1]),
                max_tilt_rad=_scalar(tilt[sel].max(axis=0)) if tilt is not None else math.nan,
                min_distance_m=_scalar(dist[sel].min(axis=0)),
            )
        )
    return out


def _nan_reduce(fn: Any, a: np.ndarray) -> Any:
    """``fn(a, axis=0)`` over the samples that are not NaN: a networked recording has no
    reference (NaN centroid error) in the samples taken between the mission clock's start and the
    first step that sets one, a few tens of milliseconds; all NaN gives NaN, quietly."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return fn(a, axis=0)


def _scalar(a: Any) -> Any:
    a = np.asarray(a, dtype=float)
    return float(a) if a.ndim == 0 else a


def format_table(metrics: Sequence[PhaseMetrics]) -> str:
    """A plain-text table (one row per phase; errors in cm, tilt in degrees)."""
    head = (
        f"{'phase':<20} {'t0 s':>6} {'t1 s':>6} {'formed s':>9} {'form rms':>9} {'form max':>9}"
        f" {'cm rms':>8} {'cm max':>8} {'cm end':>8} {'tilt max':>9} {'d min':>7}"
    )
    units = (
        f"{'':<20} {'':>6} {'':>6} {'(<5 cm)':>9} {'cm':>9} {'cm':>9} {'cm':>8} {'cm':>8}"
        f" {'cm':>8} {'deg':>9} {'m':>7}"
    )
    rows = [head, units]
    for m in metrics:
        ttf = "never" if not np.isfinite(m.time_to_formation_s) else f"{m.time_to_formation_s:.2f}"
        rows.append(
            f"{m.label[:20]:<20} {m.t_start_s:6.1f} {m.t_end_s:6.1f} {ttf:>9}"
            f" {100 * m.rms_formation_m:9.2f} {100 * m.max_formation_m:9.2f}"
            f" {100 * m.rms_centroid_m:8.2f} {100 * m.max_centroid_m:8.2f}"
            f" {100 * m.final_centroid_m:8.2f} {math.degrees(m.max_tilt_rad):9.2f}"
            f" {m.min_distance_m:7.3f}"
        )
    return "\n".join(rows)


# ---------------------------------------------------------------------------------------------
# the closed loop


def inner_loop_numbers(gains: InnerLoopGains) -> InnerLoop:
    """vehiclesim's inner-loop gains as the numbers law A needs (law never imports vehiclesim)."""
    return InnerLoop(
        k_rate=gains.k_rate,
        k_angle=gains.k_angle,
        m_rate=gains.m_rate,
        m_angle=gains.m_angle,
        tilt_max_rad=gains.tilt_max_rad,
    )


class _InnerLoopFast:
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
    vehicle, inner_gains, outer, substeps, dt, il = _setup(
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
    fast = _InnerLoopFast(nb * n, inner_gains)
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


def _setup(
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
        inner_gains=inner_gains,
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


# ---------------------------------------------------------------------------------------------
# outputs


def write_outputs(traj: Trajectory, out_dir: str | Path, stem: str = "trajectory") -> list[Path]:
    """Write ``<stem>.npz`` (every array) and ``<stem>.csv`` (one row per sample)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    npz = out / f"{stem}.npz"
    form = traj.formation_error_m()
    cm = traj.centroid_error_m()
    np.savez_compressed(
        npz,
        t_s=traj.t_s,
        pos_ned_m=traj.pos_ned_m,
        vel_ned_mps=traj.vel_ned_mps,
        euler_rad=traj.euler_rad,
        ref_pos_m=traj.ref_pos_m,
        ref_vel_mps=traj.ref_vel_mps,
        acc_cmd_mps2=traj.acc_cmd_mps2,
        thrust_norm=traj.thrust_norm,
        slots_m=traj.slots_m,
        weights=traj.weights,
        formation_error_m=form,
        centroid_error_m=cm,
    )
    csv_path = out / f"{stem}.csv"
    if traj.pos_ned_m.ndim == 3:
        write_csv(csv_path, traj.t_s, traj.ref_pos_m, traj.pos_ned_m, form, cm)
    return [npz, csv_path] if csv_path.exists() else [npz]


def write_csv(
    path: Path, t_s: FloatArray, ref_m: FloatArray, pos_ned_m: FloatArray,
    formation_error_m: FloatArray, centroid_error_m: FloatArray,
) -> None:  # fmt: skip
    """One row per sample: ``t_s``, the reference (paper x, y), the centroid error, the worst
    formation error (NaN-aware), then per vehicle ``n, e, d`` and its formation error (metres;
    shapes ``(T,)``, ``(T, 2)``, ``(T, N, 3)``, ``(T, N)``, ``(T,)``); 6 significant digits."""
    n = pos_ned_m.shape[1]
    header = ["t_s", "ref_x_m", "ref_y_m", "centroid_err_m", "formation_err_max_m"]
    for i in range(n):
        header += [f"v{i + 1}_n_m", f"v{i + 1}_e_m", f"v{i + 1}_d_m", f"v{i + 1}_form_err_m"]
    with path.open("w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(header)
        for k in range(len(t_s)):
            fk = formation_error_m[k]
            worst = float(np.nanmax(fk)) if np.isfinite(fk).any() else math.nan
            row = [t_s[k], *ref_m[k], centroid_error_m[k], worst]
            for i in range(n):
                row += [*pos_ned_m[k, i], fk[i]]
            wr.writerow([f"{x:.6g}" for x in row])


def require_matplotlib() -> None:
    """OfflineError (one line) when matplotlib, the optional ``plot`` extra, is missing."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise OfflineError(
            "--plot needs matplotlib: pip install 'formup[plot]' (or omit --plot)"
        ) from None


def plot_outputs(traj: Trajectory, out_dir: str | Path, stem: str = "trajectory") -> list[Path]:
    """PNG figures: 3D trajectories (the paper's Fig. 3), formation and centroid errors."""
    require_matplotlib()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pos = traj.pos_ned_m if traj.pos_ned_m.ndim == 3 else traj.pos_ned_m[:, 0]
    paths = []
    fig = plt.figure(figsize=(7, 5))
    ax = fig.add_subplot(projection="3d")
    for i in range(pos.shape[1]):
        ax.plot(pos[:, i, 0], pos[:, i, 1], -pos[:, i, 2], label=f"vehicle {i + 1}")
    ax.plot(
        traj.ref_pos_m[:, 0],
        traj.ref_pos_m[:, 1],
        np.zeros(len(traj.t_s)),
        "k--",
        label="centroid reference",
    )
    ax.set_xlabel("x north (m)")
    ax.set_ylabel("y east (m)")
    ax.set_zlabel("z up (m)")
    ax.legend()
    paths.append(out / f"{stem}_3d.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    for name, data, ylabel in (
        ("formation", traj.formation_error_m(), "formation error (m)"),
        ("centroid", traj.centroid_error_m(), "centroid error (m)"),
    ):
        fig, ax = plt.subplots(figsize=(7, 3.5))
        d = data if data.ndim <= 2 else data[:, 0]
        ax.plot(traj.t_s, d)
        for _, t0, _ in traj.phases[1:]:
            ax.axvline(t0, color="0.7", lw=0.8)
        ax.set_xlabel("t (s)")
        ax.set_ylabel(ylabel)
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
        paths.append(out / f"{stem}_{name}.png")
        fig.tight_layout()
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths


# ---------------------------------------------------------------------------------------------
# mission steps (#5): a step list becomes a timeline of events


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

    def armed(self) -> bool:
        return self.is_armed

    def airborne(self) -> bool:
        return self.is_airborne

    def at_altitude(self) -> bool:
        vz_up = -self.state[:, 5]
        return bool(
            np.all(np.abs(self.up_m() - self.alt_d) < TAKEOFF_TOL_M)
            and np.all(np.abs(vz_up) < TAKEOFF_VZ_TOL_MPS)
        )

    def landed(self) -> bool:
        if np.all(self.up_m() < LANDED_M):
            self.is_airborne = False
            return True
        return False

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
    paper's scenario: they climb while forming). A failed step stops the mission.
    """
    from coordinator.mission import steps as st
    from coordinator.mission.interpreter import Interpreter, Timeouts

    rate_hz = float(swarm.rate_hz)
    vehicle, inner_gains, outer, substeps, dt, il = _setup(
        vehicle, inner_gains, outer, physics_hz, rate_hz
    )
    g = vehicle.g_mps2

    p0 = np.asarray(
        swarm.initial_pos_ned_m() if initial_pos_ned_m is None else initial_pos_ned_m, float
    )
    n = p0.shape[0]
    state = dynamics.initial_state(p0)
    stepper = dynamics.stepper(n)
    fast = _InnerLoopFast(n, inner_gains)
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
