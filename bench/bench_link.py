"""MAVLink link costs: codec per message, datagram receive, vehicles per core at 50 Hz.

Figures (medians over repeats, microseconds unless said; baselines measured in the same run):
1. pymavlink encode/decode per message vs the fixed-layout fast path (ratio).
2. Datagram receive cost on the loop thread: asyncio's ``create_datagram_endpoint`` (256 KiB
   ``recvfrom`` buffer per datagram) vs :class:`UdpTransport` (2 KiB, batched drain), ratio.
3. Per-vehicle receive cost of one second of PX4-like telemetry packed several frames per
   datagram (as vehiclesim and PX4 send it), through ``VehicleLink._on_data`` (codec, tracker,
   rates): pymavlink's parser (the baseline) and the frame walk with PX4's default streams, and
   the frame walk with the streams of ``request_streams``.
4. Vehicles one core carries at 50 Hz: N VehicleLinks on loopback, a feeder *process* sends
   ATTITUDE + LOCAL_POSITION_NED to each at 50 Hz, the loop sends SET_ATTITUDE_TARGET to each at
   50 Hz; loop-thread CPU per vehicle-tick -> vehicles/core = 1 / (50 Hz x cost). pymavlink
   codec vs the fast path.
5. Keep-alive gaps on the wall clock: three links, the agent silent, the pump re-sending at
   1.1 periods of 50 Hz; the receiver thread's gaps (median, p99, max) in ms and periods.
"""

from __future__ import annotations

import asyncio
import itertools
import socket
import statistics
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from bench.reference import per_call_us
from coordinator.link.connection import ConnectionSpec
from coordinator.link.linkconfig import LinkConfig
from coordinator.link.udp import UdpTransport
from coordinator.link.vehicle import VehicleLink
from mavcodec.messages import decode_frame
from mavcodec.parser import Codec


def _per_call_us(fn: Callable[[], object]) -> float:
    return per_call_us(fn, 20000, 5)


def bench_codec() -> None:
    peer = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    att = mavlink.MAVLink_attitude_message(1234, 0.1, -0.2, 0.3, 0.01, 0.02, 0.03)
    frame = att.pack(peer)
    slow = Codec(fast=False)
    fast = Codec(fast=True)
    q = (0.99, 0.01, -0.02, 0.1)
    enc_pm = _per_call_us(
        lambda: slow.encode(
            mavlink.MAVLink_set_attitude_target_message(1, 1, 1, 7, list(q), 0, 0, 0, 0.5)
        )
    )
    enc_fast = _per_call_us(
        lambda: fast.encode_set_attitude_target(1, 1, 1, 7, q, (0.0, 0.0, 0.0), 0.5)
    )
    dec_pm = _per_call_us(lambda: slow.feed_datagram(frame))
    dec_fast = _per_call_us(lambda: fast.feed_datagram(frame))
    dec_raw = _per_call_us(lambda: decode_frame(frame))
    print(f"encode SET_ATTITUDE_TARGET: pymavlink {enc_pm:.2f} us, fast {enc_fast:.2f} us, "
          f"ratio {enc_pm / enc_fast:.1f}")  # fmt: skip
    print(f"decode ATTITUDE datagram:   pymavlink {dec_pm:.2f} us, fast {dec_fast:.2f} us "
          f"(frame only {dec_raw:.2f} us), ratio {dec_pm / dec_fast:.1f}")  # fmt: skip


class _Count(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.n = 0

    def datagram_received(self, data: bytes, addr: object) -> None:
        self.n += 1


def _blast(port: int, count: int, stop: threading.Event) -> None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    data = b"\xfd" + bytes(40)
    sent = 0
    while sent < count and not stop.is_set():
        for _ in range(100):
            s.sendto(data, ("127.0.0.1", port))
        sent += 100
        time.sleep(0.0005)
    s.close()


async def _recv_cost(kind: str, count: int) -> float:
    loop = asyncio.get_running_loop()
    if kind == "asyncio":
        proto = _Count()
        tr, _ = await loop.create_datagram_endpoint(lambda: proto, local_addr=("127.0.0.1", 0))
        port = tr.get_extra_info("sockname")[1]
        tr.get_extra_info("socket").setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)

        def received() -> int:
            return proto.n

        close = tr.close
    else:
        cnt = [0]

        def on_data(data: bytes, dg: bool) -> None:
            cnt[0] += 1

        ut = UdpTransport(ConnectionSpec("udpin", "127.0.0.1", 0), on_data, rcvbuf_bytes=1 << 22)
        await ut.open()
        port = ut.local_address[1]  # type: ignore[index]

        def received() -> int:
            return cnt[0]

        close = ut.close
    stop = threading.Event()
    th = threading.Thread(target=_blast, args=(port, count, stop), daemon=True)
    c0 = time.thread_time()
    th.start()
    t_end = time.monotonic() + 10.0
    while received() < count * 0.98 and time.monotonic() < t_end:
        await asyncio.sleep(0.005)
        if not th.is_alive() and received() < count * 0.98:
            await asyncio.sleep(0.05)
            break
    cpu = time.thread_time() - c0
    stop.set()
    th.join()
    n = received()
    close()
    return cpu / max(n, 1) * 1e6


def bench_receive() -> None:
    res: dict[str, list[float]] = {"asyncio": [], "small": []}
    for _ in range(3):
        for kind in ("asyncio", "small"):
            res[kind].append(asyncio.run(_recv_cost(kind, 20000)))
    a, s = statistics.median(res["asyncio"]), statistics.median(res["small"])
    print(f"datagram receive (loop thread CPU): asyncio default {a:.2f} us, small buffer "
          f"{s:.2f} us, ratio {a / s:.1f}")  # fmt: skip


_FEEDER = textwrap.dedent(
    """
    import socket, sys, time
    from pymavlink.dialects.v20 import common as mavlink
    ports = [int(p) for p in sys.argv[1].split(",")]
    dur = float(sys.argv[2])
    socks, frames = [], []
    for i, port in enumerate(ports):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.setblocking(False)
        mav = mavlink.MAVLink(None, srcSystem=(i % 250) + 1, srcComponent=1)
        hb = mavlink.MAVLink_heartbeat_message(2, 12, 0x59, 6 << 16, 3, 3).pack(mav)
        s.sendto(hb, ("127.0.0.1", port))
        socks.append((s, port, mav))
    t0 = time.monotonic(); k = 0
    while time.monotonic() - t0 < dur:
        ms = int((time.monotonic() - t0) * 1000)
        for s, port, mav in socks:
            a = mavlink.MAVLink_attitude_message(ms, 0.01, 0.02, 0.3, 0, 0, 0).pack(mav)
            mav.seq = (mav.seq + 1) % 256
            p = mavlink.MAVLink_local_position_ned_message(ms, 1, 2, -3, 0, 0, 0).pack(mav)
            mav.seq = (mav.seq + 1) % 256
            try:
                s.sendto(a, ("127.0.0.1", port)); s.sendto(p, ("127.0.0.1", port))
            except BlockingIOError:
                pass
            if k % 50 == 0:
                hb = mavlink.MAVLink_heartbeat_message(2, 12, 0x59, 6 << 16, 3, 3).pack(mav)
                s.sendto(hb, ("127.0.0.1", port))
        k += 1
        time.sleep(max(0.0, t0 + k * 0.02 - time.monotonic()))
    """
)


async def _fleet_cost(n: int, fast: bool, dur_s: float = 3.0) -> tuple[float, float]:
    cfg = LinkConfig(fast_codec=fast, lost_timeout_s=5.0)
    links = [VehicleLink(ConnectionSpec("udpin", "127.0.0.1", 0), cfg) for _ in range(n)]
    for lk in links:
        await lk.open()
    ports = ",".join(str(lk.transport.local_address[1]) for lk in links)  # type: ignore[index]
    feeder = subprocess.Popen([sys.executable, "-c", _FEEDER, ports, str(dur_s + 1.5)])
    try:
        got = await asyncio.gather(
            *(lk.wait_heartbeat(10.0) for lk in links), return_exceptions=True
        )
        missing = [i for i, g in enumerate(got) if isinstance(g, BaseException)]
        if missing:  # the open bug noted at bench_fleet: say what it looked like, go on
            print(
                f"  ({len(missing)} of {n} links saw no HEARTBEAT within 10 s, e.g. link "
                f"{missing[0]} "
                f"on port {ports.split(',')[missing[0]]}; feeder alive: {feeder.poll() is None}; "
                f"frames in on that link: {links[missing[0]].codec.counters.frames_in})"
            )
        await asyncio.sleep(0.3)
        q = (1.0, 0.0, 0.0, 0.0)
        in0 = sum(lk.codec.counters.frames_in for lk in links)
        c0, t0 = time.thread_time(), time.monotonic()
        k = 0
        while time.monotonic() - t0 < dur_s:
            for lk in links:
                s = lk.state  # the agent reads the snapshot
                lk.send_attitude_target(q, 0.5 + 0.0 * s.time_boot_ms)
            k += 1
            await asyncio.sleep(max(0.0, t0 + k * 0.02 - time.monotonic()))
        cpu, wall = time.thread_time() - c0, time.monotonic() - t0
        frames = sum(lk.codec.counters.frames_in for lk in links) - in0
        in_rate = frames / wall / n
    finally:
        feeder.wait(timeout=10)
        for lk in links:
            await lk.close()
    ticks = k * n
    return cpu / ticks * 1e6, in_rate


def bench_fleet() -> None:
    # open bug: now and then (3 times above ~128 links, once at 100 after other benchmarks) a
    # link saw no HEARTBEAT from this feeder within 5 s; never reproduced alone. The fleet now
    # waits 10 s and reports such links (frames in: did anything arrive?) instead of failing
    n = 100
    for fast in (False, True):
        cost_us, in_rate = asyncio.run(_fleet_cost(n, fast))
        per_core = 1e6 / (50.0 * cost_us)
        label = "fast path" if fast else "pymavlink"
        print(
            f"fleet {n} vehicles, {label}: {cost_us:.1f} us per vehicle-tick (2 in + 1 out), "
            f"in {in_rate:.1f} msg/s/vehicle -> {per_core:.0f} vehicles/core at 50 Hz"
        )


_PX4_DEFAULT_HZ = {  # vehiclesim's PX4 defaults, ATTITUDE/LOCAL_POSITION_NED at the 50 Hz asked
    "ATTITUDE": 50, "ATTITUDE_QUATERNION": 50, "LOCAL_POSITION_NED": 50,
    "GLOBAL_POSITION_INT": 50, "ATTITUDE_TARGET": 10, "EXTENDED_SYS_STATE": 5, "SYS_STATUS": 2,
    "HEARTBEAT": 1,
}  # fmt: skip
_REQUESTED_HZ = {  # after request_streams: the unused streams off
    "ATTITUDE": 50, "LOCAL_POSITION_NED": 50, "EXTENDED_SYS_STATE": 5, "SYS_STATUS": 2,
    "HEARTBEAT": 1,
}  # fmt: skip


def _telemetry_second(rates_hz: dict[str, int]) -> list[bytes]:
    """One second of telemetry at 50 ticks, each tick's frames in one datagram."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    out = []
    for k in range(50):
        ms = 20 * k
        build = {
            "ATTITUDE": lambda ms=ms: mavlink.MAVLink_attitude_message(
                ms, 0.01, 0.02, 0.3, 0, 0, 0.1
            ),
            "ATTITUDE_QUATERNION": lambda ms=ms: mavlink.MAVLink_attitude_quaternion_message(
                ms, 0.99, 0.01, 0.02, 0.15, 0, 0, 0.1, [0, 0, 0, 0]
            ),
            "LOCAL_POSITION_NED": lambda ms=ms: mavlink.MAVLink_local_position_ned_message(
                ms, 1.0, 2.0, -3.0, 0.1, 0.2, 0.0
            ),
            "GLOBAL_POSITION_INT": lambda ms=ms: mavlink.MAVLink_global_position_int_message(
                ms, 473977000, 85455000, 503000, 3000, 10, 20, 0, 9000
            ),
            "ATTITUDE_TARGET": lambda ms=ms: mavlink.MAVLink_attitude_target_message(
                ms, 7, [1, 0, 0, 0], 0, 0, 0, 0.4
            ),
            "EXTENDED_SYS_STATE": lambda ms=ms: mavlink.MAVLink_extended_sys_state_message(0, 2),
            "SYS_STATUS": lambda ms=ms: mavlink.MAVLink_sys_status_message(
                1, 1, 1, 100, 12000, 100, 80, 0, 0, 0, 0, 0, 0
            ),
            "HEARTBEAT": lambda ms=ms: mavlink.MAVLink_heartbeat_message(
                2, 12, 0x59 | 128, 6 << 16, 4, 3
            ),
        }
        frames = []
        for name, hz in rates_hz.items():
            if k % (50 // hz) == 0:
                frames.append(build[name]().pack(mav))
                mav.seq = (mav.seq + 1) % 256
        out.append(b"".join(frames))
    return out


def _receive_cost_us(datagrams: list[bytes], fast: bool, repeats: int = 7) -> float:
    """Median CPU time (us) of feeding ``datagrams`` (one vehicle-second) to a VehicleLink
    (``fast``: the frame walk; else pymavlink's parser)."""
    link = VehicleLink(ConnectionSpec("udpin", "127.0.0.1", 0), LinkConfig(fast_codec=fast))
    for d in datagrams:  # warm up: target system, tracker fields
        link._on_data(d, True)
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(10):
            for d in datagrams:
                link._on_data(d, True)
        out.append((time.perf_counter() - t0) / 10 * 1e6)
    assert link.codec.counters.bad_data == 0
    return statistics.median(out)


def bench_multi_frame() -> None:
    before_streams = _telemetry_second(_PX4_DEFAULT_HZ)
    after_streams = _telemetry_second(_REQUESTED_HZ)
    n_before = sum(_PX4_DEFAULT_HZ.values())
    n_after = sum(_REQUESTED_HZ.values())
    before = _receive_cost_us(before_streams, fast=False)
    walk = _receive_cost_us(before_streams, fast=True)
    after = _receive_cost_us(after_streams, fast=True)
    print(
        f"receive per vehicle-second, multi-frame datagrams: pymavlink ({n_before} msg/s) "
        f"{before:.0f} us; frame walk, same streams {walk:.0f} us (ratio {before / walk:.1f}); "
        f"frame walk + streams off ({n_after} msg/s) {after:.0f} us (ratio "
        f"{before / after:.1f}); at 50 vehicles {50 * before / 1e4:.1f} % -> "
        f"{50 * after / 1e4:.1f} % of a core"
    )


async def _keepalive_gaps_ms(n: int, dur_s: float) -> list[float]:
    """n links (udpout to one UDP socket) with the agent silent: the keep-alive pump re-sends
    each vehicle's target at 1.1 periods of 50 Hz; the gaps (ms) as the receiver's thread sees
    them on the wall clock, every vehicle's pooled."""
    from coordinator.link.flight import AttitudeTarget, FlightConfig
    from coordinator.link.profiles import Px4Autopilot

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.05)
    port = rx.getsockname()[1]
    arrivals: dict[tuple[str, int], list[float]] = {}
    stop = threading.Event()

    def receive() -> None:
        while not stop.is_set():
            try:
                _, addr = rx.recvfrom(2048)
            except TimeoutError:
                continue
            arrivals.setdefault(addr, []).append(time.monotonic())

    th = threading.Thread(target=receive, daemon=True)
    th.start()
    links = [VehicleLink(f"udpout:127.0.0.1:{port}", LinkConfig()) for _ in range(n)]
    aps = [Px4Autopilot(lk, FlightConfig(setpoint_rate_hz=50.0)) for lk in links]
    try:
        for k, (lk, ap) in enumerate(zip(links, aps, strict=True)):
            await lk.open()
            ap.start_keepalive(AttitudeTarget(thrust_norm=0.5))
            await asyncio.sleep(0.007 * k)
        await asyncio.sleep(dur_s)
    finally:
        for ap in aps:
            await ap.close()
        stop.set()
        th.join(1.0)
        rx.close()
    # HEARTBEATs (1 Hz) share the socket: a 1 Hz datagram splits at most one gap a second
    return [1e3 * (b - a) for ts in arrivals.values() for a, b in itertools.pairwise(ts)]


def bench_keepalive() -> None:
    """The wall-clock figure the keep-alive tests no longer assert (they count on the link's
    clock): gaps between re-sends at the receiver, agent silent, 50 Hz (22 ms scheduled)."""
    gaps = sorted(asyncio.run(_keepalive_gaps_ms(3, 3.0)))
    p99 = gaps[int(0.99 * (len(gaps) - 1))]
    print(
        f"keep-alive 3 vehicles at 50 Hz, agent silent: receiver gaps median "
        f"{statistics.median(gaps):.1f} ms (scheduled 22.0), p99 {p99:.1f} ms, max "
        f"{gaps[-1]:.1f} ms = {gaps[-1] / 20.0:.2f} periods (idle machine: < 3; PX4 "
        f"COM_OF_LOSS_T 500 ms); {len(gaps)} gaps"
    )


def main() -> None:
    bench_codec()
    bench_multi_frame()
    bench_receive()
    bench_fleet()
    bench_keepalive()


if __name__ == "__main__":
    main()
