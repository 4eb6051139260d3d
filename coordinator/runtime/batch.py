"""One ticker for every agent of a process (:class:`AgentGroup`).

One task for every hosted agent
-------------------------------
:class:`AgentGroup` steps every registered agent once per period ``T = 1 / rate_hz``: cycle k of
agent i is due at ``t0 + phase_i + k T`` (absolute: no drift, exactly ``rate_hz`` in the long
run), and each cycle runs once, either

* on its telemetry: the link calls :meth:`AgentGroup.notify` after every datagram that carried
  attitude or position; when the cycle is open (``now >= due - EARLY_S``) and both the position
  and the attitude are newer than what the agent's last step read, the agent is stepped at the
  end of this wake-up (:func:`coordinator.link.reactor.call_after_drain`: once the UDP
  reactor has read every ready socket, so every agent whose telemetry came in the same wake-up
  is in one flush; ``call_soon`` for the other transports). The loop latency is then the
  loop's own delay, not the wait for a tick; or
* on the timer at ``due`` (telemetry late or lost: the step reads the newest state there is).
  One task holds a heap of ``(due, index, k)``; an entry whose cycle already ran on telemetry is
  dropped when it comes up. Agents due within ``BIN_S`` of a wake-up run in it.

A step that ran at ``now`` moves the agent to cycle ``k + 1`` whatever triggered it, so an agent
never runs twice in a cycle and never faster than one cycle per ``T - EARLY_S``. No agent reads
another's state of the same flush before it is published (law B followers use their parent's
``xi_dot`` as last published, as with one process per agent). An agent whose step raises is
dropped from the group and its :meth:`AgentGroup.fly` ends with that error; the others fly on. A
period the loop missed entirely (late by more than ``T``) is skipped and counted in ``missed``.

Phase lock to the telemetry
---------------------------
Vehicles stream ATTITUDE and LOCAL_POSITION_NED at 50 Hz each at its own phase, so every agent
moves its own phase (never its rate) so that its timer tick falls ``PHASE_MARGIN_S`` after its
telemetry: it starts there when its vehicle already streams, and at cycle ``PHASE_FIRST`` and
then every ``PHASE_EVERY`` cycles it takes the median of ``lag = (t_due - t_rx) mod T`` and
moves its ticks earlier by ``d = lag - PHASE_MARGIN_S`` taken the nearest way round (``|d| <=
T/2``): that one interval becomes ``T - d`` (between T/2 and 3T/2: never a doubled or a dropped
cycle) and the long-run rate stays exactly ``rate_hz``. Telemetry from ``EARLY_S -
PHASE_MARGIN_S`` before its median arrival to ``PHASE_MARGIN_S`` after it then triggers the step
itself; later telemetry misses the cycle (the timer runs it on the previous state). The two
streams of one vehicle may arrive at different phases (ATTITUDE some milliseconds before
LOCAL_POSITION_NED): ``t_rx`` is then the later of the two, taken the short way round the
period, so that the cycle follows both.
"""

from __future__ import annotations

import asyncio
import heapq
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from coordinator.link.reactor import call_after_drain
from coordinator.runtime.clock import Clock
from coordinator.runtime.plan import PlanDerived, derived

__all__ = [
    "BIN_S",
    "EARLY_S",
    "PHASE_DEADBAND_S",
    "PHASE_EVERY",
    "PHASE_FIRST",
    "PHASE_MARGIN_S",
    "AgentGroup",
    "PlanDerived",
    "derived",
]

#: cycles between two phase adjustments of an agent's schedule
PHASE_EVERY = 25
#: the cycle of the first adjustment (an agent that joined before its telemetry came locks fast)
PHASE_FIRST = 6
#: where the timer's tick lands after the median telemetry arrival (s): how late telemetry may
#: be read (a burst of datagrams waits for the loop) and still trigger its cycle; a cycle whose
#: telemetry was lost runs this long after the median, on the previous state
PHASE_MARGIN_S = 0.008
#: a cycle opens this long (s) before its tick: telemetry arriving in the window steps the agent
#: (from EARLY_S - PHASE_MARGIN_S before the median arrival to PHASE_MARGIN_S after it)
EARLY_S = 0.012
#: phase errors below this (s) are left alone
PHASE_DEADBAND_S = 0.0005
#: agents due within this (s) of a wake-up are stepped in it (one wake-up per phase cluster)
BIN_S = 0.0005


@dataclass
class _Slot:
    """One agent's place in the group's schedule: cycle k is due at ``t0 + phase + k T``.

    ``used`` are the telemetry receive times ``(t_position_s, t_attitude_s)`` its last step read;
    ``pending`` is set while a telemetry-triggered step waits for the flush.
    """

    agent: Any
    done: asyncio.Future[None]
    t0_s: float
    k: int = 1
    phase_s: float = 0.0
    lags: list[float] = field(default_factory=list)
    used: tuple[float, float] = (math.nan, math.nan)
    pending: bool = False

    def due_s(self, period_s: float) -> float:
        return self.t0_s + self.phase_s + self.k * period_s


class AgentGroup:
    """Steps every registered agent once per period from one task (module doc).

    An agent is anything with ``index``, ``step(now_s)``, ``stats.add_lateness`` and
    ``last_t_pos_att_s`` (:class:`~coordinator.runtime.agent.Agent`), and optionally ``io.times``
    and ``io.watch`` (telemetry-triggered steps). Counters: ``missed`` periods skipped because
    the loop was late by more than one; ``shifts`` phase moves; ``wakeups`` timer wake-ups;
    ``event_steps`` and ``timer_steps`` the steps triggered by telemetry and by the timer.
    """

    def __init__(
        self,
        rate_hz: float,
        clock: Clock,
        phase_lock: bool = True,
        on_telemetry: bool = True,
        margin_s: float | None = None,
    ) -> None:
        self.rate_hz = rate_hz
        self.period_s = 1.0 / rate_hz
        #: how early a cycle opens to telemetry, and the timer's margin after the median arrival
        #: (s): EARLY_S and PHASE_MARGIN_S, capped at 0.6 T and 0.4 T for fast rates. On the
        #: vehicles' time base (:mod:`coordinator.runtime.vehicleclock`) the margin is 0: the
        #: telemetry's own stamp is the tick, and the clock reaches it when the telemetry is in
        self.early_s = min(EARLY_S, 0.6 * self.period_s)
        self.margin_s = min(PHASE_MARGIN_S, 0.4 * self.period_s) if margin_s is None else margin_s
        self.clock = clock
        self.phase_lock = phase_lock
        self.on_telemetry = on_telemetry
        self.missed = 0
        self.shifts = 0
        self.wakeups = 0
        self.event_steps = 0
        self.timer_steps = 0
        self._slots: dict[int, _Slot] = {}
        self._heap: list[tuple[float, int, int]] = []  # (due, index, k); stale when k moved on
        self._pending: list[int] = []
        self._flush_scheduled = False
        self._task: asyncio.Task[None] | None = None
        #: called with the step time after each batch (the supervisor's recording on the
        #: vehicles' time base: taken at the instant the agents just read)
        self.after_batch: Callable[[float], None] | None = None

    def __len__(self) -> int:
        return len(self._slots)

    def __contains__(self, index: object) -> bool:
        return index in self._slots

    async def fly(self, agent: Any, stop: asyncio.Event | None = None) -> None:
        """Step ``agent`` once per period until ``stop`` is set or this coroutine is cancelled;
        raises what the agent's step raised."""
        index = agent.index
        if index in self._slots:
            raise RuntimeError(f"agent {index} is already flying in this group")
        loop = asyncio.get_running_loop()
        done: asyncio.Future[None] = loop.create_future()
        period = self.period_s
        now = self.clock.now_s()
        # the first tick PHASE_MARGIN_S after the vehicle's telemetry, when it already streams
        # (locked from the first cycle); else on the schedule of an agent already flying
        io = getattr(agent, "io", None)
        times = getattr(io, "times", None)
        t_pos, t_att = times() if times is not None else (math.nan, math.nan)
        other = next(iter(self._slots.values()), None)
        if t_pos == t_pos and t_att == t_att:  # the tick after the next telemetry (t_rx + T)
            # (margin 0, the vehicles' time base: the newest telemetry itself, answered at once;
            # a vehicle in step with its ground station waits for that answer)
            lead = period if self.margin_s > 0 else 0.0
            base = max(t_pos, t_att) + lead + self.margin_s
            t0 = base + max(0, math.ceil((now - base) / period)) * period - period
        else:
            t0 = now if other is None else other.due_s(period) - period
        slot = self._slots[index] = _Slot(agent, done, t0)
        due = slot.due_s(period)
        earlier = not self._heap or due < self._heap[0][0]
        heapq.heappush(self._heap, (due, index, slot.k))
        watch = getattr(io, "watch", None) if self.on_telemetry else None
        if watch is not None:
            watch(lambda: self.notify(index))
        if self._task is not None and not self._task.done() and earlier:
            self._task.cancel()  # asleep until a later tick: it would run this one late
            self._task = None
        if self._task is None or self._task.done():
            self._task = loop.create_task(self._run())
        waiter = None
        try:
            if stop is None:
                await done
            else:
                waiter = asyncio.ensure_future(stop.wait())
                either: set[asyncio.Future[Any]] = {done, waiter}
                await asyncio.wait(either, return_when=asyncio.FIRST_COMPLETED)
                if done.done():
                    done.result()
        finally:
            if waiter is not None:
                waiter.cancel()
            if watch is not None:
                watch(None)
            self._remove(index)

    def _remove(self, index: int) -> None:
        slot = self._slots.pop(index, None)
        if slot is not None and not slot.done.done():
            slot.done.cancel()
        if not self._slots and self._task is not None:
            self._task.cancel()
            self._task = None

    # -- telemetry-triggered steps ------------------------------------------------------------

    def notify(self, index: int) -> None:
        """Agent ``index``'s vehicle sent telemetry: step it at the end of this loop iteration
        if its cycle is open (``now >= due - EARLY_S``) and both its position and its attitude
        are newer than what its last step read."""
        slot = self._slots.get(index)
        if slot is None or slot.pending:
            return
        if self.clock.now_s() < slot.due_s(self.period_s) - self.early_s:
            return
        t_pos, t_att = slot.agent.io.times()
        if not (_newer(t_pos, slot.used[0]) and _newer(t_att, slot.used[1])):
            return
        slot.pending = True
        self._pending.append(index)
        if not self._flush_scheduled:
            self._flush_scheduled = True
            call_after_drain(self._flush)

    def _flush(self) -> None:
        """Step every agent whose telemetry came in during the last loop iteration."""
        self._flush_scheduled = False
        pending, self._pending = self._pending, []
        ready = []
        for index in pending:
            slot = self._slots.get(index)
            if slot is None or slot.done.done() or not slot.pending:
                continue  # gone, or the timer ran this cycle first
            slot.pending = False
            ready.append((index, slot))
        if ready:
            self.event_steps += len(ready)
            self._step_batch(ready, self.clock.now_s())

    # -- the timer ------------------------------------------------------------------------

    async def _run(self) -> None:
        clock = self.clock
        heap = self._heap
        slots = self._slots
        while slots:
            while heap and _stale(heap[0], slots):
                heapq.heappop(heap)
            if not heap:
                return
            await clock.sleep_until(heap[0][0])
            self.wakeups += 1
            now = clock.now_s()
            ready = []
            while heap and heap[0][0] <= now + BIN_S:
                entry = heapq.heappop(heap)
                if _stale(entry, slots):
                    continue
                index = entry[1]
                slot = slots[index]
                if slot.done.done():
                    continue
                slot.pending = False
                ready.append((index, slot))
            if ready:
                self.timer_steps += len(ready)
                self._step_batch(ready, now)

    def _step_batch(self, ready: list[tuple[int, _Slot]], now: float) -> None:
        """Run cycle ``slot.k`` of every ``(index, slot)`` in ``ready`` now (skipping whole
        periods the loop missed), then schedule their next. The agents' class may step them
        together (``step_many(agents, now_s)`` -> per agent True/False/the exception raised:
        :meth:`coordinator.runtime.agent.Agent.step_many`); otherwise each ``step`` runs."""
        period = self.period_s
        dues = []
        for _, slot in ready:
            due = slot.due_s(period)
            if now - due > period:  # the loop was away for over a period: skip, count
                skipped = int((now - due) / period)
                self.missed += skipped
                slot.k += skipped
                due = slot.due_s(period)
            slot.agent.stats.add_lateness(now - due)
            dues.append(due)
        agents = [slot.agent for _, slot in ready]
        many = getattr(type(agents[0]), "step_many", None)
        t_s = self.clock.now_s()
        results = many(agents, t_s) if many is not None else [_call(a, t_s) for a in agents]
        for (index, slot), due, res in zip(ready, dues, results, strict=True):
            if isinstance(res, BaseException):  # this agent stops; the others fly on
                slot.done.set_exception(res)
                self._remove(index)
                continue
            self._after_step(index, slot, due)
        if self.after_batch is not None:
            self.after_batch(t_s)

    def _after_step(self, index: int, slot: _Slot, due_s: float) -> None:
        t_pos, t_att = slot.used = slot.agent.last_t_pos_att_s
        period = self.period_s
        lp, la = (due_s - t_pos) % period, (due_s - t_att) % period
        if lp == lp and la == la:  # not NaN (no state yet)
            # the later of the two streams' arrivals (they may come at different phases)
            slot.lags.append(min(lp, la) if abs(lp - la) <= 0.5 * period else max(lp, la) - period)
        slot.k += 1
        if self.phase_lock and (slot.k % PHASE_EVERY == 0 or slot.k == PHASE_FIRST):
            self._adjust_phase(slot)
        heapq.heappush(self._heap, (slot.due_s(period), index, slot.k))

    def _adjust_phase(self, slot: _Slot) -> None:
        """Move the agent's ticks to ``PHASE_MARGIN_S`` after its median telemetry arrival."""
        lags, slot.lags = slot.lags, []
        if not lags:
            return
        lags.sort()
        period = self.period_s
        err = lags[len(lags) // 2] - self.margin_s
        err = (err + 0.5 * period) % period - 0.5 * period  # the nearest way round
        if abs(err) > PHASE_DEADBAND_S:
            slot.phase_s -= err
            self.shifts += 1


def _call(agent: Any, now_s: float) -> bool | BaseException:
    """``agent.step(now_s)``, or the exception it raised."""
    try:
        return bool(agent.step(now_s))
    except Exception as exc:
        return exc


def _newer(t_s: float, used_s: float) -> bool:
    """``t_s`` is a receive time (not NaN) later than ``used_s`` (NaN: nothing used yet)."""
    return t_s == t_s and (used_s != used_s or t_s > used_s)


def _stale(entry: tuple[float, int, int], slots: dict[int, _Slot]) -> bool:
    """A heap entry whose agent left the group or whose cycle has already run."""
    slot = slots.get(entry[1])
    return slot is None or slot.k != entry[2]
