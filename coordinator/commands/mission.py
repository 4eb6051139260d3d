"""``formup mission check FILE`` and ``formup mission run FILE``.

``check`` validates the file, then flies it in the offline runner and prints the timeline and
the per-phase figures, touching no vehicle. ``run`` sends it to a running coordinator over
Zenoh, one step at a time, and follows each step; Ctrl-C asks the swarm to hold, then to land.
``run`` says within a second what it waits for when the coordinator is not there and gives up
after ``--timeout`` (exit 5); a rejected or failed step ends it with exit 4.
"""

from __future__ import annotations

import argparse
import asyncio
import time
from typing import TYPE_CHECKING

from coordinator.commands import cmd, swarmrun

if TYPE_CHECKING:  # imported where they are used (the CLI starts without them)
    from coordinator.bus.codec import EventMsg
    from coordinator.mission.steps import Step


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    check = sub.add_parser("check", help="validate, then fly offline and print the figures")
    check.add_argument("file")
    run = sub.add_parser("run", help="send the mission to a flying swarm, step by step")
    run.add_argument("file")
    cmd.add_timeout_argument(run)
    swarmrun.add_bus_arguments(run)


def run(args: argparse.Namespace) -> int:
    if args.action == "check":
        from coordinator.commands import mission_check

        return mission_check.run_check(args.file)
    return asyncio.run(_run(args))


async def _run(args: argparse.Namespace) -> int:
    from coordinator.errors import exit_code
    from coordinator.mission import file as mission_file
    from coordinator.mission import steps as steps_mod
    from coordinator.mission.api import StepFailedError, StepRejected, StepTimeout, Swarm

    mission = mission_file.load_mission(args.file)
    swarm_cfg = mission.swarm
    commands = swarmrun.mission_commands(mission)
    steps = [steps_mod.from_command(c, a) for c, a in commands]
    swarm = await Swarm.connect(
        swarm_cfg.name, swarmrun.zenoh_config_path(swarm_cfg, args.zenoh), mode=args.zenoh_mode,
        listen=args.listen, connect=args.connect, timeout_s=cmd.connect_timeout(args),
        on_wait=cmd.say,
    )  # fmt: skip
    t0 = time.monotonic()

    def show(step: Step, ev: EventMsg) -> None:
        print(f"[{time.monotonic() - t0:7.1f} s] {steps_mod.describe(step)}: "
              f"{ev.state} {ev.detail}", flush=True)  # fmt: skip

    try:
        await swarm.run(steps, on_event=show)
        print(f"mission {mission.name!r}: {len(steps)} steps done in {time.monotonic() - t0:.1f} s")
        return 0
    except (StepRejected, StepFailedError, StepTimeout) as exc:
        print(f"mission {mission.name!r}: {exc}", flush=True)
        return exit_code(exc)
    except asyncio.CancelledError:
        print("interrupted: asking the swarm to hold, then to land", flush=True)
        await swarm.send(steps_mod.Hold(None), timeout_s=10.0)
        await swarm.send(steps_mod.Land())
        return 130
    finally:
        await swarm.close()
