"""formup against 3 real PX4 SITL instances (PX4's flight stack with its SIH quadrotor physics).

The SITL is found through ``FORMUP_PX4_SITL`` (a directory holding ``start.sh``) or
``../shared/px4-sitl`` next to the repository; without either the test is skipped in one line. It
runs on the default ports (API links 14540-14542), one flight at a time (``xdist_group("sitl")``),
and always stops the SITL.

One flight: ``formup run`` with configs/swarms/paper-triangle-px4.toml (the paper's triangle, the
px4 profile's gains) and a shortened paper mission flown with law A (form 15 s, hold 10 s, one 15 s
period of the sinusoid), then, after a ``law`` step, with law B (hold 10 s, the sinusoid again):
about 95 s with takeoff and landing, where one flight per law took 2 x 75 s. A listener on PX4's
GCS link (UDP 14550) measures the SITL's real-time factor (time_boot_ms against the wall clock),
printed with the per-phase table.

What is asserted is what the SITL gives today, not issue 13's targets (hold RMS < 10 cm, formed
< 5 cm): PX4 holding the same triangle by itself with position setpoints measures a formation RMS of
about 24 cm in its own estimates (tests/data/px4_floor.py). PX4's EKF horizontal velocity wanders
0.1-0.5 m/s against its own position; the px4 profile's vehicles therefore damp on the derivative
of their position (``velocity_source = "position"``, coordinator/link/posvel.py), which brought the
hold from 64-119 cm to 18-31 cm. The bounds below are regression guards around the measured figures
(about 2x, for run-to-run variation): the mission flies every step, lands, exits 0, the hold keeps
the formation and the centroid within the stated bounds and no pair comes closer than the bound
after the form phase.

PX4 SIH's own sensors sometimes stall just after arming (its compass, barometer, GPS and battery
stop; PX4 stays in OFFBOARD and dead-reckons away: 4 of 833 recorded vehicle flights, one of them
in CI). formup's sensor watch must then land that vehicle and fail the mission (exit 4, one line
naming it); the test asserts that and flies once more on fresh instances, whose flight is judged.

PX4 runs ``SPEED`` times faster than real time (``PX4_SIM_SPEED_FACTOR``, lockstep) and formup flies
it on the vehicles' own clock (``--time-base vehicle``). ``SPEED`` stays 1: PX4 does not wait for
its ground station, so at 3x formup's own latency counts three times in PX4's time; on the busy
machine law B at 3x diverged in the sinusoid (283 cm centroid RMS) and law A's hold went from 9 to
29 cm; at 2x law B held 17 / 16 cm (8.5 / 9.2 at 1x) for a saving of only 20 s of 75.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from coordinator import errors
from tests.integration.e2e_helpers import parse_phase_table

ROOT = Path(__file__).resolve().parents[2]


def sitl_dir() -> Path | None:
    env = os.environ.get("FORMUP_PX4_SITL")
    for d in ([Path(env)] if env else []) + [ROOT.parent / "shared" / "px4-sitl"]:
        if (d / "start.sh").is_file():
            return d
    return None


SITL = sitl_dir()
pytestmark = [
    pytest.mark.sitl,
    pytest.mark.xdist_group("sitl"),
    pytest.mark.skipif(
        SITL is None, reason="no PX4 SITL (set FORMUP_PX4_SITL or ../shared/px4-sitl)"
    ),
    pytest.mark.timeout(420),
]

#: one period of the paper's sinusoid (paper axes, m)
SINUSOID = """
[[step]]
kind = "track"
duration_s = 15.0
[step.reference]
kind = "sinusoid"
centre_m = [0.0, 0.3]
amplitude_m = [0.0, 0.3]
period_s = 15.0
phase_rad = [0.0, -1.5707963267948966]
"""
MISSION = (
    """
name = "paper-short-a-then-b"
swarm = "{swarm}"

[[step]]
kind = "form"
duration_s = 15.0
centroid_m = [0.0, 0.0]

[[step]]
kind = "hold"
duration_s = 10.0
"""
    + SINUSOID
    + """
[[step]]
kind = "law"
law = "B"

[[step]]
kind = "hold"
duration_s = 10.0
"""
    + SINUSOID
)

# per law: (hold form rms, hold centroid rms, sinusoid centroid rms) bounds in cm, min pair (m)
# after the form phase. Law A's px4 gains are now k_pos 10, k_vel 16, k_cm 1 (docs/sitl-figures.md:
# on this short mission hold 9.7-12.9 cm, pairs >= 0.41 m, against 16.6-23.4 cm and 0.10-0.30 m with
# the former k_pos 6, k_vel 13, k_cm 2). With the former gains, velocity_source = "position" (the
# px4 default), one law per flight of this short mission: law A hold 9.3 / 7.5 cm, sinusoid centroid
# 14.0 cm, pairs >= 0.76 m; law B hold 8.5 / 9.2 cm, sinusoid 6.9 cm, pairs >= 0.79 m; the full
# paper mission, law A hold 30.5 / 13.8 cm, sinusoid 28.7 cm, pairs >= 0.30 m; law B hold 17.8 /
# 15.6 cm, sinusoid 20.4 cm, pairs >= 0.77 m. The bounds are about 2x the worse of the two. (With
# the autopilot's velocity, before: law A hold 66-119 cm, pairs down to 0.02 m; law B hold 21-64 cm,
# sinusoid 44-71 cm.) Law A's closest pair varies most with the machine's load: 0.76 m idle,
# 0.11-0.47 m with load averages of 8-13 (sinusoid formation RMS 36-67 cm); its bound only catches a
# collision course. Law B's px4 gains are now kappa = gamma = k_cm = 1.75 (docs/sitl-figures.md:
# the trim offset g theta / (kappa mu) 9.1 -> 5.6 cm per degree); on this mission (2026-12-17, one
# flight) its hold, right after law A's sinusoid, 11.8 / 10.6 cm, sinusoid centroid 6.2 cm, pairs
# >= 0.78 m; on the full paper mission (4 flights, homes 0 m and 5 m) hold 5.5-7.9 cm, hold centroid
# 4.3-9.4 cm, sinusoid centroid 5.3-13.5 cm, pairs >= 0.72 m. Law B now also integrates each
# vehicle's own feedback (px4 profile k_int 0.4, docs/sitl-figures.md "Integral action on PX4
# SITL"; restarted from 0 by the law step): on this mission (2026-12-17, branch px4i, one flight)
# its hold 12.7 / 11.5 cm (the transient of law A's sinusoid, 26 cm centroid RMS, decaying through
# the 10 s hold), sinusoid centroid 4.8 cm (6.2 / 8.2 before), pairs >= 0.76 m; the full paper
# mission hold 3.9 cm, sinusoid centroid 4.2-5.9 cm, pairs >= 0.89 m. Law B's bounds: at least
# 1.5x the worst of these (hold 20 / 18 cm, sinusoid 12 cm: 2.5x, one flight; pair 0.5 m).
# Law A now cancels each vehicle's unexplained acceleration (px4 profile k_obs 2, m_pos 10, m_vel
# 10.1, m_cm 2; docs/sitl-figures.md "Disturbance observer on PX4 SITL"): on the full paper mission
# hold 5.7-7.0 cm, hold centroid 4.0-5.6 cm, sinusoid centroid 18.5-20.5 cm, pairs >= 0.60 m (5
# flights); law A's bounds: hold 30 / 20 cm and sinusoid 45 cm (short mission: the hold starts
# right after the form step), pair 0.2 m (load lowers it most). With the px4 profile's 30 deg tilt
# limit and law A levels m_pos 16, m_vel 17.4 (docs/sitl-figures.md "Tilt limit on PX4 SITL";
# 2026-12-17, one flight alone in its netns): law A hold 9.1 / 4.5 cm, sinusoid centroid 17.1 cm,
# pairs >= 0.71 m; law B hold 5.1 / 4.2 cm, sinusoid centroid 4.4 cm, pairs >= 0.92 m.
BOUNDS: dict[str, tuple[float, float, float, float | None]] = {
    "A": (30.0, 20.0, 45.0, 0.2),
    "B": (20.0, 18.0, 12.0, 0.5),
}
#: PX4's speed (sim seconds per wall second, lockstep); formup flies on the vehicles' clock
SPEED = 1.0

#: per law: its (hold, sinusoid) phase labels in the table
PHASES = {"A": ("2 hold", "3 track sinusoid"), "B": ("5 hold", "6 track sinusoid")}


class RealTimeFactor(threading.Thread):
    """time_boot_ms of every HEARTBEAT-era message on PX4's GCS link (UDP 14550) vs wall time."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        from pymavlink.dialects.v20 import common as mavlink

        self.mav = mavlink.MAVLink(None)
        self.mav.robust_parsing = True
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 14550))
        self.sock.settimeout(0.5)
        self.samples: dict[int, list[tuple[float, float]]] = {}
        self.stop = False

    def run(self) -> None:
        while not self.stop:
            try:
                data = self.sock.recv(65536)
            except OSError:
                continue
            now = time.monotonic()
            for m in self.mav.parse_buffer(data) or []:
                if m.get_type() == "ATTITUDE":
                    self.samples.setdefault(m.get_srcSystem(), []).append(
                        (now, m.time_boot_ms / 1e3)
                    )

    def factors(self) -> dict[int, float]:
        import numpy as np

        out = {}
        for sysid, s in self.samples.items():
            a = np.array(s)
            if len(a) > 50 and a[-1, 0] - a[0, 0] > 10:
                out[sysid] = float(np.polyfit(a[:, 0], a[:, 1], 1)[0])
        return out

    def close(self) -> None:
        self.stop = True
        self.join(2)
        self.sock.close()


def write_configs(tmp: Path) -> Path:
    tmp.mkdir(parents=True, exist_ok=True)
    swarm = (ROOT / "configs/swarms/paper-triangle-px4.toml").read_text()
    (tmp / "swarm.toml").write_text(swarm)
    mission = tmp / "mission.toml"
    mission.write_text(MISSION.format(swarm=(tmp / "swarm.toml").as_posix()))
    return mission


#: what PX4 SIH logs when its own simulated sensors stop (the work queue of sensor_mag_sim,
#: sensor_baro_sim, sensor_gps_sim and battery_simulator stalls; 4 of 833 vehicle flights, always
#: SYS_STATUS said so 0.5-3.6 s after arming: tests/data/px4_sih_sensor_fault.npz)
SIH_SENSOR_STALL = ("MAG #0 failed:  TIMEOUT!", "No valid data from Compass 0")


def sih_sensor_stall(run_dir: Path) -> list[int]:
    """The PX4 instances whose log shows SIH's own sensor stall."""
    out = []
    for log in sorted(run_dir.glob("instance_*/out.log")):
        text = log.read_text(errors="replace")
        if any(s in text for s in SIH_SENSOR_STALL):
            out.append(int(log.parent.name.split("_")[1]))
    return out


def fly(tmp: Path) -> subprocess.CompletedProcess[str]:
    """Boot 3 PX4 SITL instances in ``tmp/px4``, fly the mission, stop them."""
    run_dir = tmp / "px4"
    mission = write_configs(tmp)
    try:
        sitl_env = {**os.environ, "PX4_SIM_SPEED_FACTOR": f"{SPEED:g}"}
        subprocess.run([str(SITL / "start.sh"), "3", str(run_dir)], check=True, capture_output=True,
                       env=sitl_env)  # fmt: skip
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        return subprocess.run(
            [sys.executable, "-m", "coordinator", "run", "--mission", str(mission), "--law", "A",
             "--time-base", "vehicle", "--record", str(tmp / "record")],
            cwd=ROOT, env=env, capture_output=True, text=True, timeout=300,
        )  # fmt: skip
    finally:
        subprocess.run([str(SITL / "stop.sh"), str(run_dir)], capture_output=True)


def test_paper_mission_law_a_then_law_b_on_three_px4_sitl(tmp_path):
    """The flight of the module docstring. When PX4 SIH's own sensors stall on an instance (its
    log says so), formup must have caught it (sensor watch: the vehicle landed, the mission
    failed, exit 4, one line naming it); then the flight is flown once more on fresh
    instances, and that one is judged."""
    assert SITL is not None
    rtf = RealTimeFactor()
    rtf.start()
    try:
        proc = fly(tmp_path / "1")
        stalled = sih_sensor_stall(tmp_path / "1" / "px4")
        if stalled:
            print(proc.stdout[-2500:])
            print(f"PX4 SIH's sensors stalled on instance(s) {stalled}: flying again")
            assert proc.returncode == errors.EXIT_MISSION, proc.stdout[-2500:]
            for i in stalled:
                assert f"vehicle {i + 1}: its autopilot reports" in proc.stdout, proc.stdout[-2500:]
            rtf.samples.clear()
            proc = fly(tmp_path / "2")
    finally:
        rtf.close()
    factors = rtf.factors()
    print(proc.stdout[-2500:])
    print(f"SITL real-time factors {factors}")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.count("landed") >= 3
    rows = {r.label: r for r in parse_phase_table(proc.stdout)}
    assert {"1 form", *PHASES["A"], *PHASES["B"]} <= set(rows), rows
    assert factors and all(0.3 * SPEED < f < 1.2 * SPEED for f in factors.values())
    for law, (hold, sinusoid) in PHASES.items():
        hold_form, hold_cm, sin_cm, d_min = BOUNDS[law]
        assert rows[hold].rms_formation_m * 100 < hold_form, (law, rows[hold])
        assert rows[hold].rms_centroid_m * 100 < hold_cm, (law, rows[hold])
        assert rows[sinusoid].rms_centroid_m * 100 < sin_cm, (law, rows[sinusoid])
        if d_min is not None:
            assert min(rows[p].min_distance_m for p in (hold, sinusoid)) > d_min, law
