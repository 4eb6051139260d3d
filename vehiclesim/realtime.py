"""How well a paced vehiclesim run keeps real time: the clock it paces against and its status.

:meth:`vehiclesim.fleet.Fleet.run` paces physics tick ``k`` to end at the wall time
``t0 + k dt / realtime_factor`` (an absolute schedule: a late tick sends its datagrams at once and
the next ticks follow back to back until the loop is on time again; a lateness up to
``fleet.CATCH_UP_MAX_S`` never shifts the schedule, a larger one shifts it by the excess).
Over a window of wall time ``W`` in which the fleet advanced ``S`` seconds of sim time, the
*real-time factor* is ``S / W`` (1.0 in real time; below 1 every stream a ground station
receives is slower by that factor, in wall-clock terms). A *late tick* is one whose computation
ended after its deadline: its datagrams left at once instead of at their phases. A run whose factor
falls below :data:`WARN_FACTOR` of the requested ``realtime_factor`` says so.

:class:`WallClock` is the clock of a real run; a test passes its own clock (same two methods) to
drive the same loop on a time it controls.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Protocol

WARN_FACTOR = 0.98  # a window below this fraction of the requested real-time factor warns
STATUS_INTERVAL_S = 5.0  # wall seconds between two status lines of a real-time run


class Clock(Protocol):
    """Wall time (s, any origin) and a sleep on the same time base."""

    def now_s(self) -> float: ...

    def sleep(self, seconds: float) -> None: ...


class WallClock:
    """The machine's monotonic clock (``time.perf_counter``) and ``time.sleep``."""

    now_s = staticmethod(time.perf_counter)
    sleep = staticmethod(time.sleep)


@dataclass(frozen=True)
class RealTimeStatus:
    """The figures of one window of a run (or of the whole run).

    ``target`` is the requested real-time factor (``FleetConfig.realtime_factor``), None in
    lockstep (as fast as possible: nothing to keep up with).
    """

    wall_s: float
    sim_s: float
    ticks: int
    late_ticks: int
    datagrams: int
    max_lag_s: float  # the largest lateness of a tick's end (0 when none was late)
    target: float | None = 1.0

    def since(self, earlier: RealTimeStatus, max_lag_s: float) -> RealTimeStatus:
        """The window from the totals ``earlier`` to these totals (its largest lag given)."""
        return replace(
            self,
            wall_s=self.wall_s - earlier.wall_s,
            sim_s=self.sim_s - earlier.sim_s,
            ticks=self.ticks - earlier.ticks,
            late_ticks=self.late_ticks - earlier.late_ticks,
            datagrams=self.datagrams - earlier.datagrams,
            max_lag_s=max_lag_s,
        )

    @property
    def factor(self) -> float:
        """Sim seconds per wall second (NaN over an empty window)."""
        return self.sim_s / self.wall_s if self.wall_s > 0 else float("nan")

    @property
    def datagrams_per_s(self) -> float:
        """Telemetry datagrams sent per wall second."""
        return self.datagrams / self.wall_s if self.wall_s > 0 else float("nan")

    @property
    def behind(self) -> bool:
        """The window kept less than :data:`WARN_FACTOR` of the requested factor."""
        return self.target is not None and self.factor < WARN_FACTOR * self.target

    def line(self, label: str = "") -> str:
        """One status line, ending in a warning when :attr:`behind`."""
        head = f"vehiclesim{' ' + label if label else ''}: "
        if self.target is None:
            text = f"lockstep, {self.factor:.2f} x real time"
        else:
            text = f"real-time factor {self.factor:.3f}"
        text += (
            f" over {self.wall_s:.1f} s, {self.late_ticks} late ticks of {self.ticks}"
            f" (max {self.max_lag_s * 1e3:.1f} ms late), {self.datagrams_per_s:.0f} datagrams/s"
        )
        if self.behind:
            target = self.target or 1.0
            slow = 100 * (1 - self.factor / target)
            of = "real time" if target == 1.0 else f"the requested {target:g} x real time"
            text += (
                f"; WARNING: below {WARN_FACTOR:.2f} of {of} -- every stream is {slow:.0f} %"
                " slow (too many vehicles for this machine, or it is busy)"
            )
        return head + text
