"""MAVLink 2 signing as PX4 does it (the C library's ``mavlink_signature_check``, PX4's
``MavlinkSignControl``), for one simulated vehicle.

The wire (https://mavlink.io/en/guide/message_signing.html): a signed frame has incompatibility
flag 0x01 set (covered by the CRC) and 13 more bytes after the CRC: link id (u8), timestamp (u48
little endian, 10 us units since 2015-01-01 UTC), then the first 6 bytes of SHA-256(key + the
frame from STX to CRC + link id + timestamp). A frame is accepted when its signature matches;
then its stream (system id, component id, link id) must be new with a timestamp no more than one
minute behind ours (at most 16 streams), or known with a larger timestamp than the last one.
Our timestamp is the largest of the clock, every accepted timestamp and the last sent one plus
one. With a key set PX4 still accepts RADIO_STATUS, ADSB_VEHICLE and COLLISION unsigned, and
everything else unsigned is dropped (MAV_SIGN_CFG = 2, "always"). SETUP_SIGNING sets the key and
the initial timestamp; an all-zero key with timestamp 0 turns signing off.

vehiclesim and the coordinator's links never import each other (the wire is their contract),
so this is the vehicle's own implementation: the suite checks the two against each other.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable

import fastcrc
from pymavlink.dialects.v20 import common as mavlink

EPOCH_2015_UNIX_S = 1420070400.0
ONE_MINUTE = 6_000_000
MAX_STREAMS = 16
UNSIGNED_OK = frozenset(
    (mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavlink.MAVLINK_MSG_ID_ADSB_VEHICLE,
     mavlink.MAVLINK_MSG_ID_COLLISION)
)  # fmt: skip
_CRC_EXTRA = {i: cls.crc_extra for i, cls in mavlink.mavlink_map.items()}
_crc = fastcrc.crc16.mcrf4xx


def _stamp(unix_s: float) -> int:
    return max(int((unix_s - EPOCH_2015_UNIX_S) * 1e5), 0)


class VehicleSigning:
    """Key, link id, timestamps and streams of one vehicle's link."""

    def __init__(
        self,
        key: bytes,
        link_id: int = 0,
        initial_timestamp: int = 0,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        if len(key) != 32:
            raise ValueError(f"a MAVLink signing key has 32 bytes, got {len(key)}")
        self.key = bytes(key)
        self.link_id = link_id & 0xFF
        self.wall_clock = wall_clock
        self.timestamp = max(initial_timestamp, _stamp(wall_clock()))
        self.streams: dict[tuple[int, int, int], int] = {}

    def check(self, frame: bytes | bytearray | memoryview) -> str:
        """``"ok"`` or why the complete signed frame ``frame`` is rejected."""
        mv = memoryview(frame)
        if hashlib.sha256(self.key + bytes(mv[:-6])).digest()[:6] != bytes(mv[-6:]):
            return "bad_signature"
        ts = int.from_bytes(mv[-12:-6], "little")
        stream = (frame[5], frame[6], frame[-13])
        last = self.streams.get(stream)
        if last is None:
            if len(self.streams) >= MAX_STREAMS:
                return "no_streams"
            now = max(self.timestamp, _stamp(self.wall_clock()))
            if ts + ONE_MINUTE < now:
                return "old_timestamp"
        elif ts <= last:
            return "replay"
        self.streams[stream] = ts
        self.timestamp = max(self.timestamp, ts)
        return "ok"

    def sign_frames(self, block: bytes | bytearray | memoryview) -> bytes:
        """Every unsigned MAVLink 2 frame of a block of concatenated frames, signed."""
        out = bytearray()
        b = bytes(block)
        i, n = 0, len(b)
        while i + 12 <= n and b[i] == 0xFD:
            end = i + b[i + 1] + 12
            if b[i + 2] & 1:  # already signed
                end += 13
                out += b[i:end]
                i = end
                continue
            f = bytearray(b[i:end])
            f[2] |= 1
            msgid = f[7] | (f[8] << 8) | (f[9] << 16)
            crc = _crc(bytes(f[1:-2]) + bytes((_CRC_EXTRA.get(msgid, 0),)), 0xFFFF)
            f[-2], f[-1] = crc & 0xFF, crc >> 8
            t = max(self.timestamp + 1, _stamp(self.wall_clock()))
            self.timestamp = t
            # the C library copies the low 6 bytes of its u64 timestamp
            tail = bytes((self.link_id,)) + (t & 0xFFFF_FFFF_FFFF).to_bytes(6, "little")
            out += f + tail + hashlib.sha256(self.key + bytes(f) + tail).digest()[:6]
            i = end
        out += b[i:]  # not MAVLink 2 (nothing vehiclesim sends): passed through
        return bytes(out)


class SigningSocket:
    """A UDP socket whose ``sendto`` signs every frame of the datagram (what the fleet and the
    endpoint send goes through ``Endpoint.sock``); everything else is the socket's."""

    def __init__(self, sock: object, signing: VehicleSigning) -> None:
        self.raw = sock
        self.signing = signing

    def sendto(self, data: bytes | bytearray | memoryview, addr: object) -> int:
        return self.raw.sendto(self.signing.sign_frames(data), addr)  # type: ignore[attr-defined]

    def __getattr__(self, name: str) -> object:
        return getattr(self.raw, name)
