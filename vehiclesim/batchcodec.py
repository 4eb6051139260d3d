"""MAVLink 2 frames for many vehicles at once (numpy), byte for byte what pymavlink packs.

A frame (unsigned, MAVLink 2)::

    0xFD len incompat=0 compat=0 seq sysid compid msgid[3 LE] payload[len] crc[2 LE]

``payload`` is the message's fields in wire order (little-endian, packed: pymavlink's
``unpacker`` struct), with trailing zero bytes stripped (never below one byte), as
``MAVLink_message._pack`` does. ``crc`` is CRC-16/MCRF4XX (X.25: reflected polynomial 0x8408,
init 0xFFFF, no final xor) over ``len .. payload`` followed by the message's ``CRC_EXTRA`` byte.

The CRC is evaluated for all frames at once through its linearity over GF(2). One byte ``b``
updates the register as ``c' = S(c) ^ T[b]`` with ``S(c) = (c >> 8) ^ T[c & 0xFF]`` (``T`` the
usual 256-entry table, ``S`` and ``T`` linear), so after ``n`` bytes::

    crc = S^n(0xFFFF)  ^  XOR_j  P[n - 1 - j][b_j],        P[d][b] = S^d(T[b])

:data:`_P` (265 x 256, every distance a MAVLink 2 frame can have) and :data:`_INIT` (``S^n`` of
the initial value) are built once; a batch CRC is then one table gather over the ``(R, L)`` byte
matrix and one xor-reduction per row.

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

MAGIC_V2 = 0xFD
HEADER_LEN = 10  # magic .. msgid
CRC_LEN = 2
MAX_PAYLOAD = 255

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


def _crc_tables() -> tuple[NDArray[np.uint16], NDArray[np.uint16], NDArray[np.uint16]]:
    x = np.arange(256, dtype=np.uint32)
    x ^= (x << 4) & 0xFF
    table = ((x << 8) ^ (x << 3) ^ (x >> 4)) & 0xFFFF
    table = table.astype(np.uint16)
    n_max = HEADER_LEN - 1 + MAX_PAYLOAD + 1
    p = np.empty((n_max, 256), dtype=np.uint16)
    p[0] = table
    for d in range(1, n_max):
        prev = p[d - 1]
        p[d] = (prev >> 8) ^ table[prev & 0xFF]
    init = np.empty(n_max + 1, dtype=np.uint16)
    c = 0xFFFF
    for n in range(n_max + 1):
        init[n] = c
        c = (c >> 8) ^ int(table[c & 0xFF])
    return table, p, init


_TABLE, _P, _INIT = _crc_tables()
_P_FLAT = _P.ravel()


def crc16_mcrf4xx_scalar(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX of ``data`` byte by byte (the reference for :func:`crc16_mcrf4xx`)."""
    for b in data:
        crc = (crc >> 8) ^ int(_TABLE[(crc ^ b) & 0xFF])
    return crc


def crc16_mcrf4xx(data: ArrayLike, lengths: ArrayLike | None = None) -> NDArray[np.uint16]:
    """CRC-16/MCRF4XX (init 0xFFFF) of each row of a ``(R, L)`` uint8 array.

    ``lengths`` (R,): only the first ``lengths[r]`` bytes of row ``r`` count (default ``L``).
    """
    b = np.asarray(data, dtype=np.uint8)
    if b.ndim != 2:
        raise ValueError(f"data must be (R, L) bytes, got shape {b.shape}")
    r, width = b.shape
    if width > _P.shape[0]:
        raise ValueError(f"rows longer than {_P.shape[0]} bytes")
    n = np.full(r, width, dtype=np.intp) if lengths is None else np.asarray(lengths, np.intp)
    dist = n[:, None] - 1 - np.arange(width, dtype=np.intp)
    idx = np.maximum(dist, 0) * 256 + b
    contrib = _P_FLAT[idx]
    if lengths is not None:
        contrib[dist < 0] = 0
    return _INIT[n] ^ np.bitwise_xor.reduce(contrib, axis=1)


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
        fields = []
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
    data[:, 0] = MAGIC_V2
    data[:, 1] = plen
    data[:, 4] = np.asarray(seq, dtype=np.int64) & 0xFF
    data[:, 5] = sysid
    data[:, 6] = compid
    mid = layout.msg_id
    data[:, 7], data[:, 8], data[:, 9] = mid & 0xFF, (mid >> 8) & 0xFF, mid >> 16
    rows = np.arange(r)
    end = HEADER_LEN + plen  # first byte after the payload: CRC_EXTRA goes there for the CRC
    data[rows, end] = layout.crc_extra
    crc = crc16_mcrf4xx(data[:, 1:], end)  # over len .. payload, CRC_EXTRA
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
