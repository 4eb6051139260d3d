"""formup against three real ArduCopter SITL instances (issue #13: "formup started right after
the autopilots boot waits for them and then flies").

The SITL is found through ``FORMUP_ARDUPILOT_SITL`` (a directory holding ``start.sh``), else
``../shared/ardupilot-sitl`` beside the repository; without either the test is skipped with one
line. It runs on the default ports (``UDP_BASE=14540``: formup listens on 14540-14542) in a
temporary run directory, one SITL flight at a time in the suite (``xdist_group("sitl")``),
and the instances are always stopped.

What it checks: ``formup run``, started just before ``start.sh`` (listening when the
autopilots boot), prints, per vehicle, what it
waits for (EKF origin, position, pre-arm checks), becomes ready tens of seconds of the SITL's
time after boot (~40 s here), then arms, takes off and flies a shortened paper mission (form,
ramp, hold) with law A, lands every vehicle and exits 0; the per-phase figures are asserted
with bounds that hold for ArduPilot's own attitude loop (its lag makes the formation worse than
on vehiclesim: see the module's ``BOUNDS``). The SITL runs ``SPEEDUP`` times faster than real
time and formup flies it on the vehicles' clock, so the flight takes about 40 s of wall time
(120 s at 1x); at 3x the figures were those of 1x within run-to-run variation (hold 12 / 9 cm,
against 15 / 9).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tests.integration.e2e_helpers import parse_phase_table, write_mission, write_zenoh_config
from tests.ports import free_tcp_port, udp_bound
from vehiclesim.personality import ARDUPILOT_SITL_START_UP

ROOT = Path(__file__).resolve().parents[2]
UDP_BASE = 14540

pytestmark = [pytest.mark.sitl, pytest.mark.integration, pytest.mark.xdist_group("sitl")]

#: a shortened paper mission (paper axes, m)
STEPS = (
    {"kind": "form", "duration_s": 20.0, "centroid_m": [0.0, 0.0]},
    {"kind": "track", "duration_s": 15.0,
     "reference": {"kind": "ramp", "end_m": [1.0, 0.0], "smooth": True}},
    {"kind": "hold", "duration_s": 15.0},
)  # fmt: skip

#: per phase: (formation rms max, centroid rms max) in metres, and the closest pair (m) after the
#: form phase. Measured on this SITL with the whole paper mission (law A, homes together):
#: formation rms 25 / 36 / 15 cm (form / ramp 2 m in 20 s / hold), centroid rms 19 / 35 / 9 cm,
#: closest pair 0.77-0.80 m after the form phase; bounds about twice that
BOUNDS = {"1 form": (0.6, 0.5), "2 track ramp": (0.6, 0.6), "3 hold": (0.35, 0.3)}
MIN_PAIR_M = 0.3
#: how far (s of the SITL's own time) its start-up may be from vehiclesim's model of it
START_UP_TOLERANCE_S = 12.0
#: the SITL runs this many times faster than real time (``SPEEDUP``) and formup flies it on the
#: vehicles' own clock (``--time-base vehicle``): the law, the mission and its figures are in the
#: SITL's time, only the readiness wait and the links' timeouts are wall time
SPEEDUP = 3


def _start_up_s(lines: list[tuple[float, str]], t_boot: float, k: int) -> tuple[float, float]:
    """(pre-arm bit on, ready) in wall seconds after the SITL's boot for vehicle ``k``, from
    formup's output lines stamped on arrival (``time.monotonic()``): the first progress line
    after the last one that lists the pre-arm checks (the bit may flicker on while the checks
    start), and the "ready after" line. Stamped by the test, not read from formup's own "(N s
    of 90 s)" counter: that counts from formup's start, which a loaded machine delays by
    seconds after the boot (imports), and the start-up would then look that much shorter."""
    ready = next(t for t, ln in lines if ln.startswith(f"vehicle {k}: ready after"))
    waits = [(t, "pre-arm" in ln) for t, ln in lines if ln.startswith(f"vehicle {k}: waiting for")]
    last = max((i for i, (_, pre) in enumerate(waits) if pre), default=-1)
    later = [t for t, _ in waits[last + 1 :]]
    return (later[0] if later else ready) - t_boot, ready - t_boot


def _read_lines(proc: subprocess.Popen[str], lines: list[tuple[float, str]]) -> None:
    """Append each line of ``proc``'s output with its arrival time (``time.monotonic()``)."""
    assert proc.stdout is not None
    for line in proc.stdout:
        lines.append((time.monotonic(), line.rstrip("\n")))


def _sitl_dir() -> Path | None:
    env = os.environ.get("FORMUP_ARDUPILOT_SITL")
    for cand in ([Path(env)] if env else []) + [ROOT.parent / "shared" / "ardupilot-sitl"]:
        if (cand / "start.sh").is_file():
            return cand
    return None


def _swarm_file(directory: Path, name: str) -> Path:
    text = (ROOT / "configs" / "swarms" / "paper-triangle.toml").read_text()
    text = text.replace('name = "paper-triangle"', f'name = "{name}"')
    text = text.replace('autopilot = "auto"', 'autopilot = "ardupilot"')
    text = text.replace("hover_thrust = 0.5", "hover_thrust = 0.39")  # MOT_THST_HOVER in SITL
    for k in range(3):
        text = text.replace(f"udpin:127.0.0.1:{14540 + k}", f"udpin:127.0.0.1:{UDP_BASE + k}")
    path = directory / "ardupilot-sitl.toml"
    path.write_text(text)
    return path


@pytest.mark.timeout(420)
def test_formup_waits_for_ardupilot_sitl_after_boot_then_flies(tmp_path: Path) -> None:
    sitl = _sitl_dir()
    if sitl is None:
        pytest.skip("no ArduCopter SITL (set FORMUP_ARDUPILOT_SITL, or ../shared/ardupilot-sitl)")
    name = f"ap-sitl-{os.getpid()}"
    swarm = _swarm_file(tmp_path, name)
    mission = write_mission(tmp_path / "mission.toml", swarm.name, STEPS, name="short-ap")
    zport = free_tcp_port()
    zenoh = write_zenoh_config(tmp_path / "zenoh.json5", "peer", [f"tcp/127.0.0.1:{zport}"], [])
    run_dir = tmp_path / "sitl"
    env = dict(os.environ, UDP_BASE=str(UDP_BASE), SPEEDUP=str(SPEEDUP), PYTHONUNBUFFERED="1")
    lines: list[tuple[float, str]] = []  # formup's output, stamped on arrival
    co = None
    t_boot = math.nan
    try:
        # formup first, listening before the autopilots boot (a loaded machine took longer than
        # their 6 s of wall time to the EKF origin to start it after them), then the SITL
        co = subprocess.Popen(
            [sys.executable, "-m", "coordinator", "run", "--swarm", str(swarm), "--mission",
             str(mission), "--zenoh", str(zenoh), "--time-base", "vehicle",
             "--connect-timeout", "60", "--record", str(tmp_path / "record")],
            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        reader = threading.Thread(target=_read_lines, args=(co, lines), daemon=True)
        reader.start()
        t_end = time.monotonic() + 60.0
        while not all(udp_bound(UDP_BASE + k) for k in range(3)):  # formup listens
            assert co.poll() is None and time.monotonic() < t_end, lines
            time.sleep(0.05)
        subprocess.run([str(sitl / "start.sh"), "3", str(run_dir)], env=env, check=True,
                       capture_output=True, timeout=60)  # fmt: skip
        t_boot = time.monotonic()
        rc = co.wait(360)
        reader.join(10)
        out = "\n".join(ln for _, ln in lines)
    finally:
        if co is not None and co.poll() is None:
            co.kill()
            co.wait(10)
        with contextlib.suppress(Exception):
            subprocess.run([str(sitl / "stop.sh"), str(run_dir)], timeout=30)
    print(out[-6000:])
    print(f"flight took {time.monotonic() - t_boot:.0f} s from boot")
    assert rc == 0, out[-4000:]
    assert "Traceback" not in out and "ExceptionGroup" not in out
    ready = [int(s) for s in re.findall(r"vehicle \d: ready after (\d+) s", out)]
    print(f"ready after {ready} s")
    assert len(ready) == 3 and all(10 <= r * SPEEDUP <= 85 for r in ready), out[:3000]
    model = ARDUPILOT_SITL_START_UP
    # formup listened before the boot (the EKF origin comes 17-19 s of SITL time after it, 6 s
    # of wall time at 3x): it waited, and saw every vehicle without its origin
    no_origin = [
        k
        for k in (1, 2, 3)
        if re.search(rf"vehicle {k}: waiting for EKF origin \(no LOCAL_POSITION_NED", out)
    ]
    assert no_origin == [1, 2, 3], out[:3000]
    for k in (1, 2, 3):
        assert re.search(rf"vehicle {k}: waiting for ", out), out[:3000]
        assert f"vehicle {k}: landed" in out, out[-3000:]
        prearm_s, ready_s = (SPEEDUP * t for t in _start_up_s(lines, t_boot, k))
        print(f"vehicle {k}: pre-arm bit after {prearm_s:.0f} s, LOCAL_POSITION_NED (ready) "
              f"after {ready_s:.0f} s (SITL time); vehiclesim's model {model}")  # fmt: skip
        assert abs(prearm_s - model["SIM_PREARM_DELAY"]) < START_UP_TOLERANCE_S
        assert abs(ready_s - model["SIM_ORIGIN_DELAY"]) < START_UP_TOLERANCE_S
    rows = {r.label: r for r in parse_phase_table(out)}
    print(json.dumps({k: [round(r.rms_formation_m, 3), round(r.rms_centroid_m, 3),
                          round(r.min_distance_m, 3)] for k, r in rows.items()}))  # fmt: skip
    assert list(rows) == list(BOUNDS), out[-3000:]
    for label, (form_max, cm_max) in BOUNDS.items():
        r = rows[label]
        assert r.rms_formation_m < form_max and r.rms_centroid_m < cm_max, (label, r)
        if label != "1 form":
            assert r.min_distance_m > MIN_PAIR_M, (label, r)
    assert "mission done" in out
