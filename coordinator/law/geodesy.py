"""Geodesy: one swarm frame from every vehicle's own local frame (WGS-84, local tangent planes).

Why
---
Each autopilot reports LOCAL_POSITION_NED about its *own* origin (PX4: the EKF origin, set where
it stood at boot; ArduPilot: the EKF origin, set once GPS is good). Vehicles that stand apart on a
field therefore report positions in different frames. The swarm flies in one frame: the swarm
frame, a north-east-down frame at one geodetic point (the swarm origin: configured, or vehicle 1's
own origin). A vehicle's origin is known from GPS_GLOBAL_ORIGIN (or HOME_POSITION, whose local
x, y, z place home in the local frame).

The maths
---------
WGS-84 ellipsoid: ``a = 6378137 m``, ``f = 1 / 298.257223563``, ``e^2 = f (2 - f)``. A geodetic
point (latitude phi, longitude lambda, height h above the ellipsoid) in Earth-centred,
Earth-fixed coordinates (ECEF), with the prime-vertical radius ``N = a / sqrt(1 - e^2 sin^2 phi)``::

    X = (N + h) cos phi cos lambda,  Y = (N + h) cos phi sin lambda,  Z = (N (1 - e^2) + h) sin phi

The local tangent plane (NED) at an origin o is ECEF translated to o and rotated by::

    C(o) = [[-sin phi cos lambda, -sin phi sin lambda,  cos phi],     # north
            [-sin lambda,          cos lambda,          0      ],     # east
            [-cos phi cos lambda, -cos phi sin lambda, -sin phi]]     # down

    ned = C(o) (ecef(p) - ecef(o))

a rigid map: distances and angles in a tangent-plane frame are exact. A vehicle whose local frame
is the tangent plane at its origin o_i maps into the swarm frame (tangent plane at s) by::

    p_swarm = t_i + R_i p_local,   t_i = C(s) (ecef(o_i) - ecef(s)),   R_i = C(s) C(o_i)^T
    v_swarm = R_i v_local

(:func:`transform_between`; :meth:`FrameTransform.pos_to_local` is its inverse, for every position
sent to the vehicle). The inverse ECEF -> geodetic is Bowring's iteration (:func:`ecef_to_geodetic`,
below 1e-9 m after 3 iterations near the ground).

Vertical
--------
With ``vertical = "own_origin"`` (the default) the down axis of the swarm frame is each vehicle's
own local down (height above its own origin), and only the north and east rows of the map above
are used: GPS heights of two origins differ by metres even on flat ground (a receiver's vertical
error), and taking off or holding an altitude about a wrong origin height risks the ground.
``vertical = "swarm"`` applies the full map (origins' heights trusted: RTK, surveyed points).

Errors of the approximation (state them when you trust a figure)
---------------------------------------------------------------
- The swarm frame itself: exact (rigid transform of ECEF); ``ned_to_geodetic`` round trips below
  1e-6 m within 10 km.
- A vehicle's local frame is taken as the tangent plane at its origin. Autopilots project
  differently: PX4 maps lat/lon to local x, y with an azimuthal equidistant projection on a sphere
  of radius 6371 km, z from altitude; ArduPilot scales lat/lon differences flat (radius
  6378.1 km). So a point at distance ``d`` from its own origin differs from the tangent plane by
  ``d^2 / (2 R)`` vertically (0.8 mm at 100 m, 7.8 cm at 1 km, 0.7 m at 3 km; only with
  ``vertical = "swarm"``) and horizontally by the scale of the autopilot's sphere against the
  WGS-84 radii of curvature: up to 0.3 % of ``d`` (east at 47 deg latitude for PX4: 3 cm at 10 m,
  3 m at 1 km), plus terms of order ``d^3 / R^2`` (below 1 mm within 3 km). For two vehicles
  flying close together the common part cancels: the error between them is about 0.3 % of the
  distance between their *origins* (1.5 cm for origins 5 m apart, 30 cm for 100 m).
- The tilt between the tangent planes at origins ``D`` apart is ``D / R`` (8e-7 rad at 5 m,
  5e-4 rad at 3 km): included in ``R_i``.
- What no conversion removes: the origins' own GPS errors (1-3 m horizontally without RTK). With
  GPS origins the formation is only as good as the receivers; a shared RTK base or motion capture
  is ``kind = "shared_local"``.

Pure numpy and the standard library (the law's layer): no I/O, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

WGS84_A_M = 6_378_137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
WGS84_B_M = WGS84_A_M * (1.0 - WGS84_F)
_EP2 = WGS84_E2 / (1.0 - WGS84_E2)  # second eccentricity squared

FRAME_KINDS = ("global_origin", "shared_local")
VERTICAL_MODES = ("own_origin", "swarm")

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Geodetic:
    """A WGS-84 point: latitude and longitude (degrees), height (m; the autopilots' AMSL altitude
    is used as the height: the geoid offset is common to points a few km apart)."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    @classmethod
    def from_e7(cls, lat_e7: int, lon_e7: int, alt_mm: int) -> Geodetic:
        """From MAVLink's integer fields (degE7, degE7, mm)."""
        return cls(lat_e7 * 1e-7, lon_e7 * 1e-7, alt_mm * 1e-3)

    def is_valid(self) -> bool:
        return (
            math.isfinite(self.lat_deg + self.lon_deg + self.alt_m)
            and -90.0 <= self.lat_deg <= 90.0
            and -180.0 <= self.lon_deg <= 180.0
        )


def geodetic_to_ecef(lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike) -> FloatArray:
    """ECEF ``(..., 3)`` (m) of geodetic points (see the module docstring)."""
    phi, lam = np.radians(lat_deg), np.radians(lon_deg)
    h = np.asarray(alt_m, dtype=float)
    s, c = np.sin(phi), np.cos(phi)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * s * s)
    return np.stack(
        [(n + h) * c * np.cos(lam), (n + h) * c * np.sin(lam), (n * (1.0 - WGS84_E2) + h) * s],
        axis=-1,
    )


def ecef_to_geodetic(xyz: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(lat_deg, lon_deg, alt_m) of ECEF points ``(..., 3)``: Bowring's iteration (3 rounds)."""
    p = np.asarray(xyz, dtype=float)
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    r = np.hypot(x, y)
    lam = np.arctan2(y, x)
    beta = np.arctan2(z, (1.0 - WGS84_F) * r)  # reduced latitude, first guess
    for _ in range(3):
        sb, cb = np.sin(beta), np.cos(beta)
        phi = np.arctan2(z + _EP2 * WGS84_B_M * sb**3, r - WGS84_E2 * WGS84_A_M * cb**3)
        beta = np.arctan2((1.0 - WGS84_F) * np.sin(phi), np.cos(phi))
    s, c = np.sin(phi), np.cos(phi)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * s * s)
    # height, well conditioned at every latitude
    h = r * c + z * s - WGS84_A_M * WGS84_A_M / n
    return np.degrees(phi), np.degrees(lam), h


def ned_rotation(lat_deg: float, lon_deg: float) -> FloatArray:
    """``C(o)``: the (3, 3) rotation from ECEF axes to the NED axes at (lat, lon)."""
    phi, lam = math.radians(lat_deg), math.radians(lon_deg)
    sp, cp, sl, cl = math.sin(phi), math.cos(phi), math.sin(lam), math.cos(lam)
    return np.array(
        [[-sp * cl, -sp * sl, cp], [-sl, cl, 0.0], [-cp * cl, -cp * sl, -sp]], dtype=float
    )


def geodetic_to_ned(
    lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike, origin: Geodetic
) -> FloatArray:
    """NED ``(..., 3)`` (m) in the tangent plane at ``origin`` of geodetic points."""
    d = geodetic_to_ecef(lat_deg, lon_deg, alt_m) - geodetic_to_ecef(
        origin.lat_deg, origin.lon_deg, origin.alt_m
    )
    return d @ ned_rotation(origin.lat_deg, origin.lon_deg).T


def ned_to_geodetic(
    ned_m: ArrayLike, origin: Geodetic
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(lat_deg, lon_deg, alt_m) of NED points ``(..., 3)`` in the tangent plane at ``origin``."""
    e0 = geodetic_to_ecef(origin.lat_deg, origin.lon_deg, origin.alt_m)
    xyz = np.asarray(ned_m, dtype=float) @ ned_rotation(origin.lat_deg, origin.lon_deg) + e0
    return ecef_to_geodetic(xyz)


def offset_ned_m(point: Geodetic, origin: Geodetic) -> Vec3:
    """``point`` in the tangent plane at ``origin`` (m, NED), as a plain tuple."""
    n, e, d = geodetic_to_ned(point.lat_deg, point.lon_deg, point.alt_m, origin).tolist()
    return (n, e, d)


def shift(origin: Geodetic, ned_m: ArrayLike) -> Geodetic:
    """The geodetic point at ``ned_m`` in the tangent plane at ``origin``."""
    lat, lon, alt = ned_to_geodetic(ned_m, origin)
    return Geodetic(float(lat), float(lon), float(alt))


@dataclass(frozen=True)
class FrameTransform:
    """A vehicle's local NED frame -> the swarm frame: ``p = t + R l`` (see the module docstring).

    ``rot`` is ``R`` as 3 rows, ``t_ned_m`` is ``t``; with ``vertical == "own_origin"`` the down
    component is the local down itself. Plain tuples and scalar arithmetic: it runs on every
    LOCAL_POSITION_NED (50 Hz per vehicle).
    """

    rot: tuple[Vec3, Vec3, Vec3] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    t_ned_m: Vec3 = (0.0, 0.0, 0.0)
    vertical: str = "own_origin"

    def pos_to_swarm(self, x: float, y: float, z: float) -> Vec3:
        (a, b, c), (d, e, f), (g, h, i) = self.rot
        tn, te, td = self.t_ned_m
        down = z if self.vertical == "own_origin" else td + g * x + h * y + i * z
        return (tn + a * x + b * y + c * z, te + d * x + e * y + f * z, down)

    def vel_to_swarm(self, vx: float, vy: float, vz: float) -> Vec3:
        (a, b, c), (d, e, f), (g, h, i) = self.rot
        down = vz if self.vertical == "own_origin" else g * vx + h * vy + i * vz
        return (a * vx + b * vy + c * vz, d * vx + e * vy + f * vz, down)

    def pos_to_local(self, n: float, e: float, d: float) -> Vec3:
        """The inverse of :meth:`pos_to_swarm` (for positions sent to the vehicle)."""
        r = np.array(self.rot)
        dp = np.array([n, e, d]) - np.array(self.t_ned_m)
        if self.vertical != "own_origin":
            x, y, z = (r.T @ dp).tolist()
            return (x, y, z)
        # local down = d; solve the north and east rows for the local x, y
        rhs = dp[:2] - r[:2, 2] * d
        x, y = np.linalg.solve(r[:2, :2], rhs).tolist()
        return (x, y, d)

    def vel_to_local(self, vn: float, ve: float, vd: float) -> Vec3:
        r = np.array(self.rot)
        if self.vertical != "own_origin":
            x, y, z = (r.T @ np.array([vn, ve, vd])).tolist()
            return (x, y, z)
        x, y = np.linalg.solve(r[:2, :2], np.array([vn, ve]) - r[:2, 2] * vd).tolist()
        return (x, y, vd)


IDENTITY = FrameTransform()


def transform_between(
    vehicle_origin: Geodetic, swarm_origin: Geodetic, vertical: str = "own_origin"
) -> FrameTransform:
    """The map from the tangent plane at ``vehicle_origin`` to the one at ``swarm_origin``."""
    if vertical not in VERTICAL_MODES:
        raise ValueError(f"vertical {vertical!r} is not one of {', '.join(VERTICAL_MODES)}")
    r = (
        ned_rotation(swarm_origin.lat_deg, swarm_origin.lon_deg)
        @ ned_rotation(vehicle_origin.lat_deg, vehicle_origin.lon_deg).T
    )
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = r.tolist()
    rows = ((r00, r01, r02), (r10, r11, r12), (r20, r21, r22))
    return FrameTransform(rows, offset_ned_m(vehicle_origin, swarm_origin), vertical)


class SwarmFrame:
    """The swarm's one frame, shared by every vehicle link of a process.

    ``kind``: ``"global_origin"`` (every vehicle's local frame is mapped through its own origin)
    or ``"shared_local"`` (the vehicles really share one local frame: motion capture, an RTK base;
    positions are used as reported). ``origin``: the configured swarm origin, or None: then the
    first origin offered by the vehicle that :meth:`adopt` is called for (vehicle 1) becomes it.
    ``max_offset_m``: a vehicle origin farther than this (horizontally) from the swarm origin is
    refused (a wrong origin, not a field). ``vertical``: see the module docstring.
    """

    def __init__(
        self,
        kind: str = "global_origin",
        origin: Geodetic | None = None,
        vertical: str = "own_origin",
        max_offset_m: float = 5000.0,
    ) -> None:
        if kind not in FRAME_KINDS:
            raise ValueError(f"frame kind {kind!r} is not one of {', '.join(FRAME_KINDS)}")
        if vertical not in VERTICAL_MODES:
            raise ValueError(f"vertical {vertical!r} is not one of {', '.join(VERTICAL_MODES)}")
        self.kind = kind
        self.origin = origin
        self.origin_source = "configured" if origin is not None else ""
        self.vertical = vertical
        self.max_offset_m = max_offset_m

    @property
    def shared_local(self) -> bool:
        return self.kind == "shared_local"

    def adopt(self, origin: Geodetic, source: str) -> bool:
        """Make ``origin`` the swarm origin if none is set yet; True if it is (now) the origin."""
        if self.origin is None:
            self.origin = origin
            self.origin_source = source
        return self.origin == origin

    def transform_for(self, vehicle_origin: Geodetic) -> FrameTransform:
        """The transform of a vehicle with this origin (ValueError: too far, or no origin yet)."""
        if self.shared_local:
            return IDENTITY
        if self.origin is None:
            raise ValueError("the swarm origin is not known yet")
        xf = transform_between(vehicle_origin, self.origin, self.vertical)
        dist = math.hypot(xf.t_ned_m[0], xf.t_ned_m[1])
        if not dist <= self.max_offset_m:
            raise ValueError(
                f"origin {vehicle_origin.lat_deg:.7f}, {vehicle_origin.lon_deg:.7f} is "
                f"{dist:.0f} m from the swarm origin (more than {self.max_offset_m:g} m)"
            )
        return xf
