"""Bad input: the vehicle never crashes, keeps its last safe setpoint, and counts what it drops."""

from __future__ import annotations

import math
import random
import time

import numpy as np
import pytest

from vehiclesim.endpoint import MAX_DATAGRAMS_PER_POLL

from .test_endpoint_px4 import Client


@pytest.fixture
def flying():
    c = Client(seed=1)
    c.step(1)
    c.attitude(0.5)
    c.step(1)
    assert c.command(176, 1, 6) == 0
    assert c.command(400, 1) == 0
    c.fly(1.0, 0.55)
    yield c
    c.close()


def _keeps_flying(c: Client, before_vz: float) -> None:
    c.fly(0.5, 0.5)
    assert c.fleet.autopilots[0].mode.name == "OFFBOARD"
    assert c.fleet.state[0, 5] == pytest.approx(before_vz, abs=0.02)
    assert np.all(np.isfinite(c.fleet.state))


def test_garbage_truncated_bad_crc_unknown_id(flying):
    c = flying
    rng = np.random.default_rng(3)
    good = c.mav.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5).pack(c.mav)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0x55
    unknown = b"\xfd\x04\x00\x00\x00\xff\xbe\x39\x30\x00" + bytes(6)
    for _ in range(20):
        c.raw(bytes(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8)))
        c.raw(good[: len(good) // 2])
        c.raw(bytes(bad_crc))
        c.raw(unknown)
        c.raw(b"")
    vz = c.fleet.state[0, 5]
    _keeps_flying(c, vz)
    k = c.fleet.counters(0)
    assert k["bad_crc"] >= 20 and k["unknown_id"] >= 20 and k["truncated"] >= 20
    assert k["bad_data"] > 0


def test_nan_inf_quaternion_and_thrust_range(flying):
    c = flying
    vz = c.fleet.state[0, 5]
    c.attitude(math.nan)
    c.attitude(0.5, q=(math.inf, 0, 0, 0))
    c.attitude(0.5, q=(0, 0, 0, 0))
    c.send(c.mav.set_position_target_local_ned_encode(
        0, 1, 1, 1, 0x0DF8, math.nan, 0, -3, 0, 0, 0, 0, 0, 0, 0, 0))  # fmt: skip
    c.send(c.mav.command_long_encode(1, 1, 511, 0, math.nan, 1000, 0, 0, 0, 0, 0))
    c.step(2)
    k = c.fleet.counters(0)
    assert k["nonfinite"] == 4 and k["bad_quaternion"] == 1
    _keeps_flying(c, vz)
    c.attitude(1.7)  # clipped to full thrust, counted
    c.attitude(0.5, q=(2.0, 0, 0, 0))  # PX4 applies it normalised, counted
    c.step(1)
    k = c.fleet.counters(0)
    assert k["thrust_out_of_range"] == 1 and k["quat_not_unit"] == 1


def test_flood_of_datagrams(flying):
    c = flying
    vz = c.fleet.state[0, 5]
    # seeded junk that starts like a MAVLink 2 frame: always a bad frame (CRC or length), never
    # silently skipped (unseeded random bytes sometimes parsed as nothing at all)
    junk = b"\xfd" + random.Random(7).randbytes(63)
    hb = c.mav.heartbeat_encode(6, 8, 0, 0, 0).pack(c.mav)
    for k in range(5000):  # 5000 datagrams within one tick
        c.raw(junk if k % 2 else hb)
    c.step(1)
    # the tick's work is bounded: it parses at most MAX_DATAGRAMS_PER_POLL of them and reads and
    # drops the rest (was: a wall-clock bound of 5 s on the two ticks)
    k = c.fleet.counters(0)
    parsed = sum(k.get(name, 0) for name in ("bad_data", "bad_crc", "truncated", "parse_error"))
    assert 0 < parsed <= MAX_DATAGRAMS_PER_POLL and k["flood_dropped"] > 0
    c.attitude(0.5)
    c.step(1)
    _keeps_flying(c, vz)
    k = c.fleet.counters(0)
    assert k["flood_dropped"] > 0
    bad = sum(k.get(name, 0) for name in ("bad_data", "bad_crc", "truncated", "parse_error"))
    assert bad > 0  # the junk that was read was counted as bad input
    assert bad + k["flood_dropped"] >= 500  # the kernel drops what overflows its buffer


def test_counters_reported_in_statustext():
    c = Client(report_interval_s=1.0)
    try:
        c.send(c.mav.command_long_encode(9, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
        c.recv()
        c.run_for(1.1)
        texts = [m.text for m in c.recv() if m.get_type() == "STATUSTEXT"]
        assert any("other_system=1" in t for t in texts), texts
        sys_status = [m for m in c.recv() if m.get_type() == "SYS_STATUS"]
        del sys_status
    finally:
        c.close()


# ---- MAVLink 2 signing as PX4 (vehiclesim/signing.py) ---------------------------------------

KEY = bytes(range(32))


def _signed_mav(key: bytes = KEY, link_id: int = 0):
    from pymavlink.dialects.v20 import common as mavlink

    m = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    m.signing.secret_key = key
    m.signing.sign_outgoing = True
    m.signing.link_id = link_id
    m.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    return m


def _acks(c: Client, cmd: int) -> list:
    c.step(2)
    return [m for m in c.recv() if m.get_type() == "COMMAND_ACK" and m.command == cmd]


def test_signing_rejects_unsigned_wrong_key_and_replay_accepts_signed():
    c = Client(seed=1)
    try:
        c.step(1)
        c.fleet.endpoints[0].enable_signing(KEY)
        c.rx.signing.secret_key = KEY  # the GCS side verifies what the vehicle sends
        c.rx.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        arm = [1.0] + [0.0] * 6
        # unsigned (HEARTBEAT, a command, a setpoint): dropped and counted, no ACK
        c.send(c.mav.heartbeat_encode(6, 8, 0, 0, 4, 3))
        c.send(c.mav.command_long_encode(1, 1, 400, 0, *arm))
        c.attitude(0.5)
        assert _acks(c, 400) == []
        k = c.fleet.counters(0)
        assert k["unsigned_rejected"] == 3
        # a wrong key: dropped as a bad signature
        wrong = _signed_mav(bytes(range(1, 33)))
        c.raw(wrong.command_long_encode(1, 1, 400, 0, *arm).pack(wrong))
        assert _acks(c, 400) == [] and c.fleet.counters(0)["bad_signature"] == 1
        # signed: accepted, and the ACK comes back signed
        good = _signed_mav()
        frame = good.command_long_encode(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0).pack(good)
        c.raw(frame)
        acks = _acks(c, 176)
        assert len(acks) == 1 and acks[0].result == 0 and acks[0]._signed
        c.raw(frame)  # the same frame again: a replay
        assert _acks(c, 176) == [] and c.fleet.counters(0)["replay"] == 1
        # every telemetry frame the vehicle sends is signed and verifies
        c.run_for(0.5)
        got = c.recv()
        assert len(got) > 20 and all(m._signed for m in got)
        assert c.rx.signing.badsig_count == 0
        # the fast SET_ATTITUDE_TARGET path verifies too: signed applied, unsigned not
        c.raw(good.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.7).pack(good))
        c.step(2)
        assert c.fleet.statuses[0].attitude_target[-1] == pytest.approx(0.7)
        c.attitude(0.2)
        c.step(2)
        assert c.fleet.statuses[0].attitude_target[-1] == pytest.approx(0.7)
        assert c.fleet.counters(0)["unsigned_rejected"] == 4
    finally:
        c.close()


def test_setup_signing_turns_signing_on_and_a_zero_key_off():
    c = Client(seed=1)
    try:
        c.step(1)
        c.send(c.mav.setup_signing_encode(1, 1, KEY, int((time.time() - 1420070400) * 1e5)))
        c.step(1)
        ep = c.fleet.endpoints[0]
        assert ep.signing is not None and ep.signing.key == KEY
        c.send(c.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
        assert _acks(c, 400) == []
        good = _signed_mav()
        c.raw(good.setup_signing_encode(1, 1, bytes(32), 0).pack(good))  # signed: off
        c.step(1)
        assert ep.signing is None
        assert c.command(400, 1) == 0  # unsigned accepted again
    finally:
        c.close()
