"""Composition shared by ``formup run``, ``formup agent`` and ``formup demo``.

Builds, from a swarm (and optional mission) configuration, the bus, the law settings and a
:class:`~coordinator.runtime.supervisor.Supervisor` hosting the chosen vehicles' agents, and
runs it until the mission ends or Ctrl-C (then every vehicle holds and lands).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import signal
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

from coordinator.config import SwarmConfig
from coordinator.mission.file import MissionConfig

if TYPE_CHECKING:  # imported where they are used (the CLI starts without the runtime)
    from coordinator.bus.session import Bus
    from coordinator.law.kernel import LawSettings
    from coordinator.runtime.supervisor import Supervisor


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """Zenoh options common to every networked command."""
    parser.add_argument("--zenoh", help="Zenoh json5 config (default: the swarm file's, or "
                        "configs/zenoh/loopback.json5)")  # fmt: skip
    parser.add_argument("--listen", action="append", help="Zenoh listen endpoint (repeatable)")
    parser.add_argument("--connect", action="append", help="Zenoh connect endpoint (repeatable)")
    parser.add_argument("--zenoh-mode", choices=("peer", "client"), help="override the mode")


def add_time_base_argument(parser: argparse.ArgumentParser) -> None:
    """``--time-base vehicle|wall``: override the swarm file's ``time_base``."""
    parser.add_argument(
        "--time-base", choices=("vehicle", "wall"),
        help="the clock of the law, references and mission: the vehicles' telemetry time "
        "(a lockstep SITL at any speed flies as in real time) or the wall clock (default: the "
        "swarm file's time_base)",
    )  # fmt: skip


def parse_vehicles(swarm: SwarmConfig, text: str | None) -> list[int] | None:
    """``--vehicles 1,3``: the ids (ConfigError naming an unknown one); None when not given."""
    from coordinator.errors import ConfigError

    if not text:
        return None
    known = {v.id for v in swarm.vehicles}
    try:
        ids = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ConfigError("<command line>", "--vehicles", f"{text!r}: ids like 1,3") from None
    for vid in ids:
        if vid not in known:
            raise ConfigError(swarm.path, "vehicle", f"no vehicle with id {vid} (have "
                              f"{sorted(known)})")  # fmt: skip
    return ids or None


def add_ready_argument(parser: argparse.ArgumentParser) -> None:
    """``--ready-timeout S``: how long each vehicle may take to become ready to arm."""
    parser.add_argument(
        "--ready-timeout", type=float, default=90.0, metavar="S",
        help="seconds each vehicle may take to be ready to arm (EKF origin, position, pre-arm "
        "checks, GPS; ArduPilot SITL needs ~45 s after boot); default 90",
    )  # fmt: skip


def add_timeout_arguments(parser: argparse.ArgumentParser) -> None:
    """``--connect-timeout S``, ``--takeoff-timeout S``: how long each vehicle may take to send
    its first HEARTBEAT, and to climb to the swarm's altitude."""
    parser.add_argument(
        "--connect-timeout", type=float, default=15.0, metavar="S",
        help="seconds each vehicle may take to send its first HEARTBEAT; default 15",
    )  # fmt: skip
    parser.add_argument(
        "--takeoff-timeout", type=float, default=20.0, metavar="S",
        help="seconds each vehicle may take to climb to the swarm's altitude; default 20",
    )  # fmt: skip


def check_timeouts(args: argparse.Namespace) -> dict[str, float]:
    """``{"connect_timeout_s": ..., "takeoff_timeout_s": ...}`` of the command line
    (ConfigError unless positive)."""
    from coordinator.errors import ConfigError

    out = {}
    for name, default in (("connect", 15.0), ("takeoff", 20.0)):
        value = float(getattr(args, f"{name}_timeout", default))
        if not value > 0:
            raise ConfigError("<command line>", f"--{name}-timeout", f"{value:g} must be > 0 s")
        out[f"{name}_timeout_s"] = value
    return out


def check_ready_timeout(args: argparse.Namespace) -> float:
    """The ``--ready-timeout`` value (ConfigError unless positive)."""
    from coordinator.errors import ConfigError

    value = float(getattr(args, "ready_timeout", 90.0))
    if not value > 0:
        raise ConfigError("<command line>", "--ready-timeout", f"{value:g} must be > 0 s")
    return value


def add_record_argument(parser: argparse.ArgumentParser) -> None:
    """``--record DIR`` / ``--no-record``: where the run records (coordinator.record.rundir)."""
    parser.add_argument(
        "--record", metavar="DIR",
        help="record the run there (default runs/<UTC timestamp>/): one .tlog per vehicle, "
        "the bus in bus.mcap, and flight.npz/flight.csv (20 Hz, mission time) at the end",
    )  # fmt: skip
    parser.add_argument("--no-record", action="store_true", help="record nothing")


def dashboard_endpoints(zenoh_path: object, args: argparse.Namespace) -> list[str]:
    """Where the dashboard's session connects: the endpoints the supervisor's session listens
    on, then those it connects to (command-line overrides first, else the config file's)."""
    import json

    from coordinator.bus.zconfig import load_config

    cfg = load_config(
        str(zenoh_path), mode=getattr(args, "zenoh_mode", None),
        listen=getattr(args, "listen", None), connect=getattr(args, "connect", None),
    )  # fmt: skip
    out: list[str] = []
    for key in ("listen/endpoints", "connect/endpoints"):
        value = json.loads(cfg.get_json(key))
        if isinstance(value, dict):  # per-mode endpoints: {router: [...], peer: [...], ...}
            mode = json.loads(cfg.get_json("mode"))
            value = value.get(mode, [])
        out += [str(e) for e in value if str(e) not in out]
    return out


def start_recording(swarm: SwarmConfig, args: argparse.Namespace, bus: bool = True) -> Any:
    """The run's :class:`~coordinator.record.rundir.RunRecording` (None with ``--no-record``):
    tlogs, and with ``bus`` a ``formup record`` child on this process's Zenoh endpoints (call
    it once this process's bus is open)."""
    if getattr(args, "no_record", False):
        return None
    from coordinator.record.rundir import RunRecording, new_run_dir

    where = getattr(args, "record", None)
    directory = Path(where) if where else new_run_dir()
    directory.mkdir(parents=True, exist_ok=True)
    rec = RunRecording(directory)
    if bus:
        zpath = zenoh_config_path(swarm, getattr(args, "zenoh", None))
        mode = getattr(args, "zenoh_mode", None)
        rec.start_bus_recorder(swarm.name, zpath, dashboard_endpoints(zpath, args), mode)
    print(f"recording to {directory}", flush=True)
    return rec


class ClaimedRecording:
    """The run's recording (:func:`start_recording`), started only once the supervisor has
    claimed its vehicles (its ``on_claimed``): a process that stops at its claim (a second
    ``formup agent --vehicle 2``) creates no run directory and prints only its one line.
    :meth:`on_link` is the links' ``LinkConfig.on_link`` (they open after the claim);
    :attr:`rec` the :class:`~coordinator.record.rundir.RunRecording` (None: not started, or
    ``--no-record``)."""

    def __init__(self, swarm: SwarmConfig, args: argparse.Namespace, bus: bool = True) -> None:
        self.swarm, self.args, self.bus = swarm, args, bus
        self.rec: Any = None

    def attach(self, supervisor: Any) -> None:
        supervisor.on_claimed = self.start

    def start(self) -> None:
        if self.rec is None:
            self.rec = start_recording(self.swarm, self.args, self.bus)

    def on_link(self, link: object) -> None:
        if self.rec is not None:
            self.rec.on_link(link)


def finish_recording(rec: Any, supervisor: Supervisor | None) -> None:
    """Close the run's recording (and write the supervisor's flight.npz/csv into it)."""
    if rec is None:
        return
    paths = write_recording(supervisor, rec.directory) if supervisor is not None else []
    for path in rec.close() + paths:
        print(f"wrote {path}", flush=True)


def write_recording(
    supervisor: Supervisor, out_dir: str | Path, stem: str = "flight"
) -> list[Path]:
    """Write the supervisor's :class:`~coordinator.runtime.supervisor.Recording` as
    ``<stem>.npz`` (``t_s`` (T,), ``pos_ned_m``/``euler_rad`` (T, N, 3), ``ref_m`` (T, 2) and
    ``slots_m`` (T, N, 2) in the paper's axes, ``weights`` (N,), ``formation_error_m`` (T, N),
    ``centroid_error_m`` (T,), ``stride`` (record ticks per sample at the end: > 1 after the
    recording halved its rate)) and ``<stem>.csv`` (one row per sample: time, reference,
    centroid error, worst formation error, then per vehicle n, e, d and its formation error).
    An empty recording (the mission clock never started) writes nothing and returns ``[]``."""
    import numpy as np

    from coordinator.law.metrics import centroid_errors, formation_errors
    from coordinator.offline import write_csv

    rec = supervisor.recording
    if not rec.t_s:
        return []
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t = np.asarray(rec.t_s, dtype=float)
    pos = np.asarray(rec.pos_ned_m, dtype=float)
    ref = np.asarray(rec.ref_m, dtype=float)
    slots = np.asarray(rec.slots_m, dtype=float)
    w = np.asarray(supervisor.weights, dtype=float)
    with np.errstate(invalid="ignore"):
        form = formation_errors(pos[..., :2], slots, w)  # paper x, y = NED north, east
        cm = centroid_errors(pos[..., :2], ref, w)
    npz = out / f"{stem}.npz"
    np.savez_compressed(
        npz, t_s=t, pos_ned_m=pos, euler_rad=np.asarray(rec.euler_rad, dtype=float), ref_m=ref,
        slots_m=slots, weights=w, formation_error_m=form, centroid_error_m=cm,
        stride=np.int64(rec.stride),
    )  # fmt: skip
    path = out / f"{stem}.csv"
    write_csv(path, t, ref, pos, form, cm)
    return [npz, path]


def zenoh_config_path(swarm: SwarmConfig, override: str | None) -> Path:
    """The Zenoh config file: --zenoh, else the swarm's [zenoh] config, else the packaged one."""
    if override:
        return Path(override)
    if swarm.zenoh_config is not None:
        return Path(swarm.zenoh_config)
    return Path(str(resources.files("coordinator.data").joinpath("loopback.json5")))


def load_swarm_and_mission(
    swarm_path: str | None, mission_path: str | None
) -> tuple[SwarmConfig, MissionConfig | None]:
    """Load --swarm and/or --mission (a mission names its swarm; --swarm then overrides it)."""
    from coordinator import swarmfile
    from coordinator.mission import file as mission_file

    mission = mission_file.load_mission(mission_path) if mission_path else None
    if swarm_path:
        swarm = swarmfile.load_swarm(swarm_path)
    elif mission is not None:
        swarm = mission.swarm
    else:
        swarm = mission_file.load_default_mission().swarm
    return swarm, mission


def mission_commands(mission: MissionConfig) -> list[tuple[str, dict[str, Any]]]:
    """The mission's steps as ``(command, args)`` for the coordinator's executor."""
    from coordinator.mission import steps as steps_mod

    out: list[tuple[str, dict[str, Any]]] = []
    for k, step in enumerate(mission.steps):
        command, args = steps_mod.to_command(step)
        name = args.get("label") or command
        if command == "track" and not args.get("label"):
            name = f"track {args['reference'].get('kind', '')}".strip()
        args["label"] = f"{k + 1} {name}"
        out.append((command, args))
    return out


def law_settings(swarm: SwarmConfig, law: str | None = None) -> LawSettings:
    """The :class:`coordinator.law.kernel.LawSettings` every agent of ``swarm`` flies: the law
    ``law`` (default the file's), both laws' gains, the inner loop the swarm file gives (its tilt
    limit ``law.tilt_max_deg``, the autopilot profile's by default) and the outer loop's tilt bound
    set to the same limit."""
    from coordinator.law.kernel import LawSettings
    from coordinator.law.outer import OuterGains

    inner = swarm.law.inner
    return LawSettings(
        kind=law or swarm.law.kind, a=swarm.law.a, b=swarm.law.b, inner=inner,
        outer=OuterGains(tilt_max_rad=inner.tilt_max_rad), altitude_m=swarm.altitude_m,
    )  # fmt: skip


def build_supervisor(
    swarm: SwarmConfig,
    mission: MissionConfig | None,
    hosted_ids: list[int] | None,
    bus: Bus,
    law: str | None = None,
    topology: str | None = None,
    auto_takeoff: bool = True,
    on_link: Any = None,
    time_base: str | None = None,
    ready_timeout_s: float = 90.0,
    command: str = "run",
    timeouts: dict[str, float] | None = None,
) -> Any:
    """A Supervisor for the vehicles ``hosted_ids`` (1-based; None: every vehicle that no other
    process flies: :mod:`coordinator.runtime.claims`) of ``swarm``.

    With a mission, the coordinator runs its steps after arm and takeoff, lands and returns."""
    from coordinator.link.flight import FlightConfig
    from coordinator.link.linkconfig import LinkConfig
    from coordinator.mission import steps as steps_mod
    from coordinator.runtime.plan import Plan
    from coordinator.runtime.supervisor import HostedVehicle, Supervisor

    ids = [str(v.id) for v in swarm.vehicles]
    wanted = set(hosted_ids) if hosted_ids else {v.id for v in swarm.vehicles}
    frame = swarm.frame.build()  # one swarm frame shared by this process's links
    limits = timeouts or {}
    hosted = [
        HostedVehicle(
            index=k, vehicle_id=str(v.id), connection=v.connection, system_id=v.system_id,
            flight=FlightConfig(
                autopilot=v.autopilot, hover_thrust=v.hover_thrust or 0.0, estimate_hover=False,  # type: ignore[arg-type]
                connect_timeout_s=limits.get("connect_timeout_s", FlightConfig.connect_timeout_s),
                takeoff_timeout_s=limits.get("takeoff_timeout_s", FlightConfig.takeoff_timeout_s),
            ),
            link=LinkConfig(target_system=v.system_id, gcs_system_id=swarm.gcs_system_id,
                            signing_key=v.signing_key, frame=frame, adopt_origin=k == 0,
                            adopt_at_ned_m=swarm.vehicles[0].initial_pos_ned_m,
                            on_link=on_link, velocity_source=v.velocity_source),
        )
        for k, v in enumerate(swarm.vehicles)
        if v.id in wanted
    ]  # fmt: skip
    plan = Plan(swarm.build_graph(topology), swarm.build_formation(), law_settings(swarm, law))
    sup: Any = None

    def check(step: object) -> None:
        steps_mod.check_step(
            step, swarm, plan.graph, start_m=sup.reference_point(),  # type: ignore[arg-type]
            slots_m=plan.slots_m(sup.clock.now_s()),
        )  # fmt: skip

    from coordinator.runtime.clock import MonotonicClock
    from coordinator.runtime.vehicleclock import VehicleClock

    vehicle_time = (time_base or swarm.time_base) == "vehicle"
    sup = Supervisor(
        bus, ids, hosted, plan, mission_commands(mission) if mission is not None else (),
        auto_takeoff=auto_takeoff, exit_when_done=mission is not None, rate_hz=swarm.rate_hz,
        check_step=check, clock=VehicleClock() if vehicle_time else MonotonicClock(),
        ready_timeout_s=ready_timeout_s, host_free_only=not hosted_ids, command=command,
    )  # fmt: skip
    return sup


def open_bus_for(swarm: SwarmConfig, args: argparse.Namespace) -> Bus:
    """Open the Zenoh bus with the command line's overrides."""
    from coordinator.bus.session import open_bus

    return open_bus(
        zenoh_config_path(swarm, getattr(args, "zenoh", None)), swarm.name,
        mode=getattr(args, "zenoh_mode", None), listen=getattr(args, "listen", None),
        connect=getattr(args, "connect", None),
    )  # fmt: skip


async def fly(supervisor: Supervisor) -> None:
    """Run the supervisor; SIGINT/SIGTERM ask it to stop (then it holds and lands)."""
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, supervisor.stop)
    await supervisor.run()


def phase_table(supervisor: Supervisor, mission: MissionConfig) -> str:
    """The per-phase table of the offline runner, on the networked run's recording."""
    import numpy as np

    from coordinator.law.frames import ned_to_paper
    from coordinator.law.metrics import tilt_rad
    from coordinator.offline import format_table, phase_metrics

    rec = supervisor.recording
    if len(rec.t_s) < 2:
        return "(no recording: the mission clock never started)"
    pos = ned_to_paper(np.array(rec.pos_ned_m))
    eul = np.array(rec.euler_rad)
    tilt = tilt_rad(eul)
    ref = np.array(rec.ref_m)
    phases = [(label, t0, t1) for label, t0, t1, _ in supervisor.executor.timeline
              if np.isfinite(t0) and t1 - t0 > 0.5]  # fmt: skip
    metrics = phase_metrics(
        np.array(rec.t_s), pos, ref, supervisor.slots, supervisor.weights,
        phases, tilt_rad=tilt,
    )  # fmt: skip
    return format_table(metrics)
