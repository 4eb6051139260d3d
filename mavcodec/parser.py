"""One peer's MAVLink 2 codec: pymavlink's ``MAVLink`` object, robust parsing, counters, fast path.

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
headers, CRC per frame); valid frames are decoded from their fixed layout
(:mod:`mavcodec.messages`: ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED, HEARTBEAT,
SYS_STATUS, EXTENDED_SYS_STATE), counted only (ids outside :attr:`Codec.wanted`) or decoded by
pymavlink's ``decode``; from the first odd frame (bad CRC or prefix, signed without a key,
unknown id, truncated) the rest of the datagram goes to pymavlink's robust parser, so BAD_DATA,
truncation and sequence-gap counts equal the pure-pymavlink path exactly. SET_ATTITUDE_TARGET
is encoded by :meth:`Codec.encode_set_attitude_target` without building a pymavlink message
(:func:`mavcodec.frame.pack_frame`). Both are byte-for-byte equal to pymavlink
(tests/mavcodec/test_parser.py), including MAVLink 2's truncation of trailing zero
bytes of the payload (kept >= 1 byte) on encode and the zero re-extension on decode.
Everything else goes through pymavlink.

Whose frames
------------
:attr:`Codec.sources` (the vehicle's (system id, component id) pairs, set by the link once the
target system is known) drops and counts (``foreign_ids``) valid frames of anyone else, in the
walk before any decode and on the pymavlink path alike. :attr:`Codec.signing` (a
:class:`~mavcodec.signing.Signing`) turns on MAVLink 2 signing: the walk takes signed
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

from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from mavcodec.crc import CRC_EXTRA_BYTE, crc16
from mavcodec.frame import HEAD1, HEAD2, STX1, STX2, pack_frame
from mavcodec.messages import FIXED, MAVLinkMessage
from mavcodec.signing import OK as _SIG_OK
from mavcodec.signing import Signing

__all__ = ["OTHER_HEARTBEATS_MAX", "Codec", "CodecCounters", "MAVLinkMessage"]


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


#: the messages a vehicle sends that the walk decodes from their fixed layout
WALK_DECODED = (
    mavlink.MAVLINK_MSG_ID_HEARTBEAT,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS,
    mavlink.MAVLINK_MSG_ID_ATTITUDE,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
)
# msgid -> (CRC_EXTRA as one byte, layout struct or None, tuple type or None): every id
# pymavlink's common dialect knows; those of WALK_DECODED carry their fixed layout
_WALK = {msgid: (crc_extra, None, None) for msgid, crc_extra in CRC_EXTRA_BYTE.items()}
_WALK.update({msgid: FIXED[msgid] for msgid in WALK_DECODED})
_tuple_new = tuple.__new__
_HEARTBEAT = FIXED[mavlink.MAVLINK_MSG_ID_HEARTBEAT][1]
#: at most this many identities in Codec.other_heartbeats (a flood of spoofed ids stays small)
OTHER_HEARTBEATS_MAX = 16
_SAT_ID = mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
_SAT_CRC_EXTRA = CRC_EXTRA_BYTE[_SAT_ID]
_SAT = FIXED[_SAT_ID][1]  # time_boot_ms, q (4), body rates (3), thrust, target sys/comp, mask


class Codec:
    """One link's MAVLink 2 parser and encoder (pymavlink ``MAVLink`` object inside).

    ``src_system``/``src_component`` are our ids (255/190: a GCS, MAV_COMP_ID_MISSIONPLANNER).
    ``fast``: the fixed-layout fast path (the frame walk). :attr:`wanted`: message ids to decode
    (None: all); valid frames of other ids are counted in :attr:`CodecCounters.skipped` and not
    decoded.
    """

    def __init__(
        self,
        src_system: int = 255,
        src_component: int = 190,
        fast: bool = True,
    ) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
        self.mav.robust_parsing = True
        self.fast = fast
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

        With ``fast`` (and pymavlink's own signing off) the datagram is walked frame by frame
        (see :meth:`_walk`) and pymavlink parses only the rest from the first odd frame.
        """
        c = self.counters
        c.datagrams_in += 1
        c.bytes_in += len(data)
        out: list[MAVLinkMessage] = []
        if self.fast and self.mav.signing.secret_key is None:
            out, rest = self._walk(data)
            if rest == len(data):
                return out
            data = data[rest:]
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
        head2, head1 = HEAD2.unpack_from, HEAD1.unpack_from
        signing = self.signing
        sources = self.sources
        frames = fast = lost = foreign = 0  # written back to the counters once per datagram
        while i < n:
            stx = data[i]
            if stx == STX2:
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
            elif stx == STX1:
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
            if crc16(crc_extra, crc16(mv[i + 1 : crc_at], 0xFFFF)) != (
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
            if stx == STX2 and n - i >= 12:
                plen, incompat, _seq, sysid, compid, id_lo, id_hi = HEAD2.unpack_from(data, i)
                crc_at = i + plen + 10
                end = crc_at + 2 + (13 if incompat & 1 else 0)
                msgid, p0 = id_lo | (id_hi << 16), i + 10
            elif stx == STX1 and n - i >= 8:
                plen, _seq, sysid, compid, msgid = HEAD1.unpack_from(data, i)
                incompat, crc_at, p0 = 0, i + plen + 6, i + 6
                end = crc_at + 2
            else:
                return False
            spec = _WALK.get(msgid)
            if end > n or spec is None or incompat & ~1:
                return False
            crc = crc16(spec[0], crc16(mv[i + 1 : crc_at], 0xFFFF))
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

    # ---- send ----------------------------------------------------------------------------
    def encode(self, msg: MAVLinkMessage) -> bytes:
        """Pack a pymavlink message with our ids and the next sequence number."""
        buf = msg.pack(self.mav)
        if self.signing is not None:
            buf = self.signing.sign_frame(buf)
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
        buf = pack_frame(
            _SAT_ID, _SAT_CRC_EXTRA,
            _SAT.pack(
                time_boot_ms & 0xFFFFFFFF, *q_wxyz, *body_rates_radps, thrust,
                target_system, target_component, type_mask,
            ),
            mav.seq, mav.srcSystem, mav.srcComponent, self.signing,
        )  # fmt: skip
        mav.seq = (mav.seq + 1) & 0xFF
        self.counters.frames_out += 1
        self.counters.bytes_out += len(buf)
        return buf
