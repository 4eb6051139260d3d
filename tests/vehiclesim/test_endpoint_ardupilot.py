"""The ArduPilot personality: heartbeats, Copter modes, streams on request, thrust semantics."""

from __future__ import annotations

import math
from collections import Counter

import pytest
from pymavlink.dialects.v20 import common as mavlink

from .test_endpoint_px4 import Client


@pytest.fixture
def gcs():
    c = Client(autopilot="ardupilot")
    c.step(1)
    yield c
    c.close()


def test_heartbeat_and_almost_no_telemetry_until_asked(gcs):
    gcs.recv()
    gcs.run_for(2.0)
    counts = Counter(m.get_type() for m in gcs.recv())
    assert set(counts) == {"HEARTBEAT"}
    hb = gcs.heartbeat()
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.type == 2
    assert hb.base_mode == 0x59 and hb.custom_mode == 0  # STABILIZE
    gcs.send(gcs.mav.request_data_stream_encode(1, 1, 6, 10, 1))  # POSITION at 10 Hz
    assert gcs.command(511, 30, 20_000) == 0  # ATTITUDE at 50 Hz
    gcs.recv()
    gcs.run_for(2.0)
    counts = Counter(m.get_type() for m in gcs.recv())
    assert abs(counts["GLOBAL_POSITION_INT"] - 20) <= 1
    assert abs(counts["LOCAL_POSITION_NED"] - 20) <= 1
    assert abs(counts["ATTITUDE"] - 100) <= 1


def _guided_nogps_armed(gcs):
    assert gcs.command(176, 1, 20) == 0
    assert gcs.heartbeat().custom_mode == 20
    assert gcs.command(400, 1) == 0
    assert gcs.heartbeat().base_mode == 0x59 | 0x80


def test_attitude_target_ignored_outside_guided(gcs):
    assert gcs.command(176, 1, 5) == 0  # LOITER
    gcs.fly(0.5, 0.9)
    assert gcs.fleet.counters(0)["ignored_not_guided"] == 25
    assert gcs.fleet.state[0, 2] == 0.0


def test_thrust_is_a_climb_rate_by_default(gcs):
    _guided_nogps_armed(gcs)
    gcs.fly(3.0, 0.7)  # (0.7 - 0.5) * 2 * 2.5 m/s = 1 m/s up
    assert -gcs.fleet.state[0, 5] == pytest.approx(1.0, abs=0.1)
    alt = -gcs.fleet.state[0, 2]
    gcs.fly(2.0, 0.5)  # 0.5 holds altitude
    assert abs(gcs.fleet.state[0, 5]) < 0.1
    assert -gcs.fleet.state[0, 2] == pytest.approx(alt + 0.3, abs=0.4)
    assert -gcs.fleet.state[0, 2] > 2.0


def test_guid_options_bit3_makes_thrust_raw():
    gcs = Client(autopilot="ardupilot", params=(("GUID_OPTIONS", 8.0),))
    try:
        _guided_nogps_armed(gcs)
        gcs.fly(1.0, 0.6)  # raw thrust with hover 0.5: 0.2 g up
        assert -gcs.fleet.state[0, 5] == pytest.approx(0.2 * 9.81 * 1.0, rel=0.15)
    finally:
        gcs.close()


def test_non_unit_quaternion_rejected_and_stops(gcs):
    _guided_nogps_armed(gcs)
    gcs.fly(2.0, 0.8)
    gcs.fly(1.0, 0.8, q=(0.9, 0.0, 0.0, 0.0))
    assert gcs.fleet.counters(0)["rejected_attitude_target"] == 50
    assert abs(gcs.fleet.state[0, 5]) < 0.2  # stopped: zero climb rate


def test_guid_timeout_levels_and_holds_climb_rate_zero(gcs):
    _guided_nogps_armed(gcs)
    q = (math.cos(0.05), math.sin(0.05), 0.0, 0.0)
    gcs.fly(2.0, 0.8, q=q)
    assert gcs.fleet.state[0, 6] == pytest.approx(0.1, abs=0.01)
    gcs.fly(2.5, None)
    assert gcs.fleet.state[0, 6] == pytest.approx(0.1, abs=0.01)  # within GUID_TIMEOUT
    gcs.fly(3.0, None)
    assert abs(gcs.fleet.state[0, 6]) < 0.01 and abs(gcs.fleet.state[0, 5]) < 0.1


def test_guided_takeoff_then_position_target(gcs):
    assert gcs.command(176, 1, 4) == 0
    gcs.send(gcs.mav.set_position_target_local_ned_encode(
        0, 1, 1, 1, 0x0DF8, 0, 0, -5, 0, 0, 0, 0, 0, 0, 0, 0))  # fmt: skip
    gcs.step(2)
    assert gcs.fleet.counters(0)["ignored_position_target"] == 1  # on the ground
    assert gcs.command(400, 1) == 0
    assert gcs.command(22, 0, 0, 0, 0, 0, 0, 3.0) == 0
    gcs.run_for(6.0)
    assert -gcs.fleet.state[0, 2] == pytest.approx(3.0, abs=0.2)
    for _ in range(100):
        gcs.send(gcs.mav.set_position_target_local_ned_encode(
            0, 1, 1, 1, 0x0DF8, 2, 0, -4, 0, 0, 0, 0, 0, 0, 0, 0))  # fmt: skip
        gcs.step(25)
    assert gcs.fleet.state[0, :3] == pytest.approx([2, 0, -4], abs=0.05)
    assert gcs.command(176, 1, 9) == 0  # LAND
    gcs.run_for(12.0)
    assert gcs.fleet.state[0, 2] == 0.0
