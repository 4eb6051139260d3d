"""vehiclesim's telemetry leaves at each vehicle's own phase, not in per-tick bursts (issue #4).

``python -m vehiclesim`` with 50 PX4 vehicles runs in real time in its own process and streams
its default telemetry to 50 loopback sockets of this test; the arrival time of every datagram is
the kernel's receive timestamp (``SO_TIMESTAMPNS``), so the test's own scheduling does not blur
it. Figures:

* the vehicles' phases (the schedule's first due times) are spread over the whole 50 Hz period;
* paced (the default): the number of datagrams within 250 us of one (itself included) has a
  median of 3 here (90th percentile 4-5), as uniformly random phases give (PX4's default
  streams: ~20 datagrams per 4 ms tick for 50 vehicles, 2.7 in 250 us on average); with both
  cores busy with other work, 4-5 (90th percentile 12-17: ticks that overrun send together);
  the test allows a median of 5;
* ``--burst-telemetry``: all the datagrams of a physics tick leave at its end, back to back:
  median 12, 90th percentile 22 (the test asks a median >= 8);
* both keep every vehicle's ATTITUDE at its rate (PX4's default).
"""

from __future__ import annotations

import array
import select
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from tests.ports import free_udp_block
from vehiclesim import personality as pers
from vehiclesim import telemetry as tel
from vehiclesim.fleet import Fleet, FleetConfig

N = 50
WINDOW_S = 2.0
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)


def test_phases_are_spread_over_the_period_for_any_fleet_size() -> None:
    for n in (3, 10, 50, 100, 1000):
        sched = tel.Schedule(n, {30: 50.0})
        t = np.sort(sched.next_s[:, tel.COLUMN[30]])
        gaps = np.diff(np.concatenate([t, [t[0] + 0.02]]))
        # evenly spread: the largest gap within 3x the even spacing (0.0037 i left 16 ms empty
        # at n = 50), the smallest above a third of it
        assert gaps.max() <= 3.0 * 0.02 / n, (n, gaps.max())
        assert gaps.min() >= 0.3 * 0.02 / n, (n, gaps.min())


def _arrivals(pace: bool) -> tuple[np.ndarray, list[int]]:
    """Kernel receive times (s) of every datagram over ``WINDOW_S``, and ATTITUDE frames per
    vehicle."""
    socks = []
    for _ in range(N):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        s.setblocking(False)
        socks.append(s)
    base = free_udp_block(N)
    for i, s in enumerate(socks):
        s.bind(("127.0.0.1", base + i))
    # the fleet in its own process (in a thread here it would wait for this process's GIL)
    argv = [sys.executable, "-m", "vehiclesim", "--count", str(N), "--remote-port-base",
            str(base), "--bind-port-base", str(free_udp_block(N)), "--quiet"]  # fmt: skip
    if not pace:
        argv.append("--burst-telemetry")
    sim = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    ep = select.epoll()
    fd_index = {s.fileno(): i for i, s in enumerate(socks)}
    for s in socks:
        ep.register(s.fileno(), select.EPOLLIN)
    stamps: list[float] = []
    received: list[tuple[int, bytes]] = []
    try:
        t_start = time.monotonic() + 2.0  # settle: start-up, the first ticks, the buffers
        t_end = t_start + WINDOW_S
        while (now := time.monotonic()) < t_end:
            for fd, _ in ep.poll(0.05):
                s = socks[fd_index[fd]]
                while True:
                    try:
                        data, anc, _flags, _addr = s.recvmsg(4096, 64)
                    except BlockingIOError:
                        break
                    if now < t_start:
                        continue
                    for level, kind, raw in anc:
                        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                            sec, nsec = array.array("q", raw[:16])
                            stamps.append(sec + nsec * 1e-9)
                    received.append((fd_index[fd], data))
        assert sim.poll() is None, sim.stderr.read().decode() if sim.stderr else ""
    finally:
        sim.terminate()
        sim.wait(10)
        ep.close()
        for s in socks:
            s.close()
    assert len(stamps) == len(received), "no kernel timestamps on this system"
    counts = [0] * N
    rx = mavlink.MAVLink(None)
    for i, data in received:
        rx.buf, rx.buf_index = bytearray(), 0
        counts[i] += sum(m.get_type() == "ATTITUDE" for m in rx.parse_buffer(data) or [])
    return np.sort(np.array(stamps)), counts


@pytest.mark.xdist_group("flights")
@pytest.mark.parametrize("pace", [True, False], ids=["paced", "burst"])
def test_telemetry_leaves_at_each_vehicles_phase(pace: bool) -> None:
    stamps, counts = _arrivals(pace)
    rates = np.array(counts) / WINDOW_S
    want_hz = pers.PX4.default_rates_hz[pers.MSG_ATTITUDE]  # PX4's default on a UDP link
    assert np.all(np.abs(rates - want_hz) <= 0.02 * want_hz), rates  # either way
    # how many datagrams arrive within 250 us of each one (its own included): the size of the
    # bursts a ground station must queue; the median, so that a few ticks the loaded machine
    # runs late (their datagrams then leave together) do not decide it
    within = np.searchsorted(stamps, stamps + 250e-6) - np.arange(len(stamps))
    p50 = float(np.median(within))
    if pace:
        assert p50 <= 5, f"median {p50:.0f} datagrams within 250 us"
    else:
        assert p50 >= 8, f"median {p50:.0f} datagrams within 250 us"


def test_after_run_a_stepped_fleet_sends_at_the_ticks_end_again() -> None:
    base = free_udp_block(2)
    socks = []
    for i in range(2):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", base + i))
        s.setblocking(False)
        socks.append(s)

    def drain() -> int:
        n = 0
        for s in socks:
            while True:
                try:
                    s.recv(4096)
                except BlockingIOError:
                    break
                n += 1
        return n

    fleet = Fleet(FleetConfig(count=2, bind_port_base=0, remote_port_base=base))
    try:
        fleet.run(0.2)  # real time, paced
        assert drain() > 20 and not fleet.pacing and not fleet._paced
        fleet.step(25)  # 0.1 s of sim time, driven directly: sent within step()
        assert drain() >= 2 * 0.1 * pers.PX4.default_rates_hz[pers.MSG_ATTITUDE] * 0.9
    finally:
        fleet.close()
        for s in socks:
            s.close()
