"""coordinator.law.geodesy: WGS-84 closed forms, round trips, the vehicle -> swarm frame map."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coordinator.law import geodesy as geo

HOME = geo.Geodetic(47.397742, 8.545594, 488.0)  # PX4 SITL's default home


def test_ecef_of_closed_form_points() -> None:
    np.testing.assert_allclose(
        geo.geodetic_to_ecef(0.0, 0.0, 0.0), [geo.WGS84_A_M, 0, 0], atol=1e-9
    )
    np.testing.assert_allclose(geo.geodetic_to_ecef(90.0, 0.0, 0.0), [0, 0, geo.WGS84_B_M],
                               atol=1e-6)  # fmt: skip
    np.testing.assert_allclose(geo.geodetic_to_ecef(0.0, 90.0, 100.0),
                               [0, geo.WGS84_A_M + 100.0, 0], atol=1e-6)  # fmt: skip


def test_geodetic_round_trip_below_a_micrometre() -> None:
    rng = np.random.default_rng(7)
    lat = rng.uniform(-85, 85, 200)
    lon = rng.uniform(-180, 180, 200)
    alt = rng.uniform(-100, 5000, 200)
    la, lo, al = geo.ecef_to_geodetic(geo.geodetic_to_ecef(lat, lon, alt))
    # 1e-6 m in latitude is 9e-12 deg
    assert np.max(np.abs(la - lat)) < 1e-11
    assert np.max(np.abs(((lo - lon) + 180) % 360 - 180)) < 1e-11
    assert np.max(np.abs(al - alt)) < 1e-6


def test_north_and_east_scale_are_the_wgs84_radii_of_curvature() -> None:
    phi = math.radians(HOME.lat_deg)
    s2 = math.sin(phi) ** 2
    m = geo.WGS84_A_M * (1 - geo.WGS84_E2) / (1 - geo.WGS84_E2 * s2) ** 1.5 + HOME.alt_m
    n = geo.WGS84_A_M / math.sqrt(1 - geo.WGS84_E2 * s2) + HOME.alt_m
    dlat = 1e-5  # ~1.1 m
    ned = geo.geodetic_to_ned(HOME.lat_deg + dlat, HOME.lon_deg, HOME.alt_m, HOME)
    assert ned[0] == pytest.approx(m * math.radians(dlat), rel=1e-5)
    ned = geo.geodetic_to_ned(HOME.lat_deg, HOME.lon_deg + dlat, HOME.alt_m, HOME)
    assert ned[1] == pytest.approx(n * math.cos(phi) * math.radians(dlat), rel=1e-5)


def test_tangent_plane_is_rigid_and_curves_below_by_d2_over_2r() -> None:
    same = geo.shift(HOME, [0.0, 0.0, 0.0])
    assert (same.lat_deg, same.lon_deg, same.alt_m) == pytest.approx(
        (HOME.lat_deg, HOME.lon_deg, HOME.alt_m), abs=1e-9
    )
    # a point 1 km north at the same height is below the tangent plane by ~ d^2 / (2 R)
    p = geo.geodetic_to_ned(HOME.lat_deg + 1000 / 111_200, HOME.lon_deg, HOME.alt_m, HOME)
    d = math.hypot(p[0], p[1])
    assert p[2] == pytest.approx(d * d / (2 * 6.37e6), rel=0.01)
    # rigid: the NED vector has the length of the ECEF chord
    chord = geo.geodetic_to_ecef(HOME.lat_deg + 1000 / 111_200, HOME.lon_deg, HOME.alt_m) - (
        geo.geodetic_to_ecef(HOME.lat_deg, HOME.lon_deg, HOME.alt_m)
    )
    assert np.linalg.norm(p) == pytest.approx(np.linalg.norm(chord), abs=1e-9)


def test_ned_to_geodetic_inverts_geodetic_to_ned_within_10_km() -> None:
    rng = np.random.default_rng(3)
    ned = rng.uniform(-10_000, 10_000, (100, 3)) * [1, 1, 0.01]
    lat, lon, alt = geo.ned_to_geodetic(ned, HOME)
    back = geo.geodetic_to_ned(lat, lon, alt, HOME)
    assert np.max(np.abs(back - ned)) < 1e-6


@pytest.mark.parametrize("east_m", [5.0, 3000.0])
def test_vehicle_local_to_swarm_matches_the_geodetic_path(east_m: float) -> None:
    """t + R l equals the point's geodetic position seen from the swarm origin (full vertical)."""
    origin_i = geo.shift(HOME, [0.0, east_m, -1.5])
    xf = geo.transform_between(origin_i, HOME, "swarm")
    assert xf.t_ned_m == pytest.approx((0.0, east_m, -1.5), abs=1e-6)
    rng = np.random.default_rng(11)
    for local in rng.uniform(-50, 50, (20, 3)):
        lat, lon, alt = geo.ned_to_geodetic(local, origin_i)
        want = geo.geodetic_to_ned(lat, lon, alt, HOME)
        assert xf.pos_to_swarm(*local) == pytest.approx(tuple(want), abs=1e-6)
        assert xf.pos_to_local(*xf.pos_to_swarm(*local)) == pytest.approx(tuple(local), abs=1e-9)
        v = xf.vel_to_swarm(*local)
        assert math.hypot(*v) == pytest.approx(math.hypot(*local), rel=1e-12)  # a rotation
        assert xf.vel_to_local(*v) == pytest.approx(tuple(local), abs=1e-9)


def test_own_origin_vertical_keeps_the_local_down_and_inverts() -> None:
    origin_i = geo.shift(HOME, [3.0, 5.0, -2.0])  # its GPS height 2 m above the swarm's
    xf = geo.transform_between(origin_i, HOME)  # vertical = "own_origin"
    p = xf.pos_to_swarm(1.0, 2.0, -2.5)
    assert p == pytest.approx((4.0, 7.0, -2.5), abs=1e-5)  # 2.5 m above its own origin
    assert xf.pos_to_local(*p) == pytest.approx((1.0, 2.0, -2.5), abs=1e-12)
    assert xf.vel_to_local(*xf.vel_to_swarm(0.5, -0.2, 0.1)) == pytest.approx((0.5, -0.2, 0.1))


def test_swarm_frame_adopts_the_first_origin_and_refuses_a_far_one() -> None:
    f = geo.SwarmFrame()
    with pytest.raises(ValueError, match="not known"):
        f.transform_for(HOME)
    assert f.adopt(HOME, "vehicle 1") and f.origin_source == "vehicle 1"
    other = geo.shift(HOME, [0.0, 5.0, 0.0])
    assert not f.adopt(other, "vehicle 2")  # the first one stays
    assert f.transform_for(other).t_ned_m == pytest.approx((0.0, 5.0, 0.0), abs=1e-5)
    with pytest.raises(ValueError, match="m from the swarm origin"):
        f.transform_for(geo.Geodetic(0.0, 0.0, 0.0))
    shared = geo.SwarmFrame("shared_local")
    assert shared.transform_for(other) is geo.IDENTITY
    with pytest.raises(ValueError, match="frame kind"):
        geo.SwarmFrame("mocap")
