"""MAVLink 2 signing on a link (issue 16), against pymavlink's own signing as the far end: with a
key, unsigned, wrongly signed, replayed and stale frames from the peer are rejected and counted,
signed ones accepted; everything the link sends is signed and verifies in pymavlink."""

from __future__ import annotations

import asyncio
import socket
import time
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from coordinator.link.linkconfig import LinkConfig
from coordinator.link.linkerrors import CommandTimeout
from coordinator.link.vehicle import VehicleLink
from mavcodec import signing as sg
from mavcodec.parser import Codec

pytestmark = pytest.mark.timeout(30)

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))


def _signer(sysid: int = 1, key: bytes | None = KEY, link_id: int = 0, age_s: float = 0.0) -> Any:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = sg.timestamp_of(time.time() - age_s)
    return mav


def _hb(mav: Any) -> bytes:
    return mav.heartbeat_encode(2, 12, 0x81, 0, 4, 3).pack(mav)


def _att(mav: Any, roll: float) -> bytes:
    return mav.attitude_encode(1000, roll, 0.0, 0.0, 0.0, 0.0, 0.0).pack(mav)


async def _until(pred: Any, timeout_s: float = 3.0) -> None:
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while not pred():
        if loop.time() > end:
            raise AssertionError("condition not reached")
        await asyncio.sleep(0.005)


class Vehicle:
    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = 0

    def send(self, data: bytes) -> None:
        self.sock.sendto(data, ("127.0.0.1", self.port))

    def drain(self) -> list[bytes]:
        out = []
        while True:
            try:
                out.append(self.sock.recv(4096))
            except BlockingIOError:
                return out


async def _open(v: Vehicle) -> VehicleLink:
    link = VehicleLink("udpin:127.0.0.1:0", LinkConfig(target_system=1, signing_key=KEY))
    await link.open()
    v.port = link.transport.local_address[1]  # type: ignore[index]
    return link


async def test_unsigned_heartbeat_does_not_lock_a_signed_link_and_a_signed_one_does() -> None:
    v = Vehicle()
    link = await _open(v)
    try:
        v.send(_hb(_signer(key=None)))
        v.send(_hb(_signer(key=OTHER_KEY)))
        await _until(lambda: link.transport.counters.unproven == 2)
        assert link.transport.peer is None and link.heartbeat is None
        v.send(_hb(_signer()) + _att(_signer(), 0.1))
        await link.wait_heartbeat(2.0)
        assert link.transport.peer == v.sock.getsockname()
        assert link.codec.signing is not None and link.codec.signing.counters.accepted == 2
    finally:
        await link.close()
        v.sock.close()


async def test_from_the_peer_unsigned_or_badly_signed_rejected_signed_accepted() -> None:
    v = Vehicle()
    link = await _open(v)
    mav = _signer()
    try:
        v.send(_hb(mav) + _att(mav, 0.01))
        await link.wait_heartbeat(2.0)
        await _until(lambda: link.state.has_attitude)
        c = link.codec.signing.counters  # type: ignore[union-attr]
        # unsigned HEARTBEAT + ATTITUDE from the peer's own address and ids
        plain = _signer(key=None)
        v.send(_hb(plain) + _att(plain, 0.5))
        await _until(lambda: c.unsigned == 2)
        # a wrong key
        other = _signer(key=OTHER_KEY)
        v.send(_att(other, 0.5))
        await _until(lambda: c.bad_signature == 1)
        # a stale new stream (link id 7, timestamp two minutes old)
        v.send(_att(_signer(link_id=7, age_s=120.0), 0.5))
        await _until(lambda: c.old_timestamp == 1)
        # a replay of a frame already accepted
        good = _att(mav, 0.02)
        v.send(good)
        await _until(lambda: abs(link.state.euler_rad[0] - 0.02) < 1e-6)
        v.send(good)
        await _until(lambda: c.replay == 1)
        assert abs(link.state.euler_rad[0] - 0.02) < 1e-6  # none of the 0.5 rad frames landed
        # a signed one is accepted
        v.send(_att(mav, 0.03))
        await _until(lambda: abs(link.state.euler_rad[0] - 0.03) < 1e-6)
        assert c.accepted == 4 and c.rejected == 5
    finally:
        await link.close()
        v.sock.close()


async def test_a_forged_frame_with_a_future_timestamp_does_not_block_the_real_stream() -> None:
    """pymavlink's check_signature would store the forged timestamp before comparing the
    signature; the C library (and this link) checks the signature first."""
    v = Vehicle()
    link = await _open(v)
    mav = _signer()
    try:
        v.send(_hb(mav))
        await link.wait_heartbeat(2.0)
        forged = _signer(key=OTHER_KEY)
        forged.signing.timestamp = mav.signing.timestamp + 10**9
        v.send(_att(forged, 0.5))
        await _until(lambda: link.codec.signing.counters.bad_signature == 1)  # type: ignore[union-attr]
        v.send(_att(mav, 0.04))
        await _until(lambda: abs(link.state.euler_rad[0] - 0.04) < 1e-6)
    finally:
        await link.close()
        v.sock.close()


async def test_an_unsigned_command_ack_is_rejected_a_signed_one_accepted() -> None:
    v = Vehicle()
    link = await _open(v)
    mav, plain = _signer(), _signer(key=None)
    try:
        v.send(_hb(mav))
        await link.wait_heartbeat(2.0)

        async def answer(signer: Any) -> None:
            await _until(lambda: bool(v.drain()) or True)
            for _ in range(40):
                v.send(signer.command_ack_encode(400, 0, 0, 0, 255, 190).pack(signer))
                await asyncio.sleep(0.01)

        task = asyncio.ensure_future(answer(plain))
        with pytest.raises(CommandTimeout):
            await link.command_long(400, (1.0,), timeout_s=0.1, attempts=2)
        await task
        assert link.codec.signing.counters.unsigned >= 10  # type: ignore[union-attr]
        task = asyncio.ensure_future(answer(mav))
        ack = await link.command_long(400, (1.0,), timeout_s=0.3, attempts=2)
        assert ack.result == 0
        await task
    finally:
        await link.close()
        v.sock.close()


async def test_everything_the_link_sends_is_signed_and_verifies_in_pymavlink() -> None:
    v = Vehicle()
    link = await _open(v)
    mav = _signer()
    rx = mavlink.MAVLink(None)
    rx.signing.secret_key = KEY
    rx.signing.timestamp = sg.timestamp_of(time.time())
    try:
        v.send(_hb(mav))
        await link.wait_heartbeat(2.0)
        v.drain()
        link.send_heartbeat()
        link.send_attitude_target((1.0, 0.0, 0.0, 0.0), 0.5)
        link.send_position_target_local_ned((1.0, 2.0, -3.0))
        await asyncio.sleep(0.05)
        got = v.drain()
        assert len(got) == 3
        msgs = [rx.parse_char(d) for d in got]
        assert [m.get_type() for m in msgs] == [
            "HEARTBEAT", "SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED"
        ]  # fmt: skip
        assert all(m._signed for m in msgs) and rx.signing.goodsig_count == 3
        assert all(d[2] == 1 and len(d) == d[1] + 25 for d in got)
        ts = [int.from_bytes(d[-12:-6], "little") for d in got]
        assert ts[0] < ts[1] < ts[2]  # strictly increasing
        assert ts[0] >= sg.timestamp_of(time.time()) - 200_000  # about now (2 s)
    finally:
        await link.close()
        v.sock.close()


def test_the_walk_and_pymavlink_fallback_both_verify() -> None:
    """A bad frame before the signed one sends the rest of the datagram to pymavlink's parser:
    the signed frame is still verified there (a good one accepted, an unsigned one rejected)."""
    codec = Codec()
    codec.signing = sg.Signing(KEY)
    mav = _signer()
    garbage = b"\xfd\x09\x00\x00\x00\x01\x01\x00\x00\x00" + bytes(11)  # CRC wrong
    out = codec.feed_datagram(garbage + _att(mav, 0.25) + _att(_signer(key=None), 0.5))
    assert [round(m.roll, 6) for m in out] == [0.25]
    assert codec.counters.bad_data >= 1
    assert codec.signing.counters.accepted == 1 and codec.signing.counters.unsigned == 1


def test_signature_layout_matches_the_spec() -> None:
    """SHA-256(key + frame + link id + timestamp)[:6], timestamp in 10 us units since 2015,
    one past the largest known (the clock at start counts as known)."""
    s = sg.Signing(KEY, link_id=3, wall_clock=lambda: sg.EPOCH_2015_UNIX_S + 1.0)
    frame = bytes.fromhex("fd0901000001010000000000000000000000000000")
    tail = s.signature(frame)
    assert tail[0] == 3 and int.from_bytes(tail[1:7], "little") == 100_001
    import hashlib

    assert tail[7:] == hashlib.sha256(KEY + frame + tail[:7]).digest()[:6]
    assert int.from_bytes(s.signature(frame)[1:7], "little") == 100_002
    with pytest.raises(ValueError):
        sg.Signing(b"short")
    assert sg.parse_key(KEY.hex()) == KEY
    with pytest.raises(ValueError):
        sg.parse_key("zz" * 32)


def test_swarm_file_key_inline_or_from_a_file(tmp_path: Any) -> None:
    from coordinator.errors import ConfigError
    from coordinator.swarmfile import parse_swarm

    def swarm(extra: dict[str, Any]) -> Any:
        v = {"id": 1, "system_id": 1, "connection": "udpin:127.0.0.1:14540", **extra}
        w = {"id": 2, "system_id": 2, "connection": "udpin:127.0.0.1:14541"}
        data = {"name": "s", "altitude_m": 2.0, "vehicle": [v, w], "formation": {"shape": "line"}}
        return parse_swarm(data, "s.toml", tmp_path)

    assert swarm({}).vehicles[0].signing_key is None
    assert swarm({"signing_key": KEY.hex()}).vehicles[0].signing_key == KEY
    (tmp_path / "raw.key").write_bytes(OTHER_KEY)
    (tmp_path / "hex.key").write_text(KEY.hex() + "\n")
    assert swarm({"signing_key_file": "raw.key"}).vehicles[0].signing_key == OTHER_KEY
    assert swarm({"signing_key_file": "hex.key"}).vehicles[0].signing_key == KEY
    assert "signing_key" not in repr(swarm({"signing_key": KEY.hex()}).vehicles[0])
    for extra, field in (
        ({"signing_key": "abc"}, "signing_key"),
        ({"signing_key_file": "missing.key"}, "signing_key_file"),
        ({"signing_key": KEY.hex(), "signing_key_file": "raw.key"}, "signing_key"),
    ):
        with pytest.raises(ConfigError) as e:
            swarm(extra)
        assert e.value.field.endswith(field) and "\n" not in str(e.value)


@pytest.mark.integration
@pytest.mark.xdist_group("flights")
@pytest.mark.timeout(60)
async def test_a_signed_link_flies_a_signing_vehiclesim_an_unsigned_one_cannot_command() -> None:
    """The coordinator's signing against vehiclesim's (two implementations, one wire)."""
    from coordinator.link.flight import AttitudeTarget, FlightConfig
    from coordinator.link.profiles import autopilot_for

    from .test_against_vehiclesim import vehiclesim

    with vehiclesim("px4", 2, "--signing-key", KEY.hex()) as base:
        # without the key a link reads the signed frames (signing off: nothing is verified) but
        # the vehicle drops every unsigned command
        plain = VehicleLink(f"udpout:127.0.0.1:{base}", LinkConfig(target_system=1))
        try:
            await plain.connect(8.0)
            assert plain.heartbeat is not None
            with pytest.raises(CommandTimeout):
                await plain.command_long(512, (148,), timeout_s=0.3, attempts=3)
        finally:
            await plain.close()
        link = VehicleLink(
            f"udpout:127.0.0.1:{base + 1}", LinkConfig(target_system=2, signing_key=KEY)
        )
        try:
            await link.connect(8.0)
            ap = autopilot_for(link, FlightConfig(hover_thrust=0.4))
            await asyncio.wait_for(ap.request_streams(50.0), 5.0)
            await ap.prepare_offboard(AttitudeTarget(thrust_norm=0.0))
            await ap.arm()
            assert link.state.armed and link.state.mode == "OFFBOARD"
            c = link.codec.signing.counters  # type: ignore[union-attr]
            assert c.accepted > 50 and c.rejected == 0
            assert link.codec.counters.frames_in == c.accepted
        finally:
            await link.close()
