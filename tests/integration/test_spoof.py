"""Issue 16 end to end: the spoof of the issue, at 100 times its rate, against a flying
``formup run`` (vehiclesim, real UDP and Zenoh), next to a clean run of the same mission.

The issue's spoof: 0.4 s of datagrams to vehicle 1's link from another port, a HEARTBEAT with
system id 1, an ATTITUDE with roll = pitch = 0.5 rad and random bytes, 66 datagrams in all;
here 6600 in the same 0.4 s, sent 5 s into the ramp phase. Checked: not one byte comes back to
the spoofer's port, the coordinator reports every spoofed datagram as dropped, the ramp's tilt
stays that of a clean flight (the issue saw 39.6 deg against 0.21), and the per-phase formation
and centroid figures stay within 1 cm of the clean run flown at the same time, beyond the
difference the two real-time runs already show in the form phase, before the spoof (on a loaded
machine two clean real-time runs differ by about 1 cm; helper simtime's sim-time e2e flights
will make the comparison exact).
"""

from __future__ import annotations

import random
import re
import socket
import threading
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from .e2e_helpers import (
    parse_phase_table,
    processes,
    run_argv,
    vehiclesim_argv,
    write_swarm_files,
)

pytestmark = [pytest.mark.integration, pytest.mark.xdist_group("flights")]

SPOOF_DATAGRAMS = 6600  # 100 x the 66
SPOOF_S = 0.4
TOL_M = 0.01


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


@pytest.mark.timeout(200)
def test_spoof_at_100x_changes_nothing_against_a_clean_run(tmp_path: Path) -> None:
    clean = write_swarm_files(tmp_path, "clean")
    spoofed = write_swarm_files(tmp_path, "spoofed")
    spoofer = Spoofer(spoofed.udp_base)  # vehicle 1's link
    try:
        with processes() as group:
            sims = [group.start(f"sim {f.name}", vehiclesim_argv(f)) for f in (clean, spoofed)]
            for s in sims:
                s.wait_line("vehiclesim ready", 20.0)
            runs = [group.start(f"run {f.name}", run_argv(f)) for f in (clean, spoofed)]
            t_clock = runs[1].wait_line("mission clock started", 60.0)
            # the ramp phase runs from 15 s to 25 s of the mission clock: spoof at 20 s
            time.sleep(max(0.0, t_clock + 20.0 - time.monotonic()))
            spoofer.spoof()
            rcs = [r.wait_exit(120.0) for r in runs]
            outputs = [r.text() for r in runs]
        time.sleep(0.2)
    finally:
        spoofer.close()
    assert rcs == [0, 0], [o[-2000:] for o in outputs]
    assert spoofer.sent == SPOOF_DATAGRAMS
    assert spoofer.received == 0  # no setpoint (nor anything else) to the foreign port
    out = outputs[1]
    assert f"dropping datagrams from 127.0.0.1:{spoofer.port}" in out, out[-2000:]
    dropped = [
        int(m[1])
        for m in re.finditer(
            rf"udpin:127\.0\.0\.1:{spoofed.udp_base}: (\d+) datagrams from foreign addresses", out
        )
    ]
    assert dropped == [SPOOF_DATAGRAMS], out[-2000:]
    rows_clean, rows_spoofed = parse_phase_table(outputs[0]), parse_phase_table(outputs[1])
    assert [r.label for r in rows_spoofed] == ["1 form", "2 track ramp", "3 hold"]

    def figures(r: object) -> tuple[float, ...]:
        return (r.rms_formation_m, r.rms_centroid_m, r.final_centroid_m)  # type: ignore[attr-defined]

    # real-time runs differ a little even when clean (the machine's load, not the spoof): the
    # difference in the form phase, which ends before the spoof starts, measures it, and the
    # phases with and after the spoof may differ by 1 cm more than that (a sim-time flight
    # removes this noise; see the module docstring)
    noise_m = max(
        abs(a - b) for a, b in zip(figures(rows_clean[0]), figures(rows_spoofed[0]), strict=True)
    )
    for a, b in zip(rows_clean, rows_spoofed, strict=True):
        print(f"{a.label}: clean {figures(a)} spoofed {figures(b)} noise {noise_m:.4f} m")
        for fa, fb in zip(figures(a), figures(b), strict=True):
            assert abs(fa - fb) < TOL_M + noise_m, (a, b, noise_m)
        # the spoofed attitude (0.5 rad) never reached the law: the tilt is a clean flight's
        # (the clean run's own form-phase tilt reached 0.126 rad once; the spoof's is 0.5 rad)
        assert b.max_tilt_rad < a.max_tilt_rad + 0.03 and b.max_tilt_rad < 0.2, (a, b)
