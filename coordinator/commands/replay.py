"""``formup replay RUN [--speed X] [--start S]``: play a run's bus recording back onto Zenoh.

``RUN`` is a run directory (its ``*.mcap``) or an MCAP file. The unmodified dashboard shows the
replay: ``formup replay runs/<t> &`` then ``formup dash --swarm <name>`` (both on the loopback
configuration by default; ``--listen``/``--connect`` as for ``formup dash``: with ``--connect``
alone it listens on nothing, and waits for the peer before it starts). On a terminal, Enter
pauses and resumes.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # imported where they are used (the CLI starts without them)
    import zenoh

    from coordinator.record.replay import Replayer


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", metavar="RUN", help="a run directory or an .mcap file")
    parser.add_argument("--speed", type=float, default=1.0, help="replay speed (default 1x)")
    parser.add_argument("--start", type=float, default=0.0, metavar="S",
                        help="seek: start S seconds into the recording")  # fmt: skip
    parser.add_argument("--end", type=float, metavar="S", help="stop S seconds into it")
    parser.add_argument("--swarm", metavar="NAME", help="replay under another swarm name")
    parser.add_argument("--zenoh", help="json5 Zenoh configuration (default: the loopback one)")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT")
    parser.add_argument("--listen", action="append", metavar="ENDPOINT")
    parser.add_argument("--mode", choices=("peer", "client"))


def run(args: argparse.Namespace) -> int:
    from importlib import resources
    from pathlib import Path

    from coordinator.bus.keys import swarm_name
    from coordinator.bus.zconfig import open_session
    from coordinator.errors import ConfigError
    from coordinator.record.mcapfile import find_recording
    from coordinator.record.replay import Replayer

    if not args.speed > 0:
        raise ConfigError("<command line>", "--speed", "must be > 0")
    if args.start < 0:
        raise ConfigError("<command line>", "--start", "must be >= 0")
    if args.swarm:
        swarm_name(args.swarm)
    path = find_recording(args.run)
    zpath = args.zenoh or str(resources.files("coordinator.data").joinpath("loopback.json5"))
    listen = args.listen
    if listen is None and args.connect:
        listen = []  # a pure client of the given endpoints, as the dashboard
    session = open_session(Path(zpath), mode=args.mode, listen=listen, connect=args.connect)
    if args.connect:
        _wait_for_peer(session)
    rp = Replayer(session, path, speed=args.speed, start_s=args.start, end_s=args.end,
                  swarm=args.swarm)  # fmt: skip
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    if sys.stdin is not None and sys.stdin.isatty():
        threading.Thread(target=_pause_on_enter, args=(rp, stop), daemon=True).start()
    print(f"replaying {path} at {args.speed:g}x from {args.start:g} s", flush=True)
    try:
        n = rp.run(stop)
    finally:
        rp.close()
        session.close()
    print(f"replayed {n} messages, up to {rp.position_s():.1f} s", flush=True)
    return 0


def _wait_for_peer(session: zenoh.Session, timeout_s: float = 5.0) -> None:
    """Wait until the session reaches a peer or router (the first messages are not lost)."""
    import time

    t_end = time.monotonic() + timeout_s
    info = session.info
    while time.monotonic() < t_end and not (list(info.peers_zid()) or list(info.routers_zid())):
        time.sleep(0.05)


def _pause_on_enter(rp: Replayer, stop: threading.Event) -> None:
    for _ in sys.stdin:
        if stop.is_set():
            return
        if rp.paused:
            rp.resume()
            print(f"resumed at {rp.position_s():.1f} s", flush=True)
        else:
            rp.pause()
            print(f"paused at {rp.position_s():.1f} s (Enter resumes)", flush=True)
