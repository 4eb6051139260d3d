r"""Law A, the paper's saturated law, for a whole swarm (vectorised; batch axes broadcast).

Notation and shapes as in :mod:`coordinator.law.swarm`; the gains, their conditions and the
Hurwitz check of the linearised loop are in :mod:`coordinator.law.gains`.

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
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from coordinator.law import terms
from coordinator.law.gains import G_MPS2, InnerLoop, LawAGains
from coordinator.law.ops import ARRAYS
from coordinator.law.saturation import sat, sat_array
from coordinator.law.swarm import (
    FloatArray,
    GraphLike,
    LawOutput,
    Neighbours,
    RefLike,
    as_float,
    centred_slots,
    pair_xy,
)


def law_a_p(consensus_err_m: ArrayLike, vel_mps: ArrayLike, gains: LawAGains) -> FloatArray:
    """Outer half ``p = sat(k_vel v, m_vel) + sat(k_pos e, m_pos)`` (rad/s^2), per paper axis,
    ``(..., 2)``: :func:`coordinator.law.terms.law_a_p`."""
    return terms.law_a_p(ARRAYS, as_float(consensus_err_m), as_float(vel_mps), gains)  # type: ignore[no-any-return]


def law_a_command(
    p: ArrayLike, inner: InnerLoop, g_mps2: float = G_MPS2
) -> tuple[FloatArray, FloatArray]:
    """``p`` -> (acc, tilt): tilt = (p_x/k3, -p_y/k3) clipped to tilt_max, acc = -g tan(p/k3)."""
    q = terms.law_a_q(ARRAYS, as_float(p), inner)
    return terms.law_a_acc(ARRAYS, q, g_mps2), pair_xy(q[..., 0], -q[..., 1])


def law_a_torque_feed(p: ArrayLike, yaw_rad: ArrayLike, inner: InnerLoop) -> FloatArray:
    """The ``+-p`` terms of the torque form, ``(..., 2)`` (roll, pitch) in rad/s^2.

    ``p`` (world axes) is clipped to ``k3 tilt_max`` (the bound both forms share) and rotated into
    the heading frame by yaw: ``p_fwd = cos(yaw) p_x + sin(yaw) p_y``,
    ``p_right = -sin(yaw) p_x + cos(yaw) p_y``; the result is ``(-p_right, +p_fwd)``.
    """
    pp = sat_array(as_float(p), inner.k_angle * inner.tilt_max_rad)
    yaw = as_float(yaw_rad)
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
    ang = as_float(angle_rad)
    rate = as_float(rate_radps)
    damp = -sat(inner.k_rate * rate, inner.m_rate) - sat(inner.k_angle * ang, inner.m_angle)
    return damp + law_a_torque_feed(p, yaw_rad, inner)


class LawA:
    """The paper's saturated law for a whole swarm (vectorised; batch axes broadcast), on the
    terms of :mod:`coordinator.law.terms`.

    Stateless: it evaluates the law without the integral action and the disturbance observer
    (``gains.k_int`` and ``gains.k_obs`` are not used here; the offline runner flies a swarm
    without them, on dynamics that need neither). Both live in the control kernel
    (:mod:`coordinator.law.kernel`), whose agents carry their states."""

    def __init__(
        self,
        graph: GraphLike,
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
        self._nb = Neighbours(self.lap)
        self.weights, self.slots_m = centred_slots(graph, formation)
        self.leader = int(graph.leader)
        self._w_leader = float(self.weights[self.leader])
        self.gains.validate(self.inner, g_mps2, np.linalg.eigvals(self.lap))

    def consensus_error(self, pos_m: ArrayLike, ref: RefLike) -> FloatArray:
        """``e = L (x - s)`` with the leader's row minus ``u_1`` (m), ``(..., N, 2)``."""
        x = as_float(pos_m)
        e = self._nb.differences(x - self.slots_m)
        x_cm = np.einsum("i,...ik->...k", self.weights, x)
        e[..., self.leader, :] -= terms.leader_pull_a(
            ARRAYS, as_float(ref.pos_m), x_cm, self.gains, self._w_leader
        )
        return e

    def p(self, pos_m: ArrayLike, vel_mps: ArrayLike, ref: RefLike) -> FloatArray:
        """Outer half ``p`` (rad/s^2) and nothing else."""
        return law_a_p(self.consensus_error(pos_m, ref), vel_mps, self.gains)

    def acc_cmd(self, pos_m: ArrayLike, vel_mps: ArrayLike, ref: RefLike) -> FloatArray:
        """Only ``acc_cmd_mps2`` of :meth:`__call__` (same numbers; the offline hot path)."""
        q = terms.law_a_q(ARRAYS, self.p(pos_m, vel_mps, ref), self.inner)
        return terms.law_a_acc(ARRAYS, q, self.g_mps2)  # type: ignore[no-any-return]

    def __call__(self, pos_m: ArrayLike, vel_mps: ArrayLike, ref: RefLike) -> LawOutput:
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
        ref: RefLike,
    ) -> FloatArray:
        """Full torque form (roll, pitch) in rad/s^2; see :func:`law_a_torque`."""
        return law_a_torque(self.p(pos_m, vel_mps, ref), angle_rad, rate_radps, yaw_rad, self.inner)
