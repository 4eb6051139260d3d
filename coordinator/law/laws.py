r"""The paper's two formation-tracking laws, in SI units and the paper's axes (x north, y east).

Both laws are pure functions of the swarm's horizontal state (positions ``pos_m`` and velocities
``vel_mps``, shape ``(..., N, 2)``; any leading batch axes broadcast) and of the centroid
reference sample (``pos_m``, ``vel_mps``, ``acc_mps2``, shape ``(2,)`` or ``(..., 2)``). They
return a :class:`LawOutput` whose ``acc_cmd_mps2`` is the horizontal acceleration each vehicle
should fly, already inside the tilt bound ``g tan(tilt_max)``; :mod:`coordinator.law.outer`
turns it into an attitude target and a thrust.

Notation: ``s_i`` is vehicle i's formation slot (relative to the formation centroid), ``L`` the
graph Laplacian (``(L x)_i = sum_{j in N_i} (x_i - x_j)``), ``w`` the graph's centroid weights
(``w >= 0``, ``sum w = 1``, ``w^T L = 0``; uniform ``1/N`` for balanced graphs such as the chain
and the directed cycle), ``x_cm = w^T x`` the centroid, ``l`` the leader.

Law A: the paper's saturated law (23)-(24), (26)-(28)
=====================================================
The vehicle model (1)-(2) linearised about hover (SI: ``x'' = -g theta``, ``y'' = g phi``) with the
torque law (12), ``tau_theta = -s4(k4 theta') - s3(k3 theta) + s2(k2 x') + s1(k1 X)``, is a chain of
four integrators; ``X`` is "the position" the chain drives to zero.

**The sign of the consensus term.** The paper substitutes ``X := sum_{j in N_i}(x_j - x_i)``
(14)-(17), i.e. ``X = -(L x)_i``. In (12) the term ``+s1(k1 X)`` acts like a restoring force on
``X = x`` (quasi-statically ``theta ~ (k2 x' + k1 x)/k3``, ``x'' ~ -(g/k3)(k2 x' + k1 x)``). After
the substitution the restoring force acts on ``-(L x)_i`` instead, and the quasi-static reduction
below gives ``x' ~ +(k1/k2) L x``: every non-zero Laplacian mode grows. A literal implementation
diverges (``tests/law/test_laws.py`` shows it). The correct substitution is the Laplacian row
itself, with the formation slots subtracted:

    e_i = sum_{j in N_i} ((x_i - s_i) - (x_j - s_j)) = (L (x - s))_i          (followers)
    e_l - u_1,   u_1 = k_cm sat(x_cm^d - x_cm, M_cm) / w_l                    (leader)

For balanced graphs ``w_l = 1/N`` and ``u_1 = N k_cm sat(...)``, which is the paper's (26).

**Quasi-static reduction (why it works).** Write the outer half of the torque law as
``p = sat(k2 v, M2) + sat(k1 e, M1)``; when the attitude loop (k3, k4) is fast and nothing
saturates, the tilt settles at ``p/k3`` and ``x'' = -(g/k3)(k2 x' + k1 e)``. Where the velocity
term dominates (overdamped outer pair, condition (8)) the slow manifold is ``k2 x' + k1 e ~ 0``:

    x' ~ -(k1/k2) (L (x - s) - b u_1),     b = e_l,

a forced consensus (25) on ``x - s``. Premultiplying by ``w^T`` (``w^T L = 0``):

    x_cm' ~ (k1/k2) w_l u_1 = (k1/k2) k_cm sat(x_cm^d - x_cm, M_cm),

so the centroid converges to a constant reference at rate ``(k1/k2) k_cm``, while the disagreement
modes decay with the non-zero eigenvalues of ``(k1/k2) L``. With a moving reference the centroid
loop is a first-order lag with no feedforward: the paper's "small bias" (section 3.4).

**Axes and the split across the wire.** Per paper axis ``p = sat(k_vel v, m_vel) +
sat(k_pos e, m_pos)``. x: ``pitch_d = p_x / k3`` (12), and ``x'' = -g tan(pitch)``; y: (11) has the
opposite signs, ``roll_d = -p_y / k3``, and ``y'' = g tan(roll)``. Both axes therefore command the
world-frame acceleration ``acc = -g tan(p / k3)`` (componentwise, ``p / k3`` clipped to
``tilt_max``); the full torque form ``tau = -sat(k4 rate, M4) - sat(k3 angle, M3) + p_x`` (pitch)
and ``... - p_y`` (roll) is :meth:`LawA.torque`, used by the offline runner's "torque" mode.

**Gains and stability.** The outer pair seen by the position double integrator is
``(k_vel g/k3, k_pos g/k3)``, so condition (8) reads ``(k_vel g/k3)^2 >= 2 k_pos g/k3``; the
saturation levels need ``m_vel > m_pos`` and ``(m_pos + m_vel)/k3 <= tilt_max`` so that the tilt
bound never clips the law's own saturations. Per Laplacian eigenvalue ``lambda`` the linearised
loop ``x'' = -g theta``, ``theta'' = -k4 theta' - k3 theta + k2 x' + k1 lambda x`` has the
characteristic polynomial ``s^4 + k4 s^3 + k3 s^2 + g k2 s + g k1 lambda``; it must be Hurwitz for
every eigenvalue (complex for the directed cycle), checked numerically by
:func:`check_law_a_stability`.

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

The terms of both laws, per paper axis on floats or arrays, are :mod:`coordinator.law.terms`;
one agent's cycle is :mod:`coordinator.law.kernel`; :class:`LawA` and :class:`LawB` below
evaluate the same terms for a whole swarm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coordinator.errors import GainError, GraphError
from coordinator.law import terms
from coordinator.law.ops import ARRAYS
from coordinator.law.outer import tilt_xy
from coordinator.law.saturation import check_pair, sat, sat_array
from coordinator.law.terms import consensus

FloatArray = NDArray[np.float64]

G_MPS2 = 9.81


class _GraphLike(Protocol):
    @property
    def n(self) -> int: ...
    @property
    def leader(self) -> int: ...

    def laplacian(self) -> FloatArray: ...
    def centroid_weights(self) -> FloatArray: ...
    def parent_tree(self) -> tuple[int, ...]: ...


class _RefLike(Protocol):
    @property
    def pos_m(self) -> Any: ...
    @property
    def vel_mps(self) -> Any: ...
    @property
    def acc_mps2(self) -> Any: ...


def _positive(obj: object) -> None:
    for f in fields(obj):  # type: ignore[arg-type]
        value = getattr(obj, f.name)
        if isinstance(value, (int, float)) and not (math.isfinite(value) and value > 0):
            raise GainError(f.name, f"must be a positive finite number, got {value!r}")


@dataclass(frozen=True)
class InnerLoop:
    """The vehicle's inner roll/pitch loop as numbers (vehiclesim's InnerLoopGains, copied in).

    ``tau = -sat(k_rate * rate, m_rate) - sat(k_angle * (angle - angle_d), m_angle)``, rad/s^2;
    ``tilt_max_rad`` bounds every roll/pitch target.
    """

    k_rate: float = 16.0  # k4, 1/s
    k_angle: float = 64.0  # k3, 1/s^2
    m_rate: float = 60.0  # M4, rad/s^2
    m_angle: float = 40.0  # M3, rad/s^2
    tilt_max_rad: float = math.pi / 10

    def validate(self) -> None:
        _positive(self)
        if self.tilt_max_rad >= math.pi / 2:
            raise GainError("tilt_max_rad", f"must be below pi/2, got {self.tilt_max_rad!r}")


@dataclass(frozen=True)
class LawAGains:
    """The paper's saturated law (23)-(24), (26)-(28); SI, paper axes.

    ``k_pos``, ``k_vel``, ``m_pos``, ``m_vel`` are k1, k2, M1, M2 of the outer half (units of the
    torque, rad/s^2 per m and per m/s); ``k_cm`` (1/s after the k1/k2 reduction) and ``m_cm`` (m)
    are eq. (26)'s gain and saturation level.

    Defaults: k_pos 3.9 and k_vel 13 make the outer pair seen by the position ``(k_vel g/k3,
    k_pos g/k3) = (1.99 /s, 0.60 /s^2)`` with k3 = 64: condition (8) holds with margin 3.3, the
    4th-order loop stays Hurwitz up to Laplacian eigenvalues |lambda| ~ 11, and (m_pos + m_vel)/k3
    = 0.3125 rad sits just inside the paper's pi/10. k_cm = 1 puts the centroid loop, of rate
    (k_pos/k_vel) k_cm, at 0.3 /s (a 3.3 s time constant; 0.5 would double it, 2 would double
    the leader's pull u_1 = N k_cm e_cm and so the formation's deformation while the centroid
    lags); m_cm = 1 m bounds u_1 to N k_cm m_cm = 3 m.
    While the reference moves at speed V the formation deforms by about L^+ b N V k_vel/k_pos
    whatever k_cm: law A suits slow references (the paper's "small bias").
    """

    k_pos: float = 3.9
    k_vel: float = 13.0
    m_pos: float = 8.0
    m_vel: float = 12.0
    k_cm: float = 1.0
    m_cm: float = 1.0

    def validate(
        self,
        inner: InnerLoop | None = None,
        g_mps2: float = G_MPS2,
        laplacian_eigs: ArrayLike | None = None,
    ) -> None:
        """Raise :class:`GainError` naming the field that breaks a condition (see module doc)."""
        inner = inner or InnerLoop()
        _positive(self)
        inner.validate()
        scale = g_mps2 / inner.k_angle
        check_pair(self.k_pos * scale, self.k_vel * scale, self.m_pos, self.m_vel)
        if self.m_pos + self.m_vel > inner.k_angle * inner.tilt_max_rad * (1 + 1e-9):
            raise GainError(
                "m_vel",
                f"(m_pos + m_vel)/k_angle = {(self.m_pos + self.m_vel) / inner.k_angle:.4f} rad "
                f"exceeds tilt_max {inner.tilt_max_rad:.4f} rad",
            )
        if laplacian_eigs is not None:
            check_law_a_stability(self, inner, laplacian_eigs, g_mps2)


@dataclass(frozen=True)
class LawBGains:
    """The xi law (29)-(33), (39)/(44); SI, paper axes.

    ``kappa`` (1/s) is the rate at which x~ follows xi, ``gamma`` (1/s) the consensus gain on xi,
    ``k_cm`` (1/s) and ``m_cm`` (m/s) the leader's saturated centroid loop on xi.

    Defaults: kappa = 1 and k_cm = 1 keep both cascaded first-order loops at 1 s, slower than the
    attitude loop (k3 = 64, k4 = 16: double pole at 8 rad/s) so the double-integrator model the
    law assumes holds; gamma = 1.5 makes the disagreement modes of the paper's graphs (eigenvalues
    of -gamma (I - B)^{-1} L: -1.5 for both the chain and the directed cycle) settle
    formation errors of ~2 m below 5 cm in ~10 s; m_cm = 2 m/s bounds the xi error the leader
    reacts to.
    """

    kappa: float = 1.0
    gamma: float = 1.5
    k_cm: float = 1.0
    m_cm: float = 2.0

    def validate(self) -> None:
        _positive(self)


#: Default gains per autopilot profile, chosen from its inner-loop model by the margins of
#: :mod:`coordinator.law.margins` on the paper's triangle (directed cycle, leader 1). A velocity
#: estimate biased by ``b`` offsets a mode by ``k_v b / k_p`` (law A: ``k_vel / (k_pos mu)``; law
#: B: ``1/kappa + 1/mu``), so each profile takes the stiffest position loop its lag allows:
#: ``px4`` (PX4 SITL's EKF velocity wanders by ~0.2 m/s) k_pos 6, k_cm 2 (law A: damping 0.66,
#: phase margin 37 deg, bias gain 3.3 -> 1.25 s) and kappa 1.25, k_cm 1.5 (law B: damping 0.49,
#: 38 deg, 2.0 -> 1.47 s); ``paper`` and ``ardupilot`` (not identified: the paper's loop plus
#: 50 ms) keep the class defaults, whose margins also hold on the paper's chain. On PX4 SITL the
#: px4 set needs a velocity consistent with the position: with the EKF's own velocity it flew
#: worse than the paper's (law B hold 38 vs 21 cm), with a filtered position derivative better
#: (15 vs 22 cm; coordinator.law.margins, "What the margins say about PX4").
PROFILE_GAINS: dict[str, tuple[LawAGains, LawBGains]] = {
    "paper": (LawAGains(), LawBGains()),
    "px4": (LawAGains(k_pos=6.0, k_cm=2.0), LawBGains(kappa=1.25, k_cm=1.5)),
    "ardupilot": (LawAGains(), LawBGains()),
}


def profile_gains(autopilots: Any) -> tuple[LawAGains, LawBGains]:
    """Default (law A, law B) gains for a swarm's autopilots (``auto`` is px4). One profile: its
    gains; a mix: the class defaults (the softest set)."""
    names = {"px4" if a == "auto" else str(a) for a in autopilots}
    if len(names) == 1:
        return PROFILE_GAINS.get(names.pop(), PROFILE_GAINS["paper"])
    return PROFILE_GAINS["paper"]


@dataclass(frozen=True)
class LawOutput:
    """One evaluation of a law for every vehicle (paper axes, shapes ``(..., N, 2)``).

    ``acc_cmd_mps2`` is within ``g tan(tilt_max)``; ``tilt_cmd_rad`` holds the world-frame
    (pitch-like, roll-like) targets for yaw = 0; ``consensus_err_m`` is ``e = L (x - s)``;
    ``xi`` and ``xi_dot`` are set by law B only.
    """

    acc_cmd_mps2: FloatArray
    tilt_cmd_rad: FloatArray
    consensus_err_m: FloatArray
    xi: FloatArray | None = None
    xi_dot: FloatArray | None = None


# ---------------------------------------------------------------------------------------------
# shared helpers


def _lap_apply(lap: FloatArray, x: FloatArray) -> FloatArray:
    """``L x`` over the agent axis of ``x`` (``(..., N, 2)``)."""
    out: FloatArray = np.einsum("ij,...jk->...ik", lap, x)
    return out


def _arr(a: ArrayLike) -> FloatArray:
    return np.asarray(a, dtype=float)


def _pair(x: FloatArray, y: FloatArray) -> FloatArray:
    """Two per-axis arrays of one shape -> ``(..., 2)``."""
    out = np.empty((*np.shape(x), 2))
    out[..., 0], out[..., 1] = x, y
    return out


def tilt_from_acc(acc_mps2: ArrayLike, g_mps2: float = G_MPS2) -> FloatArray:
    """World-frame (pitch, roll) for yaw = 0 giving ``acc`` under the ZYX model: the outer loop's
    :func:`~coordinator.law.outer.tilt_xy` at yaw 0, unbounded (``pitch = -atan(a_x/g)``,
    ``roll = atan(a_y cos(pitch)/g)``)."""
    a = _arr(acc_mps2)
    roll, pitch = tilt_xy(ARRAYS, a[..., 0], a[..., 1], 0.0, math.pi / 2, g_mps2)
    return _pair(pitch, roll)


class _Neighbours:
    """A graph's in-degrees and adjacency (``L = diag(deg) - A``): the swarm form of
    :func:`coordinator.law.terms.consensus`, ``(L q)_i = deg_i q_i - (A q)_i``."""

    def __init__(self, lap: FloatArray) -> None:
        self.deg = np.diag(lap).copy()[:, None]
        self.adj = np.diag(np.diag(lap)) - lap

    def differences(self, q: FloatArray) -> FloatArray:
        """``sum_{j in N_i} (q_i - q_j)`` for every agent, ``(..., N, 2)``."""
        out: FloatArray = consensus(self.deg, q, self.adj @ q)
        return out


def _slots(graph: _GraphLike, formation: Any) -> tuple[FloatArray, FloatArray]:
    w = np.asarray(graph.centroid_weights(), dtype=float)
    slots = np.asarray(formation.slots_m, dtype=float)
    if slots.shape != (graph.n, 2):
        raise GraphError(f"formation has {slots.shape[0]} slots but the graph has {graph.n} agents")
    return w, slots - w @ slots  # centroid of the slots (weights w) at 0


# ---------------------------------------------------------------------------------------------
# Law A


def law_a_p(consensus_err_m: ArrayLike, vel_mps: ArrayLike, gains: LawAGains) -> FloatArray:
    """Outer half ``p = sat(k_vel v, m_vel) + sat(k_pos e, m_pos)`` (rad/s^2), per paper axis,
    ``(..., 2)``: :func:`coordinator.law.terms.law_a_p`."""
    return terms.law_a_p(ARRAYS, _arr(consensus_err_m), _arr(vel_mps), gains)  # type: ignore[no-any-return]


def law_a_command(
    p: ArrayLike, inner: InnerLoop, g_mps2: float = G_MPS2
) -> tuple[FloatArray, FloatArray]:
    """``p`` -> (acc, tilt): tilt = (p_x/k3, -p_y/k3) clipped to tilt_max, acc = -g tan(p/k3)."""
    q = terms.law_a_q(ARRAYS, _arr(p), inner)
    return terms.law_a_acc(ARRAYS, q, g_mps2), _pair(q[..., 0], -q[..., 1])


def law_a_torque_feed(p: ArrayLike, yaw_rad: ArrayLike, inner: InnerLoop) -> FloatArray:
    """The ``+-p`` terms of the torque form, ``(..., 2)`` (roll, pitch) in rad/s^2.

    ``p`` (world axes) is clipped to ``k3 tilt_max`` (the bound both forms share) and rotated into
    the heading frame by yaw: ``p_fwd = cos(yaw) p_x + sin(yaw) p_y``,
    ``p_right = -sin(yaw) p_x + cos(yaw) p_y``; the result is ``(-p_right, +p_fwd)``.
    """
    pp = sat_array(_arr(p), inner.k_angle * inner.tilt_max_rad)
    yaw = _arr(yaw_rad)
    c, s = np.cos(yaw), np.sin(yaw)
    p_fwd = c * pp[..., 0] + s * pp[..., 1]
    p_right = -s * pp[..., 0] + c * pp[..., 1]
    return np.stack([-p_right, p_fwd], axis=-1)


def law_a_torque(
    p: ArrayLike,
    angle_rad: ArrayLike,
    rate_radps: ArrayLike,
    yaw_rad: ArrayLike,
    inner: InnerLoop,
) -> FloatArray:
    """The paper's full per-axis torque (11)-(12), (23)-(24), (27)-(28) as (roll, pitch).

    Shape ``(..., N, 2)``.

    ``angle_rad``/``rate_radps`` are (roll, pitch) and their rates;
    ``tau_pitch = -sat(k4 pitch', M4) - sat(k3 pitch, M3) + p_fwd`` and
    ``tau_roll = -sat(k4 roll', M4) - sat(k3 roll, M3) - p_right``
    (see :func:`law_a_torque_feed`).
    """
    ang = _arr(angle_rad)
    rate = _arr(rate_radps)
    damp = -sat(inner.k_rate * rate, inner.m_rate) - sat(inner.k_angle * ang, inner.m_angle)
    return damp + law_a_torque_feed(p, yaw_rad, inner)


def check_law_a_stability(
    gains: LawAGains, inner: InnerLoop, laplacian_eigs: ArrayLike, g_mps2: float = G_MPS2
) -> None:
    """GainError("k_pos") unless ``s^4 + k4 s^3 + k3 s^2 + g k2 s + g k1 lambda`` is Hurwitz for
    every non-zero Laplacian eigenvalue ``lambda`` (complex allowed)."""
    for lam in np.atleast_1d(np.asarray(laplacian_eigs, dtype=complex)):
        if abs(lam) < 1e-9:
            continue
        poly = [1.0, inner.k_rate, inner.k_angle, g_mps2 * gains.k_vel, g_mps2 * gains.k_pos * lam]
        worst = float(np.max(np.roots(poly).real))
        if worst >= 0.0:
            raise GainError(
                "k_pos",
                f"linearised loop unstable for Laplacian eigenvalue {lam:.3g} "
                f"(root real part {worst:.3g} >= 0); lower k_pos or raise k_vel",
            )


class LawA:
    """The paper's saturated law for a whole swarm (vectorised; batch axes broadcast), on the
    terms of :mod:`coordinator.law.terms`."""

    def __init__(
        self,
        graph: _GraphLike,
        formation: Any,
        gains: LawAGains | None = None,
        inner: InnerLoop | None = None,
        g_mps2: float = G_MPS2,
    ) -> None:
        self.graph = graph
        self.gains = gains or LawAGains()
        self.inner = inner or InnerLoop()
        self.g_mps2 = g_mps2
        self.lap = np.asarray(graph.laplacian(), dtype=float)
        self._nb = _Neighbours(self.lap)
        self.weights, self.slots_m = _slots(graph, formation)
        self.leader = int(graph.leader)
        self._w_leader = float(self.weights[self.leader])
        self.gains.validate(self.inner, g_mps2, np.linalg.eigvals(self.lap))

    def consensus_error(self, pos_m: ArrayLike, ref: _RefLike) -> FloatArray:
        """``e = L (x - s)`` with the leader's row minus ``u_1`` (m), ``(..., N, 2)``."""
        x = _arr(pos_m)
        e = self._nb.differences(x - self.slots_m)
        x_cm = np.einsum("i,...ik->...k", self.weights, x)
        e[..., self.leader, :] -= terms.leader_pull_a(
            ARRAYS, _arr(ref.pos_m), x_cm, self.gains, self._w_leader
        )
        return e

    def p(self, pos_m: ArrayLike, vel_mps: ArrayLike, ref: _RefLike) -> FloatArray:
        """Outer half ``p`` (rad/s^2) and nothing else."""
        return law_a_p(self.consensus_error(pos_m, ref), vel_mps, self.gains)

    def acc_cmd(self, pos_m: ArrayLike, vel_mps: ArrayLike, ref: _RefLike) -> FloatArray:
        """Only ``acc_cmd_mps2`` of :meth:`__call__` (same numbers; the offline hot path)."""
        q = terms.law_a_q(ARRAYS, self.p(pos_m, vel_mps, ref), self.inner)
        return terms.law_a_acc(ARRAYS, q, self.g_mps2)  # type: ignore[no-any-return]

    def __call__(self, pos_m: ArrayLike, vel_mps: ArrayLike, ref: _RefLike) -> LawOutput:
        e = self.consensus_error(pos_m, ref)
        acc, tilt = law_a_command(law_a_p(e, vel_mps, self.gains), self.inner, self.g_mps2)
        return LawOutput(acc_cmd_mps2=acc, tilt_cmd_rad=tilt, consensus_err_m=e)

    def torque(
        self,
        pos_m: ArrayLike,
        vel_mps: ArrayLike,
        angle_rad: ArrayLike,
        rate_radps: ArrayLike,
        yaw_rad: ArrayLike,
        ref: _RefLike,
    ) -> FloatArray:
        """Full torque form (roll, pitch) in rad/s^2; see :func:`law_a_torque`."""
        return law_a_torque(self.p(pos_m, vel_mps, ref), angle_rad, rate_radps, yaw_rad, self.inner)


# ---------------------------------------------------------------------------------------------
# Law B


def check_law_b_stability(graph: _GraphLike, gains: LawBGains) -> NDArray[np.complex128]:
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


def leader_input_b(xi_cm: ArrayLike, ref: _RefLike, gains: LawBGains) -> FloatArray:
    """``u~_l = -k_cm sat(xi_cm - xi_cm^d, m_cm) + xi_cm^d'`` (m/s^2), ``(..., 2)``:
    :func:`coordinator.law.terms.leader_input_b`."""
    p, v, a = _arr(ref.pos_m), _arr(ref.vel_mps), _arr(ref.acc_mps2)
    return terms.leader_input_b(ARRAYS, _arr(xi_cm), p, v, a, gains)  # type: ignore[no-any-return]


class LawB:
    """The xi law for a whole swarm (vectorised; batch axes broadcast; tree solved in order), on
    the terms of :mod:`coordinator.law.terms`."""

    def __init__(
        self,
        graph: _GraphLike,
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
        self._nb = _Neighbours(self.lap)
        self.weights, self.slots_m = _slots(graph, formation)
        self.leader = int(graph.leader)
        self.parent = tuple(int(p) for p in graph.parent_tree())
        self.order = tree_order(self.parent)
        self.eigs = check_law_b_stability(graph, self.gains)

    def xi(self, pos_m: ArrayLike, vel_mps: ArrayLike) -> FloatArray:
        """``xi = v + kappa (x - s)`` (m/s)."""
        return terms.xi(_arr(vel_mps), _arr(pos_m), self.slots_m, self.gains.kappa)  # type: ignore[no-any-return]

    def _solve(
        self, x: FloatArray, v: FloatArray, ref: _RefLike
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

    def acc_cmd(self, pos_m: ArrayLike, vel_mps: ArrayLike, ref: _RefLike) -> FloatArray:
        """Only ``acc_cmd_mps2`` of :meth:`__call__` (same numbers; the offline hot path)."""
        return self._solve(_arr(pos_m), _arr(vel_mps), ref)[1]

    def __call__(self, pos_m: ArrayLike, vel_mps: ArrayLike, ref: _RefLike) -> LawOutput:
        x = _arr(pos_m)
        v = _arr(vel_mps)
        xi, acc, xi_dot = self._solve(x, v, ref)
        return LawOutput(
            acc_cmd_mps2=acc,
            tilt_cmd_rad=tilt_from_acc(acc, self.g_mps2),
            consensus_err_m=_lap_apply(self.lap, x - self.slots_m),
            xi=xi,
            xi_dot=xi_dot,
        )
