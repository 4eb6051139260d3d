"""``formup router``: run a Zenoh router until Ctrl-C (or SIGTERM).

Agents on other hosts (or other processes) open ``configs/zenoh/client.json5`` against it::

    formup router --listen tcp/127.0.0.1:7447           # one host
    formup router --config configs/zenoh/router.json5   # every interface, port 7447
"""

from __future__ import annotations

import argparse
import signal
import threading
from pathlib import Path
from types import FrameType

#: the router configuration shipped with formup
DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "configs" / "zenoh" / "router.json5"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``formup router``."""
    parser.add_argument(
        "--config",
        type=Path,
        default=DEFAULT_CONFIG,
        help="json5 Zenoh configuration (default: configs/zenoh/router.json5)",
    )
    parser.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable; replaces the file's)",
    )
    parser.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="another router to connect to (repeatable; replaces the file's)",
    )


def run(args: argparse.Namespace) -> int:
    """Open the router session, print its endpoints, and wait for Ctrl-C or SIGTERM."""
    from coordinator.bus.zconfig import load_config, open_session

    session = open_session(args.config, mode="router", listen=args.listen, connect=args.connect)
    try:
        listen = args.listen
        if listen is None:
            import json

            listen = json.loads(load_config(args.config).get_json("listen/endpoints") or "[]")
        stop = threading.Event()

        def on_term(_signum: int, _frame: FrameType | None) -> None:
            stop.set()

        # both signals explicitly: a router started in the background (a shell's `&`, a test
        # worker) inherits SIGINT ignored, and Python then raises no KeyboardInterrupt
        previous = {sig: signal.signal(sig, on_term) for sig in (signal.SIGINT, signal.SIGTERM)}
        print(
            f"formup router: listening on {', '.join(map(str, listen)) or '(nothing)'} "
            f"(zid {session.info.zid()}); Ctrl-C to stop",
            flush=True,
        )
        try:
            while not stop.wait(0.5):
                pass
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    finally:
        session.close()
    print("formup router: stopped", flush=True)
    return 0
