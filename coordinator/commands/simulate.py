"""``formup simulate FILE``: fly a mission (or a swarm file's default scenario) offline.

Law against dynamics in one process, no network, faster than real time; prints one row per
mission phase (time to formation, formation and centroid errors, max tilt, min distance) and
writes the time series (NPZ, CSV) and optional PNG figures to ``--out``.
"""

from __future__ import annotations

import argparse
import time


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", nargs="?", help="mission (or swarm) TOML; default: the paper's")
    parser.add_argument("--law", choices=("A", "B"), help="override the swarm file's law")
    parser.add_argument(
        "--inner",
        choices=("split", "torque"),
        default="split",
        help="split: attitude target to the vehicle's inner loop (the wire); torque: the paper's "
        "full torque law at physics rate",
    )
    parser.add_argument(
        "--topology",
        choices=("chain", "directed_cycle", "cycle", "complete", "star"),
        help="override the swarm file's graph",
    )
    parser.add_argument("--out", help="directory for trajectory.npz / .csv (and PNGs)")
    parser.add_argument("--plot", action="store_true", help="also write PNG figures (matplotlib)")
    parser.add_argument("--duration", type=float, help="stop after S seconds")


def run(args: argparse.Namespace) -> int:
    from coordinator import config, offline, swarmfile
    from coordinator.errors import ConfigError
    from coordinator.mission import file as mission_file

    if args.file is None:
        mission = mission_file.load_default_mission()
    else:
        loaded = mission_file.load(args.file)
        if isinstance(loaded, config.SwarmConfig):
            raise ConfigError(
                args.file,
                "(file)",
                "is a swarm file; give a mission file (with swarm = ... and [[step]] tables)",
            )
        mission = loaded
    if args.duration is not None and not args.duration > 0:
        raise ConfigError("<command line>", "--duration", f"must be positive, got {args.duration}")
    if args.topology:
        swarmfile.check_swarm(mission.swarm, args.topology)
    if args.plot:
        offline.require_matplotlib()
    t0 = time.perf_counter()
    traj = offline.simulate(
        mission, law=args.law, inner=args.inner, topology=args.topology, duration_s=args.duration
    )
    assert traj is not None
    wall = time.perf_counter() - t0
    sim_s = float(traj.t_s[-1])
    print(
        f"mission {mission.name!r}, swarm {mission.swarm.name!r}: law {traj.meta['law']}, "
        f"{traj.meta['inner']} inner loop, graph {traj.meta['graph']}, {mission.swarm.n} vehicles; "
        f"{sim_s:.1f} s simulated in {wall:.2f} s ({sim_s / max(wall, 1e-9):.0f}x real time)"
    )
    law = mission.swarm.law
    flown = law.a if traj.meta["law"] == "A" else law.b
    for what, gain, value in (("integral action", "k_int", flown.k_int),
                              ("disturbance observer", "k_obs", flown.k_obs)):  # fmt: skip
        if value > 0:  # the whole-swarm laws are stateless (coordinator.law.law_a / law_b)
            print(f"note: law {traj.meta['law']}'s {what} ({gain} {value:g}) is not flown "
                  "offline; the agents of formup run/demo fly it")  # fmt: skip
    print(offline.format_table(offline.metrics_of(traj)))
    if args.out:
        paths = offline.write_outputs(traj, args.out)
        if args.plot:
            paths += offline.plot_outputs(traj, args.out)
        print("wrote " + ", ".join(str(p) for p in paths))
    elif args.plot:
        paths = offline.plot_outputs(traj, ".")
        print("wrote " + ", ".join(str(p) for p in paths))
    return 0
