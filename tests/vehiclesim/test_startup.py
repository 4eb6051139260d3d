"""vehiclesim's start-up readiness and its faults (``SIM_ORIGIN_DELAY``, ``SIM_PREARM_DELAY``,
``SIM_ENGINE_MUL``, ``SIM_SENSOR_FAIL``), as ArduPilot SITL boots: no LOCAL_POSITION_NED before
the EKF origin, the SYS_STATUS pre-arm bit off and arming refused before the pre-arm checks; a
sensor fault's bits cleared in SYS_STATUS."""

from __future__ import annotations

from collections import Counter

import pytest

from vehiclesim import autopilot as apl
from vehiclesim import autopilot_types as apt
from vehiclesim.personality import ARDUPILOT, PX4

from .test_endpoint_px4 import Client

PREARM_BIT = 0x10000000


def test_the_autopilot_refuses_to_arm_before_its_pre_arm_checks():
    ap = apl.Autopilot(ARDUPILOT, params={"SIM_PREARM_DELAY": 5.0, "ARMING_CHECK": 1.0})
    assert ap.set_mode(ARDUPILOT.mode("GUIDED_NOGPS"), 0.0) == apt.ACCEPTED
    assert not ap.prearm_ok(4.9) and ap.prearm_ok(5.0)
    assert ap.arm(4.9) == apt.FAILED and not ap.armed
    assert ap.events[-1][1].startswith("PreArm:")
    assert ap.arm(5.0) == apt.ACCEPTED and ap.armed
    # with the checks off (vehiclesim's ArduPilot default) it arms at once, as ArduPilot does
    off = apl.Autopilot(ARDUPILOT, params={"SIM_PREARM_DELAY": 5.0})
    off.set_mode(ARDUPILOT.mode("GUIDED_NOGPS"), 0.0)
    assert off.arm(0.1) == apt.ACCEPTED
    px4 = apl.Autopilot(PX4, params={"SIM_PREARM_DELAY": 5.0})
    assert px4.arm(1.0) == apt.TEMPORARILY_REJECTED  # PX4 always runs its checks


def test_engine_mul_scales_the_thrust_of_attitude_targets():
    sp = apt.AttitudeSetpoint((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (False,) * 3, 0.8)
    for pers, params in ((PX4, {}), (ARDUPILOT, {"GUID_OPTIONS": 8.0})):
        ap = apl.Autopilot(pers, params={**params, "SIM_ENGINE_MUL": 0.25})
        ap.set_mode(pers.mode("OFFBOARD" if pers is PX4 else "GUIDED_NOGPS"), 0.0)
        ap.on_attitude_setpoint(sp, 0.0)
        assert ap.arm(0.0) == apt.ACCEPTED
        c = ap.command(0.0)
        assert c.kind == apt.CtrlKind.ATTITUDE and c.thrust_norm == pytest.approx(0.2)


def test_no_local_position_before_the_origin_and_the_prearm_bit_after_its_delay():
    """Streams asked at once (as formup does): for 3 s of sim time ATTITUDE flows but no
    LOCAL_POSITION_NED; from 3 s on both; SYS_STATUS shows the pre-arm bit from 4 s."""
    params = (("SIM_ORIGIN_DELAY", 3.0), ("SIM_PREARM_DELAY", 4.0))
    gcs = Client(autopilot="ardupilot", params=params)
    try:
        gcs.step(1)
        for msg_id, interval_us in ((30, 20_000), (32, 20_000), (1, 100_000)):
            assert gcs.command(511, msg_id, interval_us) == 0
        gcs.recv()
        gcs.run_for(2.5)
        early = gcs.recv()
        counts = Counter(m.get_type() for m in early)
        assert counts["ATTITUDE"] >= 100 and counts["LOCAL_POSITION_NED"] == 0, counts
        assert all(not m.onboard_control_sensors_health & PREARM_BIT
                   for m in early if m.get_type() == "SYS_STATUS")  # fmt: skip
        gcs.run_for(2.0)  # to 4.5 s
        late = gcs.recv()
        lpn = [m for m in late if m.get_type() == "LOCAL_POSITION_NED"]
        print(f"LOCAL_POSITION_NED: {len(lpn)} in 2 s, first at {lpn[0].time_boot_ms} ms")
        assert 2900 <= lpn[0].time_boot_ms <= 3100 and len(lpn) >= 70
        bits = [(m.onboard_control_sensors_health & PREARM_BIT) != 0
                for m in late if m.get_type() == "SYS_STATUS"]  # fmt: skip
        assert bits[0] is False and bits[-1] is True, bits
    finally:
        gcs.close()


def _ask(gcs: Client, cmd: int, *params: float) -> tuple[int, Counter[str]]:
    """One COMMAND_LONG: its result and the count of every other message that came with it."""
    p = [*params] + [0.0] * (7 - len(params))
    gcs.recv()
    gcs.send(gcs.mav.command_long_encode(1, 1, cmd, 0, *p))
    gcs.step(4)
    got = gcs.recv()
    acks = [m.result for m in got if m.get_type() == "COMMAND_ACK" and m.command == cmd]
    assert len(acks) == 1, got
    return acks[0], Counter(m.get_type() for m in got if m.get_type() != "COMMAND_ACK")


ORIGIN_MESSAGES = ("GPS_GLOBAL_ORIGIN", "HOME_POSITION", "LOCAL_POSITION_NED")


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_no_origin_home_or_local_position_before_the_origin_even_on_request(autopilot: str):
    """As ArduPilot before its EKF origin: MAV_CMD_REQUEST_MESSAGE of GPS_GLOBAL_ORIGIN,
    HOME_POSITION or LOCAL_POSITION_NED and MAV_CMD_GET_HOME_POSITION are ACCEPTED and answered
    with nothing, and HOME_POSITION is not streamed (10 Hz asked); from SIM_ORIGIN_DELAY on each
    request gets its message and home streams."""
    gcs = Client(autopilot=autopilot, params=(("SIM_ORIGIN_DELAY", 3.0),))
    requests = [(512, 49.0), (512, 242.0), (512, 32.0), (410,)]
    try:
        gcs.step(1)
        assert gcs.command(511, 242, 100_000) == 0
        for req in requests:
            result, got = _ask(gcs, *req)
            assert result == 0 and not any(got[t] for t in ORIGIN_MESSAGES), (req, got)
        gcs.run_for(2.0)  # to about 2 s
        early = Counter(m.get_type() for m in gcs.recv())
        assert not any(early[t] for t in ORIGIN_MESSAGES), early
        assert early["ATTITUDE"] + early["HEARTBEAT"] > 0, early
        gcs.run_for(1.1)  # past 3 s
        answers = [_ask(gcs, *req) for req in requests]
        assert [r for r, _ in answers] == [0, 0, 0, 0]
        for (_, got), want in zip(answers, [*ORIGIN_MESSAGES, "HOME_POSITION"], strict=True):
            assert got[want] >= 1, (want, got)
        gcs.run_for(1.0)
        assert Counter(m.get_type() for m in gcs.recv())["HOME_POSITION"] >= 8
    finally:
        gcs.close()


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_sim_sensor_fail_clears_those_sensor_bits_in_sys_status(autopilot: str):
    """``SIM_SENSOR_FAIL`` (PARAM_SET at any time, as a ground station does) clears exactly its
    bits of SYS_STATUS ``onboard_control_sensors_health`` (present and enabled stay), and 0 sets
    them again; the other bits, the pre-arm bit included, are untouched."""
    gcs = Client(autopilot=autopilot)
    try:
        gcs.step(1)
        assert gcs.command(511, 1, 100_000) == 0  # SYS_STATUS at 10 Hz

        def health_after(value: float | None) -> list[tuple[int, int, int]]:
            if value is not None:
                gcs.send(gcs.mav.param_set_encode(1, 1, b"SIM_SENSOR_FAIL", value, 9))
            gcs.run_for(0.5)
            gcs.recv()
            gcs.run_for(0.5)
            return [(m.onboard_control_sensors_present, m.onboard_control_sensors_enabled,
                     m.onboard_control_sensors_health)
                    for m in gcs.recv() if m.get_type() == "SYS_STATUS"]  # fmt: skip

        before = health_after(None)
        failed = health_after(float(0x4 | 0x8))  # compass, barometer
        again = health_after(0.0)
        assert len(before) >= 4 and len(failed) >= 4 and len(again) >= 4
        present, enabled, health = before[-1]
        assert health & 0x2F == 0x2F and health & PREARM_BIT and present == enabled
        assert set(failed) == {(present, enabled, health & ~0xC)}
        assert again[-1] == before[-1]
    finally:
        gcs.close()
