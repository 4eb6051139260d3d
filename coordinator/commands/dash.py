"""``formup dash``: the operator's terminal dashboard (Textual), on Zenoh only (never MAVLink).

Attach to a running swarm::

    formup dash --swarm paper                                   # configs/zenoh/loopback.json5
    formup dash --swarm paper --connect tcp/127.0.0.1:7446      # a given peer or router
    formup dash --swarm paper --zenoh configs/zenoh/client.json5
    formup dash --replay                                        # a synthetic mission, no network

Textual and the dashboard are imported inside :func:`run` only, so ``formup --help`` and every
other subcommand never load them.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

#: the Zenoh configuration shipped with formup for one host
DEFAULT_ZENOH = Path(__file__).resolve().parents[2] / "configs" / "zenoh" / "loopback.json5"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``formup dash``."""
    parser.add_argument("--swarm", metavar="NAME", help="swarm name (required unless --replay)")
    parser.add_argument(
        "--zenoh",
        type=Path,
        default=DEFAULT_ZENOH,
        metavar="CONFIG",
        help="json5 Zenoh configuration (default: configs/zenoh/loopback.json5)",
    )
    parser.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="endpoint to connect to, e.g. tcp/127.0.0.1:7446 (repeatable; replaces the "
        "file's; the dashboard then listens on nothing unless --listen is given)",
    )
    parser.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="endpoint to listen on (repeatable; replaces the file's)",
    )
    parser.add_argument(
        "--mode", choices=("peer", "client"), default=None, help="Zenoh mode (default: the file's)"
    )
    parser.add_argument(
        "--replay",
        action="store_true",
        help="replay a synthetic mission instead of attaching to a swarm (no network)",
    )
    parser.add_argument(
        "--vehicles", type=int, default=5, metavar="N", help="vehicles in the --replay mission"
    )
    parser.add_argument(
        "--refresh-hz", type=float, default=8.0, help="redraw rate, 0.5..30 (default 8)"
    )


def run(args: argparse.Namespace) -> int:
    """Open the bus (or the replay), then run the app until the operator quits."""
    from coordinator.errors import ConfigError

    if not 0.5 <= args.refresh_hz <= 30.0:
        raise ConfigError("<command line>", "--refresh-hz", "must be in 0.5..30")
    from coordinator.dashboard.app import DashApp
    from coordinator.dashboard.source import BusSource, DashSource, RecordedSource, Scenario

    tag = f"dash{os.getpid()}"
    if args.replay:
        if args.vehicles < 1:
            raise ConfigError("<command line>", "--vehicles", "must be at least 1")
        source: DashSource = RecordedSource(
            Scenario(n_vehicles=args.vehicles), swarm=args.swarm or "replay", realtime=True
        )
    else:
        if not args.swarm:
            raise ConfigError("<command line>", "--swarm", "required (or use --replay)")
        from coordinator.bus.keys import swarm_name
        from coordinator.bus.session import open_bus

        swarm_name(args.swarm)
        listen = args.listen
        if listen is None and args.connect:
            listen = []  # attach as a pure client of the given endpoints: never bind the hub
        bus = open_bus(args.zenoh, args.swarm, mode=args.mode, listen=listen, connect=args.connect)
        source = BusSource(bus, agent_id=tag)
    app = DashApp(source, refresh_hz=args.refresh_hz, id_prefix=tag)
    try:
        app.run()
    finally:
        source.close()
    return int(app.return_code or 0)
