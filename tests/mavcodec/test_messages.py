"""The fixed-layout decoder of SET_ATTITUDE_TARGET (the vehicle's hot message), against pymavlink.

Random messages (some fields zero, so MAVLink 2 trims the payload's trailing zeros) packed by
pymavlink decode to the same field values as ``parse_buffer`` gives; a frame that is not plainly
one valid unsigned SET_ATTITUDE_TARGET (bad CRC, signed, another id, two frames, truncated,
MAVLink 1) is left to pymavlink (None).
"""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from mavcodec.messages import FIXED, decode_frame

_SAT_ONLY = {82: FIXED[82]}


def _decode(frame: bytes, signed: bool = False) -> object:
    """What vehiclesim's endpoint decodes: one frame of SET_ATTITUDE_TARGET only."""
    return decode_frame(frame, signed, _SAT_ONLY)


def _pack(rng: np.random.Generator, seq: int) -> tuple[bytes, object]:
    gcs = mavlink.MAVLink(None, srcSystem=int(rng.integers(1, 256)), srcComponent=190)
    gcs.seq = seq
    zero_tail = rng.random() < 0.5
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    msg = mavlink.MAVLink_set_attitude_target_message(
        int(rng.integers(0, 2**32)), int(rng.integers(0, 256)),
        0 if zero_tail else int(rng.integers(0, 256)),
        0 if zero_tail else int(rng.integers(0, 256)),
        [float(c) for c in q], *(float(c) for c in rng.normal(size=3)),
        0.0 if rng.random() < 0.2 else float(rng.random()),
    )  # fmt: skip
    return msg.pack(gcs), msg


@pytest.mark.parametrize("seed", range(5))
def test_decode_equals_pymavlink(seed: int) -> None:
    rng = np.random.default_rng(seed)
    trimmed = 0
    for k in range(200):
        frame, _ = _pack(rng, k % 256)
        trimmed += frame[1] < 39
        rx = mavlink.MAVLink(None)
        ref = rx.parse_buffer(frame)[0]
        got = _decode(frame)
        assert got is not None
        assert got.get_type() == ref.get_type() == "SET_ATTITUDE_TARGET"
        assert got.get_srcSystem() == ref.get_srcSystem()
        for name in ("time_boot_ms", "body_roll_rate", "body_pitch_rate", "body_yaw_rate",
                     "thrust", "target_system", "target_component", "type_mask"):  # fmt: skip
            assert getattr(got, name) == getattr(ref, name), name
        assert list(got.q) == list(ref.q)
    assert trimmed > 20  # the zero-extension path really ran


def test_anything_else_is_left_to_pymavlink() -> None:
    rng = np.random.default_rng(9)
    frame, _ = _pack(rng, 3)
    assert _decode(frame) is not None
    bad_crc = frame[:-1] + bytes([frame[-1] ^ 0x55])
    assert _decode(bad_crc) is None
    signed = frame[:2] + b"\x01" + frame[3:]
    assert _decode(signed) is None
    assert _decode(frame + frame) is None  # two frames: the general path
    assert _decode(frame[:-3]) is None
    assert _decode(b"") is None
    hb = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mavlink.MAVLink(None))
    assert _decode(hb) is None
    assert _decode(b"\xfe" + frame[1:]) is None  # not a MAVLink 2 start byte


def test_a_signed_frame_is_decoded_only_when_signing_is_on() -> None:
    """One signed SET_ATTITUDE_TARGET frame (13 bytes longer): decoded with ``signed=True``
    (the endpoint then checks the signature), None without; an unsigned one the other way."""
    import time as _time

    signer = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    signer.signing.secret_key = bytes(range(32))
    signer.signing.sign_outgoing = True
    signer.signing.timestamp = int((_time.time() - 1420070400) * 1e5)
    plain = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    args = (123, 1, 1, 7, [0.9, 0.1, 0.2, 0.3], 0.0, 0.0, 0.0, 0.6)
    signed = signer.set_attitude_target_encode(*args).pack(signer)
    unsigned = plain.set_attitude_target_encode(*args).pack(plain)
    assert len(signed) == len(unsigned) + 13 and signed[2] == 1
    m = _decode(signed, signed=True)
    assert m is not None and m.time_boot_ms == 123 and abs(m.thrust - 0.6) < 1e-6
    assert m.q == pytest.approx((0.9, 0.1, 0.2, 0.3))
    assert _decode(signed) is None
    assert _decode(unsigned, signed=True) is None
    assert _decode(unsigned) is not None
    bad = bytearray(signed)
    bad[12] ^= 1  # payload changed: the CRC fails
    assert _decode(bytes(bad), signed=True) is None


def _random_args(cls: object, rng: np.random.Generator) -> list[object]:
    """Random values for every field of a pymavlink message class (constructor order), about
    half of them zero so that trailing zeros are trimmed."""
    args: list[object] = []
    for name in cls.fieldnames:  # type: ignore[attr-defined]
        t = cls.fieldtypes[cls.fieldnames.index(name)]  # type: ignore[attr-defined]
        n = cls.array_lengths[cls.ordered_fieldnames.index(name)]  # type: ignore[attr-defined]
        zero = rng.random() < 0.5
        if t in ("float", "double"):
            v: object = 0.0 if zero else float(np.float32(rng.normal(0, 100)))
        else:
            bits = int("".join(c for c in t if c.isdigit()) or 8)
            lo, hi = (
                (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1)
                if t.startswith("int")
                else (0, 2**bits - 1)
            )
            v = 0 if zero else int(rng.integers(lo, hi, endpoint=True))
        args.append([v] * n if n else v)
    return args


@pytest.mark.parametrize("msg_id", sorted(FIXED))
def test_every_fixed_layout_message_decodes_like_pymavlink(msg_id: int) -> None:
    cls = mavlink.mavlink_map[msg_id]
    rng = np.random.default_rng(msg_id)
    peer = mavlink.MAVLink(None, srcSystem=42, srcComponent=7)
    ref = mavlink.MAVLink(None)
    for _ in range(50):
        frame = cls(*_random_args(cls, rng)).pack(peer)
        got, want = decode_frame(frame), ref.decode(bytearray(frame))
        assert got is not None and got.get_type() == want.get_type()
        assert (got.get_srcSystem(), got.get_srcComponent()) == (42, 7)
        for name in got._fields[:-2]:
            base = name.rstrip("1234") if not hasattr(want, name) else name
            value = getattr(want, base)
            if isinstance(value, list):
                value = value[int(name[-1]) - 1]
            assert getattr(got, name) == value, (name, frame.hex())
