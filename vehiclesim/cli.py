"""Command line of vehiclesim, shared by ``python -m vehiclesim`` and ``formup sim``."""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import sys
import time
import tomllib
from collections.abc import Sequence
from pathlib import Path

from coordinator.errors import ConfigError, FormupError
from vehiclesim.estimator import MODELS
from vehiclesim.fleet import Fleet
from vehiclesim.fleetconfig import PX4_HOME, FleetConfig
from vehiclesim.gcslink import GCS_BIND_PORT_BASE, GCS_REMOTE
from vehiclesim.realtime import STATUS_INTERVAL_S, RealTimeStatus


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``formup sim`` / ``python -m vehiclesim``."""
    p.add_argument("--count", "-n", type=int, default=1, help="number of vehicles (default 1)")
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4")
    p.add_argument("--sysid-base", type=int, default=1, help="system id of vehicle 0")
    p.add_argument("--bind-host", default="127.0.0.1")
    p.add_argument("--bind-port-base", type=int, default=14580, help="vehicle i binds base+i")
    p.add_argument("--remote-host", default="127.0.0.1")
    p.add_argument("--remote-port-base", type=int, default=14540, help="vehicle i sends to base+i")
    p.add_argument(
        "--listen-only",
        action="store_true",
        help="send nothing until a client talks; answer the first datagram's source",
    )
    p.add_argument("--rate", type=float, default=250.0, help="physics rate, Hz (default 250)")
    p.add_argument(
        "--realtime-factor", type=float, default=None,
        help="sim time per wall time (default 1; with --sync-gcs: a ceiling, none by default)",
    )  # fmt: skip
    p.add_argument(
        "--sync-gcs", action="store_true",
        help="in step with the ground station: as fast as allowed, each telemetry tick held "
        "until every vehicle flying attitude targets has the answer to it (vehiclesim.sync)",
    )  # fmt: skip
    p.add_argument(
        "--sync-timeout", type=float, default=0.5,
        help="--sync-gcs: wall seconds a tick waits for the answers before it goes on",
    )  # fmt: skip
    p.add_argument("--lockstep", action="store_true", help="run as fast as the CPU allows")
    p.add_argument("--duration", type=float, default=None, help="stop after this sim time, s")
    p.add_argument(
        "--burst-telemetry",
        action="store_true",
        help="send all the telemetry due in a physics tick at its end (default: each vehicle's "
        "datagram at its own phase within the tick, as independent autopilots)",
    )
    p.add_argument(
        "--positions",
        default=None,
        help='initial NED positions, JSON: "[[0,0,0],[0,2,0]]" (default: a line, --spacing)',
    )
    p.add_argument("--spacing", type=float, default=2.0, help="east spacing of the default line")
    p.add_argument(
        "--gcs-link",
        action="store_true",
        help="also PX4 SITL's GCS link: vehicle i binds --gcs-bind-port-base + i (18570 + i) "
        "and sends to --gcs-remote (127.0.0.1:14550), for QGroundControl or MAVProxy",
    )
    p.add_argument("--gcs-bind-port-base", type=int, default=GCS_BIND_PORT_BASE)
    p.add_argument("--gcs-remote", default=":".join(map(str, GCS_REMOTE)), help="HOST:PORT")
    p.add_argument("--config", type=Path, default=None, help="TOML file with these options")
    p.add_argument("--home", default=None, help="lat,lon,alt of the origin (PX4 SITL's default)")
    p.add_argument("--hover-thrust", type=float, default=0.5)
    p.add_argument(
        "--param", action="append", default=[], metavar="NAME=VALUE", help="set a parameter"
    )
    p.add_argument(
        "--estimator", choices=tuple(MODELS), default="none",
        help="add a real autopilot's estimator error to the reported position and velocity "
        "(vehiclesim.estimator; not to the dynamics; default none: the truth)",
    )  # fmt: skip
    p.add_argument(
        "--estimator-tilt", action="store_true",
        help="the autopilot also flies its attitude estimate, off the truth by the model's "
        "roll/pitch error (changes the dynamics; px4-sih and px4-sih-trim only)",
    )  # fmt: skip
    p.add_argument(
        "--seed", type=int, default=0,
        help="random seed of the dynamics' noise (if any) and of the estimator error",
    )  # fmt: skip
    p.add_argument("--quiet", action="store_true")
    p.add_argument(
        "--status-interval",
        type=float,
        default=STATUS_INTERVAL_S,
        metavar="S",
        help="seconds between status lines: real-time factor, late ticks, datagrams/s "
        f"(default {STATUS_INTERVAL_S:g}; 0: only at exit)",
    )
    p.add_argument(
        "--signing-key", default=None, metavar="HEX",
        help="MAVLink 2 signing key of every vehicle (64 hex digits), as SETUP_SIGNING sets it",
    )  # fmt: skip


_TOML_KEYS = {
    "count", "autopilot", "sysid_base", "bind_host", "bind_port_base", "remote_host",
    "remote_port_base", "listen_only", "rate", "realtime_factor", "lockstep", "positions",
    "burst_telemetry", "spacing", "home", "hover_thrust", "params", "gcs_link",
    "gcs_bind_port_base", "gcs_remote", "sync_gcs", "sync_timeout", "estimator", "seed",
    "estimator_tilt",
}  # fmt: skip


def _ned3(p: Sequence[float]) -> tuple[float, float, float]:
    """One ``--positions`` entry: [north, east, down] m."""
    if len(p) != 3:
        raise ConfigError("<command line>", "--positions", f"{p!r} is not [north, east, down]")
    return (float(p[0]), float(p[1]), float(p[2]))


def config_from_args(args: argparse.Namespace) -> FleetConfig:
    """Build the :class:`FleetConfig` (a ``--config`` TOML file gives defaults)."""
    values = dict(vars(args))
    params: dict[str, float] = {}
    source = "<command line>"  # of the estimator's name, for its error
    if args.config is not None:
        path = str(args.config)
        try:
            data = tomllib.loads(Path(args.config).read_text())
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise ConfigError(path, "<file>", str(exc)) from None
        for key, value in data.items():
            if key not in _TOML_KEYS:
                raise ConfigError(path, key, "unknown key")
            if key == "estimator":
                source = path
            if key == "params":
                params.update({str(k): float(v) for k, v in value.items()})
            else:
                values[key] = value
    for item in args.param:
        name, sep, value = item.partition("=")
        try:
            params[name] = float(value)
        except ValueError:
            raise ConfigError("<command line>", f"--param {item}", "expected NAME=VALUE") from None
        if not sep:
            raise ConfigError("<command line>", f"--param {item}", "expected NAME=VALUE")
    positions = values.get("positions")
    if isinstance(positions, str):
        try:
            positions = json.loads(positions)
        except json.JSONDecodeError as exc:
            raise ConfigError("<command line>", "--positions", str(exc)) from None
    home = values.get("home")
    if home is None:
        home = PX4_HOME
    elif isinstance(home, str):
        home = tuple(float(x) for x in home.split(","))
    if len(home) != 3:
        raise ConfigError("<command line>", "--home", "expected lat,lon,alt")
    gcs_host, _, gcs_port = str(values["gcs_remote"]).rpartition(":")
    if not gcs_host or not gcs_port.isdigit():
        raise ConfigError("<command line>", "--gcs-remote", "expected HOST:PORT")
    count = int(values["count"])
    if count < 1:
        raise ConfigError("<command line>", "--count", "must be >= 1")
    sync = bool(values["sync_gcs"])
    rtf = values["realtime_factor"]
    if not float(values["sync_timeout"]) > 0:
        raise ConfigError("<command line>", "--sync-timeout", "must be > 0 s")
    if rtf is not None and not float(rtf) > 0:
        raise ConfigError("<command line>", "--realtime-factor", "must be > 0")
    return FleetConfig(
        count=count,
        autopilot=values["autopilot"],
        sysid_base=int(values["sysid_base"]),
        bind_host=values["bind_host"],
        bind_port_base=int(values["bind_port_base"]),
        remote_host=values["remote_host"],
        remote_port_base=None if values["listen_only"] else int(values["remote_port_base"]),
        physics_rate_hz=float(values["rate"]),
        realtime_factor=1.0 if rtf is None else float(rtf),
        lockstep=bool(values["lockstep"]),
        sync_gcs=sync,
        sync_timeout_s=float(values["sync_timeout"]),
        sync_max_speed=math.inf if rtf is None or not sync else float(rtf),
        pace_telemetry=not values["burst_telemetry"],
        positions_ned_m=None if positions is None else tuple(_ned3(p) for p in positions),
        spacing_m=float(values["spacing"]),
        home_lat_deg=float(home[0]),
        home_lon_deg=float(home[1]),
        home_alt_m=float(home[2]),
        hover_thrust=float(values["hover_thrust"]),
        params=tuple(params.items()),
        gcs_bind_port_base=int(values["gcs_bind_port_base"]) if values["gcs_link"] else None,
        gcs_remote=(gcs_host, int(gcs_port)),
        estimator=_estimator(values.get("estimator", "none"), source),
        seed=int(values.get("seed", 0)),
        estimator_tilt=bool(values.get("estimator_tilt", False)),
    )


def _estimator(name: object, source: str) -> str:
    """``--estimator`` (or the TOML key, from ``source``): one of
    :data:`vehiclesim.estimator.MODELS`."""
    if name not in MODELS:
        raise ConfigError(source, "estimator", f"{name!r}: expected one of {', '.join(MODELS)}")
    return str(name)


def _signing_key(args: argparse.Namespace) -> bytes | None:
    text = getattr(args, "signing_key", None)
    if text is None:
        return None
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != 32:
        raise ConfigError("<command line>", "--signing-key", "expected 64 hexadecimal digits")
    return key


def run(args: argparse.Namespace) -> int:
    """Start the fleet, print one line per vehicle, run until interrupted."""
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s: %(message)s")
    config = config_from_args(args)
    key = _signing_key(args)
    fleet = Fleet(config)
    try:
        if key is not None:
            for ep in fleet.endpoints:
                ep.enable_signing(key)
        for i, ep in enumerate(fleet.endpoints):
            port = fleet.ports[i]
            if config.remote_port_base is None:
                to = "answers the first sender"
                url = f"udpout://{config.bind_host}:{port}"
            else:
                rport = config.remote_port_base + i
                to = f"sends to {config.remote_host}:{rport}"
                url = f"udpin://0.0.0.0:{rport}"
            if not args.quiet or i < 10:
                print(
                    f"vehicle {i} sysid {ep.sysid} {config.autopilot}: "
                    f"binds {config.bind_host}:{port}, {to}; connect with {url}",
                    flush=True,
                )
        if config.gcs_bind_port_base is not None:
            h, p = config.gcs_remote
            print(f"GCS link: vehicle i binds {config.bind_host}:{config.gcs_bind_port_base}+i, "
                  f"sends to {h}:{p}", flush=True)  # fmt: skip
        if args.quiet and config.count > 10:
            print(f"... {config.count - 10} more vehicles", flush=True)
        print("vehiclesim ready", flush=True)
        # SIGINT too, explicitly: started in the background (a shell's `&`, a test worker) it is
        # inherited ignored and Python raises no KeyboardInterrupt
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: fleet.stop())

        def show(status: RealTimeStatus, label: str = "") -> None:
            print(status.line(label), flush=True)

        interval = args.status_interval if args.status_interval > 0 else math.inf
        t0 = time.perf_counter()
        try:
            total = fleet.run(args.duration, on_status=show, status_interval_s=interval)
        except KeyboardInterrupt:  # Ctrl-C ends run() before it returns its totals
            total = fleet.status(time.perf_counter() - t0)
        show(total, "at exit")
        if fleet.sync is not None:
            print(f"vehiclesim: {fleet.sync.summary()}", flush=True)
    finally:
        fleet.close()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m vehiclesim``."""
    parser = argparse.ArgumentParser(prog="vehiclesim", description="simulated MAVLink vehicles")
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except FormupError as exc:
        print(f"vehiclesim: {exc}", file=sys.stderr)
        return 2
