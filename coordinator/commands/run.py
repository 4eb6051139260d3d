"""``formup run --swarm FILE [--mission FILE]``: connect to a swarm's vehicles and fly them.

Vehicles that a ``formup agent`` elsewhere flies already are left to it (``--vehicles 1,3``
chooses explicitly). It waits for each vehicle to be ready (``--ready-timeout``), arms, takes
off, flies the mission (if any), lands and prints the per-phase table. Exit 0 when the mission
ran to its end, 4 when a step failed (the swarm held or landed as the step says), 3 when a
vehicle could not be reached or was not ready, 2 for a bad configuration.
"""

from __future__ import annotations

import argparse
import asyncio

from coordinator.commands import swarmrun


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--swarm", help="swarm TOML (default: the mission's, or the paper's)")
    parser.add_argument("--mission", help="mission TOML: its reference goes to the leader")
    parser.add_argument("--law", choices=("A", "B"), help="override the swarm's law")
    parser.add_argument("--topology", help="override the swarm's graph kind")
    parser.add_argument(
        "--vehicles", metavar="IDS",
        help="fly only these vehicles (e.g. 1,3); default: every vehicle that no `formup agent` "
        "flies already",
    )  # fmt: skip
    parser.add_argument(
        "--no-takeoff",
        action="store_true",
        help="connect and wait for arm/takeoff commands (formup cmd, dashboard)",
    )
    swarmrun.add_ready_argument(parser)
    swarmrun.add_timeout_arguments(parser)
    swarmrun.add_record_argument(parser)
    swarmrun.add_time_base_argument(parser)
    swarmrun.add_bus_arguments(parser)


def run(args: argparse.Namespace) -> int:
    swarm, mission = swarmrun.load_swarm_and_mission(args.swarm, args.mission)
    ready_s = swarmrun.check_ready_timeout(args)
    timeouts = swarmrun.check_timeouts(args)
    hosted = swarmrun.parse_vehicles(swarm, args.vehicles)
    bus = swarmrun.open_bus_for(swarm, args)
    rec = swarmrun.ClaimedRecording(swarm, args)  # starts once the vehicles are claimed
    sup = None
    try:
        sup = swarmrun.build_supervisor(
            swarm, mission, hosted, bus, args.law, args.topology, auto_takeoff=not args.no_takeoff,
            on_link=rec.on_link, time_base=args.time_base, ready_timeout_s=ready_s,
            command="run", timeouts=timeouts,
        )  # fmt: skip
        rec.attach(sup)
        asyncio.run(swarmrun.fly(sup))
        if mission is not None:
            print(swarmrun.phase_table(sup, mission), flush=True)
    finally:
        swarmrun.finish_recording(rec.rec, sup)
        bus.close()
    if sup.failure is not None:
        raise sup.failure
    return 0
