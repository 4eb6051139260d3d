"""The link against vehiclesim as a subprocess (the MAVLink wire is the only contract)."""

from __future__ import annotations

import asyncio
import contextlib
import subprocess
import sys
from collections.abc import Callable, Iterator

import pytest

from coordinator.law.geodesy import Geodetic, SwarmFrame
from coordinator.link.flight import AttitudeTarget, FlightConfig
from coordinator.link.linkconfig import LinkConfig
from coordinator.link.profiles import ArduPilotAutopilot, Px4Autopilot, autopilot_for
from coordinator.link.vehicle import VehicleLink
from tests.ports import free_udp_block
from vehiclesim.fleetconfig import PX4_HOME

# real-time flights share one xdist worker, one file after the other (CPU: 2 cores)
# no xdist group (issue 11: the suite stays short): independent tests, one vehicle or swarm each;
# xdist spreads them over both workers (a group keeps a shared fixture's tests on one worker)
pytestmark = [pytest.mark.integration]
STARTUP_S = 30.0  # the longest a vehiclesim may take to send its first HEARTBEAT
# the longest one step (a command, a mode change, a parameter) may take: PX4's heartbeat is
# 1 Hz of vehicle time, 2-3 s of wall clock when vehiclesim runs at half real time under load;
# these tests prove what the vehicle does, not how soon (the product's 3 s is its own setting)
STEP_S = 20.0
FLIGHT = FlightConfig(hover_thrust=0.4, mode_timeout_s=STEP_S)


@contextlib.contextmanager
def vehiclesim(autopilot: str, count: int, *extra: str) -> Iterator[int]:
    base = free_udp_block(count)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "vehiclesim",
            *extra,
            "--count",
            str(count),
            "--autopilot",
            autopilot,
            "--bind-host",
            "127.0.0.1",
            "--bind-port-base",
            str(base),
            "--listen-only",
            "--hover-thrust",
            "0.4",
            *(["--param", "ARMING_CHECK=0"] if autopilot == "ardupilot" else []),
            "--quiet",
        ],
    )
    try:
        yield base
    finally:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()


async def _links(base: int, count: int) -> list[VehicleLink]:
    links = [VehicleLink(f"udpout:127.0.0.1:{base + i}", LinkConfig()) for i in range(count)]
    await _connect(links)
    return links


async def _connect(links: list[VehicleLink]) -> None:
    """Wait for every vehicle's first HEARTBEAT: a vehiclesim process starting on a loaded
    machine (imports, sockets) may take many seconds, which is not what these tests prove."""
    await asyncio.wait_for(asyncio.gather(*(lk.connect(STARTUP_S) for lk in links)), STARTUP_S + 2)


async def _until(pred: Callable[[], bool]) -> None:
    while not pred():
        await asyncio.sleep(0.01)


async def _heartbeats(link: VehicleLink, n: int) -> None:
    """Wait until ``link`` has received ``n`` more HEARTBEATs of its vehicle (generous timeout)."""
    n0 = link.message_counts().get("HEARTBEAT", 0)
    while link.message_counts().get("HEARTBEAT", 0) < n0 + n:
        await asyncio.sleep(0.01)


async def _vehicle_time_passes(
    links: list[VehicleLink], start: list[tuple[dict[str, int], int]], dt_ms: int
) -> None:
    """Return once every link's vehicle clock (its newest ATTITUDE's time_boot_ms) has moved
    ``dt_ms`` past its reading in ``start`` (polled every 2 ms of the loop)."""
    while any(
        lk.tracker.time_boot_ms() - t0 < dt_ms for lk, (_, t0) in zip(links, start, strict=True)
    ):
        await asyncio.sleep(0.002)


@pytest.mark.timeout(90)
async def test_px4_personality_streams_at_50_hz_and_flies_the_offboard_choreography() -> None:
    with vehiclesim("px4", 2) as base:
        links = await _links(base, 2)
        aps = [autopilot_for(lk, FLIGHT) for lk in links]
        try:
            assert all(isinstance(a, Px4Autopilot) for a in aps)
            assert sorted(lk.target_system for lk in links) == [1, 2]
            for a in aps:
                await asyncio.wait_for(a.request_streams(50.0), STEP_S)
            # counted against the sender's own clock (ATTITUDE's time_boot_ms): 2 s of vehicle
            # time, however slowly vehiclesim runs on a loaded machine
            c0 = [(lk.message_counts(), lk.tracker.time_boot_ms()) for lk in links]
            f0 = [(lk.codec.counters.fast_frames_in, lk.codec.counters.frames_in) for lk in links]
            await asyncio.wait_for(_vehicle_time_passes(links, c0, 2000), 30.0)
            for lk, (c, t0_ms), (fast0, all0) in zip(links, c0, f0, strict=True):
                c1, t1_ms = lk.message_counts(), lk.tracker.time_boot_ms()
                dt_s = (t1_ms - t0_ms) / 1000.0
                assert dt_s >= 2.0, dt_s  # (the rates divide by the span counted)
                rates = {t: (c1.get(t, 0) - c.get(t, 0)) / dt_s for t in c1}
                for t in ("ATTITUDE", "LOCAL_POSITION_NED"):
                    assert 48.0 <= rates[t] <= 52.0, (t, rates[t])  # PX4's ATTITUDE was 100 Hz
                assert 4.0 <= rates["EXTENDED_SYS_STATE"] <= 6.0, rates
                assert 1.5 <= rates["SYS_STATUS"] <= 2.5, rates
                assert 0.5 <= rates["HEARTBEAT"] <= 1.5, rates
                for t in ("ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT", "ATTITUDE_TARGET"):
                    assert rates.get(t, 0.0) <= 0.5, (t, rates)  # off (were 50, 50, 10 Hz)
                assert sum(rates.values()) <= 112.0, rates  # was ~220 msg/s with the defaults
                assert lk.health().bad_data == 0
                fast = lk.codec.counters.fast_frames_in - fast0
                assert fast >= 0.9 * (lk.codec.counters.frames_in - all0)  # the frame walk
            a = aps[0]
            await asyncio.wait_for(a.prepare_offboard(AttitudeTarget(thrust_norm=0.0)), STEP_S)
            assert a.link.state.mode == "OFFBOARD"
            await asyncio.wait_for(a.arm(), STEP_S)
            assert a.link.state.armed
            z = await asyncio.wait_for(a.takeoff(1.0, climb_rate_mps=1.0, timeout_s=40.0), 45.0)
            assert abs(z - 1.0) < 0.15
            await asyncio.wait_for(a.land(), STEP_S)
            assert a.link.state.mode == "AUTO.LAND"
        finally:
            for a in aps:
                await a.close()


@pytest.mark.timeout(90)
async def test_ardupilot_personality_enters_guided_nogps_with_raw_thrust() -> None:
    with vehiclesim("ardupilot", 1) as base:
        (link,) = await _links(base, 1)
        a = autopilot_for(link, FlightConfig(hover_thrust=0.0, mode_timeout_s=STEP_S))
        try:
            assert isinstance(a, ArduPilotAutopilot)
            await asyncio.wait_for(a.request_streams(50.0), STEP_S)
            await asyncio.wait_for(a.prepare_offboard(), STEP_S)
            assert link.state.mode == "GUIDED_NOGPS"
            assert int(await asyncio.wait_for(link.param_get("GUID_OPTIONS"), STEP_S)) & 8
            await asyncio.wait_for(a.arm(), STEP_S)
            assert link.state.armed
            z = await asyncio.wait_for(a.takeoff(1.0, timeout_s=40.0), 45.0)
            assert abs(z - 1.0) < 0.15
        finally:
            await a.close()


@pytest.mark.timeout(90)
async def test_two_vehicles_with_one_system_id_are_told_apart_by_their_links() -> None:
    """Above 254 vehicles system ids repeat: a vehicle is its link and its system id together.
    Two simulators each run one PX4 vehicle with system id 7 (at north 0 and north 5 m, each
    about its own origin at its start); each link reads its own vehicle's position (in one swarm
    frame at the simulators' common world origin), and arming through one link arms that
    vehicle only."""
    with (
        vehiclesim("px4", 1, "--sysid-base", "7", "--positions", "[[0, 0, 0]]") as a,
        vehiclesim("px4", 1, "--sysid-base", "7", "--positions", "[[5, 0, 0]]") as b,
    ):
        frame = SwarmFrame(origin=Geodetic(*PX4_HOME))
        links = [
            VehicleLink(f"udpout:127.0.0.1:{p}", LinkConfig(target_system=7, frame=frame))
            for p in (a, b)
        ]
        await _connect(links)
        aps = [autopilot_for(lk, FLIGHT) for lk in links]
        try:
            assert [lk.target_system for lk in links] == [7, 7]
            assert links[0].key != links[1].key  # (link name, system id)
            for ap in aps:
                await asyncio.wait_for(ap.request_streams(50.0), STEP_S)
            # the origins: requested once a second until answered
            await asyncio.wait_for(_until(lambda: all(lk.origin_known for lk in links)), 20.0)
            assert [lk.state.pos_local_ned_m[0] for lk in links] == [0.0, 0.0]  # own frames
            north = [lk.state.pos_ned_m[0] for lk in links]
            assert abs(north[0] - 0.0) < 0.05 and abs(north[1] - 5.0) < 0.05, north
            await asyncio.wait_for(aps[0].prepare_offboard(AttitudeTarget(thrust_norm=0.0)), STEP_S)
            await asyncio.wait_for(aps[0].arm(), STEP_S)
            # two later HEARTBEATs of the other vehicle: it would say armed by now had it been
            await asyncio.wait_for(_heartbeats(links[1], 2), 10.0)
            assert links[0].state.armed and not links[1].state.armed
        finally:
            for ap in aps:
                with contextlib.suppress(Exception):
                    await ap.close()


@pytest.mark.timeout(90)
async def test_hover_thrust_is_read_from_each_autopilot_when_the_swarm_file_has_none() -> None:
    """PX4's MPC_THR_HOVER and ArduPilot's MOT_THST_HOVER (vehiclesim at 0.4) become the hover
    thrust the profile scales by (FlightConfig.hover_thrust 0.0: no override)."""
    from coordinator.runtime.supervisor import autopilot_hover_thrust

    for kind, param in (("px4", "MPC_THR_HOVER"), ("ardupilot", "MOT_THST_HOVER")):
        with vehiclesim(kind, 1) as base:
            (link,) = await _links(base, 1)
            ap = autopilot_for(link, FlightConfig(hover_thrust=0.0, mode_timeout_s=STEP_S))
            try:
                assert ap.hover.hover_thrust == 0.5  # the estimator's neutral start
                name, value = await asyncio.wait_for(autopilot_hover_thrust(ap), STEP_S)
                assert (name, value) == (param, pytest.approx(0.4))
                assert ap.thrust_raw(1.0) == pytest.approx(0.4)
            finally:
                await ap.close()
