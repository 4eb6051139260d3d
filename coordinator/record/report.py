"""``formup report``: a folder with ``report.md`` and PNG figures made from a bus recording.

Figures (matplotlib, the ``plot`` extra), in the paper's axes (x north, y east, z up):

* ``trajectories.png``: top-down tracks of every vehicle, the centroid's path, the reference's,
  and the slots (centroid + offset) at the end;
* ``errors.png``: formation error (max and RMS over vehicles) and centroid error against
  mission time, the mission phases shaded;
* ``altitude_tilt.png``: altitude ``-d`` and total tilt ``acos(cos roll cos pitch)`` per vehicle;
* ``link.png``: per vehicle, the heartbeat age, the MAVLink message rate and the frames lost as
  the statuses carried them.

The per-phase table is :func:`coordinator.offline.phase_metrics` / ``format_table`` (the one
the offline runner and ``formup run`` print) on the recording's 10 Hz metrics: the formation
and centroid errors recorded as the run flew them, positions and tilt sampled at the same
instants.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from coordinator.law.frames import ned_to_paper
from coordinator.law.metrics import tilt_rad
from coordinator.record.rundata import RunData

if TYPE_CHECKING:  # matplotlib (the plot extra) is imported when the figures are made
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

FIG_DPI = 110


def phase_table(d: RunData) -> str:
    """The per-phase table of the recorded run (offline.format_table's layout)."""
    from coordinator.offline import format_table, phase_metrics

    phases = d.phases()
    if len(d.metrics_t_s) < 2 or not phases:
        return "(no mission phases in the recording)"
    pos_ned, eul = d.sampled()
    tilt = tilt_rad(eul)
    n = len(d.ids)
    with np.errstate(invalid="ignore"):
        metrics = phase_metrics(
            d.metrics_t_s, ned_to_paper(pos_ned), d.reference_m, np.zeros((n, 2)),
            np.full(n, 1.0 / n), phases, tilt_rad=np.nan_to_num(tilt),
            formation_err_m=np.nan_to_num(d.formation_err_m, nan=0.0),
            centroid_err_m=d.centroid_err_m,
        )  # fmt: skip
    return format_table(metrics)


def _shade(ax: Axes, phases: list[tuple[str, float, float]]) -> None:
    for k, (label, t0, t1) in enumerate(phases):
        ax.axvspan(t0, t1, color=f"C{k % 10}", alpha=0.12, lw=0)
        ax.text(t0, 1.0, f" {label}", transform=ax.get_xaxis_transform(),
                va="top", fontsize=7, color="0.3")  # fmt: skip


def figures(d: RunData, out: Path) -> list[Path]:
    """Write the PNG figures (see the module docstring); their paths."""
    from coordinator.offline import require_matplotlib

    require_matplotlib()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths: list[Path] = []
    phases = d.phases()

    def save(fig: Figure, name: str) -> None:
        p = out / name
        fig.tight_layout()
        fig.savefig(p, dpi=FIG_DPI)
        plt.close(fig)
        paths.append(p)

    # top-down: east to the right, north up
    fig, ax = plt.subplots(figsize=(7, 6))
    for i, vid in enumerate(d.ids):
        v = d.vehicles[vid]
        if v.pos_ned_m:
            p = np.asarray(v.pos_ned_m)
            ax.plot(p[:, 1], p[:, 0], color=f"C{i % 10}", lw=1.2, label=f"vehicle {vid}")
            ax.plot(p[-1, 1], p[-1, 0], "o", color=f"C{i % 10}")
    if len(d.metrics_t_s):
        ax.plot(d.centroid_m[:, 1], d.centroid_m[:, 0], "k:", lw=1, label="centroid")
        ax.plot(d.reference_m[:, 1], d.reference_m[:, 0], "k--", lw=1.5, label="reference")
        ok = np.isfinite(d.reference_m).all(axis=1)
        if ok.any():
            r = d.reference_m[ok][-1]
            ax.plot(r[1], r[0], "k+", ms=14, mew=2, label="reference at the end")
        last = d.desired_m[-1]
        ax.plot(last[:, 1], last[:, 0], "x", color="k", ms=10, mew=2, label="slots at the end")
    ax.set_xlabel("y east (m)")
    ax.set_ylabel("x north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    ax.set_title(f"{d.swarm}: trajectories, top-down")
    save(fig, "trajectories.png")

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    t = d.metrics_t_s
    with np.errstate(invalid="ignore"), np.testing.suppress_warnings() as sup:
        sup.filter(RuntimeWarning)
        fmax = np.nanmax(d.formation_err_m, axis=1) if len(t) else t
        frms = np.sqrt(np.nanmean(d.formation_err_m**2, axis=1)) if len(t) else t
    a1.plot(t, fmax * 100, label="max over vehicles")
    a1.plot(t, frms * 100, label="RMS over vehicles")
    a1.set_ylabel("formation error (cm)")
    a1.legend(fontsize=8)
    a2.plot(t, d.centroid_err_m * 100, color="C3")
    a2.set_ylabel("centroid error (cm)")
    a2.set_xlabel("mission time (s)")
    for a in (a1, a2):
        a.grid(True, alpha=0.3)
        _shade(a, phases)
    save(fig, "errors.png")

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for i, vid in enumerate(d.ids):
        v = d.vehicles[vid]
        if not v.t_s:
            continue
        p, e = np.asarray(v.pos_ned_m), np.asarray(v.euler_rad)
        tilt = np.degrees(tilt_rad(e))
        a1.plot(v.t_s, -p[:, 2], color=f"C{i % 10}", label=f"vehicle {vid}")
        a2.plot(v.t_s, tilt, color=f"C{i % 10}")
    a1.set_ylabel("altitude (m)")
    a1.legend(fontsize=8)
    a2.set_ylabel("tilt (deg)")
    a2.set_xlabel("mission time (s)")
    for a in (a1, a2):
        a.grid(True, alpha=0.3)
        _shade(a, phases)
    save(fig, "altitude_tilt.png")

    if any(d.vehicles[v].status_t_s for v in d.ids):
        fig, axs = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
        for i, vid in enumerate(d.ids):
            v = d.vehicles[vid]
            c = f"C{i % 10}"
            axs[0].plot(v.status_t_s, v.heartbeat_age_s, color=c, label=f"vehicle {vid}")
            axs[1].plot(v.status_t_s, v.msg_rate_hz, color=c)
            axs[2].plot(v.status_t_s, v.dropped, color=c)
        axs[0].set_ylabel("heartbeat age (s)")
        axs[0].legend(fontsize=8)
        axs[1].set_ylabel("MAVLink msgs/s")
        axs[2].set_ylabel("frames lost (total)")
        axs[2].set_xlabel("mission time (s)")
        for a in axs:
            a.grid(True, alpha=0.3)
            _shade(a, phases)
        save(fig, "link.png")
    return paths


def write_report(d: RunData, out_dir: str | Path) -> Path:
    """Write ``report.md`` and the figures into ``out_dir``; the report's path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pngs = figures(d, out)
    lines = [
        f"# Flight report: swarm {d.swarm}",
        "",
        f"- recording: `{d.path}`",
        f"- vehicles: {', '.join(d.ids)}",
        f"- recorded: {d.duration_s:.1f} s; mission time 0 = the mission clock's start",
        "- messages: " + ", ".join(f"{k.split('.')[-1]} {v}" for k, v in sorted(d.counts.items())),
        "",
        "## Per-phase figures",
        "",
        "```",
        phase_table(d),
        "```",
        "",
    ]
    titles = {
        "trajectories.png": "Trajectories (top-down, paper axes)",
        "errors.png": "Formation and centroid errors",
        "altitude_tilt.png": "Altitude and tilt per vehicle",
        "link.png": "Link health per vehicle",
    }
    for p in pngs:
        lines += [f"## {titles.get(p.name, p.stem)}", "", f"![{p.stem}]({p.name})", ""]
    lines += ["## Events", "", "| t (s) | state | detail |", "| ---: | --- | --- |"]
    for t, state, detail in d.events:
        detail = detail.replace("|", "\\|")
        lines.append(f"| {t:.2f} | {state} | {detail} |" if math.isfinite(t) else "")
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
