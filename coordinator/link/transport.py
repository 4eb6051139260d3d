"""The byte transport contract: every transport delivers received bytes to
``on_data(data, is_datagram)`` on the event loop thread and offers ``send(data)`` (non-blocking; a
send that would block is dropped and counted) and ``close()``.

The transports are :class:`~coordinator.link.udp.UdpTransport` (one socket per vehicle, read by
the loop's :class:`~coordinator.link.reactor.UdpReactor`) and :mod:`coordinator.link.streams`'
TcpTransport and SerialTransport; :func:`~coordinator.link.vehicle.make_transport` picks one for a
connection string.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from coordinator.link.connection import ConnectionSpec

OnData = Callable[[bytes, bool], None]
Address = tuple  # a socket address as recvfrom returns it: (host, port[, flow, scope])
#: called with (old peer or None, new peer) when a UDP link moves to a new address
PeerCallback = Callable[["Address | None", "Address"], None]


@dataclass
class TransportCounters:
    """Counters: datagrams/chunks in, sends, sends dropped (would block, no peer), errors;
    datagrams dropped because they came from an address other than the locked peer
    (``foreign``), datagrams dropped before any address proved itself (``unproven``: the
    vehicle's own telemetry before its first HEARTBEAT, too) and peer moves
    (``peer_changes``, the first lock included)."""

    reads: int = 0
    sends: int = 0
    send_dropped: int = 0
    send_errors: int = 0
    foreign: int = 0
    unproven: int = 0
    peer_changes: int = 0


class Transport:
    """Base class: ``on_data`` receives bytes on the loop thread, ``send`` never blocks."""

    def __init__(self, spec: ConnectionSpec, on_data: OnData) -> None:
        self.spec = spec
        self.on_data = on_data
        self.counters = TransportCounters()
        self.closed = False
        self.peer_callbacks: list[PeerCallback] = []

    async def open(self) -> None:
        raise NotImplementedError

    def send(self, data: bytes) -> None:
        raise NotImplementedError

    def close(self) -> None:
        self.closed = True

    @property
    def local_address(self) -> tuple[str, int] | None:
        return None
