r"""The laws' terms per paper axis, on Python floats or arrays: the one implementation of law A,
law B and the leader's centroid inputs (derivations: :mod:`coordinator.law.laws`).

Every function takes an :class:`~coordinator.law.ops.Ops` first and one value per paper axis
(``x`` north, ``y`` east): floats for one agent, arrays of any common shape for many (``(k,)``
agents of the runtime's kernel, or ``(..., N)`` slices of the whole-swarm laws). Gains are the
dataclasses of :mod:`coordinator.law.laws` (validated there: the saturation levels are positive).

Notation: ``d = x - s`` (position minus formation slot), ``n`` the number of neighbours whose
published state is used, ``sum_j`` over them.

* consensus: ``e = sum_j (d_i - d_j) = n d_i - sum_j d_j`` (law A, on ``d``) and
  ``sum_j (xi_i - xi_j) = n xi_i - sum_j xi_j`` (law B, on ``xi``): :func:`consensus`;
* law A: ``p = sat(k_vel v, m_vel) + sat(k_pos e, m_pos)`` (:func:`law_a_p`),
  ``q = sat(p / k3, tilt_max)`` (:func:`law_a_q`), ``acc = -g tan(q)``; the leader's ``e`` is
  its row minus ``u_1 = k_cm sat(x_cm^d - x_cm, m_cm) / w_l`` (:func:`leader_pull_a`);
* law B: ``xi = v + kappa d``; ``acc = clip_norm(-gamma sum_j (xi_i - xi_j) + u~ - kappa v,
  g tan(tilt_max))`` and the published ``xi' = acc + kappa v`` (:func:`law_b`), with
  ``u~`` the parent's published ``xi'`` or, for the leader,
  ``u~_l = -k_cm sat(xi_cm - xi_cm^d, m_cm) + xi_cm^d'``, ``xi_cm^d = v^d + kappa x^d``,
  ``xi_cm^d' = a^d + kappa v^d`` (:func:`leader_input_b`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from coordinator.law.ops import Ops

if TYPE_CHECKING:
    from coordinator.law.laws import InnerLoop, LawAGains, LawBGains

__all__ = [
    "clip_norm",
    "consensus",
    "law_a_acc",
    "law_a_p",
    "law_a_q",
    "law_b",
    "leader_input_b",
    "leader_pull_a",
]


def consensus(n: Any, own: Any, nb_sum: Any) -> Any:
    """``sum_j (own - q_j) = n own - sum_j q_j`` (one axis; ``nb_sum`` is ``sum_j q_j``)."""
    return n * own - nb_sum


def law_a_p(o: Ops, ex: Any, ey: Any, vx: Any, vy: Any, a: LawAGains) -> tuple[Any, Any]:
    """The outer half ``p = sat(k_vel v, m_vel) + sat(k_pos e, m_pos)`` (rad/s^2) per axis."""
    sat, kv, mv, kp, mp = o.sat, a.k_vel, a.m_vel, a.k_pos, a.m_pos
    return sat(kv * vx, mv) + sat(kp * ex, mp), sat(kv * vy, mv) + sat(kp * ey, mp)


def law_a_q(o: Ops, px: Any, py: Any, inner: InnerLoop) -> tuple[Any, Any]:
    """``q = sat(p / k3, tilt_max)`` (rad) per axis: the world-frame tilt magnitudes."""
    k3, tilt = inner.k_angle, inner.tilt_max_rad
    return o.sat(px / k3, tilt), o.sat(py / k3, tilt)


def law_a_acc(o: Ops, qx: Any, qy: Any, g_mps2: float) -> tuple[Any, Any]:
    """``acc = -g tan(q)`` (m/s^2) per axis."""
    return -g_mps2 * o.tan(qx), -g_mps2 * o.tan(qy)


def leader_pull_a(
    o: Ops, rx: Any, ry: Any, cx: Any, cy: Any, a: LawAGains, w_leader: Any
) -> tuple[Any, Any]:
    """Eq. (26) generalised: ``u_1 = k_cm sat(x_cm^d - x_cm, m_cm) / w_l`` (m) per axis."""
    return (
        a.k_cm * o.sat(rx - cx, a.m_cm) / w_leader,
        a.k_cm * o.sat(ry - cy, a.m_cm) / w_leader,
    )


def leader_input_b(
    o: Ops,
    cx: Any,
    cy: Any,
    ref_pos_m: tuple[Any, Any],
    ref_vel_mps: tuple[Any, Any],
    ref_acc_mps2: tuple[Any, Any],
    b: LawBGains,
) -> tuple[Any, Any]:
    """``u~_l = -k_cm sat(xi_cm - xi_cm^d, m_cm) + xi_cm^d'`` (m/s^2) per axis, with
    ``xi_cm^d = v^d + kappa x^d`` and ``xi_cm^d' = a^d + kappa v^d``."""
    kappa, k_cm, m_cm = b.kappa, b.k_cm, b.m_cm
    (px, py), (vx, vy), (ax, ay) = ref_pos_m, ref_vel_mps, ref_acc_mps2
    return (
        -k_cm * o.sat(cx - (vx + kappa * px), m_cm) + (ax + kappa * vx),
        -k_cm * o.sat(cy - (vy + kappa * py), m_cm) + (ay + kappa * vy),
    )


def clip_norm(o: Ops, x: Any, y: Any, limit: float) -> tuple[Any, Any]:
    """Scale ``(x, y)`` so that its norm is at most ``limit`` (direction kept)."""
    scale = o.lo(1.0, limit / o.hi(o.sqrt(x * x + y * y), 1e-300))
    return x * scale, y * scale


def law_b(
    o: Ops,
    nx: Any,
    ny: Any,
    utx: Any,
    uty: Any,
    vx: Any,
    vy: Any,
    b: LawBGains,
    acc_max_mps2: float,
) -> tuple[Any, Any, Any, Any]:
    """``(acc_x, acc_y, xi'_x, xi'_y)``: ``acc = clip_norm(-gamma n + u~ - kappa v, acc_max)``
    with ``n = sum_j (xi_i - xi_j)``, and the realisable ``xi' = acc + kappa v`` (equal to
    ``ubar = -gamma n + u~`` unless clipped) that the agent publishes."""
    gamma, kappa = b.gamma, b.kappa
    ax, ay = clip_norm(
        o, -gamma * nx + utx - kappa * vx, -gamma * ny + uty - kappa * vy, acc_max_mps2
    )
    return ax, ay, ax + kappa * vx, ay + kappa * vy
