"""``formup demo``: the paper's mission end to end on the embedded default configuration.

Starts vehiclesim (three PX4-like MAVLink vehicles on UDP, PX4 SITL's port layout) in its own
process, the coordinator with every agent in this one (Zenoh on loopback), flies the paper's
mission (hold, move along x, sinusoid, hold), prints the swarm's metrics every two seconds, and
at the end the per-phase table measured on the networked run. Ctrl-C lands every vehicle.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import subprocess
import sys
import time

from coordinator.commands import swarmrun


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--mission", help="mission TOML (default: the embedded paper mission)")
    parser.add_argument("--law", choices=("A", "B"), help="override the swarm's law")
    parser.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4",
                        help="vehiclesim personality")  # fmt: skip
    parser.add_argument("--headless", action="store_true", help="plain metrics lines only")
    swarmrun.add_bus_arguments(parser)


def _port(connection: str) -> int:
    return int(connection.rsplit(":", 1)[1])


def start_vehiclesim(swarm: object, autopilot: str) -> subprocess.Popen[bytes]:
    """``python -m vehiclesim`` for the swarm's vehicles (their udpin ports as remote ports)."""
    vehicles = swarm.vehicles  # type: ignore[attr-defined]
    ports = [_port(v.connection) for v in vehicles]
    if ports != list(range(ports[0], ports[0] + len(ports))):
        raise SystemExit("formup demo: the swarm's vehicles need consecutive udpin ports")
    positions = [list(v.initial_pos_ned_m) for v in vehicles]
    cmd = [
        sys.executable, "-m", "vehiclesim", "--count", str(len(vehicles)),
        "--autopilot", autopilot, "--sysid-base", str(vehicles[0].system_id),
        "--remote-port-base", str(ports[0]), "--bind-port-base", str(ports[0] + 40),
        "--positions", json.dumps(positions), "--quiet",
    ]  # fmt: skip
    return subprocess.Popen(cmd)


async def _report(sup: object, period_s: float = 2.0) -> None:
    """One line of metrics every ``period_s`` while the mission runs."""
    while True:
        await asyncio.sleep(period_s)
        if sup.mission_t0_s is None:  # type: ignore[attr-defined]
            continue
        m = sup.metrics()  # type: ignore[attr-defined]
        t = time.monotonic() - sup.mission_t0_s  # type: ignore[attr-defined]
        worst = max(m.vehicle_err_m.values()) if m.vehicle_err_m else math.nan
        lat = [v for v in m.loop_latency_s.values() if not math.isnan(v)]
        print(
            f"t={t:6.1f} s  formation err max {worst * 100:6.1f} cm  centroid err "
            f"{m.centroid_err_m * 100:6.1f} cm  lambda2 {m.lambda2:.2f}  loop latency "
            f"{(max(lat) if lat else math.nan) * 1e3:5.2f} ms",
            flush=True,
        )


async def _fly_with_report(sup: object) -> None:
    reporter = asyncio.create_task(_report(sup))
    try:
        await swarmrun.fly(sup)
    finally:
        reporter.cancel()


def run(args: argparse.Namespace) -> int:
    from coordinator import config

    mission = config.load_mission(args.mission) if args.mission else config.load_default_mission()
    swarm = mission.swarm
    sim = start_vehiclesim(swarm, args.autopilot)
    bus = None
    try:
        time.sleep(0.5)
        if sim.poll() is not None:
            raise SystemExit(f"formup demo: vehiclesim exited with {sim.returncode}")
        bus = swarmrun.open_bus_for(swarm, args)
        sup = swarmrun.build_supervisor(swarm, mission, None, bus, args.law)
        print(f"formup demo: mission {mission.name!r} ({mission.duration_s:.0f} s), swarm "
              f"{swarm.name!r}, law {sup.settings.kind}, {swarm.n} vehicles", flush=True)  # type: ignore[attr-defined]  # fmt: skip
        asyncio.run(_fly_with_report(sup))
        print(swarmrun.phase_table(sup, mission), flush=True)
    finally:
        if bus is not None:
            bus.close()  # type: ignore[attr-defined]
        sim.terminate()
        try:
            sim.wait(5)
        except subprocess.TimeoutExpired:
            sim.kill()
    return 0
