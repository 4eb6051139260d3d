"""The fleet's controllers on arrays: what each vehicle flies, and its thrust and torque.

:class:`Commands` holds every vehicle's controller command, one row each, copied from
:meth:`vehiclesim.autopilot.Autopilot.command` when the autopilot is dirty.
:func:`thrust_and_torque` turns the commands and the (N, 15) state (:mod:`vehiclesim.dynamics`)
into the collective thrust (N,) in m/s^2 and the Euler-angle acceleration command (N, 3) in
rad/s^2 that :func:`vehiclesim.dynamics.step` integrates, by the command's
:class:`~vehiclesim.autopilot_types.CtrlKind`:

- IDLE: level attitude at the current yaw, no thrust;
- ATTITUDE: the Euler target through :func:`vehiclesim.attitude.attitude_torque` (with the yaw-rate
  feed-forward), thrust ``thrust_norm * thrust_max_mps2``;
- RATES: the body-rate loop alone, ``tau = -sat(k_rate (rate - rate_d), m_rate)`` (yaw with
  ``k_yaw_rate``, ``m_yaw_rate``), thrust as ATTITUDE;
- CLIMB: the Euler target, thrust from ArduPilot's climb rate through
  :func:`vehiclesim.attitude.altitude_thrust` (a pure vertical-velocity loop);
- POSITION: roll, pitch and thrust from :func:`vehiclesim.position.position_hold` (NaN in the
  unused position axes), yaw to ``yaw_d``.

The targets pass the inner-loop model (:class:`vehiclesim.inner.InnerLoopState`: delays and the
thrust lag) before the attitude law; a disarmed vehicle has no thrust. Pure numpy.
"""

from __future__ import annotations

import numpy as np

from vehiclesim import dynamics
from vehiclesim.attitude import altitude_thrust, attitude_torque
from vehiclesim.autopilot_types import Command, CtrlKind
from vehiclesim.dynamics import FloatArray
from vehiclesim.inner import InnerLoopState
from vehiclesim.params import InnerLoopGains, VehicleParams
from vehiclesim.position import position_hold


class Commands:
    """The controller command of N vehicles: the fields of
    :class:`~vehiclesim.autopilot_types.Command` as arrays (``yaw_d`` is the current yaw where the
    command keeps it)."""

    def __init__(self, start_ned_m: FloatArray) -> None:
        n = len(start_ned_m)
        self.kind = np.zeros(n, dtype=np.int8)
        self.euler_d = np.zeros((n, 3))
        self.rates_d = np.zeros((n, 3))
        self.yaw_ff = np.zeros(n)
        self.thrust_norm = np.zeros(n)
        self.climb_up = np.zeros(n)
        self.pos_d = start_ned_m.copy()
        self.pos_used = np.zeros((n, 3), dtype=bool)
        self.vel_d = np.zeros((n, 3))
        self.yaw_d = np.zeros(n)

    def set(self, i: int, c: Command, yaw_now: float) -> None:
        """Row ``i`` from the command ``c``; ``yaw_now`` (rad) stands in for a kept yaw."""
        self.kind[i] = int(c.kind)
        self.euler_d[i] = c.euler_rad
        self.rates_d[i] = c.rates_radps
        self.yaw_ff[i] = c.yaw_rate_ff_radps
        self.thrust_norm[i] = c.thrust_norm
        self.climb_up[i] = c.climb_up_mps
        self.pos_d[i] = c.pos_ned_m
        self.pos_used[i] = c.pos_used
        self.vel_d[i] = c.vel_ned_mps
        self.yaw_d[i] = yaw_now if c.yaw_rad is None else c.yaw_rad


def thrust_and_torque(
    s: FloatArray,
    c: Commands,
    armed: np.ndarray,
    g: InnerLoopGains,
    vp: VehicleParams,
    inner_loop_state: InnerLoopState,
) -> tuple[FloatArray, FloatArray]:
    """(thrust (N,) m/s^2, Euler-angle acceleration command (N, 3) rad/s^2) of the commands ``c``
    in the state ``s`` (see the module docstring); advances ``inner_loop_state`` one step."""
    kind = c.kind
    roll_d = c.euler_d[:, 0].copy()
    pitch_d = c.euler_d[:, 1].copy()
    yaw_d = np.where(kind == CtrlKind.POSITION, c.yaw_d, c.euler_d[:, 2])
    idle = kind == CtrlKind.IDLE
    yaw_d = np.where(idle, s[:, dynamics.YAW], yaw_d)
    roll_d[idle] = 0.0
    pitch_d[idle] = 0.0
    thrust = c.thrust_norm * vp.thrust_max_mps2
    thrust[idle] = 0.0
    posm = kind == CtrlKind.POSITION
    if posm.any():
        pos_d = np.where(c.pos_used, c.pos_d, np.nan)
        r, p, f = position_hold(s, pos_d, c.vel_d, c.yaw_d, g, vp)
        roll_d = np.where(posm, r, roll_d)
        pitch_d = np.where(posm, p, pitch_d)
        thrust = np.where(posm, f, thrust)
    climb = kind == CtrlKind.CLIMB
    if climb.any():  # ArduPilot's thrust as a climb rate: a pure vertical-velocity loop
        nan_down = np.full(len(s), np.nan)
        f = altitude_thrust(s, nan_down, g, vp.g_mps2, -c.climb_up)
        thrust = np.where(climb, f, thrust)
    if not inner_loop_state.passthrough:
        roll_d, pitch_d, yaw_d, thrust = inner_loop_state.step(roll_d, pitch_d, yaw_d, thrust)
    tau = attitude_torque(s, roll_d, pitch_d, yaw_d, g, c.yaw_ff)
    rates = kind == CtrlKind.RATES
    if rates.any():
        rate_err = s[:, dynamics.RATE] - c.rates_d
        tau_r = np.empty_like(tau)
        tau_r[:, :2] = -np.clip(g.k_rate * rate_err[:, :2], -g.m_rate, g.m_rate)
        tau_r[:, 2] = -np.clip(g.k_yaw_rate * rate_err[:, 2], -g.m_yaw_rate, g.m_yaw_rate)
        tau = np.where(rates[:, None], tau_r, tau)
    thrust = np.where(armed, thrust, 0.0)
    return thrust, tau
