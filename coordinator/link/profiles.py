"""The autopilot profiles, PX4 and ArduPilot Copter, of
:class:`~coordinator.link.autopilot.Autopilot`: their mode encodings, how each enters attitude
control (OFFBOARD, GUIDED_NOGPS), holds and lands, ArduPilot's thrust setup and readiness;
:func:`autopilot_for` picks one by the heartbeat and :func:`connect_vehicle` opens a link and
returns it.

The thrust semantics are :mod:`coordinator.link.flight`'s, the readiness checks
:mod:`coordinator.link.readiness`'s.
"""

from __future__ import annotations

import asyncio
import time
from typing import Any, ClassVar

from pymavlink.dialects.v20 import common as mavlink

from coordinator.errors import ConfigError, FormupError, VehicleError
from coordinator.link.autopilot import Autopilot
from coordinator.link.connection import ConnectionSpec
from coordinator.link.flight import AttitudeTarget, FlightConfig
from coordinator.link.linkconfig import LinkConfig
from coordinator.link.linkerrors import LinkTimeout
from coordinator.link.readiness import SYS_STATUS_AHRS
from coordinator.link.vehicle import VehicleLink

# ---- mode encodings ----------------------------------------------------------------------

PX4_MAIN_MODES = {
    1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED",
    8: "RATTITUDE", 9: "ACRO", 10: "TERMINATION",
}  # fmt: skip
PX4_AUTO_SUB_MODES = {
    1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW_TARGET",
    9: "PRECLAND",
}  # fmt: skip
PX4_OFFBOARD = 6
PX4_AUTO = 4
PX4_AUTO_LOITER = 3
PX4_AUTO_LAND = 6

ARDUCOPTER_MODES = {
    0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
    7: "CIRCLE", 9: "LAND", 16: "POSHOLD", 17: "BRAKE", 20: "GUIDED_NOGPS", 21: "SMART_RTL",
}  # fmt: skip
ARDU_GUIDED_NOGPS = 20
ARDU_LAND = 9
GUID_OPTIONS_RAW_THRUST = 8


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """PX4's custom_mode: main mode in bits 16-23, sub mode in bits 24-31."""
    return ((main_mode & 0xFF) << 16) | ((sub_mode & 0xFF) << 24)


def px4_mode_name(custom_mode: int, base_mode: int = 0) -> str:
    """Name of a PX4 custom_mode, e.g. ``OFFBOARD`` or ``AUTO.LOITER``."""
    main = (custom_mode >> 16) & 0xFF
    sub = (custom_mode >> 24) & 0xFF
    name = PX4_MAIN_MODES.get(main, f"MAIN{main}")
    if main == PX4_AUTO:
        return f"AUTO.{PX4_AUTO_SUB_MODES.get(sub, f'SUB{sub}')}"
    return name


def ardupilot_mode_name(custom_mode: int, base_mode: int = 0) -> str:
    """Name of an ArduCopter mode number."""
    return ARDUCOPTER_MODES.get(custom_mode, f"MODE{custom_mode}")


# ---- configuration and targets -----------------------------------------------------------


class VehicleUnreachable(VehicleError):
    """No HEARTBEAT of the configured system id on a connection within the timeout."""


class Px4Autopilot(Autopilot):
    """PX4: OFFBOARD = main mode 6; setpoints before the switch; raw thrust x hover thrust."""

    name = "px4"

    def mode_name(self, custom_mode: int, base_mode: int = 0) -> str:
        return px4_mode_name(custom_mode, base_mode)

    def _requires_prearm(self) -> bool:
        return True  # PX4 always runs its arming checks (the bit is in health, not in present)

    async def prepare_offboard(self, initial_target: AttitudeTarget | None = None) -> None:
        """Stream the initial target for ``prefeed_s``, then DO_SET_MODE(1, 6, 0)."""
        self.start_keepalive(initial_target or AttitudeTarget())
        await asyncio.sleep(self.config.prefeed_s)
        await self.set_mode(px4_custom_mode(PX4_OFFBOARD), (1.0, PX4_OFFBOARD, 0.0))

    async def hold(self) -> None:
        """AUTO.LOITER (PX4 holds position itself); the keep-alive stops."""
        await self.set_mode(
            px4_custom_mode(PX4_AUTO, PX4_AUTO_LOITER), (1.0, PX4_AUTO, PX4_AUTO_LOITER)
        )
        await self.stop_keepalive()

    async def land(self) -> None:
        """AUTO.LAND; the keep-alive stops."""
        await self.set_mode(
            px4_custom_mode(PX4_AUTO, PX4_AUTO_LAND), (1.0, PX4_AUTO, PX4_AUTO_LAND)
        )
        await self.stop_keepalive()


class ArduPilotAutopilot(Autopilot):
    """ArduCopter: GUIDED_NOGPS (20) with SET_ATTITUDE_TARGET; thrust raw (GUID_OPTIONS 8)."""

    name = "ardupilot"

    def mode_name(self, custom_mode: int, base_mode: int = 0) -> str:
        return ardupilot_mode_name(custom_mode, base_mode)

    def thrust_raw(self, thrust_norm: float) -> float:
        if self.config.ardupilot_thrust == "climb_rate":
            return min(max(0.5 + self.config.climb_gain * (thrust_norm - 1.0), 0.0), 1.0)
        return super().thrust_raw(thrust_norm)

    async def request_streams(self, rate_hz: float | None = None) -> None:
        """SET_MESSAGE_INTERVAL; on rejection or silence REQUEST_DATA_STREAM (POSITION, EXTRA1)."""
        try:
            await super().request_streams(rate_hz)
        except (FormupError, LinkTimeout):
            rate = int(rate_hz or self.config.stream_rate_hz)
            self.link.request_data_stream(mavlink.MAV_DATA_STREAM_POSITION, rate)
            self.link.request_data_stream(mavlink.MAV_DATA_STREAM_EXTRA1, rate)
            self.link.request_data_stream(mavlink.MAV_DATA_STREAM_EXTENDED_STATUS, 2)

    ready_streams: ClassVar[tuple[tuple[int, str], ...]] = (
        (mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, "GPS fix (GPS_RAW_INT)"),
        (mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, "EKF origin (GPS_GLOBAL_ORIGIN)"),
    )
    #: ARMING_CHECK as read at the start of :meth:`wait_ready` (None: not read)
    arming_check: float | None = None

    async def _start_ready_streams(self, say: Any) -> None:
        """The readiness streams, and ARMING_CHECK (0: the pre-arm bit never comes on)."""
        try:
            self.arming_check = await self.link.param_get("ARMING_CHECK")
        except LinkTimeout:
            self.arming_check = None
        await super()._start_ready_streams(say)

    def _requires_prearm(self) -> bool:
        if self.arming_check is not None:
            return self.arming_check != 0
        return super()._requires_prearm()

    def _position_missing(self) -> str:
        if self.ready_facts.origin_set:
            return "LOCAL_POSITION_NED (EKF origin set, no position estimate yet)"
        return "EKF origin (no LOCAL_POSITION_NED yet)"

    def _estimator_missing(self) -> list[str]:
        f, out = self.ready_facts, []
        ahrs = f.sys_present is not None and f.sys_present & SYS_STATUS_AHRS
        if ahrs and not (f.sys_health or 0) & SYS_STATUS_AHRS:
            out.append("healthy EKF (SYS_STATUS AHRS bit)")
        if "GPS fix (GPS_RAW_INT)" not in f.unchecked and (f.gps_fix or 0) < 3:
            out.append(f"GPS 3D fix (GPS_RAW_INT fix_type {f.gps_fix})")
        return out

    async def configure_thrust(self) -> None:
        """Raw thrust: set GUID_OPTIONS bit 3 and check it by reading it back; hover thrust."""
        if self.config.ardupilot_thrust != "raw":
            return
        link = self.link
        opts = int(await link.param_get("GUID_OPTIONS"))
        if not opts & GUID_OPTIONS_RAW_THRUST:
            await link.param_set("GUID_OPTIONS", opts | GUID_OPTIONS_RAW_THRUST, 2)
        check = int(await link.param_get("GUID_OPTIONS"))
        if not check & GUID_OPTIONS_RAW_THRUST:
            raise ConfigError(link.name, "GUID_OPTIONS", f"bit 3 not set after PARAM_SET ({check})")
        if self.config.hover_thrust == 0.0:
            self.hover.hover_thrust = float(await link.param_get("MOT_THST_HOVER"))

    async def prepare_offboard(self, initial_target: AttitudeTarget | None = None) -> None:
        """Thrust semantics, then GUIDED_NOGPS (DO_SET_MODE(1, 20)), then the keep-alive."""
        await self.configure_thrust()
        await self.set_mode(ARDU_GUIDED_NOGPS, (1.0, ARDU_GUIDED_NOGPS))
        self.start_keepalive(initial_target or AttitudeTarget(thrust_norm=0.0))

    async def hold(self) -> None:
        """Level at the current yaw, hover thrust, kept alive (GUIDED_NOGPS: no position hold)."""
        self.start_keepalive(self.level_target(1.0))

    async def land(self) -> None:
        """LAND mode (9); the keep-alive stops."""
        await self.set_mode(ARDU_LAND, (1.0, ARDU_LAND))
        await self.stop_keepalive()


def autopilot_for(link: VehicleLink, config: FlightConfig | None = None) -> Autopilot:
    """The profile named by the configuration, else by the heartbeat's autopilot field."""
    cfg = config or FlightConfig()
    kind = cfg.autopilot
    if kind == "auto":
        hb = link.heartbeat
        if hb is None:
            raise ConfigError(link.name, "autopilot", "auto needs a heartbeat first")
        if hb.autopilot == mavlink.MAV_AUTOPILOT_PX4:
            kind = "px4"
        elif hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
            kind = "ardupilot"
        else:
            raise ConfigError(link.name, "autopilot", f"unsupported autopilot {hb.autopilot}")
    return Px4Autopilot(link, cfg) if kind == "px4" else ArduPilotAutopilot(link, cfg)


async def connect_vehicle(
    connection: str | ConnectionSpec,
    config: FlightConfig | None = None,
    link_config: LinkConfig | None = None,
    name: str | None = None,
    timeout_s: float = 10.0,
) -> Autopilot:
    """Open a link, wait for the heartbeat and return the matching profile.

    No heartbeat of the configured system id within ``timeout_s`` raises
    :class:`~coordinator.errors.VehicleError` in one line: the vehicle heartbeats came from
    other system ids (named from :attr:`Codec.other_heartbeats`: a wrong id is a configuration
    error, not a wait), or none came at all (:class:`VehicleUnreachable`, the connection
    named)."""
    link = VehicleLink(connection, link_config, name=name, clock=time.monotonic)
    try:
        await link.connect(timeout_s)
    except LinkTimeout:
        # the vehicle HEARTBEATs the link dropped (another id, or an unproven address: nothing
        # of them was parsed into state), by identity alone
        seen = sorted({sysid for sysid, _ in link.codec.other_heartbeats} - {0})
        await link.close()
        want = link.target_system
        if want and seen and want not in seen:
            ids = ", ".join(str(i) for i in seen)
            raise VehicleError(
                f"{link.name}: {link.spec} hears system id {ids}, not {want} (the swarm file's "
                "system_id, or the autopilot's MAV_SYSID / MAV_SYS_ID, is wrong)"
            ) from None
        raise VehicleUnreachable(
            f"{link.name}: no HEARTBEAT on {link.spec} within {timeout_s:.0f} s (is the vehicle "
            "up, and sending to this port?)"
        ) from None
    except BaseException:
        await link.close()
        raise
    return autopilot_for(link, config)
