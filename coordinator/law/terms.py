r"""The laws' terms per paper axis, on Python floats or arrays: the one implementation of law A,
law B and the leader's centroid inputs (derivations: :mod:`coordinator.law.law_a`,
:mod:`coordinator.law.law_b`).

Every function takes an :class:`~coordinator.law.ops.Ops` first, then its values: Python floats
for one agent, or arrays of any common shape for many (``(k,)`` agents of the runtime's kernel,
``(..., N, 2)`` arrays of the whole-swarm laws). Where the two paper axes (``x`` north, ``y``
east) are independent the function is elementwise (called per axis on floats, once on both axes
of an array); :func:`clip_norm` and :func:`law_b` couple them and take one value per axis. Gains
are the dataclasses of :mod:`coordinator.law.gains` (validated there: the levels are positive).

Notation: ``d = x - s`` (position minus formation slot), ``n`` the number of neighbours whose
published state is used, ``sum_j`` over them.

* the leader's centroid: ``x_cm = sum_i w_i x_i`` (law A) or ``xi_cm = sum_i w_i xi_i`` (law
  B) over its own value and every other vehicle's published one (:func:`centroid`);
* consensus: ``e = sum_j (d_i - d_j) = n d_i - sum_j d_j`` (law A, on ``d``) and
  ``sum_j (xi_i - xi_j) = n xi_i - sum_j xi_j`` (law B, on ``xi``): :func:`consensus`;
* law A: ``p = sat(k_vel v, m_vel) + sat(k_pos e, m_pos)`` (:func:`law_a_p`),
  ``q = sat(p / k3, tilt_max)`` (:func:`law_a_q`), ``acc = -g tan(q)``; the leader's ``e`` is
  its row minus ``u_1 = k_cm sat(x_cm^d - x_cm, m_cm) / w_l`` (:func:`leader_pull_a`);
* law B: ``xi = v + kappa d``; ``acc = clip_norm(-gamma sum_j (xi_i - xi_j) + u~ - kappa v,
  g tan(tilt_max))`` and the published ``xi' = acc + kappa v`` (:func:`law_b`), with
  ``u~`` the parent's published ``xi'`` or, for the leader,
  ``u~_l = -k_cm sat(xi_cm - xi_cm^d, m_cm) + xi_cm^d'``, ``xi_cm^d = v^d + kappa x^d``,
  ``xi_cm^d' = a^d + kappa v^d`` (:func:`leader_input_b`; its feedback half alone:
  :func:`leader_feedback_b`);
* the integral action (off at ``k_int = 0``), one state per vehicle and axis, stepped by
  :func:`integrate` (explicit Euler over the cycle's ``dt``, gated, clipped): law A's tilt
  ``z`` (rad) added to ``p / k3`` (:func:`law_a_int`), law B's acceleration ``w`` (m/s^2) added
  to the command before the norm clip (:func:`law_b_int`);
* the disturbance observer (off at ``k_obs = 0``), three states per vehicle and axis
  (:func:`observe`): the acceleration ``d^`` the vehicle's measured attitude does not explain,
  subtracted from the law's command for the attitude target (below).

**Why the integral removes the trim offset.** A real vehicle holds still only at its trim tilt
``theta_i`` (PX4 SITL: 0.1-2.5 deg, a different one at every boot): its acceleration is
``-g tan(q - theta_i)``. Without the integral, law A holds ``q = theta_i`` only with
``k_pos e_i = k3 theta_i`` (a formation/centroid offset ``k3 theta / (k_pos mu)`` per mode ``mu``
of the coupling matrix) and law B only with ``u = g theta`` (offset ``g theta / (kappa mu)``). An
integrator of the vehicle's own feedback has a steady state only where that feedback is 0: law A
``e_i = 0`` for every vehicle (the leader's ``e`` includes its centroid pull), so ``M (x - s) = 0``
and the formation and centroid are exact, with ``z_i = theta_i``; law B ``f_i = 0`` (``f_i`` its
``-gamma sum_j (xi_i - xi_j)``, the leader's plus ``-k_cm sat(xi_cm - xi_cm^d, m_cm)``), so
``(gamma L + k_cm e_l w^T) (xi - xi^d) = 0``, i.e. ``xi = xi^d``: formation and centroid exact, and
``w_i = g tan(theta_i) - xi'_parent``: the vehicle's trim acceleration minus what its parent's
published ``xi'`` (which includes the parent's ``w``) already feeds forward.

**The disturbance observer removes it without touching the loop** (``k_obs > 0``;
:func:`observe`). Per vehicle and paper axis, ``x'' = a_m + d``: ``a_m`` the acceleration the
vehicle's *measured* attitude gives (:func:`coordinator.law.outer.accel_xy`), ``d`` what it
leaves out (a trim; PX4 SIH's attitude-estimate tilt error, which the autopilot levels, so the
truth tilts by minus it and accelerates by ``g`` times it; drag). An extended state observer on
the measured position, with its three poles at ``-k`` (``k = k_obs``),

    x^' = v^ + 3k (x - x^),   v^' = a_m + d^ + 3k^2 (x - x^),   d^' = k^3 (x - x^),

has the error ``(x - x^, v - v^, d - d^)`` driven by ``d'`` alone, with the characteristic
polynomial ``(s + k)^3``: ``d^ = Q d``, ``Q = k^3 / (s + k)^3`` (a constant ``d`` exactly: 95 %
of a step in about ``6.3 / k`` s, 3.1 s at k = 2). The attitude target flies ``acc - d^``
(``acc`` the law's command). With the inner loop ``G`` (attitude target -> measured attitude),
``a_m = G (acc - d^)``, so the residual the observer sees, ``x'' - a_m = d``, does not depend
on the command: ``d^ = Q d`` and

    x'' = G acc + (1 - G Q) d.

The law's loop from ``acc`` to ``x''`` is ``G``, exactly as without the observer (margins.py's
conditions are unchanged; the inner loop's lag is outside the observer's loop because it
measures the attitude the vehicle really flies), and a constant ``d`` costs nothing in the steady
state (``G(0) = Q(0) = 1``): no trim offset, and no integrator's zero in the formation's loop,
which is what made law A's integral action feed its slow modes on PX4 (docs/sitl-figures.md).
Assumed: the measured attitude and position are within a cycle of each other, the thrust holds
altitude (:func:`coordinator.law.outer.thrust_of` divides by the measured tilt), ``d`` is
slower than ``k``, and nothing clips ``acc - d^``: where the tilt bound clips it (law A's
saturated levels ``(m_pos + m_vel) / k3`` may use the whole bound, e.g. in a long form step)
the cancellation is lost for that while; the estimate itself does not wind up, it measures the
flown attitude. Near ``k`` the observer amplifies a disturbance a little (``|1 - G Q|`` up to
1.39, at 1.5 rad/s, on PX4's fitted loop with k = 2). Discretised at the cycle's ``dt``: predict
``x^ += dt v^``, residual ``r = x - x^``, then ``x^ += dt 3k r``, ``v^ += dt (a_m + d^ + 3k^2
r)``, ``d^ += dt k^3 r`` clipped to ``g tan(obs_max_rad)``; ``dt = 0`` (the first cycle, or
after a gap) re-seeds ``x^ = x``, ``v^ = v`` and keeps ``d^``.

**Anti-windup.** The integrator runs only while the loop is linear: law A while
``|k_pos e| < m_pos`` (the proportional saturation is not saturated) and ``|p / k3 + z| <
tilt_max``; law B while the command is inside its norm clip ``g tan(tilt_max)`` and (leader)
``|xi_cm - xi_cm^d| < m_cm``. So a takeoff, a large reshape or a long cruise (saturated) never
winds it; it is clipped per axis to ``int_max_rad`` (law B: ``g tan(int_max_rad)``), a small tilt,
so even a wrong estimate moves a vehicle by at most that much tilt.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING, Any

from coordinator.law.ops import Ops

if TYPE_CHECKING:
    from coordinator.law.gains import InnerLoop, LawAGains, LawBGains

__all__ = [
    "centroid",
    "clip_norm",
    "consensus",
    "integrate",
    "law_a_acc",
    "law_a_int",
    "law_a_p",
    "law_a_q",
    "law_b",
    "law_b_clip",
    "law_b_command",
    "law_b_int",
    "law_b_terms",
    "leader_feedback_b",
    "leader_input_b",
    "leader_pull_a",
    "observe",
    "xi",
]


def xi(v: Any, x: Any, s: Any, kappa: float) -> Any:
    """``xi = v + kappa (x - s)`` (m/s), elementwise."""
    return v + kappa * (x - s)


def consensus(n: Any, own: Any, nb_sum: Any) -> Any:
    """``sum_j (own - q_j) = n own - sum_j q_j`` (one axis; ``nb_sum`` is ``sum_j q_j``)."""
    return n * own - nb_sum


def centroid(
    w_own: float,
    own: tuple[float, float],
    weights: Sequence[float],
    vectors: Iterable[Sequence[float]],
) -> tuple[float, float]:
    """The leader's weighted centroid ``sum_i w_i q_i`` on Python floats: its own ``q`` (weight
    ``w_own``) first, then every other vehicle's published vector in order."""
    cx, cy = w_own * own[0], w_own * own[1]
    for w, v in zip(weights, vectors, strict=True):
        cx += w * v[0]
        cy += w * v[1]
    return cx, cy


def law_a_p(o: Ops, e: Any, v: Any, a: LawAGains) -> Any:
    """The outer half ``p = sat(k_vel v, m_vel) + sat(k_pos e, m_pos)`` (rad/s^2), elementwise
    (one axis, or both axes stacked in an array)."""
    return o.sat(a.k_vel * v, a.m_vel) + o.sat(a.k_pos * e, a.m_pos)


def law_a_q(o: Ops, p: Any, inner: InnerLoop, z: Any = 0.0) -> Any:
    """``q = sat(p / k3 + z, tilt_max)`` (rad), elementwise: the world-frame tilt magnitude, with
    the integral action's tilt ``z`` (0 without it)."""
    return o.sat(p / inner.k_angle + z, inner.tilt_max_rad)


def integrate(o: Ops, state: Any, rate: Any, gate: Any, dt_s: Any, limit: float) -> Any:
    """One explicit Euler step of a gated, clipped integrator, elementwise:
    ``sat(state + dt gate rate, limit)`` (``gate`` 1 integrates, 0 holds)."""
    return o.sat(state + dt_s * gate * rate, limit)


def law_a_int(o: Ops, z: Any, e: Any, p: Any, a: LawAGains, inner: InnerLoop, dt_s: Any) -> Any:
    """Law A's integral tilt after a cycle of ``dt_s`` (rad), elementwise:
    ``z' = k_int k_pos e / k3`` while ``|k_pos e| < m_pos`` and ``|p / k3 + z| < tilt_max``,
    ``|z| <= int_max_rad`` (module doc). ``e`` is the vehicle's consensus error (the leader's
    minus its pull ``u_1``), ``p`` its :func:`law_a_p`. Linearised, the position term becomes
    ``k_pos (1 + k_int / s) e``; at rest ``z`` is the vehicle's trim tilt."""
    k3 = inner.k_angle
    gate = o.inside(a.k_pos * e, a.m_pos) * o.inside(p / k3 + z, inner.tilt_max_rad)
    return integrate(o, z, (a.k_int * a.k_pos / k3) * e, gate, dt_s, a.int_max_rad)


def law_b_int(
    o: Ops, wx: Any, wy: Any, fx: Any, fy: Any, gate: Any, b: LawBGains, dt_s: Any, g_mps2: float
) -> tuple[Any, Any]:
    """Law B's integral acceleration after a cycle of ``dt_s`` (m/s^2): ``w' = k_int f`` per axis
    while ``gate`` (1: inside every saturation, module doc), ``|w| <= g tan(int_max_rad)``.
    ``f`` is the vehicle's own feedback (:func:`law_b_terms`' ``-gamma n``, the leader's plus
    :func:`leader_feedback_b`). Linearised, ``xi' = -(1 + k_int / s) A (xi - xi^d)``."""
    lim = g_mps2 * o.tan(b.int_max_rad)
    k = b.k_int
    return integrate(o, wx, k * fx, gate, dt_s, lim), integrate(o, wy, k * fy, gate, dt_s, lim)


def observe(
    o: Ops,
    xh: Any,
    vh: Any,
    dh: Any,
    x: Any,
    v: Any,
    a_m: Any,
    dt_s: Any,
    k_obs: float,
    d_max_mps2: float,
) -> tuple[Any, Any, Any]:
    """One cycle of the disturbance observer on one axis (module doc), elementwise: the estimates
    ``(x^, v^, d^)`` (m, m/s, m/s^2) after a cycle of ``dt_s`` from the measured position ``x``
    (m) and the measured attitude's acceleration ``a_m`` (m/s^2); ``dt_s = 0`` re-seeds
    ``x^ = x``, ``v^ = v`` (``v`` the law's velocity, m/s) and keeps ``d^``."""
    seed = o.inside(dt_s, 1e-12)
    xh = seed * x + (1.0 - seed) * (xh + dt_s * vh)
    vh = seed * v + (1.0 - seed) * vh
    r = x - xh
    k = k_obs
    xh = xh + dt_s * 3.0 * k * r
    vh = vh + dt_s * (a_m + dh + 3.0 * k * k * r)
    dh = o.sat(dh + dt_s * k * k * k * r, d_max_mps2)
    return xh, vh, dh


def law_a_acc(o: Ops, q: Any, g_mps2: float) -> Any:
    """``acc = -g tan(q)`` (m/s^2), elementwise."""
    return -g_mps2 * o.tan(q)


def leader_pull_a(o: Ops, ref: Any, centroid: Any, a: LawAGains, w_leader: Any) -> Any:
    """Eq. (26) generalised: ``u_1 = k_cm sat(x_cm^d - x_cm, m_cm) / w_l`` (m), elementwise."""
    return a.k_cm * o.sat(ref - centroid, a.m_cm) / w_leader


def leader_feedback_b(o: Ops, xi_cm: Any, ref_pos_m: Any, ref_vel_mps: Any, b: LawBGains) -> Any:
    """The feedback half of :func:`leader_input_b`, ``-k_cm sat(xi_cm - xi_cm^d, m_cm)``
    (m/s^2), elementwise, ``xi_cm^d = v^d + kappa x^d``."""
    return -b.k_cm * o.sat(xi_cm - (ref_vel_mps + b.kappa * ref_pos_m), b.m_cm)


def leader_input_b(
    o: Ops, xi_cm: Any, ref_pos_m: Any, ref_vel_mps: Any, ref_acc_mps2: Any, b: LawBGains
) -> Any:
    """``u~_l = -k_cm sat(xi_cm - xi_cm^d, m_cm) + xi_cm^d'`` (m/s^2), elementwise, with
    ``xi_cm^d = v^d + kappa x^d`` and ``xi_cm^d' = a^d + kappa v^d``."""
    return leader_feedback_b(o, xi_cm, ref_pos_m, ref_vel_mps, b) + (
        ref_acc_mps2 + b.kappa * ref_vel_mps
    )


def clip_norm(o: Ops, x: Any, y: Any, limit: float) -> tuple[Any, Any]:
    """Scale ``(x, y)`` so that its norm is at most ``limit`` (direction kept)."""
    scale = o.lo(1.0, limit / o.hi(o.sqrt(x * x + y * y), 1e-300))
    return x * scale, y * scale


def law_b_terms(n: Any, v: Any, b: LawBGains) -> tuple[Any, Any]:
    """Law B's consensus and damping terms ``(-gamma n, kappa v)``, elementwise, with
    ``n = sum_j (xi_i - xi_j)``."""
    return -b.gamma * n, b.kappa * v


def law_b(
    o: Ops, cx: Any, cy: Any, utx: Any, uty: Any, kvx: Any, kvy: Any, acc_max_mps2: float
) -> tuple[Any, Any, Any, Any]:
    """``(acc_x, acc_y, xi'_x, xi'_y)`` from the terms of :func:`law_b_terms` (``c = -gamma n``,
    ``kv = kappa v``) and ``u~``: ``acc = clip_norm(c + u~ - kv, acc_max)`` and the realisable
    ``xi' = acc + kv`` (equal to ``ubar = -gamma n + u~`` unless clipped) that the agent
    publishes."""
    return law_b_clip(o, *law_b_command(cx, cy, utx, uty, kvx, kvy), kvx, kvy, acc_max_mps2)


def law_b_command(cx: Any, cy: Any, utx: Any, uty: Any, kvx: Any, kvy: Any) -> tuple[Any, Any]:
    """Law B's command before its norm clip, ``c + u~ - kv`` per axis (m/s^2)."""
    return cx + utx - kvx, cy + uty - kvy


def law_b_clip(
    o: Ops, prex: Any, prey: Any, kvx: Any, kvy: Any, acc_max_mps2: float
) -> tuple[Any, Any, Any, Any]:
    """:func:`law_b` from its :func:`law_b_command` ``pre``: ``acc = clip_norm(pre, acc_max)``,
    ``xi' = acc + kv``."""
    ax, ay = clip_norm(o, prex, prey, acc_max_mps2)
    return ax, ay, ax + kvx, ay + kvy
