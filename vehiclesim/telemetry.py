"""Telemetry scheduling (vectorised over the fleet) and the telemetry message builders.

:class:`Schedule` holds, for N vehicles and the streamed message ids, the interval (s, inf =
off) and the next due time. Each physics tick :meth:`Schedule.due` returns the (N, M) boolean
table of the messages to send and advances their due times by one interval (re-anchored to now
when more than one interval late, so a stalled loop never bursts).

:class:`Snapshot` is the fleet's state at one tick as the messages need it (NED, SI units).
:func:`build` makes one pymavlink message for vehicle ``i`` from a snapshot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink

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

EARTH_RADIUS_M = 6_378_137.0

# SYS_STATUS sensor bits: 3D gyro, accel, mag, abs pressure, GPS, angular rate, attitude,
# yaw position, z/altitude control, xy position control, motor outputs, AHRS, battery, prearm.
SENSOR_BITS = (
    0x1 | 0x2 | 0x4 | 0x8 | 0x20 | 0x400 | 0x800 | 0x1000 | 0x2000 | 0x4000 | 0x8000 | 0x200000
)
SENSOR_BITS |= 0x2000000  # battery
PREARM_BIT = 0x10000000


class Schedule:
    """Per-vehicle, per-message intervals and due times (sim time, s)."""

    def __init__(self, n: int, default_rates_hz: dict[int, float], t0_s: float = 0.0) -> None:
        self.n = n
        self.default_interval_s = np.full(len(STREAMED), np.inf)
        for msg_id, rate in default_rates_hz.items():
            if msg_id in COLUMN and rate > 0:
                self.default_interval_s[COLUMN[msg_id]] = 1.0 / rate
        self.interval_s = np.tile(self.default_interval_s, (n, 1))
        # stagger the vehicles' phases so that they do not all send on the same tick
        phase = (np.arange(n)[:, None] * 0.0037) % 1.0
        self.next_s = t0_s + np.where(np.isfinite(self.interval_s), phase * 0.01, np.inf)

    def set_interval(self, i: int, msg_id: int, interval_s: float, now_s: float) -> None:
        """``interval_s``: > 0 sets it, inf stops, nan restores the default."""
        k = COLUMN[msg_id]
        if math.isnan(interval_s):
            interval_s = float(self.default_interval_s[k])
        self.interval_s[i, k] = interval_s
        self.next_s[i, k] = now_s if math.isfinite(interval_s) else math.inf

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
    pos_ned_m: NDArray[np.float64]  # (N, 3) local frame
    vel_ned_mps: NDArray[np.float64]  # (N, 3)
    euler_rad: NDArray[np.float64]  # (N, 3) roll, pitch, yaw
    body_rates_radps: NDArray[np.float64]  # (N, 3) p, q, r
    q_wxyz: NDArray[np.float64]  # (N, 4)
    home_ned_m: NDArray[np.float64]  # (N, 3)
    origin_lat_deg: float
    origin_lon_deg: float
    origin_alt_m: float
    battery_v: NDArray[np.float64]  # (N,)
    battery_a: NDArray[np.float64]  # (N,)
    battery_used_mah: NDArray[np.float64]  # (N,)
    battery_remaining: NDArray[np.float64]  # (N,) 0..1

    def latlon_e7(self, ned: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
        """Flat-earth lat/lon (degE7) of local NED positions about the origin."""
        lat = self.origin_lat_deg + np.degrees(ned[..., 0] / EARTH_RADIUS_M)
        lon = self.origin_lon_deg + np.degrees(
            ned[..., 1] / (EARTH_RADIUS_M * math.cos(math.radians(self.origin_lat_deg)))
        )
        return np.round(lat * 1e7).astype(np.int64), np.round(lon * 1e7).astype(np.int64)


def body_rates(euler_rad: NDArray, euler_rate_radps: NDArray) -> NDArray:
    """FRD body rates (p, q, r) from ZYX Euler angles and their rates (rad/s)."""
    phi, th = euler_rad[:, 0], euler_rad[:, 1]
    dphi, dth, dpsi = euler_rate_radps[:, 0], euler_rate_radps[:, 1], euler_rate_radps[:, 2]
    sp, cp, st, ct = np.sin(phi), np.cos(phi), np.sin(th), np.cos(th)
    return np.stack(
        [dphi - st * dpsi, cp * dth + sp * ct * dpsi, -sp * dth + cp * ct * dpsi], axis=-1
    )


def time_boot_ms(now_s: float) -> int:
    """Milliseconds of sim time since boot (uint32 wrap)."""
    return int(now_s * 1000.0) & 0xFFFFFFFF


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
        x, yy, z = snap.pos_ned_m[i]
        vx, vy, vz = snap.vel_ned_mps[i]
        return mav.local_position_ned_encode(t_ms, x, yy, z, vx, vy, vz)
    if msg_id == pers.MSG_GLOBAL_POSITION_INT:
        pos = snap.pos_ned_m[i]
        lat, lon = snap.latlon_e7(pos)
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
    if msg_id == pers.MSG_HOME_POSITION:
        home = snap.home_ned_m[i]
        lat, lon = snap.latlon_e7(home)
        return mav.home_position_encode(
            int(lat),
            int(lon),
            round((snap.origin_alt_m - home[2]) * 1000.0),
            float(home[0]),
            float(home[1]),
            float(home[2]),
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


@dataclass
class VehicleStatus:
    """The autopilot facts the telemetry builders need for one vehicle."""

    autopilot: int = pers.MAV_AUTOPILOT_PX4
    base_mode: int = 1
    custom_mode: int = 0
    system_status: int = mavlink.MAV_STATE_STANDBY
    landed_state: int = 1
    prearm_ok: bool = True
    dropped: int = 0
    cells: int = 4
    attitude_target: tuple = (0, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0)
