"""The disturbance observer over the wire: formup's law A against vehiclesim's PX4 personality with
PX4 SIH's attitude-estimate trim (``--estimator px4-sih-trim --estimator-tilt``: PX4 SIH's
position and velocity error, and each vehicle flying its attitude estimate, off the truth by a
constant per-boot tilt of RMS 1.39 deg, so it drifts while it reports a level attitude), on sim
time.

One flight of the short mission (form 15 s, a 10 s ramp, hold 12 s) with the px4 profile's law A
(its gains written into the swarm file) without its observer (``k_obs = 0``), then a law step that
turns the observer on (``k_obs`` 2 rad/s), an 8 s hold to settle and a 12 s hold measured: both
holds see the same vehicles' trims. The vehicles damp on the derivative of their position
(``velocity_source = "position"``, the px4 default), so the trim is the only bias left. Without
the observer law A holds each trim ``theta`` with a steady formation offset ``k3 theta / (k_pos
mu)`` (:mod:`coordinator.law.terms`); the observer estimates, from each vehicle's position and
reported attitude, the acceleration that attitude does not explain, and the attitude target
cancels it. What is asserted: the first hold's formation RMS is above 8 cm, the measured hold's
below 6 cm, below 0.6 times the first's, its centroid RMS below 0.5 times, and no pair comes
closer than 0.5 m after the form step.

Measured (2026-12-17, the px4 profile's law A): first hold -> measured hold, formation / centroid
RMS, seed 0: 18.5 -> 2.4 / 9.9 -> 1.8 cm; seed 1: 9.9 -> 4.2 / 9.5 -> 2.1; seed 2 (this test's):
12.2 -> 3.7 / 9.1 -> 2.0, and twice with three CPU hogs 11.4 -> 3.6 / 8.4 -> 2.1 and 12.9 -> 3.4 /
10.0 -> 2.0; seed 3:
15.4 -> 3.1 / 10.2 -> 2.1: ratios 0.13-0.43 and 0.18-0.26, closest pair after the form step
0.68-0.88 m (seed 2: 0.74).

Why the trim model and one flight: vehiclesim's sim time runs free on the ground and in the
takeoff (vehiclesim.sync), so the tilt's *wander* (``--estimator px4-sih``) a flight meets
depends on the machine's load. With the wander, two flights (with and without the observer) met
different wanders, and a fresh-clone run under a CPU hog measured 9.9 cm without the observer
where an idle machine gives 17.2; in one flight with the wander the first hold measured 8.6 cm
under that load (17.3 idle) and the observer then gained nothing on the formation (8.6 cm). The
wander moves faster than the observer follows (its correlation time is 2.8 s in roll), which the
observer is not built to cancel; PX4 SITL's own drift is slower, and there the observer's hold is
5.6-8.4 cm (docs/sitl-figures.md).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from coordinator.law.gains import PROFILE_GAINS
from tests.integration.e2e_helpers import SHORT_MISSION_STEPS, fly

pytestmark = [pytest.mark.integration]

#: vehiclesim's estimator error, with the attitude estimate's trim (vehiclesim.estimator: a
#: per-boot tilt of RMS 1.39 deg per vehicle and axis, without PX4 SIH's wander about it)
SIM_OPTIONS = ("--estimator", "px4-sih-trim", "--estimator-tilt", "--seed", "2")


#: the short mission's form step and ramp, a hold without the observer, the law step that turns
#: it on (the px4 profile's k_obs; the rest of the law as flown), a hold to settle, a hold measured
MISSION_STEPS = (
    *SHORT_MISSION_STEPS,
    {"kind": "law", "law": "A", "gains": {"k_obs": PROFILE_GAINS["px4"][0].k_obs}},
    {"kind": "hold", "duration_s": 8.0},
    {"kind": "hold", "duration_s": 12.0},
)


@pytest.mark.timeout(300)
def test_the_observer_cancels_the_attitude_estimates_tilt(tmp_path: Path) -> None:
    k_obs = PROFILE_GAINS["px4"][0].k_obs
    assert k_obs > 0
    law_a = dataclasses.asdict(dataclasses.replace(PROFILE_GAINS["px4"][0], k_obs=0.0))
    f = fly(tmp_path, "directed_cycle", "px4", sync=True, tag="obs", law_a=law_a,
            steps=MISSION_STEPS, velocity_source="position", sim_options=SIM_OPTIONS,
            tilt_max_deg=None)  # fmt: skip
    assert f.rc == 0, f.output[-3000:]
    labels = [r.label for r in f.rows]
    assert labels == ["1 form", "2 track ramp", "3 hold", "5 hold", "6 hold"], f.output[-3000:]
    off, on = f.rows[2], f.rows[4]
    print(f"hold without the observer: formation {off.rms_formation_m * 100:.1f} cm, centroid "
          f"{off.rms_centroid_m * 100:.1f} cm; with it (k_obs {k_obs:g}): "
          f"{on.rms_formation_m * 100:.1f} / {on.rms_centroid_m * 100:.1f} cm")  # fmt: skip
    assert off.rms_formation_m > 0.08  # the trims cost law A a visible offset
    assert on.rms_formation_m < min(0.06, 0.6 * off.rms_formation_m)
    assert on.rms_centroid_m < 0.5 * off.rms_centroid_m
    assert min(r.min_distance_m for r in f.rows[1:]) > 0.5
