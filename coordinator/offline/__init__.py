"""The offline closed loop: a law against the vehicle dynamics in one process, no network.

Physics at ``physics_hz`` (250 Hz by default): :mod:`vehiclesim.dynamics` (RK4) with the vehicle's
inner loops (:mod:`vehiclesim.attitude`). The law runs at the swarm's ``rate_hz`` with a
zero-order hold, in one of two forms (DESIGN.md, "The split of the paper's law across the wire"):

* ``inner="split"`` -- what flies on the wire: the law's acceleration command becomes an attitude
  target and a normalised thrust (:func:`coordinator.law.outer.attitude_target`, as an autopilot
  receives SET_ATTITUDE_TARGET), held between law ticks; the vehicle's inner loop
  ``tau = -sat(k4 rate) - sat(k3 (angle - angle_d))`` tracks it at physics rate.
* ``inner="torque"`` -- the paper's law as printed: for law A the full per-axis torque
  ``tau = -sat(k4 rate) - sat(k3 angle) +- p`` ((23)-(24), (27)-(28)), for law B the inner loop on
  law B's tilt, both evaluated at physics rate, with eq. (3) for the thrust at physics rate.

Everything is vectorised over a batch of ``B`` independent scenarios of ``N`` vehicles (same
graph, formation and reference; different initial positions), for Monte-Carlo runs and the
benchmark. :func:`phase_metrics` is pure (arrays in, numbers out) and serves the networked demo
too; the formation figures themselves (:func:`formation_errors`, :func:`centroid_errors`,
:func:`min_distances`) are :mod:`coordinator.law.metrics`, re-exported here.

Modules: :mod:`.core` (the trajectory, the error), :mod:`.metrics` (per-phase figures and their
table), :mod:`.loop` (the closed loop), :mod:`.outputs` (files and figures), :mod:`.missions`
(a step list flown offline through the mission interpreter).
"""

from coordinator.law.metrics import centroid_errors, formation_errors, min_distances
from coordinator.mission.interpreter import StepEvent
from coordinator.offline.core import FORMED_M, OfflineError, Trajectory
from coordinator.offline.loop import (
    InnerLoopFast,
    inner_loop_numbers,
    metrics_of,
    simulate,
    simulate_swarm,
)
from coordinator.offline.metrics import PhaseMetrics, format_table, phase_metrics
from coordinator.offline.missions import (
    LANDED_M,
    TAKEOFF_TOL_M,
    TAKEOFF_VZ_TOL_MPS,
    MissionRun,
    fly_mission,
    fly_steps,
    format_timeline,
)
from coordinator.offline.outputs import plot_outputs, require_matplotlib, write_csv, write_outputs

__all__ = [
    "FORMED_M",
    "LANDED_M",
    "TAKEOFF_TOL_M",
    "TAKEOFF_VZ_TOL_MPS",
    "InnerLoopFast",
    "MissionRun",
    "OfflineError",
    "PhaseMetrics",
    "StepEvent",
    "Trajectory",
    "centroid_errors",
    "fly_mission",
    "fly_steps",
    "format_table",
    "format_timeline",
    "formation_errors",
    "inner_loop_numbers",
    "metrics_of",
    "min_distances",
    "phase_metrics",
    "plot_outputs",
    "require_matplotlib",
    "simulate",
    "simulate_swarm",
    "write_csv",
    "write_outputs",
]
