"""MAVProxy, run non-interactively against a vehiclesim vehicle: heartbeat, mode, arming state."""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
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
        try:
            time.sleep(4.0)
            # arm from a second GCS socket (MAVProxy's stdin is not read when non-interactive)
            mav = mavlink.MAVLink(None, srcSystem=254, srcComponent=190)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.sendto(
                    mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav),
                    ("127.0.0.1", sim.bind_base),
                )
            time.sleep(2.5)
        finally:
            proc.terminate()
            out = proc.communicate(timeout=10)[0]
    assert "Detected vehicle 1:1" in out, out
    assert "Mode LOITER" in out, out  # MAVProxy's name for PX4 AUTO.LOITER
    assert "ARMED" in out, out
