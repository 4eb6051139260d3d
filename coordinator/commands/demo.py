"""``formup demo``: the paper's mission end to end on the embedded default configuration.

Starts vehiclesim (three PX4-like MAVLink vehicles on UDP, PX4 SITL's port layout) in its own
process, the coordinator with every agent in this one (Zenoh on loopback), and flies the paper's
mission (hold, move along x, sinusoid, hold); at the end it prints the per-phase table measured
on the networked run.

With a terminal (stdout a tty, no ``--headless``) the operator watches the mission on the
Textual dashboard: the supervisor runs its own asyncio loop on a background thread, the
dashboard runs in the main thread on its own Zenoh session connected to the supervisor's
endpoints (the first session binds ``tcp/127.0.0.1:7446``, the dashboard's listens on nothing and
connects to it). The app closes when the mission ends; ``q`` or Ctrl-C (a key in the app, or
SIGINT/SIGTERM) closes it early and stops the supervisor, which lands every vehicle. The
supervisor's log lines are held while the app owns the screen and printed after it.
Without a terminal or with ``--headless``: one line of metrics every two seconds instead.

``--sim-time`` flies on sim time: vehiclesim holds each telemetry tick until the coordinator has
answered it (``vehiclesim --sync-gcs``, at most ``--max-speed`` sim seconds per wall second) and
the mission runs on the vehicles' clock (``time_base = "vehicle"``), so the figures are the same
on any machine at any load; a slow machine only takes longer.

``--mission FILE`` flies another mission (its swarm, unless ``--swarm FILE``); with ``--zenoh``
(or ``--listen``/``--connect``) and a swarm of free udpin ports several demos run side by side.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from typing import IO, TYPE_CHECKING, Any, ClassVar

from coordinator.commands import swarmrun

if TYPE_CHECKING:
    from coordinator.config import SwarmConfig
    from coordinator.runtime.supervisor import Supervisor


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--mission", help="mission TOML (default: the embedded paper mission)")
    parser.add_argument("--swarm", help="swarm TOML (default: the mission's swarm)")
    parser.add_argument("--law", choices=("A", "B"), help="override the swarm's law")
    parser.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4",
                        help="vehiclesim personality")  # fmt: skip
    parser.add_argument("--estimator", choices=("none", "px4-sih", "ardupilot-sitl"),
                        default="none", help="vehiclesim reports its truth plus this "
                        "SITL's measured estimator error (vehiclesim --estimator)")  # fmt: skip
    parser.add_argument("--headless", action="store_true",
                        help="plain metrics lines (also when not on a terminal)")  # fmt: skip
    parser.add_argument("--refresh-hz", type=float, default=8.0,
                        help="dashboard redraw rate, 0.5..30 (default 8)")  # fmt: skip
    parser.add_argument("--sim-time", action="store_true",
                        help="fly in step with the coordinator, on the vehicles' clock: the same "
                        "figures on any machine (vehiclesim --sync-gcs)")  # fmt: skip
    parser.add_argument("--max-speed", type=float, default=10.0,
                        help="--sim-time: at most this many sim seconds per wall second "
                        "(default 10)")  # fmt: skip
    swarmrun.add_ready_argument(parser)
    swarmrun.add_record_argument(parser)
    swarmrun.add_bus_arguments(parser)


# --sim-time: wall seconds a vehiclesim tick waits for the coordinator's answer before it goes
# on. The coordinator runs in one process here and answers within milliseconds; 5 s only runs
# out when it stalls, and a wait that ran out excuses the vehicle until its next answer.
SIM_TIME_SYNC_TIMEOUT_S = 5.0


def _port(connection: str) -> int:
    return int(connection.rsplit(":", 1)[1])


def start_vehiclesim(
    swarm: SwarmConfig,
    autopilot: str,
    output: IO[bytes] | None = None,
    estimator: str = "none",
    sim_time_max_speed: float | None = None,
) -> subprocess.Popen[bytes]:
    """``python -m vehiclesim`` for the swarm's vehicles (their udpin ports as remote ports);
    its stdout and stderr go to ``output`` (None: inherited); ``estimator``: vehiclesim's
    ``--estimator``; ``sim_time_max_speed``: in step with the coordinator (``--sync-gcs``) at
    most that fast (None: paced real time)."""
    vehicles = swarm.vehicles
    ports = [_port(v.connection) for v in vehicles]
    if ports != list(range(ports[0], ports[0] + len(ports))):
        raise SystemExit("formup demo: the swarm's vehicles need consecutive udpin ports")
    positions = [list(v.initial_pos_ned_m) for v in vehicles]
    cmd = [
        sys.executable, "-m", "vehiclesim", "--count", str(len(vehicles)),
        "--autopilot", autopilot, "--sysid-base", str(vehicles[0].system_id),
        "--remote-port-base", str(ports[0]),
        "--bind-port-base", str(ports[0] + max(40, len(ports))),  # clear of the swarm's ports
        "--positions", json.dumps(positions), "--quiet", "--estimator", estimator,
    ]  # fmt: skip
    if sim_time_max_speed is not None:
        cmd += ["--sync-gcs", "--realtime-factor", str(sim_time_max_speed),
                "--sync-timeout", str(SIM_TIME_SYNC_TIMEOUT_S)]  # fmt: skip
    return subprocess.Popen(cmd, stdout=output, stderr=output)


async def _report(sup: Supervisor, period_s: float = 2.0) -> None:
    """One line of metrics every ``period_s`` while the mission runs."""
    while True:
        await asyncio.sleep(period_s)
        t = sup.mission_time_s()  # on the supervisor's clock: the vehicles' on sim time
        if math.isnan(t):
            continue
        m = sup.metrics()
        worst = max(m.vehicle_err_m.values()) if m.vehicle_err_m else math.nan
        lat = [v for v in m.loop_latency_s.values() if not math.isnan(v)]
        print(
            f"t={t:6.1f} s  formation err max {worst * 100:6.1f} cm  centroid err "
            f"{m.centroid_err_m * 100:6.1f} cm  lambda2 {m.lambda2:.2f}  loop latency "
            f"{(max(lat) if lat else math.nan) * 1e3:5.2f} ms",
            flush=True,
        )


async def _fly_with_report(sup: Supervisor) -> None:
    reporter = asyncio.create_task(_report(sup))
    try:
        await swarmrun.fly(sup)
    finally:
        reporter.cancel()


# ------------------------------------------------------------------------- dashboard mode


#: the interpreter's thread switch interval while the dashboard shares the process (s)
SWITCH_INTERVAL_S = 0.001


class HeldLines:
    """The supervisor's ``on_line``: lines are held while the dashboard owns the terminal, then
    :meth:`release` prints them and every later line at once (thread-safe)."""

    def __init__(self, write: Callable[[str], None] | None = None) -> None:
        self.held: list[str] = []
        self.live = False
        self._write = write or (lambda line: print(line, flush=True))
        self._lock = threading.Lock()

    def __call__(self, line: str) -> None:
        with self._lock:
            if self.live:
                self._write(line)
            else:
                self.held.append(line)

    def release(self) -> None:
        with self._lock:
            for line in self.held:
                self._write(line)
            self.held.clear()
            self.live = True


class SupervisorThread(threading.Thread):
    """Runs ``supervisor.run()`` on its own asyncio loop; ``error`` is what it raised."""

    def __init__(self, supervisor: Any) -> None:
        super().__init__(name="formup-supervisor")
        self.supervisor = supervisor
        self.loop = asyncio.new_event_loop()
        self.error: BaseException | None = None

    def run(self) -> None:
        asyncio.set_event_loop(self.loop)
        try:
            self.loop.run_until_complete(self.supervisor.run())
        except BaseException as exc:  # handed to the main thread, re-raised there
            self.error = exc
        finally:
            with contextlib.suppress(Exception):
                self.loop.run_until_complete(self.loop.shutdown_asyncgens())
            self.loop.close()

    def stop(self) -> None:
        """Ask the supervisor to stop (from any thread): it holds and lands every vehicle."""
        with contextlib.suppress(RuntimeError):  # the loop is closed: it has stopped already
            self.loop.call_soon_threadsafe(self.supervisor.stop)


def _worse(a: float, b: float) -> float:
    """The larger of ``a`` and ``b``, NaN meaning "none yet"."""
    return b if not a >= b else a


def _dash_app_class() -> type:
    from textual.binding import Binding, BindingType

    from coordinator.dashboard.app import DashApp

    class DemoApp(DashApp):
        """The dashboard for ``formup demo``: closes when ``finished()`` turns true; Ctrl-C,
        SIGINT and SIGTERM quit it like ``q`` (the demo then lands every vehicle)."""

        TITLE = "formup demo"
        BINDINGS: ClassVar[list[BindingType]] = [
            Binding("ctrl+c", "quit", "land & quit", show=False, priority=True)
        ]

        def __init__(self, source: Any, *, finished: Callable[[], bool], **kw: Any) -> None:
            super().__init__(source, **kw)
            self.finished = finished
            self.worst_latency_s = math.nan  #: worst per-vehicle median loop latency seen
            self.worst_jitter_s = math.nan  #: worst per-vehicle loop jitter seen

        def on_ready(self) -> None:
            loop = asyncio.get_running_loop()
            for sig in (signal.SIGINT, signal.SIGTERM):
                with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                    loop.add_signal_handler(sig, self.exit)
            self.set_interval(0.2, self._poll_finished)

        def _poll_finished(self) -> None:
            if self.finished():
                self.exit()

        def redraw(self, force: bool = False) -> None:
            """Redraw, and keep the worst control-loop figures the metrics carried (s)."""
            super().redraw(force)
            for r in self.view.rows if self.view is not None else ():
                if math.isfinite(r.loop_latency_s):
                    self.worst_latency_s = _worse(self.worst_latency_s, r.loop_latency_s)
                if math.isfinite(r.loop_jitter_s):
                    self.worst_jitter_s = _worse(self.worst_jitter_s, r.loop_jitter_s)

    return DemoApp


def run_with_dashboard(sup: Any, swarm: Any, args: argparse.Namespace, zenoh_path: object) -> None:
    """The supervisor on a background thread, the dashboard in this one until either ends;
    then stop the supervisor, print its held lines and wait for every vehicle to land."""
    from coordinator.bus.session import open_bus
    from coordinator.dashboard.source import BusSource

    lines = HeldLines()
    sup.say = lines
    worker = SupervisorThread(sup)
    dash_bus = open_bus(
        str(zenoh_path), swarm.name, mode=getattr(args, "zenoh_mode", None), listen=[],
        connect=swarmrun.dashboard_endpoints(zenoh_path, args),
    )  # fmt: skip
    tag = f"demo{os.getpid()}"
    source = BusSource(dash_bus, agent_id=tag)
    app = _dash_app_class()(
        source, finished=lambda: not worker.is_alive(), refresh_hz=args.refresh_hz, id_prefix=tag
    )
    # the app and the control loop share the GIL: hand it over every 1 ms (not 5), so the
    # supervisor's thread waits at most that long when a datagram or its tick wakes it
    switch_s = sys.getswitchinterval()
    sys.setswitchinterval(min(switch_s, SWITCH_INTERVAL_S))
    worker.start()
    try:
        app.run()
    finally:
        source.close()
        worker.stop()
        lines.release()
        print(
            f"dashboard: {app.redraws} redraws, {app.model.counts['metrics']} metrics; worst "
            f"loop latency (median) {app.worst_latency_s * 1e3:.2f} ms, worst jitter "
            f"{app.worst_jitter_s * 1e3:.2f} ms",
            flush=True,
        )
        previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
        for s in previous:  # a second Ctrl-C while landing: ask again, never abandon them
            signal.signal(s, lambda *_: worker.stop())
        try:
            while worker.is_alive():
                worker.join(0.2)
        finally:
            for s, h in previous.items():
                signal.signal(s, h)
            sys.setswitchinterval(switch_s)
    if worker.error is not None:
        raise worker.error


# ------------------------------------------------------------------------- entry point


def _load(args: argparse.Namespace) -> tuple[Any, Any]:
    from coordinator.mission import file as mission_file

    swarm, mission = swarmrun.load_swarm_and_mission(args.swarm, args.mission)
    if mission is None:
        mission = mission_file.load_default_mission()
        if not args.swarm:
            swarm = mission.swarm
    return swarm, mission


def run(args: argparse.Namespace) -> int:
    from coordinator.errors import ConfigError

    dashboard = not args.headless and sys.stdout.isatty()
    if not 0.5 <= args.refresh_hz <= 30.0:
        raise ConfigError("<command line>", "--refresh-hz", "must be in 0.5..30")
    if not args.max_speed > 0.0:
        raise ConfigError("<command line>", "--max-speed", "must be > 0")
    swarm, mission = _load(args)
    # with the dashboard on screen, vehiclesim's output goes to a file (shown if it fails)
    sim_log = tempfile.TemporaryFile() if dashboard else None  # noqa: SIM115 (closed below)
    sim = start_vehiclesim(swarm, args.autopilot, sim_log, args.estimator,
                           args.max_speed if args.sim_time else None)  # fmt: skip
    bus = rec = sup = None
    try:
        time.sleep(0.5)
        if sim.poll() is not None:
            if sim_log is not None:
                sim_log.seek(0)
                sys.stderr.write(sim_log.read().decode(errors="replace"))
            raise SystemExit(f"formup demo: vehiclesim exited with {sim.returncode}")
        bus = swarmrun.open_bus_for(swarm, args)
        rec = swarmrun.start_recording(swarm, args)
        sup = swarmrun.build_supervisor(swarm, mission, None, bus, args.law,
                                        on_link=rec.on_link if rec else None,
                                        ready_timeout_s=swarmrun.check_ready_timeout(args),
                                        time_base="vehicle" if args.sim_time else None,
                                        command="demo")  # fmt: skip
        print(f"formup demo: mission {mission.name!r} ({mission.duration_s:.0f} s), swarm "
              f"{swarm.name!r}, law {sup.settings.kind}, {swarm.n} vehicles"
              + (f", on sim time (at most {args.max_speed:g}x)" if args.sim_time else ""),
              flush=True)  # fmt: skip
        if dashboard:
            zpath = swarmrun.zenoh_config_path(swarm, getattr(args, "zenoh", None))
            run_with_dashboard(sup, swarm, args, zpath)
        else:
            asyncio.run(_fly_with_report(sup))
        print(swarmrun.phase_table(sup, mission), flush=True)
    finally:
        swarmrun.finish_recording(rec, sup)
        if bus is not None:
            bus.close()
        sim.terminate()
        try:
            sim.wait(5)
        except subprocess.TimeoutExpired:
            sim.kill()
        if sim_log is not None:
            sim_log.close()
    if sup.failure is not None:
        raise sup.failure
    return 0
