"""UDP: one fixed socket per vehicle (PX4 answers only the first address that spoke to it), read
with a small per-datagram buffer and locked to its peer.

We do not use ``loop.create_datagram_endpoint``: its transport calls ``recvfrom(256 KiB)`` for
every datagram, and allocating that buffer costs several times the read of a small one
(bench/bench_link.py measures both); a read here takes at most ``RECV_SIZE`` bytes. The socket is
read by the loop's :class:`~coordinator.link.reactor.UdpReactor`.

``udpout`` binds an ephemeral port, sends to HOST:PORT and accepts datagrams from that address
only. ``udpin`` binds HOST:PORT and *locks* to its peer as PX4 does (issue 16; pymavlink's
reply-to-the-last-sender let any datagram redirect the setpoint stream): the first source whose
datagram passes :attr:`UdpTransport.proof` (the link's check: a valid, and with signing signed,
autopilot HEARTBEAT of the vehicle) becomes the peer, and every reply goes there (until then
nothing is sent, and datagrams that do not prove are counted in ``unproven``). A datagram from
any other address is counted in :attr:`~coordinator.link.transport.TransportCounters.foreign` and
dropped before it is parsed (one tuple comparison on the hot path). The peer moves only when it
has been silent for ``peer_silence_s`` (3 s) and a new address proves itself the same way; each
move is counted, logged and reported to the transport's ``peer_callbacks``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import socket
import time
from collections.abc import Callable

from coordinator.errors import ConfigError, FormupError
from coordinator.link.connection import ConnectionSpec
from coordinator.link.reactor import UdpReactor
from coordinator.link.transport import Address, OnData, Transport

log = logging.getLogger(__name__)

RECV_SIZE = 2048  # > the largest MAVLink 2 frame (280 bytes); PX4 bundles frames up to ~1500 bytes


class PortInUse(FormupError):
    """The local address of a ``udpin:`` connection cannot be bound (another process, or another
    link of this one, has it)."""

    def __init__(self, connection: str, cause: OSError) -> None:
        super().__init__(f"{connection}: cannot listen there ({cause.strerror or cause}); is "
                         "another coordinator or ground station using this port?")  # fmt: skip
        self.connection = connection


class UdpTransport(Transport):
    """One UDP socket per vehicle with a small per-datagram receive buffer (see module doc)."""

    def __init__(
        self,
        spec: ConnectionSpec,
        on_data: OnData,
        max_batch: int = 64,
        rcvbuf_bytes: int = 1 << 20,
        peer_silence_s: float = 3.0,
    ) -> None:
        super().__init__(spec, on_data)
        self.max_batch = max_batch
        self.rcvbuf_bytes = rcvbuf_bytes
        self.sock: socket.socket | None = None
        self.peer: Address | None = None
        #: ``proof(datagram)``: may this datagram's source become the peer? (None: any may)
        self.proof: Callable[[bytes], bool] | None = None
        self.peer_silence_s = peer_silence_s
        self._t_peer_s = -math.inf  # monotonic time of the peer's last datagram
        self._logged: set[Address] = set()  # foreign addresses already logged
        self._loop: asyncio.AbstractEventLoop | None = None
        self._reactor: UdpReactor | None = None

    async def open(self) -> None:
        self._loop = asyncio.get_running_loop()
        host = self.spec.host
        try:
            infos = socket.getaddrinfo(host, self.spec.port, type=socket.SOCK_DGRAM)
        except OSError as e:
            raise ConfigError("<input>", "connection", f"{self.spec}: {e}") from None
        family, _, _, _, addr = infos[0]
        sock = socket.socket(family, socket.SOCK_DGRAM)
        sock.setblocking(False)
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self.rcvbuf_bytes)
        if self.spec.kind == "udpin":
            # no SO_REUSEADDR: on Linux it lets two UDP sockets bind the same port (a second
            # coordinator, or two links asking for port 0, which the kernel may then give the
            # same ephemeral port), and the vehicle's datagrams silently go to only one of them
            try:
                sock.bind(addr)
            except OSError as e:
                sock.close()
                raise PortInUse(str(self.spec), e) from None
        else:
            sock.bind(("::", 0) if family == socket.AF_INET6 else ("0.0.0.0", 0))
            self.peer = addr  # as recvfrom gives it back: datagrams from elsewhere are foreign
        self.sock = sock
        self._reactor = UdpReactor.of(self._loop)
        self._reactor.register(sock.fileno(), self._read_ready)

    @property
    def local_address(self) -> tuple[str, int] | None:
        return self.sock.getsockname()[:2] if self.sock is not None else None

    def _read_ready(self) -> None:
        sock = self.sock
        if sock is None:
            return
        on_data = self.on_data
        counters = self.counters
        peer = self.peer
        heard = False
        for _ in range(self.max_batch):
            try:
                data, addr = sock.recvfrom(RECV_SIZE)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # ICMP port unreachable surfaces here on Linux
                counters.send_errors += 1
                break
            counters.reads += 1
            if addr == peer:
                heard = True
                on_data(data, True)
            elif self._adopt(data, addr, heard):
                peer = addr
                heard = True
                on_data(data, True)
            elif peer is None:
                counters.unproven += 1
            else:
                counters.foreign += 1
        if heard:
            self._t_peer_s = time.monotonic()

    def _adopt(self, data: bytes, addr: Address, heard: bool) -> bool:
        """Whether a datagram from ``addr`` (not the peer) makes it the peer: ``udpin`` only,
        with no peer yet or one silent for ``peer_silence_s``, and ``proof(data)``."""
        old = self.peer
        if self.spec.kind != "udpin" or (
            old is not None and (heard or time.monotonic() - self._t_peer_s < self.peer_silence_s)
        ):
            if old is not None and len(self._logged) < 8 and addr not in self._logged:
                self._logged.add(addr)  # once per address, a few addresses at most
                log.warning("%s: dropping datagrams from %s (the vehicle is at %s)", self.spec,
                            _fmt(addr), _fmt(old))  # fmt: skip
            return False
        if self.proof is not None and not self.proof(data):
            if old is not None and len(self._logged) < 8 and addr not in self._logged:
                self._logged.add(addr)  # once per address, a few addresses at most
                log.warning("%s: dropping datagrams from %s (the vehicle is at %s)", self.spec,
                            _fmt(addr), _fmt(old))  # fmt: skip
            return False
        self.peer = addr
        self.counters.peer_changes += 1
        if old is None:
            log.info("%s: locked to %s", self.spec, _fmt(addr))
        else:
            log.warning("%s: peer moved from %s to %s (silent %.1f s)", self.spec, _fmt(old),
                        _fmt(addr), time.monotonic() - self._t_peer_s)  # fmt: skip
        for cb in self.peer_callbacks:
            cb(old, addr)
        return True

    def send(self, data: bytes) -> None:
        if self.sock is None or self.peer is None:
            self.counters.send_dropped += 1
            return
        try:
            self.sock.sendto(data, self.peer)
            self.counters.sends += 1
        except (BlockingIOError, InterruptedError):
            self.counters.send_dropped += 1
        except OSError:
            self.counters.send_errors += 1

    def close(self) -> None:
        super().close()
        if self.counters.foreign and self.sock is not None:
            log.warning("%s: %d datagrams from foreign addresses dropped", self.spec,
                        self.counters.foreign)  # fmt: skip
        if self.sock is not None:
            if self._reactor is not None:
                self._reactor.unregister(self.sock.fileno())
                self._reactor = None
            self.sock.close()
            self.sock = None


def _fmt(addr: Address) -> str:
    return f"{addr[0]}:{addr[1]}"
