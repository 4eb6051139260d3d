"""CRC-16/MCRF4XX, MAVLink's X.25 checksum, one implementation for every frame.

The checksum of a frame is CRC-16/MCRF4XX (reflected polynomial 0x8408, initial value 0xFFFF,
no final xor) over every byte after the start byte up to the CRC (``len .. payload``), continued
over the message's CRC_EXTRA byte (a hash of its definition, so two ends that disagree on a
message's layout reject each other's frames). Check value: ``crc16(b"123456789") == 0x6F91``.

The register is computed by ``fastcrc`` (a compiled CRC library, a declared dependency), for
one frame and, in a loop, for a batch of frames: bench/bench_mavcodec.py measures it against
``binascii.crc_hqx`` on bit-reversed bytes and against a vectorised numpy table.
"""

from __future__ import annotations

import fastcrc
import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink

__all__ = ["CRC_EXTRA", "CRC_EXTRA_BYTE", "crc16", "crc16_frame", "crc16_rows"]

#: message id -> CRC_EXTRA of pymavlink's common dialect
CRC_EXTRA: dict[int, int] = {i: int(cls.crc_extra) for i, cls in mavlink.mavlink_map.items()}
#: message id -> CRC_EXTRA as one byte (what the CRC continues over)
CRC_EXTRA_BYTE: dict[int, bytes] = {i: bytes((x,)) for i, x in CRC_EXTRA.items()}

#: ``crc16(data, crc)``: the register after ``data`` (any bytes-like), continued from ``crc``
crc16 = fastcrc.crc16.mcrf4xx


def crc16_frame(body: bytes | bytearray | memoryview, crc_extra: bytes) -> int:
    """The checksum of a frame whose bytes after the start byte up to the CRC are ``body``."""
    return crc16(crc_extra, crc16(body, 0xFFFF))


def crc16_rows(rows: NDArray[np.uint8], lengths: NDArray[np.intp]) -> NDArray[np.uint16]:
    """CRC-16/MCRF4XX (init 0xFFFF) of the first ``lengths[r]`` bytes of each row of a
    ``(R, L)`` uint8 array."""
    width = rows.shape[1]
    flat = rows.tobytes()  # C order, one copy
    starts = range(0, len(flat), width)
    return np.array(
        [crc16(flat[s : s + n], 0xFFFF) for s, n in zip(starts, lengths.tolist(), strict=False)],
        dtype=np.uint16,
    )
