r"""Law B, the xi law, for a whole swarm (vectorised; batch axes broadcast; tree solved in
order), with the stability check of its disagreement modes and the tree order it needs.

Notation and shapes as in :mod:`coordinator.law.swarm`; the gains are in
:mod:`coordinator.law.gains`.

Law B: the xi law (29)-(33), (39)/(44)
======================================
Per paper axis, on ``x~_i = x_i - s_i`` (formation slots subtracted) and the double integrator
``x~_i'' = u_i``:

    xi_i = v_i + kappa x~_i                                   (29)
    u_i = ubar_i - kappa v_i  =>  xi_i' = ubar_i              (30)
    ubar_i = -gamma sum_{j in N_i} (xi_i - xi_j) + u~_i       (31)
    u~_l = -k_cm sat(xi_cm - xi_cm^d, M_cm) + xi_cm^d'        (32), (39)/(44), saturated as in (26)
    u~_i = xi_{p(i)}'   for a follower, p(i) its parent      (33)

with ``xi_cm = w^T xi``, ``xi_cm^d = v^d + kappa x^d`` and ``xi_cm^d' = a^d + kappa v^d``.
The parent ``p(i)`` is the agent i receives from on the leader's BFS tree
(:meth:`Graph.parent_tree`).

**The general case (and the paper's index typos).** With ``B`` the parent matrix
(``B[i, p(i)] = 1``) the swarm is

    (I - B) xi' = -gamma L xi + e_l u~_l.

``I - B`` is unit lower triangular in tree order, so ``xi'`` is computed by one pass from the
leader down the tree (each agent needs only its parent's published ``xi'``). Since every agent's
input copies its parent's, ``(I - B) 1 = e_l``, i.e. ``(I - B)^{-1} e_l = 1``, and

    xi' = -gamma (I - B)^{-1} L xi + 1 u~_l.

``L 1 = 0``, so the disagreement dynamics are ``M = -gamma (I - B)^{-1} L`` restricted to the
complement of ``1``: they must have all their non-zero eigenvalues in the open left half plane
(checked numerically by :func:`check_law_b_stability`; not every graph and tree qualifies). Once
xi has reached consensus every ``xi_i' = u~_l``, hence ``xi_cm' = u~_l`` and
``xi_cm - xi_cm^d`` decays at rate ``k_cm``; then ``x_cm' + kappa x_cm -> v^d + kappa x^d`` makes
``x_cm - x^d`` decay at rate ``kappa``: exact tracking of a time-varying reference, no bias.

For the paper's directed cycle (1 <- 2, 2 <- 3, 3 <- 1; leader 1) the tree is 1 -> 3 -> 2, so
(42)'s input vector should read ``[u~, xi_3', xi_1']`` (the printed ``[u~, xi_1', xi_2']`` belongs
to the chain (36)); and the sums (38) and (43) each drop a term: for the chain
``xi_1' + xi_2' + xi_3' = u~ + xi_1' + xi_2'`` gives ``xi_3' = u~`` and for the cycle
``xi_1' + xi_2' + xi_3' = u~ + xi_3' + xi_1'`` gives ``xi_2' = u~`` (the last agent of the tree
feeds nobody), which is the general ``xi' = 1 u~`` once in consensus.

The command ``u`` is the horizontal acceleration; it is clipped to the tilt bound
``|u| <= g tan(tilt_max)`` (norm clip, direction kept). Each agent then publishes the ``xi'`` it
can realise, ``clip(u) + kappa v`` (equal to ``ubar`` unless clipped), so its children's
feed-forward matches what it actually does (with the unclipped ``ubar`` the children would feed
forward an acceleration their parent does not fly, and clipped transients wind up down the tree).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coordinator.errors import GraphError
from coordinator.law import terms
from coordinator.law.gains import G_MPS2, LawBGains
from coordinator.law.ops import ARRAYS
from coordinator.law.swarm import (
    FloatArray,
    GraphLike,
    LawOutput,
    Neighbours,
    RefLike,
    as_float,
    centred_slots,
    lap_apply,
    tilt_from_acc,
)


def check_law_b_stability(graph: GraphLike, gains: LawBGains) -> NDArray[np.complex128]:
    """Eigenvalues of ``-gamma (I - B)^{-1} L``; GraphError unless exactly one is ~0 and the
    others have negative real parts. Returns the eigenvalues (sorted by real part)."""
    n = graph.n
    parent = tuple(int(p) for p in graph.parent_tree())
    tree_order(parent)  # GraphError unless the parents form a tree rooted at the leader
    bmat = np.zeros((n, n))
    for i, p in enumerate(parent):
        if p >= 0:
            bmat[i, p] = 1.0
    m = -gains.gamma * np.linalg.solve(np.eye(n) - bmat, np.asarray(graph.laplacian(), float))
    eig = np.asarray(np.linalg.eigvals(m), dtype=np.complex128)
    eig = eig[np.argsort(-eig.real)]
    if abs(eig[0]) > 1e-9 or (n > 1 and eig[1].real >= -1e-9):
        raise GraphError(
            f"law B is unstable on graph {getattr(graph, 'name', '?')!r} with parent tree "
            f"{parent}: disagreement eigenvalue {eig[1] if n > 1 else eig[0]:.3g} "
            "of -gamma (I - B)^-1 L is not in the open left half plane"
        )
    return eig


def tree_order(parent: tuple[int, ...]) -> tuple[int, ...]:
    """Agents ordered so that each parent precedes its children (leader first)."""
    children: dict[int, list[int]] = {}
    root = -1
    for i, p in enumerate(parent):
        if p < 0:
            root = i
        else:
            children.setdefault(p, []).append(i)
    order, queue = [], [root]
    while queue:
        i = queue.pop(0)
        order.append(i)
        queue.extend(children.get(i, []))
    if root < 0 or len(order) != len(parent):
        raise GraphError(f"parent tree {parent} does not reach every agent from the leader")
    return tuple(order)


def leader_input_b(xi_cm: ArrayLike, ref: RefLike, gains: LawBGains) -> FloatArray:
    """``u~_l = -k_cm sat(xi_cm - xi_cm^d, m_cm) + xi_cm^d'`` (m/s^2), ``(..., 2)``:
    :func:`coordinator.law.terms.leader_input_b`."""
    p, v, a = as_float(ref.pos_m), as_float(ref.vel_mps), as_float(ref.acc_mps2)
    return terms.leader_input_b(ARRAYS, as_float(xi_cm), p, v, a, gains)  # type: ignore[no-any-return]


class LawB:
    """The xi law for a whole swarm (vectorised; batch axes broadcast; tree solved in order), on
    the terms of :mod:`coordinator.law.terms`.

    Stateless: it evaluates the law without the integral action and the disturbance observer
    (``gains.k_int`` and ``gains.k_obs`` are not used here; the offline runner flies a swarm
    without them, on dynamics that need neither). Both live in the control kernel
    (:mod:`coordinator.law.kernel`), whose agents carry their states."""

    def __init__(
        self,
        graph: GraphLike,
        formation: Any,
        gains: LawBGains | None = None,
        tilt_max_rad: float = math.pi / 10,
        g_mps2: float = G_MPS2,
    ) -> None:
        self.graph = graph
        self.gains = gains or LawBGains()
        self.gains.validate()
        self.g_mps2 = g_mps2
        self.acc_max_mps2 = g_mps2 * math.tan(tilt_max_rad)
        self.lap = np.asarray(graph.laplacian(), dtype=float)
        self._nb = Neighbours(self.lap)
        self.weights, self.slots_m = centred_slots(graph, formation)
        self.leader = int(graph.leader)
        self.parent = tuple(int(p) for p in graph.parent_tree())
        self.order = tree_order(self.parent)
        self.eigs = check_law_b_stability(graph, self.gains)

    def xi(self, pos_m: ArrayLike, vel_mps: ArrayLike) -> FloatArray:
        """``xi = v + kappa (x - s)`` (m/s)."""
        return terms.xi(as_float(vel_mps), as_float(pos_m), self.slots_m, self.gains.kappa)  # type: ignore[no-any-return]

    def _solve(
        self, x: FloatArray, v: FloatArray, ref: RefLike
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(xi, acc, xi_dot), one pass down the tree (module docstring)."""
        g = self.gains
        xi = self.xi(x, v)
        cons, kv = terms.law_b_terms(self._nb.differences(xi), v, g)
        xi_cm = np.einsum("i,...ik->...k", self.weights, xi)
        xi_dot = np.empty_like(xi)
        acc = np.empty_like(xi)
        lim = self.acc_max_mps2
        # per-axis views (..., N): agent i is [..., i]
        cx, cy, kvx, kvy = cons[..., 0], cons[..., 1], kv[..., 0], kv[..., 1]
        ax, ay, xdx, xdy = acc[..., 0], acc[..., 1], xi_dot[..., 0], xi_dot[..., 1]
        u_l = leader_input_b(xi_cm, ref, g)
        for i in self.order:
            p = self.parent[i]
            utx, uty = (u_l[..., 0], u_l[..., 1]) if p < 0 else (xdx[..., p], xdy[..., p])
            ax[..., i], ay[..., i], xdx[..., i], xdy[..., i] = terms.law_b(
                ARRAYS, cx[..., i], cy[..., i], utx, uty, kvx[..., i], kvy[..., i], lim
            )
        return xi, acc, xi_dot

    def acc_cmd(self, pos_m: ArrayLike, vel_mps: ArrayLike, ref: RefLike) -> FloatArray:
        """Only ``acc_cmd_mps2`` of :meth:`__call__` (same numbers; the offline hot path)."""
        return self._solve(as_float(pos_m), as_float(vel_mps), ref)[1]

    def __call__(self, pos_m: ArrayLike, vel_mps: ArrayLike, ref: RefLike) -> LawOutput:
        x = as_float(pos_m)
        v = as_float(vel_mps)
        xi, acc, xi_dot = self._solve(x, v, ref)
        return LawOutput(
            acc_cmd_mps2=acc,
            tilt_cmd_rad=tilt_from_acc(acc, self.g_mps2),
            consensus_err_m=lap_apply(self.lap, x - self.slots_m),
            xi=xi,
            xi_dot=xi_dot,
        )
