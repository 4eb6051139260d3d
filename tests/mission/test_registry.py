"""The step registry: one class per step kind, one list per vocabulary, the same plan change in
every process, and the interpreter's outcomes on the simulated swarm."""

from __future__ import annotations

import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from coordinator import config, offline, swarmfile
from coordinator.dashboard import app as dash
from coordinator.errors import ConfigError, FormupError
from coordinator.law import formation as formation_mod
from coordinator.law import topologies
from coordinator.law.gains import InnerLoop
from coordinator.law.outer import OuterGains
from coordinator.mission import steps as st
from coordinator.runtime.broadcast import apply_to_plan
from coordinator.runtime.plan import LawSettings, Plan

ROOT = Path(__file__).resolve().parents[2]
SWARM_TEXT = (ROOT / "configs/swarms/paper-triangle.toml").read_text()
SWARM = swarmfile.load_swarm(ROOT / "configs/swarms/paper-triangle.toml")
IDS = ["1", "2", "3"]


def test_every_step_kind_is_one_registered_class() -> None:
    kinds = ["arm", "takeoff", "form", "topology", "law", "leader", "hold", "move", "track",
             "wait", "land", "disarm"]  # fmt: skip
    assert list(st.COMMANDS) == kinds
    assert all(st.COMMANDS[k].kind == k for k in kinds)
    assert tuple(st.COMMANDS.values()) == st.STEP_TYPES
    assert st.PLAN_COMMANDS == ("form", "topology", "law", "leader")
    modules = {cls.__module__.rpartition(".")[2] for cls in st.STEP_TYPES}
    assert modules == {"flight", "plansteps", "motion"}  # each kind in one class, one module


def test_the_vocabularies_are_defined_once_and_agree() -> None:
    assert st.SHAPES is config.SHAPES is formation_mod.SHAPES
    assert st.TOPOLOGY_KINDS is config.GRAPH_KINDS
    assert set(config.GRAPH_KINDS) == (set(topologies.KINDS) - {"custom"}) | {"edges"}
    assert "directed_star" in config.GRAPH_KINDS
    # every shape the dashboard offers the registry accepts and the law builds for 3 vehicles
    for shape in st.SHAPES:
        step = st.from_command("form", dash.form_args({"shape": shape, "size_m": "1",
                                                       "rotation_deg": "0"}))  # fmt: skip
        st.check_step(step, SWARM)
        assert step.formation(3).min_separation_m() > 0.5
    # every graph kind the dashboard offers a topology step and a swarm file accept
    assert tuple(k for k in config.GRAPH_KINDS if k != "edges") == dash.PROMPT_GRAPH_KINDS

    def swarm_file_field(kind: str) -> str:
        """The field a swarm file of this graph kind is refused for ("" if it loads)."""
        data = tomllib.loads(SWARM_TEXT.replace('kind = "directed_cycle"', f'kind = "{kind}"', 1))
        try:
            swarmfile.parse_swarm(data, "s.toml", ROOT / "configs/swarms")
        except ConfigError as exc:  # a law's margins on that graph, not the kind
            return exc.field
        return ""

    for kind in dash.PROMPT_GRAPH_KINDS:
        assert st.from_command("topology", dash.topology_args({"kind": kind})).graph_kind == kind
        assert swarm_file_field(kind) != "graph.kind", kind
    assert swarm_file_field("directed_star") == ""
    assert swarm_file_field("wheel") == "graph.kind"


def test_the_dashboard_rejects_what_the_registry_rejects() -> None:
    with pytest.raises(st.StepError) as ref:
        st.from_command("form", {"shape": "blob", "size_m": 1.0, "rotation_deg": 0.0})
    with pytest.raises(dash.CommandInputError) as ours:
        dash.checked_args("form", {"shape": "blob", "size_m": 1.0, "rotation_deg": 0.0})
    assert ours.value.field == ref.value.field == "shape"
    assert str(ours.value) == f"shape: {ref.value.reason}"
    with pytest.raises(dash.CommandInputError, match=r"altitude_m: must be positive, got -1"):
        dash.checked_args("takeoff", dash.takeoff_args({"altitude_m": "-1"}))
    args = dash.track_args({"kind": "circle", "point": "1, 2", "duration_s": "5",
                            "extra": '{"radius_m": 1, "period_s": -20}'})  # fmt: skip
    assert dash.checked_args("track", args) is args
    with pytest.raises(dash.CommandInputError, match=r"reference\.period_s: must be non-zero"):
        dash.checked_args("track", {**args, "reference": {**args["reference"], "period_s": 0}})


def _plan() -> Plan:
    settings = LawSettings(SWARM.law.kind, SWARM.law.a, SWARM.law.b, InnerLoop(), OuterGains(),
                           SWARM.altitude_m)  # fmt: skip
    return Plan(SWARM.build_graph(), SWARM.build_formation(), settings)


def test_a_plan_change_does_to_a_running_plan_what_it_does_to_the_swarm() -> None:
    plan = _plan()
    steps = [
        st.Topology("chain"),
        st.SetLeader(2),
        st.SetLaw("B", (("gamma", 2.0),)),
        st.Form("line", 1.5, 90.0, (2, 0, 1), 4.0),
        st.Topology("edges", ((1, 2), (2, 3), (3, 1)), directed=False),
    ]
    swarm = SWARM
    for k, step in enumerate(steps):
        command, args = st.to_command(step)
        apply_to_plan(plan, 3, IDS, command, args, now_s=10.0 * k)
        swarm = step.apply(swarm)
        g = swarm.build_graph()
        assert (plan.graph.neighbours, plan.graph.leader) == (g.neighbours, g.leader), step
        assert plan.settings.kind == swarm.law.kind
        assert plan.settings.b == swarm.law.b and plan.settings.a == swarm.law.a
    assert plan.graph.leader == 1 and plan.settings.b.gamma == 2.0
    # the reshape: from the triangle at t = 30 s to the assigned, rotated line at 34 s
    line = steps[3].formation(3).slots_m
    assert np.allclose(plan.slots_m(34.0), line, atol=1e-12)
    assert np.allclose(plan.slots_m(32.0), 0.5 * (line + SWARM.build_formation().slots_m))
    assert np.allclose(line[2], [0.0, 0.0], atol=1e-12)  # vehicle 3 in the middle slot (1)


def test_a_plan_change_the_plan_refuses_raises_and_changes_nothing() -> None:
    plan = _plan()
    before = (plan.version, plan.settings)
    bad = replace(st.SetLaw("A"), gains=(("k_pos", 40.0),))
    with pytest.raises(FormupError, match="k_vel"):
        apply_to_plan(plan, 3, IDS, *st.to_command(bad), now_s=0.0)
    with pytest.raises(FormupError, match="not a plan command"):
        apply_to_plan(plan, 3, IDS, "hold", {}, now_s=0.0)
    assert (plan.version, plan.settings) == before


def test_a_wait_timeout_with_policy_land_lands_then_stops() -> None:
    run = offline.fly_steps(
        SWARM, [st.Hold(2.0), st.WaitUntil("centroid_within", 1e-6, 1.0, "land"), st.Hold(5.0)]
    )
    assert run.outcome == "landed" and not run.ok
    ev = run.events
    assert [(e.kind, e.result) for e in ev] == [
        ("hold", "done"), ("wait", "failed"), ("land", "done"), ("hold", "skipped")
    ]  # fmt: skip
    assert (ev[0].t_end_s, ev[1].t_start_s, ev[1].t_end_s, ev[2].t_start_s) == (2.0, 2.0, 3.0, 3.0)
    assert ev[1].reason == "centroid_within < 1e-06 m: not within 1 s"
    assert ev[2].index == 1 and ev[2].label == "land (policy)"
    assert ev[3].reason == "not run: step 'wait centroid_within' failed"
    up_m = -run.traj.pos_ned_m[-1, :, 2]
    assert np.all(up_m < offline.LANDED_M)  # every vehicle down when the land step ended
    assert np.all(run.traj.thrust_norm[-1] == 0.0)


@pytest.mark.parametrize(
    ("steps", "reason"),
    [
        ([st.Takeoff(2.0)], "not armed (arm first)"),
        ([st.Hold(1.0), st.Disarm(), st.Hold(1.0)], "the vehicles are airborne (land first)"),
    ],
)
def test_a_flight_step_the_swarm_cannot_do_fails_the_mission_and_lands(
    steps: list, reason: str
) -> None:
    run = offline.fly_steps(SWARM, steps)
    failed = [e for e in run.events if e.result == "failed"]
    assert run.outcome == "failed" and [e.reason for e in failed] == [reason]
    # a flight step's policy: the swarm lands in its place; the later steps never run
    after = run.events[run.events.index(failed[0]) + 1 :]
    assert (after[0].label, after[0].result, after[0].index) == (
        "land (policy)",
        "done",
        failed[0].index,
    )
    assert (
        all(e.result == "skipped" for e in after[1:]) and len(after) == len(steps) - failed[0].index
    )
