"""mavcodec costs against pymavlink and the alternatives, measured in the same run.

Figures (medians over repeats, microseconds per call):
1. CRC-16/MCRF4XX of a 40-byte frame body: fastcrc (mavcodec's) vs ``binascii.crc_hqx`` on
   bit-reversed bytes vs pymavlink's ``x25crc`` (pure Python).
2. CRC of R frames at once (R = 10, 1000, 5000; 30-50 bytes each): :func:`mavcodec.crc.crc16_rows`
   (a loop of fastcrc calls) vs a vectorised numpy table gather (the CRC's linearity over GF(2),
   the former vehiclesim implementation, rebuilt here as the alternative measured).
3. One frame decoded from its fixed layout (:func:`mavcodec.messages.decode_frame`) vs
   pymavlink's ``decode``: ATTITUDE (what the links receive), SET_ATTITUDE_TARGET (the vehicle).
4. SET_ATTITUDE_TARGET encoded by :meth:`mavcodec.parser.Codec.encode_set_attitude_target` vs
   pymavlink's ``pack``, unsigned and signed.
5. R ATTITUDE frames encoded by :func:`mavcodec.batch.encode` vs R pymavlink ``pack`` calls.
6. Signing: :meth:`Signing.sign_frames` of a 10-frame block, :meth:`Signing.check` of one frame.
"""

from __future__ import annotations

import binascii
from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from bench.reference import per_call_us
from mavcodec import batch
from mavcodec.crc import crc16, crc16_rows
from mavcodec.messages import decode_frame
from mavcodec.parser import Codec
from mavcodec.signing import Signing

KEY = bytes(range(32))


def _us(fn: Callable[[], object], n: int) -> float:
    """Median per-call cost (us): :func:`bench.reference.per_call_us`, 5 repeats."""
    return per_call_us(fn, n, repeats=5)


_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))


def _crc_hqx(data: bytes) -> int:
    """MCRF4XX by the reflected-CRC identity on ``binascii.crc_hqx`` (the alternative)."""
    c = binascii.crc_hqx(data.translate(_REV8), 0xFFFF)
    return (_REV8[c & 0xFF] << 8) | _REV8[c >> 8]


def _table_gather() -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """The numpy batch CRC (the alternative): after n bytes the register is
    ``S^n(0xFFFF) ^ XOR_j P[n - 1 - j][b_j]`` with ``P[d][b] = S^d(T[b])``."""
    x = np.arange(256, dtype=np.uint32)
    x ^= (x << 4) & 0xFF
    table = (((x << 8) ^ (x << 3) ^ (x >> 4)) & 0xFFFF).astype(np.uint16)
    p = np.empty((265, 256), dtype=np.uint16)
    p[0] = table
    for d in range(1, 265):
        p[d] = (p[d - 1] >> 8) ^ table[p[d - 1] & 0xFF]
    init = np.empty(266, dtype=np.uint16)
    c = 0xFFFF
    for k in range(266):
        init[k] = c
        c = (c >> 8) ^ int(table[c & 0xFF])
    flat = p.ravel()

    def rows(data: np.ndarray, lengths: np.ndarray) -> np.ndarray:
        dist = lengths[:, None] - 1 - np.arange(data.shape[1])
        contrib = flat[np.maximum(dist, 0) * 256 + data]
        contrib[dist < 0] = 0
        return init[lengths] ^ np.bitwise_xor.reduce(contrib, axis=1)

    return rows


def bench_crc() -> None:
    rng = np.random.default_rng(1)
    body = rng.integers(0, 256, 40, dtype=np.uint8).tobytes()
    assert crc16(body, 0xFFFF) == _crc_hqx(body) == mavlink.x25crc(body).crc
    fc = _us(lambda: crc16(body, 0xFFFF), 20000)
    hqx = _us(lambda: _crc_hqx(body), 20000)
    pm = _us(lambda: mavlink.x25crc(body), 2000)
    print(f"crc 40 B: fastcrc {fc:.2f} us, crc_hqx identity {hqx:.2f} us (x{hqx / fc:.1f}), "
          f"pymavlink x25crc {pm:.1f} us (x{pm / fc:.0f})")  # fmt: skip
    gather = _table_gather()
    for r in (10, 1000, 5000):
        data = rng.integers(0, 256, (r, 50), dtype=np.uint8)
        lengths = rng.integers(30, 51, r)
        assert (crc16_rows(data, lengths) == gather(data, lengths)).all()
        n = max(5, 20000 // r)
        loop = _us(lambda data=data, lengths=lengths: crc16_rows(data, lengths), n)
        vec = _us(lambda data=data, lengths=lengths: gather(data, lengths), n)
        print(f"crc of {r} frames: fastcrc loop {loop:.0f} us, numpy table gather {vec:.0f} us "
              f"(ratio {vec / loop:.2f})")  # fmt: skip


def bench_frames() -> None:
    peer = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    att = mavlink.MAVLink_attitude_message(1234, 0.1, -0.2, 0.3, 0.01, 0.02, 0.03).pack(peer)
    q = (0.99, 0.01, -0.02, 0.1)
    sat = gcs.set_attitude_target_encode(1, 1, 1, 7, list(q), 0, 0, 0, 0.5).pack(gcs)
    rx = mavlink.MAVLink(None)
    for name, frame in (("ATTITUDE", att), ("SET_ATTITUDE_TARGET", sat)):
        fast = _us(lambda frame=frame: decode_frame(frame), 20000)
        slow = _us(lambda frame=frame: rx.decode(bytearray(frame)), 5000)
        print(f"decode {name}: fixed layout {fast:.2f} us, pymavlink {slow:.2f} us "
              f"(ratio {slow / fast:.1f})")  # fmt: skip
    for signed in (False, True):
        codec = Codec(255, 190)
        codec.signing = Signing(KEY) if signed else None
        if signed:
            gcs.signing.secret_key, gcs.signing.sign_outgoing = KEY, True
        fast = _us(lambda c=codec: c.encode_set_attitude_target(1, 1, 1, 7, q, (0, 0, 0), 0.5), 20000)  # fmt: skip  # noqa: E501
        slow = _us(lambda: gcs.set_attitude_target_encode(1, 1, 1, 7, list(q), 0, 0, 0, 0.5).pack(gcs), 5000)  # fmt: skip  # noqa: E501
        label = "signed" if signed else "unsigned"
        print(f"encode SET_ATTITUDE_TARGET {label}: mavcodec {fast:.2f} us, pymavlink "
              f"{slow:.2f} us (ratio {slow / fast:.1f})")  # fmt: skip


def bench_batch() -> None:
    lay = batch.Layout.of(mavlink.MAVLink_attitude_message)
    rng = np.random.default_rng(2)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    for r in (10, 100, 1000):
        p = lay.empty(r)
        for name in lay.dtype.names:
            p[name] = rng.normal(size=r) if lay.dtype[name].kind == "f" else np.arange(r)
        seq, sysid = np.arange(r) & 0xFF, np.arange(r) % 250 + 1
        rows = p.tolist()
        vec = _us(lambda p=p, seq=seq, sysid=sysid: batch.encode(lay, p, seq, sysid), max(5, 5000 // r))  # fmt: skip  # noqa: E501

        def loop(rows: list[tuple[float, ...]] = rows) -> None:
            for row in rows:
                mavlink.MAVLink_attitude_message(*row).pack(mav)

        pm = _us(loop, max(3, 500 // r))
        print(f"batch encode {r} ATTITUDE: numpy {vec:.0f} us ({vec / r:.2f} us/frame), "
              f"pymavlink {pm:.0f} us (ratio {pm / vec:.1f})")  # fmt: skip


def bench_signing() -> None:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    block = b"".join(
        mavlink.MAVLink_attitude_message(k, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav) for k in range(10)
    )
    sg = Signing(KEY)
    sign = _us(lambda: sg.sign_frames(block), 2000)
    one = sg.sign_frames(block[: len(block) // 10])
    check = _us(lambda: sg.check(one, 0, len(one), False), 20000)
    print(f"signing: sign_frames 10 frames {sign:.1f} us ({sign / 10:.2f} us/frame), "
          f"check one {check:.2f} us")  # fmt: skip


def main() -> None:
    bench_crc()
    bench_frames()
    bench_batch()
    bench_signing()


if __name__ == "__main__":
    main()
