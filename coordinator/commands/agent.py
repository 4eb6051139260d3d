"""``formup agent --swarm FILE --vehicle ID``: one vehicle's agent alone (a companion computer).

The same agent code as ``formup run``; it reaches the other agents through Zenoh only.
"""

from __future__ import annotations

import argparse
import asyncio

from coordinator.commands import swarmrun
from coordinator.errors import ConfigError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--swarm", help="swarm TOML (default: the mission's, or the paper's)")
    parser.add_argument("--mission", help="mission TOML (used by the leader's agent)")
    parser.add_argument("--vehicle", type=int, action="append", required=True,
                        help="1-based vehicle id to host (repeatable)")  # fmt: skip
    parser.add_argument("--law", choices=("A", "B"), help="override the swarm's law")
    parser.add_argument("--topology", help="override the swarm's graph kind")
    swarmrun.add_record_argument(parser)
    swarmrun.add_ready_argument(parser)
    swarmrun.add_bus_arguments(parser)
    swarmrun.add_time_base_argument(parser)


def run(args: argparse.Namespace) -> int:
    swarm, mission = swarmrun.load_swarm_and_mission(args.swarm, args.mission)
    known = {v.id for v in swarm.vehicles}
    for vid in args.vehicle:
        if vid not in known:
            raise ConfigError(swarm.path, "vehicle", f"no vehicle with id {vid} (have "
                              f"{sorted(known)})")  # fmt: skip
    ready_s = swarmrun.check_ready_timeout(args)
    bus = swarmrun.open_bus_for(swarm, args)
    # its links' tlogs, once its vehicles are claimed (a second agent of one vehicle stops
    # before: one line, no run directory)
    rec = swarmrun.ClaimedRecording(swarm, args, bus=False)
    sup = None
    try:
        sup = swarmrun.build_supervisor(swarm, mission, args.vehicle, bus, args.law, args.topology,
                                        on_link=rec.on_link, time_base=args.time_base,
                                        ready_timeout_s=ready_s, command="agent")  # fmt: skip
        rec.attach(sup)
        asyncio.run(swarmrun.fly(sup))
        if mission is not None and sup.is_coordinator:  # the leader's process: its recording
            print(swarmrun.phase_table(sup, mission))
    finally:
        swarmrun.finish_recording(rec.rec, None)
        bus.close()
    if sup.failure is not None:  # it hosted the leader: it ran the mission
        raise sup.failure
    return 0
