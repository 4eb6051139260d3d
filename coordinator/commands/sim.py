"""``formup sim``: simulated MAVLink vehicles on UDP (delegates to :mod:`vehiclesim.cli`)."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``formup sim`` (those of ``python -m vehiclesim``)."""
    from vehiclesim.cli import add_arguments as add

    add(parser)


def run(args: argparse.Namespace) -> int:
    """Run the fleet until interrupted."""
    from vehiclesim.cli import run as run_sim

    return run_sim(args)
