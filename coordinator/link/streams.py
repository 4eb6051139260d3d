"""The stream transports, which deliver chunks (``on_data(data, False)``), not datagrams.

TCP
    ``asyncio.open_connection`` and a reader task.
Serial
    The tty is put in raw mode at the configured baud with ``termios`` (stdlib only); a reader
    thread blocks in ``select``/``os.read`` and hands the bytes to the loop with
    ``loop.call_soon_threadsafe``. Writes go straight to the non-blocking descriptor.
"""

from __future__ import annotations

import asyncio
import os
import select
import socket
import termios
import threading

from coordinator.errors import ConfigError
from coordinator.link.connection import ConnectionSpec
from coordinator.link.transport import OnData, Transport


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
