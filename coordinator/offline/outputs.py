"""A trajectory's files: NPZ and CSV time series, PNG figures (the ``plot`` extra)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from coordinator.offline.core import FloatArray, OfflineError, Trajectory


def write_outputs(traj: Trajectory, out_dir: str | Path, stem: str = "trajectory") -> list[Path]:
    """Write ``<stem>.npz`` (every array) and ``<stem>.csv`` (one row per sample)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    npz = out / f"{stem}.npz"
    form = traj.formation_error_m()
    cm = traj.centroid_error_m()
    np.savez_compressed(
        npz,
        t_s=traj.t_s,
        pos_ned_m=traj.pos_ned_m,
        vel_ned_mps=traj.vel_ned_mps,
        euler_rad=traj.euler_rad,
        ref_pos_m=traj.ref_pos_m,
        ref_vel_mps=traj.ref_vel_mps,
        acc_cmd_mps2=traj.acc_cmd_mps2,
        thrust_norm=traj.thrust_norm,
        slots_m=traj.slots_m,
        weights=traj.weights,
        formation_error_m=form,
        centroid_error_m=cm,
    )
    csv_path = out / f"{stem}.csv"
    if traj.pos_ned_m.ndim == 3:
        write_csv(csv_path, traj.t_s, traj.ref_pos_m, traj.pos_ned_m, form, cm)
    return [npz, csv_path] if csv_path.exists() else [npz]


def write_csv(
    path: Path, t_s: FloatArray, ref_m: FloatArray, pos_ned_m: FloatArray,
    formation_error_m: FloatArray, centroid_error_m: FloatArray,
) -> None:  # fmt: skip
    """One row per sample: ``t_s``, the reference (paper x, y), the centroid error, the worst
    formation error (NaN-aware), then per vehicle ``n, e, d`` and its formation error (metres;
    shapes ``(T,)``, ``(T, 2)``, ``(T, N, 3)``, ``(T, N)``, ``(T,)``); 6 significant digits."""
    n = pos_ned_m.shape[1]
    header = ["t_s", "ref_x_m", "ref_y_m", "centroid_err_m", "formation_err_max_m"]
    for i in range(n):
        header += [f"v{i + 1}_n_m", f"v{i + 1}_e_m", f"v{i + 1}_d_m", f"v{i + 1}_form_err_m"]
    with path.open("w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(header)
        for k in range(len(t_s)):
            fk = formation_error_m[k]
            worst = float(np.nanmax(fk)) if np.isfinite(fk).any() else math.nan
            row = [t_s[k], *ref_m[k], centroid_error_m[k], worst]
            for i in range(n):
                row += [*pos_ned_m[k, i], fk[i]]
            wr.writerow([f"{x:.6g}" for x in row])


def require_matplotlib() -> None:
    """OfflineError (one line) when matplotlib, the optional ``plot`` extra, is missing."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise OfflineError(
            "--plot needs matplotlib: pip install 'formup[plot]' (or omit --plot)"
        ) from None


def plot_outputs(traj: Trajectory, out_dir: str | Path, stem: str = "trajectory") -> list[Path]:
    """PNG figures: 3D trajectories (the paper's Fig. 3), formation and centroid errors."""
    require_matplotlib()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pos = traj.pos_ned_m if traj.pos_ned_m.ndim == 3 else traj.pos_ned_m[:, 0]
    paths = []
    fig = plt.figure(figsize=(7, 5))
    ax = fig.add_subplot(projection="3d")
    for i in range(pos.shape[1]):
        ax.plot(pos[:, i, 0], pos[:, i, 1], -pos[:, i, 2], label=f"vehicle {i + 1}")
    ax.plot(
        traj.ref_pos_m[:, 0],
        traj.ref_pos_m[:, 1],
        np.zeros(len(traj.t_s)),
        "k--",
        label="centroid reference",
    )
    ax.set_xlabel("x north (m)")
    ax.set_ylabel("y east (m)")
    ax.set_zlabel("z up (m)")
    ax.legend()
    paths.append(out / f"{stem}_3d.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    for name, data, ylabel in (
        ("formation", traj.formation_error_m(), "formation error (m)"),
        ("centroid", traj.centroid_error_m(), "centroid error (m)"),
    ):
        fig, ax = plt.subplots(figsize=(7, 3.5))
        d = data if data.ndim <= 2 else data[:, 0]
        ax.plot(traj.t_s, d)
        for _, t0, _ in traj.phases[1:]:
            ax.axvline(t0, color="0.7", lw=0.8)
        ax.set_xlabel("t (s)")
        ax.set_ylabel(ylabel)
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
        paths.append(out / f"{stem}_{name}.png")
        fig.tight_layout()
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths
