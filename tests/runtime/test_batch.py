"""The shared plan numbers and the one-task agent group (coordinator.runtime.batch).

* :func:`derived` gives :meth:`Plan.slots_m` and the weights bit for bit (before, during and
  after a formation transition, after a leader change), computed once per plan version.
* :class:`AgentGroup` on a :class:`ManualClock`: real agents over one store, each stepped exactly
  once per period from one task (10 periods -> 10 cycles and 10 wake-ups); a stop event ends
  every ``fly``; an agent whose step raises ends its own ``fly`` with that error while the others
  fly on; a cancelled ``fly`` leaves the group.
* Phase lock: three vehicles whose telemetry arrives at 3, 8, 13 ms into each period (ATTITUDE
  4 ms before LOCAL_POSITION_NED) settle at PHASE_MARGIN_S latency each, 50 cycles a second,
  no interval outside [T/2, 3T/2].
* 100 vehicles: 1400 leader steps of a 100-vehicle cycle (the centroid of 99 states), and as
  many follower steps, compute the plan's weights and tree once (recomputing them each step made
  a step cost ~5 ms; the step costs are timed in bench/bench_coordinator.py); a stale vehicle
  removes the leader's pull.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest

from coordinator.bus.codec import SetpointMsg, VehicleStateMsg, encode
from coordinator.law import formation as F
from coordinator.law import topologies as G
from coordinator.law.gains import InnerLoop, LawAGains, LawBGains
from coordinator.law.graph import Graph
from coordinator.law.outer import OuterGains
from coordinator.law.reference import Constant
from coordinator.link.translate import VehicleState
from coordinator.runtime.agent import Agent, LawSettings, VehicleIO
from coordinator.runtime.batch import PHASE_DEADBAND_S, PHASE_MARGIN_S, AgentGroup, derived
from coordinator.runtime.clock import ManualClock
from coordinator.runtime.plan import Plan
from coordinator.runtime.store import LatestStore


def _settings(kind: str = "A") -> LawSettings:
    return LawSettings(kind, LawAGains(), LawBGains(), InnerLoop(), OuterGains(), 1.0)


def test_derived_slots_equal_the_plan_bit_for_bit_through_a_transition() -> None:
    g = G.random_connected(6, np.random.default_rng(5), p_extra=0.3, directed=True)
    plan = Plan(g, F.polygon(6, 2.0), _settings())
    d0 = derived(plan)
    assert derived(plan) is d0  # once per version
    np.testing.assert_array_equal(d0.slots_m(0.0), plan.slots_m(0.0))
    np.testing.assert_array_equal(d0.weights, plan.weights())
    assert d0.parent == tuple(g.parent_tree())
    plan.set_formation(F.grid(6, 3.0), now_s=10.0, transition_s=4.0)
    d1 = derived(plan)
    assert d1 is not d0 and d1.version == plan.version
    for t in (9.0, 10.0, 11.3, 13.99, 14.0, 20.0):
        np.testing.assert_array_equal(d1.slots_m(t), plan.slots_m(t))
        assert d1.slots_list(t) == plan.slots_m(t).tolist()
    # mid-transition the slots really move (the test above could not pass by accident)
    assert np.abs(d1.slots_m(12.0) - d1.slots_m(10.0)).max() > 0.1
    plan.set_leader(3)
    np.testing.assert_array_equal(derived(plan).weights, plan.weights())
    assert derived(plan).parent == tuple(plan.graph.parent_tree())


def _state(k: int, t_s: float) -> VehicleState:
    return VehicleState(
        system_id=k + 1,
        pos_ned_m=(2.0 * k + 0.1, 0.2, -1.0),
        vel_ned_mps=(0.0, 0.1, 0.0),
        euler_rad=(0.0, 0.0, 0.3),
        t_position_s=t_s,
        t_attitude_s=t_s,
    )


async def _spin(turns: int = 5) -> None:
    for _ in range(turns):
        await asyncio.sleep(0)


async def test_group_steps_every_agent_once_per_tick_and_stops() -> None:
    n = 4
    clock = ManualClock(50.0)
    ids = [str(k + 1) for k in range(n)]
    store: LatestStore[str, VehicleStateMsg] = LatestStore()
    plan = Plan(G.cycle(n), F.line(n, 2.0), _settings(), Constant(np.zeros(2)).sample, 50.0)
    sent: dict[int, int] = {k: 0 for k in range(n)}

    def sink(k: int) -> Callable[[tuple[float, float, float, float], float], None]:
        def send(q: tuple[float, float, float, float], thrust: float) -> None:
            if k == 2 and sent[k] == 3:
                raise RuntimeError("link gone")
            sent[k] += 1

        return send

    agents = [
        Agent(
            k,
            ids,
            plan,
            VehicleIO(lambda k=k: _state(k, clock.now_s()), sink(k)),
            store,
            clock,
            lambda m: store.put(m.vehicle_id, m, clock.now_s()),
            lambda sp: None,
        )
        for k in range(n)
    ]
    group = AgentGroup(50.0, clock, phase_lock=False)
    stop = asyncio.Event()
    tasks = [asyncio.create_task(group.fly(a, stop)) for a in agents]
    await _spin()  # the flights register, the group's task starts its schedule
    assert len(group) == n
    ticks = 10
    for _ in range(ticks):
        clock.advance(0.02)
        await _spin()
    # agent 2's fourth send raised: its fly ended with that error; the others flew every tick
    assert tasks[2].done() and isinstance(tasks[2].exception(), RuntimeError)
    assert 2 not in group
    assert [sent[k] for k in (0, 1, 3)] == [ticks] * 3
    assert [agents[k].stats.cycles for k in (0, 1, 3)] == [ticks] * 3
    assert sent[2] == 3 and agents[2].stats.cycles == 3
    assert all(len(a.stats.lateness_s) == a.stats.cycles + (a.index == 2) for a in agents)
    assert group.missed == 0 and group.wakeups == ticks  # one wake-up per period for all
    stop.set()
    await asyncio.wait_for(asyncio.gather(*tasks, return_exceptions=True), 1.0)
    assert len(group) == 0 and all(t.done() for t in tasks)
    clock.advance(0.02)
    await asyncio.sleep(0)
    assert [a.stats.cycles for a in agents] == [ticks, ticks, 3, ticks]  # nothing after stop


async def test_group_cancelled_fly_removes_the_agent() -> None:
    clock = ManualClock(0.0)
    ids = ["1", "2"]
    store: LatestStore[str, VehicleStateMsg] = LatestStore()
    plan = Plan(G.chain(2), F.line(2, 2.0), _settings("B"))
    agents = [
        Agent(
            k,
            ids,
            plan,
            VehicleIO(lambda k=k: _state(k, clock.now_s()), lambda q, t: None),
            store,
            clock,
            lambda m: store.put(m.vehicle_id, m, clock.now_s()),
            lambda sp: None,
        )
        for k in range(2)
    ]
    group = AgentGroup(50.0, clock)
    t0, t1 = (asyncio.create_task(group.fly(a)) for a in agents)
    await _spin()
    clock.advance(0.02)
    await _spin()
    t0.cancel()
    with pytest.raises(asyncio.CancelledError):
        await t0
    assert 0 not in group and 1 in group
    for _ in range(3):
        clock.advance(0.02)
        await _spin()
    assert agents[0].stats.cycles == 1 and agents[1].stats.cycles == 4
    # law B follower read its parent's published xi_dot (the leader's, from the store)
    assert store.get("1") is not None
    t1.cancel()
    with pytest.raises(asyncio.CancelledError):
        await t1


@pytest.mark.parametrize("leader", [False, True], ids=["follower", "leader"])
def test_agent_steps_at_100_vehicles_derive_the_plan_once(
    leader: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A step reads the plan's weights and tree from :func:`derived`: 1400 steps of a 100-vehicle
    cycle compute them once (recomputing them each step made a step cost ~5 ms). The step's cost
    itself is timed in bench/bench_coordinator.py (Agent.step, follower and leader of 100)."""
    calls = {"centroid_weights": 0, "parent_tree": 0}
    for name in calls:
        real = getattr(Graph, name)

        def counted(self: Graph, _real=real, _name=name) -> object:
            calls[_name] += 1
            return _real(self)

        monkeypatch.setattr(Graph, name, counted)
    n = 100
    clock = ManualClock(1000.0)
    now = clock.now_s()
    ids = [str(k + 1) for k in range(n)]
    store: LatestStore[str, VehicleStateMsg] = LatestStore()
    for k, vid in enumerate(ids):
        msg = VehicleStateMsg(vid, 1, now, (2.0 * k, 0.0, -1.0), (0.0,) * 3, (0.0,) * 3)
        store.put(vid, msg, now + 3600.0)  # never stale here
    plan = Plan(G.cycle(n), F.grid(n, 2.0), _settings(), Constant(np.zeros(2)).sample, now)
    own = _state(0, now)
    out: list[SetpointMsg] = []
    agent = Agent(
        0 if leader else 1, ids, plan, VehicleIO(lambda: own, lambda q, t: None), store, clock,
        encode, out.append,
    )  # fmt: skip
    agent.step(clock.now_s())  # derives the plan once
    before = dict(calls)
    assert before["centroid_weights"] >= 1
    for _ in range(1400):
        clock.advance(0.02)
        agent.step(clock.now_s())
    assert calls == before  # nothing of the plan recomputed by a step
    assert len(out) == 1 + 1400
    if leader:  # the centroid of all 100 was formed: the leader's pull is non-zero
        assert abs(out[-1].leader_u_mps2[0]) > 0.01
        # one vehicle's state goes stale: no centroid, so no pull (the leader holds consensus)
        e = store.get("57")
        assert e is not None
        store.put("57", e.value, clock.now_s() - 10.0)
        agent.step(clock.now_s())
        assert out[-1].leader_u_mps2 == (0.0, 0.0)


async def test_group_phase_locks_each_agent_to_its_telemetry_and_keeps_the_rate() -> None:
    """Agent k's telemetry arrives at 3 + 5 k ms into every 20 ms period, its ATTITUDE 4 ms
    before its LOCAL_POSITION_NED; the group starts at phase 0 (latencies of several ms) and each
    agent must settle at PHASE_MARGIN_S after its own newest arrival, 50 cycles a second each,
    no interval outside [T/2, 3T/2]."""
    period = 0.02
    clock = ManualClock(0.0)
    n = 3
    ids = [str(k + 1) for k in range(n)]
    store: LatestStore[str, VehicleStateMsg] = LatestStore()
    plan = Plan(G.cycle(n), F.line(n, 2.0), _settings())

    def arrived(phase: float) -> float:  # the newest arrival of a stream at ``phase``
        return math.floor((clock.now_s() - phase) / period) * period + phase

    def state(k: int) -> VehicleState:
        p_pos = 0.003 + 0.005 * k
        return replace(
            _state(k, 0.0), t_position_s=arrived(p_pos), t_attitude_s=arrived(p_pos - 0.004)
        )

    steps: dict[int, list[float]] = {k: [] for k in range(n)}

    def sink(k: int) -> Callable[[tuple[float, float, float, float], float], None]:
        return lambda q, t: steps[k].append(clock.now_s())

    agents = [
        Agent(
            k, ids, plan, VehicleIO(lambda k=k: state(k), sink(k)), store, clock,
            lambda m: store.put(m.vehicle_id, m, clock.now_s()), lambda sp: None,
        )
        for k in range(n)
    ]  # fmt: skip
    group = AgentGroup(50.0, clock)
    stop = asyncio.Event()
    tasks = [asyncio.create_task(group.fly(a, stop)) for a in agents]
    await _spin()
    dt, duration = 0.00025, 4.0
    for _ in range(round(duration / dt)):
        clock.advance(dt)
        await _spin(2)
    stop.set()
    await asyncio.gather(*tasks)
    assert max(a.stats.latency_s[0] for a in agents) > 0.005  # before the lock: the wait
    for k, a in enumerate(agents):
        lat = list(a.stats.latency_s)
        assert all(abs(x - PHASE_MARGIN_S) < PHASE_DEADBAND_S + dt + 1e-9 for x in lat[-50:]), k
        assert abs(len(steps[k]) - duration / period) <= 1
        gaps = np.diff(steps[k])
        assert gaps.min() >= period / 2 - dt and gaps.max() <= 1.5 * period + dt
    assert group.shifts >= n and group.missed == 0


class _Vehicle:
    """A vehicle's telemetry as the link presents it: ``times()``, ``state()``, and the
    ``watch`` callback run after each "datagram" (here: both streams in one, at ``phase`` into
    every period, with a seeded jitter, and a fraction ``drop`` of the datagrams lost)."""

    def __init__(self, k: int, phase_s: float, jitter_s: float, drop: float, seed: int) -> None:
        self.k, self.phase_s, self.jitter_s, self.drop = k, phase_s, jitter_s, drop
        self.rng = np.random.default_rng(seed)
        self.t_rx = math.nan
        self.callback: Callable[[], None] | None = None
        self.next_s = phase_s
        self.sent = 0
        self.arrivals: list[float] = []

    def times(self) -> tuple[float, float]:
        return (self.t_rx, self.t_rx)

    def state(self) -> VehicleState:
        return replace(_state(self.k, 0.0), t_position_s=self.t_rx, t_attitude_s=self.t_rx)

    def watch(self, callback: Callable[[], None] | None) -> None:
        self.callback = callback

    def poll(self, now_s: float, period_s: float) -> None:
        """Deliver the datagram due by ``now_s`` (at most one per call)."""
        if now_s < self.next_s:
            return
        self.next_s = (round((self.next_s - self.phase_s) / period_s) + 1) * period_s
        self.next_s += self.phase_s + float(self.rng.uniform(-self.jitter_s, self.jitter_s))
        if self.rng.random() < self.drop:
            return
        self.t_rx = now_s
        self.arrivals.append(now_s)
        if self.callback is not None:
            self.callback()


async def _stream(
    vehicles: list[_Vehicle], clock: ManualClock, duration_s: float, period_s: float, dt_s: float
) -> None:
    """Advance the clock by ``dt_s`` steps for ``duration_s``, the vehicles sending as due and
    the loop running (flushes, the timer) after each step."""
    for _ in range(round(duration_s / dt_s)):
        clock.advance(dt_s)
        for v in vehicles:
            v.poll(clock.now_s(), period_s)
        await _spin(2)


async def _fly_watched(
    vehicles: list[_Vehicle],
    sinks: list[Callable[[tuple[float, float, float, float], float], None]],
    plan: Plan,
    ids: list[str],
    store: LatestStore[str, VehicleStateMsg],
    clock: ManualClock,
) -> tuple[list[Agent], AgentGroup, asyncio.Event, list[asyncio.Task[None]]]:
    """One agent per vehicle over its telemetry (times and watch), all flying in one group."""
    agents = [
        Agent(
            k, ids, plan, VehicleIO(v.state, sink, times=v.times, watch=v.watch), store, clock,
            lambda m: store.put(m.vehicle_id, m, clock.now_s()), lambda sp: None,
        )
        for k, (v, sink) in enumerate(zip(vehicles, sinks, strict=True))
    ]  # fmt: skip
    group = AgentGroup(50.0, clock)
    stop = asyncio.Event()
    tasks = [asyncio.create_task(group.fly(a, stop)) for a in agents]
    await _spin()
    return agents, group, stop, tasks


async def test_group_steps_on_telemetry_with_the_timer_as_fallback() -> None:
    """Three vehicles stream at 50 Hz at 3, 8, 13 ms into the period with +-1.5 ms of jitter;
    vehicle 3 loses 20 % of its datagrams. Once phase-locked, a cycle whose telemetry arrived runs
    at the arrival itself (latency below the 0.25 ms time step of this test, against the
    PHASE_MARGIN_S = 4 ms of a timer-only group), a lost datagram's cycle runs on the timer, and
    every agent keeps exactly 50 cycles a second, never two in one period."""
    period, dt, duration = 0.02, 0.00025, 4.0
    clock = ManualClock(0.0)
    n = 3
    ids = [str(k + 1) for k in range(n)]
    store: LatestStore[str, VehicleStateMsg] = LatestStore()
    plan = Plan(G.cycle(n), F.line(n, 2.0), _settings())
    vehicles = [
        _Vehicle(k, 0.003 + 0.005 * k, 0.0015, 0.2 if k == 2 else 0.0, seed=k) for k in range(n)
    ]
    steps: dict[int, list[float]] = {k: [] for k in range(n)}

    def sink(k: int) -> Callable[[tuple[float, float, float, float], float], None]:
        return lambda q, t: steps[k].append(clock.now_s())

    agents, group, stop, tasks = await _fly_watched(vehicles, [sink(k) for k in range(n)],
                                                    plan, ids, store, clock)  # fmt: skip
    assert all(v.callback is not None for v in vehicles)  # the group watches every link
    await _stream(vehicles, clock, duration, period, dt)
    stop.set()
    await asyncio.gather(*tasks)
    assert all(v.callback is None for v in vehicles)  # unwatched when the flight ends
    for k, a in enumerate(agents):
        assert abs(len(steps[k]) - duration / period) <= 1, k
        gaps = np.diff(steps[k][-100:])  # locked: one step per period, on the jittered arrival
        assert gaps.min() >= period - group.early_s - dt and gaps.max() <= 1.5 * period + dt, k
        lat = np.array(list(a.stats.latency_s)[-100:])
        if k < 2:  # every datagram arrives: every locked cycle runs at its arrival
            assert np.percentile(lat, 99) <= dt + 1e-9, (k, np.percentile(lat, 99))
        else:  # lost datagrams: those cycles run on the timer, on the previous telemetry
            assert (lat <= dt + 1e-9).mean() > 0.7
            assert lat.max() > period
    assert group.event_steps > 0.85 * sum(len(s) for s in steps.values())
    assert group.timer_steps >= 0.1 * len(steps[2])  # ~20 % of vehicle 3's cycles
    assert group.missed == 0


async def test_an_agent_whose_vehicle_already_streams_is_locked_from_its_first_cycle() -> None:
    """Vehicles streaming before their agents join: every cycle from the first runs on its
    telemetry (no timer step, latency below the test's time step), where an agent started on an
    arbitrary phase would spend its first cycles on the timer until the phase lock moved it."""
    period, dt = 0.02, 0.00025
    clock = ManualClock(0.0)
    n = 3
    ids = [str(k + 1) for k in range(n)]
    store: LatestStore[str, VehicleStateMsg] = LatestStore()
    plan = Plan(G.cycle(n), F.line(n, 2.0), _settings())
    vehicles = [_Vehicle(k, 0.0015 + 0.007 * k, 0.0, 0.0, seed=k) for k in range(n)]
    await _stream(vehicles, clock, 0.1, period, dt)  # 100 ms of telemetry before the agents
    agents, group, stop, tasks = await _fly_watched(vehicles, [lambda q, t: None] * n, plan, ids,
                                                    store, clock)  # fmt: skip
    await _stream(vehicles, clock, 0.5, period, dt)
    stop.set()
    await asyncio.gather(*tasks)
    assert group.timer_steps == 0 and group.event_steps >= n * 24
    for a in agents:
        assert max(a.stats.latency_s) <= dt + 1e-9
