"""The noise floor: each ArduCopter holds a position by itself (GUIDED position targets).

    python tests/data/ardupilot_floor.py N [--hold 60] [--out floor.npz] [--port 14540]

ArduCopter SITL instances 0..N-1 started with ``UDP_BASE=14540`` (SERIAL1 sends to 127.0.0.1:
14540+i). Each is asked for LOCAL_POSITION_NED at 20 Hz and SIMSTATE (the simulator's ground
truth) at 10 Hz, is put in GUIDED and armed as soon as its pre-arm checks pass (it refuses before:
EKF origin, GPS, ~40 s after boot; the arm is retried every 2 s), takes off (MAV_CMD_NAV_TAKEOFF
to ``--alt``), then gets SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED, type_mask 0x0DF8,
position only) at 20 Hz to its slot of the paper's 1 m triangle (vehicle 1 ahead on +x, 2 and 3
behind at +-y), about the mean of the vehicles' positions after the climb; holds ``--hold``
seconds and lands (LAND mode). The figures are px4_floor.report's, after a 10 s settling time:
each vehicle's position error from its setpoint in its own estimate, the formation error as
formup's table computes it, the pairwise distance range, the estimate against SIMSTATE and the
formation of the truth, and each instance's real-time factor. With homes together
(``SPACING_M=0``) the local frames coincide.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from pymavlink import mavutil

from tests.data.px4_floor import SLOTS, command_long, pump_for, report

GUIDED, LAND = 4, 9


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("n", type=int)
    ap.add_argument("--hold", type=float, default=60.0)
    ap.add_argument("--out", default="")
    ap.add_argument("--alt", type=float, default=2.0)
    ap.add_argument("--port", type=int, default=14540)
    ap.add_argument("--ready-timeout", type=float, default=120.0)
    args = ap.parse_args()
    n = args.n
    links = [
        mavutil.mavlink_connection(f"udpin:127.0.0.1:{args.port + i}", source_system=255)
        for i in range(n)
    ]
    for m in links:
        m.wait_heartbeat(timeout=30)
    last = [None] * n
    armed = [False] * n
    boot = [[] for _ in range(n)]
    rec = [[] for _ in range(n)]
    truth = [[] for _ in range(n)]
    t0 = time.monotonic()

    def drain() -> None:
        for i, m in enumerate(links):
            while True:
                msg = m.recv_match(blocking=False)
                if msg is None:
                    break
                kind = msg.get_type()
                if kind == "LOCAL_POSITION_NED":
                    last[i] = msg
                    tw = time.monotonic() - t0
                    boot[i].append((tw, msg.time_boot_ms / 1e3))
                    rec[i].append((tw, msg.time_boot_ms / 1e3, msg.x, msg.y, msg.z, msg.vx, msg.vy))
                elif kind == "SIMSTATE":  # ArduPilot SITL: the ground truth
                    truth[i].append((time.monotonic() - t0, msg.lat * 1e-7, msg.lng * 1e-7))
                elif kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
                    armed[i] = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                elif kind == "STATUSTEXT" and "PreArm" not in msg.text:
                    print(f"vehicle {i + 1}: {msg.text}")

    def pump(d: float) -> None:
        pump_for(drain, d)

    def cmd(i: int, c: int, *p: float) -> None:
        command_long(links[i], i + 1, c, *p)

    for i in range(n):
        cmd(i, 511, 32, 5e4)  # LOCAL_POSITION_NED 20 Hz
        cmd(i, 511, 164, 1e5)  # SIMSTATE 10 Hz
    pump(1.0)
    t_ready = time.monotonic()
    while not all(armed):
        if time.monotonic() - t_ready > args.ready_timeout:
            raise SystemExit(f"not armed within {args.ready_timeout:.0f} s: {armed}")
        for i in range(n):
            if not armed[i]:
                cmd(i, 511, 32, 5e4)
                cmd(i, 511, 164, 1e5)
                cmd(i, 176, 1, GUIDED)
                cmd(i, 400, 1)
        pump(2.0)
    print(f"armed after {time.monotonic() - t_ready:.0f} s")
    for i in range(n):
        cmd(i, 22, 0, 0, 0, 0, 0, 0, args.alt)
    pump(12.0)
    home = [np.array([last[i].x, last[i].y]) for i in range(n)]
    base = np.mean(home, axis=0)
    targets = [base + SLOTS[i % 3] for i in range(n)]

    def send_targets() -> None:
        for i in range(n):
            x, y = targets[i]
            links[i].mav.set_position_target_local_ned_send(
                0, i + 1, 1, 1, 0x0DF8, x, y, -args.alt, 0, 0, 0, 0, 0, 0, 0, 0
            )

    t_hold = time.monotonic()
    mark = time.monotonic() - t0
    while time.monotonic() - t_hold < args.hold + 10:
        send_targets()
        pump(0.05)
    for i in range(n):
        cmd(i, 176, 1, LAND)
    pump(1.0)
    grid, pos, tg, gt = report(rec, boot, truth, targets, mark + 10.0, args.hold)
    if args.out:
        np.savez_compressed(args.out, grid=grid, pos=pos, targets=tg, truth=gt)


if __name__ == "__main__":
    main()
