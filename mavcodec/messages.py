"""The hot messages both sides receive, as named tuples decoded from their fixed layout.

Each tuple has pymavlink's field names (a message reads the same whichever path decoded it),
then ``srcSystem`` and ``srcComponent``, and pymavlink's ``get_type()``, ``get_srcSystem()`` and
``get_srcComponent()``. Its fields are a prefix of the message's wire order (pymavlink's
``ordered_fieldnames``), so one ``struct.unpack`` of the zero re-extended payload plus the source
is the tuple.

- the coordinator's links: ATTITUDE (30), ATTITUDE_QUATERNION (31, without the
  ``repr_offset_q`` extension) and LOCAL_POSITION_NED (32) at the control rate; HEARTBEAT (0),
  SYS_STATUS (1) and EXTENDED_SYS_STATE (245) at 1-5 Hz, every field (tuple types built from
  pymavlink's own layout of them by :func:`plain_tuple_type`);
- the vehicle: SET_ATTITUDE_TARGET (82), which a ground station streams at 50 Hz or more, its
  quaternion flattened to ``q1 .. q4`` with a ``q`` property, without the ``thrust_body``
  extension.

:data:`FIXED` maps each of these message ids to ``(CRC_EXTRA byte, layout struct, tuple type)``;
:func:`decode_frame` decodes one complete frame of one of them.
"""

from __future__ import annotations

import struct
from collections import namedtuple
from typing import Any, NamedTuple

from pymavlink.dialects.v20 import common as mavlink

from mavcodec.crc import CRC_EXTRA_BYTE, crc16
from mavcodec.frame import IFLAG_SIGNED, SIGNATURE_LEN, STX2

MAVLinkMessage = Any  # pymavlink's MAVLink_message or a fixed-layout tuple (duck-typed)
_tuple_new = tuple.__new__


class Attitude(NamedTuple):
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


class AttitudeQuaternion(NamedTuple):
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


class LocalPositionNed(NamedTuple):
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


class SetAttitudeTarget(NamedTuple):
    """SET_ATTITUDE_TARGET (82): attitude q = (w, x, y, z) of FRD in NED, body rates (rad/s),
    normalised thrust, the target and the type mask (bits: ignore roll/pitch/yaw rate 1/2/4,
    thrust 64, attitude 128)."""

    time_boot_ms: int
    q1: float
    q2: float
    q3: float
    q4: float
    body_roll_rate: float
    body_pitch_rate: float
    body_yaw_rate: float
    thrust: float
    target_system: int
    target_component: int
    type_mask: int
    srcSystem: int
    srcComponent: int

    @property
    def q(self) -> tuple[float, float, float, float]:
        """The quaternion (w, x, y, z), pymavlink's ``q``."""
        return (self.q1, self.q2, self.q3, self.q4)

    def get_type(self) -> str:
        return "SET_ATTITUDE_TARGET"

    def get_srcSystem(self) -> int:
        return self.srcSystem

    def get_srcComponent(self) -> int:
        return self.srcComponent


def plain_tuple_type(cls: Any) -> type:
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


def _spec(cls: Any, layout: str | None, tuple_type: type) -> tuple[bytes, struct.Struct, type]:
    fmt = cls.unpacker.format if layout is None else layout
    return CRC_EXTRA_BYTE[cls.id], struct.Struct(fmt), tuple_type


#: message id -> (CRC_EXTRA byte, layout struct, tuple type) of the fixed-layout messages
FIXED: dict[int, tuple[bytes, struct.Struct, type]] = {
    30: _spec(mavlink.MAVLink_attitude_message, "<Iffffff", Attitude),
    31: _spec(mavlink.MAVLink_attitude_quaternion_message, "<Ifffffff", AttitudeQuaternion),
    32: _spec(mavlink.MAVLink_local_position_ned_message, "<Iffffff", LocalPositionNed),
    82: _spec(mavlink.MAVLink_set_attitude_target_message, "<IffffffffBBB", SetAttitudeTarget),
    **{
        cls.id: _spec(cls, None, plain_tuple_type(cls))
        for cls in (
            mavlink.MAVLink_heartbeat_message,
            mavlink.MAVLink_sys_status_message,
            mavlink.MAVLink_extended_sys_state_message,
        )
    },
}


def decode_frame(
    frame: bytes | bytearray | memoryview,
    signed: bool = False,
    table: dict[int, tuple[bytes, struct.Struct, type]] = FIXED,
) -> MAVLinkMessage | None:
    """The message of ``frame`` if it is exactly one complete, CRC-valid MAVLink 2 frame of a
    message in ``table`` (:data:`FIXED` or a part of it): unsigned (``signed``: signed, 13 bytes
    longer, whose signature the caller checks) and no other incompatibility flag; else ``None``
    (the caller hands the bytes to pymavlink, which counts what is wrong with them)."""
    n = len(frame)
    if n < 12 or frame[0] != STX2 or frame[2] != (IFLAG_SIGNED if signed else 0):
        return None
    plen = frame[1]
    spec = table.get(frame[7] | (frame[8] << 8) | (frame[9] << 16))
    if spec is None or n != plen + (12 + SIGNATURE_LEN if signed else 12):
        return None
    crc_extra, layout, tuple_type = spec
    body = bytes(frame[1 : 10 + plen])
    if crc16(body + crc_extra, 0xFFFF) != frame[10 + plen] | (frame[11 + plen] << 8):
        return None
    size = layout.size
    if plen >= size:
        values = layout.unpack_from(body, 9)
    else:
        values = layout.unpack(body[9:].ljust(size, b"\x00"))
    return _tuple_new(tuple_type, (*values, frame[5], frame[6]))
