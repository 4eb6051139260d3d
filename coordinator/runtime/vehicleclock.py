"""The vehicles' clock as the runtime's clock (``time_base = "vehicle"``).

Why
---
A lockstep SITL (PX4 at a real-time factor below 1, or vehiclesim waiting for its ground
station) runs its physics on its own clock. A law, reference and mission run on the ground
station's wall clock then fly that vehicle in slow (or fast) motion; on the vehicle's own clock
they fly it exactly as in real time, and a ground station that is late (load, jitter) is late in
wall time only.

Definition
----------
Every vehicle ``i`` stamps its ATTITUDE and LOCAL_POSITION_NED with its own ``time_boot_ms``
``b_i``. At its first contact the vehicle gets an offset ``o_i`` so that its mapped time
``m_i = o_i + b_i / 1000`` (s) equals this clock's :meth:`~VehicleClock.now_s` then (before any
vehicle: ``time.monotonic()``), except that a vehicle whose mapping would put it within
``SHARE_S`` of an existing vehicle's offset takes that offset (vehicles of one simulator share
one clock: they map to the same instants, whatever order their first datagrams arrived in).

The clock's time is the **slowest live vehicle's**: ``now = max(previous now, min_i m_i)`` over
the vehicles whose telemetry arrived within ``stale_s`` of wall time (a vehicle that stopped
answering must not stop the swarm's clock; when it answers again it is re-anchored at the
clock's time, a jump of its own mapping, never of the clock's). With no live vehicle the clock
holds. Monotonic by construction.

A vehicle that answers again at the instant its old mapping expects, ``now - TOLERANCE_S <=
o_i + b_i / 1000 <= now + SHARE_S``, keeps that mapping: its silence was the ground station's
(a process starved of CPU for more than ``stale_s`` reads nothing meanwhile) or the wall
clock's alone (a simulator in step with its ground station waits for it), not time the vehicle
lived through apart. Re-anchoring it would lose the instants between its last telemetry and now
from the swarm's clock (the mission then runs that much behind the vehicles: a step boundary a
telemetry tick late under load). A vehicle that comes back behind the clock or further ahead
(it was paused, or lost while the others flew on) is re-anchored as above; so is one whose
``time_boot_ms`` went backwards (a reboot, or the uint32 wrapped).

In a process hosting one vehicle (``formup agent``) the swarm clock is that vehicle's clock: each
agent's law then runs on its own vehicle's time. In a process hosting several, all agents run on
the slowest one's, which in the usual case of one simulator (or one real time) is everyone's.

``sleep_until(t)`` returns once ``now_s() >= t - TOLERANCE_S`` (telemetry is quantised to 1 ms;
a deadline computed as ``t0 + k T`` must not miss the telemetry stamped at it by a rounding).

What stays on the wall clock (the caller's business, not this clock's): link liveness (heartbeat
loss), command ACK timeouts and retries, stream and connection timeouts, the keep-alive pump.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["SCAN_S", "SHARE_S", "STALE_S", "TOLERANCE_S", "VehicleClock", "VehicleSource"]

#: a vehicle is live while its telemetry arrived within this wall time (s)
STALE_S = 0.5
#: a new vehicle within this (s) of an existing offset takes that offset (one simulator)
SHARE_S = 0.1
#: ``sleep_until`` wakes this close (s) before its deadline (telemetry stamps are 1 ms)
TOLERANCE_S = 2e-4
#: the minimum is rescanned over every vehicle at least this often (s of wall time)
SCAN_S = 0.1


@dataclass
class VehicleSource:
    """One vehicle's mapping: ``mapped = offset_s + time_boot_ms / 1000``."""

    key: object
    offset_s: float = math.nan
    mapped_s: float = math.nan
    last_ms: int = -1
    wall_s: float = -math.inf


class VehicleClock:
    """The slowest live vehicle's clock (see the module docstring); a :class:`Clock`."""

    def __init__(
        self, stale_s: float = STALE_S, wall: Callable[[], float] = time.monotonic
    ) -> None:
        self.stale_s = stale_s
        self.wall = wall
        self.sources: dict[object, VehicleSource] = {}
        self._now = wall()
        self._scanned_s = -math.inf
        self._anchored = False  # False: no vehicle yet, the clock follows the wall
        self._waiters: list[tuple[float, int, asyncio.Future[None]]] = []
        self._count = itertools.count()
        #: re-anchorings after a vehicle was not live (counted, for logs and tests)
        self.reanchors = 0

    # -- time ---------------------------------------------------------------------------------

    def now_s(self) -> float:
        if not self._anchored:
            self._now = max(self._now, self.wall())
        return self._now

    async def sleep_until(self, t_s: float) -> None:
        if self.now_s() >= t_s - TOLERANCE_S:
            await asyncio.sleep(0)
            return
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        heapq.heappush(self._waiters, (t_s, next(self._count), fut))
        if not self._anchored:  # no vehicle yet: follow the wall until one comes
            loop = asyncio.get_running_loop()
            handle = loop.call_later(max(0.0, t_s - self.wall()), self._wake)
            fut.add_done_callback(lambda _f: handle.cancel())
        await fut

    # -- telemetry in -------------------------------------------------------------------------

    def stamper(self, key: object) -> Callable[[int, float], float]:
        """A ``stamp(time_boot_ms, wall_s) -> clock seconds`` for one vehicle (its states'
        time stamps), which also advances this clock."""
        src = self.sources.setdefault(key, VehicleSource(key))

        def stamp(time_boot_ms: int, wall_s: float) -> float:
            return self.observe(src, time_boot_ms, wall_s)

        return stamp

    def observe(self, src: VehicleSource, time_boot_ms: int, wall_s: float) -> float:
        """Vehicle ``src`` sent telemetry stamped ``time_boot_ms``, received at ``wall_s``
        (monotonic): its mapped time (s, this clock's base)."""
        if time_boot_ms == src.last_ms and wall_s - src.wall_s <= self.stale_s:
            src.wall_s = wall_s
            return src.mapped_s  # the second stream of the same instant: nothing moves
        if (
            src.last_ms < 0
            or time_boot_ms < src.last_ms  # the vehicle rebooted (or its uint32 wrapped)
            or (wall_s - src.wall_s > self.stale_s and not self._resumes(src, time_boot_ms))
        ):
            if src.last_ms >= 0:
                self.reanchors += 1
            src.offset_s = self._anchor(src, time_boot_ms)
        held_back = not src.mapped_s > self._now  # NaN (new) or at the minimum: may move it
        src.last_ms = time_boot_ms
        src.wall_s = wall_s
        src.mapped_s = src.offset_s + time_boot_ms * 1e-3
        if held_back or wall_s - self._scanned_s > SCAN_S:
            self._advance(wall_s)
        return src.mapped_s

    def _resumes(self, src: VehicleSource, time_boot_ms: int) -> bool:
        """After a silence: does the old mapping put ``time_boot_ms`` at the clock's now (from
        ``TOLERANCE_S`` behind it to ``SHARE_S`` ahead)? Then the vehicle keeps its mapping."""
        now = self.now_s()
        mapped = src.offset_s + time_boot_ms * 1e-3
        return now - TOLERANCE_S <= mapped <= now + SHARE_S

    def _anchor(self, src: VehicleSource, time_boot_ms: int) -> float:
        """The offset of a vehicle (re)joining now: mapped to the clock's now, or to a live
        vehicle's offset within ``SHARE_S`` of that."""
        now = self.now_s()
        offset = now - time_boot_ms * 1e-3
        best = None
        for other in self.sources.values():
            if other is src or other.last_ms < 0:
                continue
            d = abs(other.offset_s - offset)
            if d <= SHARE_S and (best is None or d < best[0]):
                best = (d, other.offset_s)
        self._anchored = True
        return offset if best is None else best[1]

    def _advance(self, wall_s: float) -> None:
        """``now = max(now, min of the live mapped times)``: O(N), run only when the vehicle
        that moved was at the minimum (no other can raise it), or every ``SCAN_S`` of wall time
        (a vehicle gone stale at the minimum must not hold the clock)."""
        self._scanned_s = wall_s
        live = [
            s.mapped_s
            for s in self.sources.values()
            if s.last_ms >= 0 and wall_s - s.wall_s <= self.stale_s
        ]
        if live:
            t = min(live)
            if t > self._now:
                self._now = t
                self._wake()

    def _wake(self) -> None:
        now = self.now_s()
        w = self._waiters
        while w and (w[0][2].done() or w[0][0] - TOLERANCE_S <= now):
            _, _, fut = heapq.heappop(w)
            if not fut.done():
                fut.set_result(None)
