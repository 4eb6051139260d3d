"""The bus codec: exact byte layouts, round trips, and typed rejection of malformed payloads."""

from __future__ import annotations

import contextlib
import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coordinator.bus.codec import (
    HEADER,
    MAGIC,
    SETPOINT_BODY,
    STATE_BODY,
    STATUS_BODY,
    VERSION,
    BusDecodeError,
    BusEncodeError,
    CommandMsg,
    EventMsg,
    MetricsMsg,
    MsgKind,
    SetpointMsg,
    SnapshotMsg,
    StateFlags,
    StatusMsg,
    VehicleStateMsg,
    decode,
    decode_as,
    encode,
)
from coordinator.errors import FormupError

STATE = VehicleStateMsg(
    vehicle_id=2,
    seq=0x01020304,
    stamp_s=1.0,
    pos_ned_m=(1.0, -2.5, -10.0),
    vel_ned_mps=(0.5, 0.25, -0.125),
    euler_rad=(0.0625, -0.03125, 3.0),
    xi=(4.0, -4.0),
    xi_dot=(0.75, -0.75),
    flags=StateFlags.ARMED | StateFlags.OFFBOARD | StateFlags.POS_VALID,
)
SETPOINT = SetpointMsg(
    "udp14540-1", 7, 12.5, (1.0, 0.0, 0.0, 0.0), 1.0, (0.5, -0.5), (0.25, 0.125), (2.0, 0.0)
)
STATUS = StatusMsg("3", 9, 100.25, "OFFBOARD", True, "px4", 0.5, 50.0, 12, 0.75, 15.5)
METRICS = MetricsMsg(
    seq=4,
    stamp_s=3.5,
    vehicle_err_m={"1": 0.1, "2": 0.2},
    edge_err_m={("1", "2"): 0.3, ("2", "3"): 0.4},
    centroid_err_m=0.05,
    lambda2=3.0,
    neighbour_age_s={"1": {"2": 0.02, "3": 0.021}},
    loop_latency_s={"1": 0.0012},
    loop_jitter_s={"1": 0.0003},
)
COMMAND = CommandMsg("takeoff", "c-1", {"alt_m": 2.5, "vehicles": [1, 2]}, "dashboard", 5.0)
EVENT = EventMsg("accepted", "c-1", "taking off", {"n": 3}, 5.25)


def test_struct_sizes_are_the_documented_wire_sizes() -> None:
    assert HEADER.size == 3
    assert STATE_BODY.size == 4 + 8 + 13 * 4 + 2 == 66
    assert SETPOINT_BODY.size == 4 + 8 + 11 * 4 == 56
    assert STATUS_BODY.size == 4 + 8 + 1 + 4 + 4 + 4 + 4 + 4 == 33


def test_state_exact_byte_layout() -> None:
    b = encode(STATE)
    assert len(b) == 3 + 1 + 1 + 66 == 71
    assert b[:3] == bytes([0xF5, 0x01, 0x01]) == bytes([MAGIC, VERSION, MsgKind.STATE])
    assert b[3:5] == b"\x01" + b"2"
    assert b[5:9] == bytes([0x04, 0x03, 0x02, 0x01])  # seq u32 little-endian
    assert b[9:17] == bytes([0, 0, 0, 0, 0, 0, 0xF0, 0x3F])  # stamp 1.0 as f64 LE
    assert b[17:21] == bytes([0, 0, 0x80, 0x3F])  # pos north 1.0 as f32 LE
    assert b[21:25] == struct.pack("<f", -2.5)
    # pos down .. xi_dot, then the u16 flags, in the documented order
    tail = struct.pack(
        "<f3f3f2f2fH",
        -10.0,
        0.5,
        0.25,
        -0.125,
        0.0625,
        -0.03125,
        3.0,
        4.0,
        -4.0,
        0.75,
        -0.75,
        0b111,
    )
    assert b[25:] == tail
    assert b[-2:] == bytes([0b111, 0])


def test_setpoint_and_status_exact_byte_layout() -> None:
    b = encode(SETPOINT)
    vid = b"udp14540-1"
    assert b == (
        bytes([MAGIC, VERSION, 2, len(vid)])
        + vid
        + struct.pack("<Id4ff2f2f2f", 7, 12.5, 1, 0, 0, 0, 1.0, 0.5, -0.5, 0.25, 0.125, 2.0, 0)
    )
    assert len(b) == 3 + 1 + 10 + 56
    s = encode(STATUS)
    assert s == (
        bytes([MAGIC, VERSION, 3, 1])
        + b"3"
        + struct.pack("<IdBffIff", 9, 100.25, 1, 0.5, 50.0, 12, 0.75, 15.5)
        + b"\x08OFFBOARD"
        + b"\x03px4"
    )


def test_json_messages_are_header_plus_compact_json() -> None:
    b = encode(COMMAND)
    assert b[:3] == bytes([MAGIC, VERSION, MsgKind.COMMAND])
    assert b[3:] == (
        b'{"command":"takeoff","id":"c-1","args":{"alt_m":2.5,"vehicles":[1,2]},'
        b'"source":"dashboard","stamp_s":5.0}'
    )
    assert encode(EVENT)[2] == MsgKind.EVENT
    assert encode(METRICS)[2] == MsgKind.METRICS


@pytest.mark.parametrize("msg", [STATE, SETPOINT, STATUS, METRICS, COMMAND, EVENT])
def test_every_message_round_trips_exactly(msg: object) -> None:
    back = decode(encode(msg))  # type: ignore[arg-type]
    assert back == msg
    assert type(back) is type(msg)
    assert decode_as(encode(msg), type(msg)) == msg  # type: ignore[arg-type]


def test_snapshot_nests_complete_state_and_status_frames() -> None:
    other = VehicleStateMsg("udp14540-1", 1, 2.0, (0, 0, 0), (0, 0, 0), (0, 0, 0))
    snap = SnapshotMsg(9.5, (STATE, other), (STATUS,))
    b = encode(snap)
    s1, s2, st1 = encode(STATE), encode(other), encode(STATUS)
    assert b == (
        bytes([MAGIC, VERSION, 7])
        + struct.pack("<d", 9.5)
        + struct.pack("<H", 2)
        + struct.pack("<H", len(s1))
        + s1
        + struct.pack("<H", len(s2))
        + s2
        + struct.pack("<H", 1)
        + struct.pack("<H", len(st1))
        + st1
    )
    assert decode(b) == snap
    assert decode(encode(SnapshotMsg(1.0))) == SnapshotMsg(1.0)


def test_status_unknown_battery_is_nan_and_round_trips() -> None:
    s = StatusMsg(1, 0, 0.0, "HOLD", False, "ardupilot", 0.125, 10.0)
    back = decode(encode(s))
    assert isinstance(back, StatusMsg) and math.isnan(back.battery_frac)
    assert back == s


f32 = st.floats(-1e6, 1e6, allow_nan=False, width=32)


@settings(max_examples=200, deadline=None)
@given(
    vid=st.one_of(st.integers(1, 254), st.from_regex(r"[a-z][a-z0-9\-]{0,20}", fullmatch=True)),
    seq=st.integers(0, 2**32 - 1),
    stamp=st.floats(-1e12, 1e12, allow_nan=False),
    vals=st.lists(f32, min_size=13, max_size=13),
    flags=st.integers(0, 0xFFFF),
)
def test_state_round_trip_property(
    vid: int | str, seq: int, stamp: float, vals: list[float], flags: int
) -> None:
    m = VehicleStateMsg(
        vid, seq, stamp, vals[0:3], vals[3:6], vals[6:9], vals[9:11], vals[11:13], flags
    )
    assert decode(encode(m)) == m


def test_non_f32_values_round_to_float32() -> None:
    m = VehicleStateMsg(1, 0, 0.1, (0.1, 0.2, 0.3), (0, 0, 0), (0, 0, 0))
    back = decode_as(encode(m), VehicleStateMsg)
    assert back.stamp_s == 0.1  # f64 stamp is exact
    for got, want in zip(back.pos_ned_m, m.pos_ned_m, strict=True):
        assert got == struct.unpack("<f", struct.pack("<f", want))[0]
        assert abs(got - want) <= 1e-7 * abs(want)


# ------------------------------------------------------------------ rejection

VALID = encode(STATE)


@pytest.mark.parametrize(
    ("payload", "needle"),
    [
        (b"", "shorter than the header"),
        (b"\xf5\x01", "shorter than the header"),
        (b"\x00" + VALID[1:], "bad magic"),
        (VALID[:1] + b"\x02" + VALID[2:], "unknown version 2"),
        (VALID[:2] + b"\x63" + VALID[3:], "unknown kind 99"),
        (VALID + b"\x00", "expected 66"),
        (VALID[:-1], "expected 66"),
        (VALID[:3] + b"\x00" + VALID[4:], "bad vehicle id length 0"),
        (VALID[:3] + b"\x01\xff" + VALID[5:], "bad vehicle id"),
        (VALID[:3] + b"\x01*" + VALID[5:], "bad vehicle id"),
        (VALID[:17] + struct.pack("<f", math.nan) + VALID[21:], "non-finite"),
        (VALID[:17] + struct.pack("<f", math.inf) + VALID[21:], "non-finite"),
        (VALID[:9] + struct.pack("<d", math.nan) + VALID[17:], "non-finite"),
        (bytes([MAGIC, VERSION, 5]) + b"{not json", "bad JSON"),
        (bytes([MAGIC, VERSION, 5]) + b"[1,2]", "not an object"),
        (bytes([MAGIC, VERSION, 5]) + b"\xff\xfe", "bad JSON"),
        (encode(COMMAND)[:-1] + b',"extra":1}', "unknown ['extra']"),
        (bytes([MAGIC, VERSION, 5]) + b'{"command":"x"}', "missing"),
        (
            bytes([MAGIC, VERSION, 5])
            + b'{"command":1,"id":"a","args":{},"source":"","stamp_s":0}',
            "field 'command' has type int",
        ),
        (
            bytes([MAGIC, VERSION, 6]) + b'{"state":"exploded","id":"","detail":"","data":{},'
            b'"stamp_s":0}',
            "unknown event state",
        ),
        (encode(STATUS)[:-1], "truncated autopilot"),
        (encode(STATUS) + b"x", "trailing"),
        (encode(SnapshotMsg(1.0, (STATE,)))[:-3], "truncated"),
        (encode(SnapshotMsg(1.0, (STATE,))) + b"\x00", "trailing"),
    ],
)
def test_malformed_payloads_raise_the_typed_error(payload: bytes, needle: str) -> None:
    with pytest.raises(BusDecodeError) as info:
        decode(payload)
    assert needle in info.value.reason
    assert isinstance(info.value, FormupError)


def test_every_truncation_of_every_binary_message_is_rejected() -> None:
    count = 0
    for msg in (STATE, SETPOINT, STATUS, SnapshotMsg(1.0, (STATE,), (STATUS,))):
        b = encode(msg)
        for n in range(len(b)):
            with pytest.raises(BusDecodeError):
                decode(b[:n])
            count += 1
    status_len = 3 + 1 + 1 + 33 + (1 + 8) + (1 + 3)
    assert status_len == len(encode(STATUS)) == 51
    assert count == 71 + 70 + status_len + (3 + 8 + 2 + 2 + 71 + 2 + 2 + status_len)


def test_decode_as_rejects_the_wrong_kind() -> None:
    with pytest.raises(BusDecodeError, match="expected kind SETPOINT, got STATE"):
        decode_as(VALID, SetpointMsg)


@settings(max_examples=500, deadline=None)
@given(st.binary(max_size=120))
def test_random_bytes_never_raise_anything_but_the_typed_error(data: bytes) -> None:
    with contextlib.suppress(BusDecodeError):
        decode(data)


@settings(max_examples=300, deadline=None)
@given(pos=st.integers(0, 70), value=st.integers(0, 255))
def test_one_corrupted_byte_decodes_or_raises_the_typed_error(pos: int, value: int) -> None:
    b = bytearray(VALID)
    b[pos] = value
    with contextlib.suppress(BusDecodeError):
        decode(bytes(b))


@pytest.mark.parametrize(
    "bad",
    [
        VehicleStateMsg(1, -1, 0.0, (0, 0, 0), (0, 0, 0), (0, 0, 0)),
        VehicleStateMsg(1, 2**32, 0.0, (0, 0, 0), (0, 0, 0), (0, 0, 0)),
        VehicleStateMsg(1, 0, 0.0, (math.nan, 0, 0), (0, 0, 0), (0, 0, 0)),
        VehicleStateMsg(1, 0, 0.0, (1e39, 0, 0), (0, 0, 0), (0, 0, 0)),
        VehicleStateMsg(1, 0, 0.0, (0, 0, 0), (0, 0, 0), (0, 0, 0), flags=0x10000),
        StatusMsg(1, 0, 0.0, "M" * 256, False, "px4", 0.0, 0.0),
        CommandMsg("x", "1", {"obj": object()}),
    ],
)
def test_out_of_range_messages_are_refused_at_encode(bad: object) -> None:
    with pytest.raises(BusEncodeError):
        encode(bad)  # type: ignore[arg-type]


def test_vectors_of_the_wrong_length_are_refused_at_construction() -> None:
    with pytest.raises(ValueError, match="pos_ned_m needs 3"):
        VehicleStateMsg(1, 0, 0.0, (0, 0), (0, 0, 0), (0, 0, 0))
