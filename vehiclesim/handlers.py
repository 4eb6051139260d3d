"""What a simulated vehicle does with each MAVLink message and command it accepts.

The handlers of :class:`vehiclesim.endpoint.Endpoint` (a mixin: the endpoint owns the socket, the
parsing, the checks common to every message and the send queue; these turn an accepted message
into calls on the :class:`~vehiclesim.autopilot.Autopilot`, the stream schedule and replies).
``COMMAND_LONG`` and ``COMMAND_INT`` go through a table from command id to handler; each returns
the MAV_RESULT of the COMMAND_ACK. A message with a non-finite value in a used field is counted
(``nonfinite``) and dropped; the counters name every other value that is dropped or corrected.

Frames and units as on the wire: SET_ATTITUDE_TARGET's quaternion (w, x, y, z, body FRD to local
NED) becomes ZYX Euler angles in rad, its thrust a normalised 0..1 (clamped, counted when out of
range); SET_POSITION_TARGET_LOCAL_NED's position (m, NED) is in the vehicle's own local frame
(origin at its home) and becomes the fleet's world frame by adding the home; SET_MESSAGE_INTERVAL
takes microseconds (-1: off, 0: the default rate; at least 1 ms); MAV_CMD_NAV_TAKEOFF's param7 is
AMSL on PX4 and relative on ArduPilot.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink

from coordinator.law.frames import quat_wxyz_to_euler_scalar
from vehiclesim import autopilot as apl
from vehiclesim import autopilot_types as apt
from vehiclesim import personality as pers
from vehiclesim import telemetry as tel
from vehiclesim.schedule import COLUMN, MSG_GPS_GLOBAL_ORIGIN, NEEDS_ORIGIN, Schedule
from vehiclesim.snapshot import Snapshot, VehicleStatus

CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
)
PX4_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255  # v1.15.0 official
AP_SW_VERSION = (4 << 24) | (7 << 16) | (0 << 8) | 0  # v4.7.0 dev

ATT_IGNORE_ROLL_RATE, ATT_IGNORE_PITCH_RATE, ATT_IGNORE_YAW_RATE = 1, 2, 4
ATT_IGNORE_THRUST, ATT_IGNORE_ATTITUDE = 64, 128
POS_IGNORE_POS, POS_IGNORE_VEL, POS_IGNORE_YAW = 0x7, 0x38, 0x400


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


class Handlers:
    """The message and command handlers of one vehicle's :class:`~vehiclesim.endpoint.Endpoint`
    (which defines the attributes declared here)."""

    ap: apl.Autopilot
    index: int
    sysid: int
    compid: int
    now_s: float
    tx: Any
    schedule: Schedule
    snapshot: Callable[[], Snapshot]
    status: VehicleStatus
    param_names: list[str]
    counters_time: int

    counters: collections.Counter[str]
    commands: dict[int, Callable[[Any, tuple[float, ...]], int]]

    if TYPE_CHECKING:

        def send(self, msg: Any) -> None: ...

        def drain_events(self) -> None: ...

    def _message_handlers(self) -> dict[str, Callable[[Any], None]]:
        """The table from message type to handler (``Endpoint.handlers``)."""
        return {
            "HEARTBEAT": self._on_heartbeat,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "SET_ATTITUDE_TARGET": self._on_set_attitude_target,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_set_position_target,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "TIMESYNC": self._on_timesync,
            "SYSTEM_TIME": self._on_system_time,
            "REQUEST_DATA_STREAM": self._on_request_data_stream,
        }

    def _command_handlers(self) -> dict[int, Callable[[Any, tuple[float, ...]], int]]:
        """The table from MAV_CMD to handler (``Endpoint.commands``); each returns a MAV_RESULT."""
        return {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm,
            mavlink.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            mavlink.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            mavlink.MAV_CMD_NAV_LAND: self._cmd_land,
            mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._cmd_rtl,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_message_interval,
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_request_capabilities,
            mavlink.MAV_CMD_GET_HOME_POSITION: self._cmd_get_home,
        }

    def _on_heartbeat(self, msg: Any) -> None:
        if msg.type == mavlink.MAV_TYPE_GCS:
            self.ap.on_gcs_heartbeat(self.now_s)

    def _ack(self, msg: Any, command: int, result: int) -> None:
        self.send(
            self.tx.command_ack_encode(
                command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )

    def _on_command_long(self, msg: Any) -> None:
        params = (
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            msg.param5,
            msg.param6,
            msg.param7,
        )
        self._command(msg, msg.command, params)

    def _on_command_int(self, msg: Any) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        self._command(msg, msg.command, tuple(float(p) for p in params))

    def _command(self, msg: Any, command: int, params: tuple[float, ...]) -> None:
        handler = self.commands.get(command)
        if handler is None:
            self.counters["unsupported_command"] += 1
            self._ack(msg, command, mavlink.MAV_RESULT_UNSUPPORTED)
            return
        result = handler(msg, params)
        self._ack(msg, command, result)
        self.drain_events()

    def _cmd_arm(self, msg: Any, p: tuple[float, ...]) -> int:
        force = abs(p[1] - apt.FORCE_MAGIC) < 0.5
        if p[0] >= 0.5:
            return self.ap.arm(self.now_s, force=force)
        return self.ap.disarm(self.now_s, force=force)

    def _cmd_set_mode(self, msg: Any, p: tuple[float, ...]) -> int:
        if not _finite(p[1], p[2]):
            self.counters["nonfinite"] += 1
            return mavlink.MAV_RESULT_DENIED
        spec = self.ap.personality.mode_from_command(p[1], p[2])
        return self.ap.set_mode(spec, self.now_s)

    def _cmd_takeoff(self, msg: Any, p: tuple[float, ...]) -> int:
        alt = None
        if math.isfinite(p[6]):
            if self.ap.is_px4:  # PX4: param7 is AMSL
                snap = self.snapshot()
                alt = p[6] - (snap.origin_alt_m - float(snap.home_ned_m[self.index, 2]))
            else:
                alt = p[6]
        return self.ap.takeoff(self.now_s, alt)

    def _cmd_land(self, msg: Any, p: tuple[float, ...]) -> int:
        return self.ap.land(self.now_s)

    def _cmd_rtl(self, msg: Any, p: tuple[float, ...]) -> int:
        name = "AUTO.RTL" if self.ap.is_px4 else "RTL"
        return self.ap.set_mode(self.ap.personality.mode(name), self.now_s)

    def _cmd_set_message_interval(self, msg: Any, p: tuple[float, ...]) -> int:
        if not _finite(p[0], p[1]):
            self.counters["nonfinite"] += 1
            return mavlink.MAV_RESULT_DENIED
        msg_id, interval_us = int(p[0]), p[1]
        if msg_id == pers.MSG_HEARTBEAT and self.ap.is_px4:
            return mavlink.MAV_RESULT_DENIED
        if msg_id not in COLUMN:
            return mavlink.MAV_RESULT_DENIED
        if interval_us < 0:
            interval_s = math.inf
        elif interval_us == 0:
            interval_s = math.nan
        else:
            interval_s = max(interval_us * 1e-6, 1e-3)
        self.schedule.set_interval(self.index, msg_id, interval_s, self.now_s)
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_request_message(self, msg: Any, p: tuple[float, ...]) -> int:
        if not math.isfinite(p[0]):
            self.counters["nonfinite"] += 1
            return mavlink.MAV_RESULT_DENIED
        msg_id = int(p[0])
        if msg_id == pers.MSG_AUTOPILOT_VERSION:
            self.send(self.autopilot_version())
            return mavlink.MAV_RESULT_ACCEPTED
        if msg_id in COLUMN or msg_id == MSG_GPS_GLOBAL_ORIGIN:
            self._send_requested(msg_id)
            return mavlink.MAV_RESULT_ACCEPTED
        return mavlink.MAV_RESULT_UNSUPPORTED

    def _send_requested(self, msg_id: int) -> None:
        """Send one requested message, unless it needs the EKF origin the vehicle does not have
        yet (:data:`vehiclesim.schedule.NEEDS_ORIGIN`: accepted, and nothing sent, as ArduPilot)."""
        if msg_id in NEEDS_ORIGIN and not self.ap.origin_set(self.now_s):
            return
        self.send(tel.build(msg_id, self.index, self.snapshot(), self.tx, self.status))

    def _cmd_request_capabilities(self, msg: Any, p: tuple[float, ...]) -> int:
        self.send(self.autopilot_version())
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_get_home(self, msg: Any, p: tuple[float, ...]) -> int:
        self._send_requested(pers.MSG_HOME_POSITION)
        return mavlink.MAV_RESULT_ACCEPTED

    def autopilot_version(self) -> Any:
        """AUTOPILOT_VERSION with the capability bits MAVSDK reads."""
        sw = PX4_SW_VERSION if self.ap.is_px4 else AP_SW_VERSION
        return self.tx.autopilot_version_encode(
            CAPABILITIES,
            sw,
            0,
            0,
            0,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            0,
            0,
            0x5653_0000_0000 + self.sysid,  # "VS" + sysid
        )

    def _on_set_mode(self, msg: Any) -> None:
        if self.ap.is_px4:
            spec = self.ap.personality.mode_from_custom(msg.custom_mode)
        else:
            spec = self.ap.personality.mode_from_custom(msg.custom_mode)
        self.ap.set_mode(spec, self.now_s)
        self.drain_events()

    def _on_set_attitude_target(self, msg: Any) -> None:
        mask = int(msg.type_mask)
        ap = self.ap
        att_used = not mask & ATT_IGNORE_ATTITUDE
        thrust_used = not mask & ATT_IGNORE_THRUST
        rates_used = (
            not mask & ATT_IGNORE_ROLL_RATE,
            not mask & ATT_IGNORE_PITCH_RATE,
            not mask & ATT_IGNORE_YAW_RATE,
        )
        q = tuple(float(v) for v in msg.q)
        rates = (float(msg.body_roll_rate), float(msg.body_pitch_rate), float(msg.body_yaw_rate))
        thrust = float(msg.thrust)
        if (
            (att_used and not _finite(*q))
            or (thrust_used and not math.isfinite(thrust))
            or not _finite(*(r for r, u in zip(rates, rates_used, strict=True) if u))
        ):
            self.counters["nonfinite"] += 1
            return
        if not ap.is_px4:
            if ap.mode.behaviour != pers.Behaviour.OFFBOARD:
                self.counters["ignored_not_guided"] += 1
                return
            partial_rates = len({bool(u) for u in rates_used}) > 1
            norm = math.sqrt(sum(v * v for v in q))
            if partial_rates or not thrust_used or (att_used and abs(norm - 1.0) > 1e-3):
                self.counters["rejected_attitude_target"] += 1
                ap.stop_guided(self.now_s)
                return
        euler = None
        if att_used:
            norm = math.sqrt(sum(v * v for v in q))
            if norm < 1e-6:
                self.counters["bad_quaternion"] += 1
                return
            if abs(norm - 1.0) > 1e-3:
                self.counters["quat_not_unit"] += 1
            euler = quat_wxyz_to_euler_scalar(*q)
        thrust_norm: float | None = None
        if thrust_used:
            if not 0.0 <= thrust <= 1.0:
                self.counters["thrust_out_of_range"] += 1
            thrust_norm = min(max(thrust, 0.0), 1.0)
        rates_sp = (
            rates[0] if rates_used[0] else 0.0,
            rates[1] if rates_used[1] else 0.0,
            rates[2] if rates_used[2] else 0.0,
        )
        sp = apt.AttitudeSetpoint(euler, rates_sp, rates_used, thrust_norm)
        ap.on_attitude_setpoint(sp, self.now_s)
        qq = q if att_used else (1.0, 0.0, 0.0, 0.0)
        self.status.attitude_target = (mask, qq, *sp.rates_radps, thrust_norm or 0.0)

    def _on_set_position_target(self, msg: Any) -> None:
        if msg.target_component not in (0, self.compid):
            self.counters["other_component"] += 1
            return
        if msg.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
            self.counters["unsupported_frame"] += 1
            return
        mask = int(msg.type_mask)
        pos = (float(msg.x), float(msg.y), float(msg.z)) if not mask & POS_IGNORE_POS else None
        vel = (float(msg.vx), float(msg.vy), float(msg.vz)) if not mask & POS_IGNORE_VEL else None
        yaw = float(msg.yaw) if not mask & POS_IGNORE_YAW else None
        used = [*(pos or ()), *(vel or ()), *(() if yaw is None else (yaw,))]
        if not _finite(*used):
            self.counters["nonfinite"] += 1
            return
        if pos is None and vel is None:
            self.counters["empty_setpoint"] += 1
            return
        if pos is not None:  # the vehicle's own local frame -> the fleet's world frame
            hn, he, hd = self.snapshot().home_ned_m[self.index].tolist()
            pos = (pos[0] + hn, pos[1] + he, pos[2] + hd)
        if not self.ap.on_position_setpoint(apt.PositionSetpoint(pos, vel, yaw), self.now_s):
            self.counters["ignored_position_target"] += 1

    def _param_value(self, name: str) -> Any:
        return self.tx.param_value_encode(
            name.encode(),
            float(self.ap.params[name]),
            mavlink.MAV_PARAM_TYPE_REAL32,
            len(self.param_names),
            self.param_names.index(name),
        )

    def _on_param_request_list(self, msg: Any) -> None:
        for name in self.param_names:
            self.send(self._param_value(name))

    def _on_param_request_read(self, msg: Any) -> None:
        name = _param_id(msg.param_id)
        if msg.param_index >= 0:
            if msg.param_index >= len(self.param_names):
                self.counters["bad_param"] += 1
                return
            name = self.param_names[msg.param_index]
        if name not in self.ap.params:
            self.counters["bad_param"] += 1
            return
        self.send(self._param_value(name))

    def _on_param_set(self, msg: Any) -> None:
        name = _param_id(msg.param_id)
        if not self.ap.set_param(name, float(msg.param_value)):
            self.counters["bad_param"] += 1
            if name in self.ap.params:
                self.send(self._param_value(name))  # the unchanged value
            return
        self.send(self._param_value(name))

    def _on_timesync(self, msg: Any) -> None:
        if msg.tc1 == 0:
            self.send(self.tx.timesync_encode(int(self.now_s * 1e9), msg.ts1))

    def _on_system_time(self, msg: Any) -> None:
        self.counters_time = int(msg.time_unix_usec)

    def _on_request_data_stream(self, msg: Any) -> None:
        if self.ap.is_px4:
            return  # PX4 ignores the legacy stream requests
        groups = (
            pers.AP_DATA_STREAMS.values()
            if msg.req_stream_id == 0
            else [pers.AP_DATA_STREAMS.get(msg.req_stream_id, ())]
        )
        rate = float(msg.req_message_rate)
        on = bool(msg.start_stop) and rate > 0
        for ids in groups:
            for msg_id in ids:
                interval = 1.0 / rate if on else math.inf
                self.schedule.set_interval(self.index, msg_id, interval, self.now_s)


def _param_id(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]
