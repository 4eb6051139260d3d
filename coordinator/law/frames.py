"""Frames: MAVLink's NED/FRD on the wire, the paper's axes in the law, and attitude conversions.

The one conversion between frames in formup
-------------------------------------------
The paper's model (1) reads ``x'' = -F sin(theta)``, ``y'' = F cos(theta) sin(phi)``,
``z'' = F cos(theta) cos(phi) - 1``: pitching nose-up (theta > 0) accelerates towards -x, rolling
right (phi > 0) towards +y, and z is altitude. With MAVLink's FRD body frame and ZYX Euler angles
(roll phi, pitch theta, yaw psi) this is exactly the NED frame with the third axis flipped::

    paper (x, y, z) = (north, east, up) = (n, e, -d)

The angles are the same numbers in both (roll, pitch, yaw of the FRD body in NED). Velocities and
accelerations convert like positions. :func:`ned_to_paper` is its own inverse.

Quaternions are ``q_wxyz`` (Hamilton, scalar first), rotating FRD body vectors into NED, as in
MAVLink's ATTITUDE_QUATERNION and SET_ATTITUDE_TARGET; Euler angles are the ZYX (yaw, pitch, roll)
sequence of MAVLink's ATTITUDE.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coordinator.law.ops import ARRAYS, FLOATS, Ops

FloatArray = NDArray[np.float64]

_FLIP_DOWN = np.array([1.0, 1.0, -1.0])


def ned_to_paper(v_ned: ArrayLike) -> FloatArray:
    """(n, e, d) -> (x, y, z) = (n, e, -d) along the last axis; also paper -> NED."""
    out: FloatArray = np.asarray(v_ned, dtype=float) * _FLIP_DOWN
    return out


paper_to_ned = ned_to_paper


def wrap_pi(angle_rad: ArrayLike) -> FloatArray:
    """Wrap angles to [-pi, pi)."""
    a = np.asarray(angle_rad, dtype=float)
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def quat_wxyz(o: Ops, roll_rad: Any, pitch_rad: Any, yaw_rad: Any) -> tuple[Any, Any, Any, Any]:
    """ZYX Euler angles -> unit quaternion ``(w, x, y, z)`` as four values (floats or arrays, by
    ``o``): with half angles ``c* = cos(a/2)``, ``s* = sin(a/2)``,
    ``w = cr cp cy + sr sp sy``, ``x = sr cp cy - cr sp sy``, ``y = cr sp cy + sr cp sy``,
    ``z = cr cp sy - sr sp cy``."""
    hr, hp, hy = 0.5 * roll_rad, 0.5 * pitch_rad, 0.5 * yaw_rad
    cr, sr, cp, sp = o.cos(hr), o.sin(hr), o.cos(hp), o.sin(hp)
    cy, sy = o.cos(hy), o.sin(hy)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def euler_to_quat_wxyz(roll_rad: ArrayLike, pitch_rad: ArrayLike, yaw_rad: ArrayLike) -> FloatArray:
    """ZYX Euler angles -> unit quaternion [w, x, y, z] (shape ``(..., 4)``): :func:`quat_wxyz`."""
    r, p, y = (np.asarray(a, dtype=float) for a in (roll_rad, pitch_rad, yaw_rad))
    return np.stack(quat_wxyz(ARRAYS, r, p, y), axis=-1)


def euler_to_q_wxyz(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """:func:`quat_wxyz` on Python floats (a link converts every ATTITUDE it receives)."""
    return quat_wxyz(FLOATS, roll, pitch, yaw)


def quat_wxyz_to_euler(q_wxyz: ArrayLike) -> FloatArray:
    """Quaternion [w, x, y, z] (normalised here) -> ZYX Euler (roll, pitch, yaw), ``(..., 3)``.

    Pitch is clipped to [-pi/2, pi/2] at the gimbal-lock singularity.
    """
    q = np.asarray(q_wxyz, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def quat_wxyz_to_euler_scalar(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """:func:`quat_wxyz_to_euler` for one quaternion on Python floats (a simulated vehicle
    converts every incoming attitude target). Same normalisation, same formulas, same pitch
    clip."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(min(max(2.0 * (w * y - z * x), -1.0), 1.0))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def rotation_ned_from_frd(
    roll_rad: ArrayLike, pitch_rad: ArrayLike, yaw_rad: ArrayLike
) -> FloatArray:
    """Rotation matrices R = Rz(yaw) Ry(pitch) Rx(roll), shape ``(..., 3, 3)``: v_ned = R v_frd."""
    r, p, y = (np.asarray(a, dtype=float) for a in (roll_rad, pitch_rad, yaw_rad))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    row0 = np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], axis=-1)
    row1 = np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], axis=-1)
    row2 = np.stack([-sp, cp * sr, cp * cr], axis=-1)
    return np.stack([row0, row1, row2], axis=-2)
