"""MAVLink 2 frames for many vehicles at once (numpy), byte for byte what pymavlink packs.

A frame (unsigned, MAVLink 2)::

    0xFD len incompat=0 compat=0 seq sysid compid msgid[3 LE] payload[len] crc[2 LE]

``payload`` is the message's fields in wire order (little-endian, packed: pymavlink's
``unpacker`` struct), with trailing zero bytes stripped (never below one byte), as
``MAVLink_message._pack`` does. ``crc`` is CRC-16/MCRF4XX (X.25: reflected polynomial 0x8408,
init 0xFFFF, no final xor) over ``len .. payload`` followed by the message's ``CRC_EXTRA`` byte.

The header, the payload and the CRC_EXTRA byte are laid out for all frames at once in an
``(R, L)`` byte matrix; the CRC of each row is :func:`mavcodec.crc.crc16_rows`.

Values go through numpy casts: floats are rounded to float32 as ``struct.pack('<f')`` does (NaN
and infinities pass through with their sign); a float beyond the float32 range becomes an
infinity where pymavlink raises, and an integer outside its field's range wraps where pymavlink
raises -- callers clip integers to their fields first.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mavcodec.crc import crc16_rows
from mavcodec.frame import CRC_LEN, STX2
from mavcodec.frame import HEADER_LEN2 as HEADER_LEN

_STRUCT_TO_NUMPY = {
    "B": "u1",
    "b": "i1",
    "H": "<u2",
    "h": "<i2",
    "I": "<u4",
    "i": "<i4",
    "Q": "<u8",
    "q": "<i8",
    "f": "<f4",
    "d": "<f8",
    "c": "S1",
    "s": "S",
}


@dataclass(frozen=True)
class Layout:
    """A message's wire layout, taken from its pymavlink class."""

    name: str
    msg_id: int
    crc_extra: int
    dtype: np.dtype  # structured, wire order, packed little-endian

    @property
    def payload_len(self) -> int:
        """Untruncated payload length (bytes, extensions included)."""
        return int(self.dtype.itemsize)

    @classmethod
    def of(cls, msg_class: Any) -> Layout:
        """The layout of a pymavlink ``MAVLink_*_message`` class."""
        fmt = msg_class.unpacker.format
        if isinstance(fmt, bytes):
            fmt = fmt.decode()
        tokens = re.findall(r"(\d*)([a-zA-Z])", fmt.lstrip("<"))
        names = msg_class.ordered_fieldnames
        if len(tokens) != len(names):
            raise ValueError(f"{msg_class.__name__}: cannot map {fmt!r} onto {names}")
        fields: list[tuple[str, Any] | tuple[str, Any, tuple[int]]] = []
        for name, (count, code) in zip(names, tokens, strict=True):
            base = _STRUCT_TO_NUMPY[code]
            if code == "s":
                fields.append((name, f"S{count or 1}"))
            elif count:
                fields.append((name, base, (int(count),)))
            else:
                fields.append((name, base))
        dtype = np.dtype(fields)
        if dtype.itemsize != msg_class.unpacker.size:
            raise ValueError(f"{msg_class.__name__}: layout size mismatch")
        return cls(msg_class.msgname, int(msg_class.id), int(msg_class.crc_extra), dtype)

    def empty(self, rows: int) -> NDArray[Any]:
        """A zeroed payload array of ``rows`` messages (fill its fields, then :func:`encode`)."""
        return np.zeros(rows, dtype=self.dtype)


@dataclass
class Frames:
    """``R`` packed frames: row ``r`` is ``data[r, :length[r]]``."""

    data: NDArray[np.uint8]  # (R, HEADER_LEN + payload_len + CRC_LEN)
    length: NDArray[np.intp]  # (R,)

    def frame(self, r: int) -> bytes:
        """Frame ``r`` as bytes."""
        return self.data[r, : self.length[r]].tobytes()


def encode(
    layout: Layout,
    payload: NDArray[Any],
    seq: ArrayLike,
    sysid: ArrayLike,
    compid: ArrayLike = 1,
) -> Frames:
    """Pack one frame per payload row; ``seq``, ``sysid``, ``compid`` per row or scalar."""
    if payload.dtype != layout.dtype:
        raise ValueError(f"payload dtype is not the {layout.name} layout")
    r = len(payload)
    plen_full = layout.payload_len
    body = payload.view(np.uint8).reshape(r, plen_full)
    data = np.zeros((r, HEADER_LEN + plen_full + CRC_LEN), dtype=np.uint8)
    data[:, HEADER_LEN : HEADER_LEN + plen_full] = body
    # MAVLink 2 truncation: strip trailing zeros, keep at least one byte
    nz = body[:, ::-1] != 0
    plen = np.where(nz.any(axis=1), plen_full - np.argmax(nz, axis=1), 1).astype(np.intp)
    data[:, 0] = STX2
    data[:, 1] = plen
    data[:, 4] = np.asarray(seq, dtype=np.int64) & 0xFF
    data[:, 5] = sysid
    data[:, 6] = compid
    mid = layout.msg_id
    data[:, 7], data[:, 8], data[:, 9] = mid & 0xFF, (mid >> 8) & 0xFF, mid >> 16
    rows = np.arange(r)
    end = HEADER_LEN + plen  # first byte after the payload: CRC_EXTRA goes there for the CRC
    data[rows, end] = layout.crc_extra
    crc = crc16_rows(data[:, 1:], end)  # over len .. payload, CRC_EXTRA
    data[rows, end] = crc & 0xFF
    data[rows, end + 1] = crc >> 8
    return Frames(data, end + CRC_LEN)


@dataclass
class Packed:
    """Frames concatenated per vehicle: vehicle ``vehicle[j]``'s bytes are
    ``buffer[start[j]:end[j]]`` (``count[j]`` frames, in the order they were given)."""

    buffer: bytes
    vehicle: NDArray[np.intp]
    start: NDArray[np.intp]
    end: NDArray[np.intp]
    count: NDArray[np.intp]


def concat_by_vehicle(parts: list[tuple[NDArray[np.intp], Frames]]) -> Packed:
    """Concatenate frames per vehicle: ``parts`` is ``[(vehicle of each row, frames), ...]``.

    Within a vehicle, frames keep the order of ``parts`` (then of rows).
    """
    parts = [(np.asarray(v, np.intp), f) for v, f in parts if len(v)]
    if not parts:
        e = np.zeros(0, np.intp)
        return Packed(b"", e, e, e, e)
    veh = np.concatenate([v for v, _ in parts])
    lens = np.concatenate([f.length for _, f in parts])
    order = np.argsort(veh, kind="stable")
    ends = np.cumsum(lens[order])
    starts_sorted = ends - lens[order]
    start = np.empty_like(starts_sorted)
    start[order] = starts_sorted
    buf = np.empty(int(ends[-1]) if len(ends) else 0, dtype=np.uint8)
    k = 0
    for v, f in parts:
        n = len(v)
        width = f.data.shape[1]
        cols = np.arange(width)
        mask = cols < f.length[:, None]
        dst = start[k : k + n, None] + cols
        buf[dst[mask]] = f.data[mask]
        k += n
    vs = veh[order]
    first = np.flatnonzero(np.r_[True, vs[1:] != vs[:-1]])
    last = np.r_[first[1:], len(vs)]
    return Packed(
        buf.tobytes(),
        vs[first],
        starts_sorted[first],
        ends[last - 1],
        (last - first).astype(np.intp),
    )


def frames_from_bytes(frames: list[bytes]) -> Frames:
    """Already packed frames (e.g. from pymavlink) as a :class:`Frames` block."""
    width = max((len(f) for f in frames), default=0)
    data = np.zeros((len(frames), width), dtype=np.uint8)
    for r, f in enumerate(frames):
        data[r, : len(f)] = np.frombuffer(f, dtype=np.uint8)
    return Frames(data, np.array([len(f) for f in frames], dtype=np.intp))
