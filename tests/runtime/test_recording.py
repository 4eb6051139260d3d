"""The supervisor's recording stays within its budget by halving its rate, never its span."""

from __future__ import annotations

import numpy as np

from coordinator.runtime.supervisor import RECORD_BUDGET_BYTES, Recording


def _fly(rec: Recording, ticks: int, n: int = 3) -> list[int]:
    sizes = []
    for k in range(ticks):
        if rec.due():
            z = np.full((n, 3), float(k))
            rec.append(k * 0.05, z, z, np.zeros(2), np.zeros((n, 2)))
        sizes.append(len(rec.t_s))
    return sizes


def test_a_full_recording_halves_its_samples_and_its_rate() -> None:
    rec = Recording(max_samples=64)
    sizes = _fly(rec, 1000)
    assert max(sizes) < 64  # never holds max_samples after an append
    # 1000 ticks into < 64 samples: the stride doubled 4 times, to 16 (63 samples: 0, 16, ... 992)
    assert rec.stride == 16 and len(rec.t_s) == 63
    t = np.array(rec.t_s)
    # the whole span, evenly spaced at the current stride (tick k at k * 0.05 s)
    assert t[0] == 0.0 and t[-1] >= (1000 - rec.stride) * 0.05
    assert np.allclose(np.diff(t), rec.stride * 0.05)
    # every series was decimated alike: sample j holds the values of tick t_j / 0.05
    ticks = np.round(t / 0.05)
    assert np.array_equal(np.array([p[0, 0] for p in rec.pos_ned_m]), ticks)
    assert len(rec.euler_rad) == len(rec.ref_m) == len(rec.slots_m) == len(t)


def test_the_budget_sizes_the_recording_by_vehicle_count() -> None:
    few, many = Recording.samples_for(3), Recording.samples_for(1000)
    assert few > 100 * many / 3.5  # ~ inversely proportional to N
    # 8 floats per vehicle and sample, within the budget
    assert 8 * 8 * 1000 * many <= RECORD_BUDGET_BYTES
    assert Recording.samples_for(10**9) == 1000  # never below 1000 samples
