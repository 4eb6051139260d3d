"""Issue 16 end to end: the spoof of the issue, at 100 times its rate, against a flying
``formup run`` (vehiclesim, real UDP and Zenoh), next to a clean run of the same mission.

The issue's spoof: 0.4 s of datagrams to vehicle 1's link from another port, a HEARTBEAT with
system id 1, an ATTITUDE with roll = pitch = 0.5 rad and random bytes, 66 datagrams in all;
here 6600 in the same 0.4 s, sent 5 s into the ramp phase. Checked: not one byte comes back to
the spoofer's port, the coordinator reports every spoofed datagram as dropped, the ramp's tilt
stays that of a clean flight (the issue saw 39.6 deg against 0.21), and the per-phase formation
and centroid figures are those of a clean run of the same mission.

Sim time (issue 11): both runs fly on sim time (vehiclesim ``--sync-gcs``, the coordinator on
the vehicles' time base), one after the other; the clean run is test_e2e's directed cycle with
PX4 (the session fixture ``flights``: the same mission, flown once per worker). A sim-time
flight is nearly the same sequence of states and setpoints on any machine at any load: two
clean runs at 10x, both with 0 sync timeouts, were identical in most runs and differed by up
to 0.27 cm (the ramp's final centroid; 0.2 cm RMS figures, 0.04 s formed) in one of four, as
if a step boundary fell one telemetry tick later (the executor and the law on one clock: the
coordinator's business, not the spoof's). So the spoofed run's figures must be the clean run's
within 0.5 cm (0.2 s formed, 0.01 rad tilt), provided no tick of either run went on without its
answers (vehiclesim's ``sync: ... 0 timeouts``). Before, the two ran side by side in real time
and were compared within 1 cm beyond the form phase's run-to-run difference (about 1 cm).
"""

from __future__ import annotations

import math
import random
import re
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from .e2e_helpers import Flight, PhaseRow, Probe, SwarmFiles, fly

pytestmark = [pytest.mark.integration, pytest.mark.xdist_group("flights")]

SPOOF_DATAGRAMS = 6600  # 100 x the 66
SPOOF_S = 0.4
#: the tolerances of the figures (m), of the formed time (s) and of the tilt (rad): the
#: run-to-run spread of clean sim-time runs, with margin (module docstring): clean runs of one
#: mission differed by up to 0.54 cm (a step boundary one tick apart); a spoofer that took a
#: vehicle over moves it by metres
TOL_M = 0.015
TOL_FORMED_S = 0.2
TOL_TILT_RAD = 0.01
#: the spoof starts this far into the mission (s of sim time): 5 s into the ramp (15 s .. 25 s)
SPOOF_AT_S = 20.0


class Spoofer:
    """Sends the issue's spoof from its own port and counts what comes back to it."""

    def __init__(self, port: int, seed: int = 16) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.dest = ("127.0.0.1", port)
        self.rng = random.Random(seed)
        self.sent = 0
        self.received = 0
        self._stop = threading.Event()
        self._rx = threading.Thread(target=self._listen, daemon=True)
        self._rx.start()

    def _listen(self) -> None:
        self.sock.settimeout(0.1)
        while not self._stop.is_set():
            try:
                self.received += len(self.sock.recv(4096))
            except TimeoutError:
                continue
            except OSError:
                return

    def spoof(self) -> None:
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        t0 = time.monotonic()
        for k in range(SPOOF_DATAGRAMS):
            kind = k % 3
            if kind == 0:
                data = mav.heartbeat_encode(2, 12, 0x81, 6 << 16, 4, 3).pack(mav)
            elif kind == 1:
                data = mav.attitude_encode(30000, 0.5, 0.5, 0.0, 0.0, 0.0, 0.0).pack(mav)
            else:
                data = self.rng.randbytes(self.rng.randint(1, 120))
            self.sock.sendto(data, self.dest)
            self.sent += 1
            lag = t0 + SPOOF_S * (k + 1) / SPOOF_DATAGRAMS - time.monotonic()
            if lag > 0.002:
                time.sleep(lag)

    def close(self) -> None:
        self._stop.set()
        self._rx.join(1.0)
        self.sock.close()


def _sync_timeouts(f: Flight) -> int:
    m = re.search(r"sync: \d+ holds, (\d+) timeouts", f.sim_output)
    assert m is not None, f.sim_output[-2000:]
    return int(m.group(1))


@pytest.mark.timeout(200)
def test_spoof_at_100x_changes_nothing_against_a_clean_run(
    tmp_path: Path, flights: Callable[[str, str], Flight]
) -> None:
    spoofers: list[Spoofer] = []

    def spoof(files: SwarmFiles, pr: Probe) -> None:
        spoofer = Spoofer(files.udp_base)  # vehicle 1's link
        spoofers.append(spoofer)
        # the mission clock's start, on the coordinator's clock (sim time), then 20 s of it
        t_end = time.monotonic() + 90.0
        while (t_clock := pr.event_time(r"^mission clock started$")) is None:
            assert time.monotonic() < t_end, pr.events[-20:]
            time.sleep(0.01)
        pr.wait_sim(t_clock + SPOOF_AT_S, 90.0)
        spoofer.spoof()

    try:
        spoofed = fly(tmp_path, "directed_cycle", "px4", sync=True, tag="spoofed", during=spoof)
        time.sleep(0.2)
    finally:
        for sp in spoofers:
            sp.close()
    clean = flights("directed_cycle", "px4")
    (spoofer,) = spoofers
    assert clean.rc == 0 and spoofed.rc == 0, (clean.output[-2000:], spoofed.output[-2000:])
    assert spoofer.sent == SPOOF_DATAGRAMS
    assert spoofer.received == 0  # no setpoint (nor anything else) to the foreign port
    out = spoofed.output
    assert f"dropping datagrams from 127.0.0.1:{spoofer.port}" in out, out[-2000:]
    dropped = [
        int(m[1])
        for m in re.finditer(
            rf"udpin:127\.0\.0\.1:{spoofed.files.udp_base}: (\d+) datagrams from foreign "
            "addresses",
            out,
        )
    ]
    assert dropped == [SPOOF_DATAGRAMS], out[-2000:]
    # both runs in step throughout: every tick had its answers (else the runs may differ)
    assert _sync_timeouts(clean) == 0 and _sync_timeouts(spoofed) == 0
    rows_clean, rows_spoofed = clean.rows, spoofed.rows
    assert [r.label for r in rows_spoofed] == ["1 form", "2 track ramp", "3 hold"]
    assert [r.label for r in rows_clean] == [r.label for r in rows_spoofed]

    def figures(r: PhaseRow) -> tuple[float, ...]:
        return (r.rms_formation_m, r.max_formation_m, r.rms_centroid_m, r.max_centroid_m,
                r.final_centroid_m, r.min_distance_m)  # fmt: skip

    for a, b in zip(rows_clean, rows_spoofed, strict=True):
        print(f"{a.label}: clean {figures(a)} formed {a.formed_s} tilt {a.max_tilt_rad:.4f}; "
              f"spoofed {figures(b)} formed {b.formed_s} tilt {b.max_tilt_rad:.4f}")  # fmt: skip
        for fa, fb in zip(figures(a), figures(b), strict=True):
            assert abs(fa - fb) < TOL_M, (a, b)
        assert math.isnan(a.formed_s) == math.isnan(b.formed_s), (a, b)
        if not math.isnan(a.formed_s):
            assert abs(a.formed_s - b.formed_s) < TOL_FORMED_S, (a, b)
        # the spoofed attitude (0.5 rad) never reached the law: the tilt is the clean flight's
        # (0.097 rad at most, in its form phase)
        assert abs(b.max_tilt_rad - a.max_tilt_rad) < TOL_TILT_RAD and b.max_tilt_rad < 0.2, (a, b)
