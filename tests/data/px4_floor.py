"""The noise floor: each PX4 holds a position by itself (OFFBOARD position setpoints).

    python tests/data/px4_floor.py N [--hold 60] [--out floor.npz]

Instances 0..N-1 (API links 14540+i). Each arms, takes off (MIS_TAKEOFF_ALT), then flies OFFBOARD
SET_POSITION_TARGET_LOCAL_NED (type_mask 0x0DF8, position only) at 20 Hz to its slot of the paper's
1 m triangle (vehicle 1 ahead on +x, 2 and 3 behind at +-y; 2 m up), holds ``--hold`` seconds and
lands. Prints, after a 10 s settling time, each vehicle's position error from its setpoint (RMS and
max, horizontal), the formation error as formup's table computes it (slot deviation about the
centroid: RMS over time of the max over vehicles, and of each), the centroid's error from the
setpoints' centroid and the pairwise distance range, from LOCAL_POSITION_NED; and each instance's
real-time factor.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from pymavlink import mavutil

SLOTS = np.array(
    [[2 / 3 * math.sqrt(3) / 2, 0.0], [-math.sqrt(3) / 6, 0.5], [-math.sqrt(3) / 6, -0.5]]
)


def pump_for(drain: Callable[[], None], duration_s: float) -> None:
    """Call ``drain`` (read every link's pending messages) every 5 ms for ``duration_s``."""
    end = time.monotonic() + duration_s
    while time.monotonic() < end:
        drain()
        time.sleep(0.005)


def command_long(link: Any, sysid: int, command: int, *params: float) -> None:
    """COMMAND_LONG ``command`` to ``sysid``'s autopilot (component 1), unset params 0."""
    p = list(params) + [0.0] * (7 - len(params))
    link.mav.command_long_send(sysid, 1, command, 0, *p)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("n", type=int)
    ap.add_argument("--hold", type=float, default=60.0)
    ap.add_argument("--out", default="")
    ap.add_argument("--alt", type=float, default=2.0)
    args = ap.parse_args()
    n = args.n
    links = [
        mavutil.mavlink_connection(f"udpin:127.0.0.1:{14540 + i}", source_system=255)
        for i in range(n)
    ]
    for m in links:
        m.wait_heartbeat(timeout=20)
    last = [None] * n
    boot = [[] for _ in range(n)]
    rec = [[] for _ in range(n)]
    truth = [[] for _ in range(n)]
    att = [[] for _ in range(n)]
    t0 = time.monotonic()

    def drain() -> None:
        for i, m in enumerate(links):
            while True:
                msg = m.recv_match(blocking=False)
                if msg is None:
                    break
                if msg.get_type() == "LOCAL_POSITION_NED":
                    last[i] = msg
                    tw = time.monotonic() - t0
                    boot[i].append((tw, msg.time_boot_ms / 1e3))
                    rec[i].append(
                        (tw, msg.time_boot_ms / 1e3, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
                    )
                elif msg.get_type() == "ATTITUDE":  # the estimate's attitude
                    att[i].append(
                        (
                            time.monotonic() - t0,
                            msg.time_boot_ms / 1e3,
                            msg.roll,
                            msg.pitch,
                            msg.yaw,
                        )
                    )
                elif msg.get_type() == "HIL_STATE_QUATERNION":  # PX4 SIH: the ground truth
                    truth[i].append(
                        (
                            time.monotonic() - t0, msg.lat * 1e-7, msg.lon * 1e-7,
                            msg.time_usec * 1e-6, msg.alt * 1e-3,
                            msg.vx * 1e-2, msg.vy * 1e-2, msg.vz * 1e-2,
                            *msg.attitude_quaternion,
                        )
                    )  # fmt: skip

    def pump(d: float) -> None:
        pump_for(drain, d)

    def cmd(i: int, c: int, *p: float) -> None:
        command_long(links[i], i + 1, c, *p)

    pump(2.0)
    for i in range(n):
        cmd(i, 511, 32, 2e4)
        cmd(i, 511, 115, 2e4)
        cmd(i, 511, 30, 2e4)
        cmd(i, 400, 1)
    pump(1.0)
    nan = float("nan")
    for i in range(n):
        cmd(i, 22, 0, 0, 0, nan, nan, nan, nan)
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

    for _ in range(20):
        send_targets()
        pump(0.05)
    for i in range(n):
        cmd(i, 176, 1, 6)
    t_hold = time.monotonic()
    mark = len(rec[0]), time.monotonic() - t0
    while time.monotonic() - t_hold < args.hold + 10:
        send_targets()
        pump(0.05)
    for i in range(n):
        cmd(i, 21, 0, 0, 0, nan, nan, nan, nan)
    pump(1.0)
    # analysis after 10 s settling
    report(rec, boot, truth, targets, mark[1] + 10.0, args.hold)
    if args.out:  # the estimator's error at full rate (fit_estimator.py)
        save_estimator_trace(args.out, rec, truth, mark[1] + 10.0, args.hold, att)


def report(
    rec: list[list[tuple[float, ...]]],
    boot: list[list[tuple[float, float]]],
    truth: list[list[tuple[float, float, float]]],
    targets: list[np.ndarray],
    t_a: float,
    hold_s: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Print the floor's figures over ``hold_s`` from ``t_a`` (wall s since the start).

    ``rec[i]``: (wall s, boot s, x, y, ...) of vehicle i's LOCAL_POSITION_NED; ``boot[i]``: (wall
    s, boot s); ``truth[i]``: (wall s, lat deg, lon deg) of the simulator's ground truth (may be
    empty); ``targets``: each vehicle's setpoint (north, east). Returns (grid, pos, targets,
    truth positions), the truth as north/east metres of vehicle 1's first truth sample (zeros
    when there is none).
    """
    n = len(rec)
    grid = np.arange(t_a, t_a + hold_s, 0.05)
    pos = np.empty((len(grid), n, 2))
    for i in range(n):
        r = np.array(rec[i])
        for k in range(2):
            pos[:, i, k] = np.interp(grid, r[:, 0], r[:, 2 + k])
    tg = np.array(targets)
    err = np.linalg.norm(pos - tg, axis=2)
    print("vehicle  pos err rms cm  max cm   rtf")
    for i in range(n):
        b = np.array(boot[i])
        sel = b[:, 0] > t_a
        rtf = np.polyfit(b[sel, 0], b[sel, 1], 1)[0]
        print(
            f"{i + 1:7d}  {np.sqrt(np.mean(err[:, i] ** 2)) * 100:13.1f}  "
            f"{err[:, i].max() * 100:6.1f}  {rtf:.3f}"
        )
    cm = pos.mean(axis=1, keepdims=True)
    slots = tg - tg.mean(axis=0)
    ferr = np.linalg.norm(pos - cm - slots, axis=2)
    fmax = ferr.max(axis=1)
    print(
        "formation error (formup's: max over vehicles) rms "
        f"{np.sqrt(np.mean(fmax**2)) * 100:.1f} cm, "
        f"max {fmax.max() * 100:.1f} cm; per vehicle rms "
        + " ".join(f"{np.sqrt(np.mean(ferr[:, i] ** 2)) * 100:.1f}" for i in range(n))
    )
    cerr = np.linalg.norm(cm[:, 0] - tg.mean(axis=0), axis=1)
    print(
        f"centroid error rms {np.sqrt(np.mean(cerr**2)) * 100:.1f} cm, max {cerr.max() * 100:.1f}"
    )
    for i in range(n):
        for j in range(i + 1, n):
            d = np.linalg.norm(pos[:, i] - pos[:, j], axis=1)
            print(
                f"pair {i + 1}-{j + 1}: {d.min():.3f} .. {d.max():.3f} m "
                f"(set {np.linalg.norm(tg[i] - tg[j]):.3f})"
            )
    gt = np.zeros_like(pos)
    if not all(len(t) > 10 for t in truth):
        return grid, pos, tg, gt
    lat0 = truth[0][0][1]
    for i in range(n):
        r = np.array(truth[i])
        north = np.radians(r[:, 1] - lat0) * 6378137.0
        east = np.radians(r[:, 2] - truth[0][0][2]) * 6378137.0 * math.cos(math.radians(lat0))
        gt[:, i, 0] = np.interp(grid, r[:, 0], north)
        gt[:, i, 1] = np.interp(grid, r[:, 0], east)
    est_err = pos - gt
    est_err -= est_err.mean(axis=0)
    print(
        "estimate - truth (mean removed) rms cm: "
        + " ".join(
            f"{np.sqrt(np.mean(np.sum(est_err[:, i] ** 2, axis=1))) * 100:.1f}" for i in range(n)
        )
    )
    gcm = gt.mean(axis=1, keepdims=True)
    gferr = np.linalg.norm(gt - gcm - slots, axis=2)
    gmax = gferr.max(axis=1)
    print(
        f"truth formation error rms {np.sqrt(np.mean(gmax**2)) * 100:.1f} cm, "
        f"max {gmax.max() * 100:.1f}"
    )
    for i in range(n):
        for j in range(i + 1, n):
            d = np.linalg.norm(gt[:, i] - gt[:, j], axis=1)
            print(f"truth pair {i + 1}-{j + 1}: {d.min():.3f} .. {d.max():.3f} m")
    return grid, pos, tg, gt


def save_estimator_trace(
    path: str, rec: list, truth: list, t_from: float, hold_s: float, att: list | None = None
) -> None:
    """The estimator's error at full rate (for vehiclesim.estimator): per vehicle, on a 50 Hz grid
    of PX4's own time (time_boot_ms), the estimate (LOCAL_POSITION_NED) and SIH's truth
    (HIL_STATE_QUATERNION: lat/lon/alt to NED about the vehicle's first truth fix, vx/vy/vz),
    ``hold_s`` seconds from wall time ``t_from``. HIL_STATE_QUATERNION's time_usec is 0 in this
    build: the truth is put on PX4's clock by its receive time through the line fitted to
    LOCAL_POSITION_NED's (receive time, time_boot_ms), both from the same stream (jitter a few
    ms). Saved as int16 mm and mm/s (``est`` and ``truth``: (T, N, 6) x, y, z, vx, vy, vz; the
    estimate's constant offset from the truth's frame is kept) and ``t_s`` (T,) float32. The full
    record goes to ``*_raw.npz`` beside it (not kept in the repository)."""
    n = len(rec)
    raw = {f"rec{i}": np.asarray(rec[i]) for i in range(n)}
    raw.update({f"truth{i}": np.asarray(truth[i]) for i in range(n)})
    raw.update({f"att{i}": np.asarray(a) for i, a in enumerate(att or [])})
    np.savez(path.removesuffix(".npz") + "_raw.npz", **raw)
    r0 = np.asarray(rec[0])
    sel = (r0[:, 0] >= t_from) & (r0[:, 0] <= t_from + hold_s)
    tb = r0[sel, 1]
    grid = np.arange(tb[0], tb[-1], 0.02)
    est = np.empty((len(grid), n, 6))
    tru = np.empty((len(grid), n, 6))
    for i in range(n):
        r = np.asarray(rec[i])
        h = np.asarray(truth[i])
        slope, icpt = np.polyfit(r[:, 0], r[:, 1], 1)  # wall -> PX4 time
        th = slope * h[:, 0] + icpt
        for k in range(6):
            est[:, i, k] = np.interp(grid, r[:, 1], r[:, 2 + k])
        lat0, lon0, alt0 = h[0, 1], h[0, 2], h[0, 4]
        north = np.radians(h[:, 1] - lat0) * 6378137.0
        east = np.radians(h[:, 2] - lon0) * 6378137.0 * math.cos(math.radians(lat0))
        for k, col in enumerate((north, east, -(h[:, 4] - alt0), h[:, 5], h[:, 6], h[:, 7])):
            tru[:, i, k] = np.interp(grid, th, col)
    np.savez_compressed(
        path,
        t_s=(grid - grid[0]).astype(np.float32),
        est=np.round(est * 1000.0).astype(np.int16),
        truth=np.round(tru * 1000.0).astype(np.int16),
    )


if __name__ == "__main__":
    main()
