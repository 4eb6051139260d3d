"""Telemetry schedule rates and message contents."""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from vehiclesim import personality as pers
from vehiclesim import telemetry as tel


def test_schedule_rates_over_ten_seconds_at_250_hz():
    sched = tel.Schedule(3, dict(pers.PX4.default_rates_hz))
    counts = np.zeros((3, len(tel.STREAMED)), dtype=int)
    for k in range(1, 2501):
        counts += sched.due(k / 250.0)
    for msg_id, hz in pers.PX4.default_rates_hz.items():
        assert np.all(np.abs(counts[:, tel.COLUMN[msg_id]] - 10 * hz) <= 1), msg_id
    sched.set_interval(1, pers.MSG_ATTITUDE, math.inf, 10.0)
    sched.set_interval(2, pers.MSG_ATTITUDE, 0.004, 10.0)
    c = np.zeros((3, len(tel.STREAMED)), dtype=int)
    for k in range(2501, 2751):
        c += sched.due(k / 250.0)
    a = tel.COLUMN[pers.MSG_ATTITUDE]
    assert c[0, a] == 100 and c[1, a] == 0 and c[2, a] == 250
    sched.set_interval(1, pers.MSG_ATTITUDE, math.nan, 11.0)
    assert sched.rate_hz(1, pers.MSG_ATTITUDE) == 100.0


def test_body_rates_equal_euler_rates_when_level():
    euler = np.zeros((1, 3))
    rates = np.array([[0.1, -0.2, 0.3]])
    assert np.allclose(tel.body_rates(euler, rates), rates)
    # pure yaw rate while pitched: p = -sin(theta) psi'
    euler = np.array([[0.0, 0.5, 0.0]])
    pqr = tel.body_rates(euler, np.array([[0.0, 0.0, 1.0]]))
    assert np.allclose(pqr, [[-math.sin(0.5), 0.0, math.cos(0.5)]])


def test_global_position_int_fields():
    snap = tel.Snapshot(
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
    m = tel.build(pers.MSG_GLOBAL_POSITION_INT, 0, snap, mav, tel.VehicleStatus())
    assert m.time_boot_ms == 1234
    assert abs(m.lat - (47.0 + math.degrees(111.32 / tel.EARTH_RADIUS_M)) * 1e7) <= 1
    assert (m.alt, m.relative_alt) == (498000, 10000)
    assert (m.vx, m.vy, m.vz, m.hdg) == (100, -200, 50, 27000)
