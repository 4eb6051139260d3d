"""Injectable clocks and a fixed-rate ticker.

The runtime never reads the wall clock directly: it asks a :class:`Clock`. ``MonotonicClock``
is ``time.monotonic`` with ``asyncio.sleep``; ``ManualClock`` advances only when told, so tests
drive a loop deterministically; :class:`~coordinator.runtime.vehicleclock.VehicleClock` is the
vehicles' own time (their telemetry's ``time_boot_ms``), the ``time_base = "vehicle"`` setting.
"""

from __future__ import annotations

import asyncio
import math
import time
from dataclasses import dataclass, field
from typing import Protocol


class Clock(Protocol):
    """A monotonic time source in seconds, and a way to wait for it."""

    def now_s(self) -> float: ...

    async def sleep_until(self, t_s: float) -> None: ...


class MonotonicClock:
    """``time.monotonic()`` seconds; waits with ``asyncio.sleep``."""

    def now_s(self) -> float:
        return time.monotonic()

    async def sleep_until(self, t_s: float) -> None:
        delay = t_s - time.monotonic()
        await asyncio.sleep(max(0.0, delay))


class ManualClock:
    """A clock for tests: ``advance(dt)`` moves time and wakes the sleepers that are due."""

    def __init__(self, t0_s: float = 0.0) -> None:
        self._t = t0_s
        self._waiters: list[tuple[float, asyncio.Future[None]]] = []

    def now_s(self) -> float:
        return self._t

    async def sleep_until(self, t_s: float) -> None:
        if t_s <= self._t:
            await asyncio.sleep(0)
            return
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._waiters.append((t_s, fut))
        await fut

    def advance(self, dt_s: float) -> None:
        self._t += dt_s
        due = [w for w in self._waiters if w[0] <= self._t]
        self._waiters = [w for w in self._waiters if w[0] > self._t]
        for _, fut in due:
            if not fut.done():
                fut.set_result(None)


async def sleep_for(clock: Clock, dt_s: float) -> None:
    """Wait ``dt_s`` seconds of ``clock``'s time (a step's duration on the runtime's time base)."""
    await clock.sleep_until(clock.now_s() + max(0.0, dt_s))


@dataclass
class Ticker:
    """Ticks at ``rate_hz`` on an absolute schedule t0 + k / rate_hz (no drift).

    A tick that is late by more than one period is skipped and counted in ``missed``; the
    lateness of every tick taken (``now - scheduled``, seconds) feeds ``jitter_s`` statistics.
    """

    rate_hz: float
    clock: Clock
    missed: int = 0
    ticks: int = 0
    _t0: float = field(default=math.nan, init=False)
    _k: int = field(default=0, init=False)
    last_lateness_s: float = field(default=0.0, init=False)

    async def wait(self) -> float:
        """Wait for the next tick; returns its scheduled time (seconds, clock time base)."""
        period = 1.0 / self.rate_hz
        now = self.clock.now_s()
        if math.isnan(self._t0):
            self._t0 = now
        self._k += 1
        due = self._t0 + self._k * period
        if now - due > period:
            skipped = int((now - due) / period)
            self.missed += skipped
            self._k += skipped
            due = self._t0 + self._k * period
        await self.clock.sleep_until(due)
        self.ticks += 1
        self.last_lateness_s = self.clock.now_s() - due
        return due
