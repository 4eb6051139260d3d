"""The outer loop: acceleration command -> attitude target and normalised thrust."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coordinator.errors import GainError
from coordinator.law.frames import quat_wxyz_to_euler
from coordinator.law.outer import OuterGains, attitude_target

G0 = 9.81


def _target(acc, yaw=0.0, up=2.0, vz=0.0, up_d=2.0, roll=0.0, pitch=0.0, **kw):
    acc = np.atleast_2d(np.asarray(acc, dtype=float))
    n = acc.shape[0]
    return attitude_target(
        acc,
        np.full(n, yaw),
        np.full(n, up),
        np.full(n, vz),
        up_d,
        np.full(n, roll),
        np.full(n, pitch),
        **kw,
    )


def test_hover_is_thrust_one_level_attitude() -> None:
    t = _target([0.0, 0.0])
    assert t.thrust_norm[0] == pytest.approx(1.0)
    assert t.roll_rad[0] == 0.0 and t.pitch_rad[0] == 0.0
    np.testing.assert_allclose(t.q_wxyz, [[1, 0, 0, 0]], atol=1e-15)


def test_signs_and_inverse_of_the_zyx_model() -> None:
    t = _target([[1.0, 0.0], [0.0, 1.0], [0.8, -0.6]])
    assert t.pitch_rad[0] < 0 and t.roll_rad[0] == 0.0  # north: nose down
    assert t.roll_rad[1] > 0 and t.pitch_rad[1] == 0.0  # east: roll right
    r, p = t.roll_rad[2], t.pitch_rad[2]
    # ZYX body at yaw 0: a_n = -g tan(p), a_e = g tan(r)/cos(p) at constant altitude
    assert -G0 * math.tan(p) == pytest.approx(0.8)
    assert G0 * math.tan(r) / math.cos(p) == pytest.approx(-0.6)


def test_heading_rotation_and_held_yaw() -> None:
    yaw = math.pi / 2  # facing east: a northward command is a roll to the left
    t = _target([1.0, 0.0], yaw=yaw)
    assert t.pitch_rad[0] == pytest.approx(0.0, abs=1e-12)
    assert t.roll_rad[0] == pytest.approx(-math.atan(1.0 / G0))
    assert t.yaw_rad[0] == pytest.approx(yaw)
    np.testing.assert_allclose(np.linalg.norm(t.q_wxyz, axis=-1), 1.0)
    np.testing.assert_allclose(
        quat_wxyz_to_euler(t.q_wxyz)[0], [t.roll_rad[0], t.pitch_rad[0], yaw], atol=1e-12
    )


def test_tilt_and_thrust_bounds() -> None:
    g = OuterGains()
    t = _target([[50.0, -50.0]], up=-10.0, roll=1.2)  # (1 + 4/g)/cos(1.2) = 3.9 > 2
    assert abs(t.pitch_rad[0]) == pytest.approx(g.tilt_max_rad)
    assert abs(t.roll_rad[0]) <= g.tilt_max_rad
    assert t.thrust_norm[0] == pytest.approx(g.thrust_max_norm)  #
    assert _target([0.0, 0.0], up=100.0, vz=10.0).thrust_norm[0] == 0.0


def test_thrust_is_eq3_normalised_with_tilt_compensation() -> None:
    g = OuterGains()
    t = _target([0.0, 0.0], up=1.9, vz=0.1, roll=0.1, pitch=-0.2)
    u_z = -g.k_z_vel * 0.1 - g.k_z_pos * (1.9 - 2.0)
    assert t.thrust_norm[0] == pytest.approx((1 + u_z / G0) / (math.cos(0.1) * math.cos(0.2)))


def test_outer_gains_validation() -> None:
    OuterGains().validate()
    with pytest.raises(GainError) as exc:
        OuterGains(k_z_vel=1.0).validate()
    assert exc.value.gain == "k_z_vel"
    with pytest.raises(GainError) as exc:
        OuterGains(thrust_max_norm=0.9).validate()
    assert exc.value.gain == "thrust_max_norm"
