"""What flying one vehicle is told: its configuration (:class:`FlightConfig`), an attitude
target (:class:`AttitudeTarget`), and what the thrust means, with the online hover-thrust
estimate (:class:`HoverThrustEstimator`) that maps the law's thrust to the autopilot's.

Thrust semantics
----------------
The law commands ``thrust_norm``: collective thrust in units of the hover thrust (1 = hover,
i.e. vertical acceleration (thrust_norm cos(roll) cos(pitch) - 1) g). The profile maps it to the
autopilot's ``thrust`` field:

- PX4: raw normalised thrust, applied as is in OFFBOARD attitude mode (MPC_THR_HOVER is *not*
  applied), so ``thrust = thrust_norm * hover_thrust``. ``hover_thrust`` is configured; with
  ``estimate_hover`` it is refined online by :class:`HoverThrustEstimator` from the climb
  response (see there).
- ArduPilot, ``ardupilot_thrust = "raw"`` (default): GUID_OPTIONS bit 3 (8) is set and read back
  (PARAM read) before the mode switch; then thrust is raw collective and mapped as on PX4, with
  ``hover_thrust`` from the configuration or, when 0, from MOT_THST_HOVER.
- ArduPilot, ``ardupilot_thrust = "climb_rate"``: ArduPilot's default semantics, 0.5 holds
  altitude, ``t = 0.5 + climb_gain * (thrust_norm - 1)`` (approximate: a climb-rate command, not a
  thrust; the altitude loop of the law then acts through ArduPilot's own).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from pymavlink.dialects.v20 import common as mavlink

from coordinator.errors import ConfigError

G_MPS2 = 9.80665


@dataclass(frozen=True)
class FlightConfig:
    """How to fly one vehicle (see the module docstring for the thrust semantics)."""

    autopilot: Literal["auto", "px4", "ardupilot"] = "auto"
    hover_thrust: float = 0.5  # raw thrust at hover; 0 on ArduPilot raw: read MOT_THST_HOVER
    estimate_hover: bool = True
    stream_rate_hz: float = 50.0
    setpoint_rate_hz: float = 50.0
    prefeed_s: float = 0.3
    mode_timeout_s: float = 3.0
    ardupilot_thrust: Literal["raw", "climb_rate"] = "raw"
    climb_gain: float = 0.5
    takeoff_kp_per_m: float = 0.5
    takeoff_kd_s_per_m: float = 0.6
    takeoff_ki_per_m_s: float = 0.3
    #: wall seconds the take-off climb may take (``formup run --takeoff-timeout``)
    takeoff_timeout_s: float = 20.0
    #: wall seconds the vehicle may take to send its first HEARTBEAT (``--connect-timeout``)
    connect_timeout_s: float = 15.0
    streams_off: tuple[int, ...] = (
        mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET,
    )

    def __post_init__(self) -> None:
        if not 0.0 <= self.hover_thrust < 1.0:
            raise ConfigError("<input>", "hover_thrust", f"{self.hover_thrust} not in [0, 1)")
        if self.autopilot not in ("auto", "px4", "ardupilot"):
            raise ConfigError("<input>", "autopilot", f"unknown autopilot {self.autopilot!r}")
        if self.ardupilot_thrust not in ("raw", "climb_rate"):
            raise ConfigError("<input>", "ardupilot_thrust", f"{self.ardupilot_thrust!r}")
        if self.setpoint_rate_hz < 2.0:
            raise ConfigError("<input>", "setpoint_rate_hz", "must be >= 2 Hz (keep-alive)")


@dataclass(frozen=True)
class AttitudeTarget:
    """An attitude target: FRD -> NED quaternion, thrust in hover units, optional body rates."""

    q_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    thrust_norm: float = 0.0
    body_rates_radps: tuple[float, float, float] | None = None


class HoverThrustEstimator:
    """Online estimate of the raw thrust that hovers, from the climb response.

    Model: vertical acceleration ``a_up = g (T cos(roll) cos(pitch) / h - 1)`` for raw thrust T and
    hover thrust h, so each sample gives ``h_k = T cos(roll) cos(pitch) g / (g + a_up)``.
    ``a_up`` is the finite difference of the up velocity between samples. Samples are used only
    in flight (``airborne``), nearly level (cos tilt > 0.85), with 0.05 < T and |a_up| < 0.3 g;
    the estimate is low-passed with time constant ``tau_s`` and clamped to [h_min, h_max].
    """

    def __init__(
        self, initial: float, tau_s: float = 2.0, h_min: float = 0.1, h_max: float = 0.9
    ) -> None:
        self.hover_thrust = initial
        self.tau_s = tau_s
        self.h_min, self.h_max = h_min, h_max
        self._prev: tuple[float, float] | None = None  # (t_s, vel_up_mps)
        self.samples = 0

    def update(
        self, t_s: float, vel_up_mps: float, thrust_raw: float, cos_tilt: float, airborne: bool
    ) -> float:
        prev, self._prev = self._prev, (t_s, vel_up_mps)
        if prev is None or not airborne:
            return self.hover_thrust
        dt = t_s - prev[0]
        if not 0.005 < dt < 0.5:
            return self.hover_thrust
        a_up = (vel_up_mps - prev[1]) / dt
        if cos_tilt < 0.85 or thrust_raw <= 0.05 or abs(a_up) > 0.3 * G_MPS2:
            return self.hover_thrust
        h_k = thrust_raw * cos_tilt * G_MPS2 / (G_MPS2 + a_up)
        alpha = min(1.0, dt / self.tau_s)
        h = self.hover_thrust + alpha * (h_k - self.hover_thrust)
        self.hover_thrust = min(max(h, self.h_min), self.h_max)
        self.samples += 1
        return self.hover_thrust
