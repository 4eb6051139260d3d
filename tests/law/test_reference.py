"""References: exact derivatives against central finite differences, holds and segment timing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coordinator.law import reference as rf
from coordinator.law.reference import Reference, ReferenceSpecError

H_VEL = 1e-5  # s, central difference of the position (error ~ h^2 p'''/6 + eps |p| / h)
H_ACC = 1e-5  # s, central difference of the velocity


def fd_check(ref: Reference, times: np.ndarray, tol_vel: float, tol_acc: float) -> float:
    worst = 0.0
    for t in times:
        s = ref.sample(float(t))
        ahead, behind = ref.sample(float(t) + H_VEL), ref.sample(float(t) - H_VEL)
        vel_fd = (ahead.pos_m - behind.pos_m) / (2 * H_VEL)
        ahead, behind = ref.sample(float(t) + H_ACC), ref.sample(float(t) - H_ACC)
        acc_fd = (ahead.vel_mps - behind.vel_mps) / (2 * H_ACC)
        assert s.pos_m.shape == s.vel_mps.shape == s.acc_mps2.shape == (2,)
        err_v = float(np.max(np.abs(vel_fd - s.vel_mps)))
        err_a = float(np.max(np.abs(acc_fd - s.acc_mps2)))
        assert err_v < tol_vel, (t, vel_fd, s.vel_mps)
        assert err_a < tol_acc, (t, acc_fd, s.acc_mps2)
        worst = max(worst, err_v, err_a)
    return worst


REFS = {
    "constant": rf.Constant((3.0, -1.0)),
    "ramp_smooth": rf.Ramp((0.0, 0.0), (10.0, -4.0), 8.0),
    "ramp_linear": rf.Ramp((1.0, 2.0), (5.0, 2.0), 4.0, smooth=False),
    "sinusoid": rf.Sinusoid((10.0, 0.0), (0.0, 2.0), 12.0, 0.3, drift_mps=(0.5, 0.0)),
    "sinusoid_2axis": rf.Sinusoid((0.0, 0.0), (1.5, 0.7), 5.0, (0.0, math.pi / 2)),
    "circle": rf.Circle((2.0, -3.0), 4.0, 20.0, 1.0),
    "circle_reverse": rf.Circle((0.0, 0.0), 1.0, -3.0),
}


@pytest.mark.parametrize("name", sorted(REFS))
def test_derivatives_match_central_differences(name: str) -> None:
    ref = REFS[name]
    # inside the smooth region (away from a linear ramp's corners at 0 and T)
    times = np.linspace(0.1, 3.9, 23) if name == "ramp_linear" else np.linspace(-1.0, 9.0, 41)
    fd_check(ref, times, tol_vel=1e-6, tol_acc=1e-5)


def test_smooth_ramp_is_quintic_with_zero_end_derivatives() -> None:
    a, b, big_t = np.array([1.0, -2.0]), np.array([7.0, 4.0]), 6.0
    ramp = rf.Ramp(a, b, big_t)
    for t in (0.0, big_t):
        s = ramp.sample(t)
        assert np.allclose(s.vel_mps, 0.0, atol=1e-15) and np.allclose(s.acc_mps2, 0.0, atol=1e-15)
    assert np.array_equal(ramp.sample(-3.0).pos_m, a)
    assert np.allclose(ramp.sample(big_t + 5).pos_m, b)
    mid = ramp.sample(big_t / 2)
    assert np.allclose(mid.pos_m, (a + b) / 2)
    # peak speed of the quintic: 15/8 * |b - a| / T at tau = 1/2; zero acceleration there
    assert np.allclose(mid.vel_mps, 15 / 8 * (b - a) / big_t)
    assert np.allclose(mid.acc_mps2, 0.0, atol=1e-15)
    # the smooth ramp stays C2 across its ends: derivatives continuous at 0 and T
    fd_check(ramp, np.array([0.0, big_t]), tol_vel=1e-6, tol_acc=1e-4)


def test_linear_ramp_constant_speed() -> None:
    ramp = rf.Ramp((0.0, 0.0), (3.0, 4.0), 2.0, smooth=False)
    s = ramp.sample(0.5)
    assert np.allclose(s.pos_m, [0.75, 1.0]) and np.allclose(s.vel_mps, [1.5, 2.0])
    assert np.array_equal(s.acc_mps2, [0.0, 0.0])
    assert np.array_equal(ramp.sample(2.5).vel_mps, [0.0, 0.0])


def test_circle_closed_forms() -> None:
    circ = rf.Circle((1.0, 1.0), 2.0, 8.0)
    w = 2 * math.pi / 8.0
    for t in np.linspace(0, 8, 9):
        s = circ.sample(float(t))
        rel = s.pos_m - [1.0, 1.0]
        assert np.hypot(*rel) == pytest.approx(2.0)
        assert np.hypot(*s.vel_mps) == pytest.approx(2.0 * w)
        assert np.allclose(s.acc_mps2, -(w**2) * rel)
    # positive period turns from +x towards +y
    assert circ.sample(2.0).pos_m == pytest.approx([1.0, 3.0])
    assert rf.Circle((0, 0), 1.0, -8.0).sample(2.0).pos_m == pytest.approx([0.0, -1.0])


def paper_like_schedule() -> rf.Piecewise:
    # the paper's scenario: hold at the origin, displace along x, sinusoid in y, hold
    return rf.Piecewise(
        [
            (10.0, rf.Constant((0.0, 0.0))),
            (8.0, rf.Ramp((0.0, 0.0), (5.0, 0.0), 8.0)),
            (20.0, rf.Sinusoid((5.0, 0.0), (0.0, 1.0), 10.0, drift_mps=(0.25, 0.0))),
            (5.0, rf.Constant((10.0, 0.0))),
        ]
    )


def test_piecewise_uses_segment_local_time() -> None:
    pw = paper_like_schedule()
    assert pw.duration_s == 43.0
    assert pw.starts_s == (0.0, 10.0, 18.0, 38.0)
    assert [pw.segment_at(t) for t in (-1, 0, 9.99, 10, 17.9, 18, 37.9, 38, 50)] == [
        0,
        0,
        0,
        1,
        1,
        2,
        2,
        3,
        3,
    ]
    ramp_mid = pw.sample(14.0)
    assert ramp_mid.pos_m == pytest.approx([2.5, 0.0])
    sin_seg = pw.sample(18.0 + 2.5)  # quarter period into the sinusoid
    assert sin_seg.pos_m == pytest.approx([5.0 + 0.25 * 2.5, 1.0])
    assert sin_seg.vel_mps == pytest.approx([0.25, 0.0], abs=1e-12)
    assert pw.sample(20.0).vel_mps == pytest.approx(
        [0.25, 2 * math.pi / 10 * math.cos(2 * math.pi * 2 / 10)]
    )


def test_piecewise_holds_the_last_value_with_zero_derivatives() -> None:
    pw = rf.Piecewise([(2.0, rf.Constant((0.0, 0.0))), (3.0, rf.Circle((0.0, 0.0), 1.0, 4.0))])
    end = rf.Circle((0.0, 0.0), 1.0, 4.0).sample(3.0)
    for t in (5.0, 6.0, 100.0):
        s = pw.sample(t)
        assert np.array_equal(s.pos_m, end.pos_m)
        assert np.array_equal(s.vel_mps, [0.0, 0.0]) and np.array_equal(s.acc_mps2, [0.0, 0.0])
    assert pw.sample(4.999).vel_mps != pytest.approx([0.0, 0.0])
    before = pw.sample(-1.0)
    assert np.array_equal(before.pos_m, [0.0, 0.0]) and np.array_equal(before.vel_mps, [0, 0])


def test_piecewise_derivatives_inside_segments_and_jumps() -> None:
    pw = paper_like_schedule()
    times = np.concatenate(
        [
            np.linspace(0.5, 9.5, 5),
            np.linspace(10.5, 17.5, 7),
            np.linspace(18.5, 37.5, 9),
            [40.0, 60.0],
        ]
    )
    fd_check(pw, times, tol_vel=1e-6, tol_acc=1e-5)
    jumps = pw.jumps()
    assert [j[0] for j in jumps] == [10.0, 18.0, 38.0]
    assert jumps[0][1:] == (0.0, 0.0)  # constant -> smooth ramp: continuous
    assert jumps[1][1] == 0.0 and jumps[1][2] == pytest.approx(math.hypot(0.25, 2 * math.pi / 10))
    assert jumps[2][1] == pytest.approx(0.0, abs=1e-9)  # sinusoid ends at (10, sin(4 pi)) = (10, 0)


def test_sample_series_shapes() -> None:
    pos, vel, acc = rf.sample_series(REFS["circle"], np.linspace(0, 1, 11))
    assert pos.shape == vel.shape == acc.shape == (11, 2)
    assert np.array_equal(pos[3], REFS["circle"].sample(0.3).pos_m)


def test_specification_errors() -> None:
    with pytest.raises(ReferenceSpecError, match="duration"):
        rf.Ramp((0, 0), (1, 1), 0.0)
    with pytest.raises(ReferenceSpecError, match="period"):
        rf.Sinusoid((0, 0), (1, 1), -1.0)
    with pytest.raises(ReferenceSpecError, match="pair"):
        rf.Constant((1.0, 2.0, 3.0))
    with pytest.raises(ReferenceSpecError, match="radius"):
        rf.Circle((0, 0), 0.0, 1.0)
    with pytest.raises(ReferenceSpecError, match="segment"):
        rf.Piecewise([])
    with pytest.raises(ReferenceSpecError, match="segment 1 duration"):
        rf.Piecewise([(1.0, rf.Constant((0, 0))), (-2.0, rf.Constant((0, 0)))])
    with pytest.raises(ReferenceSpecError, match="not a reference"):
        rf.Piecewise([(1.0, "circle")])  # type: ignore[list-item]
    assert isinstance(rf.Constant((0, 0)), Reference)
