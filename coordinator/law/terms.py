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
  ``xi_cm^d' = a^d + kappa v^d`` (:func:`leader_input_b`).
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
    "law_a_acc",
    "law_a_p",
    "law_a_q",
    "law_b",
    "law_b_terms",
    "leader_input_b",
    "leader_pull_a",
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


def law_a_q(o: Ops, p: Any, inner: InnerLoop) -> Any:
    """``q = sat(p / k3, tilt_max)`` (rad), elementwise: the world-frame tilt magnitude."""
    return o.sat(p / inner.k_angle, inner.tilt_max_rad)


def law_a_acc(o: Ops, q: Any, g_mps2: float) -> Any:
    """``acc = -g tan(q)`` (m/s^2), elementwise."""
    return -g_mps2 * o.tan(q)


def leader_pull_a(o: Ops, ref: Any, centroid: Any, a: LawAGains, w_leader: Any) -> Any:
    """Eq. (26) generalised: ``u_1 = k_cm sat(x_cm^d - x_cm, m_cm) / w_l`` (m), elementwise."""
    return a.k_cm * o.sat(ref - centroid, a.m_cm) / w_leader


def leader_input_b(
    o: Ops, xi_cm: Any, ref_pos_m: Any, ref_vel_mps: Any, ref_acc_mps2: Any, b: LawBGains
) -> Any:
    """``u~_l = -k_cm sat(xi_cm - xi_cm^d, m_cm) + xi_cm^d'`` (m/s^2), elementwise, with
    ``xi_cm^d = v^d + kappa x^d`` and ``xi_cm^d' = a^d + kappa v^d``."""
    kappa = b.kappa
    return -b.k_cm * o.sat(xi_cm - (ref_vel_mps + kappa * ref_pos_m), b.m_cm) + (
        ref_acc_mps2 + kappa * ref_vel_mps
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
    ax, ay = clip_norm(o, cx + utx - kvx, cy + uty - kvy, acc_max_mps2)
    return ax, ay, ax + kvx, ay + kvy
