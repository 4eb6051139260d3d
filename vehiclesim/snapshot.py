"""What the telemetry is built from: the fleet's state at one tick and each vehicle's status.

:class:`Snapshot` is the fleet's state at one tick as the messages need it (NED, SI units);
:class:`VehicleStatus` the autopilot facts of one vehicle (modes, armed, landed state, the last
attitude target).

Frames, as real autopilots report them
--------------------------------------
The fleet integrates in one world frame: the tangent plane (NED) at ``origin_*`` (WGS-84,
:mod:`coordinator.law.geodesy`). Each vehicle has its *own* local frame with its origin at its
start point (``home_ned_m[i]``, where it stood at boot, as PX4's and ArduPilot's EKF origins):
LOCAL_POSITION_NED is the world position less ``home_ned_m[i]``; GPS_GLOBAL_ORIGIN and
HOME_POSITION carry that start point's geodetic position (HOME_POSITION's x, y, z: home in the
local frame, zero); GLOBAL_POSITION_INT is the world position's geodetic position (its altitude
is the origin's less the down, ``relative_alt`` above home). The local frames are translations of
the world frame (not rotated by the ``D / R`` tilt between tangent planes ``D`` apart: 8e-7 rad
for starts 5 m apart).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink

from coordinator.law import geodesy
from vehiclesim import personality as pers


@dataclass
class Snapshot:
    """The fleet's state for telemetry at one tick (arrays over vehicles)."""

    time_s: float
    pos_ned_m: NDArray[np.float64]  # (N, 3) world frame (each vehicle's local: less home_ned_m)
    vel_ned_mps: NDArray[np.float64]  # (N, 3)
    euler_rad: NDArray[np.float64]  # (N, 3) roll, pitch, yaw
    body_rates_radps: NDArray[np.float64]  # (N, 3) p, q, r
    q_wxyz: NDArray[np.float64]  # (N, 4)
    home_ned_m: NDArray[np.float64]  # (N, 3) start points in the world frame: the local origins
    origin_lat_deg: float
    origin_lon_deg: float
    origin_alt_m: float
    battery_v: NDArray[np.float64]  # (N,)
    battery_a: NDArray[np.float64]  # (N,)
    battery_used_mah: NDArray[np.float64]  # (N,)
    battery_remaining: NDArray[np.float64]  # (N,) 0..1

    @property
    def origin(self) -> geodesy.Geodetic:
        """The world frame's origin."""
        return geodesy.Geodetic(self.origin_lat_deg, self.origin_lon_deg, self.origin_alt_m)

    def latlon_e7(self, ned: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
        """WGS-84 lat/lon (degE7) of world-frame NED positions (tangent plane at the origin)."""
        lat, lon, _ = geodesy.ned_to_geodetic(ned, self.origin)
        return np.round(lat * 1e7).astype(np.int64), np.round(lon * 1e7).astype(np.int64)

    def local_ned_m(self, rows: NDArray[np.intp] | int) -> NDArray[np.float64]:
        """Positions of vehicles ``rows`` in their own local frames (about their start)."""
        return self.pos_ned_m[rows] - self.home_ned_m[rows]

    def fix_e7(
        self, rows: NDArray[np.intp] | int, ned: NDArray[np.float64]
    ) -> tuple[NDArray, NDArray]:
        """GLOBAL_POSITION_INT's lat/lon (degE7) of vehicles ``rows`` at world positions ``ned``.

        The hot path (50 Hz per vehicle): each vehicle's own origin exactly
        (:func:`_origins`, cached), then its local displacement ``(n, e)`` by the WGS-84 radii
        of curvature there: ``lat = lat_i + n / (M_i + h)``, ``lon = lon_i + e / ((N_i + h)
        cos lat_i)``. Against the exact tangent-plane inverse this is off by about ``d^2 tan(lat)
        / (2 R)`` at a distance ``d`` from the vehicle's own origin (0.9 mm at 100 m, 8.6 cm at
        1 km).
        """
        lat_i, lon_i, m_i, n_i = _origins(
            self.origin_lat_deg, self.origin_lon_deg, self.origin_alt_m,
            self.home_ned_m.tobytes(), len(self.home_ned_m),
        )  # fmt: skip
        local = ned - self.home_ned_m[rows]
        lat = lat_i[rows] + np.degrees(local[..., 0] * m_i[rows])
        lon = lon_i[rows] + np.degrees(local[..., 1] * n_i[rows])
        return np.round(lat * 1e7).astype(np.int64), np.round(lon * 1e7).astype(np.int64)

    def vehicle_origin_e7(self, i: int) -> tuple[int, int, int]:
        """Vehicle ``i``'s own origin (its start point): lat, lon (degE7), altitude (mm)."""
        lat, lon = self.latlon_e7(self.home_ned_m[i])
        return int(lat), int(lon), round((self.origin_alt_m - self.home_ned_m[i, 2]) * 1000.0)


@functools.lru_cache(maxsize=8)
def _origins(
    lat0_deg: float, lon0_deg: float, alt0_m: float, home_bytes: bytes, n: int
) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Each vehicle's own origin (lat, lon, deg; exact WGS-84 from its start point in the world
    tangent plane) and its inverse radii of curvature (1 / (M + h) and 1 / ((N + h) cos lat),
    rad/m), cached on the world origin and the start points."""
    home = np.frombuffer(home_bytes, dtype=np.float64).reshape(n, 3)
    lat, lon, alt = geodesy.ned_to_geodetic(home, geodesy.Geodetic(lat0_deg, lon0_deg, alt0_m))
    s2 = np.sin(np.radians(lat)) ** 2
    w = np.sqrt(1.0 - geodesy.WGS84_E2 * s2)
    m = geodesy.WGS84_A_M * (1.0 - geodesy.WGS84_E2) / w**3 + alt
    nn = geodesy.WGS84_A_M / w + alt
    return lat, lon, 1.0 / m, 1.0 / (nn * np.cos(np.radians(lat)))


def body_rates(euler_rad: NDArray, euler_rate_radps: NDArray) -> NDArray:
    """FRD body rates (p, q, r) from ZYX Euler angles and their rates (rad/s)."""
    phi, th = euler_rad[:, 0], euler_rad[:, 1]
    dphi, dth, dpsi = euler_rate_radps[:, 0], euler_rate_radps[:, 1], euler_rate_radps[:, 2]
    sp, cp, st, ct = np.sin(phi), np.cos(phi), np.sin(th), np.cos(th)
    return np.stack(
        [dphi - st * dpsi, cp * dth + sp * ct * dpsi, -sp * dth + cp * ct * dpsi], axis=-1
    )


@dataclass
class VehicleStatus:
    """The autopilot facts the telemetry builders need for one vehicle."""

    autopilot: int = pers.MAV_AUTOPILOT_PX4
    base_mode: int = 1
    custom_mode: int = 0
    system_status: int = mavlink.MAV_STATE_STANDBY
    landed_state: int = 1
    armed: bool = False
    prearm_ok: bool = True
    #: SYS_STATUS sensor bits reported unhealthy (the SIM_SENSOR_FAIL parameter)
    sensors_failed: int = 0
    dropped: int = 0
    cells: int = 4
    attitude_target: tuple = (0, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0)
