"""Trim a px4_ident.py recording to the committed trace: PX4's own time, 50 Hz, float32.

    python tests/data/trim_px4_ident.py RAW.npz tests/data/px4_sitl_attitude.npz

Columns of ``trace`` (one row per 20 ms of PX4's time_boot_ms, from the switch to OFFBOARD):
``t_s, roll_d, pitch_d, yaw_d, thrust_d`` (PX4's ATTITUDE_TARGET echo of the targets, held),
``roll, pitch, yaw`` (ATTITUDE, rad), ``x, y, z, vx, vy, vz`` (LOCAL_POSITION_NED, m, m/s).
"""

import sys

import numpy as np

raw = np.load(sys.argv[1])
att, pos, echo, sent = raw["att"], raw["pos"], raw["tgt_echo"], raw["sent"]


def uniq(a):
    _, i = np.unique(a[:, 1], return_index=True)
    return a[i]


att, pos, echo = uniq(att), uniq(pos), uniq(echo)
t_off_wall = sent[sent[:, 1] > 0][0, 0]
fit = np.polyfit(att[:, 0], att[:, 1] / 1e3, 1)
t0 = float(np.polyval(fit, t_off_wall))
t = np.arange(t0 + 0.5, t0 + 89.5, 0.02)


def hold(ts, v):
    i = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, len(v) - 1)
    return v[i]


cols = [t - t0]
eb = echo[:, 1] / 1e3
cols += [hold(eb, echo[:, k]) for k in (2, 3)]
cols.append(hold(eb, np.unwrap(echo[:, 4])))
cols.append(hold(eb, echo[:, 5]))
ab = att[:, 1] / 1e3
cols += [
    np.interp(t, ab, att[:, 2]),
    np.interp(t, ab, att[:, 3]),
    np.interp(t, ab, np.unwrap(att[:, 4])),
]
pb = pos[:, 1] / 1e3
cols += [np.interp(t, pb, pos[:, k]) for k in range(2, 8)]
np.savez_compressed(
    sys.argv[2], trace=np.stack(cols, 1).astype(np.float32), rtf=np.float32(raw["rtf"])
)
