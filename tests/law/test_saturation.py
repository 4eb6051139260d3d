"""Saturations: bounds never exceeded, identity inside, separated/nested bounds, condition (8)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coordinator.errors import GainError
from coordinator.law.saturation import check_pair, nested, sat, separated

reals = st.floats(min_value=-1e9, max_value=1e9, allow_nan=False, allow_infinity=False)
bounds = st.floats(min_value=1e-6, max_value=1e6, allow_nan=False, allow_infinity=False)
gains = st.floats(min_value=0.0, max_value=1e3, allow_nan=False, allow_infinity=False)
layers = st.integers(min_value=1, max_value=5)


@settings(max_examples=300, deadline=None)
@given(s=st.lists(reals, min_size=1, max_size=20), m=bounds)
def test_sat_never_exceeds_its_bound_and_is_identity_inside(s: list[float], m: float) -> None:
    x = np.array(s)
    y = sat(x, m)
    assert np.all(np.abs(y) <= m)
    inside = np.abs(x) <= m
    assert np.array_equal(y[inside], x[inside])
    assert np.array_equal(np.sign(y), np.sign(x))
    outside = ~inside
    assert np.array_equal(np.abs(y[outside]), np.full(outside.sum(), m))


def test_sat_is_odd_and_monotone() -> None:
    x = np.linspace(-10, 10, 2001)
    y = sat(x, 2.5)
    assert np.array_equal(sat(-x, 2.5), -y)
    assert np.all(np.diff(y) >= 0)
    assert sat(np.inf, 1.0) == 1.0 and sat(-np.inf, 1.0) == -1.0


def test_sat_bound_broadcasts_and_must_be_positive() -> None:
    y = sat(np.array([[5.0, -5.0], [0.5, -0.5]]), np.array([1.0, 2.0]))
    assert np.array_equal(y, [[1.0, -2.0], [0.5, -0.5]])
    for bad in (0.0, -1.0, np.nan):
        with pytest.raises(ValueError, match="positive"):
            sat(1.0, bad)


@settings(max_examples=300, deadline=None)
@given(data=st.data(), n=layers)
def test_separated_bounded_by_sum_and_nested_by_outer_level(data: st.DataObject, n: int) -> None:
    states = [np.array(data.draw(st.lists(reals, min_size=3, max_size=3))) for _ in range(n)]
    ks = [data.draw(gains) for _ in range(n)]
    ms = [data.draw(bounds) for _ in range(n)]
    u_sep = separated(states, ks, ms)
    u_nest = nested(states, ks, ms)
    assert u_sep.shape == u_nest.shape == (3,)
    assert np.all(np.abs(u_sep) <= sum(ms) * (1 + 1e-12))
    assert np.all(np.abs(u_nest) <= ms[-1])


@settings(max_examples=200, deadline=None)
@given(data=st.data(), n=layers)
def test_unsaturated_forms_are_the_linear_law(data: st.DataObject, n: int) -> None:
    # small states: no level active, both forms are -sum k_i x_i
    small = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False)
    states = [np.array([data.draw(small)]) for _ in range(n)]
    ks = [data.draw(st.floats(min_value=0.0, max_value=10.0)) for _ in range(n)]
    ms = [10.0 * n * (i + 1) + 1.0 for i in range(n)]  # every partial sum stays inside
    linear = -sum(k * x for k, x in zip(ks, states, strict=True))
    assert np.allclose(separated(states, ks, ms), linear, rtol=1e-12, atol=1e-12)
    assert np.allclose(nested(states, ks, ms), linear, rtol=1e-12, atol=1e-12)


def test_separated_and_nested_numbers() -> None:
    pos, vel = np.array([10.0, 0.1]), np.array([-0.2, 4.0])
    # separated: -(sat(2*pos, 1) + sat(3*vel, 2)) = -([1, 0.2] + [-0.6, 2])
    assert np.allclose(separated([pos, vel], [2.0, 3.0], [1.0, 2.0]), [-0.4, -2.2])
    # nested: -sat(3 vel + sat(2 pos, 1), 2) = -sat([-0.6 + 1, 12 + 0.2], 2)
    assert np.allclose(nested([pos, vel], [2.0, 3.0], [1.0, 2.0]), [-0.4, -2.0])
    with pytest.raises(ValueError, match="same length"):
        separated([pos], [1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="same length"):
        nested([pos, vel], [1.0], [1.0, 2.0])


def test_check_pair_accepts_condition_8() -> None:
    check_pair(3.9, 13.0, 8.0, 12.0)  # LawAGains defaults
    check_pair(2.0, 2.0, 1.0, 1.5)  # k2^2 = 2 k1 exactly is allowed
    check_pair(64.0, 16.0, 40.0, 60.0)  # the inner attitude pair: 256 >= 128


@pytest.mark.parametrize(
    ("args", "names", "gain", "fragment"),
    [
        ((5.0, 3.0, 1.0, 2.0), None, "k_vel", "condition (8)"),
        ((1.0, 3.0, 2.0, 2.0), None, "m_vel", "m_vel > m_pos"),
        ((1.0, 3.0, 3.0, 2.0), None, "m_vel", "m_vel > m_pos"),
        ((-1.0, 3.0, 1.0, 2.0), None, "k_pos", "positive"),
        ((1.0, np.nan, 1.0, 2.0), None, "k_vel", "positive"),
        ((1.0, 3.0, 0.0, 2.0), None, "m_pos", "positive"),
        ((1.0, 3.0, 1.0, np.inf), None, "m_vel", "positive"),
        ((64.0, 10.0, 40.0, 60.0), ("k_angle", "k_rate", "m_angle", "m_rate"), "k_rate", "(8)"),
        ((1.0, 3.0, 40.0, 30.0), ("k_angle", "k_rate", "m_angle", "m_rate"), "m_rate", "m_angle"),
    ],
)
def test_check_pair_names_the_offending_gain(
    args: tuple[float, float, float, float],
    names: tuple[str, str, str, str] | None,
    gain: str,
    fragment: str,
) -> None:
    with pytest.raises(GainError) as info:
        if names is None:
            check_pair(*args)
        else:
            check_pair(*args, names=names)
    assert info.value.gain == gain
    assert str(info.value).startswith(gain + ":")
    assert fragment in str(info.value)


def test_condition_8_saturated_double_integrator_converges() -> None:
    # chi'' = -sat(k2 chi', Mb2) - sat(k1 chi, Mb1) from far away: bounded input, converges to 0
    k1, k2, m1, m2 = 3.9, 13.0, 8.0, 12.0
    check_pair(k1, k2, m1, m2)
    x, v, dt = 10.0, -5.0, 2e-3
    peak = 0.0
    for _ in range(30_000):
        u = float(separated([np.array(v), np.array(x)], [k2, k1], [m2, m1]))
        peak = max(peak, abs(u))
        v += dt * u
        x += dt * v
    assert peak <= m1 + m2
    assert abs(x) < 1e-3 and abs(v) < 1e-3
