"""Mission steps: the command round trip, the dashboard's commands, field errors, references."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from coordinator import swarmfile
from coordinator.mission import steps as st
from coordinator.mission.references import (
    check_reference,
    nominal_duration_s,
    reference_from_spec,
)

ROOT = Path(__file__).resolve().parents[2]
SWARM = swarmfile.load_swarm(ROOT / "configs/swarms/paper-triangle.toml")

EVERY_KIND = [
    st.Arm(),
    st.Takeoff(2.5, label="up"),
    st.Form("line", 1.2, 30.0, (2, 0, 1), 4.0),
    st.Form("triangle", 1.0),
    st.Topology("chain"),
    st.Topology("edges", ((1, 2), (2, 3), (3, 1)), directed=False),
    st.SetLaw("A", (("k_pos", 3.0), ("k_cm", 0.8))),
    st.SetLaw("B", (("gamma", 2.0),)),
    st.SetLeader(3),
    st.Hold(),
    st.Hold(7.5),
    st.MoveTo((1.0, -2.0), 12.0),
    st.Track(check_reference({"kind": "circle", "radius_m": 1.0, "period_s": -20.0}), 20.0),
    st.Track(
        check_reference(
            {
                "kind": "piecewise",
                "segments": [
                    {"kind": "ramp", "end_m": [2, 0], "duration_s": 20},
                    {"kind": "waypoints", "points_m": [[2, 1]], "times_s": [5], "duration_s": 5},
                ],
            }
        ),
        25.0,
    ),
    st.WaitUntil("centroid_within", 0.1, 30.0, "abort"),
    st.Land(),
    st.Disarm(label="off"),
]


def test_every_kind_round_trips_through_json() -> None:
    import json

    assert {type(s) for s in EVERY_KIND} == set(st.STEP_TYPES)
    for step in EVERY_KIND:
        command, args = st.to_command(step)
        assert command == step.kind
        back = st.from_command(command, json.loads(json.dumps(args)))
        assert back == step and hash(back) == hash(step)


def test_the_dashboards_commands_are_accepted() -> None:
    assert st.from_command("takeoff", {"altitude_m": 2.0}) == st.Takeoff(2.0)
    form = st.from_command("form", {"shape": "v", "size_m": 1.0, "rotation_deg": 15.0})
    assert form == st.Form("v", 1.0, 15.0)
    assert st.from_command("topology", {"kind": "directed_star"}) == st.Topology("directed_star")
    tr = st.from_command(
        "track",
        {"reference": {"kind": "ramp", "end_m": [1.0, 2.0], "smooth": True}, "duration_s": 5.0},
    )
    assert isinstance(tr, st.Track) and dict(tr.reference)["end_m"] == (1.0, 2.0)
    assert st.from_command("hold", {}) == st.Hold(None)
    assert st.from_command("land", {}) == st.Land() and st.from_command("disarm") == st.Disarm()


@pytest.mark.parametrize(
    ("command", "args", "field", "reason"),
    [
        ("fly", {}, "", "unknown step"),
        ("takeoff", {}, "altitude_m", "missing"),
        ("takeoff", {"altitude_m": "high"}, "altitude_m", "finite number"),
        ("takeoff", {"altitude_m": -1}, "altitude_m", "positive"),
        ("form", {"shape": "blob", "size_m": 1}, "shape", "not one of"),
        ("form", {"shape": "line", "size_m": 1, "assignment": [0, 0, 1]}, "assignment", "perm"),
        ("form", {"shape": "line", "size_m": 1, "transition_s": -1}, "transition_s", ">= 0"),
        ("topology", {"kind": "edges"}, "edges", "missing"),
        ("topology", {"kind": "chain", "edges": [[1, 2]]}, "edges", "only allowed"),
        ("law", {"kind": "A", "gains": {"gamma": 1.0}}, "gains.gamma", "unknown key"),
        ("leader", {"vehicle": 0}, "vehicle", ">= 1"),
        ("move", {"point_m": [1, 2, 3], "duration_s": 1}, "point_m", "array of 2"),
        ("track", {"reference": {"kind": "zigzag"}, "duration_s": 1}, "reference.kind", "not one"),
        (
            "track",
            {"reference": {"kind": "waypoints", "points_m": [[1, 1]]}, "duration_s": 1},
            "reference.speed_mps",
            "exactly one",
        ),
        ("wait", {"condition": "formed", "value_m": 1, "timeout_s": 1}, "condition", "not one"),
        ("wait", {"condition": "formation_below", "value_m": 1}, "timeout_s", "missing"),
        ("land", {"now": True}, "now", "unknown key"),
    ],
)
def test_field_errors_name_the_field(command: str, args: dict, field: str, reason: str) -> None:
    with pytest.raises(st.StepError) as exc:
        st.from_command(command, args)
    assert (exc.value.step, exc.value.field) == (command, field)
    assert reason in exc.value.reason and "\n" not in str(exc.value)


def test_references_start_where_the_previous_step_ended() -> None:
    start = np.array([1.0, 2.0])
    ramp = reference_from_spec(check_reference({"kind": "ramp", "end_m": [3, 2]}), start, 10.0)
    assert list(ramp.sample(0.0).pos_m) == [1.0, 2.0] and list(ramp.sample(10.0).pos_m) == [3, 2]
    assert ramp.sample(5.0).vel_mps[0] == pytest.approx(2.0 * 1.875 / 10.0)  # quintic peak
    circle = reference_from_spec(
        check_reference({"kind": "circle", "radius_m": 2.0, "period_s": 8.0}), start
    )
    assert np.allclose(circle.sample(2.0).pos_m, [1.0, 4.0])  # a quarter turn towards +y
    wp = check_reference(
        {"kind": "waypoints", "points_m": [[4, 6], [4, 2]], "speed_mps": 1.0, "smooth": False}
    )
    ref = reference_from_spec(wp, start)
    assert nominal_duration_s(wp, start) == pytest.approx(9.0)  # legs of 5 m and 4 m at 1 m/s
    assert np.allclose(ref.sample(2.5).pos_m, [2.5, 4.0]) and np.allclose(
        ref.sample(2.5).vel_mps, [0.6, 0.8]
    )
    assert np.allclose(ref.sample(9.0).pos_m, [4, 2])
    pw = check_reference(
        {
            "kind": "piecewise",
            "segments": [
                {"kind": "ramp", "end_m": [2, 0], "duration_s": 20},
                {"kind": "constant", "duration_s": 15},
                {"kind": "sinusoid", "amplitude_m": [0, 0.5], "period_s": 20, "duration_s": 40},
            ],
        }
    )
    ref = reference_from_spec(pw, (0.0, 0.0))
    assert nominal_duration_s(pw, (0, 0)) == 75.0
    assert np.allclose(ref.sample(30.0).pos_m, [2, 0])  # the constant holds the ramp's end
    assert np.allclose(ref.sample(40.0).pos_m, [2, 0.5])  # sinusoid centred where it starts
    assert ref.sample(35.0).vel_mps[1] == pytest.approx(0.5 * 2 * math.pi / 20)


def test_check_step_needs_the_swarm() -> None:
    cases = [
        (st.SetLeader(4), "vehicle", "does not exist"),
        (st.Takeoff(80.0), "altitude_m", "fence"),
        (st.Form("triangle", 1.0, assignment=(0, 1)), "assignment", "3 vehicles"),
        (st.Form("line", 0.0), "size_m", "positive"),
        (st.Topology("edges", ((1, 2), (2, 3))), "edges", "not reached"),
        (st.SetLaw("A", (("k_pos", 40.0),)), "gains.k_vel", "condition (8)"),
        (st.MoveTo((99.9, 0.0), 10.0), "point_m", "fence radius"),
    ]
    for step, field, reason in cases:
        with pytest.raises(st.StepError) as exc:
            st.check_step(step, SWARM)
        assert exc.value.field == field and reason in exc.value.reason, (step, exc.value)
    st.check_step(st.SetLeader(2), SWARM)  # the directed cycle: any leader reaches everyone
    tree = st.apply(st.Topology("edges", ((2, 1), (3, 2))), SWARM)  # 1 -> 2 -> 3
    st.check_step(st.SetLeader(1), tree)
    with pytest.raises(st.StepError, match=r"leader\.vehicle"):  # 3 reaches nobody
        st.check_step(st.SetLeader(3), tree)
    slots = st.build_formation(st.Form("line", 1.0, 0.0, (1, 0, 2)), 3).slots_m
    assert np.allclose(slots[0], [0, 0])  # vehicle 1 takes the middle slot
