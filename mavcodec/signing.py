"""MAVLink 2 message signing (https://mavlink.io/en/guide/message_signing.html).

A signed MAVLink 2 frame has bit 0 of its incompatibility flags set (0x01, part of the CRC) and
carries 13 bytes after the CRC::

    link_id (u8)  timestamp (u48, little endian, 10 us units since 2015-01-01 00:00:00 UTC)
    signature (6 bytes) = SHA-256(secret_key (32 bytes) + frame[0 : len + 10 + 2] + link_id
                                  + timestamp)[:6]

i.e. the hash covers the whole frame from the STX byte through the CRC, the link id and the
timestamp. Acceptance (the C library's ``mavlink_signature_check``, which PX4 and ArduPilot use;
the signature is checked *first*, so a forged frame never moves any timestamp):

- the signature must match;
- a stream is (system id, component id, link id); a known stream's timestamp must increase
  (an equal or older one is a replay);
- a new stream is accepted only if its timestamp is no more than one minute (6 000 000 units)
  behind our own timestamp, and only while fewer than :data:`MAX_STREAMS` streams are known;
- our timestamp is the largest of the wall clock, the initial timestamp (SETUP_SIGNING's),
  every accepted timestamp, and the last one we sent plus one: every frame we send carries a
  strictly larger timestamp than the one before.

pymavlink's ``check_signature`` records a new stream timestamp *before* it compares the
signature (a single forged frame with a timestamp far in the future then blocks the real
sender); this module does not, which is why both sides verify signatures with it.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
from dataclasses import dataclass

from mavcodec.crc import CRC_EXTRA_BYTE, crc16_frame
from mavcodec.frame import IFLAG_SIGNED, SIGNATURE_LEN, STX2, msg_id_of

EPOCH_2015_UNIX_S = 1420070400.0
NEW_STREAM_WINDOW = 6_000_000  # one minute in 10 us units
MAX_STREAMS = 16  # MAVLINK_MAX_SIGNING_STREAMS of the C library
KEY_LEN = 32

# check() results
OK, BAD_SIGNATURE, REPLAY, OLD_TIMESTAMP, NO_STREAMS = 0, 1, 2, 3, 4
RESULT_NAMES = ("ok", "bad_signature", "replay", "old_timestamp", "no_streams")

_sha256 = hashlib.sha256


def timestamp_of(unix_s: float) -> int:
    """The MAVLink signing timestamp (10 us units since 2015-01-01 UTC) of a Unix time."""
    return max(int((unix_s - EPOCH_2015_UNIX_S) * 1e5), 0)


@dataclass
class SigningCounters:
    """Signed frames accepted and the rejections by reason (monotonic)."""

    accepted: int = 0
    unsigned: int = 0
    bad_signature: int = 0
    replay: int = 0
    old_timestamp: int = 0
    no_streams: int = 0

    @property
    def rejected(self) -> int:
        return (
            self.unsigned + self.bad_signature + self.replay + self.old_timestamp + self.no_streams
        )


class Signing:
    """The signing state of one link: key, outgoing link id, timestamps, streams.

    ``wall_clock`` gives Unix seconds (injectable); ``link_id`` is the id we put in the frames
    we sign (0..255; the receiver tells our streams apart by it); ``initial_timestamp`` (10 us
    units) is a lower bound of our timestamp (SETUP_SIGNING's).
    """

    def __init__(
        self,
        key: bytes,
        link_id: int = 0,
        wall_clock: Callable[[], float] = time.time,
        initial_timestamp: int = 0,
    ) -> None:
        if len(key) != KEY_LEN:
            raise ValueError(f"a MAVLink signing key has {KEY_LEN} bytes, got {len(key)}")
        if not 0 <= link_id <= 255:
            raise ValueError(f"link id must be 0..255, got {link_id}")
        self.key = bytes(key)
        self.link_id = link_id
        self.wall_clock = wall_clock
        self.timestamp = max(initial_timestamp, timestamp_of(wall_clock()))
        self.streams: dict[tuple[int, int, int], int] = {}
        self.counters = SigningCounters()
        self._link_byte = bytes((link_id,))

    def now(self) -> int:
        """Our current timestamp (not advanced)."""
        t = timestamp_of(self.wall_clock())
        if t > self.timestamp:
            self.timestamp = t
        return self.timestamp

    def signature(self, frame: bytes | bytearray | memoryview) -> bytes:
        """The 13 signature bytes for ``frame`` (STX .. CRC, with the signed flag already set and
        in the CRC); advances our timestamp by one."""
        t = timestamp_of(self.wall_clock())
        t = t if t > self.timestamp else self.timestamp + 1
        self.timestamp = t
        tail = self._link_byte + (t & 0xFFFF_FFFF_FFFF).to_bytes(6, "little")  # u48 on the wire
        return tail + _sha256(self.key + bytes(frame) + tail).digest()[:6]

    def sign_frame(self, frame: bytes | bytearray | memoryview) -> bytes:
        """An unsigned MAVLink 2 frame (STX .. CRC) signed: the signed flag set, the CRC redone
        (CRC_EXTRA of the common dialect, 0 for an unknown id), the 13 signature bytes
        appended. A MAVLink 1 frame cannot be signed and is returned as it is."""
        if frame[0] != STX2:
            return bytes(frame)
        b = bytearray(frame)
        b[2] |= IFLAG_SIGNED
        crc = crc16_frame(memoryview(b)[1:-2], CRC_EXTRA_BYTE.get(msg_id_of(b), b"\x00"))
        b[-2], b[-1] = crc & 0xFF, crc >> 8
        return bytes(b) + self.signature(b)

    def sign_frames(self, block: bytes | bytearray | memoryview) -> bytes:
        """Every unsigned MAVLink 2 frame of a block of concatenated frames, signed; signed
        frames kept; from the first byte that does not start a MAVLink 2 frame, the rest of the
        block passed through."""
        out = bytearray()
        b = bytes(block)
        i, n = 0, len(b)
        while i + 12 <= n and b[i] == STX2:
            end = i + b[i + 1] + 12
            if b[i + 2] & IFLAG_SIGNED:
                end += SIGNATURE_LEN
                out += b[i:end]
            else:
                out += self.sign_frame(b[i:end])
            i = end
        out += b[i:]
        return bytes(out)

    def check(
        self,
        data: bytes | bytearray | memoryview,
        start: int = 0,
        end: int | None = None,
        commit: bool = True,
    ) -> int:
        """Verify the signed frame ``data[start:end]`` (``end`` after the 13 signature bytes,
        default the end of ``data``); returns :data:`OK` or the reason of the rejection (an
        index of :data:`RESULT_NAMES`). ``commit=False`` checks without recording the stream's
        timestamp or counting (a probe)."""
        if end is None:
            end = len(data)
        mv = memoryview(data)
        if _sha256(self.key + bytes(mv[start : end - 6])).digest()[:6] != bytes(mv[end - 6 : end]):
            return self._count(BAD_SIGNATURE, commit)
        ts = int.from_bytes(mv[end - 12 : end - 6], "little")
        stream = (data[start + 5], data[start + 6], data[end - 13])
        last = self.streams.get(stream)
        if last is None:
            if len(self.streams) >= MAX_STREAMS:
                return self._count(NO_STREAMS, commit)
            if ts + NEW_STREAM_WINDOW < self.now():
                return self._count(OLD_TIMESTAMP, commit)
        elif ts <= last:
            return self._count(REPLAY, commit)
        if commit:
            self.streams[stream] = ts
            if ts > self.timestamp:
                self.timestamp = ts
            self.counters.accepted += 1
        return OK

    def _count(self, result: int, commit: bool) -> int:
        if commit:
            c = self.counters
            setattr(c, RESULT_NAMES[result], getattr(c, RESULT_NAMES[result]) + 1)
        return result


def parse_key(text: str) -> bytes:
    """A 32-byte key from 64 hexadecimal digits (``ValueError`` otherwise)."""
    s = text.strip()
    if len(s) != 2 * KEY_LEN:
        raise ValueError(f"expected {2 * KEY_LEN} hexadecimal digits, got {len(s)} characters")
    try:
        return bytes.fromhex(s)
    except ValueError:
        raise ValueError("not hexadecimal") from None


def key_from_passphrase(passphrase: str) -> bytes:
    """SHA-256 of a passphrase: the key MAVProxy's ``signing setup`` and QGroundControl derive."""
    return _sha256(passphrase.encode()).digest()
