"""vehiclesim's real-time loop: datagrams at their vehicles' phases, an absolute schedule (#4, #11).

The paced loop (:meth:`Fleet.run`) runs here on :class:`TestClock`, a clock this test advances:
each physics tick costs ``cost_s`` of it and each sleep exactly its length. The datagrams go over
real UDP to a socket of this test, which reads them whenever the fleet looks at the clock (the
clock does not move between two looks, so that is when they were sent). The figures are then the
same on any machine at any load:

* paced (the default), 50 PX4 vehicles, 1 ms per 4 ms tick: every datagram leaves at
  ``tick start + cost + phase (dt - cost)``, ``phase`` being the fraction of the tick at which
  its vehicle's first stream fell due (up to ``PACE_MIN_SLEEP_S`` + the sleep-overshoot estimate
  early, never late); the median number of datagrams within 250 us of one is at most 5 (uniform
  phases give ~2.7, waits under ``PACE_MIN_SLEEP_S`` group a few more); every vehicle's ATTITUDE
  keeps 100 Hz of the clock;
* ``--burst-telemetry``: all of a tick's datagrams leave together at its end (median >= 8);
* one tick that costs 30 ms: it and the next 8 ticks end after their deadlines (26, 23 .. 2 ms),
  send at once and run back to back; from then on the datagrams are at their phases again and
  1 s of sim time still ends at 1 s of the clock (the schedule did not stretch); the status
  windows report the 9 late ticks in the window that had them.

The wall-clock figures (real-time factor, late ticks, burst sizes with kernel time stamps, stream
rate errors at 10/100/300 vehicles) are in ``bench/bench_vehiclesim.py``. The end-to-end test
below runs ``python -m vehiclesim`` in real time and counts each stream against the sender's own
clock (``time_boot_ms``), which a loaded machine cannot skew: 200 frames of every vehicle,
however long they take to arrive.
"""

from __future__ import annotations

import select
import socket
import subprocess
import sys
import time
from collections.abc import Callable

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from tests.ports import free_udp_block
from vehiclesim import personality as pers
from vehiclesim.downlink import PACE_MIN_SLEEP_S
from vehiclesim.fleet import Fleet
from vehiclesim.fleetconfig import FleetConfig
from vehiclesim.realtime import CATCH_UP_MAX_S, RealTimeStatus
from vehiclesim.schedule import COLUMN, Schedule

N = 50
CostFn = Callable[[int], float]  # the clock time physics tick k (from 1) costs
ATT_HZ = pers.PX4.default_rates_hz[pers.MSG_ATTITUDE]  # PX4's default on a UDP link: 100 Hz


def test_phases_are_spread_over_the_period_for_any_fleet_size() -> None:
    for n in (3, 10, 50, 100, 1000):
        sched = Schedule(n, {30: 50.0})
        t = np.sort(sched.next_s[:, COLUMN[30]])
        gaps = np.diff(np.concatenate([t, [t[0] + 0.02]]))
        # evenly spread: the largest gap within 3x the even spacing (0.0037 i left 16 ms empty
        # at n = 50), the smallest above a third of it
        assert gaps.max() <= 3.0 * 0.02 / n, (n, gaps.max())
        assert gaps.min() >= 0.3 * 0.02 / n, (n, gaps.min())


class TestClock:
    """A clock for :meth:`Fleet.run`: a tick costs ``cost_s(tick)``, a sleep exactly its length.

    At every look at the clock it reads the sink socket and stamps what arrived with the current
    time: (clock s, sysid, MAVLink frames of the datagram).
    """

    __test__ = False  # not a pytest class

    def __init__(self, fleet: Fleet, sink: socket.socket, cost_s: CostFn) -> None:
        self.t = 1000.0
        self.fleet, self.sink, self.cost_s = fleet, sink, cost_s
        self._charged = fleet.ticks
        self.sleeps = 0
        self.received: list[tuple[float, int, list[mavlink.MAVLink_message]]] = []
        self._rx = mavlink.MAVLink(None)

    def _read(self) -> None:
        while True:
            try:
                data = self.sink.recv(65535)
            except BlockingIOError:
                return
            self._rx.buf, self._rx.buf_index = bytearray(), 0
            frames = self._rx.parse_buffer(data) or []
            self.received.append((self.t, frames[0].get_srcSystem(), frames))

    def now_s(self) -> float:
        while self._charged < self.fleet.ticks:  # the tick(s) computed since the last look
            self._charged += 1
            self.t += self.cost_s(self._charged)
        self._read()  # (a tick's burst telemetry leaves at its end)
        return self.t

    def sleep(self, seconds: float) -> None:
        self._read()
        self.sleeps += 1
        self.t += seconds


def _fly_on_test_clock(
    cost_s: CostFn,
    pace: bool = True,
    sim_s: float = 1.0,
    on_status: Callable[[RealTimeStatus], None] | None = None,
) -> tuple[Fleet, TestClock, RealTimeStatus, float]:
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    sink.bind(("127.0.0.1", 0))
    sink.setblocking(False)
    fleet = Fleet(
        FleetConfig(count=N, bind_port_base=0, remote_port_base=None, pace_telemetry=pace)
    )
    for ep in fleet.endpoints:  # every vehicle streams to the one sink (told apart by sysid)
        ep.remote = sink.getsockname()
        ep.locked_remote = True
    clock = TestClock(fleet, sink, cost_s)
    try:
        t0 = clock.now_s()
        kw = {} if on_status is None else {"on_status": on_status, "status_interval_s": 0.25}
        status = fleet.run(sim_s, clock=clock, **kw)
        clock.now_s()  # read what the last tick sent
    finally:
        fleet.close()
        sink.close()
    return fleet, clock, status, t0


def _expected_send_s(cost_s: CostFn, t0: float, sim_s: float) -> dict[tuple[int, int], float]:
    """{(tick, sysid): clock time} at which each datagram should leave when no tick is late:
    ``t0 + (k - 1) dt + cost + phase (dt - cost)``, the phase by the fleet's schedule."""
    cfg = FleetConfig(count=N)
    dt = 1.0 / cfg.physics_rate_hz
    sched = Schedule(N, dict(pers.PX4.default_rates_hz))
    out = {}
    for k in range(1, round(sim_s / dt) + 1):
        now = k * dt
        before = sched.next_s
        due = sched.due(now)
        first = np.where(due, before, np.inf).min(axis=1)
        for i in np.flatnonzero(np.isfinite(first)).tolist():
            phase = min(1.0, max(0.0, (first[i] - (now - dt)) / dt))
            c = cost_s(k)
            out[(k, cfg.sysid(i))] = t0 + (k - 1) * dt + c + phase * (dt - c)
    return out


def _tick_of(frames: list[mavlink.MAVLink_message], dt: float) -> int:
    """The physics tick whose state a datagram carries (its time_boot_ms is the tick's end; -1
    for a datagram without a time stamp)."""
    t_ms = next((m.time_boot_ms for m in frames if hasattr(m, "time_boot_ms")), None)
    return -1 if t_ms is None else round(t_ms * 1e-3 / dt)


def _within_250_us(stamps: list[float]) -> np.ndarray:
    s = np.sort(np.array(stamps))
    return np.searchsorted(s, s + 250e-6 - 1e-12) - np.arange(len(s))


def test_paced_datagrams_leave_at_their_vehicles_phases_and_streams_keep_their_rate() -> None:
    def cost(k: int) -> float:
        return 1e-3

    fleet, clock, status, t0 = _fly_on_test_clock(cost)
    dt = fleet.dt_s
    want = _expected_send_s(cost, t0, 1.0)
    got = {(_tick_of(fr, dt), sysid): t for t, sysid, fr in clock.received}
    got = {key: t for key, t in got.items() if key[0] >= 0}
    assert len(got) > 0.9 * len(want) and set(got) <= set(want)
    early = np.array([want[key] - t for key, t in got.items()])
    assert early.min() >= -1e-9  # never after its phase
    assert early.max() <= PACE_MIN_SLEEP_S + 85e-6 + 1e-9  # grouped short waits, the overshoot
    # no bursts: phases spread over the tick (was: ~20 datagrams together at each tick's end)
    assert np.median(_within_250_us([t for t, _, _ in clock.received])) <= 5
    # ... at a bounded cost: at most dt / PACE_MIN_SLEEP_S sleeps a tick, and one to its end
    assert clock.sleeps <= 250 * (dt / PACE_MIN_SLEEP_S + 1)
    # every vehicle's ATTITUDE at 100 Hz of the clock over the last 0.8 s (80 frames +- 1)
    att = np.zeros(N, dtype=int)
    for t, sysid, frames in clock.received:
        if t >= t0 + 0.2:
            att[sysid - 1] += sum(m.get_type() == "ATTITUDE" for m in frames)
    assert np.all(np.abs(att - 0.8 * ATT_HZ) <= 1), att
    assert status.late_ticks == 0 and status.ticks == 250
    assert status.factor == pytest.approx(1.0, abs=1e-9)
    assert status.datagrams == len(clock.received)


def test_burst_telemetry_sends_all_of_a_ticks_datagrams_at_its_end() -> None:
    fleet, clock, status, t0 = _fly_on_test_clock(lambda k: 1e-3, pace=False)
    dt = fleet.dt_s
    by_tick: dict[int, set[float]] = {}
    for t, _, frames in clock.received:
        by_tick.setdefault(_tick_of(frames, dt), set()).add(t)
    by_tick.pop(-1, None)
    # each tick's datagrams at one instant: its computation's end ((k - 1) dt + 1 ms)
    for k, times in by_tick.items():
        assert max(abs(t - (t0 + (k - 1) * dt + 1e-3)) for t in times) <= 1e-9, k
    assert np.median(_within_250_us([t for t, _, _ in clock.received])) >= 8
    assert status.late_ticks == 0 and status.factor == pytest.approx(1.0, abs=1e-9)


def test_a_late_tick_sends_at_once_and_the_schedule_does_not_stretch() -> None:
    def cost(k: int) -> float:
        return 30e-3 if k == 100 else 1e-3

    windows: list[RealTimeStatus] = []
    fleet, clock, status, t0 = _fly_on_test_clock(cost, on_status=windows.append)
    dt = fleet.dt_s
    # tick 100 ends 26 ms late; each of the next ticks gains 3 ms (4 ms of schedule, 1 ms of
    # work): 26, 23, ..., 2 ms late -- 9 late ticks, then tick 109 is on time again
    assert status.late_ticks == 9
    assert status.max_lag_s == pytest.approx(26e-3, abs=1e-9)
    send: dict[int, set[float]] = {}
    for t, _, frames in clock.received:
        send.setdefault(_tick_of(frames, dt), set()).add(t)
    end_100 = t0 + 99 * dt + 30e-3
    for j, k in enumerate(range(100, 109)):  # late: all at once, at the tick's end, no sleep
        assert max(abs(t - (end_100 + j * 1e-3)) for t in send[k]) <= 1e-9, k
    # on time again: at their phases, as if nothing had happened
    want = _expected_send_s(lambda k: 1e-3, t0, 1.0)
    after = [(want[(k, s)] - t) for t, s, fr in clock.received if (k := _tick_of(fr, dt)) >= 110]
    assert len(after) > 1000
    assert min(after) >= -1e-9 and max(after) <= PACE_MIN_SLEEP_S + 85e-6 + 1e-9
    # the schedule did not stretch: 1 s of sim time in 1 s of the clock
    assert status.ticks == 250 and status.wall_s == pytest.approx(1.0, abs=1e-9)
    # the status windows (every 0.25 s): the late ticks in the one that had them
    assert sum(w.ticks for w in windows) <= 250 and len(windows) == 3
    assert [w.late_ticks for w in windows] == [0, 9, 0]
    assert windows[1].max_lag_s == pytest.approx(26e-3, abs=1e-9)
    assert "late ticks" in windows[1].line() and "WARNING" not in windows[1].line()


def test_a_status_below_098_of_real_time_warns() -> None:
    slow = RealTimeStatus(5.0, 4.8, 1200, 40, 50_000, 0.3)
    assert slow.behind and "WARNING: below 0.98 of real time" in slow.line()
    assert "every stream is 4 % slow" in slow.line()
    assert not RealTimeStatus(5.0, 4.95, 1238, 0, 50_000, 0.0).behind
    assert not RealTimeStatus(1.0, 0.5, 125, 0, 0, 0.0, target=None).behind  # lockstep
    assert RealTimeStatus(1.0, 1.9, 475, 3, 0, 0.01, target=2.0).behind  # 0.95 of 2 x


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
        assert drain() > 20 and not fleet.downlink.pacing and not fleet.downlink.queued
        fleet.step(25)  # 0.1 s of sim time, driven directly: sent within step()
        assert drain() >= 2 * 0.1 * ATT_HZ * 0.9
    finally:
        fleet.close()
        for s in socks:
            s.close()


# ---------------------------------------------------------------------------------------------
# end to end: python -m vehiclesim in real time, streams counted on the sender's clock


def _attitude_times_ms(pace: bool, frames: int = 200) -> list[list[int]]:
    """The ATTITUDE time_boot_ms of each of N vehicles: ``frames`` of each (2 s of sim time at
    100 Hz) once every vehicle streams; however long that takes on this machine (at most 60 s)."""
    socks = []
    base = free_udp_block(N)
    for i in range(N):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setblocking(False)
        s.bind(("127.0.0.1", base + i))
        socks.append(s)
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
    times: list[list[int]] = [[] for _ in range(N)]
    rx = mavlink.MAVLink(None)
    try:
        deadline = time.monotonic() + 60.0
        skip_ms = None  # the first 0.5 s of sim time: start-up
        while min(len(t) for t in times) < frames:
            assert time.monotonic() < deadline, [len(t) for t in times]
            assert sim.poll() is None, sim.stderr.read().decode() if sim.stderr else ""
            for fd, _ in ep.poll(0.05):
                i = fd_index[fd]
                while True:
                    try:
                        data = socks[i].recv(4096)
                    except BlockingIOError:
                        break
                    rx.buf, rx.buf_index = bytearray(), 0
                    for m in rx.parse_buffer(data) or []:
                        if m.get_type() != "ATTITUDE":
                            continue
                        skip_ms = m.time_boot_ms + 500 if skip_ms is None else skip_ms
                        if m.time_boot_ms >= skip_ms and len(times[i]) < frames:
                            times[i].append(m.time_boot_ms)
    finally:
        sim.terminate()
        sim.wait(10)
        ep.close()
        for s in socks:
            s.close()
    return times


@pytest.mark.xdist_group("flights")
@pytest.mark.parametrize("pace", [True, False], ids=["paced", "burst"])
def test_every_vehicles_attitude_keeps_its_rate_on_the_senders_clock(pace: bool) -> None:
    for i, t_ms in enumerate(_attitude_times_ms(pace)):
        gaps = np.diff(t_ms)
        # 100 Hz on 250 Hz ticks: every 2nd or 3rd tick (8 or 12 ms, +-1 ms of rounding); a lost
        # frame or a stream off its schedule would leave a gap of 16 ms or more
        assert gaps.min() >= 7 and gaps.max() <= 13, (i, sorted(set(gaps.tolist())))
        rate_hz = (len(t_ms) - 1) / ((t_ms[-1] - t_ms[0]) * 1e-3)
        assert abs(rate_hz - ATT_HZ) <= 0.02 * ATT_HZ, (i, rate_hz)


def test_formup_sim_prints_its_status_every_interval_and_at_exit() -> None:
    argv = [sys.executable, "-m", "vehiclesim", "--count", "3", "--listen-only", "--quiet",
            "--bind-port-base", str(free_udp_block(3)), "--duration", "1", "--status-interval",
            "0.2"]  # fmt: skip
    out = subprocess.run(argv, capture_output=True, text=True, timeout=60, check=True).stdout
    lines = [x for x in out.splitlines() if x.startswith("vehiclesim") and "late ticks" in x]
    assert len(lines) >= 2 and lines[-1].startswith("vehiclesim at exit: real-time factor ")
    # the whole run: 1 s of sim time at 250 Hz; listen-only and nobody talked: no datagram
    # (and a warning after it if this machine was too busy to keep real time)
    assert " late ticks of 250 " in lines[-1] and ", 0 datagrams/s" in lines[-1]
    assert all("real-time factor" in x and "datagrams/s" in x for x in lines)


def test_a_tick_far_behind_slips_the_schedule_instead_of_sprinting() -> None:
    """A tick 496 ms late (a process starved on a loaded machine) catches up only
    ``CATCH_UP_MAX_S`` back to back; the rest of the backlog slips the schedule. Unbounded, the
    run flew the whole backlog at once: 0.5 s of sim time (1.7 s seen at start-up under load)
    in a few ms of wall time, no setpoint read in between (an offboard-loss failsafe)."""

    def cost(k: int) -> float:
        return 500e-3 if k == 100 else 1e-3

    fleet, clock, status, t0 = _fly_on_test_clock(cost)
    dt = fleet.dt_s
    # tick 100 ends 496 ms late: the schedule slips 396 ms, the next ticks catch up the 100 ms
    # left at 3 ms a tick (97, 94, ..., 1 ms late): 34 late ticks, then on time again
    assert status.max_lag_s == pytest.approx(496e-3, abs=1e-9)
    assert status.late_ticks == 1 + 33
    assert status.ticks == 250
    assert status.wall_s == pytest.approx(1.0 + 0.396, abs=1e-9)
    # after the stall, sim time ran at most CATCH_UP_MAX_S ahead of the clock's (plus one tick:
    # a paced datagram leaves up to dt - cost before its tick's deadline)
    sent = [(t, _tick_of(fr, dt)) for t, _, fr in clock.received if _tick_of(fr, dt) > 100]
    t_100 = t0 + 99 * dt + 500e-3
    ahead = [(k - 100) * dt - (t - t_100) for t, k in sent]
    assert CATCH_UP_MAX_S - 1e-9 <= max(ahead) <= CATCH_UP_MAX_S + dt - 1e-3 + 1e-9
