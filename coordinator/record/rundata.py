"""A bus recording as time series (numpy arrays), for the report and the CSV export.

Time base: seconds of the mission clock, ``t = receive time - t0`` with ``t0`` the receipt of
the coordinator's "mission clock started" event (else the first metrics message, else the first
message). Positions are resampled onto the metrics' times (10 Hz) by taking each vehicle's
latest state received at or before each sample (NaN before its first).
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from coordinator.record.mcapfile import read_messages

_F = float


def _id_key(v: str) -> tuple[int, int, str]:
    return (0, int(v), "") if v.isdigit() else (1, 0, v)


def _num(x: Any) -> float:
    return math.nan if x is None else _F(x)


def _num3(x: Any) -> tuple[float, float, float]:
    a, b, c = x
    return (_num(a), _num(b), _num(c))


@dataclass
class VehicleSeries:
    """One vehicle's states and statuses (``t_s`` mission time)."""

    t_s: list[float] = field(default_factory=list)
    pos_ned_m: list[tuple[float, float, float]] = field(default_factory=list)
    euler_rad: list[tuple[float, float, float]] = field(default_factory=list)
    status_t_s: list[float] = field(default_factory=list)
    heartbeat_age_s: list[float] = field(default_factory=list)
    msg_rate_hz: list[float] = field(default_factory=list)
    dropped: list[float] = field(default_factory=list)


@dataclass
class RunData:
    """What a recording holds, as arrays (see the module docstring)."""

    path: Path
    swarm: str
    t0_ns: int
    counts: dict[str, int]
    ids: list[str]
    vehicles: dict[str, VehicleSeries]
    metrics_t_s: np.ndarray  # (T,)
    formation_err_m: np.ndarray  # (T, N) per vehicle
    centroid_err_m: np.ndarray  # (T,)
    reference_m: np.ndarray  # (T, 2) paper axes
    centroid_m: np.ndarray  # (T, 2)
    desired_m: np.ndarray  # (T, N, 2) centroid + slot
    phase: list[str]  # (T,)
    events: list[tuple[float, str, str]]  # (t_s, state, detail)
    duration_s: float

    def phases(self) -> list[tuple[str, float, float]]:
        """``(label, t0, t1)`` of the mission steps, from the metrics' ``phase`` (contiguous
        runs of one label; the last ends at the last metrics sample)."""
        out: list[tuple[str, float, float]] = []
        t = self.metrics_t_s
        for k, label in enumerate(self.phase):
            if not label:
                continue
            if out and out[-1][0] == label:
                out[-1] = (label, out[-1][1], _F(t[k]))
            else:
                if out:
                    out[-1] = (out[-1][0], out[-1][1], _F(t[k]))
                out.append((label, _F(t[k]), _F(t[k])))
        return [p for p in out if p[2] - p[1] > 0.5]

    def sampled(self) -> tuple[np.ndarray, np.ndarray]:
        """(pos_ned_m, euler_rad), each ``(T, N, 3)``, on the metrics' times."""
        t = self.metrics_t_s
        n = len(self.ids)
        pos = np.full((len(t), n, 3), np.nan)
        eul = np.full((len(t), n, 3), np.nan)
        for i, vid in enumerate(self.ids):
            v = self.vehicles[vid]
            if not v.t_s:
                continue
            ts = np.asarray(v.t_s)
            k = np.searchsorted(ts, t, side="right") - 1
            ok = k >= 0
            pos[ok, i] = np.asarray(v.pos_ned_m)[k[ok]]
            eul[ok, i] = np.asarray(v.euler_rad)[k[ok]]
        return pos, eul


def load_run(path: str | Path) -> RunData:
    """Read the MCAP at ``path`` into a :class:`RunData`."""
    msgs = list(read_messages(path))
    counts: dict[str, int] = defaultdict(int)
    t0_ns = None
    first_ns = msgs[0].t_ns if msgs else 0
    swarm = ""
    for r in msgs:
        counts[r.schema] += 1
        if not swarm:
            swarm = r.topic.split("/")[1] if r.topic.count("/") >= 1 else ""
        if t0_ns is None and r.schema == "formup.Event" and "mission clock" in r.obj["detail"]:
            t0_ns = r.t_ns
    if t0_ns is None:
        t0_ns = next((r.t_ns for r in msgs if r.schema == "formup.Metrics"), first_ns)
    vehicles: dict[str, VehicleSeries] = defaultdict(VehicleSeries)
    metrics: list[tuple[float, dict[str, Any]]] = []
    events: list[tuple[float, str, str]] = []
    for r in msgs:
        t = (r.t_ns - t0_ns) / 1e9
        o = r.obj
        if r.schema == "formup.VehicleState":
            v = vehicles[o["vehicle_id"]]
            v.t_s.append(t)
            v.pos_ned_m.append(_num3(o["pos_ned_m"]))
            v.euler_rad.append(_num3(o["euler_rad"]))
        elif r.schema == "formup.Status":
            v = vehicles[o["vehicle_id"]]
            v.status_t_s.append(t)
            v.heartbeat_age_s.append(_num(o["heartbeat_age_s"]))
            v.msg_rate_hz.append(_num(o["msg_rate_hz"]))
            v.dropped.append(_num(o["dropped"]))
        elif r.schema == "formup.Metrics":
            metrics.append((t, o))
        elif r.schema == "formup.Event":
            events.append((t, o["state"], o["detail"] or o["command_id"]))
    ids = sorted(vehicles, key=_id_key)
    for o in (m for _, m in metrics):
        for vid in o["vehicle_err_m"]:
            if vid not in vehicles:
                vehicles[vid] = VehicleSeries()
                ids.append(vid)
    ids.sort(key=_id_key)
    n, tm = len(ids), len(metrics)
    form = np.full((tm, n), np.nan)
    desired = np.full((tm, n, 2), np.nan)
    cm_err, ref, cen = np.full(tm, np.nan), np.full((tm, 2), np.nan), np.full((tm, 2), np.nan)
    col = {v: i for i, v in enumerate(ids)}
    for k, (_, o) in enumerate(metrics):
        for vid, e in o["vehicle_err_m"].items():
            form[k, col[vid]] = _num(e)
        for vid, p in o["desired_m"].items():
            if vid in col:
                desired[k, col[vid]] = [_num(p[0]), _num(p[1])]
        cm_err[k] = _num(o["centroid_err_m"])
        ref[k] = [_num(c) for c in o["reference_m"]]
        cen[k] = [_num(c) for c in o["centroid_m"]]
    end_ns = msgs[-1].t_ns if msgs else t0_ns
    return RunData(
        path=Path(path), swarm=swarm, t0_ns=t0_ns, counts=dict(counts), ids=ids,
        vehicles=dict(vehicles), metrics_t_s=np.asarray([t for t, _ in metrics], dtype=float),
        formation_err_m=form, centroid_err_m=cm_err, reference_m=ref, centroid_m=cen,
        desired_m=desired, phase=[str(o["phase"]) for _, o in metrics], events=events,
        duration_s=(end_ns - first_ns) / 1e9,
    )  # fmt: skip
