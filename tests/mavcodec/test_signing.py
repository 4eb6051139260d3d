"""mavcodec.signing on a manual clock: what it signs verifies in pymavlink, byte layout and
timestamps per the spec, and the acceptance rules of the C library (signature first, replay,
one-minute window for a new stream, at most 16 streams)."""

from __future__ import annotations

import hashlib

import pytest
from pymavlink.dialects.v20 import common as mavlink

from mavcodec import signing as sg
from mavcodec.frame import STX2

KEY = bytes(range(32))
T0 = sg.EPOCH_2015_UNIX_S + 1000.0  # 1000 s after the epoch: timestamp 100_000_000


class Clock:
    def __init__(self, t: float = T0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def _frames(sysid: int = 1, n: int = 3) -> list[bytes]:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    out = []
    for k in range(n):
        out.append(mavlink.MAVLink_attitude_message(k, 0.1 * k, 0.0, 0.0, 0, 0, 0).pack(mav))
        mav.seq = (mav.seq + 1) % 256
    return out


def _split(block: bytes) -> list[bytes]:
    out, i = [], 0
    while i < len(block) and block[i] == STX2:
        end = i + block[i + 1] + 12 + (13 if block[i + 2] & 1 else 0)
        out.append(block[i:end])
        i = end
    return out


def test_signed_frames_verify_in_pymavlink_with_the_key_and_not_with_another() -> None:
    s = sg.Signing(KEY, link_id=2, wall_clock=Clock())
    signed = _split(s.sign_frames(b"".join(_frames())))
    assert len(signed) == 3 and all(f[2] == 1 and len(f) == f[1] + 25 for f in signed)
    for key, ok in ((KEY, True), (bytes(32), False)):
        rx = mavlink.MAVLink(None)
        rx.robust_parsing = True
        rx.signing.secret_key = key
        got = [m for f in signed for m in rx.parse_buffer(f) or []]
        assert [m.get_type() for m in got] == (["ATTITUDE"] * 3 if ok else ["BAD_DATA"] * 3)
        if ok:
            assert [round(m.roll, 6) for m in got] == [0.0, 0.1, 0.2]
            assert all(m.get_signed() and m.get_link_id() == 2 for m in got)


def test_sign_frames_keeps_signed_frames_and_passes_a_foreign_tail_through() -> None:
    s = sg.Signing(KEY, wall_clock=Clock())
    a, b = _frames(n=2)
    once = s.sign_frames(a)
    out = s.sign_frames(once + b + b"\x01\x02tail")
    assert out.startswith(once) and out.endswith(b"\x01\x02tail")
    assert [f[2] for f in _split(out)] == [1, 1]
    v1 = mavlink.MAVLink(None)  # MAVLink 1 cannot be signed: unchanged
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    hb1 = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(v1, force_mavlink1=True)
    assert hb1[0] == 0xFE and s.sign_frame(hb1) == hb1


def test_timestamps_follow_the_clock_and_strictly_increase_when_it_stands_still() -> None:
    clock = Clock()
    s = sg.Signing(KEY, link_id=7, wall_clock=clock)
    frame = _frames(n=1)[0]
    stamps = []
    for _ in range(3):
        tail = s.signature(frame)
        assert tail[0] == 7
        assert tail[7:] == hashlib.sha256(KEY + frame + tail[:7]).digest()[:6]
        stamps.append(int.from_bytes(tail[1:7], "little"))
    assert stamps == [100_000_001, 100_000_002, 100_000_003]  # the clock's, then +1 each
    clock.t += 1.0
    assert int.from_bytes(s.signature(frame)[1:7], "little") == 100_100_000
    later = sg.Signing(KEY, wall_clock=Clock(), initial_timestamp=200_000_000)
    assert later.timestamp == 200_000_000  # SETUP_SIGNING's timestamp bounds ours from below


def _signed_by(sysid: int, stamp_s: float, key: bytes = KEY) -> bytes:
    return sg.Signing(key, wall_clock=Clock(stamp_s)).sign_frames(_frames(sysid, 1)[0])


def test_acceptance_rules_signature_first_replay_window_and_stream_limit() -> None:
    rx = sg.Signing(KEY, wall_clock=Clock())
    good = _signed_by(1, T0)
    forged = bytearray(_signed_by(1, T0 + 100.0))
    forged[-1] ^= 1  # a future timestamp with a wrong signature
    assert rx.check(bytes(forged)) == sg.BAD_SIGNATURE
    assert rx.streams == {} and rx.timestamp == 100_000_000  # nothing moved
    assert rx.check(good, commit=False) == sg.OK and rx.streams == {}  # a probe records nothing
    assert rx.check(good) == sg.OK
    assert rx.check(good) == sg.REPLAY  # the same timestamp again
    assert rx.check(_signed_by(2, T0 - 61.0)) == sg.OLD_TIMESTAMP  # a new stream, > 1 min old
    assert rx.check(_signed_by(2, T0 - 59.0)) == sg.OK
    assert rx.check(_signed_by(1, T0, key=bytes(32))) == sg.BAD_SIGNATURE
    for sysid in range(3, 3 + sg.MAX_STREAMS - 2):
        assert rx.check(_signed_by(sysid, T0)) == sg.OK
    assert len(rx.streams) == sg.MAX_STREAMS
    assert rx.check(_signed_by(99, T0)) == sg.NO_STREAMS
    c = rx.counters
    assert (c.accepted, c.bad_signature, c.replay, c.old_timestamp, c.no_streams) == (
        sg.MAX_STREAMS,
        2,
        1,
        1,
        1,
    )


def test_keys_and_link_ids_are_checked() -> None:
    with pytest.raises(ValueError, match="32 bytes"):
        sg.Signing(b"short")
    with pytest.raises(ValueError, match=r"0\.\.255"):
        sg.Signing(KEY, link_id=256)
    assert sg.parse_key(KEY.hex()) == KEY
    assert sg.key_from_passphrase("abc") == hashlib.sha256(b"abc").digest()
