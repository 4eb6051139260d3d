"""The vehicle's own position/velocity controller (AUTO modes and SET_POSITION_TARGET_LOCAL_NED).

Per horizontal axis (north, east), a double integrator under separated saturations::

    a = -sat(k_xy_vel (v - v_d), m_xy_vel) - sat(k_xy_pos (p - p_d), m_xy_pos) + a_ff

The horizontal acceleration is turned into tilt targets for the current yaw. In the heading
frame, ``a_fwd = cos(yaw) a_n + sin(yaw) a_e`` and ``a_right = -sin(yaw) a_n + cos(yaw) a_e``; with
the vertical balanced (``F cos(roll) cos(pitch) = g``):

* ``model="zyx"``: ``a_fwd = -g tan(pitch)``, ``a_right = g tan(roll) / cos(pitch)``, so
  ``pitch_d = -atan(a_fwd / g)``, ``roll_d = atan(a_right cos(pitch_d) / g)``;
* ``model="paper"``: ``a_fwd = -g tan(pitch) / cos(roll)``, ``a_right = g tan(roll)``, so
  ``roll_d = atan(a_right / g)``, ``pitch_d = -atan(a_fwd cos(roll_d) / g)``;

each clipped to ``[-tilt_max_rad, tilt_max_rad]``. Thrust is eq. (3)
(:func:`vehiclesim.attitude.altitude_thrust`), clipped to ``[0, thrust_max_mps2]``.

Velocity-only targets: a NaN in ``pos_ned_d_m`` drops that axis's position term (hold the
velocity in ``vel_ned_d_mps``); a NaN velocity target counts as 0. Land is, e.g.,
``pos_d = (n, e, nan)``, ``vel_d = (0, 0, 0.5)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coordinator.law.saturation import sat
from vehiclesim.attitude import altitude_thrust, attitude_torque
from vehiclesim.dynamics import POS, VEL, YAW
from vehiclesim.params import InnerLoopGains, VehicleParams

FloatArray = NDArray[np.float64]


def horizontal_accel(
    state: ArrayLike,
    pos_ned_d_m: ArrayLike,
    vel_ned_d_mps: ArrayLike,
    gains: InnerLoopGains,
    acc_ned_ff_mps2: ArrayLike | None = None,
) -> FloatArray:
    """Desired horizontal acceleration (N, 2) in NED (north, east), m/s^2; see module doc."""
    s = np.atleast_2d(np.asarray(state, dtype=float))
    n = s.shape[0]
    pos_d = np.broadcast_to(np.asarray(pos_ned_d_m, dtype=float), (n, 3))[:, 0:2]
    vel_d = np.broadcast_to(np.asarray(vel_ned_d_mps, dtype=float), (n, 3))[:, 0:2]
    vel_term = sat(gains.k_xy_vel * (s[:, VEL][:, 0:2] - np.nan_to_num(vel_d)), gains.m_xy_vel)
    pos_term = sat(gains.k_xy_pos * (s[:, POS][:, 0:2] - pos_d), gains.m_xy_pos)
    acc = -vel_term - np.nan_to_num(pos_term)
    if acc_ned_ff_mps2 is not None:
        acc = acc + np.broadcast_to(np.asarray(acc_ned_ff_mps2, dtype=float), (n, 3))[:, 0:2]
    return acc


def tilt_for_accel(
    acc_ne_mps2: ArrayLike, yaw_rad: ArrayLike, gains: InnerLoopGains, params: VehicleParams
) -> tuple[FloatArray, FloatArray]:
    """(roll_d, pitch_d) in rad, each within ``tilt_max_rad``, for a horizontal acceleration."""
    acc = np.atleast_2d(np.asarray(acc_ne_mps2, dtype=float))
    yaw = np.asarray(yaw_rad, dtype=float)
    cy, sy = np.cos(yaw), np.sin(yaw)
    a_fwd = cy * acc[:, 0] + sy * acc[:, 1]
    a_right = -sy * acc[:, 0] + cy * acc[:, 1]
    g, lim = params.g_mps2, gains.tilt_max_rad
    if params.model == "zyx":
        pitch = np.clip(-np.arctan(a_fwd / g), -lim, lim)
        roll = np.clip(np.arctan(a_right * np.cos(pitch) / g), -lim, lim)
    else:
        roll = np.clip(np.arctan(a_right / g), -lim, lim)
        pitch = np.clip(-np.arctan(a_fwd * np.cos(roll) / g), -lim, lim)
    return roll, pitch


def position_hold(
    state: ArrayLike,
    pos_ned_d_m: ArrayLike,
    vel_ned_d_mps: ArrayLike,
    yaw_d_rad: ArrayLike,
    gains: InnerLoopGains,
    params: VehicleParams,
    acc_ned_ff_mps2: ArrayLike | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(roll_d_rad, pitch_d_rad, thrust_mps2), each (N,), towards a position/velocity target.

    ``pos_ned_d_m``, ``vel_ned_d_mps``: (N, 3) or (3,), NaN position = velocity-only on that
    axis. The tilt is mapped for the vehicle's current yaw; ``yaw_d_rad`` is not used by the
    mapping (it goes to :func:`vehiclesim.attitude.attitude_torque`, see
    :func:`position_control`) and is accepted so a setpoint is passed whole.
    """
    del yaw_d_rad
    s = np.atleast_2d(np.asarray(state, dtype=float))
    n = s.shape[0]
    acc = horizontal_accel(s, pos_ned_d_m, vel_ned_d_mps, gains, acc_ned_ff_mps2)
    roll_d, pitch_d = tilt_for_accel(acc, s[:, YAW], gains, params)
    pos_d = np.broadcast_to(np.asarray(pos_ned_d_m, dtype=float), (n, 3))
    vel_d = np.broadcast_to(np.asarray(vel_ned_d_mps, dtype=float), (n, 3))
    thrust = altitude_thrust(s, pos_d[:, 2], gains, params.g_mps2, np.nan_to_num(vel_d[:, 2]))
    return roll_d, pitch_d, np.minimum(thrust, params.thrust_max_mps2)


def position_control(
    state: ArrayLike,
    pos_ned_d_m: ArrayLike,
    vel_ned_d_mps: ArrayLike,
    yaw_d_rad: ArrayLike,
    gains: InnerLoopGains,
    params: VehicleParams,
    acc_ned_ff_mps2: ArrayLike | None = None,
    yaw_rate_ff_radps: ArrayLike = 0.0,
) -> tuple[FloatArray, FloatArray]:
    """The whole vehicle-side loop: (thrust_mps2 (N,), ang_acc_cmd_radps2 (N, 3)) for ``step``."""
    roll_d, pitch_d, thrust = position_hold(
        state, pos_ned_d_m, vel_ned_d_mps, yaw_d_rad, gains, params, acc_ned_ff_mps2
    )
    tau = attitude_torque(state, roll_d, pitch_d, yaw_d_rad, gains, yaw_rate_ff_radps)
    return thrust, tau
