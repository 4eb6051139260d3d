"""The disturbance observer over the wire: formup's law A against vehiclesim's PX4 personality with
PX4 SIH's attitude-estimate tilt error (``--estimator px4-sih --estimator-tilt``: each vehicle
flies its attitude estimate, off the truth by a per-boot tilt, so it drifts while it reports a
level attitude), on sim time.

One flight of the short mission (form 15 s, a 10 s ramp, hold 12 s) with the px4 profile's law A
(its gains written into the swarm file) without its observer (``k_obs = 0``), then a law step that
turns the observer on (``k_obs`` 2 rad/s), an 8 s hold to settle and a 12 s hold measured: both
holds see the same vehicles' tilts (one boot, one seed). The vehicles damp on the derivative of
their position (``velocity_source = "position"``, the px4 default), so the tilt is the only bias
left. Without the observer law A holds each tilt ``theta`` with a steady formation offset
``k3 theta / (k_pos mu)`` (:mod:`coordinator.law.terms`); the observer estimates, from each
vehicle's position and reported attitude, the acceleration that attitude does not explain, and
the attitude target cancels it. What is asserted: the measured hold's formation RMS is below
0.8 times the first hold's and its centroid RMS below 0.7 times, and no pair comes closer than
0.5 m after the form step.

Why one flight: vehiclesim's sim time runs free on the ground and in the takeoff (vehiclesim.sync),
so the tilt's wander a flight meets depends on the machine's load; two flights (with and without)
met different wanders, and a fresh-clone run under a CPU hog measured 9.9 cm without the
observer where the same seed gives 17.2 on an idle machine. Measured (2026-12-17, the px4
profile's law A, vehiclesim's tilt error with its shared part, ``TiltError.common`` 0.45): first
hold -> measured hold, formation / centroid RMS, seed 0: 16.4 -> 6.6 / 8.2 -> 3.9 cm; seed 1:
21.6 -> 7.8 / 15.3 -> 5.3; seed 2 (this test's): 17.3 -> 9.3 / 13.2 -> 6.1, the same with one
CPU hog; seed 3: 27.0 -> 8.3 / 24.4 -> 5.8; seed 4: 13.8 -> 8.7 / 10.9 -> 7.2; seed 5: 23.6 ->
9.6 / 21.4 -> 5.8: ratios 0.31-0.63 and 0.24-0.66, closest pair after the form step 0.48-0.87 m
(seed 2: 0.77). With the position and velocity error alone (no tilt) law A holds 5.5 cm (centroid
2.9), with or without the observer (6.0 / 3.0): what the observer leaves is that error and the
part of the modelled tilt that moves faster than it follows (vehiclesim's tilt wanders by about
1 deg with a correlation time of 2.8 s in roll; PX4 SITL's own drift is slower: there the
observer's hold is 5.6-8.4 cm, docs/sitl-figures.md).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from coordinator.law.gains import PROFILE_GAINS
from tests.integration.e2e_helpers import SHORT_MISSION_STEPS, fly

pytestmark = [pytest.mark.integration]

#: vehiclesim's estimator error, with the attitude estimate's tilt (vehiclesim.estimator: a
#: per-boot tilt of RMS 1.39 deg per vehicle and axis, and a wander of about 1 deg about it)
SIM_OPTIONS = ("--estimator", "px4-sih", "--estimator-tilt", "--seed", "2")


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
    assert off.rms_formation_m > 0.08  # the tilts cost law A a visible offset
    assert on.rms_formation_m < 0.8 * off.rms_formation_m
    assert on.rms_centroid_m < 0.7 * off.rms_centroid_m
    assert min(r.min_distance_m for r in f.rows[1:]) > 0.5
