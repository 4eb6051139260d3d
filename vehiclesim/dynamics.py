"""The paper's quadrotor model (1)-(2) in SI units, vectorised over N vehicles, fixed-step RK4.

State ``(N, 15)``, one row per vehicle::

    [POS]  pos_ned_m          (n, e, d)
    [VEL]  vel_ned_mps
    [ATT]  euler_rad          (roll, pitch, yaw): ZYX Euler angles of the FRD body in NED
    [RATE] euler_rate_radps   (roll', pitch', yaw')
    [LAG]  ang_acc_radps2     actuator state: the realised Euler-angle acceleration

Dynamics, with the inputs (specific thrust ``F`` in m/s^2, angular-acceleration command ``u`` in
rad/s^2, i.e. the paper's normalised torques) held over a step::

    pos' = vel
    vel' = a(att, F) - drag (vel - wind) + w           (w: acceleration noise, zero-order hold)
    att' = rate
    rate' = ang_acc          (= u when attitude_lag_s == 0: eq. (2))
    ang_acc' = (u - ang_acc) / T                       (T = attitude_lag_s > 0)

``a(att, F)`` is eq. (1) (``model="paper"``) or the rigid-body ``R [0, 0, -F] + [0, 0, g]``
(``model="zyx"``), see :class:`vehiclesim.params.VehicleParams`. ``F`` is clipped to
``[0, thrust_max_mps2]``. With ``T == 0`` the LAG columns hold the command after each step.

Ground contact (``params.ground``), applied after the RK4 step: a vehicle that ends the step at
``down >= 0`` is put back on ``down = 0`` with its horizontal and downward velocity zeroed; if its
net vertical acceleration there is not upward (thrust vertical component <= weight), it rests:
level (roll = pitch = 0), all rates and velocity zero. It lifts off when the net vertical
acceleration is upward.

Integration (:class:`Stepper`): with the inputs held, the angular chain is linear and is advanced
in closed form; the translational part is classical RK4 whose stages read that exact attitude.

Everything is deterministic: randomness only comes from the ``rng`` passed to :func:`step`.
"""

from __future__ import annotations

import threading

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coordinator.law.frames import rotation_ned_from_frd
from vehiclesim.params import VehicleParams

FloatArray = NDArray[np.float64]

STATE_DIM = 15
POS, VEL, ATT, RATE, LAG = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)
DOWN = 2
ROLL, PITCH, YAW = 6, 7, 8


def initial_state(pos_ned_m: ArrayLike, yaw_rad: ArrayLike = 0.0) -> FloatArray:
    """Vehicles at rest, level, at ``pos_ned_m`` (``(3,)`` or ``(N, 3)``) heading ``yaw_rad``."""
    pos = np.atleast_2d(np.asarray(pos_ned_m, dtype=float))
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"pos_ned_m must have shape (3,) or (N, 3), got {np.shape(pos_ned_m)}")
    state = np.zeros((pos.shape[0], STATE_DIM))
    state[:, POS] = pos
    state[:, YAW] = np.broadcast_to(np.asarray(yaw_rad, dtype=float), (pos.shape[0],))
    return state


def accel_ned(state: ArrayLike, thrust_mps2: ArrayLike, params: VehicleParams) -> FloatArray:
    """Translational acceleration (N, 3) in NED, m/s^2: thrust and gravity, drag, wind; no noise.

    This is the reference form (written with :func:`rotation_ned_from_frd` for ``"zyx"``); the
    integrator uses an equivalent fused expression, tested equal to it. No ground reaction.
    """
    s = np.atleast_2d(np.asarray(state, dtype=float))
    n = s.shape[0]
    f = np.clip(np.broadcast_to(np.asarray(thrust_mps2, dtype=float), (n,)), 0.0,
                params.thrust_max_mps2)  # fmt: skip
    roll, pitch, yaw = s[:, ROLL], s[:, PITCH], s[:, YAW]
    if params.model == "zyx":
        body_thrust = np.zeros((n, 3))
        body_thrust[:, 2] = -f
        acc: FloatArray = np.einsum(
            "nij,nj->ni", rotation_ned_from_frd(roll, pitch, yaw), body_thrust
        )
    elif params.model == "paper":
        a_fwd = -f * np.sin(pitch)
        a_right = f * np.cos(pitch) * np.sin(roll)
        cy, sy = np.cos(yaw), np.sin(yaw)
        acc = np.stack(
            [
                cy * a_fwd - sy * a_right,
                sy * a_fwd + cy * a_right,
                -f * np.cos(pitch) * np.cos(roll),
            ],
            axis=-1,
        )
    else:
        raise ValueError(f"unknown model {params.model!r}")
    acc[:, 2] += params.g_mps2
    if params.drag_per_s:
        acc -= params.drag_per_s * (s[:, VEL] - np.asarray(params.wind_ned_mps))
    return acc


class Stepper:
    """One fixed step for N vehicles, with preallocated work arrays (one per thread and N).

    Scheme. With the command held over the step, the angular chain (att, rate, ang_acc) is linear
    and is integrated in closed form (exact, also for the lag at any ``dt_s / T``); the
    translational part ``(pos, vel)' = (vel, a(att(t), F) - drag (vel - wind) + w)`` is
    integrated by classical RK4 whose stages read the exact attitude at ``t``, ``t + h/2`` and
    ``t + h``. (Stages 2 and 3 share the time ``t + h/2``, so each step evaluates the
    trigonometry three times, not four; the three attitudes do not depend on the accelerations,
    so they are computed first and the three accelerations evaluated in one pass.) Without lag
    this equals plain RK4 on the whole state up to O(h^5) per step; free fall, hover and drag
    with constant tilt are reproduced to rounding.

    Internally the state is transposed to blocks ``(5, 3, N)`` (pos, vel, att, rate, lag) so every
    elementwise operation runs on contiguous rows.
    """

    def __init__(self, n: int) -> None:
        self.n = n
        self._s = np.empty((5, 3, n))
        self._new = np.empty((5, 3, n))
        self._att = np.empty((3, 3, n))  # attitude at t, t + h/2, t + h
        self._a = np.empty((3, 3, n))  # acceleration there
        self._scratch3 = tuple(np.empty(shape) for shape in ((3, 3, n), (3, 3, n), (3, n), (3, n)))
        self._att1 = np.empty((3, n))  # accel_ned's single stage
        self._a1 = np.empty((3, n))
        self._d = np.empty((3, n))  # ang_acc - cmd (lag)
        self._w = np.empty((3, n))
        self._v = [np.empty((3, n)) for _ in range(3)]  # RK4 stage velocities v2, v3, v4
        self._sin = np.empty((3, n))
        self._cos = np.empty((3, n))
        self._t0 = np.empty(n)
        self._t1 = np.empty(n)
        self._neg_f = np.empty(n)
        self._cmd = np.empty((3, n))
        self._const = np.empty((3, n))  # g e3 + drag wind + noise, constant over the step
        self._const_base: dict[VehicleParams, FloatArray] = {}

    def _load_inputs(
        self,
        thrust_mps2: ArrayLike,
        ang_acc_cmd_radps2: ArrayLike,
        params: VehicleParams,
        noise_ned_mps2: FloatArray | None,
    ) -> None:
        n = self.n
        f = thrust_mps2
        if not (isinstance(f, np.ndarray) and f.shape == (n,)):
            f = np.broadcast_to(np.asarray(f, dtype=float), (n,))
        neg_f = self._neg_f
        np.maximum(f, 0.0, out=neg_f)
        np.minimum(neg_f, params.thrust_max_mps2, out=neg_f)
        np.negative(neg_f, out=neg_f)
        u = ang_acc_cmd_radps2
        if not (isinstance(u, np.ndarray) and u.shape == (n, 3)):
            u = np.broadcast_to(np.asarray(u, dtype=float), (n, 3))
        np.copyto(self._cmd, u.T)
        base = self._const_base.get(params)
        if base is None:
            wind = np.asarray(params.wind_ned_mps, dtype=float)
            base = (params.drag_per_s * wind + np.array([0.0, 0.0, params.g_mps2]))[:, None]
            if len(self._const_base) > 8:
                self._const_base.clear()
            self._const_base[params] = base
        np.copyto(self._const, base)
        if noise_ned_mps2 is not None:
            self._const += noise_ned_mps2.T

    def _accel(
        self,
        att: FloatArray,
        out: FloatArray,
        model: str,
        scratch: tuple[FloatArray, ...] | None = None,
    ) -> None:
        """``out = -F b3(att) + const`` (..., 3, N): thrust along body -z (or eq. 1) plus gravity.

        ``att`` is (3, N) or (stages, 3, N) (all stages in one pass, each element computed by
        the same operations, so the results do not depend on the batching); ``scratch`` holds
        sin, cos and two temporaries shaped like ``att``, ``att[..., 0, :]``. Drag on the
        velocity is applied by the caller.
        """
        sn, cs, t0, t1 = scratch or (self._sin, self._cos, self._t0, self._t1)
        np.sin(att, out=sn)
        np.cos(att, out=cs)
        sr, sp, sy = sn[..., 0, :], sn[..., 1, :], sn[..., 2, :]
        cr, cp, cy = cs[..., 0, :], cs[..., 1, :], cs[..., 2, :]
        an, ae, ad = out[..., 0, :], out[..., 1, :], out[..., 2, :]
        if model == "zyx":
            # R[:, 2] = (cy sp cr + sy sr, sy sp cr - cy sr, cp cr)
            np.multiply(sp, cr, out=t0)
            np.multiply(cy, t0, out=an)
            np.multiply(sy, sr, out=t1)
            an += t1
            np.multiply(sy, t0, out=ae)
            np.multiply(cy, sr, out=t1)
            ae -= t1
        else:
            # eq. (1) rotated by yaw: (cy sp + sy cp sr, sy sp - cy cp sr, cp cr)
            np.multiply(cp, sr, out=t0)
            np.multiply(cy, sp, out=an)
            np.multiply(sy, t0, out=t1)
            an += t1
            np.multiply(sy, sp, out=ae)
            np.multiply(cy, t0, out=t1)
            ae -= t1
        np.multiply(cp, cr, out=ad)
        out *= self._neg_f
        out += self._const

    def accel_ned(
        self, state: ArrayLike, thrust_mps2: ArrayLike, params: VehicleParams
    ) -> FloatArray:
        """The integrator's own acceleration (N, 3) (same maths as :func:`accel_ned`)."""
        s = np.asarray(state, dtype=float)
        self._load_inputs(thrust_mps2, np.zeros(3), params, None)
        att = self._att1
        np.copyto(att, s[:, ATT].T)
        a = self._a1
        self._accel(att, a, params.model)
        if params.drag_per_s:
            a -= params.drag_per_s * s[:, VEL].T
        return a.T.copy()

    def _chain(self, s: FloatArray, tau: float, lag: float, att_out: FloatArray) -> None:
        """Exact attitude after ``tau`` s: ``a0 + tau r0 + tau^2/2 u + beta(tau) (l0 - u)``."""
        w = self._w
        np.multiply(s[3], tau, out=att_out)
        att_out += s[2]
        np.multiply(self._cmd, 0.5 * tau * tau, out=w)
        att_out += w
        if lag > 0:
            beta = lag * (tau - lag * -np.expm1(-tau / lag))
            np.multiply(self._d, beta, out=w)
            att_out += w

    def step(
        self,
        state: ArrayLike,
        thrust_mps2: ArrayLike,
        ang_acc_cmd_radps2: ArrayLike,
        dt_s: float,
        params: VehicleParams,
        rng: np.random.Generator | None = None,
        out: FloatArray | None = None,
    ) -> FloatArray:
        """One step of ``dt_s`` with the inputs held, then the ground contact (see the class doc).

        Returns ``out`` (a new ``(N, 15)`` array unless given; ``out`` may be ``state``).
        """
        n = self.n
        state_arr = np.asarray(state, dtype=float)
        if state_arr.shape != (n, STATE_DIM):
            raise ValueError(f"state must have shape ({n}, {STATE_DIM}), got {state_arr.shape}")
        if not dt_s > 0:
            raise ValueError(f"dt_s must be positive, got {dt_s!r}")
        noise = None
        if params.accel_noise_std_mps2 > 0:
            if rng is None:
                raise ValueError("accel_noise_std_mps2 > 0 needs an rng (numpy.random.Generator)")
            noise = rng.standard_normal((n, 3)) * params.accel_noise_std_mps2
        self._load_inputs(thrust_mps2, ang_acc_cmd_radps2, params, noise)
        h = dt_s
        lag = params.attitude_lag_s
        s, new, w = self._s, self._new, self._w
        np.copyto(s, state_arr.reshape(n, 5, 3).transpose(1, 2, 0))
        if lag > 0:
            np.subtract(s[4], self._cmd, out=self._d)

        # attitude at t, t + h/2, t + h (exact; independent of the accelerations), then the
        # three accelerations in one pass over (3 stages, 3, N)
        att3 = self._att
        np.copyto(att3[0], s[2])
        self._chain(s, 0.5 * h, lag, att3[1])
        self._chain(s, h, lag, att3[2])
        att1 = att3[2]
        a3 = self._a
        self._accel(att3, a3, params.model, self._scratch3)
        a0, a_m, a1 = a3

        p0, v0 = s[0], s[1]
        p1, v1 = new[0], new[1]
        drag = params.drag_per_s
        if drag:
            # RK4 on pos' = vel, vel' = a(t) - drag vel (the drag wind term is in a)
            v2, v3, v4 = self._v
            np.multiply(v0, drag, out=w)
            a0 -= w  # k1v
            np.multiply(a0, 0.5 * h, out=v2)
            v2 += v0
            np.multiply(v2, drag, out=w)
            np.subtract(a_m, w, out=v1)  # k2v (v1 used as scratch)
            np.multiply(v1, 0.5 * h, out=v3)
            v3 += v0
            np.multiply(v3, drag, out=w)
            a_m -= w  # k3v
            np.multiply(a_m, h, out=v4)
            v4 += v0
            np.multiply(v4, drag, out=w)
            a1 -= w  # k4v
            # vel: v0 + h/6 (k1 + 2 k2 + 2 k3 + k4)
            v1 += a_m
            v1 *= 2.0
            v1 += a0
            v1 += a1
            v1 *= h / 6.0
            v1 += v0
            # pos: p0 + h/6 (v0 + 2 v2 + 2 v3 + v4)
            np.add(v2, v3, out=p1)
            p1 *= 2.0
            p1 += v0
            p1 += v4
            p1 *= h / 6.0
            p1 += p0
        else:
            # v1 = v0 + h/6 (a0 + 4 a_m + a1); p1 = p0 + h v0 + h^2/6 (a0 + 2 a_m)
            np.multiply(a_m, 2.0, out=w)
            w += a0
            np.multiply(w, h * h / 6.0, out=p1)
            np.multiply(v0, h, out=v1)
            p1 += v1
            p1 += p0
            np.multiply(a_m, 2.0, out=v1)
            v1 += w
            v1 += a1
            v1 *= h / 6.0
            v1 += v0

        # angular chain, closed form
        np.copyto(new[2], att1)
        r1, l1 = new[3], new[4]
        np.multiply(self._cmd, h, out=r1)
        r1 += s[3]
        if lag > 0:
            e = np.exp(-h / lag)
            np.multiply(self._d, lag * -np.expm1(-h / lag), out=w)
            r1 += w
            np.multiply(self._d, e, out=l1)
            l1 += self._cmd
        else:
            np.copyto(l1, self._cmd)

        if out is None:
            out = np.empty((n, STATE_DIM))
        np.copyto(out.reshape(n, 5, 3), new.transpose(2, 0, 1))
        if params.ground:
            _ground_contact(out, -self._neg_f, self._const[2], params)
        return out


def _ground_contact(
    state: FloatArray, thrust: FloatArray, const_down: FloatArray, params: VehicleParams
) -> None:
    """In place: clamp vehicles at ``down >= 0`` onto the ground; rest those not lifting off."""
    hit = state[:, DOWN] >= 0.0
    if not hit.any():
        return
    idx = np.flatnonzero(hit)
    rows = state[idx]
    rows[:, DOWN] = 0.0
    rows[:, 3:5] = 0.0
    np.minimum(rows[:, 5], 0.0, out=rows[:, 5])
    # Net downward acceleration at the contact point, at rest (drag on zero velocity).
    a_down = const_down[idx] - thrust[idx] * np.cos(rows[:, ROLL]) * np.cos(rows[:, PITCH])
    rest = a_down >= 0.0
    if rest.any():
        r = rows[rest]
        r[:, VEL] = 0.0
        r[:, ROLL] = 0.0
        r[:, PITCH] = 0.0
        r[:, RATE] = 0.0
        rows[rest] = r
    state[idx] = rows


_local = threading.local()


def stepper(n: int) -> Stepper:
    """The calling thread's cached :class:`Stepper` for ``n`` vehicles."""
    cache: dict[int, Stepper] | None = getattr(_local, "steppers", None)
    if cache is None:
        cache = _local.steppers = {}
    st = cache.get(n)
    if st is None:
        if len(cache) > 16:
            cache.clear()
        st = cache[n] = Stepper(n)
    return st


def derivative(
    state: ArrayLike,
    thrust_mps2: ArrayLike,
    ang_acc_cmd_radps2: ArrayLike,
    params: VehicleParams,
) -> FloatArray:
    """``d state / dt`` (N, 15) in free flight with the inputs given (no noise, no ground)."""
    s = np.atleast_2d(np.asarray(state, dtype=float))
    n = s.shape[0]
    u = np.broadcast_to(np.asarray(ang_acc_cmd_radps2, dtype=float), (n, 3))
    ds = np.zeros_like(s)
    ds[:, POS] = s[:, VEL]
    ds[:, VEL] = accel_ned(s, thrust_mps2, params)
    ds[:, ATT] = s[:, RATE]
    if params.attitude_lag_s > 0:
        ds[:, RATE] = s[:, LAG]
        ds[:, LAG] = (u - s[:, LAG]) / params.attitude_lag_s
    else:
        ds[:, RATE] = u
    return ds


def step(
    state: ArrayLike,
    thrust_mps2: ArrayLike,
    ang_acc_cmd_radps2: ArrayLike,
    dt_s: float,
    params: VehicleParams,
    rng: np.random.Generator | None = None,
) -> FloatArray:
    """Advance every vehicle by one RK4 step of ``dt_s`` (inputs held), then ground contact.

    ``state`` (N, 15); ``thrust_mps2`` (N,) or scalar, specific thrust, clipped to
    ``[0, params.thrust_max_mps2]``; ``ang_acc_cmd_radps2`` (N, 3) or (3,), the Euler-angle
    acceleration command (roll, pitch, yaw). ``rng`` is needed only when
    ``params.accel_noise_std_mps2 > 0`` (one ``(N, 3)`` normal draw per step). Returns a new array.
    """
    s = np.asarray(state, dtype=float)
    if s.ndim != 2:
        raise ValueError(f"state must have shape (N, {STATE_DIM}), got {s.shape}")
    return stepper(s.shape[0]).step(s, thrust_mps2, ang_acc_cmd_radps2, dt_s, params, rng)
