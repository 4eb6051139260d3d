"""A bus recording as CSV files for spreadsheets: one file per message type.

Each row is one message: ``t_s`` (mission time, as in the report: :mod:`~.rundata`),
``unix_s`` (receive time), ``topic``, then the message's JSON fields flattened: a list becomes
``name_0, name_1, ...``, an object ``name.key`` (so ``pos_ned_m_2`` is the down position and
``vehicle_err_m.3`` vehicle 3's formation error); the columns are the union over the file, empty
where a message lacks one (or the value was unknown, NaN).
"""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path
from typing import Any

from coordinator.record.mcapfile import read_messages
from coordinator.record.rundata import load_run

FILES = {
    "formup.VehicleState": "states.csv",
    "formup.Setpoint": "setpoints.csv",
    "formup.Status": "status.csv",
    "formup.Metrics": "metrics.csv",
    "formup.Command": "commands.csv",
    "formup.Event": "events.csv",
    "formup.Alive": "alive.csv",
}


def flatten(obj: Any, prefix: str = "", out: dict[str, Any] | None = None) -> dict[str, Any]:
    """``{"a": [1, 2], "b": {"c": 3}}`` -> ``{"a_0": 1, "a_1": 2, "b.c": 3}``."""
    out = {} if out is None else out
    if isinstance(obj, dict):
        for k, v in obj.items():
            flatten(v, f"{prefix}.{k}" if prefix else str(k), out)
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            flatten(v, f"{prefix}_{i}", out)
    else:
        out[prefix] = obj
    return out


def export_csv(mcap: str | Path, out_dir: str | Path) -> list[Path]:
    """Write the CSV files of the recording ``mcap`` into ``out_dir``; their paths."""
    t0_ns = load_run(mcap).t0_ns
    rows: dict[str, list[dict[str, Any]]] = defaultdict(list)
    columns: dict[str, dict[str, None]] = defaultdict(dict)
    for r in read_messages(mcap):
        row = {"t_s": f"{(r.t_ns - t0_ns) / 1e9:.6f}", "unix_s": f"{r.t_ns / 1e9:.6f}",
               "topic": r.topic, **flatten(r.obj)}  # fmt: skip
        rows[r.schema].append(row)
        columns[r.schema].update(dict.fromkeys(row))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for schema, items in rows.items():
        path = out / FILES.get(schema, f"{schema.split('.')[-1].lower()}.csv")
        with path.open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(columns[schema]), restval="")
            w.writeheader()
            w.writerows({k: ("" if v is None else v) for k, v in row.items()} for row in items)
        paths.append(path)
    return paths
