"""Telemetry scheduling (vectorised over the fleet) and the telemetry message builders.

:class:`Schedule` holds, for N vehicles and the streamed message ids, the interval (s, inf =
off) and the next due time. Each physics tick :meth:`Schedule.due` returns the (N, M) boolean
table of the messages to send and advances their due times by one interval (re-anchored to now
when more than one interval late, so a stalled loop never bursts). A stream whose interval is
set is phase-aligned on another stream of the same vehicle running at an integer multiple or
divisor of its interval (:meth:`Schedule.set_interval`), so same-rate streams fall due on the
same ticks and leave in one datagram, as PX4 sends them.

:class:`Snapshot` is the fleet's state at one tick as the messages need it (NED, SI units).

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
:func:`build` makes one pymavlink message for vehicle ``i`` from a snapshot (the reference).
:func:`payloads` fills the wire payloads of one message for many vehicles at once (numpy) with
the same values; :func:`pack_due` packs every frame due in a tick into per-vehicle byte blocks
through :mod:`mavcodec.batch` (messages not in :data:`LAYOUTS` go through ``fallback``,
i.e. pymavlink). Both paths give the same bytes: integers are rounded as Python's ``round``
(half to even) and truncated as ``int``; a non-finite value in an integer field is sent as 0 by
the batch path where :func:`build` raises.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink

from coordinator.law import geodesy
from mavcodec import batch as bc
from vehiclesim import personality as pers

#: Message ids that can be streamed, in the column order of :class:`Schedule`.
STREAMED: tuple[int, ...] = (
    pers.MSG_HEARTBEAT,
    pers.MSG_SYS_STATUS,
    pers.MSG_EXTENDED_SYS_STATE,
    pers.MSG_ATTITUDE,
    pers.MSG_ATTITUDE_QUATERNION,
    pers.MSG_LOCAL_POSITION_NED,
    pers.MSG_GLOBAL_POSITION_INT,
    pers.MSG_HOME_POSITION,
    pers.MSG_BATTERY_STATUS,
    pers.MSG_ATTITUDE_TARGET,
)
COLUMN: dict[int, int] = {m: k for k, m in enumerate(STREAMED)}

MSG_GPS_GLOBAL_ORIGIN = 49  # answered on request (MAV_CMD_REQUEST_MESSAGE), not streamed
#: what a vehicle without its EKF origin (``Autopilot.origin_set`` false: ``SIM_ORIGIN_DELAY``)
#: never sends, streamed or requested: ArduPilot's GPS_GLOBAL_ORIGIN and HOME_POSITION senders
#: return with nothing while the AHRS has no origin and no home (Copter sets home with the
#: origin), and its LOCAL_POSITION_NED waits for the origin; a request is ACCEPTED all the same
NEEDS_ORIGIN = frozenset({pers.MSG_LOCAL_POSITION_NED, pers.MSG_HOME_POSITION,
                          MSG_GPS_GLOBAL_ORIGIN})  # fmt: skip
#: the streamed columns of :data:`NEEDS_ORIGIN` (masked by the fleet until the origin is set)
NEEDS_ORIGIN_COLUMNS = sorted(COLUMN[m] for m in NEEDS_ORIGIN if m in COLUMN)

# SYS_STATUS sensor bits: 3D gyro, accel, mag, abs pressure, GPS, angular rate, attitude,
# yaw position, z/altitude control, xy position control, motor outputs, AHRS, battery, prearm.
SENSOR_BITS = (
    0x1 | 0x2 | 0x4 | 0x8 | 0x20 | 0x400 | 0x800 | 0x1000 | 0x2000 | 0x4000 | 0x8000 | 0x200000
)
SENSOR_BITS |= 0x2000000  # battery
PREARM_BIT = 0x10000000
GOLDEN_FRACTION = (math.sqrt(5.0) - 1.0) / 2.0  # 1 / golden ratio: the vehicles' phase step


class Schedule:
    """Per-vehicle, per-message intervals and due times (sim time, s)."""

    def __init__(self, n: int, default_rates_hz: dict[int, float], t0_s: float = 0.0) -> None:
        self.n = n
        self.default_interval_s = np.full(len(STREAMED), np.inf)
        for msg_id, rate in default_rates_hz.items():
            if msg_id in COLUMN and rate > 0:
                self.default_interval_s[COLUMN[msg_id]] = 1.0 / rate
        self.interval_s = np.tile(self.default_interval_s, (n, 1))
        # stagger the vehicles' phases over a whole 50 Hz period, as independent autopilots':
        # vehicle i at the fraction (i / golden ratio) mod 1 of it, a low-discrepancy sequence
        # (any first n vehicles are spread evenly: no two closer than ~0.38 / n of the period).
        # Before, 0.0037 i put the first 50 vehicles within 3.7 ms, one burst every 20 ms.
        phase = (np.arange(n)[:, None] * GOLDEN_FRACTION) % 1.0
        self.next_s = t0_s + np.where(np.isfinite(self.interval_s), phase * 0.02, np.inf)

    def set_interval(self, i: int, msg_id: int, interval_s: float, now_s: float) -> None:
        """Set the interval of ``msg_id`` for vehicle ``i``: > 0 sets it, inf stops, nan restores
        the default.

        Phase rule (PX4's mavlink module sends every stream updated on the same loop iteration
        in one burst, so same-rate streams share a datagram): with the new finite interval
        ``T``, look for another stream ``j`` of the same vehicle whose interval ``T_j`` is an
        integer multiple or divisor of ``T`` (``r = max(T, T_j) / min(T, T_j)`` within
        ``1e-9 r`` of an integer). If there is one, the new stream is anchored on ``j``'s phase:
        its next due time is the earliest point ``>= now_s`` of the common grid
        ``next_j + n min(T, T_j)`` (``n`` integer), so every due time of the slower of the two
        is also a due time of the faster one. Otherwise (no such stream) it is ``now_s``.
        Of several candidates ``j``, one with ``T_j == T`` wins, else the fastest, then the
        lowest column of :data:`STREAMED`.
        """
        k = COLUMN[msg_id]
        if math.isnan(interval_s):
            interval_s = float(self.default_interval_s[k])
        self.interval_s[i, k] = interval_s
        if not math.isfinite(interval_s):
            self.next_s[i, k] = math.inf
            return
        self.next_s[i, k] = self._phase_aligned(i, k, interval_s, now_s)

    def _phase_aligned(self, i: int, k: int, interval_s: float, now_s: float) -> float:
        """The first due time of stream ``k`` of vehicle ``i`` (see :meth:`set_interval`)."""
        best: tuple[int, float, int] | None = None  # (not same rate, T_j, column)
        for j, t_j in enumerate(self.interval_s[i].tolist()):
            if j == k or not math.isfinite(t_j) or t_j <= 0 or not math.isfinite(self.next_s[i, j]):
                continue
            r = max(interval_s, t_j) / min(interval_s, t_j)
            if abs(r - round(r)) > 1e-9 * r:
                continue
            key = (0 if round(r) == 1 else 1, t_j, j)
            if best is None or key < best:
                best = key
        if best is None:
            return now_s
        j = best[2]
        step = min(interval_s, best[1])
        anchor = float(self.next_s[i, j])
        n = math.ceil((now_s - anchor) / step - 1e-9)
        return anchor + n * step

    def rate_hz(self, i: int, msg_id: int) -> float:
        """The current rate of a message for vehicle ``i`` (0 when off)."""
        iv = float(self.interval_s[i, COLUMN[msg_id]])
        return 0.0 if not math.isfinite(iv) else 1.0 / iv

    def due(self, now_s: float) -> NDArray[np.bool_]:
        """(N, M) messages due at ``now_s``; their due times advance."""
        due = self.next_s <= now_s + 1e-9
        if due.any():
            nxt = self.next_s + self.interval_s
            late = nxt <= now_s
            nxt = np.where(late, now_s + self.interval_s, nxt)
            self.next_s = np.where(due, nxt, self.next_s)
        return due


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
        1 km), where the exact conversion costs ~0.4 ms a call for 50 vehicles.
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


def time_boot_ms(now_s: float) -> int:
    """Milliseconds of sim time since boot, to the nearest (uint32 wrap): tick k at 250 Hz is
    ``k * 0.004`` s in floating point, 32.299999... for 32.3, which truncation made 32299 ms
    (a 50 Hz stream's stamps then jittered by 1 ms, and a ground station on the vehicle's time
    saw the instant 32.3 s a millisecond early)."""
    return int(now_s * 1000.0 + 0.5) & 0xFFFFFFFF


def build(
    msg_id: int,
    i: int,
    snap: Snapshot,
    mav: mavlink.MAVLink,
    status: VehicleStatus,
) -> mavlink.MAVLink_message:
    """One telemetry message of vehicle ``i`` (pymavlink object, not packed)."""
    t_ms = time_boot_ms(snap.time_s)
    if msg_id == pers.MSG_HEARTBEAT:
        return mav.heartbeat_encode(
            mavlink.MAV_TYPE_QUADROTOR,
            status.autopilot,
            status.base_mode,
            status.custom_mode,
            status.system_status,
        )
    if msg_id == pers.MSG_ATTITUDE:
        r, p, y = snap.euler_rad[i]
        wr, wp, wy = snap.body_rates_radps[i]
        return mav.attitude_encode(t_ms, r, p, y, wr, wp, wy)
    if msg_id == pers.MSG_ATTITUDE_QUATERNION:
        w, x, yq, z = snap.q_wxyz[i]
        wr, wp, wy = snap.body_rates_radps[i]
        return mav.attitude_quaternion_encode(t_ms, w, x, yq, z, wr, wp, wy)
    if msg_id == pers.MSG_LOCAL_POSITION_NED:
        x, yy, z = snap.local_ned_m(i)
        vx, vy, vz = snap.vel_ned_mps[i]
        return mav.local_position_ned_encode(t_ms, x, yy, z, vx, vy, vz)
    if msg_id == pers.MSG_GLOBAL_POSITION_INT:
        pos = snap.pos_ned_m[i]
        lat, lon = snap.fix_e7(i, pos)
        vel = snap.vel_ned_mps[i]
        hdg = round(math.degrees(snap.euler_rad[i, 2]) * 100.0) % 36000
        rel = snap.home_ned_m[i, 2] - pos[2]
        return mav.global_position_int_encode(
            t_ms,
            int(lat),
            int(lon),
            round((snap.origin_alt_m - pos[2]) * 1000.0),
            round(rel * 1000.0),
            *(int(np.clip(round(v * 100.0), -32768, 32767)) for v in vel),
            hdg,
        )
    if msg_id == MSG_GPS_GLOBAL_ORIGIN:
        return mav.gps_global_origin_encode(*snap.vehicle_origin_e7(i), int(snap.time_s * 1e6))
    if msg_id == pers.MSG_HOME_POSITION:
        # home is the vehicle's origin: at (0, 0, 0) in its own local frame
        return mav.home_position_encode(
            *snap.vehicle_origin_e7(i),
            0.0,
            0.0,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            int(snap.time_s * 1e6),
        )
    if msg_id == pers.MSG_SYS_STATUS:
        health = SENSOR_BITS | (PREARM_BIT if status.prearm_ok else 0)
        return mav.sys_status_encode(
            SENSOR_BITS | PREARM_BIT,
            SENSOR_BITS | PREARM_BIT,
            health,
            100,
            int(snap.battery_v[i] * 1000.0),
            int(snap.battery_a[i] * 100.0),
            round(snap.battery_remaining[i] * 100.0),
            0,
            min(status.dropped, 65535),
            0,
            0,
            0,
            0,
        )
    if msg_id == pers.MSG_EXTENDED_SYS_STATE:
        return mav.extended_sys_state_encode(0, status.landed_state)
    if msg_id == pers.MSG_BATTERY_STATUS:
        cells = int(status.cells)
        cell_mv = int(snap.battery_v[i] * 1000.0 / cells)
        volts = [cell_mv] * cells + [65535] * (10 - cells)
        return mav.battery_status_encode(
            0,
            mavlink.MAV_BATTERY_FUNCTION_ALL,
            mavlink.MAV_BATTERY_TYPE_LIPO,
            32767,
            volts,
            int(snap.battery_a[i] * 100.0),
            int(snap.battery_used_mah[i]),
            -1,
            round(snap.battery_remaining[i] * 100.0),
        )
    if msg_id == pers.MSG_ATTITUDE_TARGET:
        return mav.attitude_target_encode(t_ms, *status.attitude_target)
    raise KeyError(msg_id)


#: Messages :func:`payloads` can build (the hot streams and the cheap status messages).
LAYOUTS: dict[int, bc.Layout] = {
    pers.MSG_HEARTBEAT: bc.Layout.of(mavlink.MAVLink_heartbeat_message),
    pers.MSG_SYS_STATUS: bc.Layout.of(mavlink.MAVLink_sys_status_message),
    pers.MSG_EXTENDED_SYS_STATE: bc.Layout.of(mavlink.MAVLink_extended_sys_state_message),
    pers.MSG_ATTITUDE: bc.Layout.of(mavlink.MAVLink_attitude_message),
    pers.MSG_ATTITUDE_QUATERNION: bc.Layout.of(mavlink.MAVLink_attitude_quaternion_message),
    pers.MSG_LOCAL_POSITION_NED: bc.Layout.of(mavlink.MAVLink_local_position_ned_message),
    pers.MSG_GLOBAL_POSITION_INT: bc.Layout.of(mavlink.MAVLink_global_position_int_message),
    pers.MSG_ATTITUDE_TARGET: bc.Layout.of(mavlink.MAVLink_attitude_target_message),
}


def _round_int(x: NDArray[np.float64]) -> NDArray[np.int64]:
    """Python's ``round`` (half to even) to int64; non-finite -> 0."""
    r = np.round(x)
    return np.where(np.isfinite(r), r, 0.0).astype(np.int64)


def _trunc_int(x: NDArray[np.float64]) -> NDArray[np.int64]:
    """Python's ``int`` (toward zero) to int64; non-finite -> 0."""
    return np.where(np.isfinite(x), np.trunc(x), 0.0).astype(np.int64)


def payloads(
    msg_id: int,
    rows: NDArray[np.intp],
    snap: Snapshot,
    statuses: list[VehicleStatus],
) -> NDArray:
    """Wire payloads of ``msg_id`` for vehicles ``rows`` (structured array, :data:`LAYOUTS`).

    Field for field what :func:`build` puts in the pymavlink message.
    """
    lay = LAYOUTS[msg_id]
    p = lay.empty(len(rows))
    if msg_id in _TIMED:
        p["time_boot_ms"] = time_boot_ms(snap.time_s)
    if msg_id == pers.MSG_ATTITUDE:
        e, w = snap.euler_rad[rows], snap.body_rates_radps[rows]
        p["roll"], p["pitch"], p["yaw"] = e[:, 0], e[:, 1], e[:, 2]
        p["rollspeed"], p["pitchspeed"], p["yawspeed"] = w[:, 0], w[:, 1], w[:, 2]
    elif msg_id == pers.MSG_ATTITUDE_QUATERNION:
        q, w = snap.q_wxyz[rows], snap.body_rates_radps[rows]
        p["q1"], p["q2"], p["q3"], p["q4"] = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
        p["rollspeed"], p["pitchspeed"], p["yawspeed"] = w[:, 0], w[:, 1], w[:, 2]
    elif msg_id == pers.MSG_LOCAL_POSITION_NED:
        x, v = snap.local_ned_m(rows), snap.vel_ned_mps[rows]
        p["x"], p["y"], p["z"] = x[:, 0], x[:, 1], x[:, 2]
        p["vx"], p["vy"], p["vz"] = v[:, 0], v[:, 1], v[:, 2]
    elif msg_id == pers.MSG_GLOBAL_POSITION_INT:
        pos, vel = snap.pos_ned_m[rows], snap.vel_ned_mps[rows]
        with np.errstate(invalid="ignore"):
            lat, lon = snap.fix_e7(rows, np.where(np.isfinite(pos), pos, 0.0))
            p["lat"], p["lon"] = lat, lon
            p["alt"] = _round_int((snap.origin_alt_m - pos[:, 2]) * 1000.0)
            p["relative_alt"] = _round_int((snap.home_ned_m[rows, 2] - pos[:, 2]) * 1000.0)
            v = np.clip(_round_int(vel * 100.0), -32768, 32767)
            p["vx"], p["vy"], p["vz"] = v[:, 0], v[:, 1], v[:, 2]
            p["hdg"] = _round_int(np.degrees(snap.euler_rad[rows, 2]) * 100.0) % 36000
    elif msg_id == pers.MSG_HEARTBEAT:
        st = [statuses[i] for i in rows.tolist()]
        p["type"] = mavlink.MAV_TYPE_QUADROTOR
        p["autopilot"] = [s.autopilot for s in st]
        p["base_mode"] = [s.base_mode for s in st]
        p["custom_mode"] = [s.custom_mode for s in st]
        p["system_status"] = [s.system_status for s in st]
        p["mavlink_version"] = 3
    elif msg_id == pers.MSG_SYS_STATUS:
        st = [statuses[i] for i in rows.tolist()]
        present = SENSOR_BITS | PREARM_BIT
        p["onboard_control_sensors_present"] = present
        p["onboard_control_sensors_enabled"] = present
        p["onboard_control_sensors_health"] = [
            SENSOR_BITS | (PREARM_BIT if s.prearm_ok else 0) for s in st
        ]
        p["load"] = 100
        with np.errstate(invalid="ignore"):
            p["voltage_battery"] = _trunc_int(snap.battery_v[rows] * 1000.0)
            p["current_battery"] = _trunc_int(snap.battery_a[rows] * 100.0)
            p["battery_remaining"] = _round_int(snap.battery_remaining[rows] * 100.0)
        p["errors_comm"] = [min(s.dropped, 65535) for s in st]
    elif msg_id == pers.MSG_EXTENDED_SYS_STATE:
        p["landed_state"] = [statuses[i].landed_state for i in rows.tolist()]
    elif msg_id == pers.MSG_ATTITUDE_TARGET:
        at = [statuses[i].attitude_target for i in rows.tolist()]
        p["type_mask"] = [a[0] for a in at]
        p["q"] = np.array([a[1] for a in at], dtype=float).reshape(-1, 4)
        p["body_roll_rate"] = [a[2] for a in at]
        p["body_pitch_rate"] = [a[3] for a in at]
        p["body_yaw_rate"] = [a[4] for a in at]
        p["thrust"] = [a[5] for a in at]
    return p


_TIMED = frozenset(
    {
        pers.MSG_ATTITUDE,
        pers.MSG_ATTITUDE_QUATERNION,
        pers.MSG_LOCAL_POSITION_NED,
        pers.MSG_GLOBAL_POSITION_INT,
        pers.MSG_ATTITUDE_TARGET,
    }
)


def pack_due(
    due: NDArray[np.bool_],
    snap: Snapshot,
    statuses: list[VehicleStatus],
    seq: NDArray[np.int64],
    sysid: NDArray[np.int64],
    fallback: Callable[[int, int, int], bytes],
    compid: int = 1,
) -> bc.Packed:
    """Every frame of the ``(N, M)`` table ``due``, concatenated per vehicle.

    A vehicle's frames follow the column order of :data:`STREAMED` and take the sequence
    numbers ``seq[i], seq[i] + 1, ...``; ``seq`` is advanced in place (mod 256).
    ``fallback(msg_id, i, seq)`` packs a message without a batch layout (pymavlink).
    """
    count = due.sum(axis=1)
    first_seq = seq.copy()
    rank = np.cumsum(due, axis=1) - 1
    seq += count
    seq &= 0xFF
    cols, rows = np.nonzero(due.T)
    bounds = np.searchsorted(cols, np.arange(len(STREAMED) + 1))
    parts: list[tuple[NDArray[np.intp], bc.Frames]] = []
    for k, msg_id in enumerate(STREAMED):
        r = rows[bounds[k] : bounds[k + 1]]
        if not len(r):
            continue
        s = (first_seq[r] + rank[r, k]) & 0xFF
        lay = LAYOUTS.get(msg_id)
        if lay is None:
            frames = bc.frames_from_bytes(
                [fallback(msg_id, i, q) for i, q in zip(r.tolist(), s.tolist(), strict=True)]
            )
        else:
            frames = bc.encode(lay, payloads(msg_id, r, snap, statuses), s, sysid[r], compid)
        parts.append((r, frames))
    return bc.concat_by_vehicle(parts)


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
    dropped: int = 0
    cells: int = 4
    attitude_target: tuple = (0, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0)
