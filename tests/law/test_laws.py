"""Law A (saturated, eqs 23-28 with the corrected sign) and law B (xi law, eqs 29-44)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coordinator.errors import GainError, GraphError
from coordinator.law import formation as F
from coordinator.law import topologies as G
from coordinator.law.gains import InnerLoop, LawAGains, LawBGains, check_law_a_stability
from coordinator.law.law_a import LawA, law_a_command, law_a_p
from coordinator.law.law_b import LawB, check_law_b_stability, leader_input_b
from coordinator.law.ops import FLOATS
from coordinator.law.reference import RefSample
from coordinator.law.terms import leader_pull_a

G0 = 9.81
REF0 = RefSample(np.zeros(2), np.zeros(2), np.zeros(2))
START = np.array([[0.0, 0.1], [-2.0, 0.5], [-2.0, -0.5]])


def _fly_linear_a(sign: float, seconds: float = 30.0) -> float:
    """Three vehicles, x'' = -g tan(theta), theta'' = inner torque on p/k3 (semi-implicit Euler,
    1 kHz); ``sign`` multiplies the consensus term (+1 corrected, -1 the paper's literal)."""
    law = LawA(G.directed_cycle(3), F.paper_triangle(1.0))
    inner, gains = law.inner, law.gains
    x, v = START.copy(), np.zeros((3, 2))
    ang, rate = np.zeros((3, 2)), np.zeros((3, 2))  # world-frame (pitch-like, roll-like) = p/k3
    dt = 1e-3
    for _ in range(int(seconds / dt)):
        e = sign * law.consensus_error(x, REF0)
        q = np.clip(law_a_p(e, v, gains) / inner.k_angle, -inner.tilt_max_rad, inner.tilt_max_rad)
        tau = -np.clip(inner.k_rate * rate, -60, 60) - np.clip(inner.k_angle * (ang - q), -40, 40)
        rate += dt * tau
        ang += dt * rate
        v += dt * (-G0 * np.tan(ang))
        x += dt * v
        if not np.all(np.isfinite(x)) or np.abs(x).max() > 1e3:
            return math.inf
    return float(np.abs(law.consensus_error(x, REF0)).max())


def test_literal_paper_sign_diverges_and_corrected_sign_converges() -> None:
    assert _fly_linear_a(+1.0) < 1e-3
    # the paper's sum_j (x_j - x_i): the disagreement (initially 1.7 m) grows past 10 m in 15 s
    # (linearly, not exponentially, once the saturations bound the tilt)
    assert _fly_linear_a(-1.0, seconds=15.0) > 10.0


def test_law_a_centroid_pull_is_k_cm_sat_over_leader_weight() -> None:
    law = LawA(G.chain(3), F.paper_triangle(1.0))
    slots = law.slots_m
    ref = RefSample(np.array([0.3, -5.0]), np.zeros(2), np.zeros(2))
    e = law.consensus_error(slots, ref)  # in formation at the origin: only the leader pulls
    expected = 3 * law.gains.k_cm * np.clip(ref.pos_m, -law.gains.m_cm, law.gains.m_cm)
    np.testing.assert_allclose(e[0], -expected)
    np.testing.assert_allclose(e[1:], 0.0, atol=1e-12)
    pull = [leader_pull_a(FLOATS, r, 0.0, law.gains, 1 / 3) for r in (0.3, -5.0)]
    np.testing.assert_allclose(pull, expected)


def test_law_a_acc_is_minus_g_tan_p_over_k3_on_both_axes() -> None:
    inner = InnerLoop()
    p = np.array([[6.4, -3.2]])
    acc, tilt = law_a_command(p, inner)
    np.testing.assert_allclose(tilt, [[0.1, 0.05]])  # pitch = p_x/k3, roll = -p_y/k3
    np.testing.assert_allclose(acc, [[-G0 * math.tan(0.1), G0 * math.tan(0.05)]])
    # x'' = -g tan(pitch) and y'' = g tan(roll) reproduce it
    assert acc[0, 0] == pytest.approx(-G0 * math.tan(tilt[0, 0]))
    assert acc[0, 1] == pytest.approx(G0 * math.tan(tilt[0, 1]))
    _, tilt_big = law_a_command(np.array([[1e3, -1e3]]), inner)
    np.testing.assert_allclose(np.abs(tilt_big), inner.tilt_max_rad)


def test_law_a_torque_form_matches_split_when_unsaturated() -> None:
    law = LawA(G.directed_cycle(3), F.paper_triangle(1.0))
    x, v = START * 0.1, np.full((3, 2), 0.05)
    ang, rate = np.full((3, 2), 0.01), np.full((3, 2), -0.02)  # (roll, pitch)
    tau = law.torque(x, v, ang, rate, np.zeros(3), REF0)
    out = law(x, v, REF0)
    pitch_d, roll_d = out.tilt_cmd_rad[:, 0], out.tilt_cmd_rad[:, 1]
    k3, k4 = law.inner.k_angle, law.inner.k_rate
    split_roll = -k4 * rate[:, 0] - k3 * (ang[:, 0] - roll_d)
    split_pitch = -k4 * rate[:, 1] - k3 * (ang[:, 1] - pitch_d)
    np.testing.assert_allclose(tau[:, 0], split_roll, atol=1e-12)
    np.testing.assert_allclose(tau[:, 1], split_pitch, atol=1e-12)


def test_gains_validation_names_the_field() -> None:
    with pytest.raises(GainError) as exc:
        LawAGains(k_pos=40.0).validate()  # (13 g/64)^2 = 3.97 < 2 * 40 g/64
    assert exc.value.gain == "k_vel"
    with pytest.raises(GainError) as exc:
        LawAGains(m_vel=7.0).validate()
    assert exc.value.gain == "m_vel"
    with pytest.raises(GainError, match="tilt_max"):
        LawAGains(m_vel=20.0).validate()
    with pytest.raises(GainError) as exc:
        LawBGains(gamma=-1.0).validate()
    assert exc.value.gain == "gamma"


def test_fourth_order_loop_hurwitz_check_with_complex_eigenvalues() -> None:
    gains, inner = LawAGains(), InnerLoop()
    cyc = np.linalg.eigvals(G.directed_cycle(3).laplacian())
    assert np.iscomplexobj(cyc) and np.abs(cyc.imag).max() > 0.8
    check_law_a_stability(gains, inner, cyc)
    # Routh: s^4 + 16 s^3 + 64 s^2 + 127.5 s + 38.3 lambda is stable only for lambda < ~11.6
    check_law_a_stability(gains, inner, [11.0])
    with pytest.raises(GainError, match="Laplacian eigenvalue"):
        check_law_a_stability(gains, inner, [12.5])
    with pytest.raises(GainError):
        LawA(G.complete(14), F.polygon(14, 3.0))


def test_law_b_disagreement_eigenvalues_and_refusal() -> None:
    for g in (G.chain(3), G.directed_cycle(3)):
        eig = check_law_b_stability(g, LawBGains())
        np.testing.assert_allclose(sorted(eig.real), [-1.5, -1.5, 0.0], atol=1e-9)

    class _Wrong:  # directed 4-cycle with a "tree" that follows links nobody listens to
        n, leader, name = 4, 0, "wrong-tree"

        def laplacian(self) -> np.ndarray:
            return G.directed_cycle(4).laplacian()

        def parent_tree(self) -> tuple[int, ...]:
            return (-1, 0, 1, 2)

    with pytest.raises(GraphError, match="unstable"):
        check_law_b_stability(_Wrong(), LawBGains())


def test_law_b_consensus_makes_every_xi_dot_equal_the_leader_input() -> None:
    """In consensus (x - s equal for all, same velocity) xi' = 1 u~ for any graph and tree."""
    for g in (G.chain(5), G.directed_cycle(5), G.random_connected(5, np.random.default_rng(3))):
        form = F.polygon(5, 2.0)
        law = LawB(g, form)
        x = law.slots_m + np.array([0.4, -0.2])
        v = np.tile([0.1, 0.05], (5, 1))
        ref = RefSample(np.array([1.0, 0.0]), np.array([0.2, 0.0]), np.array([0.0, 0.1]))
        out = law(x, v, ref)
        u_tilde = leader_input_b(law.weights @ out.xi, ref, law.gains)
        np.testing.assert_allclose(out.xi_dot, np.tile(u_tilde, (5, 1)), atol=1e-12)


def test_law_b_command_within_tilt_bound_and_batch_broadcasts() -> None:
    law = LawB(G.directed_cycle(3), F.paper_triangle(1.0))
    x = np.random.default_rng(0).normal(0, 50.0, (4, 3, 2))  # batch of 4, far away
    out = law(x, np.zeros_like(x), REF0)
    assert out.acc_cmd_mps2.shape == (4, 3, 2)
    assert np.linalg.norm(out.acc_cmd_mps2, axis=-1).max() <= G0 * math.tan(math.pi / 10) + 1e-12
    for b in range(4):
        np.testing.assert_allclose(
            law(x[b], np.zeros((3, 2)), REF0).acc_cmd_mps2, out.acc_cmd_mps2[b]
        )


def test_acc_cmd_is_the_call_s_command_bit_for_bit_and_bounds_stay_checked() -> None:
    rng = np.random.default_rng(4)
    g, form = G.chain(3), F.paper_triangle(1.0)
    ref = RefSample(np.array([0.4, -0.2]), np.array([0.3, 0.1]), np.array([0.0, 0.05]))
    x, v = rng.normal(0, 2.0, (5, 3, 2)), rng.normal(0, 1.0, (5, 3, 2))  # some saturate
    for law in (LawA(g, form), LawB(g, form)):
        assert np.array_equal(law.acc_cmd(x, v, ref), law(x, v, ref).acc_cmd_mps2)
    # the kernel's saturation keeps sat()'s refusal of a non-positive bound
    with pytest.raises(ValueError, match="must be positive"):
        law_a_p(np.ones(2), np.ones(2), LawAGains(m_pos=0.0))
    with pytest.raises(ValueError, match="must be positive"):
        leader_input_b(np.ones(2), ref, LawBGains(m_cm=-1.0))
