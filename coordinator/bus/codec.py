"""Versioned, compact codec of the messages formup puts on Zenoh.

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
``COMMAND`` (5), ``EVENT`` (6); an unknown or missing JSON field is rejected.

Time base: ``stamp_s`` is the sender's clock at the moment the data was sampled (the agent's
injectable clock; by default ``time.monotonic()``, comparable only between processes of one host).
A multi-host swarm gives its agents a synchronised wall clock (NTP/PTP) so that receivers may take
``now - stamp_s`` as the data age; otherwise a receiver measures age from its own receipt time.

:func:`decode` never raises anything but :class:`BusDecodeError` (unknown magic, version or kind,
a wrong length, bad UTF-8 or JSON, non-finite state values), so a receive callback counts the
error and carries on.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from enum import IntEnum, IntFlag
from typing import Any, TypeVar

from coordinator.bus.keys import KeyNameError, vehicle_id
from coordinator.errors import FormupError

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


class MsgKind(IntEnum):
    """Third header byte."""

    STATE = 1
    SETPOINT = 2
    STATUS = 3
    METRICS = 4
    COMMAND = 5
    EVENT = 6
    SNAPSHOT = 7


class StateFlags(IntFlag):
    """Bits of ``VehicleStateMsg.flags`` (u16)."""

    NONE = 0
    ARMED = 1
    OFFBOARD = 2
    POS_VALID = 4
    VEL_VALID = 8
    ATT_VALID = 16
    LANDED = 32
    LEADER = 64
    FAILSAFE = 128


class BusDecodeError(FormupError):
    """A payload is not a message this codec version understands.

    ``reason`` says why; ``kind`` is the header's kind byte when it could be read, else ``None``.
    """

    def __init__(self, reason: str, kind: int | None = None) -> None:
        self.reason = reason
        self.kind = kind
        super().__init__(f"bus decode error (kind {kind}): {reason}")


class BusEncodeError(FormupError):
    """A message cannot be encoded (a value out of its wire range, a non-finite state value)."""

    def __init__(self, message: str, reason: str) -> None:
        self.message = message
        self.reason = reason
        super().__init__(f"cannot encode {message}: {reason}")


def _vec(values: Any, n: int, name: str) -> tuple[float, ...]:
    out = tuple(float(v) for v in values)
    if len(out) != n:
        raise ValueError(f"{name} needs {n} components, got {len(out)}")
    return out


def _set(obj: object, name: str, value: object) -> None:
    object.__setattr__(obj, name, value)


@dataclass(frozen=True)
class VehicleStateMsg:
    """One vehicle's state as the agent saw it (published at the control rate).

    ``pos_ned_m`` (m) and ``vel_ned_mps`` (m/s) are NED; ``euler_rad`` is MAVLink's ZYX
    (roll, pitch, yaw) of the FRD body; ``xi`` and ``xi_dot`` are the law's planar xi variable and
    its rate in the paper's axes (x north, y east); ``stamp_s`` is the sample time in the sender's
    time base (module docstring); ``seq`` is a u32 counter; ``flags`` are :class:`StateFlags`.
    """

    vehicle_id: str
    seq: int
    stamp_s: float
    pos_ned_m: tuple[float, float, float]
    vel_ned_mps: tuple[float, float, float]
    euler_rad: tuple[float, float, float]
    xi: tuple[float, float] = (0.0, 0.0)
    xi_dot: tuple[float, float] = (0.0, 0.0)
    flags: int = 0

    def __post_init__(self) -> None:
        _set(self, "vehicle_id", vehicle_id(self.vehicle_id))
        _set(self, "pos_ned_m", _vec(self.pos_ned_m, 3, "pos_ned_m"))
        _set(self, "vel_ned_mps", _vec(self.vel_ned_mps, 3, "vel_ned_mps"))
        _set(self, "euler_rad", _vec(self.euler_rad, 3, "euler_rad"))
        _set(self, "xi", _vec(self.xi, 2, "xi"))
        _set(self, "xi_dot", _vec(self.xi_dot, 2, "xi_dot"))
        _set(self, "flags", int(self.flags))


@dataclass(frozen=True)
class SetpointMsg:
    """The attitude target an agent sent, with the law's terms.

    ``q_wxyz`` FRD->NED unit quaternion; ``thrust_norm`` (1 = hover, eq. 3); in the paper's axes:
    ``consensus_err_m`` the neighbour consensus error sum_j a_ij((p_i - d_i) - (p_j - d_j)),
    ``acc_cmd_mps2`` the commanded horizontal acceleration, ``leader_u_mps2`` the leader's
    reference-tracking input (zeros on followers).
    """

    vehicle_id: str
    seq: int
    stamp_s: float
    q_wxyz: tuple[float, float, float, float]
    thrust_norm: float
    consensus_err_m: tuple[float, float] = (0.0, 0.0)
    acc_cmd_mps2: tuple[float, float] = (0.0, 0.0)
    leader_u_mps2: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        _set(self, "vehicle_id", vehicle_id(self.vehicle_id))
        _set(self, "q_wxyz", _vec(self.q_wxyz, 4, "q_wxyz"))
        _set(self, "thrust_norm", float(self.thrust_norm))
        _set(self, "consensus_err_m", _vec(self.consensus_err_m, 2, "consensus_err_m"))
        _set(self, "acc_cmd_mps2", _vec(self.acc_cmd_mps2, 2, "acc_cmd_mps2"))
        _set(self, "leader_u_mps2", _vec(self.leader_u_mps2, 2, "leader_u_mps2"))


@dataclass(frozen=True)
class StatusMsg:
    """Link and autopilot health of one vehicle (~1-5 Hz).

    ``mode`` the autopilot's mode name; ``autopilot`` its profile (``"px4"``, ``"ardupilot"``);
    ``heartbeat_age_s`` since the last HEARTBEAT; ``msg_rate_hz`` MAVLink messages received per
    second; ``dropped`` messages lost (sequence gaps, u32); ``battery_frac`` in 0..1 and
    ``battery_v`` (V), NaN when unknown.
    """

    vehicle_id: str
    seq: int
    stamp_s: float
    mode: str
    armed: bool
    autopilot: str
    heartbeat_age_s: float
    msg_rate_hz: float
    dropped: int = 0
    battery_frac: float = math.nan
    battery_v: float = math.nan

    def __post_init__(self) -> None:
        _set(self, "vehicle_id", vehicle_id(self.vehicle_id))
        _set(self, "armed", bool(self.armed))

    def __eq__(self, other: object) -> bool:  # NaN battery compares equal to NaN
        if not isinstance(other, StatusMsg):
            return NotImplemented
        return _status_tuple(self) == _status_tuple(other)

    __hash__ = None  # type: ignore[assignment]


def _status_tuple(m: StatusMsg) -> tuple[Any, ...]:
    def nan_safe(x: float) -> Any:
        return "nan" if math.isnan(x) else x

    return (
        m.vehicle_id,
        m.seq,
        m.stamp_s,
        m.mode,
        m.armed,
        m.autopilot,
        m.heartbeat_age_s,
        m.msg_rate_hz,
        m.dropped,
        nan_safe(m.battery_frac),
        nan_safe(m.battery_v),
    )


@dataclass(frozen=True)
class MetricsMsg:
    """Formation metrics of the swarm (published by the supervisor, ~1-10 Hz).

    ``vehicle_err_m[i]`` |p_i - p_c - d_i| (m); ``edge_err_m[(i, j)]`` |(p_i - p_j) - (d_i - d_j)|
    (m); ``centroid_err_m`` |p_c - p_ref| (m); ``lambda2`` algebraic connectivity of the graph;
    ``neighbour_age_s[i][j]`` age of j's latest state at agent i (s); ``loop_latency_s[i]`` and
    ``loop_jitter_s[i]`` agent i's state-in -> setpoint-out latency median and its spread (s);
    for the top-down view, in the paper's axes (x north, y east, m): ``centroid_m`` the weighted
    centroid, ``reference_m`` the leader's reference, ``desired_m[i]`` centroid + slot of i;
    ``edges`` (i, j): i receives from j; ``leader`` its id; ``phase`` the mission step's name.
    """

    seq: int
    stamp_s: float
    vehicle_err_m: Mapping[str, float] = field(default_factory=dict)
    edge_err_m: Mapping[tuple[str, str], float] = field(default_factory=dict)
    centroid_err_m: float = 0.0
    lambda2: float = 0.0
    neighbour_age_s: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    loop_latency_s: Mapping[str, float] = field(default_factory=dict)
    loop_jitter_s: Mapping[str, float] = field(default_factory=dict)
    centroid_m: tuple[float, float] = (math.nan, math.nan)
    reference_m: tuple[float, float] = (math.nan, math.nan)
    desired_m: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    edges: tuple[tuple[str, str], ...] = ()
    leader: str = ""
    phase: str = ""

    def __eq__(self, other: object) -> bool:  # NaN (unknown) positions compare equal
        if not isinstance(other, MetricsMsg):
            return NotImplemented
        return _encode_metrics(self) == _encode_metrics(other)

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True)
class CommandMsg:
    """A command to the swarm from a mission script or the dashboard.

    ``command`` e.g. ``"takeoff"``, ``"start"``, ``"hold"``, ``"land"``; ``args`` JSON-able
    arguments; ``command_id`` correlates the :class:`EventMsg` replies; ``source`` who sent it.
    """

    command: str
    command_id: str
    args: Mapping[str, Any] = field(default_factory=dict)
    source: str = ""
    stamp_s: float = 0.0


@dataclass(frozen=True)
class EventMsg:
    """A reply to a command, or mission progress.

    ``state`` one of ``accepted, rejected, running, done, failed, info``; ``command_id`` the
    command it answers (``""`` for unsolicited events); ``detail`` one human line; ``data`` extras.
    """

    state: str
    command_id: str = ""
    detail: str = ""
    data: Mapping[str, Any] = field(default_factory=dict)
    stamp_s: float = 0.0


@dataclass(frozen=True)
class SnapshotMsg:
    """The swarm's latest states and statuses, as a queryable answers them."""

    stamp_s: float
    states: tuple[VehicleStateMsg, ...] = ()
    statuses: tuple[StatusMsg, ...] = ()

    def __post_init__(self) -> None:
        _set(self, "states", tuple(self.states))
        _set(self, "statuses", tuple(self.statuses))


Message = (
    VehicleStateMsg | SetpointMsg | StatusMsg | MetricsMsg | CommandMsg | EventMsg | SnapshotMsg
)
M = TypeVar("M")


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


def _json(kind: MsgKind, obj: dict[str, Any], message: str) -> bytes:
    try:
        text = json.dumps(obj, separators=(",", ":"), ensure_ascii=False)
    except (TypeError, ValueError) as exc:
        raise BusEncodeError(message, f"not JSON-able: {exc}") from None
    return _header(kind) + text.encode("utf-8")


def _encode_metrics(m: MetricsMsg) -> bytes:
    obj = {
        "seq": m.seq,
        "stamp_s": m.stamp_s,
        "vehicle_err_m": dict(m.vehicle_err_m),
        "edge_err_m": [[i, j, e] for (i, j), e in m.edge_err_m.items()],
        "centroid_err_m": m.centroid_err_m,
        "lambda2": m.lambda2,
        "neighbour_age_s": {i: dict(d) for i, d in m.neighbour_age_s.items()},
        "loop_latency_s": dict(m.loop_latency_s),
        "loop_jitter_s": dict(m.loop_jitter_s),
        "centroid_m": list(m.centroid_m),
        "reference_m": list(m.reference_m),
        "desired_m": {i: list(p) for i, p in m.desired_m.items()},
        "edges": [list(e) for e in m.edges],
        "leader": m.leader,
        "phase": m.phase,
    }
    return _json(MsgKind.METRICS, obj, "MetricsMsg")


def _encode_command(m: CommandMsg) -> bytes:
    obj = {
        "command": m.command,
        "id": m.command_id,
        "args": dict(m.args),
        "source": m.source,
        "stamp_s": m.stamp_s,
    }
    return _json(MsgKind.COMMAND, obj, "CommandMsg")


def _encode_event(m: EventMsg) -> bytes:
    obj = {
        "state": m.state,
        "id": m.command_id,
        "detail": m.detail,
        "data": dict(m.data),
        "stamp_s": m.stamp_s,
    }
    return _json(MsgKind.EVENT, obj, "EventMsg")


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


_ENCODERS: dict[type, Any] = {
    VehicleStateMsg: _encode_state,
    SetpointMsg: _encode_setpoint,
    StatusMsg: _encode_status,
    MetricsMsg: _encode_metrics,
    CommandMsg: _encode_command,
    EventMsg: _encode_event,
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


def trusted(cls: type[M], values: tuple[Any, ...]) -> M:
    """Build a frozen message from already-normalised values (skips ``__post_init__``, which
    would only redo the float/tuple conversions): for decode and for senders on a hot path that
    hand in exactly the field types (``str`` id, ``int``, ``float`` and float tuples)."""
    obj = object.__new__(cls)
    names = _FIELD_NAMES.get(cls)
    if names is None:
        names = _FIELD_NAMES[cls] = tuple(f.name for f in fields(cls))  # type: ignore[arg-type]
    obj.__dict__.update(zip(names, values, strict=True))
    return obj


_FIELD_NAMES: dict[type, tuple[str, ...]] = {}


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


def _load_json(data: bytes, kind: int, fields: dict[str, tuple[type, ...]]) -> dict[str, Any]:
    try:
        obj = json.loads(data[HEADER.size :].decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise BusDecodeError(f"bad JSON body: {exc}", kind) from None
    if not isinstance(obj, dict):
        raise BusDecodeError("JSON body is not an object", kind)
    if set(obj) != set(fields):
        extra = sorted(set(obj) - set(fields))
        missing = sorted(set(fields) - set(obj))
        raise BusDecodeError(f"JSON fields: unknown {extra}, missing {missing}", kind)
    for name, types in fields.items():
        value = obj[name]
        if isinstance(value, bool) and bool not in types:
            raise BusDecodeError(f"field {name!r} has type bool", kind)
        if not isinstance(value, types):
            raise BusDecodeError(f"field {name!r} has type {type(value).__name__}", kind)
    return obj


_NUM = (int, float)


def _str_float_map(value: dict[str, Any], name: str, kind: int) -> dict[str, float]:
    out: dict[str, float] = {}
    for k, v in value.items():
        if isinstance(v, bool) or not isinstance(v, _NUM):
            raise BusDecodeError(f"{name}[{k!r}] is not a number", kind)
        out[k] = float(v)
    return out


def _decode_metrics(data: bytes) -> MetricsMsg:
    k = MsgKind.METRICS
    o = _load_json(
        data,
        k,
        {
            "seq": (int,),
            "stamp_s": _NUM,
            "vehicle_err_m": (dict,),
            "edge_err_m": (list,),
            "centroid_err_m": _NUM,
            "lambda2": _NUM,
            "neighbour_age_s": (dict,),
            "loop_latency_s": (dict,),
            "loop_jitter_s": (dict,),
            "centroid_m": (list,),
            "reference_m": (list,),
            "desired_m": (dict,),
            "edges": (list,),
            "leader": (str,),
            "phase": (str,),
        },
    )
    pairs = [o["centroid_m"], o["reference_m"], *o["desired_m"].values()]
    if not all(
        isinstance(p, list)
        and len(p) == 2
        and all(isinstance(c, _NUM) and not isinstance(c, bool) for c in p)
        for p in pairs
    ):
        raise BusDecodeError("centroid_m, reference_m, desired_m need [x, y] numbers", k)
    if not all(
        isinstance(e, list) and len(e) == 2 and all(isinstance(c, str) for c in e)
        for e in o["edges"]
    ):
        raise BusDecodeError("edges entries must be [i, j] strings", k)
    edges: dict[tuple[str, str], float] = {}
    for e in o["edge_err_m"]:
        ok = (
            isinstance(e, list)
            and len(e) == 3
            and isinstance(e[0], str)
            and isinstance(e[1], str)
            and isinstance(e[2], _NUM)
            and not isinstance(e[2], bool)
        )
        if not ok:
            raise BusDecodeError(f"edge_err_m entry {e!r} is not [i, j, err]", k)
        edges[(e[0], e[1])] = float(e[2])
    ages: dict[str, dict[str, float]] = {}
    for i, d in o["neighbour_age_s"].items():
        if not isinstance(d, dict):
            raise BusDecodeError(f"neighbour_age_s[{i!r}] is not an object", k)
        ages[i] = _str_float_map(d, f"neighbour_age_s[{i!r}]", k)
    return MetricsMsg(
        seq=o["seq"],
        stamp_s=float(o["stamp_s"]),
        vehicle_err_m=_str_float_map(o["vehicle_err_m"], "vehicle_err_m", k),
        edge_err_m=edges,
        centroid_err_m=float(o["centroid_err_m"]),
        lambda2=float(o["lambda2"]),
        neighbour_age_s=ages,
        loop_latency_s=_str_float_map(o["loop_latency_s"], "loop_latency_s", k),
        loop_jitter_s=_str_float_map(o["loop_jitter_s"], "loop_jitter_s", k),
        centroid_m=(float(o["centroid_m"][0]), float(o["centroid_m"][1])),
        reference_m=(float(o["reference_m"][0]), float(o["reference_m"][1])),
        desired_m={str(i): (float(p[0]), float(p[1])) for i, p in o["desired_m"].items()},
        edges=tuple((e[0], e[1]) for e in o["edges"]),
        leader=o["leader"],
        phase=o["phase"],
    )


def _decode_command(data: bytes) -> CommandMsg:
    o = _load_json(
        data,
        MsgKind.COMMAND,
        {"command": (str,), "id": (str,), "args": (dict,), "source": (str,), "stamp_s": _NUM},
    )
    return CommandMsg(o["command"], o["id"], o["args"], o["source"], float(o["stamp_s"]))


_EVENT_STATES = frozenset({"accepted", "rejected", "running", "done", "failed", "info"})


def _decode_event(data: bytes) -> EventMsg:
    k = MsgKind.EVENT
    o = _load_json(
        data,
        k,
        {"state": (str,), "id": (str,), "detail": (str,), "data": (dict,), "stamp_s": _NUM},
    )
    if o["state"] not in _EVENT_STATES:
        raise BusDecodeError(f"unknown event state {o['state']!r}", k)
    return EventMsg(o["state"], o["id"], o["detail"], o["data"], float(o["stamp_s"]))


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


_DECODERS: dict[int, Any] = {
    MsgKind.STATE: _decode_state,
    MsgKind.SETPOINT: _decode_setpoint,
    MsgKind.STATUS: _decode_status,
    MsgKind.METRICS: _decode_metrics,
    MsgKind.COMMAND: _decode_command,
    MsgKind.EVENT: _decode_event,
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


def _run(kind: MsgKind, raw: bytes) -> Any:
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
    return _run(kind, raw)  # type: ignore[no-any-return]
