"""``formup run --swarm FILE [--mission FILE]``: every agent of a swarm in one process."""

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
        "--no-takeoff",
        action="store_true",
        help="connect and wait for arm/takeoff commands (formup cmd, dashboard)",
    )
    swarmrun.add_record_argument(parser)
    swarmrun.add_time_base_argument(parser)
    swarmrun.add_bus_arguments(parser)


def run(args: argparse.Namespace) -> int:
    swarm, mission = swarmrun.load_swarm_and_mission(args.swarm, args.mission)
    bus = swarmrun.open_bus_for(swarm, args)
    rec = sup = None
    try:
        rec = swarmrun.start_recording(swarm, args)
        sup = swarmrun.build_supervisor(
            swarm, mission, None, bus, args.law, args.topology, auto_takeoff=not args.no_takeoff,
            on_link=rec.on_link if rec else None, time_base=args.time_base,
        )  # fmt: skip
        asyncio.run(swarmrun.fly(sup))
        if mission is not None:
            print(swarmrun.phase_table(sup, mission))
    finally:
        swarmrun.finish_recording(rec, sup)
        bus.close()  # type: ignore[attr-defined]
    return 0
