"""One epoll set for the UDP sockets of one event loop, and the steps run after its drain.

Every UDP socket of an event loop is registered with one :class:`UdpReactor`: an epoll set whose
own descriptor is the loop's only reader for them. A wake-up drains every ready socket (each
:class:`~coordinator.link.udp.UdpTransport` reads up to ``max_batch`` datagrams) in one callback,
then runs what was queued with :func:`call_after_drain` (the agent group's steps): one loop
iteration per wake-up instead of one asyncio handle per ready socket plus a ``call_soon``
iteration for the steps (bench/bench_link.py measures both).
"""

from __future__ import annotations

import asyncio
import contextlib
import select
import weakref
from collections.abc import Callable
from typing import ClassVar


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
