"""The vehicle's hot incoming message, decoded without pymavlink's parser.

A ground station streams SET_ATTITUDE_TARGET (id 82) at 50 Hz or more to every vehicle; with
hundreds of vehicles in one simulator process, pymavlink's ``parse_buffer`` (about 9 us a frame)
is the largest cost of the receive side. :func:`decode_attitude_target` takes a datagram that is
exactly one MAVLink 2 frame of that message (unsigned, no incompatibility flags, CRC valid) and
returns its fields; anything else returns None and goes through pymavlink as before (so a bad
CRC, a signed frame or several frames in one datagram are counted exactly as pymavlink reports
them).

Frame (little endian): ``FD len incompat compat seq sysid compid id0 id1 id2 payload[len]
crc0 crc1``; the CRC is CRC-16/MCRF4XX seeded 0xFFFF over ``len .. payload`` and the message's
CRC_EXTRA byte; MAVLink 2 trims trailing zero bytes of the payload, so it is zero-extended to the
base layout ``<I 4f f f f f B B B`` (time_boot_ms, q, body roll/pitch/yaw rate, thrust, target
system, target component, type_mask; 39 bytes) before unpacking; the ``thrust_body`` extension
is not read. With signing on (vehiclesim/signing.py) the endpoint asks for one *signed* frame
instead (incompatibility flags 0x01, 13 signature bytes after the CRC) and checks its signature
itself; an unsigned one then goes to pymavlink and is rejected there.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

import fastcrc
from pymavlink.dialects.v20 import common as mavlink

__all__ = ["AttitudeTargetMsg", "decode_attitude_target"]

_ID = mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
_CRC_EXTRA = bytes((mavlink.MAVLink_set_attitude_target_message.crc_extra,))
_BODY = struct.Struct("<IffffffffBBB")
_CRC = struct.Struct("<H")
_STX2 = 0xFD
_crc = fastcrc.crc16.mcrf4xx


class AttitudeTargetMsg(NamedTuple):
    """The fields the vehicle reads, under pymavlink's attribute names."""

    time_boot_ms: int
    q: tuple[float, float, float, float]
    body_roll_rate: float
    body_pitch_rate: float
    body_yaw_rate: float
    thrust: float
    target_system: int
    target_component: int
    type_mask: int
    src_system: int

    def get_type(self) -> str:
        return "SET_ATTITUDE_TARGET"

    def get_srcSystem(self) -> int:  # pymavlink's name
        return self.src_system


def decode_attitude_target(data: bytes, signed: bool = False) -> AttitudeTargetMsg | None:
    """The SET_ATTITUDE_TARGET in ``data`` if the datagram is exactly one valid, unsigned MAVLink 2
    frame of it (``signed``: one CRC-valid *signed* frame of it, 13 bytes longer, whose signature
    the caller checks); else None (the caller parses it the general way)."""
    n = len(data)
    if n < 12 or data[0] != _STX2 or data[2] != (1 if signed else 0):
        return None
    plen = data[1]
    if n != plen + (25 if signed else 12) or plen > _BODY.size:
        return None
    if data[7] | (data[8] << 8) | (data[9] << 16) != _ID:
        return None
    if _crc(data[1 : 10 + plen] + _CRC_EXTRA, 0xFFFF) != _CRC.unpack_from(data, 10 + plen)[0]:
        return None
    payload = data[10 : 10 + plen]
    if plen < _BODY.size:
        payload += bytes(_BODY.size - plen)
    t, q0, q1, q2, q3, rr, pr, yr, th, ts, tc, mask = _BODY.unpack(payload)
    return AttitudeTargetMsg(t, (q0, q1, q2, q3), rr, pr, yr, th, ts, tc, mask, data[5])
