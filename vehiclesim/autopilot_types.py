"""The simulated autopilot's vocabulary: the codes it answers with, what it accepts, what it flies.

MAVLink codes (MAV_RESULT, MAV_LANDED_STATE, MAV_SEVERITY) as plain ints; the decoded setpoints
that :class:`vehiclesim.handlers.Handlers` passes to :class:`vehiclesim.autopilot.Autopilot`
(angles in rad, rates in rad/s, thrust normalised 0..1, positions in m and velocities in m/s in
the fleet's NED world frame); the :class:`Command` the autopilot gives the fleet's controllers
(:mod:`vehiclesim.control`), tagged by :class:`CtrlKind`. Pure values: no numpy, no I/O.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
FORCE_MAGIC = 21196.0

# MAV_LANDED_STATE
LANDED_UNDEFINED, ON_GROUND, IN_AIR, TAKEOFF, LANDING = 0, 1, 2, 3, 4

# MAV_SEVERITY
SEV_CRITICAL, SEV_WARNING, SEV_NOTICE, SEV_INFO = 2, 4, 5, 6


class CtrlKind(enum.IntEnum):
    """Which controller the physics loop runs for a vehicle."""

    IDLE = 0  # zero thrust, level attitude loop
    ATTITUDE = 1  # euler target (+ yaw-rate feed-forward), thrust_norm * thrust_max
    RATES = 2  # body-rate target, thrust_norm * thrust_max
    CLIMB = 3  # euler target, climb-rate command (ArduPilot's thrust semantics)
    POSITION = 4  # position / velocity target (AUTO modes, SET_POSITION_TARGET_LOCAL_NED)


@dataclass(frozen=True)
class AttitudeSetpoint:
    """An accepted SET_ATTITUDE_TARGET, decoded (angles in rad, rates in rad/s)."""

    euler_rad: tuple[float, float, float] | None  # None: attitude ignored (rate control)
    rates_radps: tuple[float, float, float]
    rates_used: tuple[bool, bool, bool]
    thrust_norm: float | None  # None: thrust ignored


@dataclass(frozen=True)
class PositionSetpoint:
    """An accepted SET_POSITION_TARGET_LOCAL_NED (NED, m and m/s); None components are ignored."""

    pos_ned_m: tuple[float, float, float] | None
    vel_ned_mps: tuple[float, float, float] | None
    yaw_rad: float | None


@dataclass
class Command:
    """What the controllers fly now (read by the fleet)."""

    kind: CtrlKind = CtrlKind.IDLE
    euler_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rates_radps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rate_ff_radps: float = 0.0
    thrust_norm: float = 0.0
    climb_up_mps: float = 0.0
    pos_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pos_used: tuple[bool, bool, bool] = (False, False, False)
    vel_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rad: float | None = None  # None: keep the current yaw
