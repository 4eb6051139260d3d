"""Helpers of the end-to-end tests (tests/integration/test_e2e.py): free ports, per-test swarm,
mission and Zenoh files, subprocesses that are always reaped, and the parsers of what the
coordinator prints.

Every networked run gets its own swarm name, its own UDP ports (vehiclesim vehicle ``i`` binds
``bind_base + i`` and sends to ``udp_base + i``, where the coordinator listens with
``udpin:127.0.0.1:<udp_base + i>``) and its own Zenoh endpoint on ``tcp/127.0.0.1:<free port>``
with multicast and gossip scouting off, so concurrent runs (and other helpers' tests) never meet.

Sim time (issue 11): a flight whose figures are asserted runs vehiclesim ``--sync-gcs`` (each
telemetry tick waits for the coordinator's answers: :mod:`vehiclesim.sync`) against a coordinator
on the vehicles' time base (``time_base = "vehicle"``: :mod:`coordinator.runtime.vehicleclock`),
so the closed loop is the same sequence of states and setpoints on any machine at any load, and
faster than real time where the machine allows (at most :data:`SYNC_MAX_SPEED`). A
:class:`Probe` with ``sim_time=True`` then stamps what it records with the coordinator's clock
(the messages' own ``stamp_s``), so durations measured from it are sim seconds too.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from tests.ports import free_tcp_port, free_udp_block

ROOT = Path(__file__).resolve().parents[2]
PY = sys.executable

#: the paper's initial positions (NED, m): vehicle 1 ahead, 2 and 3 two metres behind
PAPER_POSITIONS_NED_M = ((0.0, 0.1, 0.0), (-2.0, 0.5, 0.0), (-2.0, -0.5, 0.0))

#: the ceiling of a synchronised flight's speed (sim seconds per wall second): free-running
#: phases (on the ground, waiting for commands) do not take a whole core and flood the
#: coordinator. Was 4; a 2-core machine loaded by other test workers sustained 3-6x in the
#: air either way (the closed loop's CPU: coordinator and vehiclesim), so the ceiling only
#: bites on an idle machine, and the figures do not depend on it (measured: the same table at
#: 4x and 12x, to the printed 0.01 cm)
SYNC_MAX_SPEED = 10.0
#: the ceiling where what crosses Zenoh between processes is not held for (agents in other
#: processes, a mission's metrics at 10 Hz of wall time): sim seconds per wall second stay
#: those the bounds of those tests were measured at
SYNC_MAX_SPEED_ZENOH = 4.0
#: a synchronised tick's wait for the coordinator's answers (wall seconds; vehiclesim's default
#: is 0.5): with a CPU hog on one core and the sim-time lane at nice 10, a coordinator's answer
#: once took longer than 0.5 s, the tick went on without it and the run was no longer the same
#: sequence of states as its twin (issue 11's hog run). A wait that runs out excuses the vehicle
#: until its next answer, so a coordinator that stopped answering costs one such wait, not one
#: per tick. A wait sends the vehicles' HEARTBEATs on the wall clock (vehiclesim.sync), so a 5 s
#: wait loses no link (before that, test_readme's several-hosts recipe, whose agents in other
#: processes answer only once their law runs, lost every vehicle at its arm step with 5 s)
SYNC_TIMEOUT_S = 5.0

#: the compressed paper scenario: form at (0, 0), smooth ramp to (1.5, 0), hold
SHORT_MISSION_STEPS = (
    {"kind": "form", "duration_s": 15.0, "centroid_m": [0.0, 0.0]},
    {"kind": "track", "duration_s": 10.0, "reference": {"kind": "ramp", "end_m": [1.5, 0.0]}},
    {"kind": "hold", "duration_s": 12.0},
)


# ---------------------------------------------------------------------------------------------
# ports


# ---------------------------------------------------------------------------------------------
# configuration files


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(float(v)) if isinstance(v, float) else str(v)


@dataclass(frozen=True)
class SwarmFiles:
    """One networked run's files and ports."""

    name: str
    swarm: Path
    mission: Path
    zenoh: Path
    zenoh_port: int
    udp_base: int
    bind_base: int
    autopilot: str
    topology: str
    positions_ned_m: tuple[tuple[float, float, float], ...]
    sysid_base: int = 1

    @property
    def n(self) -> int:
        return len(self.positions_ned_m)

    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.zenoh_port}"


def write_zenoh_config(
    path: Path, mode: str, listen: Sequence[str], connect: Sequence[str]
) -> Path:
    """A json5 Zenoh config: explicit endpoints, multicast and gossip scouting off."""
    cfg = {
        "mode": mode,
        "listen": {"endpoints": list(listen), "exit_on_failure": True},
        "connect": {"endpoints": list(connect), "exit_on_failure": False},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tx": {"lease": 3000, "keep_alive": 4}}},
    }
    path.write_text(json.dumps(cfg, indent=2) + "\n")
    return path


def write_swarm_files(
    directory: Path,
    tag: str,
    *,
    topology: str = "directed_cycle",
    autopilot: str = "px4",
    steps: Sequence[dict[str, object]] = SHORT_MISSION_STEPS,
    positions_ned_m: Sequence[Sequence[float]] = PAPER_POSITIONS_NED_M,
    altitude_m: float = 2.0,
    law: str = "A",
    sysid_base: int = 1,
    time_base: str = "vehicle",
    law_a: dict[str, float] | None = None,
    velocity_source: str = "autopilot",
    tilt_max_deg: float | None = 18.0,
) -> SwarmFiles:
    """Swarm TOML (paper gains, or law A's ``law_a``; the paper's tilt limit, or
    ``tilt_max_deg``, None: the autopilot profile's; free udpin ports), mission TOML and a
    listening Zenoh config."""
    directory.mkdir(parents=True, exist_ok=True)
    n = len(positions_ned_m)
    udp_base = free_udp_block(n)
    bind_base = free_udp_block(n)
    while abs(bind_base - udp_base) < n:
        bind_base = free_udp_block(n)
    zport = free_tcp_port()
    name = f"e2e-{tag}-{os.getpid()}-{zport}"
    lines = [
        f"# end-to-end test swarm {tag} (written by tests/integration/e2e_helpers.py)",
        f'name = "{name}"',
        f"altitude_m = {altitude_m}",
        "rate_hz = 50",
        f'time_base = "{time_base}"',
        "",
        "[graph]",
        f'kind = "{topology}"',
        "leader = 1",
        "",
        "[formation]",
        'shape = "triangle"',
        "size_m = 1.0",
        "rotation_deg = 0.0",
        "",
        "[law]",
        f'kind = "{law}"',
        "" if tilt_max_deg is None else f"tilt_max_deg = {tilt_max_deg!r}",
        "",
        "[law.a]",
        "k_pos = 3.9\nk_vel = 13.0\nm_pos = 8.0\nm_vel = 12.0\nk_cm = 1.0\nm_cm = 1.0"
        if law_a is None
        else "\n".join(f"{k} = {v!r}" for k, v in law_a.items()),
        "",
        "[law.b]",
        "kappa = 1.0\ngamma = 1.5\nk_cm = 1.0\nm_cm = 2.0",
    ]
    for k, p in enumerate(positions_ned_m):
        lines += [
            "",
            "[[vehicle]]",
            f"id = {k + 1}",
            f"system_id = {1 + (sysid_base - 1 + k) % 254}",  # vehiclesim's wrap over 1..254
            f'connection = "udpin:127.0.0.1:{udp_base + k}"',
            f'autopilot = "{autopilot}"',
            f"initial_pos_ned_m = {_toml_value([float(c) for c in p])}",
            "hover_thrust = 0.5",
            # vehiclesim's velocity is its true one (no EKF), as the offline runner's that these
            # flights are compared with ("auto" would take px4's position derivative, 0.1 s late)
            f'velocity_source = "{velocity_source}"',
        ]
    swarm = directory / f"swarm-{tag}.toml"
    swarm.write_text("\n".join(lines) + "\n")
    mission = directory / f"mission-{tag}.toml"
    write_mission(mission, swarm.name, steps, name=f"short-{tag}")
    zenoh = write_zenoh_config(
        directory / f"zenoh-{tag}.json5", "peer", [f"tcp/127.0.0.1:{zport}"], []
    )
    return SwarmFiles(
        name, swarm, mission, zenoh, zport, udp_base, bind_base, autopilot, topology,
        tuple(tuple(float(c) for c in p) for p in positions_ned_m), sysid_base,  # type: ignore[misc]
    )  # fmt: skip


def write_mission(
    path: Path, swarm_rel: str, steps: Sequence[dict[str, object]], name: str = "short"
) -> Path:
    """A mission TOML naming ``swarm_rel`` (relative to the mission's directory)."""
    lines = [f'name = "{name}"', f'swarm = "{swarm_rel}"']
    for st in steps:
        lines += ["", "[[step]]"]
        lines += [f"{k} = {_toml_value(v)}" for k, v in st.items() if not isinstance(v, dict)]
        for k, sub in st.items():  # a step's tables: its reference, a law step's gains
            if isinstance(sub, dict):
                lines.append(f"[step.{k}]")
                lines += [f"{kk} = {_toml_value(v)}" for kk, v in sub.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


# ---------------------------------------------------------------------------------------------
# subprocesses


@dataclass
class Proc:
    """A subprocess whose stdout+stderr lines are read on a thread and time-stamped."""

    name: str
    popen: subprocess.Popen[str]
    lines: list[tuple[float, str]] = field(default_factory=list)
    _reader: threading.Thread | None = None

    def start_reader(self) -> None:
        def read() -> None:
            assert self.popen.stdout is not None
            for line in self.popen.stdout:
                self.lines.append((time.monotonic(), line.rstrip("\n")))

        self._reader = threading.Thread(target=read, daemon=True, name=f"read-{self.name}")
        self._reader.start()

    @property
    def pid(self) -> int:
        return self.popen.pid

    def text(self) -> str:
        return "\n".join(line for _, line in self.lines)

    def wait_line(self, pattern: str, timeout_s: float, after_s: float = -math.inf) -> float:
        """Wait for a line matching ``pattern`` (regex) stamped after ``after_s``; its stamp."""
        rx = re.compile(pattern)
        t_end = time.monotonic() + timeout_s
        while True:
            exited = self.popen.poll() is not None
            if exited and self._reader is not None:
                self._reader.join(1.0)
            for t, line in list(self.lines):
                if t >= after_s and rx.search(line):
                    return t
            if exited:
                raise AssertionError(
                    f"{self.name} exited ({self.popen.returncode}) before {pattern!r}:\n"
                    f"{self.text()[-4000:]}"
                )
            if time.monotonic() > t_end:
                raise AssertionError(
                    f"{self.name}: no line matching {pattern!r} within {timeout_s} s; "
                    f"output:\n{self.text()[-4000:]}"
                )
            time.sleep(0.01)

    def wait_exit(self, timeout_s: float) -> int:
        rc = self.popen.wait(timeout_s)
        if self._reader is not None:
            self._reader.join(2.0)
        return rc


class ProcessGroup:
    """Starts subprocesses (each in its own session) and always reaps them: SIGCONT, SIGTERM,
    then SIGKILL of the whole process group after a grace period."""

    def __init__(self) -> None:
        self.procs: list[Proc] = []

    def start(self, name: str, argv: Sequence[str], cwd: Path = ROOT) -> Proc:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        popen = subprocess.Popen(
            list(argv), cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, start_new_session=True,
        )  # fmt: skip
        proc = Proc(name, popen)
        proc.start_reader()
        self.procs.append(proc)
        return proc

    def close(self, grace_s: float = 5.0) -> None:
        for p in self.procs:
            if p.popen.poll() is None:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(p.pid, signal.SIGCONT)
                    os.killpg(p.pid, signal.SIGTERM)
        t_end = time.monotonic() + grace_s
        for p in self.procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.popen.wait(max(0.1, t_end - time.monotonic()))
            if p.popen.poll() is None:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(p.pid, signal.SIGKILL)
                p.popen.wait(5.0)
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(p.pid, signal.SIGKILL)  # stragglers of the group, if any

    def __enter__(self) -> ProcessGroup:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@contextlib.contextmanager
def processes() -> Iterator[ProcessGroup]:
    group = ProcessGroup()
    try:
        yield group
    finally:
        group.close()


def sync_argv(max_speed: float = SYNC_MAX_SPEED) -> list[str]:
    """vehiclesim's options for a flight in step with its coordinator (``--sync-gcs``)."""
    return [
        "--sync-gcs",
        "--realtime-factor",
        str(max_speed),
        "--sync-timeout",
        str(SYNC_TIMEOUT_S),
    ]


def vehiclesim_argv(
    files: SwarmFiles,
    first: int = 0,
    count: int | None = None,
    autopilot: str | None = None,
    sync: bool = False,
    max_speed: float = SYNC_MAX_SPEED,
    options: Sequence[str] = (),
) -> list[str]:
    """``python -m vehiclesim`` for vehicles ``first .. first + count - 1`` of ``files``; with
    ``sync``, in step with the coordinator (``--sync-gcs``, at most ``max_speed``); ``options``
    are vehiclesim's further options."""
    count = files.n - first if count is None else count
    positions = [list(p) for p in files.positions_ned_m[first : first + count]]
    extra = sync_argv(max_speed) if sync else []
    if (autopilot or files.autopilot) == "ardupilot" and not sync:
        # ArduPilot disarms DISARM_DELAY after touch-down (default 10 s, vehiclesim as the real
        # one); 2 s, PX4's COM_DISARM_LAND: the coordinator waits for the disarm either way,
        # and every real-time ArduPilot landing of the suite is 8 s shorter. Not on sim time:
        # the same parameter disarms a vehicle armed that long without a takeoff, and on the
        # ground sim time runs at up to 10x, so 2 s were 0.2 s of wall time between the arm and
        # the takeoff command, which a loaded machine exceeded (a fresh-clone run: vehicle 1
        # disarmed before its takeoff, "no altitude 2.0 m within 20 s"); the default 10 s is
        # PX4's COM_DISARM_PRFLT, which the PX4 flights have on sim time too
        extra += ["--param", "DISARM_DELAY=2"]
    return [
        PY, "-m", "vehiclesim", *extra, "--count", str(count),
        "--autopilot", autopilot or files.autopilot,
        "--sysid-base", str(files.sysid_base + first),
        "--remote-port-base", str(files.udp_base + first),
        "--bind-port-base", str(files.bind_base + first),
        "--positions", json.dumps(positions), "--quiet", *options,
    ]  # fmt: skip


def run_argv(files: SwarmFiles, *extra: str) -> list[str]:
    """``python -m coordinator run`` on the run's swarm, mission and Zenoh config; with
    ``--no-record`` unless ``extra`` asks for ``--record`` (the recorder is a process of its own
    whose start-up each flight would pay; tests/records tests the recording)."""
    record = () if "--record" in extra or "--no-record" in extra else ("--no-record",)
    return [
        PY, "-m", "coordinator", "run", "--swarm", str(files.swarm), "--mission",
        str(files.mission), "--zenoh", str(files.zenoh), *extra, *record,
    ]  # fmt: skip


# ---------------------------------------------------------------------------------------------
# what the coordinator prints


@dataclass(frozen=True)
class PhaseRow:
    """One row of :func:`coordinator.offline.format_table` (errors in metres, tilt in rad)."""

    label: str
    t0_s: float
    t1_s: float
    formed_s: float
    rms_formation_m: float
    max_formation_m: float
    rms_centroid_m: float
    max_centroid_m: float
    final_centroid_m: float
    max_tilt_rad: float
    min_distance_m: float


_ROW = re.compile(
    r"^(?P<label>\d+ \S.*?)\s+(?P<t0>-?\d+\.\d)\s+(?P<t1>-?\d+\.\d)\s+(?P<formed>never|\d+\.\d+)"
    r"\s+(?P<f>(?:-?\d+\.\d+\s+){6}-?\d+\.\d+)\s*$"
)


def parse_phase_table(text: str) -> list[PhaseRow]:
    """The rows of the per-phase table printed at the end of ``formup run``/``demo``."""
    rows = []
    for line in text.splitlines():
        m = _ROW.match(line.strip())
        if not m:
            continue
        f = [float(x) for x in m["f"].split()]
        rows.append(
            PhaseRow(
                m["label"].strip(), float(m["t0"]), float(m["t1"]),
                math.nan if m["formed"] == "never" else float(m["formed"]),
                f[0] / 100, f[1] / 100, f[2] / 100, f[3] / 100, f[4] / 100, math.radians(f[5]),
                f[6],
            )
        )  # fmt: skip
    return rows


def wait_until(
    pred: Callable[[], bool], timeout_s: float, what: str, poll_s: float = 0.05
) -> float:
    """Poll ``pred`` until true; seconds it took (AssertionError naming ``what`` on timeout)."""
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"{what}: not within {timeout_s} s")
        time.sleep(poll_s)
    return time.monotonic() - t0


# ---------------------------------------------------------------------------------------------
# a Zenoh probe in the test process


class Probe:
    """A Zenoh session of the test (its own asyncio loop on a thread) recording a swarm's
    states, events and metrics, each stamped with ``time.monotonic()`` on arrival, or with
    ``sim_time`` with the message's own ``stamp_s`` (the coordinator's clock: sim time on the
    vehicles' time base; :meth:`now` is then the newest stamp seen)."""

    def __init__(
        self,
        swarm: str,
        zenoh_config: Path,
        states: bool = True,
        count_all: bool = False,
        sim_time: bool = False,
    ) -> None:
        import asyncio

        from coordinator.bus.session import open_bus

        self.loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self._thread.start()
        self.bus = open_bus(zenoh_config, swarm, loop=self.loop)
        self.states: list[tuple[float, object]] = []
        self.events: list[tuple[float, str]] = []
        self.metrics: list[tuple[float, object]] = []
        self.sim_time = sim_time
        self._newest_s = -math.inf
        #: every event as (stamp, EventMsg)
        self.event_msgs: list[tuple[float, object]] = []

        def stamp(m: object) -> float:
            if not sim_time:
                return time.monotonic()
            t = float(m.stamp_s)  # type: ignore[attr-defined]
            self._newest_s = max(self._newest_s, t)
            return t

        def on_event(e: object) -> None:
            t = stamp(e)
            self.events.append((t, e.detail))  # type: ignore[attr-defined]
            self.event_msgs.append((t, e))

        if states:
            self.bus.subscribe_states(lambda m: self.states.append((stamp(m), m)))
        self.bus.subscribe_events(on_event)
        self.bus.subscribe_metrics(lambda m: self.metrics.append((stamp(m), m)))
        #: (arrival, key, payload bytes) of every sample under ``formup/<swarm>/**``
        self.samples: list[tuple[float, str, int]] = []
        if count_all:

            def count(sample: object) -> None:
                self.samples.append(
                    (time.monotonic(), str(sample.key_expr), len(sample.payload.to_bytes()))  # type: ignore[attr-defined]
                )

            self._raw = self.bus.session.declare_subscriber(f"formup/{swarm}/**", count)

    def now(self) -> float:
        """The probe's clock: ``time.monotonic()``, or with ``sim_time`` the newest stamp seen."""
        return self._newest_s if self.sim_time else time.monotonic()

    def wait_sim(self, t_s: float, timeout_s: float = 60.0) -> None:
        """Block until :meth:`now` has passed ``t_s`` and something was recorded
        (AssertionError after ``timeout_s`` of wall time)."""
        t_end = time.monotonic() + timeout_s
        while not self.now() >= t_s or not math.isfinite(self.now()):
            if time.monotonic() > t_end:
                raise AssertionError(f"probe clock {self.now():.2f} s short of {t_s:.2f} s")
            time.sleep(0.005)

    def event_time(self, pattern: str) -> float | None:
        rx = re.compile(pattern)
        return next((t for t, d in list(self.events) if rx.search(d)), None)

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.bus.close()
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(2.0)


@contextlib.contextmanager
def probe(
    swarm: str,
    zenoh_config: Path,
    states: bool = True,
    count_all: bool = False,
    sim_time: bool = False,
) -> Iterator[Probe]:
    p = Probe(swarm, zenoh_config, states, count_all, sim_time)
    try:
        yield p
    finally:
        p.close()


def latency_figures(metrics: Sequence[tuple[float, object]]) -> tuple[float, float]:
    """(median, max) over the run of the agents' median loop latency (s) in MetricsMsg."""
    vals = [
        v
        for _, m in metrics
        for v in m.loop_latency_s.values()  # type: ignore[attr-defined]
        if math.isfinite(v)
    ]
    if not vals:
        return math.nan, math.nan
    vals.sort()
    return vals[len(vals) // 2], vals[-1]


# ---------------------------------------------------------------------------------------------
# a byte-counting TCP relay


class CountingRelay:
    """Accepts TCP connections on a free port and forwards each to ``upstream_port``; counts
    (time, bytes) of what flows back from upstream to the accepted side ("down")."""

    def __init__(self, upstream_port: int) -> None:
        self.upstream_port = upstream_port
        self.port = free_tcp_port()
        self.server = socket.create_server(("127.0.0.1", self.port))
        self.down: list[tuple[float, int]] = []
        self.up: list[tuple[float, int]] = []
        self.connections = 0
        self._socks: list[socket.socket] = []
        threading.Thread(target=self._accept, daemon=True).start()

    def _pump(self, src: socket.socket, dst: socket.socket, log: list[tuple[float, int]]) -> None:
        try:
            while data := src.recv(65536):
                log.append((time.monotonic(), len(data)))
                dst.sendall(data)
        except OSError:
            pass
        finally:
            for s in (src, dst):
                with contextlib.suppress(OSError):
                    s.shutdown(socket.SHUT_RDWR)

    def _accept(self) -> None:
        while True:
            try:
                down, _ = self.server.accept()
            except OSError:
                return
            self.connections += 1
            up = socket.create_connection(("127.0.0.1", self.upstream_port))
            self._socks += [down, up]
            threading.Thread(target=self._pump, args=(down, up, self.up), daemon=True).start()
            threading.Thread(target=self._pump, args=(up, down, self.down), daemon=True).start()

    @staticmethod
    def bytes_between(log: Sequence[tuple[float, int]], t0: float, t1: float) -> int:
        return sum(n for t, n in list(log) if t0 <= t < t1)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.server.close()
        for s in self._socks:
            with contextlib.suppress(OSError):
                s.close()


# ---------------------------------------------------------------------------------------------
# one `formup run` of a short mission against one vehiclesim process


def paper_steps(form_s: float, hold_s: float) -> tuple[dict[str, object], ...]:
    """The compressed paper scenario: form at (0, 0), a 10 s quintic ramp to (1.5, 0), hold."""
    return (
        {"kind": "form", "duration_s": form_s, "centroid_m": [0.0, 0.0]},
        {"kind": "track", "duration_s": 10.0, "reference": {"kind": "ramp", "end_m": [1.5, 0.0]}},
        {"kind": "hold", "duration_s": hold_s},
    )


#: the short missions: the chain (lambda2 = 1) converges slower than the directed cycle
#: (Re lambda2 = 1.5): offline, formed (< 5 cm) after 11.7 s vs 16.6 s from the paper's start
#: and 7.6 s vs 12.2 s after the ramp; each constant segment leaves >= 2.8 s of margin
MISSIONS = {"directed_cycle": paper_steps(15.0, 12.0), "chain": paper_steps(20.0, 15.0)}


@dataclass
class Flight:
    """One finished ``formup run`` of a short mission."""

    files: SwarmFiles
    rc: int
    output: str
    rows: list[PhaseRow]
    latency_median_s: float
    latency_max_s: float
    neighbour_age_max_s: float
    wall_s: float
    record_dir: Path | None = None  # formup run --record (the directed cycle with PX4)
    #: what vehiclesim printed (its ``sync: N holds, M timeouts`` line on sim time)
    sim_output: str = ""


def probe_config(files: SwarmFiles, tmp: Path) -> Path:
    """A peer config of the test's probe, connecting to the run's endpoint."""
    return write_zenoh_config(tmp / f"probe-{files.name}.json5", "peer", [], [files.endpoint()])


def fly(
    tmp: Path,
    topology: str,
    autopilot: str,
    *,
    sync: bool,
    record: bool = False,
    steps: Sequence[dict[str, object]] | None = None,
    tag: str = "",
    during: Callable[[SwarmFiles, Probe], None] | None = None,
    law_a: dict[str, float] | None = None,
    velocity_source: str = "autopilot",
    sim_options: Sequence[str] = (),
    tilt_max_deg: float | None = 18.0,
) -> Flight:
    """One ``formup run`` of ``steps`` (default ``MISSIONS[topology]``) against one vehiclesim
    process: with ``sync`` in step with it (``--sync-gcs``, coordinator on vehicle time: the
    figures are the same on any machine at any load), else both in real time. ``during(files,
    probe)`` runs while it flies (the probe records metrics on the coordinator's clock with
    ``sync``). Flown again (new ports) when a port chosen free was taken by another process
    before the coordinator bound it. ``law_a``, ``velocity_source``, ``tilt_max_deg``: the swarm
    file's (default: the paper's gains and tilt limit, the autopilot's velocity);
    ``sim_options``: vehiclesim's further options."""
    for attempt in (1, 2):
        f = _fly_once(tmp, topology, autopilot, sync, record, steps, tag, during, attempt, law_a,
                      velocity_source, sim_options, tilt_max_deg)  # fmt: skip
        if f.rc == 0 or "PortInUse" not in f.output:
            break
    return f


def _fly_once(
    tmp: Path,
    topology: str,
    autopilot: str,
    sync: bool,
    record: bool,
    steps: Sequence[dict[str, object]] | None,
    tag: str,
    during: Callable[[SwarmFiles, Probe], None] | None,
    attempt: int,
    law_a: dict[str, float] | None,
    velocity_source: str,
    sim_options: Sequence[str],
    tilt_max_deg: float | None,
) -> Flight:
    tag = (tag or f"{topology}-{autopilot}-{'sync' if sync else 'rt'}") + (
        "" if attempt == 1 else "-2"
    )
    files = write_swarm_files(tmp, tag, topology=topology, autopilot=autopilot,
                              steps=MISSIONS[topology] if steps is None else steps,
                              law_a=law_a, velocity_source=velocity_source,
                              tilt_max_deg=tilt_max_deg)  # fmt: skip
    rec = tmp / f"record-{tag}" if record else None
    with processes() as group:
        t0 = time.monotonic()
        sim = group.start(f"sim {tag}", vehiclesim_argv(files, sync=sync, options=sim_options))
        sim.wait_line("vehiclesim ready", 20.0)
        extra = ("--record", str(rec)) if rec is not None else ()
        co = group.start(f"run {tag}", run_argv(files, *extra))
        with probe(files.name, probe_config(files, tmp), states=False, sim_time=sync) as pr:
            if during is not None:
                during(files, pr)
            rc = co.wait_exit(150.0)
            wall = time.monotonic() - t0
            metrics = list(pr.metrics)
        group.close()
        sim_out = sim.text()
    ages = [
        a
        for _, m in metrics
        for per in m.neighbour_age_s.values()  # type: ignore[attr-defined]
        for a in per.values()
        if math.isfinite(a)
    ]
    med, mx = latency_figures(metrics)
    f = Flight(files, rc, co.text(), parse_phase_table(co.text()), med, mx,
               max(ages) if ages else math.nan, wall, rec, sim_out)  # fmt: skip
    sync_line = next((ln for ln in sim_out.splitlines() if "sync:" in ln), "")
    print(f"\n{tag}: wall {wall:.1f} s, neighbour age max {f.neighbour_age_max_s * 1e3:.0f} ms "
          f"(clock time); {sync_line}\n{f.output[-900:]}")  # fmt: skip
    return f
