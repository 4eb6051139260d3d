"""``formup report RUN [--out DIR]``: report.md and PNG figures from a run's bus recording.

``RUN`` is a run directory (its ``*.mcap``) or an MCAP file; the report goes to
``RUN/report/`` (or ``--out DIR``). Prints the path of report.md.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", metavar="RUN", help="a run directory or an .mcap file")
    parser.add_argument("--out", metavar="DIR", help="output folder (default RUN/report)")


def run(args: argparse.Namespace) -> int:
    from coordinator.errors import ConfigError
    from coordinator.record.mcapfile import find_recording
    from coordinator.record.report import write_report
    from coordinator.record.rundata import load_run

    path = find_recording(args.run)
    data = load_run(path)
    if not data.ids:
        raise ConfigError(str(path), "<recording>", "no vehicle states recorded")
    out = Path(args.out) if args.out else path.parent / "report"
    print(write_report(data, out))
    return 0
