"""Telemetry logs (``.tlog``): every MAVLink frame of a link, both directions, as it goes.

Format (QGroundControl's, MAVProxy's and pymavlink's): a sequence of records, each an 8-byte
big-endian unsigned timestamp in microseconds since the UNIX epoch followed by one raw MAVLink
frame (v1 or v2, signed or not). ``mavutil.mavlink_connection("x.tlog")`` and ``mavlogdump.py``
read it: they take 8 bytes of time, then parse *one* frame, so a datagram carrying several frames
(PX4 bundles them) is written as one record per frame, all with the datagram's receive time.

Frames are delimited from their headers only (no CRC check here; the reader checks it):
MAVLink 2 ``FD len incompat ...`` is ``len + 12`` bytes (+ 13 when incompat bit 0 says signed),
MAVLink 1 ``FE len ...`` is ``len + 8`` bytes. Bytes that do not start a frame, and a frame cut
short at the end of a datagram, are counted in :attr:`TlogWriter.skipped_bytes` and not written
(a garbage record would desynchronise the reader). On a stream (TCP, serial) a frame cut by a
chunk boundary waits for the next chunk.

Crash safety: records go into a memory buffer that is written to the file (``os.write``: in the
kernel's page cache, so it survives the process being killed) at least every ``flush_s`` seconds
(default 0.5): on the first record after the interval and by :class:`TlogSet`'s timer when the
link is quiet. A killed process leaves a tlog that is complete up to the last flush. A file
past ``max_bytes`` is closed and the next part opened (``name.tlog``, ``name.2.tlog``, ...); every
part is a complete tlog on its own.

Hook: :meth:`TlogSet.attach` wraps the link transport's ``on_data`` and ``send`` (instance
attributes), so the transport and the link code are unchanged; ``LinkConfig.on_link`` hands the
new link to it before it opens, so the first HEARTBEAT is in the log.
"""

from __future__ import annotations

import asyncio
import os
import re
import struct
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

_TS = struct.Struct(">Q")
_STX2 = 0xFD
_STX1 = 0xFE

#: default flush interval (s) and part size (bytes)
FLUSH_S = 0.5
MAX_BYTES = 256 * 1024 * 1024


def frame_spans(data: bytes | bytearray, start: int = 0) -> tuple[list[tuple[int, int]], int]:
    """``([(begin, end), ...], stop)``: the complete frames from ``start`` on, by their headers,
    and the offset where the walk stopped (a partial frame or a byte that starts no frame)."""
    spans: list[tuple[int, int]] = []
    n = len(data)
    i = start
    while i < n:
        stx = data[i]
        if stx == _STX2:
            if n - i < 3:
                break
            end = i + data[i + 1] + (25 if data[i + 2] & 1 else 12)
        elif stx == _STX1:
            if n - i < 2:
                break
            end = i + data[i + 1] + 8
        else:
            break
        if end > n:
            break
        spans.append((i, end))
        i = end
    return spans, i


class TlogWriter:
    """One tlog (and its later parts) at ``path`` (see the module docstring)."""

    def __init__(
        self,
        path: str | Path,
        flush_s: float = FLUSH_S,
        max_bytes: int = MAX_BYTES,
        clock_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.flush_s = flush_s
        self.max_bytes = max_bytes
        self.clock_ns = clock_ns
        self.paths: list[Path] = [self.path]
        self.reads = 0
        self.sends = 0
        self.skipped_bytes = 0
        self.bytes_written = 0
        self._buf = bytearray()
        self._stream_tail = b""
        self._fd: int | None = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._part_bytes = 0
        self._flush_every_ns = int(flush_s * 1e9)
        self._next_flush_ns = clock_ns() + self._flush_every_ns

    # ---- records ---------------------------------------------------------------------------
    def _write_all(self, data: bytes | bytearray, t_ns: int) -> int:
        """One record per complete frame of ``data`` (bytes that start no frame are skipped and
        counted); returns the offset after the last complete frame, or of a frame cut short at
        the end."""
        ts = _TS.pack(t_ns // 1000)
        buf = self._buf
        n = len(data)
        spans, stop = frame_spans(data)
        if stop == n and len(spans) == 1:  # the common case: a datagram of one frame
            buf += ts
            buf += data
        else:
            while True:
                for a, b in spans:
                    buf += ts
                    buf += data[a:b]
                if stop >= n or data[stop] in (_STX2, _STX1):
                    break  # the end, or a frame cut short there
                k = _next_stx(data, stop + 1)
                if k < 0:
                    self.skipped_bytes += n - stop
                    stop = n
                    break
                self.skipped_bytes += k - stop
                spans, stop = frame_spans(data, k)
        if t_ns >= self._next_flush_ns:
            self.flush(t_ns)
        return stop

    def received_datagram(self, data: bytes) -> None:
        """A datagram from the vehicle (every complete frame in it)."""
        stop = self._write_all(data, self.clock_ns())
        self.reads += 1
        self.skipped_bytes += len(data) - stop

    def received_stream(self, data: bytes) -> None:
        """A chunk of a byte stream from the vehicle; a frame cut at the end waits for more."""
        t = self.clock_ns()
        chunk = self._stream_tail + data if self._stream_tail else data
        stop = self._write_all(chunk, t)
        tail = chunk[stop:]
        if len(tail) > 300:  # longer than any frame: not a frame start, drop it
            self.skipped_bytes += len(tail)
            tail = b""
        self._stream_tail = bytes(tail)
        self.reads += 1

    def sent(self, data: bytes) -> None:
        """Bytes written to the vehicle (frames we encoded)."""
        self._write_all(data, self.clock_ns())
        self.sends += 1

    # ---- file ------------------------------------------------------------------------------
    def flush(self, now_ns: int | None = None) -> None:
        """Write the buffer to the file (and start the next part past ``max_bytes``)."""
        self._next_flush_ns = (now_ns or self.clock_ns()) + self._flush_every_ns
        if not self._buf or self._fd is None:
            return
        data = bytes(self._buf)
        self._buf.clear()
        view = memoryview(data)
        while view:
            view = view[os.write(self._fd, view) :]
        self.bytes_written += len(data)
        self._part_bytes += len(data)
        if self._part_bytes >= self.max_bytes:
            os.close(self._fd)
            k = len(self.paths) + 1
            nxt = self.path.with_name(f"{self.path.stem}.{k}{self.path.suffix}")
            self.paths.append(nxt)
            self._fd = os.open(nxt, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            self._part_bytes = 0

    def close(self) -> None:
        """Flush and close (idempotent)."""
        if self._fd is None:
            return
        self.flush()
        os.close(self._fd)
        self._fd = None


def _next_stx(data: bytes | bytearray, start: int) -> int:
    a, b = data.find(b"\xfd", start), data.find(b"\xfe", start)
    if a < 0:
        return b
    return a if b < 0 else min(a, b)


def tlog_name(link_name: str) -> str:
    """A file name for a link's tlog: ``"vehicle 1"`` -> ``"vehicle-1.tlog"``."""
    stem = re.sub(r"[^A-Za-z0-9_.-]+", "-", link_name).strip("-.") or "link"
    return f"{stem}.tlog"


class TlogSet:
    """The tlogs of one process: one :class:`TlogWriter` per link, in ``directory``.

    :meth:`attach` is the ``LinkConfig.on_link`` hook. A timer on the running loop flushes every
    writer every ``flush_s`` (so a quiet link's last records reach the file too); :meth:`close`
    flushes and closes them all.
    """

    def __init__(
        self, directory: str | Path, flush_s: float = FLUSH_S, max_bytes: int = MAX_BYTES
    ) -> None:
        self.directory = Path(directory)
        self.flush_s = flush_s
        self.max_bytes = max_bytes
        self.writers: dict[str, TlogWriter] = {}
        self._timer: asyncio.TimerHandle | None = None
        self._loop: asyncio.AbstractEventLoop | None = None

    def writer(self, name: str) -> TlogWriter:
        """The writer of link ``name`` (made on first use)."""
        w = self.writers.get(name)
        if w is None:
            path = self.directory / tlog_name(name)
            w = self.writers[name] = TlogWriter(path, self.flush_s, self.max_bytes)
        return w

    def attach(self, link: Any) -> None:
        """Log ``link``'s traffic: wrap its transport's ``on_data`` and ``send``."""
        w = self.writer(link.name)
        tap(link.transport, w)
        self._arm()

    def _arm(self) -> None:
        if self._timer is not None:
            return
        try:
            self._loop = asyncio.get_running_loop()
        except RuntimeError:
            return
        self._timer = self._loop.call_later(self.flush_s, self._tick)

    def _tick(self) -> None:
        self._timer = None
        now = time.time_ns()
        for w in self.writers.values():
            if now >= w._next_flush_ns:
                w.flush(now)
        if self._loop is not None and not self._loop.is_closed():
            self._timer = self._loop.call_later(self.flush_s, self._tick)

    def close(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        for w in self.writers.values():
            w.close()

    def paths(self) -> Iterator[Path]:
        for w in self.writers.values():
            yield from w.paths


def tap(transport: Any, writer: TlogWriter) -> None:
    """Record every byte ``transport`` delivers and sends into ``writer`` (instance attributes
    shadow its ``on_data`` and ``send``; the transport calls ``self.on_data`` for each read).

    The common datagram, one whole unsigned MAVLink 2 frame, is appended here without a call
    into the writer (~1 us of the loop per datagram instead of ~2.5)."""
    on_data = transport.on_data
    send = transport.send
    rx_dgram, rx_stream, tx = writer.received_datagram, writer.received_stream, writer.sent
    buf = writer._buf
    pack = _TS.pack
    clock_ns = writer.clock_ns

    def one_frame(data: bytes) -> bool:
        n = len(data)
        if n < 12 or data[0] != _STX2 or data[2] & 1 or data[1] + 12 != n:
            return False
        t = clock_ns()
        buf.extend(pack(t // 1000))
        buf.extend(data)
        if t >= writer._next_flush_ns:
            writer.flush(t)
        return True

    def on_data_logged(data: bytes, is_datagram: bool) -> None:
        if not is_datagram:
            rx_stream(data)
        elif one_frame(data):
            writer.reads += 1
        else:
            rx_dgram(data)
        on_data(data, is_datagram)

    def send_logged(data: bytes) -> None:
        if one_frame(data):
            writer.sends += 1
        else:
            tx(data)
        send(data)

    transport.on_data = on_data_logged
    transport.send = send_logged
