"""The wire format of the bus messages (:mod:`coordinator.bus.messages`): versioned, compact.

Every payload starts with a 3-byte header ``magic (0xF5), version (1), kind`` (``struct "<BBB"``).
All multi-byte fields are little-endian, with no padding.

High-rate messages are fixed binary layouts (``struct``); vectors are float32 (0.1 mm at 1 km is
plenty for the law), time stamps float64 seconds:

* ``STATE`` (kind 1): header, ``u8 id_len, id (ASCII)``, then ``"<Id3f3f3f2f2fH"`` (66 bytes):
  seq, stamp_s, pos_ned_m, vel_ned_mps, euler_rad (roll, pitch, yaw), xi, xi_dot, flags.
* ``SETPOINT`` (kind 2): header, id, then ``"<Id4ff2f2f2f"`` (56 bytes): seq, stamp_s, q_wxyz,
  thrust_norm, consensus_err_m, acc_cmd_mps2, leader_u_mps2.
* ``STATUS`` (kind 3): header, id, then ``"<IdBffIff"`` (33 bytes): seq, stamp_s, armed,
  heartbeat_age_s, msg_rate_hz, dropped, battery_frac, battery_v; then ``u8 len + UTF-8`` mode and
  ``u8 len + UTF-8`` autopilot.
* ``SNAPSHOT`` (kind 7): header, ``"<d"`` stamp_s, ``u16`` count of state frames, each ``u16 len``
  + a complete STATE payload, then ``u16`` count of status frames, each ``u16 len`` + a STATUS
  payload.

Low-rate, variable messages are a compact UTF-8 JSON object after the header: ``METRICS`` (4),
``COMMAND`` (5), ``EVENT`` (6); an unknown or missing JSON field is rejected
(:mod:`coordinator.bus.wire_json`).

:func:`decode` never raises anything but :class:`BusDecodeError` (unknown magic, version or kind,
a wrong length, bad UTF-8 or JSON, non-finite state values), so a receive callback counts the
error and carries on.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from typing import Any

from coordinator.bus.keys import KeyNameError, vehicle_id
from coordinator.bus.messages import (
    BusDecodeError,
    BusEncodeError,
    CommandMsg,
    EventMsg,
    M,
    Message,
    MetricsMsg,
    MsgKind,
    SetpointMsg,
    SnapshotMsg,
    StatusMsg,
    VehicleStateMsg,
    trusted,
)
from coordinator.bus.wire_json import (
    decode_command,
    decode_event,
    decode_metrics,
    encode_command,
    encode_event,
    encode_metrics,
)

MAGIC = 0xF5
VERSION = 1

HEADER = struct.Struct("<BBB")
STATE_BODY = struct.Struct("<Id3f3f3f2f2fH")
SETPOINT_BODY = struct.Struct("<Id4ff2f2f2f")
STATUS_BODY = struct.Struct("<IdBffIff")
_U8 = struct.Struct("<B")
_U16 = struct.Struct("<H")
_F64 = struct.Struct("<d")

_U32_MAX = 0xFFFFFFFF


# --------------------------------------------------------------------------- encoding


def _header(kind: MsgKind) -> bytes:
    return HEADER.pack(MAGIC, VERSION, kind)


def _id_bytes(vid: str) -> bytes:
    raw = vid.encode("ascii")
    return _U8.pack(len(raw)) + raw


def _short_str(value: str, what: str, message: str) -> bytes:
    raw = value.encode("utf-8")
    if len(raw) > 255:
        raise BusEncodeError(message, f"{what} longer than 255 bytes")
    return _U8.pack(len(raw)) + raw


def _check_u32(value: int, what: str, message: str) -> None:
    if not 0 <= value <= _U32_MAX:
        raise BusEncodeError(message, f"{what}={value} is not a u32")


def _encode_state(m: VehicleStateMsg) -> bytes:
    _check_u32(m.seq, "seq", "VehicleStateMsg")
    vals = (*m.pos_ned_m, *m.vel_ned_mps, *m.euler_rad, *m.xi, *m.xi_dot)
    if not math.isfinite(m.stamp_s + sum(vals)):
        raise BusEncodeError("VehicleStateMsg", "non-finite value")
    if not 0 <= m.flags <= 0xFFFF:
        raise BusEncodeError("VehicleStateMsg", f"flags={m.flags} is not a u16")
    try:
        body = STATE_BODY.pack(m.seq, m.stamp_s, *vals, m.flags)
    except (struct.error, OverflowError) as exc:
        raise BusEncodeError("VehicleStateMsg", str(exc)) from None
    return _header(MsgKind.STATE) + _id_bytes(m.vehicle_id) + body


def _encode_setpoint(m: SetpointMsg) -> bytes:
    _check_u32(m.seq, "seq", "SetpointMsg")
    vals = (*m.q_wxyz, m.thrust_norm, *m.consensus_err_m, *m.acc_cmd_mps2, *m.leader_u_mps2)
    if not math.isfinite(m.stamp_s + sum(vals)):
        raise BusEncodeError("SetpointMsg", "non-finite value")
    try:
        body = SETPOINT_BODY.pack(m.seq, m.stamp_s, *vals)
    except (struct.error, OverflowError) as exc:
        raise BusEncodeError("SetpointMsg", str(exc)) from None
    return _header(MsgKind.SETPOINT) + _id_bytes(m.vehicle_id) + body


def _encode_status(m: StatusMsg) -> bytes:
    _check_u32(m.seq, "seq", "StatusMsg")
    _check_u32(m.dropped, "dropped", "StatusMsg")
    try:
        body = STATUS_BODY.pack(
            m.seq,
            m.stamp_s,
            1 if m.armed else 0,
            m.heartbeat_age_s,
            m.msg_rate_hz,
            m.dropped,
            m.battery_frac,
            m.battery_v,
        )
    except (struct.error, OverflowError) as exc:
        raise BusEncodeError("StatusMsg", str(exc)) from None
    return (
        _header(MsgKind.STATUS)
        + _id_bytes(m.vehicle_id)
        + body
        + _short_str(m.mode, "mode", "StatusMsg")
        + _short_str(m.autopilot, "autopilot", "StatusMsg")
    )


def _encode_snapshot(m: SnapshotMsg) -> bytes:
    if len(m.states) > 0xFFFF or len(m.statuses) > 0xFFFF:
        raise BusEncodeError("SnapshotMsg", "more than 65535 entries")
    parts = [_header(MsgKind.SNAPSHOT), _F64.pack(m.stamp_s), _U16.pack(len(m.states))]
    for s in m.states:
        frame = _encode_state(s)
        parts += [_U16.pack(len(frame)), frame]
    parts.append(_U16.pack(len(m.statuses)))
    for st in m.statuses:
        frame = _encode_status(st)
        parts += [_U16.pack(len(frame)), frame]
    return b"".join(parts)


# each encoder takes its own message type: the dict is keyed by that type
_ENCODERS: dict[type, Callable[[Any], bytes]] = {
    VehicleStateMsg: _encode_state,
    SetpointMsg: _encode_setpoint,
    StatusMsg: _encode_status,
    MetricsMsg: lambda m: _header(MsgKind.METRICS) + encode_metrics(m),
    CommandMsg: lambda m: _header(MsgKind.COMMAND) + encode_command(m),
    EventMsg: lambda m: _header(MsgKind.EVENT) + encode_event(m),
    SnapshotMsg: _encode_snapshot,
}


def encode(msg: Message) -> bytes:
    """The wire bytes of ``msg`` (header + body); :class:`BusEncodeError` if out of range."""
    try:
        enc = _ENCODERS[type(msg)]
    except KeyError:
        raise BusEncodeError(type(msg).__name__, "not a bus message type") from None
    return enc(msg)


# --------------------------------------------------------------------------- decoding


def _read_id(data: bytes, kind: int) -> tuple[str, int]:
    if len(data) < HEADER.size + 1:
        raise BusDecodeError("truncated before the vehicle id", kind)
    n = data[HEADER.size]
    start = HEADER.size + 1
    if n == 0 or len(data) < start + n:
        raise BusDecodeError(f"bad vehicle id length {n}", kind)
    try:
        vid = vehicle_id(data[start : start + n].decode("ascii"))
    except (UnicodeDecodeError, KeyNameError) as exc:
        raise BusDecodeError(f"bad vehicle id: {exc}", kind) from None
    return vid, start + n


def _read_short_str(data: bytes, off: int, what: str, kind: int) -> tuple[str, int]:
    if len(data) < off + 1:
        raise BusDecodeError(f"truncated before {what}", kind)
    n = data[off]
    end = off + 1 + n
    if len(data) < end:
        raise BusDecodeError(f"truncated {what}", kind)
    try:
        return data[off + 1 : end].decode("utf-8"), end
    except UnicodeDecodeError:
        raise BusDecodeError(f"{what} is not UTF-8", kind) from None


def _fixed_body(data: bytes, off: int, body: struct.Struct, kind: int) -> tuple[Any, ...]:
    if len(data) - off != body.size:
        raise BusDecodeError(f"body is {len(data) - off} bytes, expected {body.size}", kind)
    return body.unpack_from(data, off)


def _decode_state(data: bytes) -> VehicleStateMsg:
    k = MsgKind.STATE
    vid, off = _read_id(data, k)
    v = _fixed_body(data, off, STATE_BODY, k)
    if not math.isfinite(sum(v[1:16])):
        raise BusDecodeError("non-finite state value", k)
    return trusted(
        VehicleStateMsg, (vid, v[0], v[1], v[2:5], v[5:8], v[8:11], v[11:13], v[13:15], v[15])
    )


def _decode_setpoint(data: bytes) -> SetpointMsg:
    k = MsgKind.SETPOINT
    vid, off = _read_id(data, k)
    v = _fixed_body(data, off, SETPOINT_BODY, k)
    if not math.isfinite(sum(v[1:])):
        raise BusDecodeError("non-finite setpoint value", k)
    return trusted(SetpointMsg, (vid, v[0], v[1], v[2:6], v[6], v[7:9], v[9:11], v[11:13]))


def _decode_status(data: bytes) -> StatusMsg:
    k = MsgKind.STATUS
    vid, off = _read_id(data, k)
    end = off + STATUS_BODY.size
    if len(data) < end:
        raise BusDecodeError("truncated status body", k)
    seq, stamp_s, armed, hb, rate, dropped, bfrac, bv = STATUS_BODY.unpack_from(data, off)
    if armed > 1:
        raise BusDecodeError(f"armed byte {armed} is not 0 or 1", k)
    mode, off = _read_short_str(data, end, "mode", k)
    autopilot, off = _read_short_str(data, off, "autopilot", k)
    if off != len(data):
        raise BusDecodeError(f"{len(data) - off} trailing bytes", k)
    return StatusMsg(vid, seq, stamp_s, mode, bool(armed), autopilot, hb, rate, dropped, bfrac, bv)


def _frames(data: bytes, off: int, kind: int) -> tuple[list[bytes], int]:
    if len(data) < off + 2:
        raise BusDecodeError("truncated frame count", kind)
    (count,) = _U16.unpack_from(data, off)
    off += 2
    frames = []
    for _ in range(count):
        if len(data) < off + 2:
            raise BusDecodeError("truncated frame length", kind)
        (n,) = _U16.unpack_from(data, off)
        off += 2
        if len(data) < off + n:
            raise BusDecodeError("truncated frame", kind)
        frames.append(data[off : off + n])
        off += n
    return frames, off


def _decode_snapshot(data: bytes) -> SnapshotMsg:
    k = MsgKind.SNAPSHOT
    off = HEADER.size
    if len(data) < off + _F64.size:
        raise BusDecodeError("truncated snapshot stamp", k)
    (stamp_s,) = _F64.unpack_from(data, off)
    state_frames, off = _frames(data, off + _F64.size, k)
    status_frames, off = _frames(data, off, k)
    if off != len(data):
        raise BusDecodeError(f"{len(data) - off} trailing bytes", k)
    states = tuple(decode_as(f, VehicleStateMsg) for f in state_frames)
    statuses = tuple(decode_as(f, StatusMsg) for f in status_frames)
    return SnapshotMsg(stamp_s, states, statuses)


_DECODERS: dict[int, Callable[[bytes], Message]] = {
    MsgKind.STATE: _decode_state,
    MsgKind.SETPOINT: _decode_setpoint,
    MsgKind.STATUS: _decode_status,
    MsgKind.METRICS: lambda raw: decode_metrics(raw[HEADER.size :]),
    MsgKind.COMMAND: lambda raw: decode_command(raw[HEADER.size :]),
    MsgKind.EVENT: lambda raw: decode_event(raw[HEADER.size :]),
    MsgKind.SNAPSHOT: _decode_snapshot,
}

_KINDS: dict[int, MsgKind] = {int(k): k for k in MsgKind}

_KIND_OF: dict[type, MsgKind] = {
    VehicleStateMsg: MsgKind.STATE,
    SetpointMsg: MsgKind.SETPOINT,
    StatusMsg: MsgKind.STATUS,
    MetricsMsg: MsgKind.METRICS,
    CommandMsg: MsgKind.COMMAND,
    EventMsg: MsgKind.EVENT,
    SnapshotMsg: MsgKind.SNAPSHOT,
}


def peek_kind(data: bytes) -> MsgKind:
    """Check the header (magic, version, known kind) and return the kind."""
    if len(data) < HEADER.size:
        raise BusDecodeError(f"{len(data)} bytes is shorter than the header")
    magic, version, kind = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise BusDecodeError(f"bad magic 0x{magic:02x}")
    if version != VERSION:
        raise BusDecodeError(f"unknown version {version} (this codec speaks {VERSION})", kind)
    try:
        return _KINDS[kind]
    except KeyError:
        raise BusDecodeError(f"unknown kind {kind}", kind) from None


def decode(data: bytes | bytearray | memoryview) -> Message:
    """The message in ``data``; :class:`BusDecodeError` (and nothing else) if it is not one."""
    raw = bytes(data)
    return _run(peek_kind(raw), raw)


def _run(kind: MsgKind, raw: bytes) -> Message:
    try:
        return _DECODERS[kind](raw)
    except BusDecodeError:
        raise
    except Exception as exc:  # a defence in depth: a receive callback must never crash
        raise BusDecodeError(f"{type(exc).__name__}: {exc}", kind) from None


def decode_as(data: bytes | bytearray | memoryview, cls: type[M]) -> M:
    """:func:`decode`, and check that the message is a ``cls``."""
    raw = bytes(data)
    kind = peek_kind(raw)
    want = _KIND_OF[cls]
    if kind != want:
        raise BusDecodeError(f"expected kind {want.name}, got {kind.name}", kind)
    return _run(kind, raw)  # type: ignore[return-value]  # the kind check makes it a cls
