"""MAVProxy, run non-interactively against a vehiclesim vehicle: heartbeat, mode, arming state."""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

# no xdist group (issue 11: the suite stays short): independent tests, one vehicle or swarm each;
# xdist spreads them over both workers (a group keeps a shared fixture's tests on one worker)
pytestmark = [pytest.mark.integration]

MAVPROXY = Path(sys.executable).parent / "mavproxy.py"


@pytest.mark.skipif(not MAVPROXY.exists() and not shutil.which("mavproxy.py"), reason="no MAVProxy")
def test_mavproxy_sees_heartbeat_mode_and_arming(vehiclesim_factory, tmp_path):
    with vehiclesim_factory(1) as sim:
        proc = subprocess.Popen(
            [
                sys.executable,
                str(MAVPROXY),
                f"--master=udpin:127.0.0.1:{sim.remote_base}",
                "--non-interactive",
                "--nowait",
                "--default-modules=",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            text=True,
            cwd=tmp_path,
        )
        lines: list[str] = []
        reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)  # type: ignore[arg-type]
        reader.start()

        def seen(text: str, timeout_s: float, every_s: float = 0.1, act=None) -> bool:
            """``text`` in MAVProxy's output within ``timeout_s`` (no fixed sleeps: MAVProxy's
            start-up takes seconds on a loaded machine); ``act`` runs every ``every_s``."""
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                if any(text in line for line in list(lines)):
                    return True
                if act is not None:
                    act()
                time.sleep(every_s)
            return False

        # arm from a second GCS socket (MAVProxy's stdin is not read when non-interactive)
        mav = mavlink.MAVLink(None, srcSystem=254, srcComponent=190)
        gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

        def arm() -> None:
            cmd = mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
            gcs.sendto(cmd.pack(mav), ("127.0.0.1", sim.bind_base))

        try:
            seen("Mode LOITER", 60.0)
            # vehiclesim, as PX4, streams to the first address it hears from: MAVProxy's own 1 Hz
            # GCS heartbeat must reach it before the arm command's socket does
            time.sleep(2.5)
            seen("ARMED", 30.0, every_s=1.0, act=arm)
        finally:
            gcs.close()
            proc.terminate()
            proc.wait(timeout=10)
            reader.join(timeout=5)
        out = "".join(lines)
    assert "Detected vehicle 1:1" in out, out
    assert "Mode LOITER" in out, out  # MAVProxy's name for PX4 AUTO.LOITER
    assert "ARMED" in out, out
