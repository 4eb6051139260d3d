"""The MAVLink 1 and 2 frame layout, and one MAVLink 2 frame packed from its payload.

Frames (little endian)::

    MAVLink 2  FD len incompat compat seq sysid compid id0 id1 id2 payload[len] crc0 crc1
               (len + 12 bytes; incompat bit 0 = signed: 13 signature bytes follow, len + 25)
    MAVLink 1  FE len seq sysid compid id payload[len] crc0 crc1          (len + 8 bytes)

The CRC (:mod:`mavcodec.crc`) covers every byte after the start byte up to the CRC, then the
message's CRC_EXTRA byte. A MAVLink 2 sender strips the trailing zero bytes of the payload
(keeping at least one byte); the receiver re-extends it with zeros to the message's layout.
"""

from __future__ import annotations

import struct
from typing import TYPE_CHECKING

from mavcodec.crc import crc16

if TYPE_CHECKING:
    from mavcodec.signing import Signing

STX2 = 0xFD
STX1 = 0xFE
HEADER_LEN2 = 10  # STX .. msgid of a MAVLink 2 frame
HEADER_LEN1 = 6
CRC_LEN = 2
SIGNATURE_LEN = 13  # link id (u8), timestamp (u48), signature (6 bytes)
IFLAG_SIGNED = 0x01
MAX_PAYLOAD = 255

#: a MAVLink 2 header: stx len incompat compat seq sysid compid msgid_lo16 msgid_hi8
HDR2 = struct.Struct("<BBBBBBBHB")
#: of a MAVLink 2 frame at an offset: len incompat seq sysid compid msgid_lo16 msgid_hi8
HEAD2 = struct.Struct("<xBBxBBBHB")
#: of a MAVLink 1 frame at an offset: len seq sysid compid msgid
HEAD1 = struct.Struct("<xBBBBB")
CRC = struct.Struct("<H")


def msg_id_of(frame: bytes | bytearray | memoryview) -> int:
    """The message id of a MAVLink 2 frame (24 bits, bytes 7-9)."""
    return frame[7] | (frame[8] << 8) | (frame[9] << 16)


def pack_frame(
    msg_id: int,
    crc_extra: bytes,
    payload: bytes,
    seq: int,
    sysid: int,
    compid: int,
    signing: Signing | None = None,
) -> bytes:
    """One MAVLink 2 frame of ``payload`` (the message's fields in wire order, untruncated):
    trailing zero bytes stripped, the CRC over ``len .. payload`` and ``crc_extra``; signed
    (flag set before the CRC, 13 signature bytes appended) when ``signing`` is given."""
    payload = payload.rstrip(b"\x00") or b"\x00"
    head = HDR2.pack(
        STX2, len(payload), 0 if signing is None else IFLAG_SIGNED, 0, seq, sysid, compid,
        msg_id & 0xFFFF, msg_id >> 16,
    )  # fmt: skip
    body = head + payload
    buf = body + CRC.pack(crc16(body[1:] + crc_extra, 0xFFFF))
    if signing is not None:
        buf += signing.signature(buf)
    return buf
