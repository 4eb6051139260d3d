"""A vehiclesim run against real time: the loop that paces it, its clock and its status.

:func:`run` (:meth:`vehiclesim.fleet.Fleet.run`) paces physics tick ``k`` to end at the wall time
``t0 + k dt / realtime_factor`` (an absolute schedule: a late tick sends its datagrams at once and
the next ticks follow back to back until the loop is on time again; a lateness up to
:data:`CATCH_UP_MAX_S` never shifts the schedule, a larger one shifts it by the excess).
Over a window of wall time ``W`` in which the fleet advanced ``S`` seconds of sim time, the
*real-time factor* is ``S / W`` (1.0 in real time; below 1 every stream a ground station
receives is slower by that factor, in wall-clock terms). A *late tick* is one whose computation
ended after its deadline: its datagrams left at once instead of at their phases. A run whose factor
falls below :data:`WARN_FACTOR` of the requested ``realtime_factor`` says so.

:class:`WallClock` is the clock of a real run; a test passes its own clock (same two methods) to
drive the same loop on a time it controls.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:
    from vehiclesim.fleet import Fleet

WARN_FACTOR = 0.98  # a window below this fraction of the requested real-time factor warns
STATUS_INTERVAL_S = 5.0  # wall seconds between two status lines of a real-time run
#: the most a paced run catches up back to back (s of schedule); further behind, the schedule
#: slips by the rest. Unbounded, a run that fell far behind (CPU starved on a loaded machine)
#: would fly that backlog in a burst while the ground station is starved too: seconds of sim
#: time without a setpoint and PX4's offboard-loss failsafe after a stall that real PX4
#: (COM_OF_LOSS_T 1 s) rides out
CATCH_UP_MAX_S = 0.1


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


def run(
    fleet: Fleet,
    duration_s: float | None = None,
    *,
    clock: Clock | None = None,
    on_status: Callable[[RealTimeStatus], None] | None = None,
    status_interval_s: float = STATUS_INTERVAL_S,
) -> RealTimeStatus:
    """Run ``fleet`` until its :meth:`~vehiclesim.fleet.Fleet.stop` (or ``duration_s`` of sim
    time), paced or lockstep; return the run's :class:`RealTimeStatus`.

    Paced: tick ``k`` of the run is due to end at ``t0 + k dt / realtime_factor`` on
    ``clock`` (the wall clock unless a test gives its own). A tick that ends before its
    deadline spreads its datagrams up to it (:meth:`vehiclesim.downlink.Downlink.send_paced`)
    and sleeps the rest; a late tick (computed after its deadline) sends at once and the next
    starts at once, so the loop catches up and a lateness up to :data:`CATCH_UP_MAX_S` never
    shifts the schedule (``late_ticks``, ``max_lag_s``). A tick later than that shifts the
    schedule by the excess (the run slips; its real-time factor shows it): sim time never runs
    more than ``CATCH_UP_MAX_S`` ahead of the wall clock's pace, so a ground station stalled
    together with the simulator misses at most its stall plus that much of sim time, as on a
    real vehicle. ``on_status`` gets the window's figures every ``status_interval_s`` of
    ``clock`` time.
    """
    cfg = fleet.config
    downlink = fleet.downlink
    clock = clock or WallClock()
    now_s = clock.now_s
    t0_wall = now_s()
    t0_sim = fleet.now_s
    fleet._run_t0_sim_s, fleet._run_t0_ticks = t0_sim, fleet.ticks
    fleet._run_t0_datagrams = fleet.datagrams_sent()
    fleet.late_ticks, fleet.max_lag_s = 0, 0.0
    last = fleet.status(0.0)
    window_lag_s = 0.0
    slip_s = 0.0  # how far the schedule has slipped (CATCH_UP_MAX_S)
    next_status = t0_wall + status_interval_s
    end = math.inf if duration_s is None else fleet.now_s + duration_s
    downlink.pacing = cfg.pace_telemetry and not cfg.lockstep
    try:
        while not fleet._stop.is_set() and fleet.now_s < end - 1e-9:
            fleet._tick()
            t = now_s()
            if not cfg.lockstep:
                deadline = t0_wall + slip_s + (fleet.now_s - t0_sim) / cfg.realtime_factor
                if t > deadline:
                    fleet.late_ticks += 1
                    window_lag_s = max(window_lag_s, t - deadline)
                    if t - deadline > CATCH_UP_MAX_S:  # too far behind to sprint: slip
                        slip_s += t - deadline - CATCH_UP_MAX_S
                        deadline = t - CATCH_UP_MAX_S
                if downlink.queued:
                    downlink.send_paced(t, deadline, clock)
                    t = now_s()
                if t < deadline:
                    clock.sleep(deadline - t)
            if t >= next_status:
                t = now_s()  # (after the sleep)
                fleet.max_lag_s = max(fleet.max_lag_s, window_lag_s)
                total = fleet.status(t - t0_wall)
                if on_status is not None:
                    on_status(total.since(last, window_lag_s))
                last, window_lag_s = total, 0.0
                next_status = t + status_interval_s
    finally:  # step() after run() sends at the tick's end again; nothing stays queued
        downlink.pacing = False
        if downlink.queued:
            downlink.send_paced(0.0, 0.0, clock)
        fleet.max_lag_s = max(fleet.max_lag_s, window_lag_s)
    return fleet.status(now_s() - t0_wall)
