"""The disturbance observer over the wire: formup's law A against vehiclesim's PX4 personality with
PX4 SIH's attitude-estimate tilt error (``--estimator px4-sih --estimator-tilt``: each vehicle
flies its attitude estimate, off the truth by a per-boot tilt, so it drifts while it reports a
level attitude), on sim time.

The same short mission (form 15 s, a 10 s ramp, hold 12 s) twice, with the px4 profile's law A
(its gains written into the swarm file) with its observer (``k_obs`` 2 rad/s) and without it
(``k_obs = 0``), the same seed (the same tilts). The vehicles damp on the derivative of their
position (``velocity_source = "position"``, the px4 default), so the tilt is the only bias left.
Without the observer law A holds each tilt ``theta`` with a steady formation offset
``k3 theta / (k_pos mu)`` (:mod:`coordinator.law.terms`); the observer estimates, from each
vehicle's position and reported attitude, the acceleration that attitude does not explain, and
the attitude target cancels it. What is asserted: the hold's formation RMS falls by 20 % and its
centroid RMS by 30 % at least, and no pair comes closer than 0.5 m after the form step.

Measured (2026-12-17, the px4 profile's law A, vehiclesim's tilt error with its shared part,
:class:`vehiclesim.estimator.TiltError` ``common`` 0.45): hold formation / centroid RMS without
-> with the observer, seed 0: 17.3 -> 7.4 / 9.8 -> 6.1 cm; seed 1: 21.6 -> 9.6 / 15.3 -> 5.4;
seed 2 (this test's): 17.2 -> 12.0 / 13.2 -> 5.1; seed 3: 26.9 -> 8.6 / 24.5 -> 6.4; seed 4:
15.7 -> 8.2 / 11.4 -> 4.2: ratios 0.32-0.70 (median 0.44) and 0.26-0.63 (median 0.37), closest
pair after the form step 0.77-0.83 m. The bounds are the worst seed's with a margin. Before the
shared part (independent vehicles) seed 2 gave 18.6 -> 11.0 and 15.5 -> 4.7 cm. With the position
and velocity error alone (no tilt) the same hold is 5.5 cm (centroid 2.9), with or without the
observer (6.0 / 3.0): what the observer leaves is that error and the part of the modelled tilt
that moves faster than it follows (vehiclesim's tilt wanders by about 1 deg with a correlation
time of 2.8 s in roll; PX4 SITL's own drift is slower: there the observer's hold is 5.6-8.4 cm,
docs/sitl-figures.md).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from coordinator.law.gains import PROFILE_GAINS
from tests.integration.e2e_helpers import Flight, fly

pytestmark = [pytest.mark.integration]

#: vehiclesim's estimator error, with the attitude estimate's tilt (vehiclesim.estimator: a
#: per-boot tilt of RMS 1.39 deg per vehicle and axis, and a wander of about 1 deg about it)
SIM_OPTIONS = ("--estimator", "px4-sih", "--estimator-tilt", "--seed", "2")


def _law_a(k_obs: float) -> dict[str, float]:
    return dataclasses.asdict(dataclasses.replace(PROFILE_GAINS["px4"][0], k_obs=k_obs))


def _fly(tmp: Path, k_obs: float) -> Flight:
    f = fly(tmp, "directed_cycle", "px4", sync=True, tag=f"obs-{k_obs:g}", law_a=_law_a(k_obs),
            velocity_source="position", sim_options=SIM_OPTIONS, tilt_max_deg=None)  # fmt: skip
    assert f.rc == 0, f.output[-3000:]
    assert [r.label for r in f.rows] == ["1 form", "2 track ramp", "3 hold"], f.output[-3000:]
    return f


@pytest.mark.timeout(300)
def test_the_observer_cancels_the_attitude_estimates_tilt(tmp_path: Path) -> None:
    k_obs = PROFILE_GAINS["px4"][0].k_obs
    assert k_obs > 0
    off = _fly(tmp_path, 0.0).rows[-1]
    on_flight = _fly(tmp_path, k_obs)
    on = on_flight.rows[-1]
    print(f"hold without the observer: formation {off.rms_formation_m * 100:.1f} cm, centroid "
          f"{off.rms_centroid_m * 100:.1f} cm; with it (k_obs {k_obs:g}): "
          f"{on.rms_formation_m * 100:.1f} / {on.rms_centroid_m * 100:.1f} cm")  # fmt: skip
    assert off.rms_formation_m > 0.10  # the tilts cost law A a visible offset
    assert on.rms_formation_m < 0.8 * off.rms_formation_m
    assert on.rms_centroid_m < 0.7 * off.rms_centroid_m
    assert min(r.min_distance_m for r in on_flight.rows[1:]) > 0.5
