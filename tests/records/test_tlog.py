"""Telemetry logs: pymavlink reads what :mod:`coordinator.link.tlog` writes, frame by frame."""

from __future__ import annotations

import asyncio
import os
import struct
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from coordinator.link.linkconfig import LinkConfig
from coordinator.link.tlog import TlogSet, TlogWriter, frame_spans
from coordinator.link.vehicle import VehicleLink
from tests.ports import free_udp_block


def _mav(sysid: int = 1) -> mavlink.MAVLink:
    return mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)


def _frames() -> list[bytes]:
    m = _mav()
    hb = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(m)
    att = mavlink.MAVLink_attitude_message(10, 0.1, -0.2, 0.3, 0.0, 0.0, 0.0).pack(m)
    pos = mavlink.MAVLink_local_position_ned_message(10, 1.0, 2.0, -3.0, 0, 0, 0).pack(m)
    return [hb, att, pos]


def _read(path: Path) -> list[tuple[str, float, object]]:
    log = mavutil.mavlink_connection(str(path))
    out = []
    while True:
        m = log.recv_match()
        if m is None:
            break
        if m.get_type() != "BAD_DATA":
            out.append((m.get_type(), m._timestamp, m))
    return out


def test_frame_spans_split_a_bundled_datagram_by_headers() -> None:
    hb, att, pos = _frames()
    spans, stop = frame_spans(hb + att + pos)
    assert [b - a for a, b in spans] == [len(hb), len(att), len(pos)]
    assert stop == len(hb) + len(att) + len(pos)
    spans, stop = frame_spans(hb + att[:10])
    assert spans == [(0, len(hb))] and stop == len(hb)  # the cut frame is not one


def test_a_multi_frame_datagram_becomes_one_record_per_frame(tmp_path: Path) -> None:
    hb, att, pos = _frames()
    t_ns = [1_700_000_000_123_456_000]
    w = TlogWriter(tmp_path / "v.tlog", clock_ns=lambda: t_ns[0])
    w.received_datagram(hb + att + pos)
    t_ns[0] += 20_000_000
    w.received_datagram(b"\x00garbage" + att + pos[:7])  # garbage, one frame, a cut frame
    w.sent(pos)
    w.close()
    raw = (tmp_path / "v.tlog").read_bytes()
    # record layout: 8-byte big-endian microseconds, then the frame
    assert struct.unpack(">Q", raw[:8])[0] == 1_700_000_000_123_456
    assert raw[8 : 8 + len(hb)] == hb
    assert len(raw) == 5 * 8 + len(hb) + 2 * len(att) + 2 * len(pos)
    assert w.skipped_bytes == len(b"\x00garbage") + 7
    got = _read(tmp_path / "v.tlog")
    assert [t for t, _, _ in got] == [
        "HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED", "ATTITUDE", "LOCAL_POSITION_NED",
    ]  # fmt: skip
    assert got[0][1] == pytest.approx(1_700_000_000.123456, abs=1e-6)
    assert got[3][1] == pytest.approx(1_700_000_000.143456, abs=1e-6)
    assert got[1][2].roll == pytest.approx(0.1, abs=1e-6)


def test_a_stream_frame_cut_between_chunks_waits_for_the_rest(tmp_path: Path) -> None:
    hb, att, pos = _frames()
    data = hb + att + pos
    w = TlogWriter(tmp_path / "s.tlog")
    for k in range(0, len(data), 7):  # 7-byte chunks cut every frame
        w.received_stream(data[k : k + 7])
    w.close()
    assert [t for t, _, _ in _read(tmp_path / "s.tlog")] == [
        "HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED",
    ]  # fmt: skip
    assert w.skipped_bytes == 0


def test_parts_rotate_by_size_and_each_part_reads_alone(tmp_path: Path) -> None:
    _, att, _ = _frames()
    w = TlogWriter(tmp_path / "r.tlog", flush_s=0.0, max_bytes=1000)
    for _ in range(100):
        w.received_datagram(att)
    w.close()
    assert len(w.paths) >= 4
    counts = [len(_read(p)) for p in w.paths]
    assert sum(counts) == 100 and all(c > 0 for c in counts)
    assert w.paths[1].name == "r.2.tlog"


def test_records_reach_the_file_within_the_flush_interval_without_close(tmp_path: Path) -> None:
    _, att, _ = _frames()
    t_ns = [0]
    w = TlogWriter(tmp_path / "f.tlog", flush_s=0.5, clock_ns=lambda: t_ns[0])
    w.received_datagram(att)
    assert os.path.getsize(tmp_path / "f.tlog") == 0  # buffered
    t_ns[0] = 600_000_000
    w.received_datagram(att)
    assert os.path.getsize(tmp_path / "f.tlog") == 2 * (8 + len(att))  # no close(): flushed


@pytest.mark.integration
@pytest.mark.timeout(40)
async def test_a_live_link_to_vehiclesim_is_logged_both_ways(tmp_path: Path) -> None:
    base = free_udp_block(1)
    proc = subprocess.Popen([
        sys.executable, "-m", "vehiclesim", "--count", "1", "--bind-host", "127.0.0.1",
        "--bind-port-base", str(base), "--listen-only", "--quiet",
    ])  # fmt: skip
    tlogs = TlogSet(tmp_path)
    try:
        link = VehicleLink(f"udpout:127.0.0.1:{base}", LinkConfig(on_link=tlogs.attach),
                           name="vehicle 1")  # fmt: skip
        await link.connect(15.0)
        await link.set_message_interval(mavlink.MAVLINK_MSG_ID_ATTITUDE, 50.0)
        await link.set_message_interval(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50.0)
        await asyncio.sleep(0.5)
        n0 = link.message_counts().get("ATTITUDE", 0)
        t0 = time.time()
        for _ in range(100):  # 2 s of attitude targets at 50 Hz
            link.send_attitude_target((1.0, 0.0, 0.0, 0.0), 0.0)
            await asyncio.sleep(0.02)
        t1 = time.time()
        await link.close()
        n_att = link.message_counts()["ATTITUDE"]  # every one received, up to the close
    finally:
        tlogs.close()
        proc.terminate()
        proc.wait(5)
    got = _read(tmp_path / "vehicle-1.tlog")
    types = Counter(t for t, _, _ in got)
    assert types["SET_ATTITUDE_TARGET"] == 100
    assert types["ATTITUDE"] == n_att  # every received frame, no more
    att = [m for t, ts, m in got if t == "ATTITUDE" and t0 <= ts <= t1]
    att_window = len(att)
    # ~50 Hz on the vehicle's own clock (ATTITUDE time_boot_ms), at any speed of the machine
    span_s = (att[-1].time_boot_ms - att[0].time_boot_ms) / 1000.0  # type: ignore[attr-defined]
    assert 40 * span_s <= att_window - 1 <= 60 * span_s, (att_window, span_s)
    assert n_att - n0 >= att_window - 5
    gcs = [m for t, _, m in got if t == "HEARTBEAT" and m.get_srcSystem() == 255]
    assert gcs and any(m.get_srcSystem() == 1 for t, _, m in got if t == "HEARTBEAT")
    stamps = [ts for _, ts, _ in got]
    assert stamps == sorted(stamps) and abs(stamps[0] - t0) < 10
