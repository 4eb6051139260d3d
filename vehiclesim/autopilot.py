"""The simulated autopilot's logic: modes, arming, takeoff and landing, setpoints, its output.

Pure logic, driven by sim time ``now_s``: no sockets, no wall clock. One :class:`Autopilot` per
vehicle. Commands from the wire arrive as method calls that return a MAV_RESULT code
(:mod:`vehiclesim.autopilot_types`); the supervisory :meth:`Autopilot.update` (a few tens of
Hz; :mod:`vehiclesim.autopilot_loop`) runs the timeouts, failsafes, the landed-state detector
and the automatic disarm. :meth:`Autopilot.command` says what the vehicle's controllers fly now
(a :class:`~vehiclesim.autopilot_types.Command`), which the fleet copies into its vectorised
arrays when :attr:`Autopilot.dirty` is set.

PX4 rules implemented (AUTOPILOTS.md): OFFBOARD needs a setpoint younger than ``COM_OF_LOSS_T``
(accepted disarmed, then arming refused; refused armed). ArduPilot: setpoints only in GUIDED and
GUIDED_NOGPS, thrust as climb rate unless ``GUID_OPTIONS & 8`` (thrust 0.5 holds the altitude;
0..1 maps linearly to the climb rates ``-WPNAV_SPEED_DN..WPNAV_SPEED_UP``, cm/s parameters).

Start-up readiness, as real autopilots boot (``vehiclesim.personality.SIM_PARAMS``):
:meth:`Autopilot.origin_set` is false for ``SIM_ORIGIN_DELAY`` s of sim time (the fleet sends no
LOCAL_POSITION_NED until then: ArduPilot's EKF origin; on ArduCopter SITL the origin is set at
20 s, LOCAL_POSITION_NED from 42 s once the EKF uses GPS), :meth:`Autopilot.prearm_ok` for
``SIM_PREARM_DELAY`` s (the SYS_STATUS pre-arm bit is off, and arming is refused while
``ARMING_CHECK`` is not 0 (PX4: always), as ArduPilot answers FAILED with a ``PreArm:`` text;
SITL: the bit at 24-30 s). ``SIM_ENGINE_MUL`` scales the thrust of attitude targets (ArduPilot
SITL's engine-failure parameter): below the hover thrust's share the vehicle cannot climb.
``SIM_SENSOR_FAIL`` is a mask of MAV_SYS_STATUS_SENSOR bits that SYS_STATUS reports unhealthy
(vehiclesim.telemetry.sensor_health), set at any time: the report of a sensor fault such as PX4
SIH's own (its compass and barometer stop), not its effect (the estimate flies on).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from vehiclesim.autopilot_loop import AutopilotLoop
from vehiclesim.autopilot_types import (
    ACCEPTED,
    DENIED,
    FAILED,
    ON_GROUND,
    SEV_CRITICAL,
    SEV_INFO,
    TEMPORARILY_REJECTED,
    UNSUPPORTED,
    AttitudeSetpoint,
    Command,
    CtrlKind,
    PositionSetpoint,
)
from vehiclesim.personality import Behaviour, ModeSpec, Personality


@dataclass
class Autopilot(AutopilotLoop):
    """One vehicle's autopilot state machine (see the module docstring)."""

    personality: Personality
    sysid: int = 1
    home_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    params: dict[str, float] = field(default_factory=dict)
    armed: bool = False
    mode: ModeSpec = field(init=False)
    intent: ModeSpec = field(init=False)
    failsafe: str | None = None
    landed_state: int = ON_GROUND
    taken_off: bool = False
    dirty: bool = True
    events: list[tuple[int, str]] = field(default_factory=list)
    last_setpoint_s: float = -math.inf
    last_attitude_sp_s: float = -math.inf
    last_gcs_heartbeat_s: float = -math.inf
    arm_time_s: float = 0.0
    on_ground_since_s: float | None = 0.0
    attitude_sp: AttitudeSetpoint | None = None
    position_sp: PositionSetpoint | None = None
    _target_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    _target_yaw_rad: float | None = None
    _return_phase: int = 0
    pos_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        merged = dict(self.personality.params)
        merged[self._sysid_param] = float(self.sysid)
        merged.update(self.params)
        self.params = merged
        self.mode = self.intent = self.personality.mode(self.personality.initial_mode)
        hn, he, hd = self.home_ned_m  # a copy (a caller may pass an array row)
        self.pos_ned_m = (hn, he, hd)

    # ---------------------------------------------------------------- helpers
    @property
    def _sysid_param(self) -> str:
        return "MAV_SYS_ID" if self.personality.name == "px4" else "MAV_SYSID"

    @property
    def is_px4(self) -> bool:
        return self.personality.name == "px4"

    def p(self, name: str) -> float:
        """A parameter's value."""
        return self.params[name]

    def _say(self, severity: int, text: str) -> None:
        self.events.append((severity, text[:50]))

    def origin_set(self, now_s: float) -> bool:
        """Whether the simulated EKF has its origin (LOCAL_POSITION_NED is sent)."""
        return now_s >= self.params.get("SIM_ORIGIN_DELAY", 0.0)

    def prearm_ok(self, now_s: float) -> bool:
        """Whether the simulated pre-arm checks pass (the SYS_STATUS pre-arm bit)."""
        return now_s >= self.params.get("SIM_PREARM_DELAY", 0.0)

    @property
    def ready_until_s(self) -> float:
        """Sim time after which both start-up delays are over."""
        p = self.params
        return max(p.get("SIM_ORIGIN_DELAY", 0.0), p.get("SIM_PREARM_DELAY", 0.0))

    def _offboard_fresh(self, now_s: float) -> bool:
        return now_s - self.last_setpoint_s <= self.p("COM_OF_LOSS_T")

    @property
    def in_air(self) -> bool:
        return self.landed_state != ON_GROUND

    def _enter(self, spec: ModeSpec, now_s: float) -> None:
        """Make ``spec`` the active mode and capture its targets."""
        self.mode = spec
        self.dirty = True
        n, e, d = self.pos_ned_m
        self._target_yaw_rad = self.yaw_rad
        if spec.behaviour == Behaviour.TAKEOFF:
            alt = self.params.get("MIS_TAKEOFF_ALT", 2.5)
            self._target_ned_m = (n, e, self.home_ned_m[2] - alt)
        elif spec.behaviour in (Behaviour.HOLD, Behaviour.LAND):
            self._target_ned_m = (n, e, d)
        elif spec.behaviour == Behaviour.RETURN:
            self._return_phase = 0
            self._target_ned_m = (n, e, d)
        elif spec.behaviour == Behaviour.OFFBOARD:
            self._target_ned_m = (n, e, d)

    # ---------------------------------------------------------------- wire commands
    def arm(self, now_s: float, force: bool = False) -> int:
        """MAV_CMD_COMPONENT_ARM_DISARM param1 = 1."""
        if self.armed:
            return ACCEPTED
        if not force:
            if self.params.get("ARMING_CHECK", 1.0) != 0 and not self.prearm_ok(now_s):
                if self.is_px4:
                    self._say(SEV_CRITICAL, "Arming denied: Resolve system health failures")
                    return TEMPORARILY_REJECTED
                self._say(SEV_CRITICAL, "PreArm: vehiclesim start-up (SIM_PREARM_DELAY)")
                return FAILED
            if not self.mode.armable:
                self._say(SEV_CRITICAL, f"Arming denied: not armable in {self.mode.name}")
                return TEMPORARILY_REJECTED
            if (
                self.is_px4
                and self.mode.behaviour == Behaviour.OFFBOARD
                and not self._offboard_fresh(now_s)
            ):
                self._say(SEV_CRITICAL, "Arming denied: No offboard signal")
                return TEMPORARILY_REJECTED
            if self.is_px4 and self.p("NAV_DLL_ACT") != 0 and not self._gcs_ok(now_s):
                self._say(SEV_CRITICAL, "Arming denied: no GCS connection")
                return TEMPORARILY_REJECTED
        self.armed = True
        self.arm_time_s = now_s
        self.taken_off = False
        self.on_ground_since_s = now_s
        self.failsafe = None
        self.dirty = True
        self._say(SEV_INFO, "Armed by external command")
        if self.mode.behaviour in (Behaviour.HOLD, Behaviour.OFFBOARD, Behaviour.IDLE):
            self._enter(self.mode, now_s)
        return ACCEPTED

    def disarm(self, now_s: float, force: bool = False, reason: str = "external command") -> int:
        """MAV_CMD_COMPONENT_ARM_DISARM param1 = 0; refused in the air unless forced."""
        if not self.armed:
            return ACCEPTED
        if self.in_air and not force:
            self._say(SEV_CRITICAL, "Disarming denied: not landed")
            return TEMPORARILY_REJECTED
        self.armed = False
        self.failsafe = None
        self.mode = self.intent if self.intent.behaviour != Behaviour.TAKEOFF else self.mode
        if self.is_px4 and self.mode.behaviour in (Behaviour.TAKEOFF, Behaviour.RETURN):
            self.mode = self.intent = self.personality.mode("AUTO.LOITER")
        self.dirty = True
        self._say(SEV_INFO, f"Disarmed by {reason}")
        return ACCEPTED

    def set_mode(self, spec: ModeSpec | None, now_s: float) -> int:
        """MAV_CMD_DO_SET_MODE / SET_MODE."""
        if spec is None:
            return DENIED if self.is_px4 else UNSUPPORTED
        if not spec.settable:
            return spec.refusal
        if (
            self.is_px4
            and spec.behaviour == Behaviour.OFFBOARD
            and self.armed
            and not self._offboard_fresh(now_s)
        ):
            self._say(SEV_CRITICAL, "Switching to Offboard is currently not available")
            return TEMPORARILY_REJECTED
        self.intent = spec
        self.failsafe = None
        self._enter(spec, now_s)
        if spec.behaviour == Behaviour.OFFBOARD:
            self.attitude_sp = self.attitude_sp if self.is_px4 else None
        self._say(SEV_INFO, f"Mode: {spec.name}")
        return ACCEPTED

    def takeoff(self, now_s: float, alt_rel_m: float | None) -> int:
        """MAV_CMD_NAV_TAKEOFF. ``alt_rel_m`` above home (None: MIS_TAKEOFF_ALT / required)."""
        if self.is_px4:
            alt = alt_rel_m if alt_rel_m is not None and alt_rel_m > 0 else None
            if alt is not None:
                self.params["MIS_TAKEOFF_ALT"] = float(alt)
            self.intent = self.personality.mode("AUTO.TAKEOFF")
            self.failsafe = None
            self._enter(self.intent, now_s)
            self._say(SEV_INFO, "Takeoff")
            return ACCEPTED
        # ArduPilot: GUIDED and armed, relative altitude in param7
        if self.mode.behaviour != Behaviour.OFFBOARD or not self.armed or alt_rel_m is None:
            return FAILED
        if self.in_air:
            return FAILED
        n, e, _ = self.pos_ned_m
        self.position_sp = PositionSetpoint((n, e, self.home_ned_m[2] - alt_rel_m), None, None)
        self.attitude_sp = None
        self.last_setpoint_s = now_s
        self.taken_off = True
        self.dirty = True
        return ACCEPTED

    def land(self, now_s: float) -> int:
        """MAV_CMD_NAV_LAND: switch to the land mode."""
        spec = self.personality.mode("AUTO.LAND" if self.is_px4 else "LAND")
        self.intent = spec
        self.failsafe = None
        self._enter(spec, now_s)
        self._say(SEV_INFO, "Landing")
        return ACCEPTED

    def on_gcs_heartbeat(self, now_s: float) -> None:
        """A HEARTBEAT of type GCS (any system id) arrived."""
        self.last_gcs_heartbeat_s = now_s

    def _gcs_ok(self, now_s: float) -> bool:
        timeout = self.p("COM_DL_LOSS_T") if self.is_px4 else self.p("FS_GCS_TIMEOUT")
        return now_s - self.last_gcs_heartbeat_s <= timeout

    def on_attitude_setpoint(self, sp: AttitudeSetpoint, now_s: float) -> bool:
        """An attitude target passed the endpoint's checks. Returns whether it was accepted."""
        if not self.is_px4 and self.mode.behaviour != Behaviour.OFFBOARD:
            return False  # ArduPilot ignores it outside the guided modes
        self.last_setpoint_s = now_s
        self.last_attitude_sp_s = now_s
        self.attitude_sp = sp
        if not self.is_px4:
            self.position_sp = None
        if self.mode.behaviour == Behaviour.OFFBOARD:
            self.dirty = True
        return True

    def on_position_setpoint(self, sp: PositionSetpoint, now_s: float) -> bool:
        """A position/velocity target passed the endpoint's checks."""
        if not self.is_px4 and (self.mode.behaviour != Behaviour.OFFBOARD or not self.taken_off):
            return False  # ignored on the ground: NAV_TAKEOFF first
        self.last_setpoint_s = now_s
        self.position_sp = sp
        self.attitude_sp = None
        if self.mode.behaviour == Behaviour.OFFBOARD:
            self.dirty = True
        return True

    def stop_guided(self, now_s: float) -> None:
        """ArduPilot: a rejected attitude target stops the vehicle (level, zero climb)."""
        self.attitude_sp = AttitudeSetpoint((0.0, 0.0, self.yaw_rad), (0, 0, 0), (False,) * 3, None)
        self.last_attitude_sp_s = -math.inf
        self.dirty = True

    def set_param(self, name: str, value: float) -> bool:
        """PARAM_SET: known names only."""
        if name not in self.params or not math.isfinite(value):
            return False
        self.params[name] = float(value)
        self.dirty = True
        return True

    # ---------------------------------------------------------------- output
    def command(self, now_s: float) -> Command:
        """What the vehicle's controllers fly now."""
        self.dirty = False
        if not self.armed:
            return Command(CtrlKind.IDLE)
        b = self.mode.behaviour
        tn, te, td = self._target_ned_m
        if b == Behaviour.IDLE:
            return Command(CtrlKind.IDLE)
        if b == Behaviour.TAKEOFF or b == Behaviour.HOLD:
            return Command(
                CtrlKind.POSITION,
                pos_ned_m=(tn, te, td),
                pos_used=(True, True, True),
                yaw_rad=self._target_yaw_rad,
            )
        if b == Behaviour.LAND or (b == Behaviour.RETURN and self._return_phase == 3):
            speed = self.p("MPC_LAND_SPEED") if self.is_px4 else self.p("LAND_SPEED") / 100.0
            return Command(
                CtrlKind.POSITION,
                pos_ned_m=(tn, te, 0.0),
                pos_used=(True, True, False),
                vel_ned_mps=(0.0, 0.0, speed),
                yaw_rad=self._target_yaw_rad,
            )
        if b == Behaviour.RETURN:
            return Command(
                CtrlKind.POSITION,
                pos_ned_m=(tn, te, td),
                pos_used=(True, True, True),
                yaw_rad=self._target_yaw_rad,
            )
        # OFFBOARD / GUIDED
        if self.position_sp is not None and (self.attitude_sp is None or not self.is_px4):
            psp = self.position_sp
            return Command(
                CtrlKind.POSITION,
                pos_ned_m=psp.pos_ned_m if psp.pos_ned_m is not None else (0.0, 0.0, 0.0),
                pos_used=(psp.pos_ned_m is not None,) * 3,
                vel_ned_mps=psp.vel_ned_mps if psp.vel_ned_mps is not None else (0.0, 0.0, 0.0),
                yaw_rad=psp.yaw_rad if psp.yaw_rad is not None else self._target_yaw_rad,
            )
        sp = self.attitude_sp
        if sp is None:
            if self.is_px4:
                return Command(CtrlKind.IDLE)
            # GUIDED with no target: hold where it is (idle on the ground)
            if not self.taken_off:
                return Command(CtrlKind.IDLE)
            return Command(CtrlKind.POSITION, pos_ned_m=(tn, te, td), pos_used=(True, True, True))
        mul = self.params.get("SIM_ENGINE_MUL", 1.0)
        if self.is_px4:
            thrust = mul * (0.0 if sp.thrust_norm is None else sp.thrust_norm)
            if sp.euler_rad is None:
                return Command(CtrlKind.RATES, rates_radps=sp.rates_radps, thrust_norm=thrust)
            return Command(
                CtrlKind.ATTITUDE,
                euler_rad=sp.euler_rad,
                yaw_rate_ff_radps=sp.rates_radps[2] if sp.rates_used[2] else 0.0,
                thrust_norm=thrust,
            )
        thrust = 0.5 if sp.thrust_norm is None else sp.thrust_norm
        euler = sp.euler_rad if sp.euler_rad is not None else (0.0, 0.0, self.yaw_rad)
        if int(self.p("GUID_OPTIONS")) & 8:
            return Command(CtrlKind.ATTITUDE, euler_rad=euler, thrust_norm=mul * thrust)
        if thrust >= 0.5:
            climb = (thrust - 0.5) * 2.0 * self.p("WPNAV_SPEED_UP") / 100.0
        else:
            climb = (thrust - 0.5) * 2.0 * self.p("WPNAV_SPEED_DN") / 100.0
        if not self.taken_off and climb <= 0.0:
            return Command(CtrlKind.IDLE)
        return Command(CtrlKind.CLIMB, euler_rad=euler, climb_up_mps=climb)
