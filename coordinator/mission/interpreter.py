"""The step interpreter: a step list run, one step at a time, against a clock and a swarm.

The swarm is a :class:`SwarmPort`: what a step may ask of the vehicles (arm, take off, land,
disarm, a plan change, a centroid reference) and what it may read (the reference point, flags,
a wait's condition). The offline runner (:func:`coordinator.offline.fly_steps`) implements it
over the simulated dynamics and calls :meth:`Interpreter.tick` at every law tick; what each
step does is the step's own (:meth:`~coordinator.mission.steps.StepBase.begin` and
:meth:`~coordinator.mission.steps.StepBase.poll`).

Semantics, at each :meth:`~Interpreter.tick` (time ``t`` from the clock, seconds):

1. the running step is polled with ``t - t_start``; it may end (done or failed);
2. while no step runs, the next one begins; an instant one (arm, a plan change, a Form without
   transition, a Hold without duration) ends at once and the one after it begins at the same
   ``t``;
3. a failed step stops the mission (outcome ``failed``) unless it says otherwise: a wait's
   ``hold`` / ``abort`` policy stops it ``held`` / ``aborted``, its ``land`` policy lands first
   (a Land step in its place, then outcome ``landed``).

A timed step (Form's transition, Hold, MoveTo, Track) ends at the first tick with
``t - t_start >= duration_s`` (to 1e-9 s); takeoff and land end on the swarm's flags or fail
after :class:`Timeouts`. The timeline is :attr:`Interpreter.events` (every step, with the
steps not run ``skipped``) and :attr:`Interpreter.phases` (the steps that took time).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from coordinator.mission.port import Ended, SwarmPort, Timeouts
from coordinator.mission.steps import StepBase

__all__ = ["Ended", "Interpreter", "StepEvent", "SwarmPort", "Timeouts"]


@dataclass(frozen=True)
class StepEvent:
    """One step as it ran: ``index`` into the step list, times from the mission start (s),
    ``result`` ``done`` | ``failed`` | ``skipped`` and, when not done, why (one line)."""

    index: int
    label: str
    kind: str
    t_start_s: float
    t_end_s: float
    result: str
    reason: str = ""


class Interpreter:
    """Runs ``steps`` on ``port`` by ``clock`` (s); :meth:`tick` at every control tick."""

    def __init__(
        self,
        steps: Sequence[StepBase],
        port: SwarmPort,
        clock: Callable[[], float],
        *,
        labels: Sequence[str] | None = None,
        timeouts: Timeouts | None = None,
    ) -> None:
        self.steps = list(steps)
        self.port = port
        self.clock = clock
        self.labels = list(labels) if labels is not None else [s.describe() for s in self.steps]
        self.timeouts = timeouts or Timeouts()
        self.events: list[StepEvent] = []
        self.phases: list[tuple[str, float, float]] = []
        #: ``completed``, or ``failed`` / ``held`` / ``aborted`` / ``landed``
        self.outcome = "completed"
        self.stopped = False
        self._active: tuple[int, StepBase, float] | None = None
        self._next = 0
        self._after_then: str | None = None

    @property
    def active(self) -> StepBase | None:
        """The running step (None between steps)."""
        return None if self._active is None else self._active[1]

    def over(self) -> bool:
        """The mission stopped, or every step ran."""
        return self.stopped or (self._active is None and self._next >= len(self.steps))

    def tick(self) -> bool:
        """End the running step if it ended, begin the next ones; :meth:`over` afterwards."""
        now = self.clock()
        if self._active is not None:
            _, step, t0 = self._active
            ended = step.poll(self.port, now - t0, self.timeouts)
            if ended is not None:
                self._end(ended, now)
        while self._active is None and not self.stopped and self._next < len(self.steps):
            idx = self._next
            self._next += 1
            self._begin(idx, self.steps[idx], now)
        return self.over()

    def finish(self, reason: str) -> None:
        """Stop here: the running step fails for ``reason``, the rest are skipped."""
        now = self.clock()
        if self._active is not None:
            self._close("failed", reason, now)
            self.outcome = "failed"
        for j in range(self._next, len(self.steps)):
            kind = self.steps[j].kind
            self.events.append(
                StepEvent(j, self.labels[j], kind, now, now, "skipped", f"mission {self.outcome}")
            )
        self._next = len(self.steps)

    def _begin(self, idx: int, step: StepBase, now: float) -> None:
        self._active = (idx, step, now)
        ended = step.begin(self.port)
        if ended is not None:
            self._end(ended, now)

    def _end(self, ended: Ended, now: float) -> None:
        assert self._active is not None
        idx = self._active[0]
        self._close(ended.result, ended.reason, now)
        if ended.then is not None:
            self._after_then = "landed"
            self._begin(idx, ended.then, now)
        elif ended.outcome is not None:
            self.outcome, self.stopped = ended.outcome, True
        elif self._after_then is not None:
            self.outcome, self.stopped = self._after_then, True

    def _close(self, result: str, reason: str, now: float) -> None:
        assert self._active is not None
        idx, step, t0 = self._active
        self.events.append(StepEvent(idx, self.labels[idx], step.kind, t0, now, result, reason))
        if now > t0:
            self.phases.append((f"{len(self.phases) + 1} {self.labels[idx]}", t0, now))
        self._active = None
