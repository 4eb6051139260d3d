"""Transports: serial over a real pty pair, UDP with the small-buffer reader."""

from __future__ import annotations

import asyncio
import os
import socket
import termios

import pytest
from pymavlink.dialects.v20 import common as mavlink

from coordinator.link.connection import ConnectionSpec, parse_connection
from coordinator.link.streams import SerialTransport, configure_tty_raw
from coordinator.link.udp import PortInUse, UdpTransport


@pytest.mark.timeout(10)
async def test_serial_over_pty_carries_mavlink_both_ways() -> None:
    master, slave = os.openpty()
    path = os.ttyname(slave)
    got: list[bytes] = []
    arrived = asyncio.Event()

    def on_data(data: bytes, is_datagram: bool) -> None:
        assert not is_datagram
        got.append(data)
        arrived.set()

    t = SerialTransport(parse_connection(f"{path},115200"), on_data)
    await asyncio.wait_for(t.open(), 2.0)
    try:
        attrs = termios.tcgetattr(t.fd)  # type: ignore[arg-type]
        assert attrs[4] == termios.B115200 and not attrs[3] & termios.ICANON
        peer = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        frame = mavlink.MAVLink_heartbeat_message(2, 3, 0x59, 0, 3, 3).pack(peer)
        os.write(master, frame)
        await asyncio.wait_for(arrived.wait(), 2.0)
        while sum(map(len, got)) < len(frame):
            arrived.clear()
            await asyncio.wait_for(arrived.wait(), 2.0)
        assert b"".join(got) == frame
        out = b"\xfd\x01\x00\x00\x00\xff\xbe\x00\x00\x00\x0d\x0a\x11"  # includes CR LF bytes
        t.send(out)
        echoed = b""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + 10.0  # a bound on a broken run, not a latency
        while len(echoed) < len(out) and loop.time() < deadline:
            echoed += await asyncio.wait_for(loop.run_in_executor(None, os.read, master, 64), 2.0)
        assert echoed == out
    finally:
        t.close()
        os.close(master)
        os.close(slave)


def test_raw_tty_configuration_sets_8n1_without_translation() -> None:
    master, slave = os.openpty()
    try:
        configure_tty_raw(slave, 57600)
        iflag, oflag, cflag, lflag, ispeed, ospeed, _cc = termios.tcgetattr(slave)
        assert ispeed == ospeed == termios.B57600
        assert cflag & termios.CSIZE == termios.CS8
        assert not iflag & (termios.ICRNL | termios.IXON)
        assert not oflag & termios.OPOST
        assert not lflag & (termios.ECHO | termios.ICANON)
    finally:
        os.close(master)
        os.close(slave)


@pytest.mark.timeout(10)
async def test_udpin_replies_to_the_address_that_spoke_and_batches_datagrams() -> None:
    got: list[bytes] = []
    t = UdpTransport(ConnectionSpec("udpin", "127.0.0.1", 0), lambda d, dg: got.append(d))
    await asyncio.wait_for(t.open(), 2.0)
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.settimeout(2.0)
    try:
        assert t.local_address is not None
        t.send(b"before any peer")  # nobody spoke yet: dropped and counted
        assert t.counters.send_dropped == 1
        for i in range(200):
            peer.sendto(bytes([i]) * 20, t.local_address)
        loop = asyncio.get_running_loop()
        deadline = loop.time() + 10.0  # a bound on a broken run, not a latency
        while len(got) < 200 and loop.time() < deadline:
            await asyncio.sleep(0.01)
        assert [d[0] for d in got] == list(range(200))
        t.send(b"reply")
        data, _ = await asyncio.wait_for(loop.run_in_executor(None, peer.recvfrom, 100), 2.0)
        assert data == b"reply"
    finally:
        t.close()
        peer.close()


async def test_udpin_ports_are_never_shared() -> None:
    """A udpin port already bound (by another coordinator, or another link) is refused with a
    clear error instead of silently splitting the vehicle's datagrams between two sockets; and
    300 links asking for port 0 get 300 different ports (with SO_REUSEADDR, Linux handed two
    of them the same port now and then: the vehicle behind one of them was never heard)."""
    first = UdpTransport(ConnectionSpec("udpin", "127.0.0.1", 0), lambda d, dg: None)
    await first.open()
    many: list[UdpTransport] = []
    try:
        assert first.local_address is not None
        port = first.local_address[1]
        second = UdpTransport(ConnectionSpec("udpin", "127.0.0.1", port), lambda d, dg: None)
        with pytest.raises(PortInUse, match=rf"udpin:127.0.0.1:{port}: cannot listen there"):
            await second.open()
        for _ in range(300):
            t = UdpTransport(ConnectionSpec("udpin", "127.0.0.1", 0), lambda d, dg: None)
            await t.open()
            many.append(t)
        ports = {t.local_address[1] for t in many if t.local_address is not None}
        assert len(ports) == 300 and port not in ports
    finally:
        first.close()
        for t in many:
            t.close()
