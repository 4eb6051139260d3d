"""``formup mission check FILE``: validate a mission file, then fly it offline.

Nothing touches a vehicle: the file (and its swarm file) is validated whole, each step against
the swarm as the earlier steps leave it (one line ``FILE: step[K] (KIND).FIELD: reason`` on the
first problem, exit 2), then the steps fly in the offline runner (:func:`coordinator.offline.
fly_mission`: the law against the vehicle dynamics). Prints the timeline (step, start, end,
result and why) and the per-phase figures; exit 0 when every step completed, 1 otherwise.
"""

from __future__ import annotations

import argparse
import sys
import time


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help="mission TOML (configs/missions/*.toml)")


def run_check(path: str) -> int:
    """Validate and fly ``path`` offline; print the timeline and the figures. Exit code."""
    from coordinator import offline
    from coordinator.errors import FormupError
    from coordinator.mission import file as mission_file

    try:
        mission = mission_file.load_mission(path)
    except FormupError as exc:
        print(f"formup mission check: {exc}", file=sys.stderr)
        return 2
    swarm = mission.swarm
    print(
        f"{mission.path}: valid: {len(mission.steps)} steps, swarm {swarm.name!r} "
        f"({swarm.n} vehicles, law {swarm.law.kind}, graph {swarm.graph.kind})"
    )
    t0 = time.perf_counter()
    try:
        result = offline.fly_mission(mission)
    except FormupError as exc:
        print(
            f"formup mission check: {mission.path}: offline flight failed: {exc}", file=sys.stderr
        )
        return 1
    wall = time.perf_counter() - t0
    sim = float(result.traj.t_s[-1])
    print()
    print(offline.format_timeline(result.events))
    print()
    print(offline.format_table(result.metrics()))
    print()
    print(
        f"outcome: {result.outcome}; {sim:.1f} s flown offline in {wall:.1f} s "
        f"({sim / max(wall, 1e-9):.0f}x real time)"
    )
    return 0 if result.ok else 1


def run(args: argparse.Namespace) -> int:
    return run_check(args.file)
