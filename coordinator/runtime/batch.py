"""What every agent of a process shares: the plan's derived numbers, and one ticker for all.

Derived plan numbers
--------------------
``Graph.centroid_weights()`` (reachability from every agent: about N^3 list operations, 25 ms at
N = 100) cannot run once per agent per cycle. :func:`derived` computes the weights, the parent
tree and the centred slots of both formations once per ``plan.version`` (and once per process,
not per agent); :meth:`Plan.weights` and :meth:`Plan.slots_m` read it, and
:meth:`PlanDerived.slots_m` evaluates the transition of :mod:`coordinator.runtime.plan`,
``s(t) = s_old + clip((t - t0) / T, 0, 1) (s_new - s_old)``.

One task for every hosted agent
-------------------------------
:class:`AgentGroup` runs one task that steps every registered agent once per period ``T =
1 / rate_hz``, agent i at ``t0 + phase_i + k T`` (absolute: no drift), instead of one task and one
timer per agent; agents due within ``BIN_S`` of one another are stepped in one wake-up, in index
order. Within one wake-up no agent reads another's state of the same cycle: states go out over
Zenoh and come back through the subscription, delivered by the loop between wake-ups (law B
followers use their parent's ``xi_dot`` of the previous cycle, as with one task per agent). An
agent whose step raises is dropped from the group and its :meth:`AgentGroup.fly` ends with that
error; the others fly on. A period the loop missed entirely (late by more than ``T``) is skipped
and counted in ``missed``.

Phase lock to the telemetry
---------------------------
Loop latency is measured from the newest telemetry's receive time to the setpoint; on a free
50 Hz schedule it includes the wait for the next tick, uniform in 0..20 ms. The vehicles stream
ATTITUDE and LOCAL_POSITION_NED at the same 50 Hz but each at its own phase, so every agent moves
its own phase (never its rate) to just after its vehicle's telemetry: every ``PHASE_EVERY`` cycles
it takes the median of ``lag = (t_due - t_rx) mod T`` and moves its ticks earlier by ``d = lag -
PHASE_MARGIN_S`` taken the nearest way round (``|d| <= T/2``): that one interval becomes ``T - d``
(between T/2 and 3T/2: never a doubled or a dropped cycle) and the long-run rate stays exactly
``rate_hz``. The two streams of one vehicle may arrive at different phases (ATTITUDE some
milliseconds before LOCAL_POSITION_NED): ``t_rx`` is then the later of the two, taken the short
way round the period, so that the cycle follows both.
"""

from __future__ import annotations

import asyncio
import weakref
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from coordinator.runtime.clock import Clock

if TYPE_CHECKING:
    from coordinator.runtime.plan import Plan

__all__ = [
    "BIN_S",
    "PHASE_DEADBAND_S",
    "PHASE_EVERY",
    "PHASE_MARGIN_S",
    "AgentGroup",
    "PlanDerived",
    "derived",
]

#: cycles between two phase adjustments of an agent's schedule
PHASE_EVERY = 25
#: where the cycle lands after the median telemetry arrival (s): the loop's wake-up jitter
PHASE_MARGIN_S = 0.001
#: phase errors below this (s) are left alone
PHASE_DEADBAND_S = 0.0005
#: agents due within this (s) of a wake-up are stepped in it (one wake-up per phase cluster)
BIN_S = 0.0005


@dataclass(frozen=True)
class PlanDerived:
    """Numbers of one plan version: centroid weights ``(N,)``, parent tree, slots (read-only).

    ``new_m``/``old_m`` are the two formations' slots ``(N, 2)`` centred on the weighted centroid
    (``old_m`` None without a transition running).
    """

    version: int
    weights: np.ndarray
    parent: tuple[int, ...]
    new_m: np.ndarray
    old_m: np.ndarray | None
    transition_t0_s: float
    transition_s: float

    def slots_m(self, now_s: float) -> np.ndarray:
        """The slots (N, 2) at ``now_s`` along the transition (read-only arrays)."""
        if self.old_m is None:
            return self.new_m
        a = min(1.0, max(0.0, (now_s - self.transition_t0_s) / self.transition_s))
        if a >= 1.0:
            return self.new_m
        return self.old_m + a * (self.new_m - self.old_m)

    def slots_list(self, now_s: float) -> list[list[float]]:
        """The slots as Python floats (the scalar agent step reads two of them)."""
        if self.old_m is None:
            return self._new_list
        return self.slots_m(now_s).tolist()

    def __post_init__(self) -> None:
        object.__setattr__(self, "_new_list", self.new_m.tolist())


_CACHE: dict[int, tuple[weakref.ref[Plan], PlanDerived]] = {}


def derived(plan: Plan) -> PlanDerived:
    """The :class:`PlanDerived` of ``plan`` at its current version (computed once per version)."""
    hit = _CACHE.get(id(plan))
    if hit is not None and hit[0]() is plan and hit[1].version == plan.version:
        return hit[1]
    w = np.array(plan.graph.centroid_weights(), dtype=float)
    new = np.array(plan.formation.centred(w).slots_m, dtype=float)
    old = None
    if plan.previous_formation is not None and plan.transition_s > 0.0:
        old = np.array(plan.previous_formation.centred(w).slots_m, dtype=float)
    for arr in (w, new, old):  # shared by every agent: read-only
        if arr is not None:
            arr.setflags(write=False)
    d = PlanDerived(
        plan.version,
        w,
        tuple(plan.graph.parent_tree()),
        new,
        old,
        plan.transition_t0_s,
        plan.transition_s,
    )
    key = id(plan)
    _CACHE[key] = (weakref.ref(plan, lambda _r, k=key: _CACHE.pop(k, None)), d)
    return d


@dataclass
class _Slot:
    """One agent's place in the group's schedule: ticks at ``t0 + phase + k T``."""

    agent: Any
    done: asyncio.Future[None]
    t0_s: float
    k: int = 1
    phase_s: float = 0.0
    lags: list[float] = field(default_factory=list)

    def due_s(self, period_s: float) -> float:
        return self.t0_s + self.phase_s + self.k * period_s


class AgentGroup:
    """Steps every registered agent once per period from one task (module doc).

    An agent is anything with ``index``, ``step(now_s)``, ``stats.lateness_s`` and
    ``last_t_pos_att_s`` (:class:`~coordinator.runtime.agent.Agent`). ``missed`` counts periods
    skipped because the loop was late by more than one; ``shifts`` the phase moves; ``wakeups``
    the task's timer wake-ups (one per phase cluster per period).
    """

    def __init__(self, rate_hz: float, clock: Clock, phase_lock: bool = True) -> None:
        self.rate_hz = rate_hz
        self.clock = clock
        self.phase_lock = phase_lock
        self.missed = 0
        self.shifts = 0
        self.wakeups = 0
        self._slots: dict[int, _Slot] = {}
        self._task: asyncio.Task[None] | None = None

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
        period = 1.0 / self.rate_hz
        now = self.clock.now_s()
        # join on the schedule of an agent already flying: its next tick is our first
        other = next(iter(self._slots.values()), None)
        t0 = now if other is None else other.due_s(period) - period
        self._slots[index] = _Slot(agent, done, t0)
        if self._task is None or self._task.done():
            self._task = loop.create_task(self._run())
        waiter = None
        try:
            if stop is None:
                await done
            else:
                waiter = asyncio.ensure_future(stop.wait())
                await asyncio.wait({done, waiter}, return_when=asyncio.FIRST_COMPLETED)
                if done.done():
                    done.result()
        finally:
            if waiter is not None:
                waiter.cancel()
            self._remove(index)

    def _remove(self, index: int) -> None:
        slot = self._slots.pop(index, None)
        if slot is not None and not slot.done.done():
            slot.done.cancel()
        if not self._slots and self._task is not None:
            self._task.cancel()
            self._task = None

    async def _run(self) -> None:
        clock = self.clock
        period = 1.0 / self.rate_hz
        while self._slots:
            slots = sorted(self._slots.items())
            await clock.sleep_until(min(s.due_s(period) for _, s in slots))
            self.wakeups += 1
            now = clock.now_s()
            for index, slot in slots:
                due = slot.due_s(period)
                if due > now + BIN_S or slot.done.done() or index not in self._slots:
                    continue
                if now - due > period:  # the loop was away for over a period: skip, count
                    skipped = int((now - due) / period)
                    self.missed += skipped
                    slot.k += skipped
                    due = slot.due_s(period)
                self._step(index, slot, now - due, due)
                slot.k += 1
                if self.phase_lock and slot.k % PHASE_EVERY == 0:
                    self._adjust_phase(slot)
                now = clock.now_s()

    def _step(self, index: int, slot: _Slot, lateness_s: float, due_s: float) -> None:
        agent = slot.agent
        agent.stats.lateness_s.append(lateness_s)
        try:
            agent.step(self.clock.now_s())
        except Exception as exc:  # this agent stops; the others fly on
            slot.done.set_exception(exc)
            self._remove(index)
            return
        t_pos, t_att = agent.last_t_pos_att_s
        period = 1.0 / self.rate_hz
        lp, la = (due_s - t_pos) % period, (due_s - t_att) % period
        if lp == lp and la == la:  # not NaN (no state yet)
            # the later of the two streams' arrivals (they may come at different phases)
            slot.lags.append(min(lp, la) if abs(lp - la) <= 0.5 * period else max(lp, la) - period)

    def _adjust_phase(self, slot: _Slot) -> None:
        """Move the agent's ticks to ``PHASE_MARGIN_S`` after its median telemetry arrival."""
        lags, slot.lags = slot.lags, []
        if not lags:
            return
        lags.sort()
        period = 1.0 / self.rate_hz
        err = lags[len(lags) // 2] - PHASE_MARGIN_S
        err = (err + 0.5 * period) % period - 0.5 * period  # the nearest way round
        if abs(err) > PHASE_DEADBAND_S:
            slot.phase_s -= err
            self.shifts += 1
