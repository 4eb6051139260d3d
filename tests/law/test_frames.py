"""Frames: NED <-> paper axes, angle wrapping, quaternion <-> ZYX Euler, rotation matrices."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coordinator.law.frames import (
    euler_to_quat_wxyz,
    ned_to_paper,
    paper_to_ned,
    quat_wxyz_to_euler,
    rotation_ned_from_frd,
    wrap_pi,
)

finite = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False, allow_infinity=False)
roll = st.floats(min_value=-math.pi + 1e-6, max_value=math.pi - 1e-6)
pitch = st.floats(min_value=-math.pi / 2 + 1e-3, max_value=math.pi / 2 - 1e-3)  # non-singular
yaw = st.floats(min_value=-math.pi + 1e-6, max_value=math.pi - 1e-6)
any_angle = st.floats(min_value=-20.0, max_value=20.0)


def quat_mul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product, wxyz."""
    w1, x1, y1, z1 = p
    w2, x2, y2, z2 = q
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def rotate_by_quat(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """q v q* for a unit quaternion."""
    conj = q * np.array([1.0, -1.0, -1.0, -1.0])
    return quat_mul(quat_mul(q, np.concatenate([[0.0], v])), conj)[1:]


def axis_rotation(axis: int, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r = np.eye(3)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r


@settings(max_examples=200, deadline=None)
@given(v=st.lists(finite, min_size=3, max_size=3))
def test_ned_to_paper_flips_down_and_is_an_involution(v: list[float]) -> None:
    x = np.array(v)
    p = ned_to_paper(x)
    assert np.array_equal(p, [x[0], x[1], -x[2]])
    assert np.array_equal(ned_to_paper(p), x)
    assert paper_to_ned is ned_to_paper


def test_ned_to_paper_on_stacks() -> None:
    arr = np.arange(12.0).reshape(4, 3)
    out = ned_to_paper(arr)
    assert out.shape == (4, 3) and np.array_equal(out[:, 2], -arr[:, 2])
    assert np.array_equal(out[:, :2], arr[:, :2])


@settings(max_examples=300, deadline=None)
@given(a=any_angle)
def test_wrap_pi_range_and_equivalence(a: float) -> None:
    w = float(wrap_pi(a))
    assert -math.pi <= w < math.pi
    k = (a - w) / (2 * math.pi)
    assert abs(k - round(k)) < 1e-9


def test_wrap_pi_values() -> None:
    assert wrap_pi(math.pi) == pytest.approx(-math.pi)
    assert wrap_pi(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_pi(-0.1) == pytest.approx(-0.1)


@settings(max_examples=400, deadline=None)
@given(r=roll, p=pitch, y=yaw)
def test_euler_quaternion_round_trip_and_unit_norm(r: float, p: float, y: float) -> None:
    q = euler_to_quat_wxyz(r, p, y)
    assert q.shape == (4,)
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-14)
    back = quat_wxyz_to_euler(q)
    # near |pitch| -> pi/2 roll and yaw lose precision like 1/cos(pitch)
    tol = 1e-12 / max(math.cos(p), 1e-3)
    assert abs(float(wrap_pi(back[0] - r))) < tol
    assert abs(back[1] - p) < tol
    assert abs(float(wrap_pi(back[2] - y))) < tol
    # -q is the same rotation
    assert np.allclose(quat_wxyz_to_euler(-q), back, atol=1e-9)


@settings(max_examples=300, deadline=None)
@given(r=roll, p=pitch, y=yaw, v=st.lists(finite, min_size=3, max_size=3))
def test_rotation_matrix_orthonormal_and_matches_quaternion(
    r: float, p: float, y: float, v: list[float]
) -> None:
    rot = rotation_ned_from_frd(r, p, y)
    assert np.allclose(rot.T @ rot, np.eye(3), atol=1e-14)
    assert np.linalg.det(rot) == pytest.approx(1.0, abs=1e-13)
    # ZYX: R = Rz(yaw) Ry(pitch) Rx(roll)
    expected = axis_rotation(2, y) @ axis_rotation(1, p) @ axis_rotation(0, r)
    assert np.allclose(rot, expected, atol=1e-14)
    vec = np.array(v)
    q = euler_to_quat_wxyz(r, p, y)
    scale = max(1.0, float(np.linalg.norm(vec)))
    assert np.allclose(rot @ vec, rotate_by_quat(q, vec), atol=1e-12 * scale)
    # and back: R^T undoes the quaternion rotation
    assert np.allclose(rot.T @ rotate_by_quat(q, vec), vec, atol=1e-12 * scale)


def test_frd_axes_in_ned_for_simple_attitudes() -> None:
    # yaw 90 deg: body forward points east
    assert rotation_ned_from_frd(0.0, 0.0, math.pi / 2) @ [1, 0, 0] == pytest.approx(
        [0, 1, 0], abs=1e-15
    )
    # pitch nose-up 30 deg: forward tilts up (negative down), thrust axis (-z body) tilts back
    rot = rotation_ned_from_frd(0.0, math.radians(30), 0.0)
    assert rot @ [1, 0, 0] == pytest.approx([math.cos(math.pi / 6), 0, -0.5])
    thrust_ned = rot @ [0, 0, -1]
    # the paper's model (1): nose-up pitch accelerates towards -x
    assert thrust_ned[0] < 0
    # roll right: thrust leans east (+y), as in y'' = F cos(theta) sin(phi)
    thrust_roll = rotation_ned_from_frd(math.radians(20), 0.0, 0.0) @ [0, 0, -1]
    assert thrust_roll[1] == pytest.approx(math.sin(math.radians(20)))
    assert ned_to_paper(thrust_roll)[2] == pytest.approx(math.cos(math.radians(20)))


def test_vectorised_shapes() -> None:
    rs = np.linspace(-0.5, 0.5, 7)
    q = euler_to_quat_wxyz(rs, 0.5 * rs, 2 * rs)
    assert q.shape == (7, 4)
    assert np.allclose(np.linalg.norm(q, axis=-1), 1.0)
    assert quat_wxyz_to_euler(q).shape == (7, 3)
    assert np.allclose(quat_wxyz_to_euler(q), np.column_stack([rs, 0.5 * rs, 2 * rs]))
    assert rotation_ned_from_frd(rs, rs, rs).shape == (7, 3, 3)
    assert np.allclose(quat_wxyz_to_euler(2.0 * q), quat_wxyz_to_euler(q))  # normalised


def test_gimbal_lock_pitch_is_clipped() -> None:
    q = euler_to_quat_wxyz(0.0, math.pi / 2, 0.0) * (1 + 1e-9)
    assert quat_wxyz_to_euler(q)[1] == pytest.approx(math.pi / 2, abs=1e-6)
