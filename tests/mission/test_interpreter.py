"""The step interpreter's live queue on a manual clock: append while a step runs, preemption,
faults from outside, commands that take time (``port.pending``) and wall-clock timeouts.

:class:`Swarm` is a small :class:`~coordinator.mission.port.SwarmPort`: three vehicles whose
flight state changes when a command is carried out; with ``slow`` set, commands stay pending
until the test calls :meth:`Swarm.carry_out` (a networked broadcast). Two clocks, ``t`` (the
runtime's) and ``wall``, advance when the test says, so each test states at which instant
each step began and ended, and what it did to the swarm.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from coordinator.errors import FormupError
from coordinator.law import reference as ref_mod
from coordinator.mission import steps as st
from coordinator.mission.interpreter import PREEMPTED, Interpreter, Item
from coordinator.mission.port import SwarmPort, Timeouts, VehicleState

DT_S = 0.25  # the test's tick (exact in binary)


class Swarm:
    """Three vehicles, a reference, a wait condition ``value(t)``; ``log`` the commands."""

    def __init__(self, slow: bool = False) -> None:
        self.t = 0.0
        self.wall = 0.0
        self.slow = slow
        self.queued: list[tuple[str, Any]] = []
        self.log: list[tuple[float, str]] = []
        self.ids = ["1", "2", "3"]
        self.armed = [False] * 3
        self.up = [False] * 3
        self.climbs = [True] * 3
        self.arms = [True] * 3
        self.refs: list[tuple[float, ref_mod.Reference]] = [(0.0, ref_mod.Constant((0.0, 0.0)))]
        self.value = lambda t: math.inf
        self.refuse: dict[str, str] = {}

    # -- SwarmPort
    def reference_point(self) -> np.ndarray:
        t0, ref = self.refs[-1]
        return np.asarray(ref.sample(self.t - t0).pos_m, dtype=float)

    def set_reference(self, reference: ref_mod.Reference) -> None:
        self.refs.append((self.t, reference))

    def _command(self, name: str, arg: Any = None) -> None:
        if name in self.refuse:
            raise FormupError(self.refuse[name])
        self.queued.append((name, arg))
        if not self.slow:
            self.carry_out()

    def apply(self, step: st.StepBase) -> None:
        self._command(step.kind, step)

    def arm(self) -> None:
        self._command("arm")

    def disarm(self) -> None:
        self._command("disarm")

    def takeoff(self, altitude_m: float) -> None:
        self._command("takeoff", altitude_m)

    def land(self) -> None:
        self._command("land")

    def pending(self) -> bool:
        return bool(self.queued)

    def vehicles_not(self, state: VehicleState) -> list[str]:
        ok = {
            "armed": self.armed,
            "at_altitude": self.up,
            "landed": [not u for u in self.up],
            "disarmed": [not a for a in self.armed],
        }[state]
        return [i for i, good in zip(self.ids, ok, strict=True) if not good]

    def condition_value(self, condition: str) -> float:
        return self.value(self.t)

    # -- the test's hands
    def carry_out(self) -> None:
        """The queued commands take effect (a broadcast returned)."""
        for name, _ in self.queued:
            self.log.append((self.t, name))
            if name == "arm":
                self.armed = list(self.arms)
            elif name == "takeoff":
                self.up = [a and c for a, c in zip(self.armed, self.climbs, strict=True)]
            elif name == "land":
                self.up = [False] * 3
            elif name == "disarm":
                self.armed = [False] * 3
        self.queued.clear()


class Run:
    def __init__(self, steps: list[st.StepBase] = (), slow: bool = False) -> None:  # type: ignore[assignment]
        self.swarm = Swarm(slow)
        self.seen: list[tuple[float, str, str, str]] = []  # (t, what, label, reason)
        port: SwarmPort = self.swarm
        self.interp = Interpreter(
            list(steps), port, lambda: self.swarm.t, wall=lambda: self.swarm.wall,
            timeouts=Timeouts(arm_s=2.0, takeoff_s=3.0, land_s=4.0, disarm_s=1.0),
            listener=self.heard,
        )  # fmt: skip

    def heard(self, what: str, item: Item) -> None:
        self.seen.append((self.swarm.t, what, item.label, item.reason))

    def until(self, t_s: float, wall_too: bool = True) -> None:
        """Tick at every DT_S up to ``t_s`` (the wall clock advancing alongside, or not)."""
        self.interp.tick()
        while self.swarm.t < t_s - 1e-12:
            self.swarm.t += DT_S
            if wall_too:
                self.swarm.wall += DT_S
            self.interp.tick()

    def of(self, label: str) -> list[tuple[float, str, str]]:
        return [(t, what, why) for t, what, lab, why in self.seen if lab == label]


# -- the queue --------------------------------------------------------------------------------


def test_a_step_appended_while_another_runs_waits_its_turn() -> None:
    r = Run([st.Hold(2.0, "a")])
    r.until(1.0)
    r.interp.append(st.MoveTo((4.0, 0.0), 1.5, "b"))
    r.interp.append(st.Hold(None, "c"))
    assert [i.label for i in r.interp.pending] == ["b", "c"]
    r.until(5.0)
    assert r.of("a") == [(0.0, "running", ""), (2.0, "done", "")]
    assert r.of("b") == [(2.0, "running", ""), (3.5, "done", "")]
    assert r.of("c") == [(3.5, "running", ""), (3.5, "done", "")]  # instant: the same tick
    assert np.allclose(r.swarm.reference_point(), [4.0, 0.0])
    assert r.interp.over() and r.interp.outcome == "completed"
    assert [(e.label, e.t_start_s, e.t_end_s, e.result) for e in r.interp.events] == [
        ("a", 0.0, 2.0, "done"), ("b", 2.0, 3.5, "done"), ("c", 3.5, 3.5, "done")
    ]  # fmt: skip
    assert r.interp.deadline_s() is None


def test_a_step_appended_after_the_queue_ran_dry_starts_at_the_next_tick() -> None:
    r = Run([st.Hold(1.0, "a")])
    r.until(3.0)
    assert r.interp.over()
    r.interp.append(st.Hold(1.0, "b"))
    r.until(5.0)
    assert r.of("b") == [(3.0, "running", ""), (4.0, "done", "")]


# -- preemption -------------------------------------------------------------------------------


def test_preempt_ends_the_running_step_drops_the_queue_and_runs_next() -> None:
    r = Run([st.MoveTo((8.0, 0.0), 8.0, "move"), st.Hold(1.0, "later"), st.Land(label="land")])
    r.until(4.0)
    r.interp.preempt(st.Hold(None, "hold"))
    assert r.of("move")[-1] == (4.0, "failed", PREEMPTED)
    assert r.of("later") == [(4.0, "skipped", PREEMPTED)] and r.of("land")[-1][1] == "skipped"
    assert r.interp.active is None and [i.label for i in r.interp.pending] == ["hold"]
    r.until(5.0)
    assert r.of("hold") == [(4.0, "running", ""), (4.0, "done", "")]
    # no policy, no mission failure: the hold froze the ramp where it was (its midpoint)
    assert r.interp.outcome == "completed" and r.swarm.log == []
    assert np.allclose(r.swarm.reference_point(), [4.0, 0.0])
    assert [(e.label, e.result) for e in r.interp.events] == [
        ("move", "failed"), ("later", "skipped"), ("land", "skipped"), ("hold", "done")
    ]  # fmt: skip


# -- faults from outside ----------------------------------------------------------------------


def test_a_fault_fails_the_running_step_at_the_next_tick_under_its_policy() -> None:
    r = Run([st.MoveTo((8.0, 0.0), 8.0, "move"), st.Hold(1.0, "later")])
    assert not r.interp.fault("too early")  # nothing runs yet
    r.until(2.0)
    assert r.interp.fault("vehicle 2 left OFFBOARD")
    assert r.interp.fault("a second one")  # kept: the first reason
    assert r.of("move") == [(0.0, "running", "")]  # not before the tick
    r.interp.tick()
    assert r.of("move")[-1] == (2.0, "failed", "vehicle 2 left OFFBOARD")
    assert r.of("later") == [(2.0, "skipped", "not run: step 'move' failed")]
    # a move's policy is hold: the reference frozen at the fault's instant (ramp at 1/16 way)
    assert r.swarm.refs[-1][0] == 2.0 and isinstance(r.swarm.refs[-1][1], ref_mod.Constant)
    assert r.interp.outcome == "failed" and r.interp.over() and not r.interp.fault("again")


def test_a_preempt_in_the_same_instant_as_a_fault_wins() -> None:
    r = Run([st.MoveTo((8.0, 0.0), 8.0, "move")])
    r.until(2.0)
    assert r.interp.fault("vehicle 3 left the law")
    r.interp.preempt(st.Land(label="land"))
    r.until(3.0)
    assert r.of("move")[-1] == (2.0, "failed", PREEMPTED)
    assert r.of("land") == [(2.0, "running", ""), (2.25, "done", "")]  # never up: the next poll
    assert r.interp.outcome == "completed"


def test_a_fault_during_a_flight_step_lands_and_the_item_fails_once_landed() -> None:
    r = Run([st.Arm(label="arm"), st.Takeoff(5.0, "takeoff"), st.Hold(30.0, "hold")], slow=True)
    r.until(0.5)
    assert r.of("arm") == [(0.0, "running", "")]  # its broadcast has not returned
    r.swarm.carry_out()
    r.until(1.0)
    assert r.of("arm") == [(0.0, "running", ""), (0.5, "done", "")]  # polled once settled
    r.swarm.carry_out()
    r.until(2.0)
    assert r.of("takeoff")[-1] == (1.0, "done", "") and r.of("hold")[0] == (1.0, "running", "")
    assert r.interp.fault("vehicle 1: failsafe")
    r.until(3.0)
    # the hold's own policy is hold: no land
    assert r.of("hold")[-1] == (2.0, "failed", "vehicle 1: failsafe")
    assert [c for _, c in r.swarm.log] == ["arm", "takeoff"]
    r.interp.append(st.Takeoff(5.0, "again"))  # steps after a failure still run
    r.swarm.climbs[1] = False
    r.until(3.5)
    r.swarm.carry_out()
    r.until(4.0)
    assert r.of("again") == [(3.0, "running", "")]  # vehicle 2 is not up: it waits
    assert r.interp.fault("vehicle 2: failsafe")
    r.until(5.0)
    # a takeoff's policy is land: a land runs in its place; the item ends once it is down
    assert r.of("again")[-1] == (4.0, "policy", "vehicle 2: failsafe")
    assert r.interp.active is not None and r.interp.active.describe() == "land (policy)"
    assert not r.interp.fault("during the policy")  # the policy's land is not failed from outside
    r.swarm.carry_out()
    r.until(6.0)
    assert r.of("again")[-1] == (5.0, "failed", "vehicle 2: failsafe")
    assert [(e.label, e.t_start_s, e.t_end_s) for e in r.interp.events][-2:] == [
        ("again", 3.0, 4.0), ("land (policy)", 4.0, 5.0)
    ]  # fmt: skip
    assert [c for _, c in r.swarm.log] == ["arm", "takeoff", "takeoff", "land"]
    assert r.interp.outcome == "failed"


# -- commands that take time, clocks ----------------------------------------------------------


def test_a_timed_step_counts_its_duration_from_when_its_command_was_carried_out() -> None:
    r = Run([st.Form("line", 2.0, transition_s=1.0, label="form"), st.Hold(None, "next")], True)
    r.until(1.5)
    assert r.of("form") == [(0.0, "running", "")] and r.interp.deadline_s() is None
    r.swarm.carry_out()
    r.until(1.75)
    assert r.interp.deadline_s() == 2.5  # settled at the 1.5 s tick, plus the transition
    r.until(4.0)
    assert r.of("form")[-1] == (2.5, "done", "") and r.of("next")[0] == (2.5, "running", "")


def test_an_arm_times_out_on_the_wall_clock_while_the_runtime_clock_stalls() -> None:
    r = Run([st.Arm(label="arm")])
    r.swarm.arms[2] = False
    r.interp.tick()
    for _ in range(7):  # the vehicles' clock stalled: only the wall clock moves
        r.swarm.wall += DT_S
        r.interp.tick()
    assert r.of("arm") == [(0.0, "running", "")]  # 1.75 s of wall
    r.swarm.wall += DT_S
    r.interp.tick()
    why = "vehicle 3 not armed within 2 s"
    assert r.of("arm")[1:] == [(0.0, "policy", why)]  # 2 s of wall: failed, land
    r.swarm.wall += DT_S
    r.interp.tick()
    assert r.of("arm")[-1] == (0.0, "failed", why) and r.swarm.t == 0.0
    assert r.interp.outcome == "failed" and [c for _, c in r.swarm.log] == ["arm", "land"]


def test_a_wait_times_out_on_the_runtime_clock_not_the_wall() -> None:
    r = Run([st.WaitUntil("formation_below", 0.3, 2.0, "abort", "wait"), st.Hold(1.0, "h")])
    r.interp.tick()
    for _ in range(20):
        r.swarm.wall += DT_S
        r.interp.tick()
    assert r.of("wait") == [(0.0, "running", "")]  # 5 s of wall, no time of the mission
    r.until(3.0, wall_too=False)
    assert r.of("wait")[-1] == (2.0, "failed", "formation_below < 0.3 m: not within 2 s")
    assert r.of("h") == [(2.0, "skipped", "mission aborted")]
    assert r.interp.outcome == "aborted"


def test_a_command_the_swarm_refuses_fails_the_step_with_its_reason() -> None:
    r = Run([st.Topology("cycle", label="topo"), st.Hold(1.0, "h")])
    r.swarm.refuse["topology"] = "vehicle 2: topology: not connected"
    r.until(1.0)
    assert r.of("topo")[-1] == (0.0, "failed", "vehicle 2: topology: not connected")
    assert r.of("h") == [(0.0, "skipped", "not run: step 'topo' failed")]


def test_a_land_that_fails_on_its_own_is_not_repeated_one_failed_from_outside_is() -> None:
    r = Run([st.Land(label="land")], slow=True)
    r.swarm.up = [True] * 3
    r.until(0.5)
    r.interp.fail("vehicle 1: land: COMMAND_LONG denied")  # its broadcast raised
    assert r.of("land")[-1] == (0.5, "failed", "vehicle 1: land: COMMAND_LONG denied")
    assert r.interp.active is None  # no second land
    r.swarm.queued.clear()  # (the executor drops what an ended step asked for)
    r.interp.append(st.Land(label="again"))
    r.until(1.0)
    assert r.interp.fault("vehicle 2: left the law")
    r.until(1.5)
    assert r.of("again")[-1] == (1.0, "policy", "vehicle 2: left the law")
    assert r.interp.active is not None and r.interp.active.describe() == "land (policy)"
    r.swarm.carry_out()
    r.until(2.0)
    assert r.of("again")[-1] == (1.5, "failed", "vehicle 2: left the law")
    assert [e.label for e in r.interp.events] == ["land", "again", "land (policy)"]
    assert r.swarm.up == [False] * 3


@pytest.mark.parametrize("policy", ["hold", "land", "abort"])
def test_a_wait_policy_sets_the_outcome(policy: str) -> None:
    r = Run([st.WaitUntil("centroid_within", 0.1, 1.0, policy, "w"), st.Hold(1.0, "h")])
    r.until(3.0)
    assert r.interp.outcome == {"hold": "held", "land": "landed", "abort": "aborted"}[policy]
    landed = [e.label for e in r.interp.events if e.label == "land (policy)"]
    assert landed == (["land (policy)"] if policy == "land" else [])
