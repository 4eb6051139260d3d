"""Frozen vehicle parameters (SI units) and the gains of the vehicle's own saturated loops.

:class:`VehicleParams` describes the simulated airframe: gravity, which translational model to
integrate, the thrust limit and the optional disturbances (attitude actuator lag, linear drag,
constant wind, seeded acceleration noise), all off by default.

:class:`InnerLoopGains` holds the separated-saturation gains the vehicle applies itself: the inner
half of the paper's eqs. (11)-(12) for roll and pitch, eq. (4) for yaw, eq. (3) for altitude, and
the horizontal position loop of its AUTO modes (:mod:`vehiclesim.position`). Each loop is a double
integrator under ``u = -sigma_Mv(k_v x2) - sigma_Mp(k_p x1)``; :meth:`InnerLoopGains.validate`
checks condition (8) ``k_v**2 >= 2 k_p`` and ``M_v > M_p`` for every pair.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Literal

from coordinator.errors import ConfigError, GainError
from coordinator.law.saturation import check_pair

Model = Literal["paper", "zyx"]


@dataclass(frozen=True)
class VehicleParams:
    """The simulated airframe.

    ``model``:
      * ``"paper"`` -- eq. (1) literally in the heading frame (forward, right, up):
        ``a_f = -F sin(pitch)``, ``a_r = F cos(pitch) sin(roll)``,
        ``a_up = F cos(pitch) cos(roll) - g``, the horizontal part rotated into NED by yaw;
      * ``"zyx"`` -- rigid body, ``a_ned = R(roll, pitch, yaw) [0, 0, -F] + [0, 0, g]`` with
        ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (FRD -> NED).

    Both agree to second order in the angles at yaw 0. ``F`` is the specific thrust (m/s^2),
    clipped to ``[0, thrust_max_mps2]``; hover is ``F = g``, so a PX4-style normalised thrust is
    ``thrust_norm_px4 = F / thrust_max_mps2`` (0.5 at hover with the default limit).
    """

    g_mps2: float = 9.81
    model: Model = "zyx"
    thrust_max_mps2: float = 2 * 9.81
    attitude_lag_s: float = 0.0
    """First-order lag ``T`` on the angular acceleration: ``d(ang_acc)/dt = (cmd - ang_acc)/T``."""
    drag_per_s: float = 0.0
    """Linear drag ``-drag_per_s (v - wind)`` on the air-relative velocity (1/s)."""
    wind_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_noise_std_mps2: float = 0.0
    """Per-axis std of an acceleration noise held constant over each step (needs an rng)."""
    ground: bool = True
    """Ground plane at ``down = 0``: a vehicle never goes below it and rests there."""

    @property
    def hover_thrust_norm(self) -> float:
        """PX4-style normalised hover thrust ``g / thrust_max_mps2``."""
        return self.g_mps2 / self.thrust_max_mps2

    def validate(self) -> None:
        """Raise :class:`ConfigError` (path ``"<input>"``) naming the first bad field."""

        def bad(name: str, reason: str) -> ConfigError:
            return ConfigError("<input>", name, reason)

        if not (math.isfinite(self.g_mps2) and self.g_mps2 > 0):
            raise bad("g_mps2", f"must be positive, got {self.g_mps2!r}")
        if self.model not in ("paper", "zyx"):
            raise bad("model", f"must be 'paper' or 'zyx', got {self.model!r}")
        if not (math.isfinite(self.thrust_max_mps2) and self.thrust_max_mps2 > self.g_mps2):
            raise bad(
                "thrust_max_mps2",
                f"must exceed g_mps2 = {self.g_mps2:g} (else it cannot hover), "
                f"got {self.thrust_max_mps2!r}",
            )
        for name in ("attitude_lag_s", "drag_per_s", "accel_noise_std_mps2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise bad(name, f"must be a finite number >= 0, got {value!r}")
        if len(self.wind_ned_mps) != 3 or not all(math.isfinite(w) for w in self.wind_ned_mps):
            raise bad("wind_ned_mps", f"must be three finite numbers, got {self.wind_ned_mps!r}")


# (position gain, velocity gain, position level, velocity level) of each loop, by field name.
_PAIRS: tuple[tuple[str, str, str, str], ...] = (
    ("k_angle", "k_rate", "m_angle", "m_rate"),
    ("k_yaw", "k_yaw_rate", "m_yaw", "m_yaw_rate"),
    ("k_z_pos", "k_z_vel", "m_z_pos", "m_z_vel"),
    ("k_xy_pos", "k_xy_vel", "m_xy_pos", "m_xy_vel"),
)


@dataclass(frozen=True)
class InnerLoopGains:
    """The vehicle's own separated-saturation loops (SI units).

    Roll and pitch (inner half of eqs. 11-12), output an angular acceleration (rad/s^2)::

        tau = -sat(k_rate * rate, m_rate) - sat(k_angle * (angle - angle_d), m_angle)

    Yaw (eq. 4), ``tau_yaw = -sat(k_yaw_rate (r - r_d), m_yaw_rate) - sat(k_yaw wrap(psi - psi_d),
    m_yaw)``. Altitude (eq. 3), ``F cos(roll) cos(pitch) = g - sat(k_z_vel (vz - vz_d), m_z_vel)
    - sat(k_z_pos (z - z_d), m_z_pos)`` with z up (m/s^2 levels). Horizontal position (the AUTO
    modes), per axis ``a = -sat(k_xy_vel (v - v_d), m_xy_vel) - sat(k_xy_pos (p - p_d),
    m_xy_pos)`` (m/s^2), mapped to tilt targets within ``tilt_max_rad``. The cruise speeds are
    ``m_xy_pos / k_xy_vel`` and ``m_z_pos / k_z_vel`` (m/s).
    """

    k_rate: float = 16.0
    k_angle: float = 64.0
    m_rate: float = 60.0
    m_angle: float = 40.0
    k_yaw_rate: float = 8.0
    k_yaw: float = 16.0
    m_yaw_rate: float = 10.0
    m_yaw: float = 6.0
    k_z_vel: float = 3.0
    k_z_pos: float = 2.0
    m_z_vel: float = 6.0
    m_z_pos: float = 4.0
    tilt_max_rad: float = math.pi / 10
    k_xy_vel: float = 2.0
    k_xy_pos: float = 1.0
    m_xy_vel: float = 3.0
    m_xy_pos: float = 2.0

    def validate(self) -> None:
        """Raise :class:`GainError` naming the field that breaks a loop's stability condition.

        For every loop: all gains and levels positive and finite, condition (8)
        ``k_vel**2 >= 2 k_pos`` and ``m_vel > m_pos`` (via
        :func:`coordinator.law.saturation.check_pair`); ``0 < tilt_max_rad < pi/2``.
        """
        for names in _PAIRS:
            k_pos, k_vel, m_pos, m_vel = (float(getattr(self, n)) for n in names)
            check_pair(k_pos, k_vel, m_pos, m_vel, names=names)
        if not (0.0 < self.tilt_max_rad < math.pi / 2):
            raise GainError("tilt_max_rad", f"must lie in (0, pi/2), got {self.tilt_max_rad!r}")

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """The names of every gain (for configuration loaders that reject unknown keys)."""
        return tuple(f.name for f in fields(cls))
