"""Byte transports owned by asyncio: UDP (small receive buffer), TCP (streams), serial (thread).

Every transport delivers received bytes to ``on_data(data, is_datagram)`` on the event loop thread
and offers ``send(data)`` (non-blocking; a send that would block is dropped and counted) and
``close()``.

UDP
    One fixed socket per vehicle: PX4 answers only the first address that spoke to it. We do not
    use ``loop.create_datagram_endpoint``: its transport calls ``recvfrom(256 KiB)`` for every
    datagram, and allocating that buffer costs 18-40 us per datagram against 3-4 us for a small one
    (bench/bench_link.py measures both in the same run). Every UDP socket of an event loop is
    registered with one :class:`UdpReactor`: an epoll set whose own descriptor is the loop's only
    reader for them. A wake-up drains every ready socket (up to ``max_batch`` datagrams of at most
    ``RECV_SIZE`` bytes each) in one callback, then runs what was queued with
    :func:`call_after_drain` (the agent group's steps): one loop iteration per wake-up instead
    of one asyncio handle per ready socket plus a ``call_soon`` iteration for the steps. Measured
    here with 100 sockets, one datagram in and one out per socket and 20 ms tick: 11.0 -> 7.7 us
    per socket-tick when the datagrams come in bursts, 34.7 -> 23.5 us when each wakes the loop
    alone. ``udpout`` binds an ephemeral port, sends to HOST:PORT and accepts datagrams from
    that address only. ``udpin`` binds HOST:PORT and *locks* to its peer as PX4 does (issue
    16; pymavlink's reply-to-the-last-sender let any datagram redirect the setpoint stream):
    the first source whose datagram passes :attr:`UdpTransport.proof` (the link's check: a
    valid, and with signing signed, autopilot HEARTBEAT of the vehicle) becomes the peer, and
    every reply goes there (until then nothing is sent, and datagrams that do not prove are
    counted in ``unproven``). A datagram from any other address is counted in
    :attr:`TransportCounters.foreign` and dropped before it is parsed (one tuple comparison on
    the hot path). The peer moves only when it has been silent for ``peer_silence_s`` (3 s)
    and a new address proves itself the same way; each move is counted, logged and reported to
    :attr:`Transport.peer_callbacks`.
TCP
    ``asyncio.open_connection`` and a reader task.
Serial
    The tty is put in raw mode at the configured baud with ``termios`` (stdlib only); a reader
    thread blocks in ``select``/``os.read`` and hands the bytes to the loop with
    ``loop.call_soon_threadsafe``. Writes go straight to the non-blocking descriptor.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import select
import socket
import termios
import threading
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

from coordinator.errors import ConfigError, FormupError
from coordinator.link.connection import ConnectionSpec

OnData = Callable[[bytes, bool], None]
Address = tuple  # a socket address as recvfrom returns it: (host, port[, flow, scope])
#: called with (old peer or None, new peer) when a UDP link moves to a new address
PeerCallback = Callable[["Address | None", "Address"], None]

log = logging.getLogger(__name__)

RECV_SIZE = 2048  # > the largest MAVLink 2 frame (280 bytes); PX4 bundles frames up to ~1500 bytes


class PortInUse(FormupError):
    """The local address of a ``udpin:`` connection cannot be bound (another process, or another
    link of this one, has it)."""

    def __init__(self, connection: str, cause: OSError) -> None:
        super().__init__(f"{connection}: cannot listen there ({cause.strerror or cause}); is "
                         "another coordinator or ground station using this port?")  # fmt: skip
        self.connection = connection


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


class UdpReactor:
    """One epoll set for the UDP sockets of one event loop (see the module docstring).

    Level-triggered: a socket left with datagrams (more than ``max_batch``) is reported again at
    the next wake-up, so one busy vehicle cannot starve the others.
    """

    _by_loop: ClassVar[weakref.WeakKeyDictionary[asyncio.AbstractEventLoop, UdpReactor]] = (
        weakref.WeakKeyDictionary()
    )  # as coordinator.link.keepalive.KeepAlivePump keeps its pumps

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self.loop = loop
        self.epoll = select.epoll()
        self._ready: dict[int, Callable[[], None]] = {}
        self._after: list[Callable[[], None]] = []
        self.draining = False
        self.wakeups = 0
        loop.add_reader(self.epoll.fileno(), self._wake)

    @classmethod
    def of(cls, loop: asyncio.AbstractEventLoop) -> UdpReactor:
        """The loop's reactor (made on first use, and again after its last socket left)."""
        r = cls._by_loop.get(loop)
        if r is None:
            r = cls._by_loop[loop] = cls(loop)
        return r

    @classmethod
    def current(cls) -> UdpReactor | None:
        """The running loop's reactor, if it has one (None outside a loop)."""
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:
            return None
        return cls._by_loop.get(loop)

    def register(self, fd: int, on_ready: Callable[[], None]) -> None:
        self._ready[fd] = on_ready
        self.epoll.register(fd, select.EPOLLIN)

    def unregister(self, fd: int) -> None:
        if self._ready.pop(fd, None) is not None:
            with contextlib.suppress(OSError, ValueError):
                self.epoll.unregister(fd)
        if not self._ready:  # the last socket: give the descriptor back
            self.close()

    def close(self) -> None:
        if self.epoll.closed:
            return
        if not self.loop.is_closed():
            with contextlib.suppress(Exception):
                self.loop.remove_reader(self.epoll.fileno())
        self.epoll.close()
        if UdpReactor._by_loop.get(self.loop) is self:
            del UdpReactor._by_loop[self.loop]

    def _wake(self) -> None:
        self.wakeups += 1
        ready = self._ready
        self.draining = True
        try:
            for fd, _ in self.epoll.poll(0, 1024):
                fn = ready.get(fd)
                if fn is not None:
                    self._run(fn)
        finally:
            self.draining = False
            after, self._after = self._after, []
            for fn in after:
                self._run(fn)

    def _run(self, fn: Callable[[], None]) -> None:
        """``fn()``; an exception is the loop's to report (as for one reader of its own), and
        the other sockets of the wake-up are still read."""
        try:
            fn()
        except Exception as exc:
            self.loop.call_exception_handler(
                {"message": f"exception in UDP reactor callback {fn!r}", "exception": exc}
            )


def call_after_drain(fn: Callable[[], None]) -> None:
    """Run ``fn`` once the current wake-up of the UDP reactor has read every ready socket, or,
    when not called from inside a drain (TCP, serial, a timer), at the loop's next iteration
    (``call_soon``). The caller keeps ``fn`` from being queued twice."""
    r = UdpReactor.current()
    if r is not None and r.draining:
        r._after.append(fn)
    else:
        asyncio.get_running_loop().call_soon(fn)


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


class TcpTransport(Transport):
    """A TCP client (e.g. ArduPilot SITL on 5760 + 10 i) with a reader task."""

    def __init__(self, spec: ConnectionSpec, on_data: OnData, connect_timeout_s: float = 5.0):
        super().__init__(spec, on_data)
        self.connect_timeout_s = connect_timeout_s
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._task: asyncio.Task[None] | None = None

    async def open(self) -> None:
        self._reader, writer = await asyncio.wait_for(
            asyncio.open_connection(self.spec.host, self.spec.port), self.connect_timeout_s
        )
        self._writer = writer
        sock = writer.get_extra_info("socket")
        if sock is not None:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._task = asyncio.get_running_loop().create_task(self._read_loop())

    async def _read_loop(self) -> None:
        assert self._reader is not None
        while not self.closed:
            data = await self._reader.read(4096)
            if not data:
                self.closed = True
                return
            self.counters.reads += 1
            self.on_data(data, False)

    def send(self, data: bytes) -> None:
        w = self._writer
        if w is None or w.is_closing():
            self.counters.send_dropped += 1
            return
        if w.transport.get_write_buffer_size() > 65536:
            self.counters.send_dropped += 1
            return
        w.write(data)
        self.counters.sends += 1

    def close(self) -> None:
        super().close()
        if self._task is not None:
            self._task.cancel()
        if self._writer is not None:
            self._writer.close()


def _baud_constant(baud: int) -> int:
    const = getattr(termios, f"B{baud}", None)
    if const is None:
        raise ConfigError("<input>", "connection", f"baud {baud} not supported by this termios")
    return int(const)


def configure_tty_raw(fd: int, baud: int) -> None:
    """Put a tty in raw 8N1 mode at ``baud``, no flow control, reads return what is there."""
    speed = _baud_constant(baud)
    iflag, oflag, cflag, lflag, _ispeed, _ospeed, cc = termios.tcgetattr(fd)
    iflag &= ~(
        termios.IGNBRK | termios.BRKINT | termios.PARMRK | termios.ISTRIP | termios.INLCR
        | termios.IGNCR | termios.ICRNL | termios.IXON | termios.IXOFF | termios.IXANY
    )  # fmt: skip
    oflag &= ~termios.OPOST
    lflag &= ~(termios.ECHO | termios.ECHONL | termios.ICANON | termios.ISIG | termios.IEXTEN)
    cflag &= ~(termios.CSIZE | termios.PARENB | termios.CSTOPB | getattr(termios, "CRTSCTS", 0))
    cflag |= termios.CS8 | termios.CREAD | termios.CLOCAL
    cc = list(cc)
    cc[termios.VMIN] = 0
    cc[termios.VTIME] = 0
    termios.tcsetattr(fd, termios.TCSANOW, [iflag, oflag, cflag, lflag, speed, speed, cc])


class SerialTransport(Transport):
    """A serial tty: termios raw mode, a reader thread, ``call_soon_threadsafe`` to the loop."""

    def __init__(self, spec: ConnectionSpec, on_data: OnData) -> None:
        super().__init__(spec, on_data)
        self.fd: int | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._loop: asyncio.AbstractEventLoop | None = None

    async def open(self) -> None:
        self._loop = asyncio.get_running_loop()
        try:
            fd = os.open(self.spec.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as e:
            reason = f"{self.spec.device}: {e.strerror}"
            raise ConfigError("<input>", "connection", reason) from None
        configure_tty_raw(fd, self.spec.baud)
        self.fd = fd
        self._thread = threading.Thread(
            target=self._read_thread, name=f"serial:{self.spec.device}", daemon=True
        )
        self._thread.start()

    def _read_thread(self) -> None:
        fd, loop = self.fd, self._loop
        assert fd is not None and loop is not None
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([fd], [], [], 0.1)
                if not ready:
                    continue
                data = os.read(fd, 4096)
            except (BlockingIOError, InterruptedError):
                continue
            except (OSError, ValueError):
                return
            if not data:
                continue
            try:
                loop.call_soon_threadsafe(self._deliver, data)
            except RuntimeError:  # loop closed
                return

    def _deliver(self, data: bytes) -> None:
        self.counters.reads += 1
        self.on_data(data, False)

    def send(self, data: bytes) -> None:
        if self.fd is None:
            self.counters.send_dropped += 1
            return
        try:
            n = os.write(self.fd, data)
            self.counters.sends += 1
            if n < len(data):
                self.counters.send_dropped += 1
        except (BlockingIOError, InterruptedError):
            self.counters.send_dropped += 1
        except OSError:
            self.counters.send_errors += 1

    def close(self) -> None:
        super().close()
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


def _fmt(addr: Address) -> str:
    return f"{addr[0]}:{addr[1]}"


def make_transport(spec: ConnectionSpec, on_data: OnData) -> Transport:
    """The transport for a connection spec (not yet opened: ``await t.open()``)."""
    if spec.kind in ("udpin", "udpout"):
        return UdpTransport(spec, on_data)
    if spec.kind == "tcp":
        return TcpTransport(spec, on_data)
    return SerialTransport(spec, on_data)
