"""``formup export RUN --csv [--out DIR]``: a run's bus recording as CSV files (one per message
type: states, setpoints, status, metrics, commands, events, alive) in ``RUN/csv/`` or DIR."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", metavar="RUN", help="a run directory or an .mcap file")
    parser.add_argument("--csv", action="store_true", required=True, help="CSV files")
    parser.add_argument("--out", metavar="DIR", help="output folder (default RUN/csv)")


def run(args: argparse.Namespace) -> int:
    from coordinator.record.export import export_csv
    from coordinator.record.mcapfile import find_recording

    path = find_recording(args.run)
    for p in export_csv(path, Path(args.out) if args.out else path.parent / "csv"):
        print(p)
    return 0
