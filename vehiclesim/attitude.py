"""The vehicle's inner saturated loops: attitude (inner half of eqs. 11-12, eq. 4), altitude (3).

Roll and pitch, each a double integrator ``angle'' = tau`` (eq. 2)::

    tau = -sat(k_rate * rate, m_rate) - sat(k_angle * (angle - angle_d), m_angle)

This is the inner half of the paper's four-integrator law (11)-(12): the coordinator sends
``angle_d = (+-sat(k2 v) +- sat(k1 e)) / k3`` and, while ``sat(k3 .)`` is unsaturated, the two
forms are the same law (DESIGN.md, "The split of the paper's law across the wire").

Yaw, eq. (4), with the heading error wrapped to [-pi, pi) and an optional rate feed-forward::

    tau_yaw = -sat(k_yaw_rate (yaw_rate - yaw_rate_ff), m_yaw_rate)
              - sat(k_yaw wrap(yaw - yaw_d), m_yaw)

Altitude, eq. (3) in SI with z up (``up = -down``, ``vz_up = -vel_down``)::

    F = (g - sat(k_z_vel (vz_up - vz_up_d), m_z_vel) - sat(k_z_pos (up - up_d), m_z_pos))
        / (cos(roll) cos(pitch)),   F >= 0

so that the vertical acceleration ``F cos(roll) cos(pitch) - g`` is the separated-saturation
feedback of the altitude double integrator. The tilt compensation is capped at
``1 / _MIN_TILT_COS`` so the thrust stays finite when the vehicle is upset.

All functions are pure and vectorised over N vehicles (state ``(N, 15)``, see
:mod:`vehiclesim.dynamics`); desired values are scalars or ``(N,)`` arrays.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coordinator.law.frames import wrap_pi
from coordinator.law.saturation import sat
from vehiclesim.dynamics import ATT, DOWN, PITCH, RATE, ROLL, VEL
from vehiclesim.params import InnerLoopGains

FloatArray = NDArray[np.float64]

_MIN_TILT_COS = 0.2


def attitude_torque(
    state: ArrayLike,
    roll_d_rad: ArrayLike,
    pitch_d_rad: ArrayLike,
    yaw_d_rad: ArrayLike,
    gains: InnerLoopGains,
    yaw_rate_ff_radps: ArrayLike = 0.0,
) -> FloatArray:
    """Euler-angle acceleration command (N, 3) in rad/s^2 (roll, pitch, yaw); see module doc.

    ``|tau_roll|, |tau_pitch| <= m_rate + m_angle`` and ``|tau_yaw| <= m_yaw_rate + m_yaw``.
    """
    s = np.atleast_2d(np.asarray(state, dtype=float))
    n = s.shape[0]
    att = s[:, ATT]
    rate = s[:, RATE]
    tau = np.empty((n, 3))
    angle_d = np.empty((n, 2))
    angle_d[:, 0] = roll_d_rad
    angle_d[:, 1] = pitch_d_rad
    tau[:, 0:2] = -sat(gains.k_rate * rate[:, 0:2], gains.m_rate) - sat(
        gains.k_angle * (att[:, 0:2] - angle_d), gains.m_angle
    )
    yaw_err = wrap_pi(att[:, 2] - np.asarray(yaw_d_rad, dtype=float))
    tau[:, 2] = -sat(
        gains.k_yaw_rate * (rate[:, 2] - np.asarray(yaw_rate_ff_radps, dtype=float)),
        gains.m_yaw_rate,
    ) - sat(gains.k_yaw * yaw_err, gains.m_yaw)
    return tau


def altitude_thrust(
    state: ArrayLike,
    down_d_m: ArrayLike,
    gains: InnerLoopGains,
    g_mps2: float,
    vel_down_d_mps: ArrayLike = 0.0,
) -> FloatArray:
    """Specific thrust F (N,) in m/s^2 from eq. (3); see module doc.

    A NaN ``down_d_m`` drops the position term for that vehicle (pure vertical-velocity hold at
    ``vel_down_d_mps``). The result is ``>= 0``; the dynamics clip it to the thrust limit.
    """
    s = np.atleast_2d(np.asarray(state, dtype=float))
    up_err = np.asarray(down_d_m, dtype=float) - s[:, DOWN]  # up - up_d
    vz_err = np.asarray(vel_down_d_mps, dtype=float) - s[:, VEL.start + 2]  # vz_up - vz_up_d
    pos_term = sat(gains.k_z_pos * up_err, gains.m_z_pos)
    if np.isnan(pos_term).any():
        pos_term = np.where(np.isnan(pos_term), 0.0, pos_term)
    vertical = g_mps2 - sat(gains.k_z_vel * vz_err, gains.m_z_vel) - pos_term
    tilt_cos = np.maximum(np.cos(s[:, ROLL]) * np.cos(s[:, PITCH]), _MIN_TILT_COS)
    thrust: FloatArray = np.maximum(vertical / tilt_cos, 0.0)
    return thrust
