"""The UDP reactor: one epoll set per loop, one drain per wake-up, hooks after the drain.

Real loopback sockets; the datagrams are sent before the loop runs again, so one wake-up finds
them all ready.
"""

from __future__ import annotations

import asyncio
import socket

from coordinator.link.connection import ConnectionSpec
from coordinator.link.reactor import UdpReactor, call_after_drain
from coordinator.link.udp import UdpTransport


async def _open(
    n: int, got: list[tuple[int, bytes]], hook: list[int] | None = None
) -> list[UdpTransport]:
    transports = []
    for i in range(n):

        def on_data(data: bytes, dg: bool, i: int = i) -> None:
            got.append((i, data))
            if hook is not None and len(hook) == 0:
                hook.append(-1)  # queued once per drain
                call_after_drain(lambda: hook.__setitem__(0, len(got)))

        t = UdpTransport(ConnectionSpec("udpin", "127.0.0.1", 0), on_data, max_batch=4)
        await t.open()
        transports.append(t)
    return transports


def test_one_wake_up_reads_every_ready_socket_then_runs_the_hooks() -> None:
    async def main() -> None:
        got: list[tuple[int, bytes]] = []
        hook: list[int] = []
        ts = await _open(10, got, hook)
        reactor = UdpReactor.current()
        assert reactor is not None and all(t._reactor is reactor for t in ts)
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for i, t in enumerate(ts):
            tx.sendto(bytes([i]), t.local_address)
        w0 = reactor.wakeups
        for _ in range(100):
            await asyncio.sleep(0.001)
            if len(got) == 10:
                break
        assert sorted(i for i, _ in got) == list(range(10))
        assert reactor.wakeups - w0 == 1  # one wake-up for ten sockets
        assert hook == [10]  # the hook ran once, after all ten were read
        # outside a drain the hook is a call_soon
        later: list[int] = []
        call_after_drain(lambda: later.append(1))
        assert later == []
        await asyncio.sleep(0)
        assert later == [1]
        for t in ts:
            t.close()
        tx.close()
        assert reactor.epoll.closed and UdpReactor.current() is None  # the last close frees it

    asyncio.run(main())


def test_a_flooded_socket_does_not_starve_the_others() -> None:
    async def main() -> None:
        got: list[tuple[int, bytes]] = []
        ts = await _open(3, got)
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for k in range(40):  # 40 datagrams on socket 0, max_batch 4 per wake-up
            tx.sendto(bytes([0, k]), ts[0].local_address)
        tx.sendto(b"\x01", ts[1].local_address)
        tx.sendto(b"\x02", ts[2].local_address)
        await asyncio.sleep(0.01)
        first = [i for i, _ in got[:6]]
        assert 1 in first and 2 in first, first  # read in the first wake-up, not after 40
        for _ in range(100):
            if len(got) == 42:
                break
            await asyncio.sleep(0.001)
        assert len(got) == 42
        assert [d[1] for i, d in got if i == 0] == list(range(40))  # in order, none lost
        for t in ts:
            t.close()
        tx.close()

    asyncio.run(main())


def test_an_exception_in_one_sockets_callback_is_reported_and_the_others_are_read() -> None:
    async def main() -> None:
        loop = asyncio.get_running_loop()
        reported: list[BaseException] = []
        loop.set_exception_handler(lambda _loop, ctx: reported.append(ctx["exception"]))
        got: list[int] = []

        def bad(data: bytes, dg: bool) -> None:
            raise RuntimeError("a broken consumer")

        def good(data: bytes, dg: bool) -> None:
            got.append(data[0])

        ts = [UdpTransport(ConnectionSpec("udpin", "127.0.0.1", 0), fn) for fn in (bad, good)]
        for t in ts:
            await t.open()
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        tx.sendto(b"\x00", ts[0].local_address)
        tx.sendto(b"\x07", ts[1].local_address)
        for _ in range(100):
            await asyncio.sleep(0.001)
            if got and reported:
                break
        assert got == [7]
        assert len(reported) == 1 and str(reported[0]) == "a broken consumer"
        for t in ts:
            t.close()
        tx.close()

    asyncio.run(main())
