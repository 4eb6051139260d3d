"""Offline runner speed: the paper scenario vs real time, and a 1000-vehicle vectorised batch.

Figures (medians of repeated runs, measured in the same process):
* paper scenario (3 vehicles, law A and B, 250 Hz physics, 50 Hz law): simulated s per wall s
  (and per CPU s: the figure that other processes on a shared machine disturb least), against
  its ceiling, the physics alone (``Stepper.step`` for 3 vehicles, 250 steps per simulated s);
* a batch of 333 paper scenarios (999 vehicles, law B, dynamics + inner loop + law, no
  recording): vehicle-steps per second, against a plain per-vehicle Python loop (the same
  dynamics and inner loop called one vehicle at a time, law included) as the baseline.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from coordinator import offline
from coordinator.law.law_b import LawB
from coordinator.law.outer import tilt_targets
from coordinator.mission import file as mission_file
from vehiclesim import dynamics
from vehiclesim.params import InnerLoopGains, VehicleParams


def _paper_speed(law: str, repeats: int = 3, duration_s: float = 60.0) -> tuple[float, float]:
    """(wall, CPU) simulated seconds per second, medians."""
    mission = mission_file.load_default_mission()
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        offline.simulate(mission, law=law, duration_s=duration_s, record=False)  # type: ignore[arg-type]
        wall.append(duration_s / (time.perf_counter() - t0))
        cpu.append(duration_s / (time.process_time() - c0))
    return statistics.median(wall), statistics.median(cpu)


def _physics_ceiling(repeats: int = 3, steps: int = 5000) -> float:
    """Simulated s per wall s of the 3-vehicle physics alone at 250 Hz (no law, no inner loop)."""
    state = dynamics.initial_state(mission_file.load_default_mission().swarm.initial_pos_ned_m())
    stepper, params = dynamics.stepper(3), VehicleParams()
    thrust, tau = np.full(3, params.g_mps2), np.zeros((3, 3))
    speeds = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            stepper.step(state, thrust, tau, 0.004, params, None, out=state)
        speeds.append(steps * 0.004 / (time.perf_counter() - t0))
    return statistics.median(speeds)


def _batch_speed(n_scen: int = 333, duration_s: float = 4.0, repeats: int = 3) -> float:
    mission = mission_file.load_default_mission()
    sw = mission.swarm
    rng = np.random.default_rng(0)
    starts = np.repeat(sw.initial_pos_ned_m()[None], n_scen, axis=0)
    starts[..., :2] += rng.uniform(-0.5, 0.5, (n_scen, 3, 2))
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        offline.simulate_swarm(
            sw.build_graph(),
            sw.build_formation(),
            mission.reference,
            duration_s,
            starts,
            law="B",
            gains_b=sw.law.b,
            record=False,
        )
        rates.append(n_scen * 3 * duration_s * 250 / (time.perf_counter() - t0))
    return statistics.median(rates)


def _loop_baseline(n_vehicles: int = 999, ticks: int = 4) -> float:
    """Per-vehicle loop: each vehicle's law, inner loop and dynamics step called one by one."""
    mission = mission_file.load_default_mission()
    sw = mission.swarm
    graph = sw.build_graph()
    law = LawB(graph, sw.build_formation(), sw.law.b)
    params, gains = VehicleParams(), InnerLoopGains()
    n_scen = n_vehicles // 3
    states = [dynamics.initial_state(sw.initial_pos_ned_m()) for _ in range(n_scen)]
    rows = [[s[i : i + 1].copy() for i in range(3)] for s in states]
    inner = offline.InnerLoopFast(1, gains)
    stepper = dynamics.stepper(1)
    t0 = time.perf_counter()
    for k in range(ticks):
        ref = mission.reference.sample(k / 50)
        for scen in rows:
            xy = np.concatenate([r[:, 0:2] for r in scen])
            vxy = np.concatenate([r[:, 3:5] for r in scen])
            acc = law(xy, vxy, ref).acc_cmd_mps2
            for i, row in enumerate(scen):
                roll, pitch = tilt_targets(acc[i], 0.0, gains.tilt_max_rad)  # the law's outer loop
                target = np.array([[roll, pitch, 0.0]])
                for _ in range(5):
                    tau = inner(row, target)
                    stepper.step(row, 9.81, tau, 0.004, params, None, out=row)
    wall = time.perf_counter() - t0
    return n_scen * 3 * ticks * 5 / wall


def main() -> None:
    a, a_cpu = _paper_speed("A")
    b, b_cpu = _paper_speed("B")
    ceiling = _physics_ceiling()
    print(
        f"paper scenario, law A: {a:7.1f} x real time ({a_cpu:.1f} x per CPU s; median of 3, "
        "250 Hz physics, 50 Hz law)"
    )
    print(f"paper scenario, law B: {b:7.1f} x real time ({b_cpu:.1f} x per CPU s)")
    print(
        f"physics alone (3 vehicles, 250 Hz): {ceiling:7.1f} x real time; the physics is "
        f"{a / ceiling:.0%} (A) and {b / ceiling:.0%} (B) of the closed loop's time"
    )
    batch = _batch_speed()
    base = statistics.median(_loop_baseline() for _ in range(3))
    print(f"batch of 333 scenarios (999 vehicles), law B: {batch:.3g} vehicle-steps/s")
    print(f"per-vehicle Python loop baseline:            {base:.3g} vehicle-steps/s")
    print(
        f"ratio batch / loop: {batch / base:.0f}x; batch vs real time at 250 Hz: "
        f"{batch / (999 * 250):.1f}x for 999 vehicles"
    )


if __name__ == "__main__":
    main()
