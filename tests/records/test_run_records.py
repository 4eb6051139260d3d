"""A networked run records as it flies: a ``formup run`` killed with SIGKILL in mid-flight leaves
tlogs that pymavlink reads up to within one flush interval of the kill, and an MCAP with every
message type; a ``formup record`` killed the same way leaves an MCAP readable up to its last
flush."""

from __future__ import annotations

import os
import signal
import time
from collections import Counter
from pathlib import Path

import pytest
from mcap.reader import make_reader
from pymavlink import mavutil

from coordinator.record.jsonform import SCHEMAS
from coordinator.record.mcapfile import read_messages
from tests.integration.e2e_helpers import (
    PY,
    processes,
    run_argv,
    vehiclesim_argv,
    write_swarm_files,
)

pytestmark = [pytest.mark.integration, pytest.mark.xdist_group("flights")]

FLUSH_S = 0.5
MCAP_MAGIC = b"\x89MCAP0\r\n"


def _tlog(path: Path) -> list[tuple[str, float, int]]:
    log = mavutil.mavlink_connection(str(path))
    out = []
    while (m := log.recv_match()) is not None:
        if m.get_type() != "BAD_DATA":
            out.append((m.get_type(), m._timestamp, m.get_srcSystem()))
    return out


def _wait(pred, timeout_s: float) -> bool:  # type: ignore[no-untyped-def]
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(0.1)
    return False


@pytest.mark.timeout(120)
def test_a_run_killed_mid_flight_leaves_readable_tlogs_and_mcaps(tmp_path: Path) -> None:
    f = write_swarm_files(
        tmp_path, "kill", steps=({"kind": "form", "duration_s": 60.0, "centroid_m": [0.0, 0.0]},)
    )
    run_dir, rec_dir = tmp_path / "run", tmp_path / "rec"
    with processes() as pg:
        pg.start("sim", vehiclesim_argv(f))
        run = pg.start("run", run_argv(f, "--record", str(run_dir)))
        run.wait_line(r"^recording to ", 30.0)
        rec = pg.start("rec", [
            PY, "-m", "coordinator", "record", "--swarm", f.name, "--out", str(rec_dir),
            "--zenoh", str(f.zenoh), "--connect", f.endpoint(),
        ])  # fmt: skip
        rec.wait_line(r"^recording ", 30.0)
        run.wait_line(r"^mission clock started", 60.0)
        time.sleep(5.0)  # flying the formation law
        t_kill = time.time()
        os.kill(rec.pid, signal.SIGKILL)
        os.kill(run.pid, signal.SIGKILL)
        run.wait_exit(10.0)
        rec.wait_exit(10.0)
        # the run's recorder child sees its parent gone and closes its MCAP properly
        mcap = run_dir / "bus.mcap"
        assert _wait(lambda: mcap.read_bytes().endswith(MCAP_MAGIC), 10.0)

    for k in range(1, f.n + 1):
        got = _tlog(run_dir / f"vehicle-{k}.tlog")
        types = Counter(t for t, _, _ in got)
        assert types["HEARTBEAT"] > 5 and types["ATTITUDE"] > 200, types
        t_last = max(ts for _, ts, _ in got)
        assert t_kill - FLUSH_S - 0.3 <= t_last <= t_kill + 0.1, (t_kill, t_last)
        sat = [ts for t, ts, _ in got if t == "SET_ATTITUDE_TARGET" and ts > t_kill - 4.0]
        assert 0.8 * 50 * 3.5 <= len(sat) <= 1.05 * 50 * 4.0, len(sat)  # ~50 Hz while flying
        assert {s for t, _, s in got if t == "SET_ATTITUDE_TARGET"} == {255}  # ours
        att = [ts for t, ts, s in got if t == "ATTITUDE" and ts > t_kill - 4.0]
        assert 0.8 * 50 * 3.5 <= len(att) <= 1.05 * 50 * 4.0, len(att)

    # the complete MCAP: the mcap reader's summary lists every message type
    with mcap.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    assert {s.name for s in summary.schemas.values()} == set(SCHEMAS)
    assert all(s.encoding == "jsonschema" for s in summary.schemas.values())
    topics = {c.topic for c in summary.channels.values()}
    assert {f"formup/{f.name}/vehicle/{k}/state" for k in range(1, 4)} <= topics
    msgs = list(read_messages(mcap))
    assert len(msgs) == summary.statistics.message_count  # type: ignore[union-attr]
    states = [m for m in msgs if m.schema == "formup.VehicleState"]
    assert sum(m.t_ns / 1e9 > t_kill - 4.0 for m in states) > 3 * 50 * 4 * 0.8
    assert max(m.t_ns for m in msgs) / 1e9 > t_kill - 0.3  # it was recording at the kill

    # the recorder killed with SIGKILL: no summary, messages up to its last flush
    cut = rec_dir / "bus.mcap"
    assert not cut.read_bytes().endswith(MCAP_MAGIC)
    got = list(read_messages(cut))
    kinds = {m.schema for m in got}
    assert {"formup.VehicleState", "formup.Setpoint", "formup.Status", "formup.Metrics"} <= kinds
    t_last = max(m.t_ns for m in got) / 1e9
    assert t_kill - FLUSH_S - 0.3 <= t_last <= t_kill + 0.1, (t_kill, t_last)
