"""The vehicles' time base (coordinator/runtime/vehicleclock.py): the runtime clock follows the
vehicles' telemetry stamps (time_boot_ms), not the wall clock; a wall clock is injected so every
case is exact."""

from __future__ import annotations

import asyncio
import itertools

import pytest

from coordinator.runtime.clock import Ticker, sleep_for
from coordinator.runtime.vehicleclock import SHARE_S, STALE_S, VehicleClock


class Wall:
    """An injected monotonic wall clock."""

    def __init__(self, t_s: float = 100.0) -> None:
        self.t = t_s

    def __call__(self) -> float:
        return self.t


def test_before_any_vehicle_the_clock_follows_the_wall() -> None:
    wall = Wall(100.0)
    c = VehicleClock(wall=wall)
    assert c.now_s() == 100.0
    wall.t = 101.5
    assert c.now_s() == 101.5


def test_a_vehicle_on_a_slow_clock_sets_the_time_not_the_wall() -> None:
    """Offset fixed at first contact (mapped = the clock's now then); afterwards the clock moves
    by the vehicle's milliseconds only: a lockstep SITL at 0.5x real time gives 1 s of clock per
    2 s of wall, a vehicle running ahead 2 s per 1 s."""
    wall = Wall(100.0)
    c = VehicleClock(wall=wall)
    stamp = c.stamper("v1")
    assert stamp(5000, wall()) == 100.0  # first contact
    for k in range(1, 51):  # 50 telemetry periods of 20 ms sent over 2 s of wall time
        wall.t = 100.0 + 0.04 * k
        assert stamp(5000 + 20 * k, wall()) == pytest.approx(100.0 + 0.02 * k, abs=1e-9)
    assert c.now_s() == pytest.approx(101.0, abs=1e-9) and wall() == pytest.approx(102.0)


def test_the_swarm_clock_is_the_slowest_live_vehicle_and_one_simulator_shares_one_offset() -> None:
    """Two vehicles of one simulator whose first datagrams arrive 12 ms of its time apart map to
    the same instants (SHARE_S); the clock is the lesser of their newest stamps."""
    wall = Wall(10.0)
    c = VehicleClock(wall=wall)
    a, b = c.stamper("a"), c.stamper("b")
    a(1000, wall())
    wall.t += 0.001
    b(1012, wall())  # within SHARE_S of a's mapping: takes a's offset
    assert SHARE_S > 0.012
    assert c.sources["a"].offset_s == c.sources["b"].offset_s
    a(1040, wall())
    assert c.now_s() == pytest.approx(10.0 + 0.012)  # b (1012) is the slowest
    b(1040, wall())
    assert c.now_s() == pytest.approx(10.04)


def test_a_vehicle_gone_silent_stops_holding_the_clock_and_rejoins_at_its_time() -> None:
    wall = Wall(0.0)
    c = VehicleClock(wall=wall)
    a, b = c.stamper("a"), c.stamper("b")
    a(0, 0.0)
    b(0, 0.0)
    for k in range(1, 11):  # b falls silent after 20 ms; a goes on
        wall.t = 0.02 * k
        a(20 * k, wall())
        if k == 1:
            b(20, wall())
    assert c.now_s() == pytest.approx(0.02)  # held by b within STALE_S of wall time
    for k in range(11, 41):  # a goes on past b's STALE_S of silence
        wall.t = 0.02 * k
        a(20 * k, wall())
    assert wall() - 0.02 > STALE_S
    assert c.now_s() == pytest.approx(0.8)  # b no longer live: a alone
    # b answers again with its own time moved on 5 s: it is re-anchored at the clock's now
    b(5020, wall())
    assert c.reanchors == 1
    assert c.sources["b"].mapped_s == pytest.approx(0.8)
    before = c.now_s()
    a(820, wall())
    assert c.now_s() >= before  # monotonic


def test_a_ground_station_starved_past_stale_s_loses_no_vehicle_time() -> None:
    """Every vehicle silent for 2 s of wall time (the ground station got no CPU, or a simulator
    in step with it waited), then the next instant of their own clocks: they keep their
    mappings and the clock moves by exactly that 20 ms (before: each was re-anchored at the
    clock's now, and the 20 ms were lost from the mission's time). One that comes back behind
    the clock (paused meanwhile) is still re-anchored."""
    wall = Wall(0.0)
    c = VehicleClock(wall=wall)
    a, b = c.stamper("a"), c.stamper("b")
    for k in range(5):
        wall.t = 0.02 * k
        a(1000 + 20 * k, wall())
        b(3000 + 20 * k, wall())
    assert c.now_s() == pytest.approx(0.08)
    wall.t = 0.08 + 4 * STALE_S
    a(1100, wall())
    b(3100, wall())
    assert c.reanchors == 0
    assert c.now_s() == pytest.approx(0.10)
    assert c.sources["a"].mapped_s == pytest.approx(0.10) == c.sources["b"].mapped_s
    # a goes on; b is paused (its clock does not move) past STALE_S, then answers behind
    for k in range(1, 40):
        wall.t += 0.02
        a(1100 + 20 * k, wall())
    b(3120, wall())
    assert c.reanchors == 1
    assert c.sources["b"].mapped_s == pytest.approx(c.now_s())


async def test_sleep_until_wakes_when_telemetry_passes_the_deadline() -> None:
    """A sleeper wakes on the telemetry that reaches its deadline, not on the wall clock; a
    Ticker on it ticks once per 20 ms of vehicle time."""
    wall = Wall(0.0)
    c = VehicleClock(wall=wall)
    stamp = c.stamper("v")
    stamp(0, 0.0)
    woke = asyncio.ensure_future(c.sleep_until(0.05))
    await asyncio.sleep(0)
    for ms in (20, 40):
        stamp(ms, wall())
        await asyncio.sleep(0)
        assert not woke.done()
    wall.t = 50.0  # wall time does not wake it (the vehicle time is what counts): re-stamped
    stamp(40, 0.001)
    await asyncio.sleep(0)
    assert not woke.done()
    stamp(60, 0.002)
    await asyncio.wait_for(woke, 1.0)
    # step durations on the clock
    done = asyncio.ensure_future(sleep_for(c, 0.1))
    for ms in range(80, 180, 20):
        await asyncio.sleep(0)
        assert not done.done(), ms
        stamp(ms, 0.003)
    await asyncio.wait_for(done, 1.0)
    t = Ticker(50.0, c)
    ticks = []
    for ms in range(180, 280, 20):
        task = asyncio.ensure_future(t.wait())
        await asyncio.sleep(0)
        stamp(ms, 0.004)
        ticks.append(await asyncio.wait_for(task, 1.0))
    assert [round(b - a, 6) for a, b in itertools.pairwise(ticks)] == [0.02] * 4
    assert t.missed == 0
