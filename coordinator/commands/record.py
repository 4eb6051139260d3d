"""``formup record --swarm S [--out DIR]``: record a swarm's bus into an MCAP file.

Subscribes like the dashboard (every key under ``formup/<swarm>/`` and the agents' liveliness)
and writes ``DIR/bus.mcap`` (default ``runs/<UTC timestamp>/``), flushed every 0.5 s, until
Ctrl-C, SIGTERM, ``--duration`` or (``--parent PID``) the end of that process. ``--swarm`` is a
swarm name or a swarm TOML file (whose name and Zenoh configuration are then used).
"""

from __future__ import annotations

import argparse
import os
import signal
import threading
import time
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--swarm", required=True, help="swarm name, or a swarm TOML file")
    parser.add_argument("--out", metavar="DIR", help="directory (default: runs/<timestamp>)")
    parser.add_argument("--zenoh", help="json5 Zenoh configuration (default: the loopback one)")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT",
                        help="endpoint to connect to (repeatable)")  # fmt: skip
    parser.add_argument("--listen", action="append", metavar="ENDPOINT",
                        help="endpoint to listen on (repeatable)")  # fmt: skip
    parser.add_argument("--listen-none", action="store_true", help="listen on nothing")
    parser.add_argument("--mode", choices=("peer", "client"), help="Zenoh mode")
    parser.add_argument("--duration", type=float, help="stop after this many seconds")
    parser.add_argument("--parent", type=int, help="stop when the process PID has ended")


def _swarm_and_config(args: argparse.Namespace) -> tuple[str, Path]:
    from coordinator.bus.keys import swarm_name
    from coordinator.commands import swarmrun

    s = str(args.swarm)
    if s.endswith(".toml") or Path(s).is_file():
        from coordinator import swarmfile

        swarm = swarmfile.load_swarm(s)
        return swarm.name, swarmrun.zenoh_config_path(swarm, args.zenoh)
    name = swarm_name(s)
    if args.zenoh:
        return name, Path(args.zenoh)
    from importlib import resources

    return name, Path(str(resources.files("coordinator.data").joinpath("loopback.json5")))


def run(args: argparse.Namespace) -> int:
    from coordinator.bus.keys import SwarmKeys
    from coordinator.bus.zconfig import open_session
    from coordinator.record.recorder import BusRecorder
    from coordinator.record.rundir import MCAP_NAME, new_run_dir

    name, zpath = _swarm_and_config(args)
    listen = [] if args.listen_none else args.listen
    if listen is None and args.connect:
        listen = []  # a pure client of the given endpoints, as the dashboard
    session = open_session(zpath, mode=args.mode, listen=listen, connect=args.connect)
    out = Path(args.out) if args.out else new_run_dir()
    out.mkdir(parents=True, exist_ok=True)
    rec = BusRecorder(session, SwarmKeys(name), out / MCAP_NAME)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    rec.start()
    print(f"recording {out / MCAP_NAME} (swarm {name!r})", flush=True)
    t_end = time.monotonic() + args.duration if args.duration else None
    watch_parent = bool(args.parent) and os.getppid() == args.parent

    def watch() -> None:
        while not stop.wait(0.25):
            if t_end is not None and time.monotonic() >= t_end:
                stop.set()
            if watch_parent and not _alive(args.parent):
                stop.set()

    threading.Thread(target=watch, name="formup-record-watch", daemon=True).start()
    try:
        rec.run(stop)
    finally:
        session.close()
    print(f"wrote {out / MCAP_NAME}: {rec.file.messages} messages, {rec.bad} bad", flush=True)
    return 0


def _alive(pid: int) -> bool:
    """Whether our parent ``pid`` still runs (a dead parent's child is re-parented)."""
    if os.getppid() != pid:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
