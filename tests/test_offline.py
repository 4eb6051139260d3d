"""The offline closed loop on the paper's scenario, ten random vehicles, both inner-loop forms."""

from __future__ import annotations

import subprocess
import sys
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from coordinator import offline, swarmfile
from coordinator.law import formation as F
from coordinator.law import reference as R
from coordinator.law import topologies as G
from coordinator.mission import file as mission_file
from vehiclesim import dynamics
from vehiclesim.attitude import attitude_torque
from vehiclesim.params import InnerLoopGains

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "configs/missions/paper.toml"


@cache
def _run(law: str, topology: str, inner: str = "split") -> offline.Trajectory:
    traj = offline.simulate(
        mission_file.load_mission(MISSION), law=law, topology=topology, inner=inner
    )
    assert traj is not None
    return traj


@cache
def _metrics(law: str, topology: str) -> dict[str, offline.PhaseMetrics]:
    return {m.label.split(" ", 1)[1]: m for m in offline.metrics_of(_run(law, topology))}


@pytest.mark.parametrize("topology", ["directed_cycle", "chain"])
@pytest.mark.parametrize("law", ["A", "B"])
def test_paper_scenario_forms_and_tracks(law: str, topology: str) -> None:
    m = _metrics(law, topology)
    assert m["form"].time_to_formation_s < 20.0  # below 5 cm, and staying, within 20 s
    for phase in ("form", "hold", "track constant"):
        assert m[phase].final_centroid_m < 0.02
    for phase in m.values():
        assert phase.max_tilt_rad <= np.pi / 10 + 1e-3
        assert phase.min_distance_m > 0.5  # no collision (triangle side 1 m)
    traj = _run(law, topology)
    assert np.all(traj.pos_ned_m[-1, :, 2] == pytest.approx(-2.0, abs=0.01))  # altitude held


def test_law_b_tracks_the_sinusoid_better_than_law_a() -> None:
    for topology in ("directed_cycle", "chain"):
        b = _metrics("B", topology)["track sinusoid"].rms_centroid_m
        a = _metrics("A", topology)["track sinusoid"].rms_centroid_m
        assert b < 0.05
        assert b < a / 5  # law A's centroid loop has no feed-forward: the paper's "bias"


@pytest.mark.parametrize("law", ["A", "B"])
def test_ten_random_vehicles_converge(law: str) -> None:
    swarm = swarmfile.load_swarm(ROOT / "configs/swarms/ten-random.toml")
    g = swarm.build_graph()
    assert g.n == 10 and not g.is_directed()
    traj = offline.simulate_swarm(
        g,
        swarm.build_formation(),
        R.Constant([0.0, 0.0]),
        40.0,
        swarm.initial_pos_ned_m(),
        altitude_m=swarm.altitude_m,
        law=law,
        gains_a=swarm.law.a,
        gains_b=swarm.law.b,
    )
    assert traj is not None
    form = traj.formation_error_m().max(axis=-1)
    assert form[0] > 2.0  # they start far from the decagon
    assert form[-50:].max() < 0.05  # and hold it to 5 cm over the last second
    assert traj.centroid_error_m()[-1] < 0.02


def test_split_and_torque_forms_agree() -> None:
    """Law A flown as attitude target + inner loop (the wire) versus the paper's single torque law.

    While no inner saturation is active the two are the same law; they differ only by the law's
    zero-order hold at 50 Hz (a 10 ms mean delay on ~1 rad/s outer dynamics), the tilt target
    computed as atan(...) instead of p/k3 (second order in the angle, < 1.6 % at pi/10) and the
    thrust at 50 Hz instead of 250 Hz. On the paper's 1-2 m manoeuvres that bounds the position
    difference to a few centimetres: we assert 5 cm, and that the torque form forms just as fast.
    """
    mission = mission_file.load_mission(MISSION)
    split = offline.simulate(mission, law="A", inner="split", duration_s=40.0)
    torque = offline.simulate(mission, law="A", inner="torque", duration_s=40.0)
    assert split is not None and torque is not None
    diff = np.linalg.norm(split.pos_ned_m - torque.pos_ned_m, axis=-1)
    assert diff.max() < 0.05
    assert diff.max() > 1e-6  # they are different computations
    ms, mt = offline.metrics_of(split)[0], offline.metrics_of(torque)[0]
    assert abs(ms.time_to_formation_s - mt.time_to_formation_s) < 1.0


def test_fast_inner_loop_equals_vehiclesim() -> None:
    rng = np.random.default_rng(5)
    gains = InnerLoopGains()
    state = dynamics.initial_state(rng.normal(0, 1, (7, 3)))
    state[:, 6:12] = rng.normal(0, 2.0, (7, 6))
    target = rng.normal(0, 3.0, (7, 3))
    fast = offline.InnerLoopFast(7, gains)(state, target)
    ref = attitude_torque(state, target[:, 0], target[:, 1], target[:, 2], gains)
    np.testing.assert_allclose(fast, ref, atol=1e-12)


def test_batch_equals_single_runs() -> None:
    g, form = G.directed_cycle(3), F.paper_triangle(1.0)
    rng = np.random.default_rng(2)
    starts = np.concatenate([rng.uniform(-3, 3, (4, 3, 2)), np.zeros((4, 3, 1))], axis=-1)
    batch = offline.simulate_swarm(g, form, R.Constant([0, 0]), 5.0, starts, law="B")
    one = offline.simulate_swarm(g, form, R.Constant([0, 0]), 5.0, starts[2], law="B")
    assert batch is not None and one is not None
    assert batch.pos_ned_m.shape == (251, 4, 3, 3)
    np.testing.assert_allclose(batch.pos_ned_m[:, 2], one.pos_ned_m, atol=1e-9)
    per = offline.metrics_of(batch)[0]
    assert per.max_formation_m.shape == (4,)


def test_phase_metrics_on_known_arrays() -> None:
    t = np.arange(0.0, 10.01, 0.5)
    slots = np.array([[1.0, 0.0], [-1.0, 0.0]])
    err = np.where(t < 4.0, 0.2, 0.01)  # vehicle 0 off its slot by err along y until t = 4
    pos = np.zeros((len(t), 2, 2))
    pos[:, 0] = [1.0, 0.0]
    pos[:, 1] = [-1.0, 0.0]
    pos[:, 0, 1] += 2 * err  # the centroid moves by err: each vehicle is err off
    ref = np.zeros((len(t), 2))
    (m,) = offline.phase_metrics(t, pos, ref, slots, [0.5, 0.5], [("all", 0.0, 10.0)])
    assert m.time_to_formation_s == pytest.approx(4.0)
    assert m.max_formation_m == pytest.approx(0.2)
    assert m.final_centroid_m == pytest.approx(0.01)
    assert m.min_distance_m == pytest.approx(np.hypot(2.0, 0.02))


def _formup(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "coordinator", "simulate", *args],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )


def test_cli_simulate_prints_the_table_and_writes_files(tmp_path: Path) -> None:
    r = _formup(str(MISSION), "--law", "B", "--duration", "25", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert "formed s" in r.stdout and "1 form" in r.stdout and "2 track ramp" in r.stdout
    data = np.load(tmp_path / "trajectory.npz")
    assert data["pos_ned_m"].shape == (25 * 50 + 1, 3, 3)
    header = (tmp_path / "trajectory.csv").read_text().splitlines()[0]
    assert header.startswith("t_s,ref_x_m,ref_y_m")


def test_cli_malformed_file_exits_2_with_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "m"\nswarm = 3\n')
    r = _formup(str(bad))
    assert r.returncode == 2
    assert r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr
    assert f"{bad}: swarm: expected a string" in lines[0]


def test_formation_figures_are_the_shared_metrics() -> None:
    from coordinator.law import metrics

    assert offline.formation_errors is metrics.formation_errors
    assert offline.centroid_errors is metrics.centroid_errors
    assert offline.min_distances is metrics.min_distances
