"""Telemetry schedule rates and message contents."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from vehiclesim import personality as pers
from vehiclesim import telemetry as tel
from vehiclesim.schedule import COLUMN, MSG_GPS_GLOBAL_ORIGIN, STREAMED, Schedule
from vehiclesim.snapshot import Snapshot, VehicleStatus, _origins, body_rates


def test_schedule_rates_over_ten_seconds_at_250_hz():
    sched = Schedule(3, dict(pers.PX4.default_rates_hz))
    counts = np.zeros((3, len(STREAMED)), dtype=int)
    for k in range(1, 2501):
        counts += sched.due(k / 250.0)
    for msg_id, hz in pers.PX4.default_rates_hz.items():
        assert np.all(np.abs(counts[:, COLUMN[msg_id]] - 10 * hz) <= 1), msg_id
    sched.set_interval(1, pers.MSG_ATTITUDE, math.inf, 10.0)
    sched.set_interval(2, pers.MSG_ATTITUDE, 0.004, 10.0)
    c = np.zeros((3, len(STREAMED)), dtype=int)
    for k in range(2501, 2751):
        c += sched.due(k / 250.0)
    a = COLUMN[pers.MSG_ATTITUDE]
    assert c[0, a] == 100 and c[1, a] == 0 and c[2, a] == 250
    sched.set_interval(1, pers.MSG_ATTITUDE, math.nan, 11.0)
    assert sched.rate_hz(1, pers.MSG_ATTITUDE) == 100.0


def test_body_rates_equal_euler_rates_when_level():
    euler = np.zeros((1, 3))
    rates = np.array([[0.1, -0.2, 0.3]])
    assert np.allclose(body_rates(euler, rates), rates)
    # pure yaw rate while pitched: p = -sin(theta) psi'
    euler = np.array([[0.0, 0.5, 0.0]])
    pqr = body_rates(euler, np.array([[0.0, 0.0, 1.0]]))
    assert np.allclose(pqr, [[-math.sin(0.5), 0.0, math.cos(0.5)]])


def test_global_position_int_fields():
    snap = Snapshot(
        time_s=1.234,
        pos_ned_m=np.array([[111.32, 0.0, -10.0]]),
        vel_ned_mps=np.array([[1.0, -2.0, 0.5]]),
        euler_rad=np.array([[0.0, 0.0, -math.pi / 2]]),
        body_rates_radps=np.zeros((1, 3)),
        q_wxyz=np.array([[1.0, 0, 0, 0]]),
        home_ned_m=np.zeros((1, 3)),
        origin_lat_deg=47.0,
        origin_lon_deg=8.0,
        origin_alt_m=488.0,
        battery_v=np.array([16.0]),
        battery_a=np.array([2.0]),
        battery_used_mah=np.array([10.0]),
        battery_remaining=np.array([0.9]),
    )
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    m = tel.build(pers.MSG_GLOBAL_POSITION_INT, 0, snap, mav, VehicleStatus())
    assert m.time_boot_ms == 1234
    # 111.32 m north at 47 deg: on the WGS-84 meridian radius there (plus the 488 m height)
    e2 = 6.69437999014e-3
    m_radius = 6_378_137.0 * (1 - e2) / (1 - e2 * math.sin(math.radians(47.0)) ** 2) ** 1.5
    assert abs(m.lat - (47.0 + math.degrees(111.32 / (m_radius + 488.0))) * 1e7) <= 1
    assert m.lon == 8 * 10**7
    assert (m.alt, m.relative_alt) == (498000, 10000)
    assert (m.vx, m.vy, m.vz, m.hdg) == (100, -200, 50, 27000)


def _snapshot(pos: list[list[float]], home: list[list[float]]) -> Snapshot:
    n = len(pos)
    return Snapshot(
        time_s=2.0,
        pos_ned_m=np.array(pos, dtype=float),
        vel_ned_mps=np.tile([0.3, -0.1, 0.2], (n, 1)),
        euler_rad=np.zeros((n, 3)),
        body_rates_radps=np.zeros((n, 3)),
        q_wxyz=np.tile([1.0, 0, 0, 0], (n, 1)),
        home_ned_m=np.array(home, dtype=float),
        origin_lat_deg=47.397742,
        origin_lon_deg=8.545594,
        origin_alt_m=488.0,
        battery_v=np.full(n, 16.0),
        battery_a=np.full(n, 2.0),
        battery_used_mah=np.full(n, 10.0),
        battery_remaining=np.full(n, 0.9),
    )


def test_each_vehicle_reports_about_its_own_origin_at_its_start():
    """Vehicle 1 started 5 m east of vehicle 0: its LOCAL_POSITION_NED is about its start, its
    GPS_GLOBAL_ORIGIN and HOME_POSITION are that start's geodetic position, and its origin plus
    its local position (coordinator.law.geodesy) is where its GLOBAL_POSITION_INT says it is."""
    from coordinator.law import geodesy as geo

    home = [[0.0, 0.0, 0.0], [0.0, 5.0, 0.0]]
    snap = _snapshot([[1.0, 2.0, -3.0], [1.0, 7.5, -3.0]], home)
    mav = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)
    st = VehicleStatus()
    lp = tel.build(pers.MSG_LOCAL_POSITION_NED, 1, snap, mav, st)
    assert (lp.x, lp.y, lp.z) == (1.0, 2.5, -3.0)
    assert (lp.vx, lp.vy, lp.vz) == pytest.approx((0.3, -0.1, 0.2))
    p = tel.payloads(pers.MSG_LOCAL_POSITION_NED, np.array([0, 1]), snap, [st, st])
    assert p["y"].tolist() == [2.0, 2.5]  # the batch path agrees
    go = tel.build(MSG_GPS_GLOBAL_ORIGIN, 1, snap, mav, st)
    hp = tel.build(pers.MSG_HOME_POSITION, 1, snap, mav, st)
    assert (go.latitude, go.longitude, go.altitude) == (hp.latitude, hp.longitude, hp.altitude)
    assert (hp.x, hp.y, hp.z) == (0.0, 0.0, 0.0)
    world = geo.Geodetic(47.397742, 8.545594, 488.0)
    origin1 = geo.Geodetic.from_e7(go.latitude, go.longitude, go.altitude)
    assert geo.offset_ned_m(origin1, world) == pytest.approx((0.0, 5.0, 0.0), abs=0.012)
    gp = tel.build(pers.MSG_GLOBAL_POSITION_INT, 1, snap, mav, st)
    fix = geo.geodetic_to_ned(gp.lat * 1e-7, gp.lon * 1e-7, gp.alt * 1e-3, origin1)
    # degE7 quantisation: 1.1 cm north, 0.75 cm east per unit, at most half of it per point
    assert fix[:2] == pytest.approx([1.0, 2.5], abs=0.012)
    assert gp.relative_alt == 3000


def test_fast_global_fix_is_within_a_millimetre_of_the_exact_inverse_within_100_m():
    """GLOBAL_POSITION_INT's lat/lon (linear about each vehicle's own origin) against the exact
    WGS-84 tangent-plane inverse, before the degE7 rounding: d^2 tan(lat) / (2 R) at 100 m."""
    from coordinator.law import geodesy as geo

    home = [[0.0, 0.0, 0.0], [30.0, -40.0, 0.0]]
    rng = np.random.default_rng(5)
    for _ in range(20):
        offset = rng.uniform(-70.0, 70.0, 2)
        pos = np.array(home) + np.array([offset[0], offset[1], -5.0])
        snap = _snapshot(pos.tolist(), home)
        rows = np.array([0, 1])
        lat_i, lon_i, m_i, n_i = _origins(
            snap.origin_lat_deg, snap.origin_lon_deg, snap.origin_alt_m,
            snap.home_ned_m.tobytes(), 2,
        )  # fmt: skip
        local = pos - snap.home_ned_m
        lat = lat_i + np.degrees(local[:, 0] * m_i)
        lon = lon_i + np.degrees(local[:, 1] * n_i)
        back = geo.geodetic_to_ned(lat, lon, snap.origin_alt_m + 5.0, snap.origin)
        assert np.max(np.abs(back[:, :2] - pos[:, :2])) < 1e-3
        lat_e7, lon_e7 = snap.fix_e7(rows, pos)
        assert np.array_equal(lat_e7, np.round(lat * 1e7)) and np.array_equal(
            lon_e7, np.round(lon * 1e7)
        )
