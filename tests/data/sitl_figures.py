"""Issue 13's figures from a real flight: formup against 3 SITL instances, judged by the vehicles'
own global fixes.

    python tests/data/sitl_figures.py fly --autopilot px4|ardupilot --law A|B OUT_DIR
        [--spacing 0] [--speedup 1] [--mission configs/missions/paper.toml]
    python tests/data/sitl_figures.py analyse OUT_DIR [OUT_DIR ...]

``fly`` starts 3 instances of ``../shared/px4-sitl`` or ``../shared/ardupilot-sitl`` (homes
``--spacing`` metres apart, east; ``PX4_SIM_SPEED_FACTOR`` / ``SPEEDUP`` = ``--speedup``), a
listener on each autopilot's second link (PX4: its GCS link, UDP 14550 <- 18570+i; ArduPilot:
SERIAL0, TCP 5760+10i), then ``formup run --swarm configs/swarms/paper-triangle-<autopilot>.toml
--mission M --law L --time-base vehicle --record OUT_DIR/run``; it stops the SITL whatever
happens. The listener asks each vehicle for GLOBAL_POSITION_INT at 20 Hz, ATTITUDE at 10 Hz
and its GPS_GLOBAL_ORIGIN (HOME_POSITION as a fallback), and stores every fix with its wall time
of arrival (``time.time()``, the clock of the recording's MCAP log times) in ``fixes.npz``;
formup's output goes to ``formup.out`` (its exit status in ``rc``). Run it in a network
namespace of its own: the ports are the SITLs' fixed ones.

``analyse`` reads the recording (bus.mcap: the mission's phases, its reference and its slots, in
mission time = arrival time - the "mission clock started" event's arrival) and the fixes. Each fix
(lat, lon, relative altitude) becomes a point of the swarm frame: north/east of vehicle 1's EKF
origin (coordinator.law.geodesy's tangent plane) plus vehicle 1's ``initial_pos_ned_m`` (formup's
rule: vehicle 1's origin sits there), up = relative altitude. They are resampled at 20 Hz and go
through formup's own per-phase figures (coordinator.offline.metrics.phase_metrics): per phase the
formation RMS (max over vehicles, RMS over time), formed time (< 5 cm), centroid RMS against the
recorded reference, and the closest pair; the formation error over the form phase's last 2 s
(RMS of the max over vehicles: where the form phase ends), the closest pair after the form phase
(mission steps, landing excluded), the hold's mean triangle sides and its last 5 s' formation
RMS. Also the SITL's real-time factor (d time_boot_ms / d wall over the mission, per vehicle).
Prints one JSON line and the fixes' table per run, then one markdown row per run.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

ROOT = Path(__file__).resolve().parents[2]
SHARED = ROOT.parent / "shared"
if not SHARED.is_dir():
    SHARED = Path("/work/shared")
N = 3
GPI, ATT, ORIGIN, HOME = 33, 30, 49, 242


class Listener(threading.Thread):
    """Every GLOBAL_POSITION_INT, ATTITUDE time stamp and origin of N vehicles on a second link."""

    def __init__(self, autopilot: str) -> None:
        super().__init__(daemon=True)
        self.autopilot = autopilot
        self.mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=190)
        self.mav.robust_parsing = True
        self.parsers = [mavlink.MAVLink(None) for _ in range(N)]
        for p in self.parsers:
            p.robust_parsing = True
        self.fixes: list[tuple[float, int, float, int, int, int, int]] = []
        self.att: list[tuple[float, int, float]] = []
        self.origin: dict[int, tuple[int, int, int]] = {}
        self.home: dict[int, tuple[int, int, int]] = {}
        self.stop = False
        self.tcp: list[socket.socket | None] = [None] * N
        if autopilot == "px4":
            self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.udp.bind(("127.0.0.1", 14550))
            self.udp.settimeout(0.05)

    def send(self, i: int, msg: mavlink.MAVLink_message) -> None:
        data = msg.pack(self.mav)
        try:
            if self.autopilot == "px4":
                self.udp.sendto(data, ("127.0.0.1", 18570 + i))
            elif self.tcp[i] is not None:
                self.tcp[i].sendall(data)
        except OSError:
            self.tcp[i] = None

    def ask(self, i: int) -> None:
        s = i + 1
        self.send(i, mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
        for mid, us in ((GPI, 50_000), (ATT, 100_000)):
            self.send(i, mavlink.MAVLink_command_long_message(s, 1, 511, 0, mid, us, 0, 0, 0, 0, 0))
        if s not in self.origin:
            self.send(
                i, mavlink.MAVLink_command_long_message(s, 1, 512, 0, ORIGIN, 0, 0, 0, 0, 0, 0)
            )
        if s not in self.home:
            self.send(i, mavlink.MAVLink_command_long_message(s, 1, 512, 0, HOME, 0, 0, 0, 0, 0, 0))

    def handle(self, parser: mavlink.MAVLink, data: bytes) -> None:
        now = time.time()
        for m in parser.parse_buffer(data) or []:
            t, s = m.get_msgId(), m.get_srcSystem()
            if t == GPI:
                self.fixes.append((now, s, m.time_boot_ms / 1e3, m.lat, m.lon, m.relative_alt,
                                   m.alt))  # fmt: skip
            elif t == ATT:
                self.att.append((now, s, m.time_boot_ms / 1e3))
            elif t == ORIGIN:
                self.origin[s] = (m.latitude, m.longitude, m.altitude)
            elif t == HOME:
                self.home[s] = (m.latitude, m.longitude, m.altitude)

    def run(self) -> None:
        next_ask = 0.0
        while not self.stop:
            if time.monotonic() > next_ask:
                next_ask = time.monotonic() + 2.0
                for i in range(N):
                    if self.autopilot == "ardupilot" and self.tcp[i] is None:
                        try:
                            c = socket.create_connection(("127.0.0.1", 5760 + 10 * i), timeout=0.5)
                            c.setblocking(False)
                            self.tcp[i] = c
                        except OSError:
                            continue
                    self.ask(i)
            if self.autopilot == "px4":
                with contextlib.suppress(OSError):
                    self.handle(self.parsers[0], self.udp.recv(65536))
                continue
            got = False
            for i, c in enumerate(self.tcp):
                if c is None:
                    continue
                try:
                    data = c.recv(65536)
                except BlockingIOError:
                    continue
                except OSError:
                    self.tcp[i] = None
                    continue
                if not data:
                    self.tcp[i] = None
                    continue
                got = True
                self.handle(self.parsers[i], data)
            if not got:
                time.sleep(0.005)

    def save(self, path: Path) -> None:
        np.savez_compressed(
            path,
            fixes=np.array(self.fixes, dtype=float).reshape(-1, 7),
            att=np.array(self.att, dtype=float).reshape(-1, 3),
            origin=np.array([[s, *o] for s, o in sorted(self.origin.items())]).reshape(-1, 4),
            home=np.array([[s, *h] for s, h in sorted(self.home.items())]).reshape(-1, 4),
        )  # fmt: skip

    def close(self) -> None:
        self.stop = True
        self.join(2)
        for c in self.tcp:
            if c is not None:
                c.close()
        if self.autopilot == "px4":
            self.udp.close()


def fly(args: argparse.Namespace) -> None:
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    ap = args.autopilot
    sitl = SHARED / ("px4-sitl" if ap == "px4" else "ardupilot-sitl")
    run_dir = out / "sitl"
    env = dict(os.environ, SPACING_M=f"{args.spacing:g}", PYTHONUNBUFFERED="1")
    if ap == "px4":
        env["PX4_SIM_SPEED_FACTOR"] = f"{args.speedup:g}"
    else:
        env.update(UDP_BASE="14540", SPEEDUP=f"{args.speedup:g}")
    default = ROOT / "configs" / "swarms" / f"paper-triangle-{ap}.toml"
    swarm = Path(args.swarm).resolve() if args.swarm else default
    cmd = [sys.executable, "-m", "coordinator", "run", "--swarm", str(swarm), "--mission",
           str(Path(args.mission).resolve()), "--law", args.law, "--time-base", "vehicle",
           "--record", str(out / "run")]  # fmt: skip
    (out / "cmd").write_text(
        f"SPACING_M={args.spacing:g} speedup={args.speedup:g} {sitl}/start.sh 3\n" + " ".join(cmd)
    )
    lis = Listener(ap)
    lis.start()
    t0 = time.time()
    rc = -1
    try:
        subprocess.run([str(sitl / "start.sh"), "3", str(run_dir)], env=env, check=True,
                       capture_output=True, timeout=60)  # fmt: skip
        with open(out / "formup.out", "w") as f:
            p = subprocess.run(cmd, cwd=ROOT, env=dict(env, PYTHONPATH=str(ROOT)), stdout=f,
                               stderr=subprocess.STDOUT, timeout=args.timeout)  # fmt: skip
            rc = p.returncode
    finally:
        subprocess.run([str(sitl / "stop.sh"), str(run_dir)], capture_output=True, timeout=30)
        lis.close()
        lis.save(out / "fixes.npz")
        (out / "rc").write_text(f"{rc}\n")
    print(f"{out.name}: rc {rc}, {time.time() - t0:.0f} s wall, {len(lis.fixes)} fixes")


def swarm_points(fixes: np.ndarray, origin1: tuple[float, float, float], init1_ne: np.ndarray
                 ) -> np.ndarray:  # fmt: skip
    """(lat e7, lon e7, relative alt mm) rows -> swarm frame (north, east, up) in metres."""
    from coordinator.law.geodesy import Geodetic, geodetic_to_ned

    o = Geodetic(*origin1)
    ned = geodetic_to_ned(fixes[:, 0] * 1e-7, fixes[:, 1] * 1e-7, np.full(len(fixes), o.alt_m), o)
    return np.column_stack([ned[:, 0] + init1_ne[0], ned[:, 1] + init1_ne[1], fixes[:, 2] * 1e-3])


def analyse_one(d: Path) -> dict:
    from coordinator.law.metrics import formation_errors
    from coordinator.offline.metrics import format_table, phase_metrics
    from coordinator.record.rundata import load_run
    from coordinator.swarmfile import load_swarm
    from tests.integration.e2e_helpers import parse_phase_table

    res: dict = {"run": d.name, "rc": int((d / "rc").read_text())}
    text = (d / "formup.out").read_text()
    res["table"] = {r.label: [round(r.rms_formation_m * 100, 1),
                              None if r.formed_s != r.formed_s else r.formed_s,
                              round(r.rms_centroid_m * 100, 1), round(r.min_distance_m, 3)]
                    for r in parse_phase_table(text)}  # fmt: skip
    z = np.load(d / "fixes.npz")
    fx, att = z["fixes"], z["att"]
    mcap = next((d / "run").rglob("bus.mcap"), None)
    if mcap is None or not len(fx):
        res["error"] = "no recording" if mcap is None else "no fixes"
        return res
    run = load_run(mcap)
    phases = run.phases()
    swarm = load_swarm(ROOT / "configs" / "swarms" / f"paper-triangle-{d.name.split('-')[0]}.toml")
    v1 = swarm.vehicles[0]
    org = {int(r[0]): tuple(r[1:]) for r in z["origin"]} or {
        int(r[0]): tuple(r[1:]) for r in z["home"]
    }
    res["origin_source"] = "GPS_GLOBAL_ORIGIN" if len(z["origin"]) else "HOME_POSITION"
    o1 = org[1]
    origin1 = (o1[0] * 1e-7, o1[1] * 1e-7, o1[2] * 1e-3)
    t0 = run.t0_ns / 1e9
    tm0, tm1 = phases[0][1], phases[-1][2]
    grid = np.arange(tm0, tm1, 0.05)
    pos = np.empty((len(grid), N, 3))
    rtf = {}
    for i in range(N):
        sel = fx[:, 1] == i + 1
        f = fx[sel]
        p = swarm_points(f[:, [3, 4, 5]], origin1, np.asarray(v1.initial_pos_ned_m[:2]))
        tf = f[:, 0] - t0
        for k in range(3):
            pos[:, i, k] = np.interp(grid, tf, p[:, k])
        a = att[att[:, 1] == i + 1]
        w = (a[:, 0] - t0 > tm0) & (a[:, 0] - t0 < tm1)
        if w.sum() > 20:
            rtf[i + 1] = round(float(np.polyfit(a[w, 0] - a[w, 0][0], a[w, 2], 1)[0]), 3)
        gap = np.max(np.diff(tf[(tf > tm0) & (tf < tm1)]), initial=0.0)
        res.setdefault("max_fix_gap_s", {})[i + 1] = round(float(gap), 3)
    res["rtf"] = rtf
    mt = run.metrics_t_s
    ok = np.all(np.isfinite(run.reference_m), axis=1)
    ref = np.column_stack([np.interp(grid, mt[ok], run.reference_m[ok, k]) for k in range(2)])
    slots = swarm.build_formation().slots_m
    w = np.full(N, 1.0 / N)
    pm = phase_metrics(grid, pos, ref, slots, w, phases)
    res["fixes"] = {m.label: [round(m.rms_formation_m * 100, 1),
                              None if not np.isfinite(m.time_to_formation_s)
                              else round(m.time_to_formation_s, 2),
                              round(m.rms_centroid_m * 100, 1), round(m.min_distance_m, 3)]
                    for m in pm}  # fmt: skip
    k_form = next(k for k, p in enumerate(phases) if p[0].endswith(" form"))
    f1 = phases[k_form][2]
    last2 = (grid >= f1 - 2.0) & (grid < f1)
    ferr = formation_errors(pos[last2], slots, w).max(axis=1)
    res["form_end_2s_rms_cm"] = round(float(np.sqrt(np.mean(ferr**2))) * 100, 1)
    after = {p[0] for p in phases[k_form + 1 :]} - {"land"}
    flown = [m for m in pm if m.label in after]
    res["min_pair_after_form_m"] = round(min(m.min_distance_m for m in flown), 3)
    side = [
        np.linalg.norm(pos[:, i, :2] - pos[:, j, :2], axis=1) for i, j in ((0, 1), (0, 2), (1, 2))
    ]
    hold = next(((a, b) for lab, a, b in phases if "hold" in lab), None)
    if hold:
        s = (grid >= hold[0]) & (grid < hold[1])
        res["hold_sides_mean_m"] = [round(float(x[s].mean()), 3) for x in side]
        late = (grid >= hold[1] - 5.0) & (grid < hold[1])
        ferr = formation_errors(pos[late], slots, w).max(axis=1)
        res["hold_last5s_rms_cm"] = round(float(np.sqrt(np.mean(ferr**2))) * 100, 1)
    (d / "fixes_table.txt").write_text(format_table(pm) + "\n")
    res["fixes_table"] = format_table(pm)
    return res


def markdown_row(r: dict) -> str:
    """One row of docs/sitl-figures.md: formup's table, then the fixes' figures (cm, m)."""

    def get(src: str, key: str, col: int) -> str:
        row = next((v for k, v in r.get(src, {}).items() if k[:1].isdigit() and key in k), None)
        return "-" if row is None or row[col] is None else f"{row[col]:g}"

    table = " / ".join(get("table", k, 0) for k in ("form", "ramp", "hold", "sinusoid", "const"))
    formed = get("table", "form", 1)
    later = [v[3] for k, v in r.get("table", {}).items() if k[:1].isdigit() and k[2:] != "form"]
    dmin = min(later, default=None)
    rtf = sorted(r.get("rtf", {}).values())
    return (
        f"| {r['run']} | {r['rc']} | {table} | {formed if formed != '-' else 'never'} "
        f"| {get('table', 'form', 3)} / {dmin if dmin is not None else '-'} "
        f"| {r.get('form_end_2s_rms_cm', '-')} | {get('fixes', 'hold', 0)} "
        f"| {r.get('min_pair_after_form_m', '-')} | {get('fixes', 'sinusoid', 2)} "
        f"| {get('fixes', 'hold', 2)} | {rtf[0] if rtf else '-'}-{rtf[-1] if rtf else '-'} |"
    )


def analyse(args: argparse.Namespace) -> None:
    rows = []
    for d in args.dirs:
        r = analyse_one(Path(d))
        table = r.pop("fixes_table", "")
        print(json.dumps(r))
        print(table)
        rows.append(markdown_row(r))
    print("\n".join(rows))


def main() -> None:
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("fly")
    f.add_argument("out")
    f.add_argument("--autopilot", choices=("px4", "ardupilot"), required=True)
    f.add_argument("--law", choices=("A", "B"), required=True)
    f.add_argument("--spacing", type=float, default=0.0)
    f.add_argument("--speedup", type=float, default=1.0)
    f.add_argument("--mission", default=str(ROOT / "configs" / "missions" / "paper.toml"))
    f.add_argument("--timeout", type=float, default=600.0)
    f.add_argument(
        "--swarm",
        help="a swarm file with the paper triangle's vehicles (default: "
        "configs/swarms/paper-triangle-<autopilot>.toml)",
    )
    a = sub.add_parser("analyse")
    a.add_argument("dirs", nargs="+")
    args = ap.parse_args()
    fly(args) if args.cmd == "fly" else analyse(args)


if __name__ == "__main__":
    main()
