"""``formup check --swarm S``: the pre-flight check, before every flight.

For each vehicle of the swarm it listens on the vehicle's link and reports, in one table: the
HEARTBEAT (autopilot, vehicle type, system and component id), the streams formup flies on
(ATTITUDE and LOCAL_POSITION_NED, requested as ``formup run`` requests them) and their rates,
the readiness (:meth:`~coordinator.link.readiness.Readiness.missing`: end of boot, EKF origin,
position, GPS, pre-arm checks), the frame origin, the hover thrust (swarm file or autopilot
parameter), the mode, the armed state, MAVLink signing and the link's counters (datagrams from
foreign addresses or ids, bad frames). It also probes Zenoh (can a session open; which agents,
claims and coordinator are alive) and the ports (a ``udpin`` port held by another process is
named with that process). Then one verdict line.

Nothing is changed on a vehicle beyond its message rates: no arming, no mode change, no
setpoint. A vehicle claimed by a running ``formup run``/``agent``
(:mod:`coordinator.runtime.claims`) is not connected: its row says which process flies it.

Rates are counted on the vehicle's own clock (``time_boot_ms`` of the messages): a rate of
``n`` messages spanning ``t_last - t_first`` ms is ``(n - 1) / (t_last - t_first) * 1000`` Hz,
so a lockstep SITL slower than real time still reports the rate the law sees. A stream is good
enough at :data:`RATE_FRACTION` of the swarm's ``rate_hz``.

Everything is bounded by ``--timeout`` (default 10 s) for the whole probe. Exit 0 when the swarm
can fly (every vehicle ready here or flown by another formup process), 3 when a vehicle is not
(unreachable, port in use, wrong system id, not ready, streams too slow, no hover thrust,
armed already), 5 when no Zenoh session could open, 2 for a bad configuration.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from coordinator.commands import swarmrun
from coordinator.config import SwarmConfig, VehicleConfig

#: a stream is good enough at this fraction of the swarm's law rate (vehicle time)
RATE_FRACTION = 0.8
#: vehicle-time span of a stream counted before its rate is trusted (s)
SPAN_S = 2.0
#: default bound of the whole probe (s)
DEFAULT_TIMEOUT_S = 10.0
#: the streams formup flies on (their rates are in the table)
STREAMS = ("ATTITUDE", "LOCAL_POSITION_NED")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--swarm", help="swarm TOML (default: the paper's swarm)")
    parser.add_argument(
        "--timeout", type=float, default=DEFAULT_TIMEOUT_S, metavar="S",
        help=f"seconds for the whole check (default {DEFAULT_TIMEOUT_S:g}); a vehicle still "
        "booting is reported with what it waits for",
    )  # fmt: skip
    swarmrun.add_bus_arguments(parser)


# ---- results ------------------------------------------------------------------------------


@dataclass
class StreamCount:
    """Messages of one type and the span of their ``time_boot_ms`` (vehicle time, ms)."""

    n: int = 0
    first_ms: int = 0
    last_ms: int = 0

    def add(self, t_ms: int) -> None:
        if self.n and t_ms < self.last_ms:  # the vehicle rebooted: count afresh
            self.n = 0
        if not self.n:
            self.first_ms = t_ms
        self.n += 1
        self.last_ms = t_ms

    @property
    def span_s(self) -> float:
        return (self.last_ms - self.first_ms) / 1000.0

    @property
    def rate_hz(self) -> float:
        """``(n - 1) / span``; NaN with fewer than two messages or no span."""
        return (self.n - 1) / self.span_s if self.n >= 2 and self.span_s > 0 else math.nan


@dataclass
class VehicleReport:
    """One row of the table: what was seen on one vehicle's link, and what stops it flying."""

    vehicle: str
    connection: str
    heartbeat: str = "-"  #: ``PX4 QUADROTOR 1/1`` (autopilot, type, system/component id)
    mode: str = "-"
    armed: str = "-"
    signing: str = "-"
    rates_hz: dict[str, float] = field(default_factory=dict)
    hover: str = "-"
    origin: str = "-"
    counters: str = "-"
    problems: list[str] = field(default_factory=list)
    flown_by: str = ""  #: the formup process that has claimed the vehicle ("": none)

    @property
    def ok(self) -> bool:
        return not self.problems

    def status(self) -> str:
        if self.flown_by:
            return f"flown by {self.flown_by}"
        return "ready" if self.ok else "; ".join(self.problems)


@dataclass
class BusReport:
    """What Zenoh said: the session, the peers, and the liveliness tokens of the swarm."""

    endpoints: str
    error: str = ""
    peers: int = 0
    coordinator: bool = False
    agents: list[str] = field(default_factory=list)
    claims: dict[str, Any] = field(default_factory=dict)  #: vehicle id -> Claim

    def line(self, swarm: str) -> str:
        if self.error:
            return f"zenoh: {self.endpoints}: not reachable: {self.error}"
        agents = ", ".join(self.agents) if self.agents else "none"
        flown = ", ".join(f"{v} ({c.describe()})" for v, c in sorted(self.claims.items()))
        return (
            f"zenoh: {self.endpoints}: session open, {self.peers} peer(s); swarm {swarm!r}: "
            f"coordinator {'alive' if self.coordinator else 'not running'}, agents alive: "
            f"{agents}; vehicles claimed: {flown or 'none'}"
        )


# ---- probes -------------------------------------------------------------------------------


def holder_of_udp_port(port: int) -> str:
    """``pid 1234 (python3)`` of the process that has the local UDP ``port`` open ("" when
    unknown: not Linux, or not allowed to look)."""
    inodes: set[str] = set()
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        with contextlib.suppress(OSError):
            for line in Path(table).read_text().splitlines()[1:]:
                cols = line.split()
                if len(cols) > 9 and int(cols[1].rsplit(":", 1)[1], 16) == port:
                    inodes.add(cols[9])
    if not inodes:
        return ""
    wanted = {f"socket:[{i}]" for i in inodes}
    me = os.getpid()
    for pid_dir in Path("/proc").iterdir():
        if not pid_dir.name.isdigit() or int(pid_dir.name) == me:
            continue
        with contextlib.suppress(OSError):
            for fd in (pid_dir / "fd").iterdir():
                with contextlib.suppress(OSError):
                    if os.readlink(fd) in wanted:
                        comm = (pid_dir / "comm").read_text().strip()
                        return f"pid {pid_dir.name} ({comm})"
    return ""


async def probe_bus(swarm: SwarmConfig, args: argparse.Namespace, settle_s: float) -> BusReport:
    """Open a Zenoh session for ``swarm`` (nothing declared), watch the liveliness tokens for
    ``settle_s`` (their history arrives within :data:`~coordinator.runtime.claims.SETTLE_S`)."""
    from coordinator.bus.session import open_bus
    from coordinator.errors import FormupError
    from coordinator.mission.api import describe_endpoints
    from coordinator.runtime import claims
    from coordinator.runtime.supervisor import COORDINATOR_ID

    zpath = swarmrun.zenoh_config_path(swarm, getattr(args, "zenoh", None))
    mode, listen, connect = args.zenoh_mode, args.listen, args.connect
    report = BusReport(describe_endpoints(zpath, mode, listen, connect))
    try:
        bus = open_bus(zpath, swarm.name, mode=mode, listen=listen, connect=connect,
                       loop=asyncio.get_running_loop())  # fmt: skip
    except FormupError as exc:
        if exc.exit_code == 2:  # a bad Zenoh file is a configuration error, not a probe result
            raise
        from coordinator.cli import _RUST_WHERE  # Zenoh's "... at /root/.cargo/.../x.rs:447."

        report.error = _RUST_WHERE.sub("", str(exc).splitlines()[0])
        return report
    try:
        watch = bus.watch_alive()
        await asyncio.sleep(settle_s)
        alive = set(watch.alive)
        watch.close()
        with contextlib.suppress(Exception):
            info = bus.session.info
            report.peers = len(list(info.peers_zid())) + len(list(info.routers_zid()))
    finally:
        bus.close()
    report.coordinator = COORDINATOR_ID in alive
    for token in sorted(alive):
        c = claims.Claim.parse(token)
        if c is None:
            if token != COORDINATOR_ID:
                report.agents.append(token)
        elif c.vehicle not in report.claims or c < report.claims[c.vehicle]:
            report.claims[c.vehicle] = c
    return report


def _enum_name(enum: str, value: int, prefix: str) -> str:
    from pymavlink.dialects.v20 import common as mavlink

    entry = mavlink.enums.get(enum, {}).get(value)
    return entry.name.removeprefix(prefix) if entry is not None else str(value)


def _describe_heartbeat(hb: Any) -> str:
    autopilot = _enum_name("MAV_AUTOPILOT", hb.autopilot, "MAV_AUTOPILOT_")
    autopilot = {"ARDUPILOTMEGA": "ArduPilot", "PX4": "PX4"}.get(autopilot, autopilot)
    kind = _enum_name("MAV_TYPE", hb.type, "MAV_TYPE_")
    return f"{autopilot} {kind} {hb.get_srcSystem()}/{hb.get_srcComponent()}"


async def probe_vehicle(
    swarm: SwarmConfig, k: int, v: VehicleConfig, frame: Any, deadline_s: float, budget_s: float
) -> VehicleReport:
    """Connect to vehicle ``v`` (index ``k``), request its streams, wait for its readiness
    until ``deadline_s`` (monotonic; ``budget_s``: the whole check's, for messages) and report;
    never arms, changes mode or sends a setpoint."""
    from coordinator.errors import ConfigError, FormupError
    from coordinator.link.connection import parse_connection
    from coordinator.link.flight import FlightConfig
    from coordinator.link.linkconfig import LinkConfig
    from coordinator.link.linkerrors import LinkTimeout
    from coordinator.link.profiles import connect_vehicle
    from coordinator.link.readiness import NotReady
    from coordinator.link.udp import PortInUse
    from coordinator.runtime.supervisor import autopilot_hover_thrust

    row = VehicleReport(f"vehicle {v.id}", v.connection)
    flight = FlightConfig(autopilot=v.autopilot, hover_thrust=v.hover_thrust or 0.0,  # type: ignore[arg-type]
                          estimate_hover=False)  # fmt: skip
    link_cfg = LinkConfig(
        target_system=v.system_id, gcs_system_id=swarm.gcs_system_id, signing_key=v.signing_key,
        frame=frame, adopt_origin=k == 0, adopt_at_ned_m=swarm.vehicles[0].initial_pos_ned_m,
    )  # fmt: skip
    try:
        ap = await connect_vehicle(v.connection, flight, link_cfg, name=row.vehicle,
                                   timeout_s=max(0.5, deadline_s - time.monotonic()))  # fmt: skip
    except PortInUse:
        spec = parse_connection(v.connection)
        who = holder_of_udp_port(spec.port) if spec.kind == "udpin" else ""
        row.problems.append(f"port in use{f' by {who}' if who else ''} ({v.connection})")
        return row
    except FormupError as exc:
        text = str(exc).removeprefix(f"{row.vehicle}: ").split(" (is the vehicle")[0]
        if text.startswith("no HEARTBEAT"):  # within what was left of the check: say the whole
            text = f"no HEARTBEAT on {v.connection} within the check's {budget_s:g} s"
            if v.signing_key is not None:  # unsigned or badly signed frames are dropped
                text += " (signing on: does the vehicle sign with this key?)"
        row.problems.append(text)
        return row
    link = ap.link
    counts = {name: StreamCount() for name in STREAMS}

    def count(m: Any) -> None:
        c = counts.get(m.get_type())
        if c is not None and m.get_srcSystem() == link.target_system:
            c.add(int(m.time_boot_ms))

    def left() -> float:
        """Seconds left of the check (at least 0.1: a last look)."""
        return max(0.1, deadline_s - time.monotonic())

    link.listeners.append(count)
    try:
        row.heartbeat = _describe_heartbeat(link.heartbeat)
        with contextlib.suppress(FormupError, TimeoutError):  # unanswered: the rates say so
            await asyncio.wait_for(ap.request_streams(max(50.0, swarm.rate_hz)), left())
        if flight.hover_thrust:
            row.hover = f"{flight.hover_thrust:.3f} (swarm file)"
        else:
            try:
                name, value = await asyncio.wait_for(autopilot_hover_thrust(ap), left())
                row.hover = f"{value:.3f} ({name})"
            except (ConfigError, LinkTimeout) as exc:
                row.hover = "unknown"
                row.problems.append(f"no hover thrust: {str(exc).removeprefix(f'{row.vehicle}: ')}")
            except TimeoutError:
                row.hover = "unknown"
                row.problems.append("no hover thrust: its parameter unread within the check")
        missing: list[str] = []
        waits: list[str] = []
        try:  # bounded twice: its own timeout, and the requests it makes before it counts
            await asyncio.wait_for(ap.wait_ready(max(0.0, left() - 0.2), waits.append), left())
        except NotReady as exc:
            missing = exc.missing
        except TimeoutError:
            missing = ap.missing()
        while time.monotonic() < deadline_s and min(c.span_s for c in counts.values()) < SPAN_S:
            await asyncio.sleep(0.1)
        if not missing:  # ready before the rates were measured: still ready?
            missing = ap.missing()
        s, hb = link.state, link.heartbeat  # the newest autopilot HEARTBEAT
        assert hb is not None  # connect_vehicle returned on the first one
        row.mode = ap.mode_name(hb.custom_mode, hb.base_mode)
        armed = bool(hb.base_mode & 128)
        row.armed = "armed" if armed else "disarmed"
        h = link.health()
        # with a key only frames signed with it pass: a HEARTBEAT proves the vehicle signs
        row.signing = f"on ({h.signing_rejected} rejected)" if v.signing_key else "off"
        # foreign: datagrams of another address once the link locked onto the vehicle (the
        # vehicle's own before its first HEARTBEAT are not counted); other ids: valid frames of
        # other (system, component) pairs (PX4 SITL sends some), dropped; bad: bad or cut frames
        foreign = link.transport.counters.foreign
        bad = h.bad_data + h.truncated
        row.counters = f"{foreign} foreign, {h.foreign_ids} other ids, {bad} bad"
        row.origin = "known" if link.origin_known else "unknown"
        need = RATE_FRACTION * swarm.rate_hz
        for name, c in counts.items():
            row.rates_hz[name] = c.rate_hz
            if name == "LOCAL_POSITION_NED" and not s.has_position:
                continue  # the readiness line says why there is no position
            if not c.rate_hz >= need:
                got = "none" if c.n == 0 else f"{c.rate_hz:.0f} Hz"
                row.problems.append(f"{name} at {got} (need >= {need:.0f} Hz)")
        if missing:
            row.problems.insert(0, f"waiting for {'; '.join(missing)}")
        if armed:
            row.problems.append("armed already (another ground station flying it?)")
        return row
    finally:
        with contextlib.suppress(ValueError):
            link.listeners.remove(count)
        await ap.close()


# ---- the command --------------------------------------------------------------------------


def _fmt_rate(r: float) -> str:
    return "-" if math.isnan(r) else f"{r:.1f}"


def format_table(rows: list[VehicleReport]) -> str:
    """One row per vehicle, columns padded; rates in Hz of vehicle time."""
    head = ("vehicle", "connection", "heartbeat", "mode", "armed", "signing", "ATT Hz",
            "LPOS Hz", "hover thrust", "origin", "link", "status")  # fmt: skip
    body = [
        (r.vehicle, r.connection, r.heartbeat, r.mode, r.armed, r.signing,
         _fmt_rate(r.rates_hz.get("ATTITUDE", math.nan)),
         _fmt_rate(r.rates_hz.get("LOCAL_POSITION_NED", math.nan)), r.hover, r.origin,
         r.counters, r.status())
        for r in rows
    ]  # fmt: skip
    widths = [max(len(str(x[i])) for x in (head, *body)) for i in range(len(head) - 1)]
    lines = []
    for cells in (head, *body):
        padded = [str(c).ljust(w) for c, w in zip(cells[:-1], widths, strict=True)]
        lines.append("  ".join([*padded, str(cells[-1])]).rstrip())
    return "\n".join(lines)


async def check(swarm: SwarmConfig, args: argparse.Namespace, timeout_s: float) -> int:
    """Probe the bus, then every unclaimed vehicle at once; print the table and the verdict;
    the exit status."""
    from coordinator.errors import EXIT_OK, EXIT_SWARM, EXIT_VEHICLE
    from coordinator.runtime import claims

    t0 = time.monotonic()
    deadline = t0 + timeout_s
    print(f"checking swarm {swarm.name!r} ({swarm.n} vehicles, {swarm.path}) for up to "
          f"{timeout_s:g} s ...", flush=True)  # fmt: skip
    bus = await probe_bus(swarm, args, min(claims.SETTLE_S, timeout_s / 4))
    frame = swarm.frame.build()
    tasks: dict[int, asyncio.Task[VehicleReport]] = {}
    rows: dict[int, VehicleReport] = {}
    for k, v in enumerate(swarm.vehicles):
        claim = bus.claims.get(str(v.id))
        if claim is not None:
            # its agent's token comes once the vehicle is ready (it may wait for vehicle 1's
            # origin, which only a running coordinator sends): said, not held against it
            up = "" if str(v.id) in bus.agents else ", its agent not ready yet"
            rows[k] = VehicleReport(f"vehicle {v.id}", v.connection,
                                    flown_by=claim.describe() + up)  # fmt: skip
        else:
            tasks[k] = asyncio.create_task(probe_vehicle(swarm, k, v, frame, deadline, timeout_s))
    for k, task in tasks.items():
        rows[k] = await task
    table = [rows[k] for k in sorted(rows)]
    print(format_table(table))
    print(bus.line(swarm.name))
    bad = [r for r in table if not r.ok]
    flown = sum(1 for r in table if r.flown_by)
    took = time.monotonic() - t0
    if bad:
        names = ", ".join(r.vehicle.removeprefix("vehicle ") for r in bad)
        print(f"verdict: NOT ready to fly: vehicle {names} not ready ({took:.1f} s)", flush=True)
        return EXIT_VEHICLE
    if bus.error:
        print(f"verdict: NOT ready to fly: Zenoh not reachable ({took:.1f} s)", flush=True)
        return EXIT_SWARM
    here = len(table) - flown
    if not here:
        what = "every vehicle flown by a running formup process"
    else:
        what = f"{here} vehicle(s) ready"
        what += f", {flown} flown by other formup processes" if flown else ""
    what += "; its coordinator is running" if bus.coordinator else ""
    print(f"verdict: ready to fly: {what} ({took:.1f} s)", flush=True)
    return EXIT_OK


def run(args: argparse.Namespace) -> int:
    from coordinator.commands.cmd import connect_timeout

    swarm, _ = swarmrun.load_swarm_and_mission(args.swarm, None)
    return asyncio.run(check(swarm, args, connect_timeout(args)))
