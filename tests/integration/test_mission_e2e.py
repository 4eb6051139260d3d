"""End to end (issue #5): missions sent over real Zenoh to a coordinator flying vehiclesim
vehicles over real UDP.

Every scenario starts ``python -m vehiclesim`` (three PX4 vehicles at the paper's positions) and
``python -m coordinator run --swarm S --no-takeoff`` (process A: it connects, waits for steps);
steps then come from a second process (``formup mission run``, ``formup cmd``) or from the Python
API in the test process. A :class:`~tests.integration.e2e_helpers.Probe` records what the swarm
publishes on Zenoh (states, events, metrics), stamped with the coordinator's clock.

Sim time (issue 11): vehiclesim runs ``--sync-gcs`` and the coordinator on the vehicles' time
base, so every duration asserted here (a step's, a reshape's, a wait's timeout) is sim seconds,
the same on any machine at any load. One scenario flies at a time: a module fixture runs each
the first time a test asks for it (own swarm name, UDP ports and Zenoh endpoint), and each test
checks its scenario's record.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import re
import signal
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from coordinator.bus.codec import StateFlags

from .e2e_helpers import (
    PY,
    SYNC_MAX_SPEED_ZENOH,
    Probe,
    Proc,
    ProcessGroup,
    SwarmFiles,
    probe,
    processes,
    vehiclesim_argv,
    write_mission,
    write_swarm_files,
    write_zenoh_config,
)

# the scenarios share one xdist worker (one module fixture), beside the sim-time flights of test_e2e
pytestmark = [pytest.mark.integration, pytest.mark.xdist_group("missions")]

ARMED, LANDED = int(StateFlags.ARMED), int(StateFlags.LANDED)

#: scenario 1: the move's end point (paper axes, m) and the reshape's transition (s)
MOVE_END_M = (0.5, 0.0)
TRANSITION_S = 6.0

MISSION_1 = (
    {"kind": "arm"},
    {"kind": "takeoff", "altitude_m": 2.0},
    {"kind": "form", "shape": "triangle", "size_m": 1.0},
    {"kind": "move", "point_m": list(MOVE_END_M), "duration_s": 6.0},
    {"kind": "wait", "condition": "centroid_within", "value_m": 0.05, "timeout_s": 25.0},
    {"kind": "form", "shape": "line", "size_m": 1.0, "transition_s": TRANSITION_S},
    {"kind": "wait", "condition": "formation_below", "value_m": 0.05, "timeout_s": 15.0},
    {"kind": "land"},
)
LABELS_1 = ("1 arm", "2 takeoff", "3 form", "4 move", "5 wait", "6 form", "7 wait", "8 land")

MISSION_2 = (
    {"kind": "arm"},
    {"kind": "takeoff", "altitude_m": 2.0},
    {"kind": "wait", "condition": "formation_below", "value_m": 0.001, "timeout_s": 3.0,
     "policy": "land"},
    {"kind": "hold", "duration_s": 5.0},
)  # fmt: skip


# ---------------------------------------------------------------------------------------------
# helpers


def _peer_config(files: SwarmFiles, tmp: Path, tag: str) -> Path:
    """A peer config connecting to the coordinator's endpoint (no listener of its own)."""
    return write_zenoh_config(
        tmp / f"peer-{tag}-{files.name}.json5", "peer", [], [files.endpoint()]
    )


def _coordinator_argv(files: SwarmFiles) -> list[str]:
    return [PY, "-m", "coordinator", "run", "--swarm", str(files.swarm), "--no-takeoff",
            "--zenoh", str(files.zenoh), "--no-record"]  # fmt: skip


def _cmd_argv(files: SwarmFiles, cfg: Path, *step: str) -> list[str]:
    return [PY, "-m", "coordinator", "cmd", "--swarm", str(files.swarm), "--zenoh", str(cfg),
            *step]  # fmt: skip


def _start_swarm(group: ProcessGroup, files: SwarmFiles) -> Proc:
    """vehiclesim (in step with the coordinator) + ``formup run --no-takeoff``; returns the
    coordinator once every vehicle is connected (it then waits for steps)."""
    # at most 4x: the metrics the tests read go out at 10 Hz of wall time (their windows)
    argv = vehiclesim_argv(files, sync=True, max_speed=SYNC_MAX_SPEED_ZENOH)
    sim = group.start(f"sim {files.name}", argv)
    sim.wait_line("vehiclesim ready", 20.0)
    co = group.start(f"run {files.name}", _coordinator_argv(files))
    for k in range(1, files.n + 1):
        co.wait_line(rf"vehicle {k}: .* on udpin", 40.0)
    return co


def _states_by_vehicle(states: list[tuple[float, Any]]) -> dict[str, list[tuple[float, Any]]]:
    out: dict[str, list[tuple[float, Any]]] = {}
    for t, m in list(states):
        out.setdefault(m.vehicle_id, []).append((t, m))
    return out


def _positions_at(
    by_vid: dict[str, list[tuple[float, Any]]], ids: list[str], t: float
) -> np.ndarray | None:
    """(N, 2) positions in the paper's axes (x north, y east) of the latest states at or before
    ``t`` (None if a vehicle has none)."""
    out = []
    for vid in ids:
        seq = by_vid.get(vid, [])
        last = None
        for ts, m in seq:
            if ts > t:
                break
            last = m
        if last is None:
            return None
        n, e, _ = last.pos_ned_m
        out.append((n, e))
    return np.array(out, dtype=float)


def _shape_error_m(x: np.ndarray, slots: np.ndarray) -> float:
    """max_i ||(x_i - mean x) - s_i|| (m): equal weights, as the directed cycle's."""
    return float(np.max(np.linalg.norm((x - x.mean(axis=0)) - slots, axis=1)))


def _line_time(proc: Proc, pattern: str) -> float:
    rx = re.compile(pattern)
    for t, line in list(proc.lines):
        if rx.search(line):
            return t
    raise AssertionError(f"{proc.name}: no line {pattern!r}:\n{proc.text()[-3000:]}")


def _final_flags(pr: Probe, ids: list[str], after_s: float) -> dict[str, int]:
    by = _states_by_vehicle(pr.states)
    return {vid: by[vid][-1][1].flags for vid in ids if by.get(vid) and by[vid][-1][0] > after_s}


def _wait_grounded(pr: Probe, ids: list[str], timeout_s: float) -> dict[str, int]:
    """Wait (``timeout_s`` of wall time at most) until every vehicle's latest state (of the last
    second of the probe's clock) is LANDED and disarmed; the flags seen."""
    t_end = time.monotonic() + timeout_s
    while True:
        flags = _final_flags(pr, ids, pr.now() - 1.0)
        if len(flags) == len(ids) and all(f & LANDED and not f & ARMED for f in flags.values()):
            return flags
        if time.monotonic() > t_end:
            return flags
        time.sleep(0.1)


def _event_at(events: list[tuple[float, Any]], state: str, detail: str, after_s: float = -1e300,
              ) -> float:  # fmt: skip
    """The stamp (coordinator clock) of the first event in ``state`` whose detail matches the
    regex ``detail``, after ``after_s``."""
    rx = re.compile(detail)
    for t, ev in events:
        if ev.state == state and t > after_s and rx.search(ev.detail):
            return t
    raise AssertionError(f"no {state} event {detail!r}: {[(e.state, e.detail) for _, e in events]}")


def _stop(co: Proc, timeout_s: float = 30.0) -> int:
    with contextlib.suppress(ProcessLookupError):
        os.kill(co.pid, signal.SIGINT)
    return co.wait_exit(timeout_s)


# ---------------------------------------------------------------------------------------------
# the scenarios (each on its own thread; results in a dict)


@dataclass
class Result:
    """What a scenario measured; ``error`` a traceback if the scenario itself broke."""

    figures: dict[str, Any] = field(default_factory=dict)
    outputs: dict[str, str] = field(default_factory=dict)
    error: str = ""
    done: threading.Event = field(default_factory=threading.Event)
    groups: list[ProcessGroup] = field(default_factory=list)


def _run_mission(
    group: ProcessGroup, files: SwarmFiles, tmp: Path, mission: Path, r: Result
) -> tuple[Proc, Proc]:
    """The coordinator in process A, ``formup mission run`` in process B until it exits (its
    exit code in ``r.figures["rc_b"]``); returns both processes."""
    r.groups.append(group)
    co = _start_swarm(group, files)
    b = group.start("mission run", [PY, "-m", "coordinator", "mission", "run", str(mission),
                                    "--zenoh", str(_peer_config(files, tmp, "b"))])  # fmt: skip
    r.figures["rc_b"] = b.wait_exit(150.0)
    return co, b


def scenario_mission(tmp: Path, r: Result) -> None:
    """1. ``formup mission run`` in process B drives the coordinator in process A."""
    files = write_swarm_files(tmp, "m1")
    mission = write_mission(tmp / "mission-m1-run.toml", files.swarm.name, MISSION_1, "m1")
    ids = [str(k) for k in range(1, files.n + 1)]
    with (
        processes() as group,
        probe(files.name, _peer_config(files, tmp, "probe"), sim_time=True) as pr,
    ):
        co, b = _run_mission(group, files, tmp, mission, r)
        r.figures["grounded"] = _wait_grounded(pr, ids, 10.0)
        r.figures["rc_a"] = _stop(co)
        r.outputs = {"a": co.text(), "b": b.text()}
        r.figures["events"] = list(pr.event_msgs)
        r.figures["states"] = list(pr.states)
        r.figures["metrics"] = list(pr.metrics)


def scenario_guard(tmp: Path, r: Result) -> None:
    """2. a wait step that times out with policy land."""
    files = write_swarm_files(tmp, "m2")
    mission = write_mission(tmp / "mission-m2-run.toml", files.swarm.name, MISSION_2, "m2")
    ids = [str(k) for k in range(1, files.n + 1)]
    with (
        processes() as group,
        probe(files.name, _peer_config(files, tmp, "probe"), sim_time=True) as pr,
    ):
        co, b = _run_mission(group, files, tmp, mission, r)
        r.figures["grounded"] = _wait_grounded(pr, ids, 10.0)
        r.figures["rc_a"] = _stop(co)
        r.outputs = {"a": co.text(), "b": b.text()}
        r.figures["events"] = list(pr.event_msgs)
        r.figures["states"] = list(pr.states)


async def _sim_sleep(pr: Probe, dt_s: float) -> None:
    """Wait ``dt_s`` seconds of the swarm's clock (as the probe sees it)."""
    t = pr.now() + dt_s
    while pr.now() < t:
        await asyncio.sleep(0.005)


async def _api_flight(files: SwarmFiles, cfg: Path, r: Result, pr: Probe) -> None:
    from coordinator.mission import steps as s
    from coordinator.mission.api import StepFailedError, Swarm

    log: list[tuple[float, str, str, Any]] = []  # (stamp, tag, state, EventMsg)

    def on(tag: str) -> Callable[[Any], None]:
        return lambda ev: log.append((ev.stamp_s, tag, ev.state, ev))

    async with await Swarm.connect(files.name, cfg) as swarm:
        await asyncio.sleep(0.5)  # the session reaches the coordinator before the first put
        await swarm.run([s.Arm(), s.Takeoff(2.0)])
        # a long hold, and at once a move: the move is queued behind the hold
        hold = asyncio.create_task(swarm.send(s.Hold(6.0), on_event=on("hold6")))
        move = asyncio.create_task(swarm.send(s.MoveTo((0.5, 0.0), 4.0), on_event=on("move1")))
        await asyncio.gather(hold, move)
        # the reference at rest at the move's end for 1 s of sim time before the next step: the
        # metrics that carry it go out at 10 Hz of wall time, ~0.4 s of sim time apart at the
        # sync speed (up to 4x), so a window of 0.3 s before the move's done may hold no sample
        await _sim_sleep(pr, 1.0)
        # a long move, and while it runs an indefinite hold: the move is preempted
        move2 = asyncio.create_task(swarm.send(s.MoveTo((1.5, 0.0), 12.0), on_event=on("move2")))
        while not any(tag == "move2" and st == "running" for _, tag, st, _ in log):
            await asyncio.sleep(0.02)
        await _sim_sleep(pr, 2.0)
        hold2 = await swarm.send(s.Hold(None), on_event=on("hold"))
        await _sim_sleep(pr, 2.0)  # the reference stays where the hold froze it
        try:
            await move2
            r.figures["move2_error"] = None
        except StepFailedError as exc:
            r.figures["move2_error"] = exc.detail
        r.figures["hold2_duration_s"] = hold2.duration_s
        await swarm.send(s.Land(), on_event=on("land"))
    r.figures["log"] = log


def scenario_queue(tmp: Path, r: Result) -> None:
    """3. queueing and preemption through the Python API in the test process."""
    files = write_swarm_files(tmp, "m3")
    ids = [str(k) for k in range(1, files.n + 1)]
    with (
        processes() as group,
        probe(files.name, _peer_config(files, tmp, "probe"), sim_time=True) as pr,
    ):
        r.groups.append(group)
        co = _start_swarm(group, files)
        asyncio.run(_api_flight(files, _peer_config(files, tmp, "api"), r, pr))
        r.figures["metrics"] = list(pr.metrics)
        r.figures["grounded"] = _wait_grounded(pr, ids, 10.0)
        r.figures["rc_a"] = _stop(co)
        r.outputs = {"a": co.text()}


async def _rejected_form(files: SwarmFiles, cfg: Path) -> tuple[str, str]:
    """Send a form with an unknown shape straight to the coordinator (no local validation)."""
    from coordinator.mission.api import StepRejected, Swarm

    async with await Swarm.connect(files.name, cfg) as swarm:
        await asyncio.sleep(0.5)
        try:
            await swarm.send_command("form", {"shape": "hexagon", "size_m": 1.0}, timeout_s=15.0)
        except StepRejected as exc:
            return "rejected", exc.detail
        return "accepted", ""


def scenario_reject_and_land(tmp: Path, r: Result) -> None:
    """4. rejected steps (a missing leader, an unknown shape); 5. ``formup cmd land`` in flight."""
    files = write_swarm_files(tmp, "m45")
    ids = [str(k) for k in range(1, files.n + 1)]
    cfg = _peer_config(files, tmp, "cmd")
    with (
        processes() as group,
        probe(files.name, _peer_config(files, tmp, "probe"), sim_time=True) as pr,
    ):
        r.groups.append(group)
        co = _start_swarm(group, files)

        def cmd(*step: str, timeout_s: float = 120.0) -> tuple[int, str, float]:
            t0 = time.monotonic()
            p = group.start(f"cmd {' '.join(step)}", _cmd_argv(files, cfg, *step))
            rc = p.wait_exit(timeout_s)
            return rc, p.text(), time.monotonic() - t0

        r.figures["leader9"] = cmd("leader", "9", timeout_s=40.0)
        r.figures["hexagon"] = asyncio.run(_rejected_form(files, cfg))
        r.figures["arm"] = cmd("arm")
        r.figures["takeoff"] = cmd("takeoff", "2")
        # a long move by a second `formup cmd`, still running when `formup cmd land` comes
        move = group.start("cmd move", _cmd_argv(files, cfg, "move", "1", "0", "--duration", "20"))
        move.wait_line(r"move: running", 20.0)
        time.sleep(1.5)
        by = _states_by_vehicle(pr.states)
        r.figures["alt_before_land_m"] = {v: -by[v][-1][1].pos_ned_m[2] for v in ids if v in by}
        r.figures["land"] = cmd("land")
        r.figures["move"] = (move.wait_exit(10.0), move.text())
        r.figures["grounded"] = _wait_grounded(pr, ids, 10.0)
        r.figures["rc_a"] = _stop(co)
        r.outputs = {"a": co.text()}
        r.figures["states"] = list(pr.states)


SCENARIOS: dict[str, Callable[[Path, Result], None]] = {
    "mission": scenario_mission,
    "guard": scenario_guard,
    "queue": scenario_queue,
    "reject_land": scenario_reject_and_land,
}


def _run(fn: Callable[[Path, Result], None], tmp: Path, r: Result) -> None:
    t0 = time.monotonic()
    try:
        fn(tmp, r)
    except BaseException:  # recorded for the test that reads it
        r.error = traceback.format_exc()
    finally:
        r.figures["wall_s"] = time.monotonic() - t0
        r.done.set()


@pytest.fixture(scope="module")
def scenarios(tmp_path_factory: pytest.TempPathFactory) -> Callable[[str], Result]:
    """``scenarios(key)``: that scenario run the first time a test asks for it (one swarm at a
    time, never several at once), its Result afterwards."""
    results: dict[str, Result] = {}

    def get(key: str) -> Result:
        if key not in results:
            r = results[key] = Result()
            _run(SCENARIOS[key], tmp_path_factory.mktemp(f"mission-e2e-{key}"), r)
            if "PortInUse" in r.error:  # a port chosen free was taken first: again, new ports
                r = results[key] = Result()
                _run(SCENARIOS[key], tmp_path_factory.mktemp(f"mission-e2e-{key}-2"), r)
        return results[key]

    return get


def _result(scenarios: Callable[[str], Result], key: str) -> Result:
    r = scenarios(key)
    for name, out in r.outputs.items():
        print(f"\n--- {key}: process {name} ---\n{out[-2500:]}")
    assert not r.error, r.error
    print(f"scenario {key}: {r.figures['wall_s']:.1f} s wall")
    return r


# ---------------------------------------------------------------------------------------------
# 1. a mission from a second process


@pytest.mark.timeout(200)
def test_mission_from_a_second_process_flies_every_phase(
    scenarios: Callable[[str], Result],
) -> None:
    """``formup mission run`` (B) drives ``formup run --no-takeoff`` (A): B exits 0 after
    printing each step's running and done; the centroid reaches the move's end point; the
    reshape to a line takes about its transition_s; every vehicle lands."""
    r = _result(scenarios, "mission")
    f = r.figures
    out_b = r.outputs["b"]
    assert f["rc_b"] == 0, out_b
    for label in LABELS_1:
        assert re.search(rf"\] {label}: running", out_b), (label, out_b)
        assert re.search(rf"\] {label}: done", out_b), (label, out_b)
    assert "8 steps done" in out_b, out_b
    events: list[tuple[float, Any]] = f["events"]

    def at(state: str, label: str) -> float:
        return _event_at(events, state, rf"^{label} (started|done)$")

    ids = ["1", "2", "3"]
    by = _states_by_vehicle(f["states"])
    # every vehicle at the take-off altitude (2 m) when the takeoff is done
    t_takeoff = at("done", "2 takeoff")
    alts = [-_last_before(by[v], t_takeoff).pos_ned_m[2] for v in ids]
    # the centroid after the wait: within 10 cm of the move's end point
    t_wait_done = at("done", "5 wait")
    x = _positions_at(by, ids, t_wait_done + 0.1)
    assert x is not None
    cm_err = float(np.linalg.norm(x.mean(axis=0) - np.array(MOVE_END_M)))
    # the coordinator's metrics say the same (its centroid over the same states)
    cm_pub = next(m.centroid_m for t, m in f["metrics"] if t > t_wait_done + 0.1)
    cm_pub_diff = float(np.linalg.norm(np.array(cm_pub) - x.mean(axis=0)))
    # ...and it stayed there during the reshape (the reference is held)
    t_form_run, t_form_done = at("running", "6 form"), at("done", "6 form")
    cm_reshape = [
        float(np.linalg.norm(xx.mean(axis=0) - np.array(MOVE_END_M)))
        for t in np.arange(t_form_run, t_form_done, 0.25)
        if (xx := _positions_at(by, ids, float(t))) is not None
    ]
    # the move: the centroid leaves the start and moves towards the end point during it
    t_move_run, t_move_done = at("running", "4 move"), at("done", "4 move")
    x0, x1 = _positions_at(by, ids, t_move_run), _positions_at(by, ids, t_move_done)
    assert x0 is not None and x1 is not None
    d0 = float(np.linalg.norm(x0.mean(axis=0) - np.array(MOVE_END_M)))
    d1 = float(np.linalg.norm(x1.mean(axis=0) - np.array(MOVE_END_M)))
    # the reference the coordinator publishes once the move is done: its end point
    ref_after_move = next((m.reference_m for t, m in f["metrics"] if t > t_move_done + 0.3), None)
    # the reshape: the shape error against the line's slots over time
    from coordinator.law.formation import make

    line = np.asarray(make("line", 3, 1.0).slots_m)
    tri = np.asarray(make("triangle", 3, 1.0).slots_m)
    grid = np.arange(t_form_run, t_form_run + TRANSITION_S + 6.0, 0.05)
    err = []
    for t in grid:
        xx = _positions_at(by, ids, float(t))
        err.append(math.nan if xx is None else _shape_error_m(xx, line))
    e = np.array(err)
    e0 = float(np.nanmax(e[:10]))
    # against the slots the coordinator commands: s(t) = s_old + (t / T) (s_new - s_old)
    lam = np.clip((grid - t_form_run) / TRANSITION_S, 0.0, 1.0)
    e_cmd = np.array([
        _shape_error_m(xx, tri + a * (line - tri)) if (xx := _positions_at(by, ids, float(t)))
        is not None else math.nan for t, a in zip(grid, lam, strict=True)
    ])  # fmt: skip
    print("line error every 0.5 s:", np.round(e[::10], 3).tolist())
    print("commanded-slot error every 0.5 s:", np.round(e_cmd[::10], 3).tolist())
    tri_err0 = _shape_error_m(_positions_at(by, ids, t_form_run), tri)  # type: ignore[arg-type]
    half = float(e[round(TRANSITION_S / 2 / 0.05)])
    below = np.nonzero(e < 0.05)[0]
    t_reshape = float(grid[below[0]] - t_form_run) if below.size else math.inf
    # the 10-90 % time of the reshape: from the first sample below 0.9 e0 to the first below
    # 0.1 e0 (an instant switch would go at the law's own pace, the slots' ramp paces it here)
    t10 = float(grid[np.argmax(e < 0.9 * e0)] - t_form_run)
    t90 = float(grid[np.argmax(e < 0.1 * e0)] - t_form_run) if np.any(e < 0.1 * e0) else math.inf
    lag_max = float(np.nanmax(e_cmd))
    # the vehicles land
    land_t = at("done", "8 land")
    last = {v: by[v][-1][1] for v in ids}
    print(f"move: centroid {d0:.2f} m from the end point at its start, {d1:.3f} m at its end; "
          f"after the wait {cm_err * 100:.1f} cm; during the reshape max "
          f"{max(cm_reshape) * 100:.1f} cm")  # fmt: skip
    print(f"reshape: triangle error at its start {tri_err0 * 100:.1f} cm; line error {e0:.3f} m "
          f"at its start, {half:.3f} m at T/2, < 5 cm after {t_reshape:.2f} s, 10-90 % "
          f"{t10:.2f} .. {t90:.2f} s, max lag behind the commanded slots {lag_max:.3f} m "
          f"(transition_s {TRANSITION_S}); step took {t_form_done - t_form_run:.2f} s")  # fmt: skip
    print(
        f"land done {land_t - t_form_done:.1f} s after the reshape; final flags "
        f"{f['grounded']}; altitudes {[round(-last[v].pos_ned_m[2], 3) for v in ids]} m"
    )
    print(f"takeoff: altitudes {np.round(alts, 3).tolist()} m; published centroid "
          f"{cm_pub_diff * 100:.1f} cm from the probe's after the wait")  # fmt: skip
    assert all(abs(a - 2.0) < 0.25 for a in alts), alts
    assert cm_pub_diff < 0.03, (cm_pub, x)
    assert d0 > 0.8, d0  # the move started well away from its end point
    assert cm_err < 0.10, cm_err
    assert max(cm_reshape) < 0.10, cm_reshape  # the centroid stayed while the shape changed
    assert d1 < d0 - 0.5, (d0, d1)  # ...and moved towards it during the move
    assert ref_after_move is not None
    assert float(np.linalg.norm(np.array(ref_after_move) - MOVE_END_M)) < 1e-3, ref_after_move
    # a triangle before the reshape (the wait only asked for the centroid: not fully formed)
    assert tri_err0 < 0.15, tri_err0
    assert e0 > 0.8, e0  # a line is far from the triangle
    # the slots move linearly over transition_s: half-way the shape is still far from the line
    # (measured 0.77 e0: the law lags the moving slots), and the 10-90 % span is about T
    assert 0.5 * e0 < half < 0.9 * e0, (half, e0)
    assert e[10] > 0.9 * e0, e[:12]  # nothing jumped in the first half second
    assert 0.7 * TRANSITION_S < t90 - t10 < 1.5 * TRANSITION_S, (t10, t90)
    assert lag_max < 0.5, lag_max  # the vehicles follow the commanded slots closely (0.29 m idle)
    assert TRANSITION_S < t_reshape < TRANSITION_S + 5.0, t_reshape
    assert abs((t_form_done - t_form_run) - TRANSITION_S) < 0.5
    for v in ids:
        assert f["grounded"].get(v, 0) & LANDED and not f["grounded"][v] & ARMED, f["grounded"]
        assert abs(last[v].pos_ned_m[2]) < 0.15, last[v]
    assert f["rc_a"] == 0, r.outputs["a"]


# ---------------------------------------------------------------------------------------------
# 2. a guard that times out


@pytest.mark.timeout(200)
def test_a_wait_that_times_out_lands_with_its_reason(scenarios: Callable[[str], Result]) -> None:
    """wait formation_below 0.001 m, timeout 3 s, policy land: the step fails with its reason
    (B exits 4 and prints it), every vehicle has landed, the later hold never ran."""
    r = _result(scenarios, "guard")
    f = r.figures
    out_b = r.outputs["b"]
    events: list[tuple[float, Any]] = f["events"]
    assert f["rc_b"] == 4, out_b  # mission failed (coordinator.errors)
    reason = "formation_below < 0.001 m: not within 3 s"
    assert f"] 3 wait: failed {reason}" in out_b, out_b
    assert out_b.splitlines()[-1] == f"mission 'm2': wait failed: {reason}", out_b
    assert "4 hold: running" not in out_b, out_b
    t_run = _event_at(events, "running", r"^3 wait started$")
    t_fail = _event_at(events, "failed", re.escape(reason), t_run)
    ids = ["1", "2", "3"]
    by = _states_by_vehicle(f["states"])
    # the policy landed the swarm before the step reported its failure
    alts_at_fail = {v: -_last_before(by[v], t_fail).pos_ned_m[2] for v in ids}
    print(f"wait ran {t_fail - t_run:.2f} s (timeout 3 s, then landing); altitudes when it "
          f"failed {alts_at_fail}; final flags {f['grounded']}")  # fmt: skip
    assert t_fail - t_run > 3.0
    for v in ids:
        assert alts_at_fail[v] < 0.15, alts_at_fail
        assert f["grounded"].get(v, 0) & LANDED and not f["grounded"][v] & ARMED, f["grounded"]


def _last_before(seq: list[tuple[float, Any]], t: float) -> Any:
    last = None
    for ts, m in seq:
        if ts > t:
            break
        last = m
    assert last is not None
    return last


# ---------------------------------------------------------------------------------------------
# 3. queueing and preemption


@pytest.mark.timeout(200)
def test_steps_queue_and_hold_preempts(scenarios: Callable[[str], Result]) -> None:
    """Through the Python API: a move sent during a 6 s hold is accepted with its queue
    position and runs once the hold is done; an indefinite hold sent while a move runs ends the
    move with "failed: preempted" and runs at once."""
    r = _result(scenarios, "queue")
    f = r.figures
    log: list[tuple[float, str, str, Any]] = f["log"]

    def ev(tag: str, state: str) -> Any:
        hits = [e for _, t, s, e in log if t == tag and s == state]
        assert hits, (tag, state, [(t, s, e.detail) for _, t, s, e in log])
        return hits[0]

    def arrival(tag: str, state: str) -> float:
        return next(t for t, tg, s, _ in log if tg == tag and s == state)

    metrics: list[tuple[float, Any]] = f["metrics"]

    def refs(t0: float, t1: float, least: int = 3) -> np.ndarray:
        """The published reference (paper axes, m) between two arrival times."""
        out = np.array([m.reference_m for t, m in metrics if t0 <= t <= t1], dtype=float)
        assert len(out) >= least, (t0, t1, len(metrics))
        return out

    h_run, h_done = ev("hold6", "running"), ev("hold6", "done")
    m_acc, m_run, m_done = ev("move1", "accepted"), ev("move1", "running"), ev("move1", "done")
    queue_pos = m_acc.data.get("queue")
    hold_s = h_done.stamp_s - h_run.stamp_s
    wait_s = m_run.stamp_s - m_acc.stamp_s
    gap_s = m_run.stamp_s - h_done.stamp_s
    move_s = m_done.stamp_s - m_run.stamp_s
    m2_run, m2_fail = ev("move2", "running"), ev("move2", "failed")
    hp_acc, hp_run, hp_done = ev("hold", "accepted"), ev("hold", "running"), ev("hold", "done")
    print(f"move accepted at queue position {queue_pos}, waited {wait_s:.2f} s; hold ran "
          f"{hold_s:.2f} s; move started {gap_s * 1000:.0f} ms after the hold's done and ran "
          f"{move_s:.2f} s")  # fmt: skip
    print(
        f"preemption: move2 ran {m2_fail.stamp_s - m2_run.stamp_s:.2f} s, ended "
        f"{m2_fail.detail!r} {1000 * (m2_fail.stamp_s - hp_acc.stamp_s):.0f} ms after the hold "
        f"was accepted; hold running {1000 * (hp_run.stamp_s - hp_acc.stamp_s):.0f} ms after; "
        f"hold round trip {f['hold2_duration_s'] * 1000:.0f} ms; final flags {f['grounded']}"
    )
    # what the reference did: still during the hold, at the move's end point from the move's
    # done on (every sample stamped between it and move2's start, 1 s of sim time later: the
    # metrics' stamps and the events' are the runtime clock's; was a window from 0.3 s before
    # the done, whose one sample could be that early: 0.4931 m on the ramp's 4 s to 0.5 m);
    # frozen short of move2's end (1.5, 0) after the preempting hold
    r_hold = refs(arrival("hold6", "running") + 0.2, arrival("hold6", "done") - 0.2)
    r_move = refs(arrival("move1", "done"), arrival("move2", "running"), 1)
    r_frozen = refs(arrival("hold", "done") + 0.2, arrival("hold", "done") + 1.8)
    hold_spread = float(np.ptp(r_hold, axis=0).max())
    frozen_spread = float(np.ptp(r_frozen, axis=0).max())
    print(f"reference: spread {hold_spread * 1000:.2f} mm during the hold, "
          f"{r_move[-1].round(4).tolist()} after the move, frozen at "
          f"{r_frozen[-1].round(4).tolist()} (spread {frozen_spread * 1000:.2f} mm) after the "
          f"preemption")  # fmt: skip
    assert hold_spread < 1e-3, r_hold
    assert float(np.linalg.norm(r_move - (0.5, 0.0), axis=1).max()) < 1e-6, r_move  # ramp end
    assert frozen_spread < 1e-3, r_frozen
    assert 0.501 < r_frozen[-1][0] < 0.7 and abs(r_frozen[-1][1]) < 1e-3, r_frozen[-1]
    assert queue_pos in (1, 2), m_acc  # 1 if the hold was already running, else 2
    assert abs(hold_s - 6.0) < 0.3, hold_s
    assert wait_s > 5.0, wait_s  # it waited for the hold...
    assert 0.0 <= gap_s < 0.3, gap_s  # ...and ran right after it
    assert abs(move_s - 4.0) < 0.3, move_s
    assert f["move2_error"] == "preempted", f["move2_error"]
    assert m2_fail.detail == "preempted"
    # it was cut short of its 12 s (the test sends the hold 2 s of its probe's clock after move2
    # runs; the probe's clock is the newest stamp it has seen, and with the commands crossing
    # processes over Zenoh a loaded machine let move2 run only 0.7 s of the coordinator's stamps
    # before the hold reached it, in a fresh-clone run with a CPU hog)
    assert 0.3 < m2_fail.stamp_s - m2_run.stamp_s < 4.0
    assert m2_fail.stamp_s - hp_acc.stamp_s < 0.3
    assert hp_run.stamp_s - hp_acc.stamp_s < 0.3  # the hold ran at once
    assert hp_done.stamp_s - hp_run.stamp_s < 0.3
    for v in ("1", "2", "3"):
        assert f["grounded"].get(v, 0) & LANDED and not f["grounded"][v] & ARMED, f["grounded"]


# ---------------------------------------------------------------------------------------------
# 4. rejected steps; 5. formup cmd land in flight


@pytest.mark.timeout(200)
def test_steps_the_swarm_cannot_do_are_rejected(scenarios: Callable[[str], Result]) -> None:
    """``formup cmd leader 9`` (no vehicle 9) exits 1 with a one-line reason; a form with an
    unknown shape is rejected by the coordinator, the reason naming the field."""
    r = _result(scenarios, "reject_land")
    rc, out, took = r.figures["leader9"]
    print(f"leader 9: exit {rc} in {took:.1f} s: {out!r}")
    print(f"hexagon: {r.figures['hexagon']}")
    assert rc == 4, out  # rejected: mission failed (coordinator.errors)
    reason = [line for line in out.splitlines() if line.startswith("formup cmd:")]
    assert len(reason) == 1, out
    assert re.fullmatch(r"formup cmd: leader rejected: leader\.vehicle: .*9.*", reason[0]), reason
    assert "Traceback" not in out
    state, detail = r.figures["hexagon"]
    assert state == "rejected"
    assert detail.startswith("form.shape:") and "hexagon" in detail, detail


@pytest.mark.timeout(200)
def test_formup_cmd_land_in_flight_lands_every_vehicle(scenarios: Callable[[str], Result]) -> None:
    """arm, takeoff and a 20 s move by ``formup cmd``; ``formup cmd land`` while the move runs:
    the move's ``formup cmd`` exits 1 (preempted), the land's exits 0 once every vehicle is
    down, and they report LANDED and disarmed."""
    r = _result(scenarios, "reject_land")
    f = r.figures
    for k in ("arm", "takeoff"):
        assert f[k][0] == 0, (k, f[k][1])
    move_rc, move_out = f["move"]
    print(f"move (running when land came): exit {move_rc}: {move_out.splitlines()[-1]!r}")
    assert move_rc == 4 and move_out.splitlines()[-1] == "formup cmd: move failed: preempted"
    rc, out, took = f["land"]
    by = _states_by_vehicle(f["states"])
    alts = {v: -by[v][-1][1].pos_ned_m[2] for v in ("1", "2", "3")}
    print(f"altitudes before land {f['alt_before_land_m']}; land exit {rc} after {took:.1f} s; "
          f"final altitudes {alts}; flags {f['grounded']}")  # fmt: skip
    assert rc == 0, out
    assert re.search(r"land: done in \d+\.\d s", out), out
    for v in ("1", "2", "3"):
        assert f["alt_before_land_m"][v] > 1.5, f["alt_before_land_m"]
        assert abs(alts[v]) < 0.15, alts
        assert f["grounded"].get(v, 0) & LANDED and not f["grounded"][v] & ARMED, f["grounded"]
    assert f["rc_a"] == 0, r.outputs["a"]
