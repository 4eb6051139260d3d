"""Issue 16: a UDP link belongs to its vehicle (real sockets on 127.0.0.1, pymavlink as the far
side): the link locks to the vehicle's address, a spoofer from another port is counted and dropped
and never gets a setpoint, the lock moves only after the peer's silence, and frames of other
(system, component) ids from the peer are dropped and counted."""

from __future__ import annotations

import asyncio
import math
import random
import socket

import pytest
from pymavlink.dialects.v20 import common as mavlink

from coordinator.link.linkconfig import LinkConfig
from coordinator.link.vehicle import VehicleLink

pytestmark = pytest.mark.timeout(30)


class FarEnd:
    """A UDP socket speaking MAVLink as system ``sysid``, component ``compid``."""

    def __init__(self, sysid: int = 1, compid: int = 1) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.addr = self.sock.getsockname()

    def heartbeat(self) -> bytes:
        return self.mav.heartbeat_encode(2, 12, 0x81, 0, 4, 3).pack(self.mav)

    def attitude(self, roll: float, pitch: float) -> bytes:
        return self.mav.attitude_encode(1000, roll, pitch, 0.0, 0.0, 0.0, 0.0).pack(self.mav)

    def send(self, data: bytes, port: int) -> None:
        self.sock.sendto(data, ("127.0.0.1", port))

    def drain(self) -> list[bytes]:
        out = []
        while True:
            try:
                out.append(self.sock.recv(4096))
            except BlockingIOError:
                return out

    def close(self) -> None:
        self.sock.close()


async def _until(pred: object, timeout_s: float = 5.0) -> None:
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while not pred():  # type: ignore[operator]
        if loop.time() > end:
            raise AssertionError("condition not reached")
        await asyncio.sleep(0.005)


async def _locked_link(vehicle: FarEnd, **cfg: object) -> tuple[VehicleLink, int]:
    link = VehicleLink("udpin:127.0.0.1:0", LinkConfig(target_system=1, **cfg))  # type: ignore[arg-type]
    await link.open()
    port = link.transport.local_address[1]  # type: ignore[index]
    vehicle.send(vehicle.heartbeat() + vehicle.attitude(0.01, -0.02), port)
    await link.wait_heartbeat(10.0)  # a bound on a broken run, not a latency
    return link, port


async def test_spoofer_at_100x_the_issue_rate_gets_nothing_and_changes_nothing() -> None:
    """The spoof of issue 16 (HEARTBEAT sysid 1, ATTITUDE roll = pitch = 0.5 rad, random bytes;
    66 datagrams in 0.4 s) at 100 times its rate from a foreign port, while the link streams
    setpoints to its vehicle at 50 Hz and the vehicle streams ATTITUDE at 100 Hz."""
    vehicle, spoofer = FarEnd(), FarEnd()
    link, port = await _locked_link(vehicle)
    rng = random.Random(16)
    rolls: list[float] = []
    link.on_telemetry = lambda: rolls.append(link.state.euler_rad[0])
    try:
        sent = setpoints = 0
        spoof = [spoofer.heartbeat(), spoofer.attitude(0.5, 0.5)]
        # 100 ticks (0.4 s on an idle machine): a count of datagrams, not a window of wall
        # clock, so a loaded machine sends as many, only more slowly
        for tick in range(100):
            for _ in range(66):  # 66 datagrams every 4 ms = 16 500/s (100 x 165/s)
                k = sent % 3
                data = spoof[k] if k < 2 else rng.randbytes(rng.randint(1, 300))
                spoofer.send(data, port)
                sent += 1
            if tick % 2 == 0:
                vehicle.send(vehicle.attitude(0.01, -0.02), port)
            if tick % 5 == 0:
                link.send_attitude_target((1.0, 0.0, 0.0, 0.0), 0.5)
                setpoints += 1
            await asyncio.sleep(0.004)
        await _until(lambda: link.transport.counters.foreign >= sent, 5.0)
        await asyncio.sleep(0.05)
        assert sent == 6600 and setpoints == 20
        assert link.transport.counters.foreign == sent  # every spoofed datagram counted
        assert spoofer.drain() == []  # not one setpoint (nor heartbeat) to the foreign port
        got = vehicle.drain()
        ids = [d[7] | d[8] << 8 | d[9] << 16 for d in got]
        assert ids.count(82) == setpoints >= 5  # every setpoint went to the vehicle
        assert set(ids) <= {0, 82}
        assert rolls and max(abs(r) for r in rolls) == pytest.approx(0.01, abs=1e-6)
        assert link.state.euler_rad[0] == pytest.approx(0.01, abs=1e-6)
        assert link.transport.counters.peer_changes == 1
        assert link.transport.peer == vehicle.addr
        assert link.health().foreign == sent
    finally:
        await link.close()
        vehicle.close()
        spoofer.close()


async def test_peer_moves_only_after_silence_and_a_valid_heartbeat() -> None:
    a, b = FarEnd(), FarEnd()
    link, port = await _locked_link(a, peer_silence_s=0.3)
    moves: list[tuple[object, object]] = []
    link.transport.peer_callbacks.append(lambda old, new: moves.append((old, new)))
    try:
        b.send(b.heartbeat(), port)  # a is alive: b is foreign even with a valid heartbeat
        await _until(lambda: link.transport.counters.foreign == 1)
        assert link.transport.peer == a.addr
        await asyncio.sleep(0.4)  # a silent for longer than peer_silence_s
        b.send(b.attitude(0.3, 0.3), port)  # no heartbeat: proves nothing
        await _until(lambda: link.transport.counters.foreign == 2)
        assert link.transport.peer == a.addr and math.isclose(
            link.state.euler_rad[0], 0.01, rel_tol=1e-6
        )
        b.send(b.heartbeat() + b.attitude(0.2, 0.0), port)
        await _until(lambda: link.transport.peer == b.addr)
        await _until(lambda: abs(link.state.euler_rad[0] - 0.2) < 1e-6)
        assert moves == [(a.addr, b.addr)]
        assert link.transport.counters.peer_changes == 2
        link.send_heartbeat()
        await asyncio.sleep(0.05)
        assert len(b.drain()) == 1 and a.drain() == []
    finally:
        await link.close()
        a.close()
        b.close()


async def test_a_gcs_heartbeat_or_another_system_does_not_lock_the_link() -> None:
    gcs, other, vehicle = FarEnd(255, 190), FarEnd(7, 1), FarEnd()
    link = VehicleLink("udpin:127.0.0.1:0", LinkConfig(target_system=1))
    await link.open()
    port = link.transport.local_address[1]  # type: ignore[index]
    try:
        gcs.send(gcs.mav.heartbeat_encode(6, 8, 0, 0, 4, 3).pack(gcs.mav), port)
        other.send(other.heartbeat(), port)
        vehicle.send(vehicle.attitude(0.1, 0.1), port)  # the vehicle, before its heartbeat
        await _until(lambda: link.transport.counters.unproven == 3)
        assert link.transport.peer is None and not link.state.has_attitude
        # the other system's HEARTBEAT is remembered by its identity alone, the GCS's not at all
        assert link.codec.other_heartbeats == {(7, 1): 12}
        assert link.heartbeat is None and link.codec.counters.frames_in == 0
        vehicle.send(vehicle.heartbeat(), port)
        await link.wait_heartbeat(10.0)  # a bound on a broken run, not a latency
        assert link.transport.peer == vehicle.addr
    finally:
        await link.close()
        for f in (gcs, other, vehicle):
            f.close()


async def test_frames_of_other_ids_from_the_peer_are_dropped_and_counted() -> None:
    vehicle = FarEnd()
    link, port = await _locked_link(vehicle)
    try:
        wrong_sys = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)
        wrong_comp = mavlink.MAVLink(None, srcSystem=1, srcComponent=99)
        bad = [m.attitude_encode(5, 0.7, 0.7, 0, 0, 0, 0).pack(m) for m in (wrong_sys, wrong_comp)]
        frames_before = link.codec.counters.frames_in
        vehicle.send(bad[0] + bad[1] + vehicle.attitude(0.05, 0.0), port)
        vehicle.send(wrong_sys.heartbeat_encode(2, 12, 0x81, 0, 4, 3).pack(wrong_sys), port)
        await _until(lambda: link.codec.counters.foreign_ids == 3)
        await _until(lambda: abs(link.state.euler_rad[0] - 0.05) < 1e-6)
        assert link.codec.other_heartbeats == {(2, 1): 12}
        assert link.codec.counters.frames_in == frames_before + 1
        assert link.target_system == 1 and link.heartbeat.get_srcSystem() == 1
    finally:
        await link.close()
        vehicle.close()


async def test_a_vehicle_of_another_system_id_is_named_by_the_connect_timeout() -> None:
    """The swarm file says system 1, the vehicle on the port is system 7: its HEARTBEATs never
    lock the link (nothing of it parsed, nothing sent to it), and the connect timeout says which
    id it hears (a configuration error, not a wait: VehicleError, not VehicleUnreachable)."""
    from coordinator.errors import VehicleError
    from coordinator.link.profiles import VehicleUnreachable, connect_vehicle
    from tests.ports import free_udp_block

    port = free_udp_block(1)
    other = FarEnd(7, 1)
    stop = asyncio.Event()

    async def beat() -> None:
        while not stop.is_set():
            other.send(other.heartbeat() + other.attitude(0.3, 0.3), port)
            await asyncio.sleep(0.1)

    task = asyncio.create_task(beat())
    try:
        with pytest.raises(VehicleError) as info:
            await connect_vehicle(f"udpin:127.0.0.1:{port}", link_config=LinkConfig(
                target_system=1), name="vehicle 1", timeout_s=1.0)  # fmt: skip
        assert not isinstance(info.value, VehicleUnreachable)
        assert str(info.value).startswith(
            f"vehicle 1: udpin:127.0.0.1:{port} hears system id 7, not 1 ("
        ), info.value
        assert other.drain() == []  # nothing was sent to the unproven address
    finally:
        stop.set()
        await task
        other.close()


async def test_udpout_accepts_its_configured_address_only() -> None:
    vehicle, spoofer = FarEnd(), FarEnd()
    link = VehicleLink(f"udpout:127.0.0.1:{vehicle.addr[1]}", LinkConfig(target_system=1))
    await link.open()
    try:
        link.send_heartbeat()
        await _until(lambda: bool(vehicle.sock.recv(4096)))
        ours = link.transport.local_address[1]  # type: ignore[index]
        spoofer.send(spoofer.heartbeat() + spoofer.attitude(0.5, 0.5), ours)
        vehicle.send(vehicle.heartbeat() + vehicle.attitude(0.01, 0.0), ours)
        await link.wait_heartbeat(10.0)  # a bound on a broken run, not a latency
        await _until(lambda: link.transport.counters.foreign == 1)
        assert link.state.euler_rad[0] == pytest.approx(0.01)
    finally:
        await link.close()
        vehicle.close()
        spoofer.close()
