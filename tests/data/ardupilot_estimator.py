"""ArduCopter SITL's estimate against its simulator's truth, each vehicle holding by itself.

    python tests/data/ardupilot_estimator.py N [--hold 90] [--out ardupilot_sitl_estimator.npz]

Instances 0..N-1 (``UDP_BASE=14540 ../shared/ardupilot-sitl/start.sh N``: links 14540+i). Each
waits for its pre-arm checks in GUIDED, arms, takes off to 2 m (MAV_CMD_NAV_TAKEOFF) and holds
there by itself (GUIDED's own position hold) ``--hold`` seconds after a 10 s settling time, then
lands. It streams LOCAL_POSITION_NED (the EKF's estimate) and SIM_STATE (the SITL physics' truth:
lat_int/lon_int degE7, alt m, vn/ve/vd m/s) at 50 Hz. ``--out`` saves the trace as
``px4_floor.py --out`` does (int16 mm and mm/s, 50 Hz of the autopilot's time_boot_ms; the truth
put on that clock by receive time), for ``fit_estimator.py``; prints the error per axis.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from pymavlink import mavutil

from tests.data.px4_floor import command_long, pump_for, save_estimator_trace

GUIDED = 4


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("n", type=int)
    ap.add_argument("--hold", type=float, default=90.0)
    ap.add_argument("--out", default="")
    args = ap.parse_args()
    n = args.n
    links = [
        mavutil.mavlink_connection(f"udpin:127.0.0.1:{14540 + i}", source_system=255)
        for i in range(n)
    ]
    for m in links:
        m.wait_heartbeat(timeout=30)
    rec: list[list] = [[] for _ in range(n)]
    truth: list[list] = [[] for _ in range(n)]
    armed = [False] * n
    t0 = time.monotonic()

    def drain() -> None:
        for i, m in enumerate(links):
            while True:
                msg = m.recv_match(blocking=False)
                if msg is None:
                    break
                typ = msg.get_type()
                tw = time.monotonic() - t0
                if typ == "LOCAL_POSITION_NED":
                    rec[i].append(
                        (tw, msg.time_boot_ms / 1e3, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
                    )
                elif typ == "SIM_STATE":
                    lat = msg.lat_int * 1e-7 if getattr(msg, "lat_int", 0) else msg.lat
                    lon = msg.lon_int * 1e-7 if getattr(msg, "lon_int", 0) else msg.lon
                    truth[i].append((tw, lat, lon, 0.0, msg.alt, msg.vn, msg.ve, msg.vd))
                elif typ == "HEARTBEAT" and msg.get_srcComponent() == 1:
                    armed[i] = bool(msg.base_mode & 0x80)

    def pump(d: float) -> None:
        pump_for(drain, d)

    def cmd(i: int, c: int, *p: float) -> None:
        command_long(links[i], i + 1, c, *p)

    for i in range(n):
        for msgid in (32, 108):
            cmd(i, 511, msgid, 2e4)
    t_end = time.monotonic() + 150
    while not all(armed) and time.monotonic() < t_end:
        for i in range(n):
            if not armed[i]:
                cmd(i, 511, 32, 2e4)
                cmd(i, 511, 108, 2e4)
                cmd(i, 176, 1, GUIDED)
        pump(0.3)
        for i in range(n):
            if not armed[i]:
                cmd(i, 400, 1)
        pump(2.0)
    if not all(armed):
        raise SystemExit(f"ardupilot: armed {armed} after 150 s")
    for i in range(n):
        cmd(i, 22, 0, 0, 0, 0, 0, 0, 2.0)
    pump(15.0)
    t_from = time.monotonic() - t0
    pump(args.hold)
    for i in range(n):
        cmd(i, 176, 1, 9)  # LAND
    pump(1.0)
    print("samples", [len(r) for r in rec], [len(t) for t in truth])
    if args.out:
        save_estimator_trace(args.out, rec, truth, t_from, args.hold)
        d = np.load(args.out)
        e = (d["est"].astype(float) - d["truth"]) / 1000.0
        for i in range(n):
            print(
                f"vehicle {i + 1}: error mean "
                + " ".join(f"{x * 100:.1f}" for x in e[:, i].mean(axis=0))
                + " cm, cm/s; rms about the mean "
                + " ".join(f"{x * 100:.1f}" for x in e[:, i].std(axis=0))
                + f" (x y z vx vy vz); rtf {math.nan}"
            )


if __name__ == "__main__":
    main()
