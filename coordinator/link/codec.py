"""MAVLink 2 codec: pymavlink's ``MAVLink`` object, robust parsing, counters, a fast path.

Receive path
------------
:meth:`Codec.feed_datagram` parses one UDP datagram; :meth:`Codec.feed_stream` one chunk of a byte
stream (TCP, serial). pymavlink runs with ``robust_parsing = True``: garbage, a bad CRC or an
invalid header becomes a ``MAVLink_bad_data`` that is counted in :attr:`CodecCounters.bad_data`
and dropped, never an exception. A datagram that ends inside a frame is counted in
:attr:`CodecCounters.truncated` and the parser is reset, so it cannot poison the next datagram
(on a stream the tail is kept for the next chunk).

Sequence numbers per source (system id, component id) give :attr:`CodecCounters.lost_frames`:
a jump of ``1 <= gap < 128`` frames counts ``gap`` losses; larger jumps are taken as a restart or
reordering and not counted.

Fast path
---------
With ``fast=True`` each datagram is walked frame by frame (:meth:`Codec._walk`: MAVLink 2 and 1
headers, CRC per frame); valid frames are fast-decoded (hot ones), counted only (ids outside
:attr:`Codec.wanted`) or decoded by pymavlink's ``decode``; from the first odd frame (bad CRC or
prefix, signed without a key, unknown id, truncated) the rest of the datagram goes to pymavlink's
robust parser, so BAD_DATA, truncation and sequence-gap counts equal the pure-pymavlink path
exactly. The hot messages (ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED) are decoded by
:func:`fast_decode_frame` (and the walk) from their fixed layout (MAVLink 2, unsigned) into small
named tuples with pymavlink's field names and ``get_type()``/``get_srcSystem()``/
``get_srcComponent()``, and SET_ATTITUDE_TARGET is encoded by
:meth:`Codec.encode_set_attitude_target` without building a pymavlink message. Both are
byte-for-byte equal to pymavlink (tests/link/test_codec.py), including MAVLink 2's truncation of
trailing zero bytes of the payload (kept >= 1 byte) on encode and the zero re-extension on decode.
The walk also decodes HEARTBEAT, SYS_STATUS and EXTENDED_SYS_STATE (scalar fields only) into named
tuples built from pymavlink's own layout of them (``ordered_fieldnames`` and the struct format).
Everything else goes through pymavlink.

CRC is CRC-16/MCRF4XX seeded 0xFFFF over header[1:] + payload + crc_extra; ``fastcrc`` when
installed, else ``binascii.crc_hqx`` on bit-reversed bytes (the reflected CRC identity).

Whose frames (issue 16)
-----------------------
:attr:`Codec.sources` (the vehicle's (system id, component id) pairs, set by the link once the
target system is known) drops and counts (``foreign_ids``) valid frames of anyone else, in the
walk before any decode and on the pymavlink path alike. :attr:`Codec.signing` (a
:class:`~coordinator.link.signing.Signing`) turns on MAVLink 2 signing: the walk takes signed
frames (``len + 25`` bytes) and checks each signature and timestamp after its CRC, unsigned
frames are dropped and counted, pymavlink's parser (which holds no key) hands over what it
parsed for the same check, and both encoders sign what they send. :meth:`Codec.proves` is the
probe the UDP transport runs on a datagram from an address it has not accepted.
:attr:`Codec.other_heartbeats` remembers the identity (system id, component id -> autopilot) of
every vehicle HEARTBEAT dropped so (another id, unsigned or badly signed, or from an address
that never proved itself), nothing else of it: the link's connect timeout names the system ids
it hears instead of the one it wants.
"""

from __future__ import annotations

import binascii
import struct
from collections import namedtuple
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from pymavlink.dialects.v20 import common as mavlink

from coordinator.link.signing import OK as _SIG_OK
from coordinator.link.signing import Signing

MAVLinkMessage = Any  # pymavlink's MAVLink_message or a fast-path tuple (duck-typed)

_STX2 = 0xFD
_STX1 = 0xFE
_HDR2 = struct.Struct("<BBBBBBBHB")  # stx len incompat compat seq sys comp msgid_lo16 msgid_hi8
_CRC = struct.Struct("<H")
_HEAD2 = struct.Struct("<xBBxBBBHB")  # of a v2 frame: len incompat seq sys comp msgid_lo16 _hi8
_HEAD1 = struct.Struct("<xBBBBB")  # of a v1 frame: len seq sys comp msgid

_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))


def crc_mcrf4xx_hqx(data: bytes | bytearray | memoryview, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX continued from ``crc``, by the reflected-CRC identity.

    MCRF4XX is CRC-16/CCITT (``binascii.crc_hqx``) with reflected input and output, so
    ``mcrf4xx(d, c) = rev16(crc_hqx(rev8(d), rev16(c)))`` with bytewise bit reversal ``rev8``.
    """
    r = (_REV8[crc & 0xFF] << 8) | _REV8[crc >> 8]
    c = binascii.crc_hqx(bytes(data).translate(_REV8), r)
    return (_REV8[c & 0xFF] << 8) | _REV8[c >> 8]


try:  # pragma: no cover - depends on the environment
    import fastcrc

    _mcrf4xx_chain = fastcrc.crc16.mcrf4xx  # (data, crc) -> crc, any bytes-like data
except ImportError:  # pragma: no cover
    _mcrf4xx_chain = crc_mcrf4xx_hqx


def crc_mcrf4xx(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/MCRF4XX with seed 0xFFFF (MAVLink's X.25 checksum); ``fastcrc`` when installed."""
    return _mcrf4xx_chain(bytes(data), 0xFFFF)


@dataclass
class CodecCounters:
    """Receive and send counters of one link (all monotonically increasing)."""

    datagrams_in: int = 0
    bytes_in: int = 0
    frames_in: int = 0
    fast_frames_in: int = 0
    bad_data: int = 0
    truncated: int = 0
    lost_frames: int = 0
    frames_out: int = 0
    bytes_out: int = 0
    foreign_ids: int = 0  # valid frames from a (system, component) not in Codec.sources
    last_seq: dict[tuple[int, int], int] = field(default_factory=dict)
    skipped: dict[int, int] = field(default_factory=dict)  # msgid -> valid frames not decoded

    @property
    def skipped_frames(self) -> int:
        """Valid frames counted but not decoded (no consumer for their message id)."""
        return sum(self.skipped.values())

    def note_seq(self, src: tuple[int, int], seq: int) -> None:
        """Account one received sequence number for ``src`` (losses from the gap)."""
        last = self.last_seq.get(src)
        self.last_seq[src] = seq
        if last is not None:
            gap = (seq - last - 1) & 0xFF
            if 0 < gap < 128:
                self.lost_frames += gap


class FastAttitude(NamedTuple):
    """ATTITUDE (30): ZYX Euler angles of FRD in NED (rad) and body rates (rad/s)."""

    time_boot_ms: int
    roll: float
    pitch: float
    yaw: float
    rollspeed: float
    pitchspeed: float
    yawspeed: float
    srcSystem: int
    srcComponent: int

    def get_type(self) -> str:
        return "ATTITUDE"

    def get_srcSystem(self) -> int:
        return self.srcSystem

    def get_srcComponent(self) -> int:
        return self.srcComponent


class FastAttitudeQuaternion(NamedTuple):
    """ATTITUDE_QUATERNION (31): q1..q4 = w, x, y, z (FRD -> NED), body rates (rad/s)."""

    time_boot_ms: int
    q1: float
    q2: float
    q3: float
    q4: float
    rollspeed: float
    pitchspeed: float
    yawspeed: float
    srcSystem: int
    srcComponent: int

    def get_type(self) -> str:
        return "ATTITUDE_QUATERNION"

    def get_srcSystem(self) -> int:
        return self.srcSystem

    def get_srcComponent(self) -> int:
        return self.srcComponent


class FastLocalPositionNed(NamedTuple):
    """LOCAL_POSITION_NED (32): position (m) and velocity (m/s) in the local NED frame."""

    time_boot_ms: int
    x: float
    y: float
    z: float
    vx: float
    vy: float
    vz: float
    srcSystem: int
    srcComponent: int

    def get_type(self) -> str:
        return "LOCAL_POSITION_NED"

    def get_srcSystem(self) -> int:
        return self.srcSystem

    def get_srcComponent(self) -> int:
        return self.srcComponent


# msgid -> (payload struct, crc_extra, tuple type, number of payload values used)
_FAST: dict[int, tuple[struct.Struct, int, type, int]] = {
    30: (struct.Struct("<Iffffff"), mavlink.MAVLink_attitude_message.crc_extra, FastAttitude, 7),
    31: (
        struct.Struct("<Ifffffff"),
        mavlink.MAVLink_attitude_quaternion_message.crc_extra,
        FastAttitudeQuaternion,
        8,
    ),
    32: (
        struct.Struct("<Iffffff"),
        mavlink.MAVLink_local_position_ned_message.crc_extra,
        FastLocalPositionNed,
        7,
    ),
}
# msgid -> (CRC_EXTRA as one byte, payload struct or None, fast tuple type or None): every id
# pymavlink's common dialect knows; the hot ones carry a fast decoder.
_WALK: dict[int, tuple[bytes, struct.Struct | None, type | None]] = {
    msgid: (bytes((cls.crc_extra,)), None, None) for msgid, cls in mavlink.mavlink_map.items()
}
for _id, (_unpacker, _extra, _cls, _n) in _FAST.items():
    _WALK[_id] = (bytes((_extra,)), _unpacker, _cls)


def _plain_tuple_type(cls: Any) -> type:
    """A named tuple for a pymavlink message class of scalar fields only: the fields in wire
    order (pymavlink's ``ordered_fieldnames``, what its struct unpacks), then ``srcSystem``,
    ``srcComponent``; ``get_type()``/``get_srcSystem()``/``get_srcComponent()`` as pymavlink's."""
    fmt = cls.unpacker.format
    if any(cls.array_lengths) or "s" in fmt or "c" in fmt:
        raise ValueError(f"{cls.msgname}: arrays or strings have no plain layout")
    msgname = cls.msgname
    names = [*cls.ordered_fieldnames, "srcSystem", "srcComponent"]
    base = namedtuple("Fast" + msgname.title().replace("_", ""), names)  # type: ignore[misc]
    return type(
        base.__name__,
        (base,),
        {
            "__slots__": (),
            "__doc__": f"{msgname} ({cls.id}) decoded from its fixed layout (see module doc).",
            "get_type": lambda self: msgname,
            "get_srcSystem": lambda self: self.srcSystem,
            "get_srcComponent": lambda self: self.srcComponent,
        },
    )


# the low-rate status messages every vehicle sends (1-5 Hz each): decoded by the walk too, so
# that no telemetry frame of a vehicle goes through pymavlink's decode (8-9 us a message)
for _cls in (
    mavlink.MAVLink_heartbeat_message,
    mavlink.MAVLink_sys_status_message,
    mavlink.MAVLink_extended_sys_state_message,
):
    _layout = struct.Struct(_cls.unpacker.format)
    _WALK[_cls.id] = (bytes((_cls.crc_extra,)), _layout, _plain_tuple_type(_cls))
_tuple_new = tuple.__new__
_HEARTBEAT = struct.Struct(mavlink.MAVLink_heartbeat_message.unpacker.format)
#: at most this many identities in Codec.other_heartbeats (a flood of spoofed ids stays small)
OTHER_HEARTBEATS_MAX = 16
_SAT_ID = mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
_SAT = struct.Struct("<IffffffffBBB")
_SAT_CRC_EXTRA = bytes((mavlink.MAVLink_set_attitude_target_message.crc_extra,))


def fast_decode_frame(frame: bytes | bytearray | memoryview) -> MAVLinkMessage | None:
    """Decode one complete unsigned MAVLink 2 frame of a hot message, or ``None`` if not one.

    ``None`` also for a bad CRC or a length mismatch: the caller then hands the bytes to pymavlink,
    which counts them as bad data.
    """
    if len(frame) < 12 or frame[0] != _STX2 or frame[2] != 0:
        return None
    plen = frame[1]
    msgid = frame[7] | (frame[8] << 8) | (frame[9] << 16)
    spec = _FAST.get(msgid)
    if spec is None or len(frame) != plen + 12:
        return None
    unpacker, crc_extra, cls, _n = spec
    crc = crc_mcrf4xx(bytes(frame[1 : 10 + plen]) + bytes((crc_extra,)))
    if crc != (frame[10 + plen] | (frame[11 + plen] << 8)):
        return None
    payload = bytes(frame[10 : 10 + plen])
    size = unpacker.size
    payload = payload + bytes(size - plen) if plen < size else payload[:size]
    return cls(*unpacker.unpack(payload), frame[5], frame[6])


class Codec:
    """One link's MAVLink 2 parser and encoder (pymavlink ``MAVLink`` object inside).

    ``src_system``/``src_component`` are our ids (255/190: a GCS, MAV_COMP_ID_MISSIONPLANNER).
    ``fast``: the fixed-layout fast path; ``multi_frame`` (with ``fast``): walk every frame of a
    datagram (False: the fast path only for single-frame datagrams, the former behaviour, kept
    for benchmarks). :attr:`wanted`: message ids to decode (None: all); valid frames of other ids
    are counted in :attr:`CodecCounters.skipped` and not decoded.
    """

    def __init__(
        self,
        src_system: int = 255,
        src_component: int = 190,
        fast: bool = True,
        multi_frame: bool = True,
    ) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
        self.mav.robust_parsing = True
        self.fast = fast
        self.multi_frame = multi_frame
        self.wanted: frozenset[int] | set[int] | None = None
        self.counters = CodecCounters()
        #: the (system id, component id) pairs whose frames are accepted (None: all); valid
        #: frames of others are counted in CodecCounters.foreign_ids and dropped
        self.sources: frozenset[tuple[int, int]] | None = None
        #: MAVLink 2 signing (None: off); when on, unsigned and badly signed frames are counted
        #: in ``signing.counters`` and dropped, and every frame we send is signed
        self.signing: Signing | None = None
        #: (system id, component id) -> MAV_AUTOPILOT of the vehicle HEARTBEATs dropped (other
        #: ids, signing, unproven address; see the module doc), at most OTHER_HEARTBEATS_MAX
        self.other_heartbeats: dict[tuple[int, int], int] = {}

    def _note_heartbeat(self, sysid: int, compid: int, payload: bytes | memoryview) -> None:
        """Note a dropped HEARTBEAT (its ``payload``, MAVLink 2 truncation allowed) in
        :attr:`other_heartbeats` when it is a vehicle's: of a type other than GCS and an
        autopilot other than INVALID."""
        hb = _HEARTBEAT.unpack(bytes(payload).ljust(_HEARTBEAT.size, b"\x00")[: _HEARTBEAT.size])
        self._note(sysid, compid, hb[1], hb[2])  # custom_mode, type, autopilot, ...

    def _note(self, sysid: int, compid: int, mav_type: int, autopilot: int) -> None:
        if mav_type == mavlink.MAV_TYPE_GCS or autopilot == mavlink.MAV_AUTOPILOT_INVALID:
            return
        heard = self.other_heartbeats
        if (sysid, compid) in heard or len(heard) < OTHER_HEARTBEATS_MAX:
            heard[(sysid, compid)] = autopilot

    # ---- receive -------------------------------------------------------------------------
    def feed_datagram(self, data: bytes) -> list[MAVLinkMessage]:
        """Parse one datagram; bad frames are counted, a truncated tail is counted and dropped.

        With ``fast`` and ``multi_frame`` the datagram is walked frame by frame (see
        :meth:`_walk`); otherwise only a datagram of exactly one hot frame takes the fast path.
        """
        c = self.counters
        c.datagrams_in += 1
        c.bytes_in += len(data)
        if self.fast:
            if self.multi_frame and self.mav.signing.secret_key is None:
                out, rest = self._walk(data)
                if rest == len(data):
                    return out
                data = data[rest:]
            else:
                out = []
                if (
                    self.signing is None
                    and len(data) >= 12
                    and data[0] == _STX2
                    and len(data) == data[1] + 12
                    and (self.sources is None or (data[5], data[6]) in self.sources)
                ):
                    m = fast_decode_frame(data)
                    if m is not None:
                        c.frames_in += 1
                        c.fast_frames_in += 1
                        c.note_seq((data[5], data[6]), data[4])
                        return [m]
        else:
            out = []
        out += self._parse(data)
        mav = self.mav
        if mav.buf_len() > 0:
            c.truncated += 1
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        return out

    def _walk(self, data: bytes) -> tuple[list[MAVLinkMessage], int]:
        """Walk complete, CRC-valid frames from the start of ``data``.

        Frame layouts (little endian): MAVLink 2 ``FD len incompat compat seq sys comp id0 id1 id2
        payload[len] crc0 crc1`` (len + 12 bytes; incompat bit 0 = signed, + 13 bytes), MAVLink 1
        ``FE len seq sys comp id payload[len] crc0 crc1`` (len + 8 bytes). The CRC is
        CRC-16/MCRF4XX over everything after the STX byte up to the CRC, then the message's
        CRC_EXTRA byte. Hot messages are unpacked from the (zero re-extended) payload, messages
        outside :attr:`wanted` are only counted (:attr:`CodecCounters.skipped`), the rest are
        decoded by pymavlink. Frames of a (system, component) outside :attr:`sources` are counted
        in ``foreign_ids`` and skipped; with :attr:`signing`, unsigned frames and frames whose
        signature or timestamp fails (:meth:`Signing.check`) are counted there and skipped, and a
        signed frame is ``len + 25`` bytes. The walk stops at the first frame that is not plainly
        valid (bad prefix or CRC, a signed frame without signing, other incompatibility flags,
        unknown id, truncated): returns the messages and the offset where pymavlink's robust
        parser must take over (its messages go through the same source and signing checks).
        """
        c = self.counters
        out: list[MAVLinkMessage] = []
        n = len(data)
        i = 0
        mv = memoryview(data)
        specs = _WALK
        wanted = self.wanted
        last_seq = c.last_seq
        head2, head1 = _HEAD2.unpack_from, _HEAD1.unpack_from
        signing = self.signing
        sources = self.sources
        frames = fast = lost = foreign = 0  # written back to the counters once per datagram
        while i < n:
            stx = data[i]
            if stx == _STX2:
                if n - i < 12:
                    break
                plen, incompat, seq, sysid, compid, id_lo, id_hi = head2(data, i)
                crc_at = i + plen + 10
                end = crc_at + 2
                if incompat:
                    if incompat != 1 or signing is None:
                        break
                    end += 13
                msgid = id_lo | (id_hi << 16)
                p0 = i + 10
            elif stx == _STX1:
                if n - i < 8:
                    break
                plen, seq, sysid, compid, msgid = head1(data, i)
                incompat = 0
                crc_at = i + plen + 6
                end = crc_at + 2
                p0 = i + 6
            else:
                break
            if end > n:
                break
            spec = specs.get(msgid)
            if spec is None:
                break
            crc_extra, unpacker, cls = spec
            if _mcrf4xx_chain(crc_extra, _mcrf4xx_chain(mv[i + 1 : crc_at], 0xFFFF)) != (
                data[crc_at] | (data[crc_at + 1] << 8)
            ):
                break
            src = (sysid, compid)
            if sources is not None and src not in sources:
                foreign += 1
                if msgid == 0:
                    self._note_heartbeat(sysid, compid, mv[p0:crc_at])
                i = end
                continue
            if signing is not None:
                if not incompat:
                    signing.counters.unsigned += 1
                    if msgid == 0:
                        self._note_heartbeat(sysid, compid, mv[p0:crc_at])
                    i = end
                    continue
                if signing.check(data, i, end) != _SIG_OK:
                    if msgid == 0:
                        self._note_heartbeat(sysid, compid, mv[p0:crc_at])
                    i = end
                    continue
            # sequence accounting (CodecCounters.note_seq inlined)
            last = last_seq.get(src)
            last_seq[src] = seq
            if last is not None:
                gap = (seq - last - 1) & 0xFF
                if 0 < gap < 128:
                    lost += gap
            frames += 1
            if wanted is not None and msgid not in wanted:
                sk = c.skipped
                sk[msgid] = sk.get(msgid, 0) + 1
            elif cls is not None:
                size = unpacker.size
                if crc_at - p0 >= size:
                    vals = unpacker.unpack_from(data, p0)
                else:
                    vals = unpacker.unpack(bytes(mv[p0:crc_at]).ljust(size, b"\x00"))
                out.append(_tuple_new(cls, vals + src))
                fast += 1
            else:
                try:
                    out.append(self.mav.decode(bytearray(mv[i:end])))
                except mavlink.MAVError:  # pragma: no cover - CRC and length already checked
                    frames -= 1
                    c.bad_data += 1
            i = end
        c.frames_in += frames
        c.fast_frames_in += fast
        c.lost_frames += lost
        c.foreign_ids += foreign
        return out, i

    def feed_stream(self, data: bytes) -> list[MAVLinkMessage]:
        """Parse one chunk of a byte stream; an incomplete trailing frame waits for more bytes."""
        self.counters.bytes_in += len(data)
        return self._parse(data)

    def _parse(self, data: bytes) -> list[MAVLinkMessage]:
        c = self.counters
        try:
            msgs = self.mav.parse_buffer(data)
        except Exception:  # defensive: robust parsing should never raise
            c.bad_data += 1
            self.mav.buf = bytearray()
            self.mav.buf_index = 0
            return []
        if not msgs:
            return []
        out: list[MAVLinkMessage] = []
        sources, signing = self.sources, self.signing
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                c.bad_data += 1
                continue
            hdr = m.get_header()
            src = (hdr.srcSystem, hdr.srcComponent)
            if sources is not None and src not in sources:
                c.foreign_ids += 1
                self._note_dropped(m, src)
                continue
            if signing is not None:  # pymavlink holds no key: it passed the frame unverified
                if not hdr.incompat_flags & 1:
                    signing.counters.unsigned += 1
                    self._note_dropped(m, src)
                    continue
                buf = m.get_msgbuf()
                if signing.check(buf, 0, len(buf)) != _SIG_OK:
                    self._note_dropped(m, src)
                    continue
            c.frames_in += 1
            c.note_seq(src, hdr.seq)
            out.append(m)
        return out

    def _note_dropped(self, m: MAVLinkMessage, src: tuple[int, int]) -> None:
        """A dropped message of pymavlink's parser: noted when it is a vehicle's HEARTBEAT."""
        if m.get_msgId() == 0:
            self._note(*src, m.type, m.autopilot)

    def proves(self, data: bytes, system_id: int, component_id: int) -> bool:
        """Whether ``data`` holds a valid autopilot HEARTBEAT of ``system_id`` (0: any) from
        ``component_id``: complete, CRC-valid, of a type other than GCS and an autopilot other
        than INVALID, and, with :attr:`signing`, correctly signed and fresh. Nothing is counted or
        parsed into state (a probe of a datagram from an address the link has not accepted: the
        datagram is fed afterwards if it proves the peer); a vehicle HEARTBEAT that does not
        prove (another system or component id, unsigned, badly signed) is noted in
        :attr:`other_heartbeats` by its identity alone."""
        n, i = len(data), 0
        mv = memoryview(data)
        signing = self.signing
        while i < n:
            stx = data[i]
            if stx == _STX2 and n - i >= 12:
                plen, incompat, _seq, sysid, compid, id_lo, id_hi = _HEAD2.unpack_from(data, i)
                crc_at = i + plen + 10
                end = crc_at + 2 + (13 if incompat & 1 else 0)
                msgid, p0 = id_lo | (id_hi << 16), i + 10
            elif stx == _STX1 and n - i >= 8:
                plen, _seq, sysid, compid, msgid = _HEAD1.unpack_from(data, i)
                incompat, crc_at, p0 = 0, i + plen + 6, i + 6
                end = crc_at + 2
            else:
                return False
            spec = _WALK.get(msgid)
            if end > n or spec is None or incompat & ~1:
                return False
            crc = _mcrf4xx_chain(spec[0], _mcrf4xx_chain(mv[i + 1 : crc_at], 0xFFFF))
            if crc != data[crc_at] | (data[crc_at + 1] << 8):
                return False
            if msgid == 0:
                ours = compid == component_id and system_id in (0, sysid)
                signed = signing is None or (incompat and signing.check(data, i, end, False) == 0)
                if ours and signed:
                    unpacker = spec[1]
                    assert unpacker is not None
                    hb = unpacker.unpack(bytes(mv[p0:crc_at]).ljust(unpacker.size, b"\x00"))
                    # custom_mode, type, autopilot, ...
                    if hb[1] != mavlink.MAV_TYPE_GCS and hb[2] != mavlink.MAV_AUTOPILOT_INVALID:
                        return True
                else:
                    self._note_heartbeat(sysid, compid, mv[p0:crc_at])
            i = end
        return False

    def _sign(self, buf: bytes, crc_extra: int) -> bytes:
        """An unsigned MAVLink 2 frame signed: the signed flag set, the CRC redone, the 13
        signature bytes appended (see :mod:`coordinator.link.signing`)."""
        assert self.signing is not None
        b = bytearray(buf)
        if b[0] != _STX2:
            return buf  # MAVLink 1 cannot be signed
        b[2] |= 1
        crc = _mcrf4xx_chain(bytes((crc_extra,)), _mcrf4xx_chain(memoryview(b)[1:-2], 0xFFFF))
        b[-2], b[-1] = crc & 0xFF, crc >> 8
        return bytes(b) + self.signing.signature(b)

    # ---- send ----------------------------------------------------------------------------
    def encode(self, msg: MAVLinkMessage) -> bytes:
        """Pack a pymavlink message with our ids and the next sequence number."""
        buf = msg.pack(self.mav)
        if self.signing is not None:
            buf = self._sign(buf, msg.crc_extra)
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        self.counters.frames_out += 1
        self.counters.bytes_out += len(buf)
        return buf

    def encode_set_attitude_target(
        self,
        time_boot_ms: int,
        target_system: int,
        target_component: int,
        type_mask: int,
        q_wxyz: tuple[float, float, float, float],
        body_rates_radps: tuple[float, float, float],
        thrust: float,
    ) -> bytes:
        """SET_ATTITUDE_TARGET (82), byte for byte what pymavlink's ``pack`` gives (MAVLink 2)."""
        mav = self.mav
        if not self.fast:
            msg = mav.set_attitude_target_encode(
                time_boot_ms, target_system, target_component, type_mask, list(q_wxyz),
                *body_rates_radps, thrust,
            )  # fmt: skip
            return self.encode(msg)
        payload = _SAT.pack(
            time_boot_ms & 0xFFFFFFFF, *q_wxyz, *body_rates_radps, thrust,
            target_system, target_component, type_mask,
        ).rstrip(b"\x00") or b"\x00"  # fmt: skip
        signing = self.signing
        head = _HDR2.pack(
            _STX2, len(payload), 0 if signing is None else 1, 0, mav.seq, mav.srcSystem,
            mav.srcComponent, _SAT_ID, 0,
        )  # fmt: skip
        body = head + payload
        crc = crc_mcrf4xx(body[1:] + _SAT_CRC_EXTRA)
        buf = body + _CRC.pack(crc)
        if signing is not None:
            buf += signing.signature(buf)
        mav.seq = (mav.seq + 1) & 0xFF
        self.counters.frames_out += 1
        self.counters.bytes_out += len(buf)
        return buf
