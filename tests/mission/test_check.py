"""``formup mission check``: validate, fly offline, print the timeline and the figures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from coordinator import offline, swarmfile
from coordinator.commands.mission_check import run_check
from coordinator.mission import file as mission_file
from coordinator.mission import steps as st

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "configs/missions/paper.toml"


def test_the_step_runner_flies_the_paper_exactly_as_simulate() -> None:
    m = mission_file.load_mission(PAPER)
    run = offline.fly_mission(m)
    traj = offline.simulate(m)
    assert traj is not None and run.ok
    assert run.traj.pos_ned_m.shape == traj.pos_ned_m.shape == (5751, 3, 3)
    assert np.abs(run.traj.pos_ned_m - traj.pos_ned_m).max() < 1e-6  # float time only
    ours, theirs = run.metrics(), offline.metrics_of(traj)
    assert [p.label for p in ours] == [p.label for p in theirs]
    for a, b in zip(ours, theirs, strict=True):
        assert a.time_to_formation_s == pytest.approx(b.time_to_formation_s, nan_ok=True, abs=0.03)
        assert a.final_centroid_m == pytest.approx(b.final_centroid_m, abs=1e-6)
    assert ours[0].time_to_formation_s == pytest.approx(11.7, abs=0.1)


def test_check_prints_timeline_and_figures(capsys: pytest.CaptureFixture[str]) -> None:
    assert run_check(str(ROOT / "configs/missions/reshape.toml")) == 0
    out = capsys.readouterr().out
    for text in ("valid: 16 steps", "form line", "topology complete", "leader 2", "law B",
                 "track waypoints", "land", "formed s", "outcome: completed"):  # fmt: skip
        assert text in out, text
    assert "failed" not in out


def test_reshape_flies_every_change() -> None:
    m = mission_file.load_mission(ROOT / "configs/missions/reshape.toml")
    run = offline.fly_mission(m)
    assert run.ok and all(e.result == "done" for e in run.events)
    ev = {e.label: e for e in run.events}
    assert 3.0 < ev["takeoff"].t_end_s < 6.0  # 2 m climb
    form = ev["form line"]
    assert form.t_end_s - form.t_start_s == pytest.approx(5.0)  # the bounded transition
    k = np.searchsorted(run.traj.t_s, ev["wait formation_below"].t_end_s)
    assert run.formation_err_m[k].max() < 0.05
    # after the second wait the swarm sits in the final triangle of side 1.5 m, law B
    assert run.traj.meta["law"] == "B" and run.traj.meta["graph"] == "complete"
    d = np.linalg.norm(np.diff(run.traj.slots_m[[0, 1, 2, 0]], axis=0), axis=1)
    assert np.allclose(d, 1.5)
    assert -run.traj.pos_ned_m[-1, :, 2].max() < 0.02  # landed
    assert np.abs(run.traj.pos_ned_m[-1, :, :2].mean(axis=0)).max() < 0.05  # back home


def test_wait_timeout_applies_its_policy() -> None:
    swarm = swarmfile.load_swarm(ROOT / "configs/swarms/paper-triangle.toml")
    steps = [
        st.Arm(),
        st.Takeoff(2.0),
        st.WaitUntil("formation_below", 0.001, 2.0, "land"),  # cannot form in 2 s
        st.Hold(5.0),
        st.Land(),
    ]
    run = offline.fly_steps(swarm, steps)
    assert run.outcome == "landed" and not run.ok
    wait = run.events[2]
    assert wait.result == "failed" and wait.reason == "formation_below < 0.001 m: not within 2 s"
    assert wait.t_end_s - wait.t_start_s == pytest.approx(2.0)
    assert [e.result for e in run.events[-2:]] == ["skipped", "skipped"]
    assert -run.traj.pos_ned_m[-1, :, 2].max() < 0.02
    held = offline.fly_steps(swarm, [*steps[:2], st.WaitUntil("centroid_within", 1e-4, 1.0)])
    assert held.outcome == "held"


def test_bad_file_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "m.toml"
    p.write_text(
        f'name = "m"\nswarm = "{ROOT}/configs/swarms/paper-triangle.toml"\n'
        '[[step]]\nkind = "takeoff"\naltitude_m = 500\n'
    )
    assert run_check(str(p)) == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        f"formup mission check: {p}: step[0] (takeoff).altitude_m: 500 m is outside the fence "
        "[0.5, 50] m"
    )
