"""The dashboard's palette and number format, shared by its widgets and plots: the style of each
vehicle health and command-reply state, the colours of the vehicles' tracks, and ``fmt``, which
writes a non-finite number as ``-``.
"""

from __future__ import annotations

import math

HEALTH_STYLE = {"ok": "green", "warn": "yellow", "bad": "bold red", "lost": "dim red"}
EVENT_STYLE = {
    "sent": "cyan",
    "accepted": "green",
    "running": "blue",
    "done": "bold green",
    "rejected": "bold red",
    "failed": "bold red",
    "info": "white",
}
#: colours of vehicles' tracks, cycled
TRACK_STYLES = ("cyan", "magenta", "green", "yellow", "blue", "bright_red", "bright_cyan")


def fmt(value: float, spec: str = ".2f", unit: str = "") -> str:
    """``value`` formatted by ``spec`` with ``unit``; ``-`` when it is not finite."""
    if value is None or not math.isfinite(value):
        return "-"
    return f"{value:{spec}}{unit}"
