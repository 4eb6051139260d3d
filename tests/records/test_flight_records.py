"""One real flight, recorded as ``formup run`` records by default, then killed with SIGKILL:

* its tlogs, read by pymavlink, hold ~50 Hz of attitude targets per vehicle up to within one
  flush interval of the kill; its MCAP (closed by the recorder child once its parent died)
  lists every message type; a ``formup record`` killed too leaves an MCAP readable to its last
  flush;
* replaying the MCAP onto another Zenoh network makes a dashboard model (fed from the bus, as
  ``formup dash`` is) show the fleet rows and errors the live dashboard model showed at the
  same instants of the flight.
"""

from __future__ import annotations

import asyncio
import math
import os
import signal
import subprocess
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader
from pymavlink import mavutil

from coordinator.bus.session import open_bus
from coordinator.bus.zconfig import open_session
from coordinator.dashboard.model import SwarmModel
from coordinator.dashboard.snapshot import SwarmView, VehicleRow
from coordinator.dashboard.source import BusSource
from coordinator.record.jsonform import SCHEMAS
from coordinator.record.mcapfile import MAGIC, read_messages
from coordinator.record.replay import Replayer
from tests.integration.e2e_helpers import (
    PY,
    ProcessGroup,
    SwarmFiles,
    run_argv,
    vehiclesim_argv,
    write_swarm_files,
)
from tests.ports import free_tcp_port

# the module fixture's flight is read by every test here: one worker (its own group, issue 11)
pytestmark = [pytest.mark.integration, pytest.mark.xdist_group("records")]

FLUSH_S = 0.5
MCAP_MAGIC = MAGIC
SNAPSHOTS = 4  #: live dashboard snapshots, SNAPSHOT_EVERY_S apart, while flying
SNAPSHOT_EVERY_S = 0.8


class LoopThread:
    """An asyncio loop on a thread (the dashboard's), with ``call(fn)`` run on it."""

    def __init__(self) -> None:
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.thread.start()

    def call(self, fn: Callable[[], Any], timeout_s: float = 5.0) -> Any:
        async def run() -> Any:
            return fn()

        return asyncio.run_coroutine_threadsafe(run(), self.loop).result(timeout_s)

    def close(self) -> None:
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(5.0)


def attach_model(endpoint: str, zenoh: Path, swarm: str, clock: Callable[[], float]
                 ) -> tuple[LoopThread, BusSource, SwarmModel]:  # fmt: skip
    """A dashboard model fed from the bus at ``endpoint`` (as ``formup dash`` attaches)."""
    lt = LoopThread()
    bus = open_bus(zenoh, swarm, listen=[], connect=[endpoint], loop=lt.loop)
    src = BusSource(bus)
    model = SwarmModel(swarm, clock=clock)
    lt.call(lambda: src.start(model))
    return lt, src, model


@dataclass
class Flight:
    files: SwarmFiles
    run_dir: Path
    rec_dir: Path
    t_kill: float = math.nan
    live: list[SwarmView] = field(default_factory=list)  #: live snapshots (clock: UNIX s)
    output: str = ""


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Flight]:
    tmp = tmp_path_factory.mktemp("flight")
    files = write_swarm_files(
        tmp, "rec", steps=({"kind": "form", "duration_s": 60.0, "centroid_m": [0.0, 0.0]},)
    )
    f = Flight(files, tmp / "run", tmp / "rec")
    pg = ProcessGroup()
    lt = src = None
    try:
        # in step with the coordinator, at most real time: each 50 Hz telemetry tick waits
        # for the law's answer, so a loaded machine slows the flight instead of dropping
        # answers, and the recording's wall-clock flushes still run as in a real flight
        pg.start("sim", vehiclesim_argv(files, sync=True, max_speed=1.0))
        run = pg.start("run", run_argv(files, "--record", str(f.run_dir)))
        run.wait_line(r"^recording to ", 30.0)
        rec = pg.start("rec", [
            PY, "-m", "coordinator", "record", "--swarm", files.name, "--out", str(f.rec_dir),
            "--zenoh", str(files.zenoh), "--connect", files.endpoint(),
        ])  # fmt: skip
        rec.wait_line(r"^recording ", 30.0)
        lt, src, model = attach_model(files.endpoint(), files.zenoh, files.name, time.time)
        run.wait_line(r"^mission clock started", 60.0)
        time.sleep(3.0)  # flying the formation law
        for _ in range(SNAPSHOTS):
            f.live.append(lt.call(model.snapshot))
            time.sleep(SNAPSHOT_EVERY_S)
        f.t_kill = time.time()
        os.kill(rec.pid, signal.SIGKILL)
        os.kill(run.pid, signal.SIGKILL)
        run.wait_exit(10.0)
        rec.wait_exit(10.0)
        f.output = run.text()
        # the run's recorder child sees its parent gone and closes its MCAP properly
        mcap = f.run_dir / "bus.mcap"
        t_end = time.monotonic() + 10.0
        while not mcap.read_bytes().endswith(MCAP_MAGIC) and time.monotonic() < t_end:
            time.sleep(0.1)
        yield f
    finally:
        if src is not None:
            src.close()
        if lt is not None:
            lt.close()
        pg.close()


def _tlog(path: Path) -> list[tuple[str, float, int, int]]:
    """(type, tlog stamp in UNIX s, source system, time_boot_ms or -1) per message."""
    log = mavutil.mavlink_connection(str(path))
    out = []
    while (m := log.recv_match()) is not None:
        if m.get_type() != "BAD_DATA":
            tb = int(getattr(m, "time_boot_ms", -1))
            out.append((m.get_type(), m._timestamp, m.get_srcSystem(), tb))
    return out


def _stamps_ms(got: list[tuple[str, float, int, int]], mtype: str, after_s: float) -> list[int]:
    """time_boot_ms of the ``mtype`` messages logged after ``after_s`` (tlog stamp)."""
    return [tb for t, ts, _, tb in got if t == mtype and ts > after_s]


def _distinct_rate_hz(stamps_ms: list[int]) -> float:
    """Distinct vehicle times per second of vehicle time over the span of ``stamps_ms``."""
    d = sorted(set(stamps_ms))
    assert len(d) >= 2, stamps_ms
    return (len(d) - 1) / ((d[-1] - d[0]) / 1000.0)


@pytest.mark.timeout(180)
def test_tlogs_of_a_killed_run_hold_50_hz_targets_up_to_the_last_flush(flight: Flight) -> None:
    t_kill = flight.t_kill
    for k in range(1, flight.files.n + 1):
        got = _tlog(flight.run_dir / f"vehicle-{k}.tlog")
        types = Counter(t for t, _, _, _ in got)
        assert types["HEARTBEAT"] > 5 and types["ATTITUDE"] > 200, types
        t_last = max(ts for _, ts, _, _ in got)
        assert t_kill - FLUSH_S - 0.3 <= t_last <= t_kill + 0.1, (t_kill, t_last)
        # rates over the last 4 s before the kill, on the vehicle's clock (time_boot_ms), so
        # they hold however slowly a loaded machine runs the simulation: ATTITUDE streams at
        # 50 Hz of vehicle time, and the law answers it at 50 Hz (each SET_ATTITUDE_TARGET
        # carries the time_boot_ms of the telemetry it answers; keep-alive re-sends repeat it)
        sat = _stamps_ms(got, "SET_ATTITUDE_TARGET", t_kill - 4.0)
        assert 0.96 * 50 <= _distinct_rate_hz(sat) <= 1.04 * 50, sat
        assert {s for t, _, s, _ in got if t == "SET_ATTITUDE_TARGET"} == {255}  # ours
        att = _stamps_ms(got, "ATTITUDE", t_kill - 4.0)
        assert 0.9 * 50 <= _distinct_rate_hz(att) <= 1.1 * 50, att
        assert len(att) == len(set(att))  # one ATTITUDE per vehicle tick


def test_mavlogdump_reads_the_tlogs(flight: Flight) -> None:
    out = subprocess.run(
        [PY, str(Path(PY).parent / "mavlogdump.py"), "--types",
         "HEARTBEAT,ATTITUDE,SET_ATTITUDE_TARGET", str(flight.run_dir / "vehicle-1.tlog")],
        capture_output=True, text=True, timeout=60, check=True,
    ).stdout  # fmt: skip
    counts = Counter(line.split()[2] for line in out.splitlines() if len(line.split()) > 2)
    assert counts["SET_ATTITUDE_TARGET"] > 200 and counts["ATTITUDE"] > 200, counts
    assert counts["HEARTBEAT"] > 5


def test_the_runs_mcap_lists_every_message_type(flight: Flight) -> None:
    mcap = flight.run_dir / "bus.mcap"
    with mcap.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    assert {s.name for s in summary.schemas.values()} == set(SCHEMAS)
    assert all(s.encoding == "jsonschema" for s in summary.schemas.values())
    assert all(c.message_encoding == "json" for c in summary.channels.values())
    topics = {c.topic for c in summary.channels.values()}
    name = flight.files.name
    assert {f"formup/{name}/vehicle/{k}/state" for k in range(1, 4)} <= topics
    msgs = list(read_messages(mcap))
    assert len(msgs) == summary.statistics.message_count  # type: ignore[union-attr]
    states = [m for m in msgs if m.schema == "formup.VehicleState"]
    assert sum(m.t_ns / 1e9 > flight.t_kill - 4.0 for m in states) > 3 * 50 * 4 * 0.8
    assert max(m.t_ns for m in msgs) / 1e9 > flight.t_kill - 0.3  # recording at the kill


def test_a_killed_recorder_leaves_an_mcap_readable_to_its_last_flush(flight: Flight) -> None:
    cut = flight.rec_dir / "bus.mcap"
    assert not cut.read_bytes().endswith(MCAP_MAGIC)  # no summary: it was killed
    got = list(read_messages(cut))
    kinds = {m.schema for m in got}
    assert {"formup.VehicleState", "formup.Setpoint", "formup.Status", "formup.Metrics"} <= kinds
    t_last = max(m.t_ns for m in got) / 1e9
    assert flight.t_kill - FLUSH_S - 0.3 <= t_last <= flight.t_kill + 0.1


def _same_row(a: VehicleRow, b: VehicleRow) -> list[str]:
    """What differs between a live row and a replayed one (one message of jitter allowed)."""
    bad = []
    # the health colour, unless an age made it (state or heartbeat ages depend on when each
    # process got its CPU on a loaded machine, not on the data)
    timed = any("old" in r or "heartbeat" in r for r in (*a.reasons, *b.reasons))
    if not timed and a.health != b.health:
        bad.append(f"health: {a.health} ({a.reasons}) != {b.health} ({b.reasons})")
    if abs(a.dropped - b.dropped) > 2:
        bad.append(f"dropped: {a.dropped} vs {b.dropped}")
    for name in ("vehicle_id", "alive", "is_leader", "mode", "armed", "autopilot", "flags"):
        if getattr(a, name) != getattr(b, name):
            bad.append(f"{name}: {getattr(a, name)!r} != {getattr(b, name)!r}")
    close = {"alt_m": 0.05, "err_m": 0.05, "battery_frac": 0.01, "state_age_s": 0.1,
             "thrust_norm": 0.1, "heartbeat_age_s": 0.6}  # fmt: skip
    for name, tol in close.items():
        x, y = getattr(a, name), getattr(b, name)
        if not (abs(x - y) <= tol or (math.isnan(x) and math.isnan(y))):
            bad.append(f"{name}: {x} vs {y}")
    if math.dist(a.pos_m, b.pos_m) > 0.05:
        bad.append(f"pos_m: {a.pos_m} vs {b.pos_m}")
    if abs(a.state_seq - b.state_seq) > 3:
        bad.append(f"state_seq: {a.state_seq} vs {b.state_seq}")
    return bad


@pytest.mark.timeout(120)
def test_replaying_the_mcap_redraws_the_live_fleet_rows(flight: Flight, tmp_path: Path) -> None:
    """The replay runs on a clock the test holds (the replayer's ``clock``): for each live
    snapshot the test moves the replay clock to that snapshot's instant and lets the model take
    in what the replay put up to there (until the rows match, or 20 s). On a loaded machine the
    replay then never runs past the instant compared (before, on the wall clock at 2x, a starved
    test thread let it run four states past)."""
    live = flight.live
    assert len(live) == SNAPSHOTS and all(len(v.rows) == 3 for v in live)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    session = open_session(flight.files.zenoh, listen=[endpoint], connect=[])
    first = next(iter(read_messages(flight.run_dir / "bus.mcap"))).t_ns / 1e9
    start_s = live[0].now_s - first - 2.0  # seek: 2 s before the first snapshot
    replay_clock = [0.0]  # the replay's clock (s): position = start_s + clock * speed
    speed = 2.0
    rp = Replayer(session, flight.run_dir / "bus.mcap", speed=speed, start_s=start_s,
                  clock=lambda: replay_clock[0])  # fmt: skip
    lt, src, model = attach_model(endpoint, flight.files.zenoh, flight.files.name,
                                  rp.recording_time_s)  # fmt: skip
    stop = threading.Event()
    worker = threading.Thread(target=rp.run, args=(stop,), kwargs={"poll_s": 0.01}, daemon=True)
    replayed: list[SwarmView] = []
    try:
        time.sleep(1.0)  # the model's session has joined
        worker.start()
        assert rp.started.wait(10.0)
        for v in live:
            replay_clock[0] = (v.now_s - first - start_s) / speed
            assert abs(rp.recording_time_s() - v.now_s) < 1e-6
            t_end = time.monotonic() + 20.0
            while True:  # what the replay put up to v.now_s reaches the model
                b = lt.call(model.snapshot)
                rows_ok = [r.vehicle_id for r in b.rows] == [
                    r.vehicle_id for r in v.rows
                ] and not any(_same_row(ra, rb) for ra, rb in zip(v.rows, b.rows, strict=True))
                if rows_ok or time.monotonic() > t_end:
                    break
                time.sleep(0.02)
            replayed.append(b)
    finally:
        stop.set()
        worker.join(5.0)
        src.close()
        lt.close()
        rp.close()
        session.close()
    for a, b in zip(live, replayed, strict=True):
        assert abs(b.now_s - a.now_s) < 0.1
        assert [r.vehicle_id for r in a.rows] == [r.vehicle_id for r in b.rows]
        for ra, rb in zip(a.rows, b.rows, strict=True):
            assert not _same_row(ra, rb), (ra.vehicle_id, _same_row(ra, rb))
        assert abs(a.centroid_err_m - b.centroid_err_m) < 0.05
        assert a.phase == b.phase and a.leader == b.leader and a.edges == b.edges
        assert a.agents_alive == b.agents_alive


@pytest.mark.timeout(120)
def test_formup_report_writes_figures_that_are_not_blank(flight: Flight, tmp_path: Path) -> None:
    from matplotlib import image

    out = tmp_path / "report"
    res = subprocess.run(
        [PY, "-m", "coordinator", "report", str(flight.run_dir), "--out", str(out)],
        capture_output=True, text=True, timeout=100,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    md = Path(res.stdout.strip().splitlines()[-1])
    assert md == out / "report.md" and md.is_file()
    text = md.read_text()
    pngs = sorted(out.glob("*.png"))
    assert {p.name for p in pngs} == {
        "trajectories.png", "errors.png", "altitude_tilt.png", "link.png",
    }  # fmt: skip
    for p in pngs:
        assert f"]({p.name})" in text
        img = image.imread(p)[..., :3]  # floats in 0..1
        h, w, _ = img.shape
        assert h >= 500 and w >= 700, (p.name, img.shape)
        ink = (img < 0.9).any(axis=2).mean()  # share of pixels that are not (near) white
        assert img.std() > 0.05 and 0.02 < ink < 0.9, (p.name, img.std(), ink)
    # the per-phase table (offline.format_table's layout) and the events
    assert "form rms" in text and "\n1 form " in text
    assert "mission clock started" in text and "| t (s) | state | detail |" in text


@pytest.mark.timeout(120)
def test_formup_replay_feeds_a_dashboard_model_over_zenoh(flight: Flight) -> None:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    name = f"{flight.files.name}-replayed"
    pg = ProcessGroup()
    lt = src = None
    try:
        # the dashboard's session listens; the replay connects to it and waits for it
        lt = LoopThread()
        bus = open_bus(flight.files.zenoh, name, listen=[endpoint], connect=[], loop=lt.loop)
        src = BusSource(bus)
        model = SwarmModel(name)
        lt.call(lambda: src.start(model))
        rp = pg.start("replay", [
            PY, "-m", "coordinator", "replay", str(flight.run_dir), "--speed", "4", "--swarm",
            name, "--zenoh", str(flight.files.zenoh), "--connect", endpoint,
        ])  # fmt: skip
        rp.wait_line(r"^replaying ", 30.0)
        assert rp.wait_exit(60.0) == 0, rp.text()
        view = lt.call(model.snapshot)
    finally:
        if src is not None:
            src.close()
        if lt is not None:
            lt.close()
        pg.close()
    assert [r.vehicle_id for r in view.rows] == ["1", "2", "3"]
    # latest-wins subscriptions coalesce states at 4x on a loaded machine (a fresh-clone run with
    # a CPU hog and two more pytest workers on the 2 cores: 263 states, against > 300 asked
    # then): at least one second's worth of the three vehicles' 50 Hz states arrives
    assert view.counts["state"] > 3 * 50 and view.counts["metrics"] > 20
    assert "mission clock started" in "\n".join(e.text for e in view.events)
    assert "replayed " in rp.text()


def test_formup_export_csv_writes_one_row_per_message(flight: Flight, tmp_path: Path) -> None:
    import csv

    res = subprocess.run(
        [PY, "-m", "coordinator", "export", str(flight.run_dir), "--csv", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=100,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    msgs = list(read_messages(flight.run_dir / "bus.mcap"))
    states = [m for m in msgs if m.schema == "formup.VehicleState"]
    with (tmp_path / "states.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(states)
    assert float(rows[-1]["pos_ned_m_2"]) == states[-1].obj["pos_ned_m"][2]
    assert rows[-1]["topic"] == states[-1].topic
    with (tmp_path / "metrics.csv").open() as f:
        head = next(csv.reader(f))
    assert {"centroid_err_m", "vehicle_err_m.1", "vehicle_err_m.3", "phase"} <= set(head)


@pytest.mark.timeout(180)
def test_formup_demo_headless_records_into_runs_timestamp(tmp_path: Path) -> None:
    """``formup demo --headless`` (here on a short mission and free ports, on sim time) leaves
    ``runs/<UTC timestamp>/`` in its working directory: three tlogs with 50 Hz attitude
    targets while flying, and a complete MCAP with every message type."""
    import re

    files = write_swarm_files(
        tmp_path, "demo", steps=({"kind": "form", "duration_s": 6.0, "centroid_m": [0.0, 0.0]},)
    )
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    with ProcessGroup() as pg:
        demo = pg.start("demo", [
            PY, "-m", "coordinator", "demo", "--headless", "--sim-time", "--mission",
            str(files.mission), "--zenoh", str(files.zenoh),
        ], cwd=cwd)  # fmt: skip
        assert demo.wait_exit(150.0) == 0, demo.text()[-3000:]
    (run,) = (cwd / "runs").iterdir()
    t_clock = next(
        m.t_ns / 1e9 for m in read_messages(run / "bus.mcap")
        if m.schema == "formup.Event" and m.obj["detail"] == "mission clock started"
    )  # fmt: skip
    assert re.fullmatch(r"\d{8}-\d{6}", run.name)
    assert sorted(p.name for p in run.glob("*.tlog")) == [f"vehicle-{k}.tlog" for k in (1, 2, 3)]
    for k in (1, 2, 3):
        got = _tlog(run / f"vehicle-{k}.tlog")
        sat = [(ts, tb) for t, ts, _, tb in got if t == "SET_ATTITUDE_TARGET"]
        assert len(sat) > 200
        # while the law flies the vehicle (the form step: mission clock + 1..5 s of vehicle
        # time), it answers the vehicle's 50 Hz telemetry: on sim time every tick is held for
        # its answer, so 48-52 distinct answered vehicle times per second of time_boot_ms
        tb0 = min(tb for ts, tb in sat if ts >= t_clock)  # the vehicle's time at the start
        window = [tb for _, tb in sat if tb0 + 1000 <= tb < tb0 + 5000]
        assert 0.96 * 50 <= _distinct_rate_hz(window) <= 1.04 * 50, window
    with (run / "bus.mcap").open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None and {s.name for s in summary.schemas.values()} == set(SCHEMAS)
    assert (run / "flight.npz").is_file() and f"wrote runs/{run.name}/bus.mcap" in demo.text()
