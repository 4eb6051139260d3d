r"""The coordinator's outer loop: a horizontal acceleration command -> an autopilot attitude target.

Input: each vehicle's desired horizontal acceleration ``acc`` (paper axes x north, y east, m/s^2,
from :class:`coordinator.law.law_a.LawA` or ``law_b.LawB``), its heading and its measured altitude
state.
Output: what SET_ATTITUDE_TARGET carries, roll/pitch/yaw targets, their ``q_wxyz`` (FRD -> NED) and
a normalised collective thrust (1 = hover).

Attitude. Rotate ``acc`` into the heading frame (forward, right) by the measured yaw
``psi``: ``a_fwd = cos(psi) a_x + sin(psi) a_y``, ``a_right = -sin(psi) a_x + cos(psi) a_y``. The
ZYX rigid body at constant altitude accelerates by ``a_fwd = -g tan(pitch)`` and
``a_right = g tan(roll) / cos(pitch)``, hence

    pitch_d = -atan(a_fwd / g),    roll_d = atan(a_right cos(pitch_d) / g),

each clipped to ``tilt_max``; the yaw target is the held heading ``yaw_d``.

Thrust. Eq. (3) in SI with ``z`` up: ``F = (g + u_z) / (cos(roll) cos(pitch))`` with
``u_z = -sat(k_z_vel vz_up, m_z_vel) - sat(k_z_pos (up - up_d), m_z_pos)`` on the measured angles;
normalised by the hover thrust ``g``: ``thrust_norm = (1 + u_z/g) / (cos(roll) cos(pitch))``,
clipped to ``[0, thrust_max_norm]``. A real autopilot's hover thrust scales it on the wire.

:func:`accel_xy` is :func:`tilt_xy`'s inverse: the acceleration a measured attitude gives (the
disturbance observer's model input, :func:`coordinator.law.terms.observe`).

:func:`tilt_xy` and :func:`thrust_of` are the one implementation, on floats or arrays
(:mod:`coordinator.law.ops`: the control kernel calls them per agent); :func:`tilt_targets`,
:func:`thrust_norm` and :func:`attitude_target` are their array forms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coordinator.errors import GainError
from coordinator.law.frames import quat_wxyz
from coordinator.law.ops import ARRAYS, Ops
from coordinator.law.saturation import check_pair

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class OuterGains:
    """Altitude loop (eq. 3 in SI, m/s^2 levels), tilt bound and thrust ceiling.

    k_z_vel 3 /s and k_z_pos 2 /s^2 meet condition (8) (9 >= 4) with m_z_vel 6 > m_z_pos 4 m/s^2;
    a climb then levels at ``m_z_pos / k_z_vel`` = 1.33 m/s. ``thrust_max_norm`` = 2 is twice hover
    (PX4's default hover thrust 0.5 of full scale).
    """

    k_z_vel: float = 3.0
    k_z_pos: float = 2.0
    m_z_vel: float = 6.0
    m_z_pos: float = 4.0
    tilt_max_rad: float = math.pi / 10
    thrust_max_norm: float = 2.0

    def validate(self) -> None:
        """GainError naming the field: condition (8), m_z_vel > m_z_pos, bounds in range."""
        check_pair(
            self.k_z_pos,
            self.k_z_vel,
            self.m_z_pos,
            self.m_z_vel,
            names=("k_z_pos", "k_z_vel", "m_z_pos", "m_z_vel"),
        )
        if not 0.0 < self.tilt_max_rad < math.pi / 2:
            raise GainError("tilt_max_rad", f"must be in (0, pi/2), got {self.tilt_max_rad!r}")
        if not self.thrust_max_norm > 1.0:
            raise GainError(
                "thrust_max_norm", f"must exceed hover (1.0), got {self.thrust_max_norm!r}"
            )


@dataclass(frozen=True)
class AttitudeTarget:
    """Attitude setpoints for N vehicles: angles (rad, ZYX of FRD in NED), q_wxyz (N, 4), thrust."""

    roll_rad: FloatArray
    pitch_rad: FloatArray
    yaw_rad: FloatArray
    thrust_norm: FloatArray
    q_wxyz: FloatArray


def tilt_xy(
    o: Ops, ax: Any, ay: Any, yaw_rad: Any, tilt_max_rad: float, g_mps2: float
) -> tuple[Any, Any]:
    """(roll_d, pitch_d) for ``acc = (ax, ay)`` (paper axes) at heading ``yaw_rad``, within the
    tilt bound (module docstring), on floats or arrays (by ``o``)."""
    c, s = o.cos(yaw_rad), o.sin(yaw_rad)
    a_fwd = c * ax + s * ay
    a_right = -s * ax + c * ay
    pitch = o.sat(-o.atan(a_fwd / g_mps2), tilt_max_rad)
    roll = o.sat(o.atan(a_right * o.cos(pitch) / g_mps2), tilt_max_rad)
    return roll, pitch


def accel_xy(o: Ops, roll_rad: Any, pitch_rad: Any, yaw_rad: Any, g_mps2: float) -> tuple[Any, Any]:
    """The horizontal acceleration (paper axes, m/s^2) that an attitude gives at constant
    altitude, the inverse of :func:`tilt_xy` inside its tilt bound (module docstring):
    ``a_fwd = -g tan(pitch)``, ``a_right = g tan(roll) / cos(pitch)``, rotated back from the
    heading frame,
    ``a_x = cos(psi) a_fwd - sin(psi) a_right``, ``a_y = sin(psi) a_fwd + cos(psi) a_right``."""
    c, s = o.cos(yaw_rad), o.sin(yaw_rad)
    a_fwd = -g_mps2 * o.tan(pitch_rad)
    a_right = g_mps2 * o.tan(roll_rad) / o.cos(pitch_rad)
    return c * a_fwd - s * a_right, s * a_fwd + c * a_right


def thrust_of(
    o: Ops,
    alt_up_m: Any,
    vz_up_mps: Any,
    alt_d_m: Any,
    roll_meas_rad: Any,
    pitch_meas_rad: Any,
    gains: OuterGains,
    g_mps2: float,
) -> Any:
    """Eq. (3) normalised so that 1 is hover, clipped to ``[0, thrust_max_norm]``:
    ``(1 + u_z/g) / (cos(roll) cos(pitch))`` with
    ``u_z = -sat(k_z_vel vz_up, m_z_vel) - sat(k_z_pos (up - up_d), m_z_pos)``."""
    u_z = -o.sat(gains.k_z_vel * vz_up_mps, gains.m_z_vel) - o.sat(
        gains.k_z_pos * (alt_up_m - alt_d_m), gains.m_z_pos
    )
    tilt = o.cos(roll_meas_rad) * o.cos(pitch_meas_rad)
    return o.clamp((1.0 + u_z / g_mps2) / tilt, 0.0, gains.thrust_max_norm)


def tilt_targets(
    acc_cmd_mps2: ArrayLike, yaw_rad: ArrayLike, tilt_max_rad: float, g_mps2: float = 9.81
) -> tuple[FloatArray, FloatArray]:
    """:func:`tilt_xy` for ``acc`` of shape ``(..., 2)``: (roll_d, pitch_d)."""
    a = np.asarray(acc_cmd_mps2, dtype=float)
    yaw = np.asarray(yaw_rad, dtype=float)
    roll_d, pitch_d = tilt_xy(ARRAYS, a[..., 0], a[..., 1], yaw, tilt_max_rad, g_mps2)
    return roll_d, pitch_d


def thrust_norm(
    alt_up_m: ArrayLike,
    vz_up_mps: ArrayLike,
    alt_d_m: ArrayLike,
    roll_meas_rad: ArrayLike,
    pitch_meas_rad: ArrayLike,
    gains: OuterGains,
    g_mps2: float = 9.81,
) -> FloatArray:
    """:func:`thrust_of` on arrays."""
    alt, vz, alt_d, roll, pitch = (
        np.asarray(v, dtype=float)
        for v in (alt_up_m, vz_up_mps, alt_d_m, roll_meas_rad, pitch_meas_rad)
    )
    out: FloatArray = thrust_of(ARRAYS, alt, vz, alt_d, roll, pitch, gains, g_mps2)
    return out


def attitude_target(
    acc_cmd_mps2: ArrayLike,
    yaw_rad: ArrayLike,
    alt_up_m: ArrayLike,
    vz_up_mps: ArrayLike,
    alt_d_m: ArrayLike,
    roll_meas_rad: ArrayLike,
    pitch_meas_rad: ArrayLike,
    gains: OuterGains | None = None,
    g_mps2: float = 9.81,
    yaw_d_rad: ArrayLike | None = None,
) -> AttitudeTarget:
    """The attitude target an autopilot receives (see the module docstring for the maths).

    ``yaw_rad`` is the measured heading used to rotate ``acc``; ``yaw_d_rad`` the held heading
    target (defaults to ``yaw_rad``).
    """
    gains = gains or OuterGains()
    roll, pitch = tilt_targets(acc_cmd_mps2, yaw_rad, gains.tilt_max_rad, g_mps2)
    yaw_d = np.broadcast_to(
        np.asarray(yaw_rad if yaw_d_rad is None else yaw_d_rad, dtype=float), roll.shape
    ).copy()
    thrust = thrust_norm(alt_up_m, vz_up_mps, alt_d_m, roll_meas_rad, pitch_meas_rad, gains, g_mps2)
    return AttitudeTarget(
        roll_rad=roll,
        pitch_rad=pitch,
        yaw_rad=yaw_d,
        thrust_norm=np.broadcast_to(thrust, roll.shape).copy(),
        q_wxyz=np.stack(quat_wxyz(ARRAYS, roll, pitch, yaw_d), axis=-1),
    )
