"""Trim a sitl_ident.py recording to the committed trace: the autopilot's time, 50 Hz, float32.

    python tests/data/trim_ident.py RAW.npz tests/data/px4_sitl_attitude.npz
    python tests/data/trim_ident.py RAW.npz tests/data/ardupilot_sitl_attitude.npz

Columns of ``trace`` (one row per 20 ms of the autopilot's time_boot_ms, from the switch to the
attitude mode): ``t_s, roll_d, pitch_d, yaw_d, thrust_d`` (the targets, held), ``roll, pitch,
yaw`` (ATTITUDE, rad), ``x, y, z, vx, vy, vz`` (LOCAL_POSITION_NED, m, m/s).

The targets: PX4's ATTITUDE_TARGET echo (PX4 echoes the setpoint it received); ArduPilot's echo is
its attitude controller's shaped target, not the one received, so for ArduPilot the targets are
the ones sent, their wall time mapped to time_boot_ms by the fit of ATTITUDE's boot time against
its arrival time (the one-way wire delay on loopback, well under a millisecond, is then inside
the fitted delay, as it is for formup).
"""

import sys

import numpy as np

raw = np.load(sys.argv[1])
att, pos, echo, sent = raw["att"], raw["pos"], raw["tgt_echo"], raw["sent"]
autopilot = str(raw["autopilot"]) if "autopilot" in raw else "px4"


def uniq(a):
    _, i = np.unique(a[:, 1], return_index=True)
    return a[i]


att, pos = uniq(att), uniq(pos)
t_off_wall = sent[sent[:, 1] > 0][0, 0]
fit = np.polyfit(att[:, 0], att[:, 1] / 1e3, 1)
t0 = float(np.polyval(fit, t_off_wall))
t = np.arange(t0 + 0.5, t0 + 89.5, 0.02)


def hold(ts, v):
    i = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, len(v) - 1)
    return v[i]


if autopilot == "px4":
    echo = uniq(echo)
    tb, tgt = echo[:, 1] / 1e3, echo[:, 2:6]
else:
    tb, tgt = np.polyval(fit, sent[:, 0]), sent[:, 2:6]
cols = [t - t0]
cols += [hold(tb, tgt[:, k]) for k in (0, 1)]
cols.append(hold(tb, np.unwrap(tgt[:, 2])))
cols.append(hold(tb, tgt[:, 3]))
ab = att[:, 1] / 1e3
cols += [
    np.interp(t, ab, att[:, 2]),
    np.interp(t, ab, att[:, 3]),
    np.interp(t, ab, np.unwrap(att[:, 4])),
]
pb = pos[:, 1] / 1e3
cols += [np.interp(t, pb, pos[:, k]) for k in range(2, 8)]
extra = {"hover": np.float32(raw["hover"])} if "hover" in raw else {}
np.savez_compressed(
    sys.argv[2], trace=np.stack(cols, 1).astype(np.float32), rtf=np.float32(raw["rtf"]), **extra
)
