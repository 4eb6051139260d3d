"""MAVLink messages -> one typed, frozen :class:`VehicleState` per vehicle.

Frames and units (as on the wire, nothing converted to the paper's axes here)
------------------------------------------------------------------------------
- ``pos_ned_m``, ``vel_ned_mps``: LOCAL_POSITION_NED x, y, z / vx, vy, vz mapped into the swarm
  frame (:mod:`coordinator.law.geodesy`: ``t + R l`` through the vehicle's own origin), metres and
  m/s, NED; NaN until the vehicle's origin and the swarm origin are known (``origin_known``).
  With a ``shared_local`` frame (or no frame: a bare link) they are the local values as received.
- ``pos_local_ned_m``, ``vel_local_ned_mps``: LOCAL_POSITION_NED as received, about the vehicle's
  own EKF origin (its height above that origin is ``-pos_local_ned_m[2]``).
- ``velocity_source`` (:attr:`StateTracker.velocity_source`): ``"autopilot"`` (default): the
  horizontal ``vel_ned_mps`` is LOCAL_POSITION_NED vx, vy; ``"position"``: it is the derivative of
  the vehicle's own position (:class:`coordinator.link.posvel.PositionDerivative`, stepped on its
  ``time_boot_ms``). The local position is differentiated and the result mapped like a velocity
  (``R v``): the same derivative as the swarm-frame position's, since ``t + R l`` is affine, and
  continuous when the origin (``t``) is updated. The vertical velocity is always the autopilot's;
  ``vel_local_ned_mps`` stays as received.
- ``origin``: the vehicle's own origin (:class:`~coordinator.law.geodesy.Geodetic`, None unknown)
  from GPS_GLOBAL_ORIGIN, or else from HOME_POSITION (home's geodetic position less its local
  x, y, z); ``origin_known``: its positions are in the swarm frame; ``origin_status``: one line.
- ``euler_rad``: (roll, pitch, yaw) ZYX Euler angles of the FRD body in NED (ATTITUDE), rad.
- ``rates_radps``: body rates (p, q, r) about FRD axes (ATTITUDE rollspeed...), rad/s.
- ``q_wxyz``: FRD -> NED quaternion from ATTITUDE_QUATERNION while it is at least as recent
  (time_boot_ms) as the latest ATTITUDE, else built from the Euler angles of ATTITUDE (so a
  quaternion stream turned off never leaves a stale attitude behind).
- ``time_boot_ms``: the vehicle's clock of the latest ATTITUDE/LOCAL_POSITION_NED;
  ``t_attitude_s``, ``t_position_s``, ``t_heartbeat_s``: local ``time.monotonic()`` receive times
  (``nan`` before the first one). With a ``stamp`` (:attr:`StateTracker.stamp`, the runtime's
  vehicle time base: :mod:`coordinator.runtime.vehicleclock`) ``t_attitude_s`` and
  ``t_position_s`` are instead the vehicle's own ``time_boot_ms`` mapped to the runtime clock;
  ``t_heartbeat_s`` (link liveness) stays on the wall clock.
- ``armed``, ``mode``: from HEARTBEAT (base_mode bit 128; mode named by the profile's decoder).
- ``landed_state``: EXTENDED_SYS_STATE's MAV_LANDED_STATE (0 undefined, 1 on ground, 2 in air,
  3 takeoff, 4 landing). ``battery_v``/``battery_pct``: SYS_STATUS (nan / -1 unknown).
- ``sensors_enabled``, ``sensors_health``: SYS_STATUS ``onboard_control_sensors_enabled`` and
  ``_health`` (MAV_SYS_STATUS_SENSOR bits; -1 unknown), what :mod:`coordinator.link.sensorwatch`
  watches in flight.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import cast

from coordinator.law import geodesy
from coordinator.law.frames import euler_to_q_wxyz
from coordinator.link.posvel import DEFAULT_TAU_S, VELOCITY_SOURCES, PositionDerivative
from mavcodec.messages import MAVLinkMessage

log = logging.getLogger(__name__)

NAN = float("nan")
_NAN3 = (NAN, NAN, NAN)
Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class VehicleState:
    """A snapshot of one vehicle (see the module docstring for frames and units)."""

    system_id: int = 0
    autopilot: int = -1
    vehicle_type: int = -1
    pos_ned_m: Vec3 = (NAN, NAN, NAN)
    vel_ned_mps: Vec3 = (NAN, NAN, NAN)
    euler_rad: Vec3 = (NAN, NAN, NAN)
    rates_radps: Vec3 = (NAN, NAN, NAN)
    q_wxyz: tuple[float, float, float, float] = (NAN, NAN, NAN, NAN)
    armed: bool = False
    base_mode: int = 0
    custom_mode: int = 0
    mode: str = "UNKNOWN"
    system_status: int = 0
    landed_state: int = 0
    battery_v: float = NAN
    battery_pct: int = -1
    sensors_enabled: int = -1
    sensors_health: int = -1
    time_boot_ms: int = 0
    t_attitude_s: float = NAN
    t_position_s: float = NAN
    t_heartbeat_s: float = NAN
    pos_local_ned_m: Vec3 = (NAN, NAN, NAN)
    vel_local_ned_mps: Vec3 = (NAN, NAN, NAN)
    origin: geodesy.Geodetic | None = None
    origin_known: bool = False
    origin_status: str = "no origin yet"

    @property
    def has_position(self) -> bool:
        return not math.isnan(self.t_position_s)

    @property
    def has_attitude(self) -> bool:
        return not math.isnan(self.t_attitude_s)


#: seconds after the first heartbeat without GPS_GLOBAL_ORIGIN before HOME_POSITION stands in
HOME_FALLBACK_S = 3.0
#: a home-derived origin is replaced only by one farther than this (m): smaller moves are noise
HOME_ORIGIN_JUMP_M = 1.0

_DEFAULTS: dict[str, object] = {f.name: f.default for f in fields(VehicleState)}


class StateTracker:
    """Folds messages from one system id into the latest :class:`VehicleState`.

    ``mode_name(custom_mode, base_mode) -> str`` names modes (the profile's decoder). :meth:`fold`
    stores the fields (cheap, on every message); :attr:`state` builds the frozen snapshot lazily,
    once per change, so a 50-100 Hz stream does not pay a dataclass construction per message.
    """

    def __init__(
        self,
        system_id: int,
        mode_name: Callable[[int, int], str] | None = None,
        frame: geodesy.SwarmFrame | None = None,
        adopt_origin: bool = False,
        adopt_at_ned_m: Vec3 = (0.0, 0.0, 0.0),
        velocity_source: str = "autopilot",
        velocity_tau_s: float = DEFAULT_TAU_S,
    ) -> None:
        if velocity_source not in VELOCITY_SOURCES:
            raise ValueError(
                f"velocity_source must be one of {VELOCITY_SOURCES}, got {velocity_source!r}"
            )
        self.system_id = system_id
        #: where the horizontal velocity comes from (see the module docstring)
        self.velocity_source = velocity_source
        self._deriv = PositionDerivative(velocity_tau_s) if velocity_source == "position" else None
        self.mode_name = mode_name or (lambda custom, base: str(custom))
        self._f: dict[str, object] = {"system_id": system_id}
        #: the swarm frame (shared by the process's links); None or shared_local: identity
        self.frame = frame
        #: this vehicle's origin becomes the swarm origin when none is configured (vehicle 1)
        self.adopt_origin = adopt_origin
        #: where this vehicle's origin is in the swarm frame when it gives the swarm origin (the
        #: swarm file's initial_pos_ned_m of vehicle 1; north and east are used)
        self.adopt_at_ned_m = adopt_at_ned_m
        self._xf: geodesy.FrameTransform | None = None
        self._origin_from_gps_origin = False
        self._home_origin: geodesy.Geodetic | None = None
        self._t_first_heartbeat_s = math.inf
        if frame is None or frame.shared_local:
            self._xf = geodesy.IDENTITY
            self._f["origin_known"] = True
            self._f["origin_status"] = "shared local frame" if frame else "own local frame"
        self._snapshot: VehicleState | None = None
        self._have_quaternion = False
        self._q_time_ms = -1  # time_boot_ms of the latest ATTITUDE_QUATERNION / ATTITUDE
        self._att_time_ms = -1
        #: ``stamp(time_boot_ms, t_s) -> s``: the time stamp of ATTITUDE and LOCAL_POSITION_NED
        #: from the vehicle's own clock (None: the receive time ``t_s``)
        self.stamp: Callable[[int, float], float] | None = None
        self._handlers: dict[str, Callable[[MAVLinkMessage, float], None]] = {
            "ATTITUDE": self._attitude,
            "ATTITUDE_QUATERNION": self._attitude_quaternion,
            "LOCAL_POSITION_NED": self._local_position,
            "HEARTBEAT": self._heartbeat,
            "EXTENDED_SYS_STATE": self._extended_sys_state,
            "SYS_STATUS": self._sys_status,
            "GPS_GLOBAL_ORIGIN": self._gps_global_origin,
            "HOME_POSITION": self._home_position,
        }

    @property
    def state(self) -> VehicleState:
        s = self._snapshot
        if s is None:
            f = self._f
            if "euler_rad" in f and (
                not self._have_quaternion or self._q_time_ms < self._att_time_ms
            ):
                f["q_wxyz"] = euler_to_q_wxyz(*f["euler_rad"])  # type: ignore[misc]
            # the frozen dataclass without its __init__ (20 keyword arguments, 50-100 times a
            # second per vehicle): defaults, then the fields received
            s = object.__new__(VehicleState)
            d = s.__dict__
            d.update(_DEFAULTS)
            d.update(f)
            self._snapshot = s
        return s

    def telemetry_times(self) -> tuple[float, float]:
        """``(t_position_s, t_attitude_s)`` of the newest LOCAL_POSITION_NED and attitude (NaN:
        none yet), without building a snapshot (read once per datagram by the agent group)."""
        f = self._f
        return f.get("t_position_s", NAN), f.get("t_attitude_s", NAN)  # type: ignore[return-value]

    def time_boot_ms(self) -> int:
        """The vehicle's ``time_boot_ms`` of its newest ATTITUDE/LOCAL_POSITION_NED (0: none)."""
        return self._f.get("time_boot_ms", 0)  # type: ignore[return-value]

    def fold(self, mtype: str, msg: MAVLinkMessage, t_s: float) -> bool:
        """Fold one message of type ``mtype`` (the caller has it already) received at monotonic
        time ``t_s``; False if not a state message."""
        h = self._handlers.get(mtype)
        if h is None:
            return False
        h(msg, t_s)
        self._snapshot = None
        return True

    def _attitude(self, m: MAVLinkMessage, t_s: float) -> None:
        f = self._f
        f["euler_rad"] = (m.roll, m.pitch, m.yaw)
        f["rates_radps"] = (m.rollspeed, m.pitchspeed, m.yawspeed)
        f["time_boot_ms"] = self._att_time_ms = m.time_boot_ms
        f["t_attitude_s"] = t_s if self.stamp is None else self.stamp(m.time_boot_ms, t_s)

    def _attitude_quaternion(self, m: MAVLinkMessage, t_s: float) -> None:
        self._have_quaternion = True
        self._q_time_ms = m.time_boot_ms
        f = self._f
        f["q_wxyz"] = (m.q1, m.q2, m.q3, m.q4)
        f["rates_radps"] = (m.rollspeed, m.pitchspeed, m.yawspeed)
        if "t_attitude_s" not in f:
            f["t_attitude_s"] = t_s if self.stamp is None else self.stamp(m.time_boot_ms, t_s)

    @property
    def transform(self) -> geodesy.FrameTransform | None:
        """Local -> swarm frame map (None: not known yet)."""
        return self._xf

    def _local_position(self, m: MAVLinkMessage, t_s: float) -> None:
        f = self._f
        xf = self._xf
        if xf is None and self._origin_ready():
            xf = self._xf
        x, y, z, vx, vy, vz = m.x, m.y, m.z, m.vx, m.vy, m.vz
        f["pos_local_ned_m"] = (x, y, z)
        f["vel_local_ned_mps"] = (vx, vy, vz)
        if self._deriv is not None:  # velocity_source "position": d/dt of the local position
            vx, vy = self._deriv.update(m.time_boot_ms * 1e-3, x, y, vx, vy)
        if xf is geodesy.IDENTITY:
            f["pos_ned_m"] = (x, y, z)
            f["vel_ned_mps"] = (vx, vy, vz)
        elif xf is not None:
            f["pos_ned_m"] = xf.pos_to_swarm(x, y, z)
            f["vel_ned_mps"] = xf.vel_to_swarm(vx, vy, vz)
        else:  # no (longer a) usable origin: no position in the swarm frame, never a stale one
            f["pos_ned_m"] = f["vel_ned_mps"] = _NAN3
        f["time_boot_ms"] = m.time_boot_ms
        f["t_position_s"] = t_s if self.stamp is None else self.stamp(m.time_boot_ms, t_s)

    def _heartbeat(self, m: MAVLinkMessage, t_s: float) -> None:
        f = self._f
        f["autopilot"] = m.autopilot
        f["vehicle_type"] = m.type
        f["armed"] = bool(m.base_mode & 128)
        f["base_mode"] = m.base_mode
        f["custom_mode"] = m.custom_mode
        f["mode"] = self.mode_name(m.custom_mode, m.base_mode)
        f["system_status"] = m.system_status
        f["t_heartbeat_s"] = t_s
        if "origin" not in f:
            self._t_first_heartbeat_s = min(self._t_first_heartbeat_s, t_s)
            self._try_home_fallback(t_s)

    def _extended_sys_state(self, m: MAVLinkMessage, t_s: float) -> None:
        self._f["landed_state"] = m.landed_state

    def _sys_status(self, m: MAVLinkMessage, t_s: float) -> None:
        v = m.voltage_battery
        self._f["battery_v"] = NAN if v in (0, 0xFFFF) else v / 1000.0
        self._f["battery_pct"] = m.battery_remaining
        self._f["sensors_enabled"] = int(m.onboard_control_sensors_enabled)
        self._f["sensors_health"] = int(m.onboard_control_sensors_health)

    # ---- origins -----------------------------------------------------------------------
    def _gps_global_origin(self, m: MAVLinkMessage, t_s: float) -> None:
        self._origin_from_gps_origin = True
        self._set_origin(geodesy.Geodetic.from_e7(m.latitude, m.longitude, m.altitude))

    def _home_position(self, m: MAVLinkMessage, t_s: float) -> None:
        """Home less its local x, y, z stands in for the origin when no GPS_GLOBAL_ORIGIN came
        within :data:`HOME_FALLBACK_S` of the first heartbeat (PX4 streams HOME_POSITION at
        0.5 Hz, and answers GPS_GLOBAL_ORIGIN only on request). The two differ by noise (1-3 cm
        on PX4 SITL, home being re-set at arming), so once taken it is kept unless a later home
        puts the origin more than :data:`HOME_ORIGIN_JUMP_M` away."""
        if self._origin_from_gps_origin:
            return  # GPS_GLOBAL_ORIGIN is the origin itself; home only stands in for it
        home = geodesy.Geodetic.from_e7(m.latitude, m.longitude, m.altitude)
        if not home.is_valid() or (m.latitude == 0 and m.longitude == 0):
            return
        x, y, z = float(m.x), float(m.y), float(m.z)
        if not all(map(math.isfinite, (x, y, z))):
            return
        origin = geodesy.shift(home, (-x, -y, -z))
        current = self._f.get("origin")
        if isinstance(current, geodesy.Geodetic):
            jump = math.hypot(*geodesy.offset_ned_m(origin, current)[:2])
            if jump > HOME_ORIGIN_JUMP_M:
                self._set_origin(origin)
            return
        self._home_origin = origin
        self._try_home_fallback(t_s)

    def _try_home_fallback(self, t_s: float) -> None:
        if (
            self._home_origin is not None
            and not self._origin_from_gps_origin
            and "origin" not in self._f
            and t_s - self._t_first_heartbeat_s >= HOME_FALLBACK_S
        ):
            self._set_origin(self._home_origin)

    def _set_origin(self, origin: geodesy.Geodetic) -> None:
        f = self._f
        if not origin.is_valid() or (origin.lat_deg == 0.0 and origin.lon_deg == 0.0):
            f["origin_status"] = "origin invalid (0, 0 or out of range)"
            return
        old = f.get("origin")
        if old == origin:
            return
        f["origin"] = origin
        if self.frame is None or self.frame.shared_local:
            return
        if old is not None and self._xf is not None:
            log.warning("system %d: its origin moved (%s -> %s)", self.system_id, old, origin)
        self._xf = None
        f["origin_known"] = False
        self._origin_ready()

    def _origin_ready(self) -> bool:
        """Build the transform once both origins are known; True when it is."""
        f = self._f
        frame = self.frame
        origin = f.get("origin")
        if frame is None or not isinstance(origin, geodesy.Geodetic):
            return False
        if frame.origin is None and self.adopt_origin:
            n, e, _ = self.adopt_at_ned_m
            swarm_origin = geodesy.shift(origin, (-n, -e, 0.0)) if n or e else origin
            frame.adopt(swarm_origin, f"vehicle system {self.system_id}'s origin")
        if frame.origin is None:
            f["origin_status"] = "waiting for the swarm origin (vehicle 1's)"
            return False
        try:
            xf = frame.transform_for(origin)
        except ValueError as exc:
            if f.get("origin_status") != str(exc):
                log.warning("system %d: %s", self.system_id, exc)
            f["origin_status"] = str(exc)
            return False
        self._xf = xf
        local = f.get("pos_local_ned_m")
        if local is not None:  # origin_known implies a position: map the last one at once
            f["pos_ned_m"] = xf.pos_to_swarm(*cast(Vec3, local))
            f["vel_ned_mps"] = xf.vel_to_swarm(*cast(Vec3, f["vel_local_ned_mps"]))
        n, e, d = xf.t_ned_m
        f["origin_known"] = True
        f["origin_status"] = f"origin {n:+.2f} m N {e:+.2f} m E {-d:+.2f} m up of the swarm's"
        self._snapshot = None
        return True
