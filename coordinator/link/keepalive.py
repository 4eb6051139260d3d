"""The keep-alive: one timer per event loop that re-sends each Autopilot's last attitude target
when the agent has not sent one in time.

Keep-alive
----------
After :meth:`~coordinator.link.autopilot.Autopilot.prepare_offboard` the last attitude target is
re-sent whenever the agent has not sent one for ``KEEPALIVE_AFTER`` = 1.1 periods of
``setpoint_rate_hz`` (50 Hz: 22 ms, well inside PX4's COM_OF_LOSS_T of 1 s and ArduPilot's
GUID_TIMEOUT of 3 s). One :class:`KeepAlivePump` per event loop serves every Autopilot: a single
timer that sleeps until the earliest ``last_sent + 1.1 period`` (at least ``KEEPALIVE_MIN_SLEEP``
= 0.1 period), so while the agents stream the loop wakes at most once per period for a fleet sent
in one tick (and at most 10 times per period however the vehicles are phased), not 2 x rate x
vehicles. The gap between setpoints stays below 1.1 + 0.1 periods plus the loop's latency. On
PX4 setpoints stream for ``prefeed_s`` before OFFBOARD is requested; after arming the vehicle
must leave the ground within COM_DISARM_PRFLT (10 s), which
:meth:`~coordinator.link.autopilot.Autopilot.takeoff` does.
"""

from __future__ import annotations

import asyncio
import logging
import math
import weakref
from typing import TYPE_CHECKING, ClassVar

if TYPE_CHECKING:
    from coordinator.link.autopilot import Autopilot

log = logging.getLogger(__name__)


KEEPALIVE_AFTER = 1.1  # periods without a setpoint before the pump re-sends
KEEPALIVE_MIN_SLEEP = 0.1  # periods: the pump never wakes more often than this


class KeepAlivePump:
    """One timer per event loop that re-sends every member Autopilot's last target when due.

    Each wake re-sends the members whose ``last_sent + 1.1 period`` has come (within half the
    minimum sleep) and re-arms the timer for the earliest next due time, at least
    ``KEEPALIVE_MIN_SLEEP`` periods (of the fastest member) ahead. A loop callback, not a task:
    a wake costs one timer, no coroutine switch. A member whose send raises is dropped (logged).
    """

    _by_loop: ClassVar[weakref.WeakKeyDictionary[asyncio.AbstractEventLoop, KeepAlivePump]] = (
        weakref.WeakKeyDictionary()
    )

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self.loop = loop
        self.members: dict[Autopilot, None] = {}
        self._timer: asyncio.TimerHandle | None = None
        self._timer_at_s = math.inf  # loop time of the armed timer
        self.wakes = 0
        self.resends = 0

    @classmethod
    def for_running_loop(cls) -> KeepAlivePump:
        loop = asyncio.get_running_loop()
        pump = cls._by_loop.get(loop)
        if pump is None:
            pump = cls._by_loop[loop] = cls(loop)
        return pump

    @classmethod
    def existing(cls) -> KeepAlivePump | None:
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:
            return None
        return cls._by_loop.get(loop)

    def add(self, ap: Autopilot) -> None:
        self.members[ap] = None
        self._arm(ap._keepalive_due_s() - ap.link.clock())

    def discard(self, ap: Autopilot) -> None:
        self.members.pop(ap, None)
        if not self.members and self._timer is not None:
            self._timer.cancel()
            self._timer, self._timer_at_s = None, math.inf

    def _arm(self, delay_s: float) -> None:
        at = self.loop.time() + max(delay_s, 0.0)
        if self._timer is not None:
            if self._timer_at_s <= at:
                return
            self._timer.cancel()
        self._timer_at_s = at
        self._timer = self.loop.call_at(at, self._wake)

    def _wake(self) -> None:
        self._timer, self._timer_at_s = None, math.inf
        self.wakes += 1
        next_s = math.inf
        min_sleep_s = math.inf
        for ap in list(self.members):
            period = 1.0 / ap.config.setpoint_rate_hz
            min_sleep_s = min(min_sleep_s, KEEPALIVE_MIN_SLEEP * period)
            left = ap._keepalive_due_s() - ap.link.clock()
            if left <= 0.5 * KEEPALIVE_MIN_SLEEP * period:
                try:
                    ap._keepalive_resend()
                except Exception:
                    log.exception("%s: keep-alive send failed; keep-alive stopped", ap.link.name)
                    self.members.pop(ap, None)
                    continue
                self.resends += 1
                left = ap._keepalive_due_s() - ap.link.clock()
            next_s = min(next_s, left)
        if self.members:
            self._arm(max(next_s, min_sleep_s))
