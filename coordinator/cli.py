"""``formup``: the composition root.

Each subcommand lives in ``coordinator.commands.<name>`` with two functions,
``add_arguments(parser)`` and ``run(args) -> int``, imported only when that subcommand runs,
so a headless command never loads Textual, and ``formup simulate`` never loads Zenoh.
A :class:`~coordinator.errors.FormupError` is printed as one line on stderr (exit 2), with no
traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

#: subcommand -> (module under coordinator.commands, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("demo", "fly the paper's mission on 3 simulated vehicles, end to end"),
    "simulate": ("simulate", "fly a mission offline (law against dynamics, one process)"),
    "sim": ("sim", "run simulated MAVLink vehicles on UDP (vehiclesim)"),
    "run": ("run", "host every agent of a swarm in one process"),
    "agent": ("agent", "run one vehicle's agent alone"),
    "router": ("router", "run a Zenoh router for multi-host swarms"),
    "dash": ("dash", "the operator's terminal dashboard (Zenoh only)"),
    "mission": ("mission", "check a mission offline, or run it on a running swarm"),
    "cmd": ("cmd", "send one mission step to a running swarm"),
    "record": ("record", "record a swarm's bus into an MCAP file"),
    "replay": ("replay", "play a recorded run back onto Zenoh (for formup dash)"),
    "report": ("report", "write a run's report (report.md and PNG figures)"),
    "export": ("export", "export a run's recording for spreadsheets (--csv)"),
}


def build_parser(argv: Sequence[str]) -> tuple[argparse.ArgumentParser, str | None]:
    """Build the parser; only the chosen subcommand's module is imported."""
    parser = argparse.ArgumentParser(prog="formup", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    chosen = next((a for a in argv if not a.startswith("-")), None)
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == chosen:
            importlib.import_module(f"coordinator.commands.{module}").add_arguments(p)
    return parser, chosen


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``formup`` console script."""
    from coordinator.errors import FormupError

    args_list = list(sys.argv[1:] if argv is None else argv)
    parser, _ = build_parser(args_list)
    args = parser.parse_args(args_list)
    if args.command is None:
        parser.print_help()
        return 2
    module = importlib.import_module(f"coordinator.commands.{COMMANDS[args.command][0]}")
    try:
        return int(module.run(args) or 0)
    except FormupError as exc:
        print(f"formup {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
