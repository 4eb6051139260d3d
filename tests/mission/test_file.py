"""Mission files: shipped ones load; one test per kind of bad field, each one line naming the
file, the step (index and kind) and the field."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from coordinator import swarmfile
from coordinator.errors import ConfigError
from coordinator.mission import file as mission_file
from coordinator.mission import steps as st

ROOT = Path(__file__).resolve().parents[2]
SWARM = (ROOT / "configs/swarms/paper-triangle.toml").read_text()


def _error(tmp_path: Path, body: str, swarm: str = SWARM) -> ConfigError:
    (tmp_path / "s.toml").write_text(swarm)
    p = tmp_path / "m.toml"
    p.write_text('name = "m"\nswarm = "s.toml"\n' + body)
    with pytest.raises(ConfigError) as exc:
        mission_file.load_mission(p)
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith(f"{p}: {exc.value.field}: "), msg
    return exc.value


def _check(tmp_path: Path, body: str, field: str, reason: str, swarm: str = SWARM) -> None:
    err = _error(tmp_path, '[[step]]\nkind = "arm"\n' + body, swarm)
    assert err.field == field, err
    assert reason in err.reason, err


def test_shipped_missions_load() -> None:
    paper = mission_file.load_mission(ROOT / "configs/missions/paper.toml")
    assert [p[0] for p in paper.phases()] == [
        "1 form", "2 track ramp", "3 hold", "4 track sinusoid", "5 track constant"
    ]  # fmt: skip
    assert paper.duration_s == 115.0
    assert np.allclose(paper.reference.sample(40.0).pos_m, [2.0, 0.0])
    assert all(dp < 1e-12 and dv < 1e-12 for _, dp, dv in paper.reference.jumps())
    reshape = mission_file.load_mission(ROOT / "configs/missions/reshape.toml")
    kinds = {s.kind for s in reshape.steps}
    assert {"form", "topology", "leader", "law", "move", "wait", "track"} <= kinds
    assert mission_file.load_mission(ROOT / "configs/missions/ten-random.toml").swarm.n == 10


def test_unknown_step_kind(tmp_path: Path) -> None:
    _check(tmp_path, '[[step]]\nkind = "loop"', "step[1] (loop).kind", "not one of")


def test_missing_field(tmp_path: Path) -> None:
    _check(tmp_path, '[[step]]\nkind = "move"\nduration_s = 3', "step[1] (move).point_m", "missing")


def test_unknown_field(tmp_path: Path) -> None:
    body = '[[step]]\nkind = "takeoff"\naltitude_m = 2\nspeed = 1'
    _check(tmp_path, body, "step[1] (takeoff).speed", "unknown key")


def test_out_of_range_value(tmp_path: Path) -> None:
    body = '[[step]]\nkind = "wait"\ncondition = "formation_below"\nvalue_m = 0.05\ntimeout_s = -4'
    _check(tmp_path, body, "step[1] (wait).timeout_s", "must be positive")


def test_wrong_type(tmp_path: Path) -> None:
    _check(tmp_path, '[[step]]\nkind = "leader"\nvehicle = "two"', "step[1] (leader).vehicle",
           "expected an integer")  # fmt: skip


def test_formation_the_graph_cannot_hold(tmp_path: Path) -> None:
    ten = (ROOT / "configs/swarms/ten-random.toml").read_text()
    body = '[[step]]\nkind = "form"\nshape = "triangle"\nsize_m = 1.0'
    _check(tmp_path, body, "step[1] (form).shape", "for 3 agents", ten)


def test_altitude_outside_the_fence(tmp_path: Path) -> None:
    body = '[[step]]\nkind = "takeoff"\naltitude_m = 12.0'
    fenced = SWARM.replace("[graph]", "[fence]\naltitude_max_m = 10.0\n\n[graph]")
    _check(tmp_path, body, "step[1] (takeoff).altitude_m", "outside the fence [0.5, 10] m", fenced)


def test_reference_outside_the_fence_radius(tmp_path: Path) -> None:
    body = (
        '[[step]]\nkind = "track"\nduration_s = 20\n[step.reference]\nkind = "circle"\n'
        "radius_m = 4.8\nperiod_s = 20.0\n"
    )
    fenced = SWARM.replace("[graph]", "[fence]\nradius_m = 5.0\n\n[graph]")
    _check(tmp_path, body, "step[1] (track).reference", "beyond the fence radius 5 m", fenced)


def test_unknown_vehicle_id_for_leader(tmp_path: Path) -> None:
    _check(tmp_path, '[[step]]\nkind = "leader"\nvehicle = 4', "step[1] (leader).vehicle",
           "does not exist")  # fmt: skip


def test_bad_assignment(tmp_path: Path) -> None:
    body = '[[step]]\nkind = "form"\nshape = "line"\nsize_m = 1.0\nassignment = [0, 2, 2]'
    _check(tmp_path, body, "step[1] (form).assignment", "not a permutation")
    body = '[[step]]\nkind = "form"\nshape = "line"\nsize_m = 1.0\nassignment = [1, 0]'
    _check(tmp_path, body, "step[1] (form).assignment", "2 entries for 3 vehicles")


def test_bad_gains(tmp_path: Path) -> None:
    body = '[[step]]\nkind = "law"\nlaw = "A"\n[step.gains]\nk_pos = 40.0'
    _check(tmp_path, body, "step[1] (law).gains.k_vel", "condition (8)")
    body = '[[step]]\nkind = "law"\nlaw = "B"\n[step.gains]\nk_pos = 4.0'
    _check(tmp_path, body, "step[1] (law).gains.k_pos", "unknown key")


def test_checks_follow_earlier_steps(tmp_path: Path) -> None:
    # after switching to a one-way tree 1 -> 2 -> 3, vehicle 3 cannot lead
    body = (
        '[[step]]\nkind = "topology"\ngraph = "edges"\nedges = [[2, 1], [3, 2]]\n'
        '[[step]]\nkind = "leader"\nvehicle = 3'
    )
    _check(tmp_path, body, "step[2] (leader).vehicle", "")


def test_swarm_altitude_outside_its_fence(tmp_path: Path) -> None:
    p = tmp_path / "s.toml"
    p.write_text(SWARM.replace("[graph]", "[fence]\naltitude_min_m = 3.0\n\n[graph]"))
    with pytest.raises(ConfigError, match=r"s.toml: altitude_m: 2 m is outside the fence"):
        swarmfile.load_swarm(p)


def test_paper_form_keeps_its_meaning(tmp_path: Path) -> None:
    (tmp_path / "s.toml").write_text(SWARM)
    p = tmp_path / "m.toml"
    p.write_text(
        'name = "m"\nswarm = "s.toml"\n[[step]]\nkind = "form"\nduration_s = 4\n'
        'centroid_m = [1, 2]\nshape = "line"\n[[step]]\nkind = "hold"\nduration_s = 2\n'
    )
    m = mission_file.load_mission(p)
    assert [type(s) for s in m.steps] == [st.Form, st.Track, st.Hold]
    assert m.steps[0] == st.Form("line", 1.0) and m.step_origin == (0, 0, 1)
    assert list(m.reference.sample(5.0).pos_m) == [1.0, 2.0] and m.duration_s == 6.0
