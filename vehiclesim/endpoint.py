"""MAVLink 2 over UDP for one simulated vehicle.

One non-blocking UDP socket per vehicle, drained once per physics tick (:meth:`Endpoint.poll`).
Each datagram is parsed on its own with pymavlink's ``MAVLink.parse_buffer`` in robust mode (a
frame never spans datagrams on UDP): bad CRCs, bad prefixes and truncated frames become counted
``BAD_DATA``; unknown message ids, messages for other system ids, non-finite values and
unnormalised quaternions are counted in :attr:`Endpoint.counters` and dropped (or, where the
autopilot accepts them, applied and counted). Incoming messages go through a table from message
type to handler and ``COMMAND_LONG``/``COMMAND_INT`` through a table from command id to handler.

Outgoing frames of one tick are bundled into datagrams of at most :data:`MAX_DATAGRAM` bytes
(several MAVLink frames per datagram, as PX4 sends them); every frame carries the vehicle's next
sequence number (shared with the fleet's batch telemetry encoder). The remote is the configured
address until the first datagram arrives, then the source of that datagram (PX4's behaviour);
with no configured remote (listen-only) nothing is sent before someone talks to the vehicle.
"""

from __future__ import annotations

import collections
import contextlib
import math
import socket
from collections.abc import Callable
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from coordinator.law.frames import quat_wxyz_to_euler_scalar
from mavcodec.messages import FIXED, decode_frame
from mavcodec.signing import OK, RESULT_NAMES, Signing
from vehiclesim import autopilot as apl
from vehiclesim import personality as pers
from vehiclesim import telemetry as tel
from vehiclesim.signing import UNSIGNED_OK, SigningSocket

MAX_DATAGRAM = 1400
MAX_DATAGRAMS_PER_POLL = 256  # more than this in one tick is a flood: read and drop the rest
MAX_DRAIN_PER_POLL = 4096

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
#: decoded from their fixed layout when a datagram is exactly one frame of them
_FAST_RX = {
    mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET: FIXED[mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET]
}


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


class Endpoint:
    """The MAVLink side of one vehicle.

    ``snapshot`` returns the fleet's current :class:`~vehiclesim.telemetry.Snapshot`;
    ``schedule`` is the fleet's shared :class:`~vehiclesim.telemetry.Schedule` (row ``index``).
    """

    def __init__(
        self,
        index: int,
        ap: apl.Autopilot,
        sock: socket.socket,
        remote: tuple[str, int] | None,
        schedule: tel.Schedule,
        snapshot: Callable[[], tel.Snapshot],
        status: tel.VehicleStatus,
        compid: int = 1,
        seq: np.ndarray | None = None,
        remote_known: np.ndarray | None = None,
        pending: set[int] | None = None,
    ) -> None:
        self.index = index
        self.ap = ap
        self.sysid = ap.sysid
        self.compid = compid
        self.sock = sock
        # shared with the fleet's batch encoder: the next sequence number (row ``index``) and
        # whether a remote is known (kept up to date by the ``remote`` setter)
        self._seq = np.zeros(index + 1, dtype=np.int64) if seq is None else seq
        self._remote_known = (
            np.zeros(index + 1, dtype=bool) if remote_known is None else remote_known
        )
        self._remote: tuple[str, int] | None = None
        self.remote = remote
        self.locked_remote = False
        self.schedule = schedule
        self.snapshot = snapshot
        self.status = status
        self.tx = mavlink.MAVLink(None, srcSystem=self.sysid, srcComponent=compid)
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        self.counters: collections.Counter[str] = collections.Counter()
        self.out: list[bytes] = []
        # shared with the fleet: indices of endpoints that may have queued frames in ``out``
        self._pending: set[int] = set() if pending is None else pending
        self.now_s = 0.0
        self.sent_datagrams = 0
        self.sent_frames = 0
        self.param_names = sorted(ap.params)
        self.handlers: dict[str, Callable[[Any], None]] = {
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
        self.commands: dict[int, Callable[[Any, tuple[float, ...]], int]] = {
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
        self._unknown_logged: set[str] = set()
        #: MAVLink 2 signing as PX4 (vehiclesim/signing.py); None: off
        self.signing: Signing | None = None
        self.handlers["SETUP_SIGNING"] = self._on_setup_signing

    # ------------------------------------------------------------------ signing
    def enable_signing(self, key: bytes, link_id: int = 0, initial_timestamp: int = 0) -> None:
        """Sign every frame sent and accept only signed frames (PX4's MAV_SIGN_CFG = 2);
        an all-zero key with timestamp 0 turns signing off, as SETUP_SIGNING does on PX4."""
        raw = self.sock.raw if isinstance(self.sock, SigningSocket) else self.sock
        if not any(key) and initial_timestamp == 0:
            self.signing = None
            self.sock = raw
            return
        self.signing = Signing(key, link_id, initial_timestamp=initial_timestamp)
        self.sock = SigningSocket(raw, self.signing)  # type: ignore[assignment]

    def _on_setup_signing(self, msg: Any) -> None:
        # reached only by an accepted frame: unsigned when signing is off, else signed and valid.
        # PX4 (upstream 2026, ../shared/px4-sitl) refuses it while armed ("MAVLink signing:
        # rejected while armed") and a blank key that is not signed (which is a no-op here)
        if msg.target_system not in (0, self.sysid):
            return
        if self.ap.armed:
            self.counters["setup_signing_rejected"] += 1
            return
        self.enable_signing(bytes(msg.secret_key), 0, msg.initial_timestamp)
        self.counters["setup_signing"] += 1

    def _verified(self, msgs: list[Any]) -> list[Any]:
        """With signing on: the signed, valid messages (and PX4's unsigned exceptions)."""
        sig = self.signing
        if sig is None:
            return msgs
        out = []
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                out.append(m)
                continue
            if not m.get_header().incompat_flags & 1:
                if m.get_msgId() in UNSIGNED_OK:
                    out.append(m)
                else:
                    self.counters["unsigned_rejected"] += 1
                continue
            verdict = sig.check(m.get_msgbuf())
            if verdict == OK:
                out.append(m)
            else:
                self.counters[RESULT_NAMES[verdict]] += 1
        return out

    # ------------------------------------------------------------------ I/O
    @property
    def remote(self) -> tuple[str, int] | None:
        """Where telemetry goes (None: nobody yet)."""
        return self._remote

    @remote.setter
    def remote(self, addr: tuple[str, int] | None) -> None:
        self._remote = addr
        self._remote_known[self.index] = addr is not None

    @property
    def seq(self) -> int:
        """The sequence number of the next frame (0..255)."""
        return int(self._seq[self.index])

    @property
    def dropped(self) -> int:
        """Total count of dropped or corrected inputs."""
        c = self.counters
        return sum(c.values()) if c else 0

    def poll(self, now_s: float) -> int:
        """Read every waiting datagram and handle it; returns how many were read."""
        self.now_s = now_s
        n = 0
        while n < MAX_DRAIN_PER_POLL:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self.counters["recv_error"] += 1
                break
            n += 1
            if n > MAX_DATAGRAMS_PER_POLL:
                self.counters["flood_dropped"] += 1
                continue
            self.handle_datagram(data, addr)
        return n

    def handle_datagram(self, data: bytes, addr: tuple[str, int] | None = None) -> None:
        """Parse one datagram and dispatch its messages (never raises)."""
        if addr is not None and not self.locked_remote:
            self.remote = addr
            self.locked_remote = True
        sig = self.signing
        fast = decode_frame(data, sig is not None, _FAST_RX)  # the 50 Hz setpoint: no pymavlink
        if fast is not None:
            if sig is not None and (verdict := sig.check(data)) != OK:
                self.counters[RESULT_NAMES[verdict]] += 1
                return
            self.handle_message(fast)
            return
        rx = self.rx
        rx.buf = bytearray()
        rx.buf_index = 0
        try:
            msgs = rx.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some malformed frames even when robust
            self.counters["parse_error"] += 1
            return
        if rx.buf_len() > 0:
            self.counters["truncated"] += 1
        for msg in self._verified(msgs):
            self.handle_message(msg)

    def handle_message(self, msg: Any) -> None:
        """Dispatch one parsed message (never raises)."""
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            reason = str(getattr(msg, "reason", ""))
            self.counters["bad_crc" if "CRC" in reason else "bad_data"] += 1
            return
        if mtype.startswith("UNKNOWN_"):
            self.counters["unknown_id"] += 1
            return
        target = getattr(msg, "target_system", None)
        if target is not None and target not in (0, self.sysid):
            self.counters["other_system"] += 1
            return
        tcomp = getattr(msg, "target_component", None)
        if (
            tcomp is not None
            and tcomp not in (0, self.compid)
            and mtype != "SET_POSITION_TARGET_LOCAL_NED"
        ):
            self.counters["other_component"] += 1
            return
        handler = self.handlers.get(mtype)
        if handler is None:
            self.counters["unhandled"] += 1
            self._unknown_logged.add(mtype)
            return
        try:
            handler(msg)
        except Exception:  # a handler bug must not stop the vehicle
            self.counters["handler_error"] += 1

    def pack(self, msg: Any) -> bytes:
        """Pack ``msg`` with the next sequence number (and advance it)."""
        tx = self.tx
        tx.seq = int(self._seq[self.index])
        frame = msg.pack(tx)
        self._seq[self.index] = (tx.seq + 1) & 0xFF
        return frame

    def send(self, msg: Any) -> None:
        """Queue one message for this tick's datagram(s) (sequence numbers in queue order)."""
        self.out.append(self.pack(msg))
        self._pending.add(self.index)

    def send_bytes(self, frame: bytes) -> None:
        """Queue one already packed frame."""
        self.out.append(frame)
        self._pending.add(self.index)

    def send_block(self, block: bytes | memoryview, frames: int) -> None:
        """Send ``frames`` already packed, concatenated frames (< :data:`MAX_DATAGRAM` bytes)
        after the queued ones: one datagram when nothing is queued."""
        if self.out:
            self.flush(block, frames)
            return
        try:
            self.sock.sendto(block, self._remote)  # type: ignore[arg-type]
            self.sent_datagrams += 1
            self.sent_frames += frames
        except OSError:
            self.counters["send_error"] += 1

    def flush(self, block: bytes | memoryview = b"", block_frames: int = 0) -> None:
        """Send the queued frames (then ``block``, ``block_frames`` concatenated frames),
        several per datagram."""
        if not self.out and not block_frames:
            return
        frames, self.out = self.out, []
        if self.remote is None:
            return
        if block_frames:
            frames.append(bytes(block))
        buf = b""
        for f in frames:
            if buf and len(buf) + len(f) > MAX_DATAGRAM:
                self._sendto(buf)
                buf = b""
            buf += f
        if buf:
            self._sendto(buf)
        self.sent_frames += len(frames) + max(block_frames - 1, 0)

    def _sendto(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.remote)  # type: ignore[arg-type]
            self.sent_datagrams += 1
        except OSError:
            self.counters["send_error"] += 1

    def drain_events(self) -> None:
        """Send the autopilot's queued STATUSTEXTs."""
        if self.ap.events:
            for severity, text in self.ap.events:
                self.send(self.tx.statustext_encode(severity, text.encode()[:50]))
            self.ap.events.clear()

    # ------------------------------------------------------------------ handlers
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
        force = abs(p[1] - apl.FORCE_MAGIC) < 0.5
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
        if msg_id not in tel.COLUMN:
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
        if msg_id in tel.COLUMN or msg_id == tel.MSG_GPS_GLOBAL_ORIGIN:
            self._send_requested(msg_id)
            return mavlink.MAV_RESULT_ACCEPTED
        return mavlink.MAV_RESULT_UNSUPPORTED

    def _send_requested(self, msg_id: int) -> None:
        """Send one requested message, unless it needs the EKF origin the vehicle does not have
        yet (:data:`telemetry.NEEDS_ORIGIN`: accepted, and nothing sent, as ArduPilot)."""
        if msg_id in tel.NEEDS_ORIGIN and not self.ap.origin_set(self.now_s):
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
        sp = apl.AttitudeSetpoint(euler, rates_sp, rates_used, thrust_norm)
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
        if not self.ap.on_position_setpoint(apl.PositionSetpoint(pos, vel, yaw), self.now_s):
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


#: PX4 SITL's GCS link ("Normal" mode), as measured on ../shared/px4-sitl with SIH (rates of the
#: messages vehiclesim has; the SITL's high link data rate scales its Normal rates up to ~50 Hz)
GCS_RATES_HZ: dict[int, float] = {
    pers.MSG_HEARTBEAT: 1.0,
    pers.MSG_SYS_STATUS: 1.0,
    pers.MSG_EXTENDED_SYS_STATE: 1.0,
    pers.MSG_ATTITUDE: 50.0,
    pers.MSG_ATTITUDE_QUATERNION: 50.0,
    pers.MSG_LOCAL_POSITION_NED: 50.0,
    pers.MSG_GLOBAL_POSITION_INT: 50.0,
    pers.MSG_HOME_POSITION: 0.5,
    pers.MSG_BATTERY_STATUS: 0.5,
    pers.MSG_ATTITUDE_TARGET: 50.0,
}
GCS_BIND_PORT_BASE = 18570  # PX4 SITL: instance i's GCS link binds 18570 + i ...
GCS_REMOTE = ("127.0.0.1", 14550)  # ... and sends to 14550 (every instance: one ground station)


class GcsLinks:
    """PX4 SITL's second MAVLink link per vehicle: the ground station's (QGroundControl, MAVProxy).

    Vehicle ``i`` binds ``sockets[i]`` (PX4: 18570 + i) and sends to ``remote`` (PX4: 14550) at
    the :data:`GCS_RATES_HZ` rates, with its own sequence numbers, its own message intervals and
    its own remote (the source of the first datagram that arrives, as on the API link).
    Datagrams from the ground station go through one :class:`Endpoint` per vehicle on the same
    autopilot (commands, parameters, heartbeats, SET_MESSAGE_INTERVAL for this link only).
    :meth:`tick` (once per physics tick) reads what arrived and sends what is due.
    """

    def __init__(
        self,
        autopilots: list[apl.Autopilot],
        sockets: list[socket.socket],
        remote: tuple[str, int] | None,
        snapshot: Callable[[], tel.Snapshot],
        statuses: list[tel.VehicleStatus],
        sysids: np.ndarray,
    ) -> None:
        n = len(autopilots)
        self.schedule = tel.Schedule(n, GCS_RATES_HZ)
        self.seq = np.zeros(n, dtype=np.int64)
        self.remote_known = np.zeros(n, dtype=bool)
        self.pending: set[int] = set()
        self.snapshot = snapshot
        self.statuses = statuses
        self.sysids = sysids
        self.endpoints = [
            Endpoint(
                i, ap, sock, remote, self.schedule, snapshot, statuses[i],
                seq=self.seq, remote_known=self.remote_known, pending=self.pending,
            )
            for i, (ap, sock) in enumerate(zip(autopilots, sockets, strict=True))
        ]  # fmt: skip

    def tick(self, now_s: float) -> None:
        """Handle the ground station's datagrams, then send this link's telemetry due now."""
        for ep in self.endpoints:
            ep.poll(now_s)
        due = self.schedule.due(now_s)
        due &= self.remote_known[:, None]
        if due.any():
            packed = tel.pack_due(
                due, self.snapshot(), self.statuses, self.seq, self.sysids, self._fallback
            )
            eps = self.endpoints
            mv = memoryview(packed.buffer)
            for i, a, b, k in zip(
                packed.vehicle.tolist(), packed.start.tolist(), packed.end.tolist(),
                packed.count.tolist(), strict=True,
            ):  # fmt: skip
                eps[i].send_block(mv[a:b], k)
        for i in sorted(self.pending):
            self.endpoints[i].flush()
        self.pending.clear()

    def _fallback(self, msg_id: int, i: int, seq: int) -> bytes:
        tx = self.endpoints[i].tx
        tx.seq = seq
        return tel.build(msg_id, i, self.snapshot(), tx, self.statuses[i]).pack(tx)

    def close(self) -> None:
        for ep in self.endpoints:
            with contextlib.suppress(OSError):
                ep.sock.close()
