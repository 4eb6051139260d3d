"""MAVLink messages -> one typed, frozen :class:`VehicleState` per vehicle.

Frames and units (as on the wire, nothing converted to the paper's axes here)
------------------------------------------------------------------------------
- ``pos_ned_m``, ``vel_ned_mps``: LOCAL_POSITION_NED x, y, z / vx, vy, vz, local NED frame (z down)
  about the vehicle's EKF origin, metres and m/s.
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
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields

from coordinator.link.codec import MAVLinkMessage

NAN = float("nan")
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
    time_boot_ms: int = 0
    t_attitude_s: float = NAN
    t_position_s: float = NAN
    t_heartbeat_s: float = NAN

    @property
    def has_position(self) -> bool:
        return not math.isnan(self.t_position_s)

    @property
    def has_attitude(self) -> bool:
        return not math.isnan(self.t_attitude_s)


_DEFAULTS: dict[str, object] = {f.name: f.default for f in fields(VehicleState)}


def euler_to_q_wxyz(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """ZYX Euler (rad) -> unit quaternion [w, x, y, z] (scalar maths, as coordinator.law.frames)."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


class StateTracker:
    """Folds messages from one system id into the latest :class:`VehicleState`.

    ``mode_name(custom_mode, base_mode) -> str`` names modes (the profile's decoder). :meth:`fold`
    stores the fields (cheap, on every message); :attr:`state` builds the frozen snapshot lazily,
    once per change, so a 50-100 Hz stream does not pay a dataclass construction per message.
    """

    def __init__(self, system_id: int, mode_name: Callable[[int, int], str] | None = None) -> None:
        self.system_id = system_id
        self.mode_name = mode_name or (lambda custom, base: str(custom))
        self._f: dict[str, object] = {"system_id": system_id}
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

    def _local_position(self, m: MAVLinkMessage, t_s: float) -> None:
        f = self._f
        f["pos_ned_m"] = (m.x, m.y, m.z)
        f["vel_ned_mps"] = (m.vx, m.vy, m.vz)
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

    def _extended_sys_state(self, m: MAVLinkMessage, t_s: float) -> None:
        self._f["landed_state"] = m.landed_state

    def _sys_status(self, m: MAVLinkMessage, t_s: float) -> None:
        v = m.voltage_battery
        self._f["battery_v"] = NAN if v in (0, 0xFFFF) else v / 1000.0
        self._f["battery_pct"] = m.battery_remaining
