"""mavcodec.parser.Codec: bad frames are counted BAD_DATA (never raised); the fast path (the
frame walk, the fixed-layout decode and encode, the CRC) equals pymavlink."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from mavcodec.crc import crc16, crc16_frame
from mavcodec.messages import decode_frame
from mavcodec.parser import Codec


def _peer(sysid: int = 1, compid: int = 1) -> mavlink.MAVLink:
    return mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)


def _pack(mav: mavlink.MAVLink, msg: object) -> bytes:
    buf = msg.pack(mav)  # type: ignore[attr-defined]
    mav.seq = (mav.seq + 1) % 256
    return buf


def test_crc_matches_pymavlink_x25_and_continues_from_any_seed() -> None:
    assert crc16(b"123456789", 0xFFFF) == 0x6F91  # the CRC-16/MCRF4XX check value
    rng = np.random.default_rng(7)
    for n in (1, 7, 9, 40, 255):
        data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        assert crc16(data, 0xFFFF) == mavlink.x25crc(data).crc
        assert crc16(memoryview(data), 0xFFFF) == mavlink.x25crc(data).crc
        head, tail = data[: n // 2], data[n // 2 :]
        assert crc16(tail, crc16(head, 0xFFFF)) == crc16(data, 0xFFFF)
        extra = bytes((int(rng.integers(0, 256)),))
        ref = mavlink.x25crc(data)
        ref.accumulate(extra)
        assert crc16_frame(data, extra) == ref.crc


def test_garbage_bad_crc_and_truncation_are_counted_not_raised() -> None:
    peer = _peer()
    good = _pack(peer, mavlink.MAVLink_attitude_message(1000, 0.1, -0.2, 0.3, 0.0, 0.0, 0.0))
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    for fast in (True, False):
        codec = Codec(fast=fast)
        assert codec.feed_datagram(b"\x01\x02garbage\x00\xff") == []
        assert codec.feed_datagram(bytes(bad_crc)) == []
        assert codec.feed_datagram(good[:-5]) == []  # truncated in the payload
        assert codec.feed_datagram(good[:3]) == []  # truncated in the header
        msgs = codec.feed_datagram(good)  # the parser was reset: the next datagram is fine
        c = codec.counters
        assert [m.get_type() for m in msgs] == ["ATTITUDE"]
        assert msgs[0].roll == pytest.approx(0.1, abs=1e-7)
        assert c.bad_data == 2, fast  # garbage prefix, bad CRC
        assert c.truncated == 2
        assert c.frames_in == 1
        assert c.datagrams_in == 5


def test_stream_chunks_reassemble_and_garbage_between_frames_is_counted() -> None:
    peer = _peer()
    frames = [
        _pack(peer, mavlink.MAVLink_local_position_ned_message(i, i, 2.0 * i, -1.0, 0, 0, 0))
        for i in range(5)
    ]
    stream = frames[0] + frames[1] + b"\x00\x11\x22" + frames[2] + frames[3] + frames[4]
    codec = Codec()
    got = []
    for k in range(0, len(stream), 7):  # 7-byte chunks split every frame
        got += codec.feed_stream(stream[k : k + 7])
    assert [m.time_boot_ms for m in got] == [0, 1, 2, 3, 4]
    assert codec.counters.bad_data == 1
    assert codec.counters.lost_frames == 0


def test_sequence_gaps_count_lost_frames() -> None:
    peer = _peer()
    codec = Codec()
    frames = [_pack(peer, mavlink.MAVLink_attitude_message(i, 0, 0, 0, 0, 0, 0)) for i in range(10)]
    for i in (0, 1, 2, 5, 6, 9):  # drops 3, 4, 7, 8
        codec.feed_datagram(frames[i])
    assert codec.counters.lost_frames == 4


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_fast_decode_equals_pymavlink_for_hot_messages(seed: int) -> None:
    rng = np.random.default_rng(seed)
    peer = _peer(sysid=int(rng.integers(1, 255)), compid=1)
    ref = mavlink.MAVLink(None)
    vals = [float(np.float32(v)) for v in rng.normal(size=8)]
    msgs = [
        mavlink.MAVLink_attitude_message(123456, *vals[:6]),
        mavlink.MAVLink_attitude_message(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),  # all zero: truncated
        mavlink.MAVLink_attitude_quaternion_message(77, *vals[:7], [0.0, 0.0, 0.0, 0.0]),
        mavlink.MAVLink_local_position_ned_message(99, *vals[:3], 0.0, 0.0, 0.0),  # v truncated
    ]
    for msg in msgs:
        frame = _pack(peer, msg)
        fast = decode_frame(frame)
        slow = ref.decode(bytearray(frame))
        assert fast is not None
        assert fast.get_type() == slow.get_type()
        assert fast.get_srcSystem() == slow.get_srcSystem()
        for name in fast._fields:
            if name in ("srcSystem", "srcComponent"):
                continue
            assert getattr(fast, name) == getattr(slow, name), name


def test_fast_decode_rejects_bad_crc_and_other_messages() -> None:
    peer = _peer()
    frame = bytearray(_pack(peer, mavlink.MAVLink_attitude_message(1, 1, 1, 1, 1, 1, 1)))
    frame[12] ^= 0x01
    assert decode_frame(frame) is None
    assert decode_frame(bytes(frame[:-1])) is None  # truncated
    hb = _pack(peer, mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3))
    assert decode_frame(hb) is not None  # HEARTBEAT has a fixed layout
    cmd = _pack(peer, mavlink.MAVLink_command_ack_message(400, 0))
    assert decode_frame(cmd) is None  # COMMAND_ACK has none: pymavlink's


@pytest.mark.parametrize(
    ("q", "rates", "thrust", "mask"),
    [
        ((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.5, 7),
        ((0.9238795, 0.0, 0.0, 0.3826834), (0.0, 0.0, 0.0), 0.61, 7),
        ((0.99, 0.1, -0.05, 0.02), (0.1, -0.2, 0.3), 0.0, 0),  # trailing zeros: mask 0, thrust 0
        ((0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0),  # all-zero payload keeps 1 byte
    ],
)
def test_fast_set_attitude_target_is_byte_identical_to_pymavlink(
    q: tuple[float, float, float, float],
    rates: tuple[float, float, float],
    thrust: float,
    mask: int,
) -> None:
    fast, slow = Codec(255, 190, fast=True), Codec(255, 190, fast=False)
    for k in range(3):  # sequence numbers advance identically
        a = fast.encode_set_attitude_target(1000 + k, 7, 1, mask, q, rates, thrust)
        b = slow.encode_set_attitude_target(1000 + k, 7, 1, mask, q, rates, thrust)
        assert a == b
    m = mavlink.MAVLink(None).decode(bytearray(a))
    assert m.get_type() == "SET_ATTITUDE_TARGET"
    assert m.type_mask == mask
    assert m.target_system == 7
    assert m.thrust == pytest.approx(thrust, abs=1e-6)
    assert len(a) == 12 + a[1]
    payload = a[10 : 10 + a[1]]
    assert len(payload) >= 1
    assert payload == payload.rstrip(b"\x00") or len(payload) == 1


def test_mavlink2_header_layout_of_set_attitude_target() -> None:
    buf = Codec(255, 190).encode_set_attitude_target(
        5, 3, 1, 7, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.5
    )
    stx, plen, incompat, compat, seq, sysid, compid = struct.unpack_from("<7B", buf)
    assert (stx, incompat, compat, seq, sysid, compid) == (0xFD, 0, 0, 0, 255, 190)
    assert buf[7] | buf[8] << 8 | buf[9] << 16 == 82
    assert plen == 39  # 4 + 16 + 12 + 4 + 3 bytes, nothing to truncate (type_mask 7 last)
    time_boot_ms, w, x, y, z = struct.unpack_from("<I4f", buf, 10)
    assert (time_boot_ms, w, x, y, z) == (5, 1.0, 0.0, 0.0, 0.0)
    assert math.isclose(struct.unpack_from("<f", buf, 10 + 32)[0], 0.5)


# ---- multi-frame datagrams: the frame walk equals pymavlink ------------------------------


def _fields(m: object) -> dict[str, object]:
    """A message's decoded fields (pymavlink message or fast tuple) plus source ids."""
    names = m._fields if hasattr(m, "_fields") else m.get_fieldnames()  # type: ignore[attr-defined]
    out = {n: getattr(m, n) for n in names if n not in ("srcSystem", "srcComponent")}
    out["_src"] = (m.get_srcSystem(), m.get_srcComponent())  # type: ignore[attr-defined]
    out["_type"] = m.get_type()  # type: ignore[attr-defined]
    return out


def _assert_same(fast: list[object], slow: list[object]) -> None:
    assert [m.get_type() for m in fast] == [m.get_type() for m in slow]  # type: ignore[attr-defined]
    for a, b in zip(fast, slow, strict=True):
        fa, fb = _fields(a), _fields(b)
        for k, v in fa.items():  # the fast tuples carry a subset (no repr_offset_q)
            assert v == fb[k], (fa["_type"], k, v, fb[k])


def _vehiclesim_tick(mav: mavlink.MAVLink, k: int, rng: np.random.Generator) -> list[bytes]:
    """One tick of PX4-like telemetry frames (random float32 values, some zero-truncated)."""
    v = [float(np.float32(x)) for x in rng.normal(size=8)]
    msgs = [
        mavlink.MAVLink_attitude_message(k, *v[:6]),
        mavlink.MAVLink_attitude_quaternion_message(k, *v[:7], [0.0, 0.0, 0.0, 0.0]),
        mavlink.MAVLink_local_position_ned_message(k, *v[:3], 0.0, 0.0, 0.0),  # zero tail
        mavlink.MAVLink_global_position_int_message(k, 473977000, 85455000, 500, 0, 0, 0, 0, 0),
        mavlink.MAVLink_attitude_target_message(k, 7, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.4),
        mavlink.MAVLink_attitude_message(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),  # 1-byte payload
    ]
    if k % 3 == 0:
        msgs.append(mavlink.MAVLink_heartbeat_message(2, 12, 0x59, 6 << 16, 3, 3))
        msgs.append(mavlink.MAVLink_extended_sys_state_message(0, 2))
        msgs.append(mavlink.MAVLink_command_ack_message(511, 0, 0, 0, 255, 190))
    if k % 4 == 0:  # with the MAVLink 2 extension fields, and with them zero (truncated)
        ext = (0x4000000 | k, 0, 0) if k % 8 == 0 else (0, 0, 0)
        msgs.append(
            mavlink.MAVLink_sys_status_message(
                0x3F, 0x3F, 0x2F, 250, 12150, -1, 87, 0, 3, 0, 0, 0, 0, *ext
            )
        )
    return [_pack(mav, m) for m in msgs]


def _feed_both(datagrams: list[bytes]) -> tuple[Codec, Codec, list[object], list[object]]:
    fast, slow = Codec(fast=True), Codec(fast=False)
    got_fast: list[object] = []
    got_slow: list[object] = []
    for d in datagrams:
        got_fast += fast.feed_datagram(d)
        got_slow += slow.feed_datagram(d)
    return fast, slow, got_fast, got_slow


def _same_counters(fast: Codec, slow: Codec) -> None:
    a, b = fast.counters, slow.counters
    for name in ("datagrams_in", "bytes_in", "frames_in", "bad_data", "truncated", "lost_frames"):
        assert getattr(a, name) == getattr(b, name), name


@pytest.mark.parametrize("seed", [4, 5])
def test_multi_frame_datagrams_decode_field_for_field_like_pymavlink(seed: int) -> None:
    rng = np.random.default_rng(seed)
    mav = _peer(sysid=3)
    datagrams = [b"".join(_vehiclesim_tick(mav, k, rng)) for k in range(12)]
    fast, slow, got_fast, got_slow = _feed_both(datagrams)
    assert len(got_slow) == 12 * 6 + 4 * 3 + 3
    _assert_same(got_fast, got_slow)
    _same_counters(fast, slow)
    # every ATTITUDE / ATTITUDE_QUATERNION / LOCAL_POSITION_NED, HEARTBEAT, EXTENDED_SYS_STATE and
    # SYS_STATUS took the fast path (GLOBAL_POSITION_INT, ATTITUDE_TARGET, COMMAND_ACK did not)
    assert fast.counters.fast_frames_in == 12 * 4 + 4 * 2 + 3
    assert slow.counters.fast_frames_in == 0


def test_bad_crc_in_the_middle_is_counted_and_the_others_decoded() -> None:
    rng = np.random.default_rng(9)
    mav = _peer()
    frames = _vehiclesim_tick(mav, 3, rng)
    bad = bytearray(frames[2])
    bad[12] ^= 0x40  # payload bit flip in LOCAL_POSITION_NED
    datagram = b"".join([*frames[:2], bytes(bad), *frames[3:]])
    fast, slow, got_fast, got_slow = _feed_both([datagram])
    assert fast.counters.bad_data == slow.counters.bad_data == 1
    assert [m.get_type() for m in got_fast] == [
        "ATTITUDE", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT", "ATTITUDE_TARGET", "ATTITUDE",
        "HEARTBEAT", "EXTENDED_SYS_STATE", "COMMAND_ACK",
    ]  # fmt: skip
    _assert_same(got_fast, got_slow)
    _same_counters(fast, slow)
    assert fast.counters.lost_frames == 1  # the bad frame's sequence number is missing


def test_truncated_tail_garbage_and_signed_frames_fall_back_to_pymavlink() -> None:
    rng = np.random.default_rng(11)
    mav = _peer()
    frames = _vehiclesim_tick(mav, 6, rng)
    cases = [
        b"".join(frames) + frames[0][:7],  # truncated in the header
        b"".join(frames[:4]) + frames[4][:-3],  # truncated in the CRC
        b"".join(frames[:2]) + b"\x00\x13\x37" + b"".join(frames[2:]),  # garbage between
    ]
    signed = bytearray(frames[0])
    signed[2] |= 0x01  # claims a signature: 13 more bytes that are not there
    cases.append(b"".join(frames[:3]) + bytes(signed) + bytes(13))
    cases.append(b"".join(frames[:3]) + bytes(signed))
    for d in cases:
        fast, slow, got_fast, got_slow = _feed_both([d, b"".join(frames)])
        _assert_same(got_fast, got_slow)
        _same_counters(fast, slow)
    fast, _slow, _a, _b = _feed_both([cases[0]])
    assert fast.counters.truncated == 1


def test_mavlink1_frames_are_walked_and_decoded() -> None:
    mav = _peer(sysid=4)

    def v1(msg: object) -> bytes:
        buf = msg.pack(mav, force_mavlink1=True)  # type: ignore[attr-defined]
        mav.seq = (mav.seq + 1) % 256
        return buf

    frames = [
        v1(mavlink.MAVLink_attitude_message(5, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)),
        _pack(mav, mavlink.MAVLink_local_position_ned_message(5, 1.0, 2.0, -3.0, 0.5, 0, 0)),
        v1(mavlink.MAVLink_heartbeat_message(2, 12, 0x59, 6 << 16, 3, 3)),
        v1(mavlink.MAVLink_local_position_ned_message(6, 1.5, 2.5, -3.5, 0, 0, 0)),
    ]
    assert frames[0][0] == 0xFE and len(frames[0]) == 8 + 28  # v1: no zero truncation
    assert frames[1][0] == 0xFD
    fast, slow, got_fast, got_slow = _feed_both([b"".join(frames)])
    assert [m.get_type() for m in got_fast] == [
        "ATTITUDE", "LOCAL_POSITION_NED", "HEARTBEAT", "LOCAL_POSITION_NED",
    ]  # fmt: skip
    _assert_same(got_fast, got_slow)
    _same_counters(fast, slow)
    assert fast.counters.fast_frames_in == 4  # the HEARTBEAT too


def test_unwanted_messages_are_counted_not_decoded() -> None:
    rng = np.random.default_rng(12)
    mav = _peer()
    datagrams = [b"".join(_vehiclesim_tick(mav, k, rng)) for k in range(6)]
    codec = Codec()
    codec.wanted = {30, 32, 0}  # ATTITUDE, LOCAL_POSITION_NED, HEARTBEAT
    got = [m for d in datagrams for m in codec.feed_datagram(d)]
    assert sorted({m.get_type() for m in got}) == ["ATTITUDE", "HEARTBEAT", "LOCAL_POSITION_NED"]
    c = codec.counters
    assert c.skipped == {31: 6, 33: 6, 83: 6, 245: 2, 77: 2, 1: 2}
    assert c.skipped_frames == 24
    assert c.frames_in == len(got) + 24 == 6 * 6 + 2 * 3 + 2
    assert c.bad_data == 0 and c.lost_frames == 0
