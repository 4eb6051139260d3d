"""``formup cmd STEP ...``: one mission step to a running swarm, for operators.

Examples: ``formup cmd --swarm paper-triangle land``, ``formup cmd hold``,
``formup cmd form triangle --size 2``, ``formup cmd takeoff 2.5``, ``formup cmd topology chain``,
``formup cmd move 2 0 --duration 10``, ``formup cmd law B``, ``formup cmd leader 2``,
``formup cmd wait formation_below 0.05 --timeout 20 --policy land``. It says within a second
what it waits for when the swarm's coordinator is not there, gives up after ``--timeout`` (exit
5), then waits for the step's end: exit 0 when done, 4 when rejected or failed.
"""

from __future__ import annotations

import argparse
import asyncio
from typing import Any

from coordinator.commands import swarmrun


def add_timeout_argument(parser: argparse.ArgumentParser) -> None:
    """``--timeout S``: how long to wait for the swarm's coordinator."""
    parser.add_argument(
        "--timeout", type=float, default=10.0, metavar="S",
        help="seconds to wait for the swarm's coordinator (default 10)",
    )  # fmt: skip


def connect_timeout(args: argparse.Namespace) -> float:
    from coordinator.errors import ConfigError

    if not args.timeout > 0:
        raise ConfigError("<command line>", "--timeout", f"{args.timeout:g} must be > 0 s")
    return float(args.timeout)


def say(line: str) -> None:
    print(line, flush=True)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--swarm", help="swarm TOML or name (default: the paper's swarm)")
    add_timeout_argument(parser)
    swarmrun.add_bus_arguments(parser)
    sub = parser.add_subparsers(dest="step", required=True, metavar="STEP")
    for name in ("arm", "land", "disarm"):
        sub.add_parser(name)
    p = sub.add_parser("hold")
    p.add_argument("duration_s", nargs="?", type=float)
    p = sub.add_parser("takeoff")
    p.add_argument("altitude_m", type=float)
    p = sub.add_parser("form")
    p.add_argument("shape")
    p.add_argument("--size", "--radius", dest="size_m", type=float, default=1.0)
    p.add_argument("--rotation", dest="rotation_deg", type=float, default=0.0)
    p.add_argument("--transition", dest="transition_s", type=float, default=0.0)
    p = sub.add_parser("topology")
    p.add_argument("kind")
    p = sub.add_parser("law")
    p.add_argument("kind", choices=("A", "B"))
    p = sub.add_parser("leader")
    p.add_argument("vehicle", type=int)
    p = sub.add_parser("move")
    p.add_argument("x_m", type=float)
    p.add_argument("y_m", type=float)
    p.add_argument("--duration", dest="duration_s", type=float, default=10.0)
    p = sub.add_parser("wait")
    p.add_argument("condition", choices=("formation_below", "centroid_within"))
    p.add_argument("value_m", type=float)
    p.add_argument("--timeout", dest="timeout_s", type=float, default=30.0,
                   help="seconds the condition may take (default 30)")  # fmt: skip
    p.add_argument("--policy", choices=("hold", "land", "abort"), default="hold")


def step_args(args: argparse.Namespace) -> tuple[str, dict[str, Any]]:
    """The (command, args) of the chosen step."""
    s = args.step
    if s in ("arm", "land", "disarm"):
        return s, {}
    if s == "hold":
        return s, {} if args.duration_s is None else {"duration_s": args.duration_s}
    if s == "takeoff":
        return s, {"altitude_m": args.altitude_m}
    if s == "form":
        keys = ("shape", "size_m", "rotation_deg", "transition_s")
        return s, {k: getattr(args, k) for k in keys}
    if s in ("topology", "law"):
        return s, {"kind": args.kind}
    if s == "leader":
        return s, {"vehicle": args.vehicle}
    if s == "move":
        return s, {"point_m": [args.x_m, args.y_m], "duration_s": args.duration_s}
    keys = ("condition", "value_m", "timeout_s", "policy")
    return "wait", {k: getattr(args, k) for k in keys}


def run(args: argparse.Namespace) -> int:
    return asyncio.run(_run(args))


async def _run(args: argparse.Namespace) -> int:
    from coordinator.mission import steps as steps_mod
    from coordinator.mission.api import Swarm

    swarm_cfg, _ = swarmrun.load_swarm_and_mission(args.swarm, None)
    command, step_kw = step_args(args)
    step = steps_mod.from_command(command, step_kw)  # validates the fields here
    swarm = await Swarm.connect(
        swarm_cfg.name, swarmrun.zenoh_config_path(swarm_cfg, args.zenoh), mode=args.zenoh_mode,
        listen=args.listen, connect=args.connect, timeout_s=connect_timeout(args), on_wait=say,
    )  # fmt: skip
    try:  # a rejected, failed or unanswered step: one line and its exit status (cli.report)
        result = await swarm.send(
            step, on_event=lambda ev: print(f"{command}: {ev.state} {ev.detail}", flush=True)
        )
        print(f"{command}: done in {result.duration_s:.1f} s")
        return 0
    finally:
        await swarm.close()
