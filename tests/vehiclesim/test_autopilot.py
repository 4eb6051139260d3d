"""The autopilot state machine alone (pure logic, sim time)."""

from __future__ import annotations

from vehiclesim import autopilot as apl
from vehiclesim import autopilot_types as apt
from vehiclesim.personality import ARDUPILOT, PX4, px4_custom_mode, px4_split

GROUND = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
AIR = ((0.0, 0.0, -5.0), (0.0, 0.0, 0.0), 0.0)
SP = apt.AttitudeSetpoint((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (False,) * 3, 0.5)


def test_px4_mode_encoding_round_trip():
    assert px4_custom_mode(6) == 6 << 16 == 393216
    assert px4_custom_mode(4, 3) == (3 << 24) | (4 << 16)
    assert px4_split(px4_custom_mode(4, 5)) == (4, 5)
    assert PX4.mode_from_command(4, 6).name == "AUTO.LAND"
    assert PX4.mode_from_custom(px4_custom_mode(6, 9)).name == "OFFBOARD"  # sub ignored
    assert PX4.mode_from_command(9, 0) is None
    assert ARDUPILOT.mode_from_command(20, 0).name == "GUIDED_NOGPS"


def test_offboard_entry_rules_and_loss_timing():
    ap = apl.Autopilot(PX4)
    assert ap.mode.name == "AUTO.LOITER"
    assert ap.set_mode(PX4.mode("OFFBOARD"), 0.0) == apt.ACCEPTED
    assert ap.arm(0.0) == apt.TEMPORARILY_REJECTED
    ap.on_attitude_setpoint(SP, 0.5)
    assert ap.arm(1.4) == apt.ACCEPTED  # setpoint 0.9 s old < COM_OF_LOSS_T
    ap.update(1.5, *AIR)
    assert ap.mode.name == "OFFBOARD"
    ap.update(1.52, *AIR)  # 1.02 s without a setpoint
    assert ap.mode.name == "AUTO.RTL" and ap.intent.name == "OFFBOARD"
    assert ap.command(1.52).kind == apt.CtrlKind.POSITION
    assert ap.set_mode(PX4.mode("OFFBOARD"), 1.6) == apt.TEMPORARILY_REJECTED
    ap.on_attitude_setpoint(SP, 1.7)
    assert ap.set_mode(PX4.mode("OFFBOARD"), 1.7) == apt.ACCEPTED
    assert ap.failsafe is None and ap.command(1.7).kind == apt.CtrlKind.ATTITUDE


def test_thrust_ignored_is_zero_thrust_and_disarm_rules():
    ap = apl.Autopilot(PX4)
    ap.set_mode(PX4.mode("OFFBOARD"), 0.0)
    ap.on_attitude_setpoint(apt.AttitudeSetpoint((0, 0, 0), (0, 0, 0), (False,) * 3, None), 0.0)
    ap.arm(0.0)
    c = ap.command(0.0)
    assert c.kind == apt.CtrlKind.ATTITUDE and c.thrust_norm == 0.0
    ap.update(0.1, *AIR)
    assert ap.disarm(0.1) == apt.TEMPORARILY_REJECTED
    assert ap.disarm(0.1, force=True) == apt.ACCEPTED


def test_auto_disarm_times():
    ap = apl.Autopilot(PX4)
    ap.arm(0.0)
    ap.update(9.9, *GROUND)
    assert ap.armed
    ap.update(10.0, *GROUND)
    assert not ap.armed
    ap.arm(20.0)
    ap.update(21.0, *AIR)
    ap.update(22.0, *GROUND)
    ap.update(23.9, *GROUND)
    assert ap.armed
    ap.update(24.0, *GROUND)
    assert not ap.armed


def test_ardupilot_climb_rate_mapping():
    ap = apl.Autopilot(ARDUPILOT)
    ap.set_mode(ARDUPILOT.mode("GUIDED_NOGPS"), 0.0)
    ap.arm(0.0)
    ap.update(0.1, *AIR)
    for thrust, climb in ((0.5, 0.0), (1.0, 2.5), (0.75, 1.25), (0.0, -1.5)):
        ap.on_attitude_setpoint(
            apt.AttitudeSetpoint((0, 0, 0), (0, 0, 0), (False,) * 3, thrust), 0.2
        )
        c = ap.command(0.2)
        assert c.kind == apt.CtrlKind.CLIMB and abs(c.climb_up_mps - climb) < 1e-12
    ap.params["GUID_OPTIONS"] = 8.0
    assert ap.command(0.2).kind == apt.CtrlKind.ATTITUDE
