"""The simulated autopilot's slow loop: landed state, automatic disarm, failsafes, AUTO progress.

:meth:`AutopilotLoop.update` runs at the fleet's supervisor rate (a few tens of Hz) on the
vehicle's position (m, NED world frame), velocity (m/s) and yaw (rad). Landed state: in the air
above :data:`AIR_UP_M` (m above the ground); on the ground again below 0.03 m at under 0.3 m/s.
Automatic disarm after ``COM_DISARM_PRFLT`` (ArduPilot: ``DISARM_DELAY``) without a takeoff,
``COM_DISARM_LAND`` after landing.

PX4 rules (AUTOPILOTS.md): the loss of the offboard stream (no setpoint for ``COM_OF_LOSS_T``)
when armed in OFFBOARD switches to the failsafe ``COM_OBL_RC_ACT`` (3 return, 4 land, 5 hold;
the actions that need a pilot, 0-2, fall to ``NAV_RCL_ACT``: 1 hold, 2 return, 3 land). The
failsafe shows in the heartbeat; it stays until the user selects a mode or the vehicle disarms.
GCS heartbeat loss for ``COM_DL_LOSS_T`` triggers ``NAV_DLL_ACT`` when non-zero (ArduPilot:
``FS_GCS_ENABLE`` after ``FS_GCS_TIMEOUT``). ArduPilot's ``GUID_TIMEOUT`` levels the copter when
its attitude targets stop. Return: climb to at least ``RTL_RETURN_ALT`` (ArduPilot: ``RTL_ALT``
cm) above home over the current position, cruise home, land.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from vehiclesim.autopilot_types import (
    IN_AIR,
    LANDING,
    ON_GROUND,
    SEV_CRITICAL,
    SEV_INFO,
    TAKEOFF,
    AttitudeSetpoint,
)
from vehiclesim.personality import Behaviour, ModeSpec, Personality

_AIR_UP_M = 0.15  # above this altitude the vehicle is in the air
_GROUND_UP_M = 0.03  # below this (and slow) it is on the ground
_GROUND_SPEED_MPS = 0.3
AIR_UP_M = _AIR_UP_M  # public: the fleet's supervision fast path tests the same threshold


class AutopilotLoop:
    """A mixin of :class:`vehiclesim.autopilot.Autopilot` (which defines what is declared here)."""

    if TYPE_CHECKING:
        personality: Personality
        home_ned_m: tuple[float, float, float]
        params: dict[str, float]
        armed: bool
        mode: ModeSpec
        intent: ModeSpec
        failsafe: str | None
        landed_state: int
        taken_off: bool
        dirty: bool
        last_attitude_sp_s: float
        arm_time_s: float
        on_ground_since_s: float | None
        attitude_sp: AttitudeSetpoint | None
        _target_ned_m: tuple[float, float, float]
        _return_phase: int
        pos_ned_m: tuple[float, float, float]
        yaw_rad: float

        @property
        def is_px4(self) -> bool: ...

        def p(self, name: str) -> float: ...

        def _say(self, severity: int, text: str) -> None: ...

        def _offboard_fresh(self, now_s: float) -> bool: ...

        def _gcs_ok(self, now_s: float) -> bool: ...

        def _enter(self, spec: ModeSpec, now_s: float) -> None: ...

        def disarm(
            self, now_s: float, force: bool = False, reason: str = "external command"
        ) -> int: ...

        def stop_guided(self, now_s: float) -> None: ...

    def update(
        self,
        now_s: float,
        pos_ned_m: tuple[float, float, float],
        vel_ned_mps: tuple[float, float, float],
        yaw_rad: float,
    ) -> None:
        """Timeouts, failsafes, landed state, automatic disarm, AUTO-mode progress."""
        self.pos_ned_m = pos_ned_m
        self.yaw_rad = yaw_rad
        up_m = self.home_ned_m[2] - pos_ned_m[2]
        ground_up_m = -pos_ned_m[2]
        speed = math.sqrt(sum(v * v for v in vel_ned_mps))
        on_ground = ground_up_m < _GROUND_UP_M and speed < _GROUND_SPEED_MPS
        if self.landed_state == ON_GROUND:
            if ground_up_m > _AIR_UP_M:
                self.landed_state = IN_AIR
                self.on_ground_since_s = None
                if self.armed:
                    self.taken_off = True
        elif on_ground:
            self.landed_state = ON_GROUND
            self.on_ground_since_s = now_s
            if self.armed and self.taken_off:
                self._say(SEV_INFO, "Landing detected")
        if self.landed_state != ON_GROUND:
            b = self.mode.behaviour
            if b == Behaviour.TAKEOFF:
                self.landed_state = TAKEOFF
            elif b == Behaviour.LAND or (b == Behaviour.RETURN and self._return_phase == 3):
                self.landed_state = LANDING
            else:
                self.landed_state = IN_AIR
        if not self.armed:
            return
        # automatic disarm
        if self.landed_state == ON_GROUND and self.on_ground_since_s is not None:
            if self.taken_off:
                delay = self.p("COM_DISARM_LAND") if self.is_px4 else self.p("DISARM_DELAY")
                if now_s - self.on_ground_since_s >= delay:
                    self.disarm(now_s, reason="auto disarm (landed)")
                    return
            else:
                delay = self.p("COM_DISARM_PRFLT") if self.is_px4 else self.p("DISARM_DELAY")
                if delay > 0 and now_s - max(self.arm_time_s, self.on_ground_since_s) >= delay:
                    self.disarm(now_s, reason="auto disarm (no takeoff)")
                    return
        # failsafes
        if self.failsafe is None:
            if (
                self.is_px4
                and self.intent.behaviour == Behaviour.OFFBOARD
                and not self._offboard_fresh(now_s)
            ):
                self._trigger("offboard", self._offboard_action(), now_s)
            dll = self.p("NAV_DLL_ACT") if self.is_px4 else self.p("FS_GCS_ENABLE")
            if self.failsafe is None and dll != 0 and not self._gcs_ok(now_s):
                self._trigger("datalink", self._dll_action(int(dll)), now_s)
        # AUTO progress
        b = self.mode.behaviour
        if b == Behaviour.TAKEOFF:
            if abs(pos_ned_m[2] - self._target_ned_m[2]) < 0.2:
                self._say(SEV_INFO, "Takeoff complete")
                hold = self.personality.mode("AUTO.LOITER")
                self.intent = hold if self.failsafe is None else self.intent
                self._enter(hold, now_s)
        elif b == Behaviour.RETURN:
            self._return_step(pos_ned_m, up_m)
        elif b == Behaviour.LAND and self.landed_state == ON_GROUND and self.taken_off:
            pass
        if (
            not self.is_px4
            and self.mode.behaviour == Behaviour.OFFBOARD
            and self.attitude_sp is not None
            and self.attitude_sp.euler_rad is not None
            and now_s - self.last_attitude_sp_s > self.p("GUID_TIMEOUT")
            and self.attitude_sp.thrust_norm is not None
        ):
            self.stop_guided(now_s)

    def _offboard_action(self) -> str:
        act = int(self.p("COM_OBL_RC_ACT"))
        if act in (0, 1, 2):  # need manual control: fall to the RC-loss action
            rcl = int(self.p("NAV_RCL_ACT"))
            return {1: "AUTO.LOITER", 2: "AUTO.RTL", 3: "AUTO.LAND"}.get(rcl, "AUTO.LOITER")
        return {3: "AUTO.RTL", 4: "AUTO.LAND", 5: "AUTO.LOITER"}.get(act, "AUTO.LAND")

    def _dll_action(self, act: int) -> str:
        if self.is_px4:
            return {1: "AUTO.LOITER", 2: "AUTO.RTL", 3: "AUTO.LAND"}.get(act, "AUTO.LAND")
        return {1: "RTL", 2: "RTL", 3: "LAND", 5: "LAND"}.get(act, "RTL")

    def _trigger(self, kind: str, mode_name: str, now_s: float) -> None:
        self.failsafe = kind
        what = "Offboard connection lost" if kind == "offboard" else "Connection to GCS lost"
        spec = self.personality.mode(mode_name)
        self._say(SEV_CRITICAL, f"Failsafe: {what}, {spec.name}")
        self._enter(spec, now_s)

    def _return_step(self, pos_ned_m: tuple[float, float, float], up_m: float) -> None:
        hn, he, hd = self.home_ned_m
        n, e, _ = pos_ned_m
        ret_alt = self.p("RTL_RETURN_ALT") if self.is_px4 else self.p("RTL_ALT") / 100.0
        if self._return_phase == 0:  # start: climb over the current position
            self._target_ned_m = (n, e, hd - max(up_m, ret_alt))
            self._return_phase = 1
            self.dirty = True
        elif self._return_phase == 1 and abs(pos_ned_m[2] - self._target_ned_m[2]) < 0.5:
            self._target_ned_m = (hn, he, self._target_ned_m[2])  # cruise home
            self._return_phase = 2
            self.dirty = True
        elif self._return_phase == 2 and math.hypot(n - hn, e - he) < 0.5:
            self._target_ned_m = (hn, he, self._target_ned_m[2])  # land
            self._return_phase = 3
            self.dirty = True
