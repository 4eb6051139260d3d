"""``formup check`` against the real SITLs (issue #15 item 5): one PX4 or ArduCopter SITL
instance on its default ports (``udpin:127.0.0.1:14540``), found as tests/link/test_sitl_signing
finds it (FORMUP_PX4_SITL / FORMUP_ARDUPILOT_SITL or ../shared/; skipped with one line without).

While the autopilot boots the check exits 3 and its row says what it waits for; it is run again
until the autopilot is ready (ArduCopter: ~45 s after boot), then it exits 0 and the row carries
the autopilot's own figures: its HEARTBEAT, 50 Hz streams counted on its time_boot_ms, its hover
thrust parameter, its ground mode, disarmed. Nothing arms.
"""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.integration.test_check import parse_table
from tests.link.test_sitl_signing import ROOT, _sitl

pytestmark = [pytest.mark.sitl, pytest.mark.integration, pytest.mark.xdist_group("sitl")]

#: wall seconds the autopilot may take to become ready (ArduCopter SITL: ~45 s after boot)
READY_WITHIN_S = 120.0

EXPECT = {  # autopilot -> (heartbeat, hover thrust cell, a ground mode)
    "px4": ("PX4 QUADROTOR 1/1", r"0\.\d{3} \(MPC_THR_HOVER\)", r"AUTO\.\w+"),
    "ardupilot": ("ArduPilot QUADROTOR 1/1", r"0\.\d{3} \(MOT_THST_HOVER\)", r"STABILIZE"),
}


def _swarm(path: Path, autopilot: str) -> Path:
    path.write_text(
        f'name = "check-sitl-{autopilot}"\naltitude_m = 2.0\n\n[graph]\nkind = "complete"\n'
        'leader = 1\n\n[formation]\nshape = "line"\nsize_m = 1.0\n\n[[vehicle]]\nid = 1\n'
        f'system_id = 1\nconnection = "udpin:127.0.0.1:14540"\nautopilot = "{autopilot}"\n'
    )
    return path


@pytest.mark.timeout(240)
@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_check_against_sitl(tmp_path: Path, autopilot: str) -> None:
    swarm = _swarm(tmp_path / "swarm.toml", autopilot)
    argv = [sys.executable, "-m", "coordinator", "check", "--swarm", str(swarm), "--timeout", "8"]
    runs: list[tuple[int, str]] = []
    with _sitl(autopilot, tmp_path / "sitl"):
        t_end = time.monotonic() + READY_WITHIN_S
        while time.monotonic() < t_end:
            done = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=60)
            runs.append((done.returncode, done.stdout + done.stderr))
            if done.returncode == 0:
                break
    for rc, out in runs:
        print(f"--- exit {rc}\n{out}")
        assert "Traceback" not in out and "ExceptionGroup" not in out, out
        assert rc in (0, 3), out
    rc, out = runs[-1]
    assert rc == 0, out
    row = parse_table(out)["1"]
    heartbeat, hover, mode = EXPECT[autopilot]
    assert row["heartbeat"] == heartbeat, row
    assert re.fullmatch(hover, row["hover thrust"]), row
    assert re.fullmatch(mode, row["mode"]), row
    assert row["armed"] == "disarmed" and row["origin"] == "known", row
    # 50 Hz requested; on the autopilot's own clock (PX4 SIH is lockstep: wall time would lie)
    assert 45.0 <= float(row["ATT Hz"]) <= 55.0, row
    assert 45.0 <= float(row["LPOS Hz"]) <= 55.0, row
    assert row["status"] == "ready", row
    for _rc, out_before in runs[:-1]:  # booting: the row said what it waited for
        status = parse_table(out_before)["1"]["status"]
        assert status.startswith(("waiting for ", "no HEARTBEAT")), status
