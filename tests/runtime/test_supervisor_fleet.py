"""The hosted vehicles' start (coordinator.runtime.vehicles.Fleet) through an injected connector.

:class:`Fleet` reaches its vehicles only through ``connect`` (a :data:`Connect`: the MAVLink link
and its autopilot profile by default). Here each vehicle's connector fails the way a real one
does, on a real Zenoh session, so :meth:`Fleet.connect_all` is proven to:

* wait for every vehicle that is a bounded wait (not ready, unreachable) and raise them together,
  one error per vehicle, naming each;
* stop at once on a failure that is not a wait (a port in use): the other connections, still
  waiting, are cancelled, and that failure is what is raised;
* raise a single failure as itself (its exit status intact).

And, over real links to vehiclesim: an agent started at connect keeps its vehicle while the
vehicle's mode gets its name (the law's mode is HEARTBEAT's custom_mode).
"""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import pytest

from coordinator.bus.session import Bus, open_bus
from coordinator.errors import EXIT_VEHICLE, VehicleError, exit_code
from coordinator.law import formation as F
from coordinator.law import topologies as G
from coordinator.law.gains import InnerLoop, LawAGains, LawBGains
from coordinator.law.outer import OuterGains
from coordinator.link.autopilot import Autopilot
from coordinator.link.flight import FlightConfig
from coordinator.link.profiles import VehicleUnreachable
from coordinator.link.readiness import NotReady
from coordinator.runtime.clock import MonotonicClock
from coordinator.runtime.origin import OriginExchange
from coordinator.runtime.plan import LawSettings, Plan
from coordinator.runtime.store import LatestStore
from coordinator.runtime.vehicles import Connect, Fleet, HostedVehicle, connect_hosted
from tests.ports import free_tcp_port

LOOPBACK = Path(__file__).resolve().parents[2] / "configs" / "zenoh" / "loopback.json5"


@pytest.fixture(scope="module")
def bus() -> Iterator[Bus]:
    b = open_bus(LOOPBACK, "fleet-test", listen=[f"tcp/127.0.0.1:{free_tcp_port()}"], connect=[])
    try:
        yield b
    finally:
        b.close()


def _fleet(bus: Bus, connect: Connect, n: int = 3) -> tuple[Fleet, list[str]]:
    ids = [str(k + 1) for k in range(n)]
    hosted = [HostedVehicle(k, ids[k], f"udpin:127.0.0.1:{40000 + k}", k + 1, FlightConfig())
              for k in range(n)]  # fmt: skip
    settings = LawSettings(kind="A", a=LawAGains(), b=LawBGains(), inner=InnerLoop(),
                           outer=OuterGains(), altitude_m=2.0)  # fmt: skip
    plan = Plan(G.cycle(n), F.line(n, 2.0), settings)
    clock = MonotonicClock()
    lines: list[str] = []
    fleet = Fleet(
        ids, hosted, plan, clock, clock, LatestStore(), bus,
        OriginExchange(bus, "test", None, clock, lines.append), lambda msg: None, lines.append,
        lambda state, detail: lines.append(detail), asyncio.Event(), connect=connect,
    )  # fmt: skip
    return fleet, lines


async def test_every_vehicle_not_ready_is_waited_for_and_named(bus: Bus) -> None:
    finished: list[str] = []

    async def connect(h: HostedVehicle) -> Autopilot:
        await asyncio.sleep(0.02 * (h.index + 1))  # each fails in its own time
        finished.append(h.vehicle_id)
        if h.index == 1:
            raise VehicleUnreachable(f"vehicle {h.vehicle_id}: no HEARTBEAT within 15 s")
        raise NotReady(f"vehicle {h.vehicle_id}", 90.0, ["EKF origin"])

    fleet, _ = _fleet(bus, connect)
    with pytest.raises(ExceptionGroup) as info:
        await fleet.connect_all()
    assert finished == ["1", "2", "3"]  # none cut short by the first failure
    messages = sorted(str(e) for e in info.value.exceptions)
    assert messages == [
        "vehicle 1: not ready within 90 s: no EKF origin",
        "vehicle 2: no HEARTBEAT within 15 s",
        "vehicle 3: not ready within 90 s: no EKF origin",
    ]
    assert fleet.autopilots == {}


async def test_a_port_in_use_stops_the_start_and_cancels_the_others(bus: Bus) -> None:
    cancelled: list[str] = []

    async def connect(h: HostedVehicle) -> Autopilot:
        if h.index == 1:
            await asyncio.sleep(0.02)
            raise VehicleError(f"vehicle {h.vehicle_id}: {h.connection}: port in use")
        try:
            await asyncio.sleep(3600.0)  # waiting for a heartbeat that the test never sends
        except asyncio.CancelledError:
            cancelled.append(h.vehicle_id)
            raise
        raise AssertionError("not cancelled")

    fleet, _ = _fleet(bus, connect)
    with pytest.raises(VehicleError) as info:
        await asyncio.wait_for(fleet.connect_all(), 30.0)
    assert str(info.value) == "vehicle 2: udpin:127.0.0.1:40001: port in use"
    assert exit_code(info.value) == EXIT_VEHICLE
    assert sorted(cancelled) == ["1", "3"]


async def test_one_vehicle_not_ready_is_raised_as_itself(bus: Bus) -> None:
    async def connect(h: HostedVehicle) -> Autopilot:
        if h.index == 2:
            raise NotReady(f"vehicle {h.vehicle_id}", 60.0, ["position estimate", "GPS fix"])
        await asyncio.sleep(3600.0)
        raise AssertionError("not cancelled")

    fleet, _ = _fleet(bus, connect, n=3)
    fleet.hosted = fleet.hosted[2:]  # only vehicle 3 is hosted here
    with pytest.raises(NotReady) as info:
        await fleet.connect_all()
    assert str(info.value) == "vehicle 3: not ready within 60 s: no position estimate; no GPS fix"
    assert exit_code(info.value) == EXIT_VEHICLE


async def test_an_agent_started_at_connect_keeps_its_vehicle_while_the_mode_gets_its_name(
    bus: Bus,
) -> None:
    """A vehicle's first HEARTBEATs may be decoded before its profile's mode names are installed
    (the mode reads ``50593792``, then ``AUTO.LOITER``: one mode). An agent started then, on
    the ground (as bench_coordinator's parked swarm does), keeps its vehicle: the law's mode is
    told by HEARTBEAT's custom_mode, not by its name (the agent used to be stopped within a
    second as "the autopilot left 50593792 for AUTO.LOITER on its own")."""
    from tests.integration.conftest import run_vehiclesim

    with run_vehiclesim(2) as sim:
        fleet, lines = _fleet(bus, connect_hosted, n=2)
        fleet.hosted = [
            replace(h, connection=f"udpin:127.0.0.1:{sim.remote_base + h.index}")
            for h in fleet.hosted
        ]
        await asyncio.wait_for(fleet.connect_all(), 30.0)
        fleet.start_agent(0)
        first_mode = fleet.law_modes[0]
        names = set()
        try:
            # watch, as the supervisor's loop does, until the mode has its name (HEARTBEAT is
            # 1 Hz) and a second more: a deadline, not a timing
            loop = asyncio.get_running_loop()
            t_named, deadline = None, loop.time() + 15.0
            while loop.time() < deadline and (t_named is None or loop.time() < t_named + 1.0):
                fleet.watch_modes()
                names.add(fleet.autopilots[0].link.state.mode)
                if t_named is None and "AUTO.LOITER" in names:
                    t_named = loop.time()
                await asyncio.sleep(0.05)
            assert fleet.flying(0), lines
            assert not fleet.left and fleet.law_modes[0] == first_mode, lines
            assert "AUTO.LOITER" in names
        finally:
            fleet.stop.set()
            await fleet.stop_agent(0)
            for ap in fleet.autopilots.values():
                await ap.link.close()
