"""MAVSDK (the C++ core, through the ``mavsdk`` wheel) flies a vehiclesim vehicle over UDP."""

from __future__ import annotations

import asyncio
import time

import pytest

mavsdk = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.offboard import Attitude  # noqa: E402

# no xdist group (issue 11: the suite stays short): independent tests, one vehicle or swarm each;
# xdist spreads them over both workers (a group keeps a shared fixture's tests on one worker)
pytestmark = [pytest.mark.integration]


async def _until(pred, timeout_s: float, period_s: float = 0.05):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = await pred()
        if value:
            return value
        await asyncio.sleep(period_s)
    raise AssertionError(f"condition not met within {timeout_s} s")


async def test_mavsdk_discovers_arms_flies_offboard_attitude_and_lands(vehiclesim_factory):
    with vehiclesim_factory(3, "--sysid-base", "1") as sim:
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as md:
            # vehicle 1 (sysid 2) of three: its own port, as with PX4 SITL instance 1
            await md.add_any_connection(f"udpin://127.0.0.1:{sim.remote_base + 1}")
            system = await asyncio.wait_for(md.first_autopilot(timeout_s=10.0), 12.0)
            assert system is not None
            assert await system.get_system_id() == 2
            tel = TelemetryAsync(system)
            action = ActionAsync(system)
            offboard = OffboardAsync(system)

            async def pos_ok():
                p = await tel.position()
                return p if abs(p.latitude_deg - 47.397742) < 1e-3 else None

            pos = await _until(pos_ok, 15.0)
            assert abs(pos.relative_altitude_m) < 0.05
            euler = await tel.attitude_euler()
            assert abs(euler.roll_deg) < 1 and abs(euler.pitch_deg) < 1
            await action.arm()
            await _until(tel.armed, 10.0)
            await offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.6))
            await offboard.start()

            async def climbed():
                return (await tel.position()).relative_altitude_m > 1.0

            await _until(climbed, 10.0)  # about 1.5 s at thrust 0.6 when vehiclesim keeps time
            # hold 3 m with a P-D loop on MAVSDK's own telemetry: within 0.5 m of it for 1 s on
            # end (about 4 s after the climb when vehiclesim keeps time; a loaded machine slows
            # vehiclesim's real time and this loop, so the deadline is 20 s of wall time: a
            # fresh-clone run with a CPU hog was still at 2.3 m after a fixed 4 s)
            t_end = time.monotonic() + 20.0
            near_since = None
            while time.monotonic() < t_end:
                alt = (await tel.position()).relative_altitude_m
                vz = (await tel.velocity_ned()).down_m_s
                thrust = min(max(0.5 + 0.08 * (3.0 - alt) + 0.12 * vz, 0.3), 0.7)
                await offboard.set_attitude(Attitude(0.0, 0.0, 0.0, thrust))
                if abs(alt - 3.0) >= 0.5:
                    near_since = None
                elif near_since is None:
                    near_since = time.monotonic()
                elif time.monotonic() - near_since >= 1.0:
                    break
                await asyncio.sleep(0.05)
            assert near_since is not None and time.monotonic() - near_since >= 1.0, alt
            assert abs((await tel.position()).relative_altitude_m - 3.0) < 0.5
            assert await tel.in_air()
            await action.land()

            async def landed_and_disarmed():
                return not await tel.armed() and not await tel.in_air()

            # deadlines, not timings: vehiclesim keeps real time only as far as the machine lets it
            # (landing from 3 m, detection and PX4's 2 s auto-disarm take 8-11 s when idle)
            await _until(landed_and_disarmed, 40.0)
