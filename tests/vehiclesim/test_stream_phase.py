"""Same-rate streams of one vehicle fall due on the same ticks and share one datagram (issue #4).

:meth:`vehiclesim.schedule.Schedule.set_interval` anchors a stream on the phase of another
stream of the same vehicle whose interval is an integer multiple or divisor of its own.
"""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import time
from collections import Counter

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from tests.ports import free_udp_block
from vehiclesim import personality as pers
from vehiclesim.fleetconfig import FleetConfig
from vehiclesim.schedule import COLUMN, Schedule

ATT = COLUMN[pers.MSG_ATTITUDE]
LPN = COLUMN[pers.MSG_LOCAL_POSITION_NED]
TICK_S = 1.0 / FleetConfig().physics_rate_hz  # vehiclesim's physics tick (250 Hz: 4 ms)


def run_ticks(
    sched: Schedule, sets: list[tuple[float, int, float]], duration_s: float
) -> np.ndarray:
    """(ticks, N, M) due tables over ``duration_s`` of ``TICK_S`` ticks.

    ``sets``: ``(t_s, msg_id, interval_s)`` applied to every vehicle just before the first tick
    at or after ``t_s`` (as the fleet handles a command between two ticks).
    """
    pending = sorted(sets)
    out = []
    for k in range(1, round(duration_s / TICK_S) + 1):
        now = k * TICK_S
        while pending and pending[0][0] <= now:
            t_s, msg_id, iv = pending.pop(0)
            for i in range(sched.n):
                sched.set_interval(i, msg_id, iv, t_s)
        out.append(sched.due(now).copy())
    return np.array(out)


@pytest.mark.parametrize("defaults", ["px4", "none"])
def test_attitude_and_local_position_at_50_hz_fall_due_on_the_same_ticks(defaults: str) -> None:
    rates = dict(pers.PX4.default_rates_hz) if defaults == "px4" else {}
    sched = Schedule(4, rates)
    due = run_ticks(
        sched, [(0.003, pers.MSG_ATTITUDE, 0.02), (0.011, pers.MSG_LOCAL_POSITION_NED, 0.02)], 2.012
    )
    due = due[3:]  # from the first tick after the second command (t = 0.012 s): 500 ticks, 2 s
    assert len(due) == 500
    att, lpn = due[:, :, ATT], due[:, :, LPN]
    assert np.array_equal(att, lpn)
    counts = att.sum(axis=0)
    assert np.all(np.abs(counts - 100) <= 1), counts  # 50 Hz +- 1 % over 2 s
    ticks = [np.flatnonzero(att[:, i]) for i in range(4)]
    assert all(set(np.diff(t).tolist()) == {5} for t in ticks)  # every 5th tick: 20 ms
    if defaults == "px4":
        # anchored on the default 50 Hz streams too: one burst per vehicle every 20 ms
        q = COLUMN[pers.MSG_ATTITUDE_QUATERNION]
        assert np.array_equal(att, due[:, :, q])
        assert np.array_equal(due.any(axis=2), att)


def test_multiple_and_divisor_intervals_share_ticks_and_others_keep_now() -> None:
    # ATTITUDE 100 Hz; LOCAL_POSITION_NED 50 Hz (divisor) and ATTITUDE_TARGET 250 Hz (multiple)
    sched = Schedule(2, {})
    att_t = COLUMN[pers.MSG_ATTITUDE_TARGET]
    due = run_ticks(
        sched,
        [
            (0.003, pers.MSG_ATTITUDE, 0.01),
            (0.013, pers.MSG_LOCAL_POSITION_NED, 0.02),
            (0.021, pers.MSG_ATTITUDE_TARGET, 0.004),
        ],
        2.024,
    )[6:]
    att, lpn, tgt = due[:, :, ATT], due[:, :, LPN], due[:, :, att_t]
    assert np.all(att[lpn])  # every LOCAL_POSITION_NED tick is an ATTITUDE tick
    assert np.all(tgt[att])  # ... and every ATTITUDE tick an ATTITUDE_TARGET tick
    assert np.all(np.abs(lpn.sum(axis=0) - 100) <= 1)
    assert np.all(np.abs(att.sum(axis=0) - 200) <= 2)
    # 30 Hz has no integer ratio with 100 Hz, 50 Hz or 250 Hz: it starts at now_s
    sched.set_interval(0, pers.MSG_GLOBAL_POSITION_INT, 1 / 30, 2.0371)
    assert sched.next_s[0, COLUMN[pers.MSG_GLOBAL_POSITION_INT]] == 2.0371
    # a commensurate one lands on the grid of its same-rate anchor (LOCAL_POSITION_NED), at or
    # after now_s
    sched.set_interval(0, pers.MSG_ATTITUDE_QUATERNION, 0.02, 2.0371)
    nq = sched.next_s[0, COLUMN[pers.MSG_ATTITUDE_QUATERNION]]
    assert 2.0371 <= nq < 2.0371 + 0.02
    periods = (nq - sched.next_s[0, LPN]) / 0.02
    assert abs(periods - round(periods)) < 1e-6
    # stopping a stream and restoring the default keep working
    sched.set_interval(0, pers.MSG_ATTITUDE, math.inf, 2.04)
    assert sched.next_s[0, ATT] == math.inf and sched.rate_hz(0, pers.MSG_ATTITUDE) == 0.0


# ---------------------------------------------------------------------------------------------
# end to end: python -m vehiclesim over real UDP


def _frames(rx: mavlink.MAVLink, data: bytes) -> list[mavlink.MAVLink_message]:
    rx.buf = bytearray()
    rx.buf_index = 0
    return rx.parse_buffer(data) or []


def test_vehiclesim_sends_attitude_and_local_position_in_one_datagram() -> None:
    n = 2
    base = free_udp_block(n)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    argv = [sys.executable, "-m", "vehiclesim", "--count", str(n)]
    argv += ["--bind-port-base", str(base), "--listen-only", "--quiet"]
    proc = subprocess.Popen(
        argv,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env=env,
    )
    socks = []
    try:
        tx = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        rx = mavlink.MAVLink(None)
        rx.robust_parsing = True
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            s.settimeout(0.05)
            socks.append(s)

        def drain(s: socket.socket, seconds: float) -> list[list[mavlink.MAVLink_message]]:
            out, end = [], time.monotonic() + seconds
            while time.monotonic() < end:
                try:
                    data = s.recv(65535)
                except TimeoutError:
                    continue
                out.append(_frames(rx, data))
            return out

        def sim_window(
            s: socket.socket, settle_ms: int, att_frames: int
        ) -> list[list[mavlink.MAVLink_message]]:
            out: list[list[mavlink.MAVLink_message]] = []
            start_ms, deadline = None, time.monotonic() + 60.0
            while sum(m.get_type() == "ATTITUDE" for f in out for m in f) < att_frames:
                assert time.monotonic() < deadline, "too few ATTITUDE frames"
                try:
                    frames = _frames(rx, s.recv(65535))
                except TimeoutError:
                    continue
                t_ms = [m.time_boot_ms for m in frames if hasattr(m, "time_boot_ms")]
                if start_ms is None and t_ms:
                    start_ms = t_ms[0] + settle_ms
                if start_ms is not None and (min(t_ms) >= start_ms if t_ms else out):
                    out.append(frames)
            return out

        hb = tx.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        for i, s in enumerate(socks):  # talk first (listen-only), until the vehicle answers
            deadline = time.monotonic() + 20.0
            while True:
                assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
                assert time.monotonic() < deadline, "vehiclesim did not answer"
                s.sendto(hb.pack(tx), ("127.0.0.1", base + i))
                if drain(s, 0.1):
                    break
        for s in socks:  # what was buffered during the hand-shakes: older than the commands
            drain(s, 0.05)
        for i, s in enumerate(socks):
            for msg_id in (pers.MSG_ATTITUDE, pers.MSG_LOCAL_POSITION_NED):
                cmd = tx.command_long_encode(
                    i + 1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 20_000, 0, 0, 0, 0, 0
                )
                s.sendto(cmd.pack(tx), ("127.0.0.1", base + i))
                time.sleep(0.006)  # a few ms apart: different ticks
        # from 0.3 s of sim time after the commands (the acks, the old phases) 75 ATTITUDE frames
        # of each vehicle (1.5 s of sim time), however long this machine takes to send them
        got = [sim_window(s, 300, 75) for s in socks]  # one after the other: buffered
    finally:
        proc.terminate()
        proc.wait(10)
        for s in socks:
            s.close()
    for i, datagrams in enumerate(got):
        att_frames = together = 0
        att_ms: list[int] = []
        for frames in datagrams:
            types = Counter(m.get_type() for m in frames)
            att_frames += types["ATTITUDE"]
            if types["LOCAL_POSITION_NED"]:
                together += types["ATTITUDE"]
            att_ms += [m.time_boot_ms for m in frames if m.get_type() == "ATTITUDE"]
        assert att_frames >= 75, (i, att_frames)
        assert together >= 0.9 * att_frames, (i, together, att_frames)
        # 50 Hz in sim time (the time stamps), and about one datagram per ATTITUDE frame
        rate_hz = (len(att_ms) - 1) / ((att_ms[-1] - att_ms[0]) * 1e-3)
        assert abs(rate_hz - 50.0) <= 0.5, rate_hz
        assert len(datagrams) <= 1.1 * att_frames + 2, (len(datagrams), att_frames)
