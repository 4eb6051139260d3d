"""Autopilot personalities: what differs on the wire between PX4 and ArduPilot (AUTOPILOTS.md).

A :class:`Personality` holds the mode table (wire encoding -> the behaviour the simulated vehicle
flies), the parameters with their defaults, and the default telemetry rates. The logic that uses
them is :mod:`vehiclesim.autopilot`; nothing here touches sockets or time.

PX4 encodes ``custom_mode = main_mode << 16 | sub_mode << 24`` (OFFBOARD = 6 << 16,
AUTO.LOITER = 4 << 16 | 3 << 24). ArduPilot Copter's ``custom_mode`` is the mode number.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import Literal

from vehiclesim.params import InnerLoopGains, VehicleParams

AutopilotName = Literal["px4", "ardupilot"]

# MAVLink constants used here (common.xml); kept numeric so this module needs no pymavlink.
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12

MSG_HEARTBEAT = 0
MSG_SYS_STATUS = 1
MSG_ATTITUDE = 30
MSG_ATTITUDE_QUATERNION = 31
MSG_LOCAL_POSITION_NED = 32
MSG_GLOBAL_POSITION_INT = 33
MSG_ATTITUDE_TARGET = 83
MSG_BATTERY_STATUS = 147
MSG_AUTOPILOT_VERSION = 148
MSG_EXTENDED_SYS_STATE = 245
MSG_HOME_POSITION = 242


class Behaviour(enum.IntEnum):
    """What the vehicle's own controller does in a mode."""

    IDLE = 0  # manual modes with no pilot input: level, zero throttle
    OFFBOARD = 1  # fly the external setpoints (PX4 OFFBOARD, ArduPilot GUIDED*)
    TAKEOFF = 2
    HOLD = 3
    LAND = 4
    RETURN = 5


@dataclass(frozen=True)
class ModeSpec:
    """One flight mode: its name, wire encoding and behaviour.

    ``settable`` False: a request for it is answered ``refusal`` (a MAV_RESULT code).
    """

    name: str
    custom_mode: int
    behaviour: Behaviour
    settable: bool = True
    refusal: int = 1  # MAV_RESULT_TEMPORARILY_REJECTED
    armable: bool = True


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """PX4's packing: main mode in bits 16-23, sub mode in bits 24-31."""
    return (int(main_mode) & 0xFF) << 16 | (int(sub_mode) & 0xFF) << 24


def px4_split(custom_mode: int) -> tuple[int, int]:
    """(main_mode, sub_mode) of a PX4 custom_mode."""
    return (int(custom_mode) >> 16) & 0xFF, (int(custom_mode) >> 24) & 0xFF


def _gain_params() -> dict[str, float]:
    gains = InnerLoopGains()
    return {gain_param_name(f.name): float(getattr(gains, f.name)) for f in fields(gains)}


def gain_param_name(field_name: str) -> str:
    """The MAVLink parameter name of an :class:`InnerLoopGains` field (``VS_K_RATE``...)."""
    return "VS_" + field_name.upper()


@dataclass(frozen=True)
class Personality:
    """The wire conventions of one autopilot family."""

    name: AutopilotName
    autopilot: int
    modes: tuple[ModeSpec, ...]
    initial_mode: str
    params: MappingProxyType[str, float]
    default_rates_hz: MappingProxyType[int, float]
    offboard_modes: frozenset[str] = field(default_factory=frozenset)
    inner_loop: str = "paper"
    """The closed attitude loop it flies (:mod:`vehiclesim.inner`): ``px4`` and ``ardupilot`` are
    the models fitted on PX4 SITL and ArduCopter SITL (tests/data/README.md); ``paper`` the
    paper's saturated loop."""

    def mode(self, name: str) -> ModeSpec:
        """The mode called ``name`` (KeyError if unknown)."""
        for m in self.modes:
            if m.name == name:
                return m
        raise KeyError(name)

    def mode_from_custom(self, custom_mode: int) -> ModeSpec | None:
        """The mode a wire custom_mode selects, or None if the autopilot has no such mode."""
        if self.name == "px4":
            main, sub = px4_split(custom_mode)
            if main != 4:
                sub = 0
            custom_mode = px4_custom_mode(main, sub)
        for m in self.modes:
            if m.custom_mode == custom_mode:
                return m
        return None

    def mode_from_command(self, param2: float, param3: float) -> ModeSpec | None:
        """The mode MAV_CMD_DO_SET_MODE asks for (PX4: param2 main, param3 sub; AP: param2)."""
        if self.name == "px4":
            return self.mode_from_custom(px4_custom_mode(int(param2), int(param3)))
        return self.mode_from_custom(int(param2))


_PX4_MODES = (
    ModeSpec("MANUAL", px4_custom_mode(1), Behaviour.IDLE, settable=False),
    ModeSpec("ALTCTL", px4_custom_mode(2), Behaviour.HOLD, settable=False),
    ModeSpec("POSCTL", px4_custom_mode(3), Behaviour.HOLD, settable=False),
    ModeSpec("AUTO.READY", px4_custom_mode(4, 1), Behaviour.HOLD, settable=False),
    ModeSpec("AUTO.TAKEOFF", px4_custom_mode(4, 2), Behaviour.TAKEOFF),
    ModeSpec("AUTO.LOITER", px4_custom_mode(4, 3), Behaviour.HOLD),
    ModeSpec("AUTO.MISSION", px4_custom_mode(4, 4), Behaviour.HOLD, settable=False),
    ModeSpec("AUTO.RTL", px4_custom_mode(4, 5), Behaviour.RETURN),
    ModeSpec("AUTO.LAND", px4_custom_mode(4, 6), Behaviour.LAND),
    ModeSpec("AUTO.FOLLOW_TARGET", px4_custom_mode(4, 8), Behaviour.HOLD, settable=False),
    ModeSpec("AUTO.PRECLAND", px4_custom_mode(4, 9), Behaviour.LAND, settable=False),
    ModeSpec("ACRO", px4_custom_mode(5), Behaviour.IDLE, settable=False),
    ModeSpec("OFFBOARD", px4_custom_mode(6), Behaviour.OFFBOARD),
    ModeSpec("STABILIZED", px4_custom_mode(7), Behaviour.IDLE, settable=False),
    ModeSpec("RATTITUDE_LEGACY", px4_custom_mode(8), Behaviour.IDLE, settable=False, refusal=2),
    ModeSpec("TERMINATION", px4_custom_mode(10), Behaviour.IDLE, settable=False, refusal=2),
)

#: vehiclesim's own start-up and fault parameters, in both personalities (vehiclesim.autopilot):
#: SIM_ORIGIN_DELAY s after start before LOCAL_POSITION_NED is sent (ArduPilot: its EKF origin,
#: 20-42 s in SITL), SIM_PREARM_DELAY s before the SYS_STATUS pre-arm bit comes on (and arming
#: with checks on is refused), SIM_ENGINE_MUL scales the thrust of attitude targets (ArduPilot
#: SITL's name: 0.5 and the vehicle cannot climb), SIM_SENSOR_FAIL is a mask of
#: MAV_SYS_STATUS_SENSOR bits SYS_STATUS reports unhealthy (a sensor fault as PX4 SIH's own:
#: coordinator.link.sensorwatch; only the report: the estimate flies on as before)
SIM_PARAMS: dict[str, float] = {
    "SIM_ORIGIN_DELAY": 0.0,
    "SIM_PREARM_DELAY": 0.0,
    "SIM_ENGINE_MUL": 1.0,
    "SIM_SENSOR_FAIL": 0.0,
}

#: the start-up of ArduCopter SITL (../shared/ardupilot-sitl, measured from formup's own
#: readiness lines, 3 instances started together): GPS 3D fix 7-10 s, EKF origin 17-20 s, pre-arm
#: bit 21-24 s, LOCAL_POSITION_NED 39-42 s after boot. ``--param SIM_ORIGIN_DELAY=40 --param
#: SIM_PREARM_DELAY=23 --param ARMING_CHECK=1`` gives vehiclesim the same
#: (tests/sitl/test_ardupilot_sitl.py holds the SITL to these figures)
ARDUPILOT_SITL_START_UP: dict[str, float] = {"SIM_ORIGIN_DELAY": 40.0, "SIM_PREARM_DELAY": 23.0}

#: the airframes of the SITLs the inner loops were fitted on (tests/data/README.md): PX4's SIH
#: quadrotor (SIH_KDV 1 N s/m, 4 x SIH_T_MAX 5 N, 1 kg: hover 0.49) and ArduCopter SITL's "quad"
#: (fitted on its climb response: 27.0 m/s^2 per unit raw thrust, hover 0.365; drag 0.35 /s)
PX4_SITL_VEHICLE = VehicleParams(drag_per_s=1.0, thrust_max_mps2=20.0)
ARDUPILOT_SITL_VEHICLE = VehicleParams(drag_per_s=0.35, thrust_max_mps2=27.0)

_PX4_PARAMS: dict[str, float] = {
    "MAV_SYS_ID": 1.0,
    "COM_OF_LOSS_T": 1.0,
    "COM_OBL_RC_ACT": 0.0,
    "NAV_RCL_ACT": 2.0,
    "COM_DL_LOSS_T": 10.0,
    "NAV_DLL_ACT": 0.0,
    "COM_DISARM_PRFLT": 10.0,
    "COM_DISARM_LAND": 2.0,
    "MPC_THR_HOVER": 0.5,
    "MIS_TAKEOFF_ALT": 2.5,
    "RTL_RETURN_ALT": 30.0,
    "MPC_LAND_SPEED": 0.7,
    "MPC_TKO_SPEED": 1.5,
    **_gain_params(),
    **SIM_PARAMS,
}

_PX4_RATES_HZ: dict[int, float] = {
    MSG_HEARTBEAT: 1.0,
    MSG_ATTITUDE: 100.0,
    MSG_ATTITUDE_QUATERNION: 50.0,
    MSG_GLOBAL_POSITION_INT: 50.0,
    MSG_LOCAL_POSITION_NED: 30.0,
    MSG_EXTENDED_SYS_STATE: 5.0,
    MSG_SYS_STATUS: 5.0,
    MSG_HOME_POSITION: 0.5,
    MSG_BATTERY_STATUS: 0.5,
    MSG_ATTITUDE_TARGET: 10.0,
}

PX4 = Personality(
    name="px4",
    autopilot=MAV_AUTOPILOT_PX4,
    modes=_PX4_MODES,
    initial_mode="AUTO.LOITER",
    params=MappingProxyType(_PX4_PARAMS),
    default_rates_hz=MappingProxyType(_PX4_RATES_HZ),
    offboard_modes=frozenset({"OFFBOARD"}),
    inner_loop="px4",
)

_AP_MODES = (
    ModeSpec("STABILIZE", 0, Behaviour.IDLE),
    ModeSpec("ACRO", 1, Behaviour.IDLE),
    ModeSpec("ALT_HOLD", 2, Behaviour.HOLD),
    ModeSpec("AUTO", 3, Behaviour.HOLD, settable=False),
    ModeSpec("GUIDED", 4, Behaviour.OFFBOARD),
    ModeSpec("LOITER", 5, Behaviour.HOLD),
    ModeSpec("RTL", 6, Behaviour.RETURN, armable=False),
    ModeSpec("CIRCLE", 7, Behaviour.HOLD, settable=False),
    ModeSpec("LAND", 9, Behaviour.LAND, armable=False),
    ModeSpec("POSHOLD", 16, Behaviour.HOLD),
    ModeSpec("BRAKE", 17, Behaviour.HOLD),
    ModeSpec("GUIDED_NOGPS", 20, Behaviour.OFFBOARD),
    ModeSpec("SMART_RTL", 21, Behaviour.RETURN, armable=False),
)

_AP_PARAMS: dict[str, float] = {
    "MAV_SYSID": 1.0,
    "GUID_OPTIONS": 0.0,
    "GUID_TIMEOUT": 3.0,
    "MOT_THST_HOVER": 0.5,
    "WPNAV_SPEED_UP": 250.0,
    "WPNAV_SPEED_DN": 150.0,
    "LAND_SPEED": 50.0,
    "DISARM_DELAY": 10.0,
    "RTL_ALT": 1500.0,
    "FS_GCS_ENABLE": 0.0,
    "FS_GCS_TIMEOUT": 5.0,
    "ARMING_CHECK": 0.0,
    **_gain_params(),
    **SIM_PARAMS,
}

ARDUPILOT = Personality(
    name="ardupilot",
    autopilot=MAV_AUTOPILOT_ARDUPILOTMEGA,
    modes=_AP_MODES,
    initial_mode="STABILIZE",
    params=MappingProxyType(_AP_PARAMS),
    default_rates_hz=MappingProxyType({MSG_HEARTBEAT: 1.0}),
    offboard_modes=frozenset({"GUIDED", "GUIDED_NOGPS"}),
    inner_loop="ardupilot",
)

#: ArduPilot's REQUEST_DATA_STREAM groups (MAV_DATA_STREAM id -> message ids).
AP_DATA_STREAMS: MappingProxyType[int, tuple[int, ...]] = MappingProxyType(
    {
        1: (MSG_SYS_STATUS, MSG_EXTENDED_SYS_STATE, MSG_BATTERY_STATUS),  # RAW_SENSORS/EXT_STATUS
        2: (MSG_SYS_STATUS, MSG_EXTENDED_SYS_STATE, MSG_BATTERY_STATUS),  # EXTENDED_STATUS
        6: (MSG_GLOBAL_POSITION_INT, MSG_LOCAL_POSITION_NED),  # POSITION
        10: (MSG_ATTITUDE,),  # EXTRA1
        11: (MSG_ATTITUDE_QUATERNION,),  # EXTRA2 (VFR_HUD on ArduPilot; the quaternion here)
        12: (MSG_HOME_POSITION,),  # EXTRA3
    }
)

PERSONALITIES: MappingProxyType[str, Personality] = MappingProxyType(
    {"px4": PX4, "ardupilot": ARDUPILOT}
)


def get(name: str) -> Personality:
    """The personality called ``name`` (``px4`` or ``ardupilot``)."""
    try:
        return PERSONALITIES[name]
    except KeyError:
        raise ValueError(f"unknown autopilot {name!r}: choose px4 or ardupilot") from None
