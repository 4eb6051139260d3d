"""``formup``: fly a group of MAVLink multirotors in formation, from one ground station.

Each subcommand lives in ``coordinator.commands.<name>`` with two functions,
``add_arguments(parser)`` and ``run(args) -> int``, imported only when that subcommand runs,
so a headless command never loads Textual, and ``formup simulate`` never loads Zenoh.

Every failure is one line on stderr, ``formup <command>: <what went wrong>``, and an exit
status by kind (:mod:`coordinator.errors`: 2 configuration, 3 vehicle or link, 4 mission
failed, 5 swarm not reachable, 1 a bug); an error inside an asyncio task group (an
``ExceptionGroup``) is unwrapped to the errors it holds. ``--debug`` (anywhere on the command
line) or ``FORMUP_DEBUG=1`` prints the traceback as well.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys
import traceback
from collections.abc import Sequence

#: subcommand -> (module under coordinator.commands, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("demo", "fly the paper's mission on 3 simulated vehicles and show it live"),
    "simulate": ("simulate", "fly a mission offline, without vehicles, and print its figures"),
    "sim": ("sim", "simulate MAVLink vehicles on UDP ports, to fly formup against"),
    "run": ("run", "connect to a swarm's vehicles, take off and fly them (and a mission)"),
    "check": ("check", "check before a flight that every vehicle of a swarm can fly (no arming)"),
    "agent": ("agent", "fly one vehicle of a swarm from this computer (e.g. a companion)"),
    "router": ("router", "relay Zenoh between hosts, for a swarm flown from several computers"),
    "dash": ("dash", "watch and command a flying swarm in the terminal"),
    "mission": ("mission", "check a mission offline, or send it to a flying swarm"),
    "cmd": ("cmd", "send one command (land, hold, form, move...) to a flying swarm"),
    "record": ("record", "record a flying swarm's bus into an MCAP file, from any computer"),
    "replay": ("replay", "play a recorded run back, for formup dash to show"),
    "report": ("report", "write a flight's report: report.md and its figures"),
    "export": ("export", "export a flight's recording for spreadsheets (--csv)"),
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


_RUST_WHERE = re.compile(r"\s+at \S+\.rs:\d+\.?$")


def _debug(argv: list[str]) -> bool:
    """``--debug`` anywhere on the command line (removed from it) or ``FORMUP_DEBUG=1``."""
    flag = "--debug" in argv
    while "--debug" in argv:
        argv.remove("--debug")
    return flag or os.environ.get("FORMUP_DEBUG", "") not in ("", "0")


def report(command: str, exc: BaseException, debug: bool = False) -> int:
    """Print ``exc`` as one line per error it holds (``formup <command>: ...``; a bug says so),
    the traceback too with ``debug``; return the exit status of the first error."""
    from coordinator.errors import EXIT_INTERRUPTED, exit_code, leaves

    errors = leaves(exc)
    if all(isinstance(e, KeyboardInterrupt) for e in errors):
        return EXIT_INTERRUPTED
    shown: list[str] = []
    for e in errors:
        code = exit_code(e)
        text = str(e).splitlines()[0] if str(e) else type(e).__name__
        text = _RUST_WHERE.sub("", text)  # Zenoh's "... at /root/.cargo/.../x.rs:447."
        if code == 1:
            text = f"internal error: {type(e).__name__}: {text} (a bug; --debug shows where)"
        if text not in shown:
            shown.append(text)
            print(f"formup {command}: {text}", file=sys.stderr, flush=True)
    if debug:
        traceback.print_exception(exc)
    return exit_code(errors[0])


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``formup`` console script."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    debug = _debug(args_list)
    parser, _ = build_parser(args_list)
    args = parser.parse_args(args_list)
    if args.command is None:
        parser.print_help()
        return 2
    args.debug = debug
    try:
        module = importlib.import_module(f"coordinator.commands.{COMMANDS[args.command][0]}")
        return int(module.run(args) or 0)
    except (Exception, KeyboardInterrupt, BaseExceptionGroup) as exc:
        return report(args.command, exc, debug)


if __name__ == "__main__":
    sys.exit(main())
