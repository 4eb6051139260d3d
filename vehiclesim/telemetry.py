"""The telemetry message builders: one message by pymavlink, or a tick's frames for the fleet.

:func:`build` makes one pymavlink message for vehicle ``i`` from a
:class:`~vehiclesim.snapshot.Snapshot` (the reference). :func:`payloads` fills the wire payloads
of one message for many vehicles at once (numpy) with the same values; :func:`pack_due` packs
every frame due in a tick (the table of :meth:`vehiclesim.schedule.Schedule.due`) into
per-vehicle byte blocks through :mod:`mavcodec.batch` (messages not in :data:`LAYOUTS` go
through ``fallback``, i.e. pymavlink). Both paths give the same bytes: integers are rounded as
Python's ``round`` (half to even) and truncated as ``int``; a non-finite value in an integer
field is sent as 0 by the batch path where :func:`build` raises. Units on the wire as MAVLink
defines them (degE7, mm, cm/s, ms of boot time, cV, cA); the frames are those of
:mod:`vehiclesim.snapshot`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink

from mavcodec import batch as bc
from vehiclesim import personality as pers
from vehiclesim.schedule import MSG_GPS_GLOBAL_ORIGIN, STREAMED
from vehiclesim.snapshot import Snapshot, VehicleStatus

# SYS_STATUS sensor bits: 3D gyro, accel, mag, abs pressure, GPS, angular rate, attitude,
# yaw position, z/altitude control, xy position control, motor outputs, AHRS, battery, prearm.
SENSOR_BITS = (
    0x1 | 0x2 | 0x4 | 0x8 | 0x20 | 0x400 | 0x800 | 0x1000 | 0x2000 | 0x4000 | 0x8000 | 0x200000
)
SENSOR_BITS |= 0x2000000  # battery
PREARM_BIT = 0x10000000


def sensor_health(status: VehicleStatus) -> int:
    """SYS_STATUS ``onboard_control_sensors_health``: every sensor but the failed ones, and the
    pre-arm bit once the checks pass."""
    return (SENSOR_BITS & ~status.sensors_failed) | (PREARM_BIT if status.prearm_ok else 0)


def time_boot_ms(now_s: float) -> int:
    """Milliseconds of sim time since boot, to the nearest (uint32 wrap): tick k at 250 Hz is
    ``k * 0.004`` s in floating point (32.299999... for 32.3), which truncation would stamp a
    millisecond early."""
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
        health = sensor_health(status)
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
        p["onboard_control_sensors_health"] = [sensor_health(s) for s in st]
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
