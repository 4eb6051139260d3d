"""The step executor (coordinator.runtime.executor) on a manual clock, in a few seconds.

The real :class:`Executor` runs against :class:`ManualSwarm`, a small implementation of its whole
contract, :class:`~coordinator.runtime.port.SwarmPort`: three vehicles that arm ``ARM_S`` after
the ``arm`` command, reach altitude with the law on ``CLIMB_S`` after ``takeoff`` and touch down
``LAND_S`` after ``land``, all on one :class:`ManualClock` (runtime and wall clock alike). Every
reply is stamped with the clock, so the tests assert when each step ran, in what order, with what
reply, and what the swarm was told to do:

* queue: steps run one at a time, first in first out; ``accepted`` carries the queue position;
  every step's running/done instants follow from the durations (arm 1 s, takeoff 4 s, hold 2 s,
  move 3 s, form transition 1.5 s, land 6 s), and the mission clock starts at the takeoff's end;
* preemption: an operator's hold (or land) cancels the running step (``failed: preempted``), drops
  the queue (each ``failed: preempted``) and runs at once; the hold freezes the reference where
  the running move had brought it; the coordinator's own hold (``preempt=False``) queues;
* replies: ``rejected`` for an invalid step (the field named) and for one the swarm refuses
  (``check_step``), nothing queued; ``failed`` with the reason of the step that failed;
* wait steps: done once the condition holds (at the poll after it does); on timeout each policy
  (hold freezes the reference and stays up, land lands every vehicle, abort drops the queue as
  ``mission aborted`` and holds), and no later step reports done;
* a failed step's policy: a takeoff that a vehicle does not complete times out naming the vehicle
  and lands the swarm (a step whose policy lands replies ``failed`` once the swarm is down); a
  plan change the swarm raises on holds; the failure is kept (:class:`MissionFailed`, exit
  status 4) and later steps are ``failed: not run``;
* a fault from outside (a vehicle leaving the law's mode on its own) fails the running step with
  its reason under the step's policy.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from coordinator.bus.codec import StateFlags
from coordinator.errors import EXIT_MISSION, FormupError, MissionFailed, exit_code
from coordinator.law import reference as ref_mod
from coordinator.runtime.clock import ManualClock, sleep_for
from coordinator.runtime.executor import Executor
from coordinator.runtime.port import CoordinatorPort, Reference

ARM_S = 1.0
CLIMB_S = 4.0
LAND_S = 6.0
DT_S = 1.0 / 64  # the test's clock step (exact in binary: instants on the grid are exact)
POLL_S = 0.05  # the executor's polling period of a condition


@dataclass
class Reply:
    t_s: float
    state: str
    command_id: str
    detail: str
    data: dict[str, Any]


@dataclass
class Vehicle:
    """One vehicle's flight state, as the executor learns it through flags."""

    armed: bool = False
    offboard: bool = False
    landed: bool = True
    arms: bool = True  # False: never shows ARMED
    climbs: bool = True  # False: never reaches altitude with the law on


class ManualSwarm:
    """A :class:`SwarmPort` over a manual clock: vehicles that arm, climb and land in fixed
    times; a reference the executor sets; a wait condition given as a function of time."""

    def __init__(self, clock: ManualClock, n: int = 3, hosted: set[int] | None = None) -> None:
        self.ids = [str(k + 1) for k in range(n)]
        self.clock = clock
        self.wall = clock
        self.failure: MissionFailed | None = None
        self.vehicles = [Vehicle() for _ in self.ids]
        self.hosted = set(range(n)) if hosted is None else hosted
        self.replies: list[Reply] = []
        self.lines: list[str] = []
        self.applied: list[tuple[float, str, dict[str, Any]]] = []
        self.references: list[tuple[float, Reference]] = [(0.0, ref_mod.Constant((0.0, 0.0)))]
        self.mission_t0_s: float | None = None
        #: the value a wait step measures, as a function of the clock's time (m)
        self.condition: Callable[[float], float] = lambda t: math.inf
        #: step kind -> reason: check_step refuses those
        self.refuse: dict[str, str] = {}
        #: command -> reason: apply raises FormupError for those
        self.apply_fails: dict[str, str] = {}

    # -- log and replies --
    def say(self, line: str) -> None:
        self.lines.append(line)

    def reply(
        self, state: str, command_id: str, detail: str, data: Mapping[str, Any] | None = None
    ) -> None:
        self.replies.append(Reply(self.clock.now_s(), state, command_id, detail, dict(data or {})))

    def check_step(self, step: Any) -> None:
        if step.kind in self.refuse:
            raise FormupError(self.refuse[step.kind])

    # -- mission clock --
    def mission_time_s(self) -> float:
        t0 = self.mission_t0_s
        return math.nan if t0 is None else self.clock.now_s() - t0

    def start_mission_clock(self) -> None:
        if self.mission_t0_s is None:
            self.mission_t0_s = self.clock.now_s()

    # -- acting --
    async def apply(self, command: str, args: Mapping[str, Any]) -> None:
        self.applied.append((self.clock.now_s(), command, dict(args)))
        if command in self.apply_fails:
            raise FormupError(self.apply_fails[command])
        if command == "arm":
            await sleep_for(self.clock, ARM_S)
            for v in self.vehicles:
                v.armed = v.armed or v.arms
        elif command == "takeoff":
            await sleep_for(self.clock, CLIMB_S)
            for v in self.vehicles:
                if v.armed and v.climbs:
                    v.offboard, v.landed = True, False
        elif command == "land":
            for v in self.vehicles:
                v.offboard = False
            asyncio.get_running_loop().create_task(self._touch_down())
        elif command == "disarm":
            for v in self.vehicles:
                v.armed = False

    async def _touch_down(self) -> None:
        await sleep_for(self.clock, LAND_S)
        for v in self.vehicles:
            v.landed, v.armed = True, False

    # -- flags --
    def flags_of(self, index: int) -> int | None:
        v = self.vehicles[index]
        f = 0
        f |= StateFlags.ARMED if v.armed else 0
        f |= StateFlags.OFFBOARD if v.offboard else 0
        f |= StateFlags.LANDED if v.landed else 0
        return f

    def all_flag(self, name: str) -> bool:
        return all((self.flags_of(k) or 0) & StateFlags[name] for k in range(len(self.ids)))

    def any_flag(self, name: str) -> bool:
        return any((self.flags_of(k) or 0) & StateFlags[name] for k in range(len(self.ids)))

    def all_landed(self) -> bool:
        return self.all_flag("LANDED") or not self.any_flag("ARMED")

    def index_of(self, vehicle: int | str) -> int:
        if str(vehicle) not in self.ids:
            raise FormupError(f"no vehicle {vehicle} in this swarm (have {self.ids})")
        return self.ids.index(str(vehicle))

    def hosted_indices(self) -> set[int]:
        return set(self.hosted)

    def condition_value(self, condition: str) -> float:
        return self.condition(self.clock.now_s())

    # -- reference --
    def reference_point(self) -> np.ndarray:
        t_set, ref = self.references[-1]
        return np.asarray(ref.sample(self.clock.now_s() - t_set).pos_m, dtype=float)

    def set_reference(self, reference: Reference) -> None:
        self.references.append((self.clock.now_s(), reference))

    # -- for the assertions --
    def of(self, command_id: str) -> list[tuple[str, float]]:
        """The replies to ``command_id``: (state, time) in order."""
        return [(r.state, r.t_s) for r in self.replies if r.command_id == command_id]

    def reply_of(self, command_id: str, state: str) -> Reply:
        return next(r for r in self.replies if r.command_id == command_id and r.state == state)


def _port(swarm: ManualSwarm) -> CoordinatorPort:
    return swarm  # the type checker proves ManualSwarm is a CoordinatorPort


class Run:
    """The executor's loop on ``swarm``'s manual clock, advanced by the test."""

    def __init__(self, n: int = 3, hosted: set[int] | None = None) -> None:
        self.clock = ManualClock()
        self.swarm = ManualSwarm(self.clock, n, hosted)
        self.ex = Executor(_port(self.swarm))
        self.task: asyncio.Task[None] | None = None

    def submit(self, command: str, args: Mapping[str, Any] | None = None, cid: str = "",
               preempt: bool = False) -> bool:  # fmt: skip
        return self.ex.submit(command, dict(args or {}), cid or command, "test", preempt)

    async def until(self, t_s: float) -> None:
        """Advance the clock to ``t_s`` in DT_S steps, letting every task run between steps."""
        if self.task is None:
            self.task = asyncio.create_task(self.ex.run())
        await _settle()
        while self.clock.now_s() < t_s - 1e-12:
            self.clock.advance(DT_S)
            await _settle()

    async def close(self) -> None:
        if self.task is not None:
            self.task.cancel()
            with pytest.raises(asyncio.CancelledError):
                await self.task


async def _settle(rounds: int = 12) -> None:
    for _ in range(rounds):
        await asyncio.sleep(0)


def _near(t: float, expected: float, late_s: float = 0.0) -> bool:
    """``t`` is ``expected``, or at most ``late_s`` (a poll period) plus one clock step after."""
    return expected - 1e-9 <= t <= expected + late_s + DT_S + 1e-9


# -- the queue --------------------------------------------------------------------------------


async def test_steps_run_one_at_a_time_in_order_with_their_durations() -> None:
    r = Run()
    plan: list[tuple[str, dict[str, Any]]] = [
        ("arm", {}), ("takeoff", {"altitude_m": 5.0}), ("hold", {"duration_s": 2.0}),
        ("move", {"point_m": [3.0, 4.0], "duration_s": 3.0}),
        ("form", {"shape": "line", "size_m": 2.0, "transition_s": 1.5}), ("land", {}),
    ]  # fmt: skip
    for k, (command, args) in enumerate(plan):
        assert r.submit(command, args, cid=f"s{k}")
    # accepted in order, each with its queue position
    accepted = [x for x in r.swarm.replies if x.state == "accepted"]
    assert [x.command_id for x in accepted] == [f"s{k}" for k in range(6)]
    assert [x.data["queue"] for x in accepted] == [1, 2, 3, 4, 5, 6]
    await r.until(30.0)

    run = {x.command_id: x.t_s for x in r.swarm.replies if x.state == "running"}
    done = {x.command_id: x.t_s for x in r.swarm.replies if x.state == "done"}
    assert sorted(run, key=run.__getitem__) == [f"s{k}" for k in range(6)]
    assert set(done) == set(run)  # every step done, none failed
    assert not [x for x in r.swarm.replies if x.state == "failed"]
    # each starts when the one before it ends (one at a time)
    for k in range(1, 6):
        assert run[f"s{k}"] == done[f"s{k - 1}"]
    assert _near(done["s0"], ARM_S, POLL_S)  # arm: ARM_S, then the flags are polled
    assert _near(done["s1"] - run["s1"], CLIMB_S, POLL_S)
    assert done["s2"] - run["s2"] == pytest.approx(2.0, abs=DT_S)
    assert done["s3"] - run["s3"] == pytest.approx(3.0, abs=DT_S)
    assert done["s4"] - run["s4"] == pytest.approx(1.5, abs=DT_S)
    assert _near(done["s5"] - run["s5"], LAND_S, POLL_S)
    # the mission clock started at the takeoff's end; the timeline is on it
    assert r.swarm.mission_t0_s == done["s1"]
    labels = [(lab, res) for lab, _, _, res in r.ex.timeline]
    assert labels == [(c, "done") for c, _ in plan]
    hold = r.ex.timeline[2]
    assert hold[1] == pytest.approx(0.0, abs=DT_S) and hold[2] == pytest.approx(2.0, abs=DT_S)
    # the swarm was told, in order, with the steps' arguments
    assert [c for _, c, _ in r.swarm.applied] == ["arm", "takeoff", "form", "land"]
    assert r.swarm.applied[1][2] == {"altitude_m": 5.0}
    # the move's ramp ended at its point; nothing failed
    assert np.allclose(r.swarm.reference_point(), [3.0, 4.0])
    assert r.swarm.failure is None and r.ex.idle()
    assert all(v.landed and not v.armed for v in r.swarm.vehicles)
    await r.close()


async def test_a_step_sent_while_another_runs_waits_its_turn() -> None:
    r = Run()
    r.submit("hold", {"duration_s": 5.0}, cid="a")
    await r.until(1.0)
    r.submit("hold", {"duration_s": 2.0}, cid="b")  # an operator's hold with a duration
    r.submit("topology", {"kind": "cycle"}, cid="c", preempt=True)  # not a preempting command
    await r.until(10.0)
    assert r.swarm.of("a") == [("accepted", 0.0), ("running", 0.0), ("done", 5.0)]
    assert r.swarm.reply_of("b", "accepted").data["queue"] == 1
    assert r.swarm.reply_of("c", "accepted").data["queue"] == 2
    assert r.swarm.of("b")[1:] == [("running", 5.0), ("done", 7.0)]
    assert r.swarm.of("c")[1:] == [("running", 7.0), ("done", 7.0)]
    assert r.swarm.applied == [(7.0, "topology", {"kind": "cycle"})]
    await r.close()


# -- preemption -------------------------------------------------------------------------------


async def test_an_operators_hold_preempts_the_move_and_drops_the_queue() -> None:
    r = Run()
    r.submit("move", {"point_m": [10.0, -4.0], "duration_s": 10.0}, cid="move")
    r.submit("form", {"shape": "line", "size_m": 3.0}, cid="form")
    r.submit("land", {}, cid="land")
    await r.until(5.0)  # halfway through the move (the quintic ramp is at half its way)
    assert r.submit("hold", {}, cid="hold", preempt=True)
    await r.until(8.0)
    assert r.swarm.of("move") == [("accepted", 0.0), ("running", 0.0), ("failed", 5.0)]
    assert r.swarm.reply_of("move", "failed").detail == "preempted"
    for cid in ("form", "land"):  # dropped from the queue, never run
        assert r.swarm.of(cid) == [("accepted", 0.0), ("failed", 5.0)]
        assert r.swarm.reply_of(cid, "failed").detail == "preempted"
    assert r.swarm.of("hold") == [("accepted", 5.0), ("running", 5.0), ("done", 5.0)]
    assert r.swarm.reply_of("hold", "accepted").data["queue"] == 1
    # frozen where the move was at t = 5 s, and still there at 8 s
    t_hold, held = r.swarm.references[-1]
    assert t_hold == 5.0 and isinstance(held, ref_mod.Constant)
    assert np.allclose(r.swarm.reference_point(), [5.0, -2.0])
    assert r.swarm.applied == []  # neither the form nor the land reached the swarm
    timeline = [(lab, res) for lab, _, _, res in r.ex.timeline]
    assert timeline == [("move", "failed: preempted"), ("hold", "done")]
    assert r.swarm.failure is None  # a preempted step is not a mission failure
    await r.close()


async def test_a_step_running_when_the_executor_stops_keeps_its_phase_in_the_timeline() -> None:
    """Ctrl-C or the dashboard's q cancel the executor mid-step: the step's phase, up to then,
    stays in the timeline (the per-phase figures are computed from it)."""
    r = Run()
    r.submit("arm", cid="arm")
    r.submit("takeoff", {"altitude_m": 5.0}, cid="takeoff")
    r.submit("hold", {"duration_s": 2.0}, cid="hold")
    r.submit("move", {"point_m": [4.0, 0.0], "duration_s": 100.0}, cid="move")
    await r.until(30.0)
    t_move = r.swarm.reply_of("move", "running").t_s - r.swarm.mission_t0_s
    await r.close()
    assert [(lab, res) for lab, _, _, res in r.ex.timeline] == [
        ("arm", "done"), ("takeoff", "done"), ("hold", "done"), ("move", "failed: stopped")
    ]  # fmt: skip
    _, t0, t1, _ = r.ex.timeline[3]
    assert t0 == pytest.approx(t_move, abs=1e-9)
    assert t1 == pytest.approx(30.0 - r.swarm.mission_t0_s, abs=DT_S)  # up to the stop
    assert 0.0 < t1 - t0 < 100.0


async def test_an_operators_land_preempts_the_wait_and_lands() -> None:
    r = Run()
    r.submit("arm", cid="arm")
    r.submit("takeoff", {"altitude_m": 4.0}, cid="takeoff")
    r.submit("wait", {"condition": "formation_below", "value_m": 0.5, "timeout_s": 60.0}, "wait")
    r.submit("hold", {"duration_s": 30.0}, cid="later")
    await r.until(10.0)
    assert r.swarm.of("wait")[1][0] == "running"
    r.submit("land", cid="land", preempt=True)
    await r.until(20.0)
    assert r.swarm.of("wait")[-1] == ("failed", 10.0)
    assert r.swarm.of("later") == [("accepted", 0.0), ("failed", 10.0)]
    assert r.swarm.of("land")[1] == ("running", 10.0)
    state, t_done = r.swarm.of("land")[-1]
    assert state == "done" and _near(t_done, 10.0 + LAND_S, POLL_S)
    assert [c for _, c, _ in r.swarm.applied] == ["arm", "takeoff", "land"]
    assert all(v.landed and not v.armed for v in r.swarm.vehicles)
    await r.close()


async def test_the_coordinators_own_hold_queues_behind_the_running_step() -> None:
    r = Run()
    r.submit("move", {"point_m": [2.0, 0.0], "duration_s": 4.0}, cid="move")
    await r.until(1.0)
    r.submit("hold", {"duration_s": 1.0}, cid="hold", preempt=False)
    await r.until(6.0)
    assert r.swarm.of("move")[-1] == ("done", 4.0)
    assert r.swarm.of("hold")[1:] == [("running", 4.0), ("done", 5.0)]
    assert np.allclose(r.swarm.reference_point(), [2.0, 0.0])
    await r.close()


# -- replies ----------------------------------------------------------------------------------


async def test_invalid_and_refused_steps_are_rejected_with_the_reason_and_not_queued() -> None:
    r = Run()
    assert not r.submit("move", {"point_m": [1.0, 2.0]}, cid="bad")  # no duration_s
    assert not r.submit("jump", {}, cid="unknown")
    assert not r.submit("form", {"shape": "line", "size_m": -1.0}, cid="negative")
    r.swarm.refuse["move"] = "move: point_m (90, 0) is outside the fence"
    assert not r.submit("move", {"point_m": [90.0, 0.0], "duration_s": 5.0}, cid="fence")
    assert r.swarm.of("bad") == [("rejected", 0.0)]
    assert "duration_s" in r.swarm.reply_of("bad", "rejected").detail
    assert "unknown step 'jump'" in r.swarm.reply_of("unknown", "rejected").detail
    assert "size_m" in r.swarm.reply_of("negative", "rejected").detail
    assert r.swarm.reply_of("fence", "rejected").detail == (
        "move: point_m (90, 0) is outside the fence"
    )
    assert len(r.ex.queue) == 0 and r.ex.idle()
    await r.until(2.0)
    assert len(r.swarm.replies) == 4 and r.swarm.applied == []
    await r.close()


async def test_a_leader_not_hosted_by_the_coordinator_fails_the_step_with_the_reason() -> None:
    r = Run(hosted={0, 1})
    r.submit("leader", {"vehicle": 3}, cid="leader")
    r.submit("hold", {"duration_s": 1.0}, cid="after")
    await r.until(2.0)
    failed = r.swarm.reply_of("leader", "failed")
    assert failed.detail == "vehicle 3 is not hosted by the coordinator process"
    assert r.swarm.reply_of("after", "failed").detail == "not run: step 'leader' failed"
    assert "done" not in [s for s, _ in r.swarm.of("after")]
    assert r.swarm.failure is not None and r.swarm.failure.policy == "hold"
    assert r.swarm.applied == []
    await r.close()


# -- wait steps and their policies ------------------------------------------------------------


def _wait(policy: str, timeout_s: float = 5.0) -> dict[str, Any]:
    return {"condition": "formation_below", "value_m": 0.3, "timeout_s": timeout_s,
            "policy": policy}  # fmt: skip


async def test_a_wait_is_done_at_the_first_poll_after_its_condition_holds() -> None:
    r = Run()
    r.swarm.condition = lambda t: 2.0 - 0.5 * t  # below 0.3 m after t = 3.4 s
    r.submit("wait", _wait("hold", 10.0), cid="wait")
    r.submit("hold", {"duration_s": 1.0}, cid="next")
    await r.until(6.0)
    state, t = r.swarm.of("wait")[-1]
    assert state == "done" and _near(t, 3.4, POLL_S)
    assert r.swarm.of("next")[1:] == [("running", t), ("done", t + 1.0)]
    assert r.swarm.failure is None
    await r.close()


async def test_a_wait_that_never_holds_under_hold_freezes_the_reference_and_stays_up() -> None:
    r = Run()
    r.submit("arm")
    r.submit("takeoff", {"altitude_m": 5.0})
    r.submit("move", {"point_m": [4.0, 0.0], "duration_s": 2.0}, cid="move")
    r.submit("wait", _wait("hold"), cid="wait")
    r.submit("hold", {"duration_s": 3.0}, cid="after")
    r.submit("land", cid="land")
    await r.until(30.0)
    t_wait = r.swarm.reply_of("wait", "running").t_s
    failed = r.swarm.reply_of("wait", "failed")
    assert _near(failed.t_s - t_wait, 5.0, POLL_S)
    assert failed.detail == "formation_below < 0.3 m: not within 5 s"
    for cid in ("after", "land"):
        assert r.swarm.reply_of(cid, "failed").detail == "not run: step 'wait' failed"
        assert [s for s, _ in r.swarm.of(cid)] == ["accepted", "failed"]
    # held where the move ended; still in the air (no land reached the swarm)
    assert r.swarm.references[-1][0] == failed.t_s
    assert np.allclose(r.swarm.reference_point(), [4.0, 0.0])
    assert [c for _, c, _ in r.swarm.applied] == ["arm", "takeoff"]
    assert all(v.offboard and v.armed for v in r.swarm.vehicles)
    f = r.swarm.failure
    assert f is not None and (f.step, f.policy) == ("wait", "hold")
    assert f.reason == failed.detail and exit_code(f) == EXIT_MISSION == 4
    await r.close()


async def test_a_wait_that_times_out_under_land_lands_every_vehicle() -> None:
    r = Run()
    r.submit("arm")
    r.submit("takeoff", {"altitude_m": 5.0})
    r.submit("wait", _wait("land", 4.0), cid="wait")
    r.submit("hold", {"duration_s": 3.0}, cid="after")
    await r.until(40.0)
    t_wait = r.swarm.reply_of("wait", "running").t_s
    t_land, land, _ = r.swarm.applied[-1]
    assert land == "land" and _near(t_land - t_wait, 4.0, POLL_S)
    failed = r.swarm.reply_of("wait", "failed")  # after the landing completed
    assert _near(failed.t_s - t_land, LAND_S, POLL_S)
    assert [s for s, _ in r.swarm.of("after")] == ["accepted", "failed"]
    assert [c for _, c, _ in r.swarm.applied].count("land") == 1  # landed once, not twice
    assert all(v.landed and not v.armed for v in r.swarm.vehicles)
    assert r.swarm.failure is not None and r.swarm.failure.policy == "land"
    await r.close()


async def test_a_wait_that_times_out_under_abort_drops_the_mission_and_holds() -> None:
    r = Run()
    r.submit("move", {"point_m": [0.0, 6.0], "duration_s": 1.0})
    r.submit("wait", _wait("abort", 2.0), cid="wait")
    r.submit("form", {"shape": "line", "size_m": 3.0}, cid="form")
    r.submit("land", cid="land")
    await r.until(6.0)
    failed = r.swarm.reply_of("wait", "failed")
    assert _near(failed.t_s, 3.0, POLL_S)
    for cid in ("form", "land"):
        assert r.swarm.reply_of(cid, "failed").detail == "mission aborted"
        assert r.swarm.reply_of(cid, "failed").t_s == failed.t_s
    assert r.swarm.applied == []
    assert r.swarm.references[-1][0] == failed.t_s
    assert np.allclose(r.swarm.reference_point(), [0.0, 6.0])
    assert r.swarm.failure is not None and r.swarm.failure.policy == "hold"
    await r.close()


# -- a failed step's policy -------------------------------------------------------------------


async def test_a_takeoff_a_vehicle_does_not_complete_names_it_and_lands_the_swarm() -> None:
    r = Run()
    r.swarm.vehicles[1].climbs = False
    r.submit("arm", cid="arm")
    r.submit("takeoff", {"altitude_m": 5.0}, cid="takeoff")
    r.submit("form", {"shape": "line", "size_m": 3.0}, cid="form")
    r.submit("land", cid="land")
    await r.until(70.0)
    t_run = r.swarm.reply_of("takeoff", "running").t_s
    failed = r.swarm.reply_of("takeoff", "failed")
    # the climb (CLIMB_S), then 40 s (wall clock) for every vehicle's OFFBOARD flag; then the
    # takeoff's policy lands the swarm at once, and the step replies once it has landed
    t_land, land, _ = r.swarm.applied[-1]
    assert land == "land" and _near(t_land - t_run, CLIMB_S + 40.0, POLL_S)
    assert _near(failed.t_s - t_land, LAND_S, POLL_S)
    assert failed.detail == "vehicle 2 not at 5.0 m with the law on within 40 s"
    assert r.swarm.mission_t0_s is None  # the mission clock never started
    for cid in ("form", "land"):
        assert r.swarm.reply_of(cid, "failed").detail == "not run: step 'takeoff' failed"
        assert "running" not in [s for s, _ in r.swarm.of(cid)]
    assert [c for _, c, _ in r.swarm.applied] == ["arm", "takeoff", "land"]
    assert any("landing every vehicle" in line for line in r.swarm.lines)
    assert all(v.landed and not v.armed for v in r.swarm.vehicles)
    f = r.swarm.failure
    assert f is not None and (f.step, f.policy) == ("takeoff", "land")
    assert str(f) == f"mission failed at step takeoff: {failed.detail}"
    assert exit_code(f) == 4
    await r.close()


async def test_an_arm_that_one_vehicle_refuses_times_out_on_the_wall_clock() -> None:
    r = Run()
    r.swarm.vehicles[2].arms = False
    r.submit("arm", cid="arm")
    await r.until(20.0)
    failed = r.swarm.reply_of("arm", "failed")
    assert _near(failed.t_s, ARM_S + 15.0, POLL_S)
    assert failed.detail == "vehicle 3 not armed within 15 s"
    assert r.swarm.failure is not None and r.swarm.failure.policy == "land"
    await r.close()


async def test_a_plan_change_the_swarm_refuses_fails_and_holds() -> None:
    r = Run()
    r.swarm.apply_fails["form"] = "vehicle 2: form: slot 3 is outside the fence"
    r.submit("move", {"point_m": [1.0, 1.0], "duration_s": 1.0})
    r.submit("form", {"shape": "line", "size_m": 3.0}, cid="form")
    r.submit("hold", {"duration_s": 2.0}, cid="after")
    await r.until(4.0)
    failed = r.swarm.reply_of("form", "failed")
    assert failed.t_s == 1.0 and failed.detail == "vehicle 2: form: slot 3 is outside the fence"
    assert r.swarm.reply_of("after", "failed").detail == "not run: step 'form' failed"
    assert r.swarm.references[-1][0] == 1.0  # hold: the reference frozen at the failure
    assert np.allclose(r.swarm.reference_point(), [1.0, 1.0])
    assert [c for _, c, _ in r.swarm.applied] == ["form"]
    assert r.swarm.failure is not None and r.swarm.failure.policy == "hold"
    timeline = [(lab, res) for lab, _, _, res in r.ex.timeline]
    assert timeline[-1] == ("form", f"failed: {failed.detail}")
    await r.close()


async def test_only_the_first_failure_is_kept() -> None:
    r = Run()
    r.submit("leader", {"vehicle": 9}, cid="one")  # no such vehicle
    await r.until(1.0)
    r.submit("leader", {"vehicle": 7}, cid="two")
    await r.until(2.0)
    assert r.swarm.reply_of("one", "failed").detail.startswith("no vehicle 9 in this swarm")
    assert r.swarm.reply_of("two", "failed").detail.startswith("no vehicle 7 in this swarm")
    assert r.swarm.failure is not None and "vehicle 9" in r.swarm.failure.reason
    await r.close()


# -- a fault from outside (a vehicle's failsafe) ----------------------------------------------


async def test_a_fault_fails_the_running_step_with_its_reason_under_the_steps_policy() -> None:
    r = Run()
    r.submit("move", {"point_m": [8.0, 0.0], "duration_s": 8.0}, cid="move")
    r.submit("land", cid="land")
    assert not r.ex.fault("vehicle 2 left OFFBOARD")  # nothing runs yet: nothing to fail
    await r.until(4.0)
    assert r.ex.fault("vehicle 2: left the law's mode OFFBOARD for AUTO.LAND (failsafe)")
    await r.until(6.0)
    failed = r.swarm.reply_of("move", "failed")
    assert failed.t_s == 4.0
    assert failed.detail == "vehicle 2: left the law's mode OFFBOARD for AUTO.LAND (failsafe)"
    assert r.swarm.reply_of("land", "failed").detail == "not run: step 'move' failed"
    # a move's policy is hold: frozen at the ramp's midpoint
    assert r.swarm.references[-1][0] == 4.0
    assert np.allclose(r.swarm.reference_point(), [4.0, 0.0])
    assert r.swarm.failure is not None and r.swarm.failure.policy == "hold"
    assert r.ex.idle() and not r.ex.fault("again")
    await r.close()


async def test_a_fault_during_a_wait_applies_the_waits_own_policy() -> None:
    r = Run()
    r.submit("arm")
    r.submit("takeoff", {"altitude_m": 5.0})
    r.submit("wait", _wait("land", 60.0), cid="wait")
    await r.until(10.0)
    assert r.ex.fault("vehicle 1: left the law's mode")
    await r.until(20.0)
    failed = r.swarm.reply_of("wait", "failed")  # once the policy's land is done
    assert _near(failed.t_s, 10.0 + LAND_S, POLL_S)
    assert failed.detail == "vehicle 1: left the law's mode"
    assert r.swarm.applied[-1] == (10.0, "land", {})  # the land at the fault's instant
    assert all(v.landed for v in r.swarm.vehicles)
    assert r.swarm.failure is not None and r.swarm.failure.policy == "land"
    await r.close()


async def test_an_operators_land_in_the_same_instant_as_a_fault_still_runs() -> None:
    r = Run()
    r.submit("move", {"point_m": [8.0, 0.0], "duration_s": 8.0}, cid="move")
    await r.until(2.0)
    assert r.ex.fault("vehicle 3: left the law's mode")
    r.submit("land", cid="land", preempt=True)  # before the loop has seen the fault
    await r.until(10.0)
    assert r.swarm.reply_of("move", "failed").detail == "preempted"
    assert [s for s, _ in r.swarm.of("land")] == ["accepted", "running", "done"]
    assert r.swarm.applied[0] == (2.0, "land", {})
    assert r.swarm.failure is None
    await r.close()
