"""Autopilot profiles: one interface that flies PX4 and ArduPilot Copter alike.

The agent code calls, whatever the autopilot::

    ap = await connect_vehicle("udpin:0.0.0.0:14540", FlightConfig())
    await ap.request_streams()                 # ATTITUDE, LOCAL_POSITION_NED at >= 50 Hz
    await ap.prepare_offboard(AttitudeTarget())  # setpoints first, then OFFBOARD / GUIDED_NOGPS
    await ap.arm()
    await ap.takeoff(2.0)                      # attitude-target climb (no AUTO takeoff)
    ap.send_attitude_target(q_wxyz, thrust_norm)   # the law, at 50 Hz
    await ap.hold(); await ap.land(); await ap.disarm()

Thrust semantics
----------------
The law commands ``thrust_norm``: collective thrust in units of the hover thrust (1 = hover,
i.e. vertical acceleration (thrust_norm cos(roll) cos(pitch) - 1) g). The profile maps it to the
autopilot's ``thrust`` field:

- PX4: raw normalised thrust, applied as is in OFFBOARD attitude mode (MPC_THR_HOVER is *not*
  applied), so ``thrust = thrust_norm * hover_thrust``. ``hover_thrust`` is configured; with
  ``estimate_hover`` it is refined online by :class:`HoverThrustEstimator` from the climb
  response (see there).
- ArduPilot, ``ardupilot_thrust = "raw"`` (default): GUID_OPTIONS bit 3 (8) is set and read back
  (PARAM read) before the mode switch; then thrust is raw collective and mapped as on PX4, with
  ``hover_thrust`` from the configuration or, when 0, from MOT_THST_HOVER.
- ArduPilot, ``ardupilot_thrust = "climb_rate"``: ArduPilot's default semantics, 0.5 holds
  altitude, ``t = 0.5 + climb_gain * (thrust_norm - 1)`` (approximate: a climb-rate command, not a
  thrust; the altitude loop of the law then acts through ArduPilot's own).

Keep-alive
----------
After :meth:`Autopilot.prepare_offboard` the last attitude target is re-sent whenever the agent
has not sent one for ``KEEPALIVE_AFTER`` = 1.1 periods of ``setpoint_rate_hz`` (50 Hz: 22 ms,
well inside PX4's COM_OF_LOSS_T of 1 s and ArduPilot's GUID_TIMEOUT of 3 s). One
:class:`KeepAlivePump` per event loop serves every Autopilot: a single timer that sleeps until
the earliest ``last_sent + 1.1 period`` (at least ``KEEPALIVE_MIN_SLEEP`` = 0.1 period), so
while the agents stream the loop wakes at most once per period for a fleet sent in one tick
(and at most 10 times per period however the vehicles are phased), not 2 x rate x vehicles.
The gap between setpoints stays below 1.1 + 0.1 periods plus the loop's latency. On PX4
setpoints stream for ``prefeed_s`` before OFFBOARD is requested; after arming the vehicle must
leave the ground within COM_DISARM_PRFLT (10 s), which :meth:`takeoff` does.

Readiness
---------
:meth:`Autopilot.wait_ready` waits, before anything arms, for the autopilot's own readiness
(``../shared/AUTOPILOTS.md``), bounded by a timeout, reporting what it still waits for:

- both: ATTITUDE and LOCAL_POSITION_NED arriving, the HEARTBEAT out of BOOT/CALIBRATING, and the
  pre-arm bit (SYS_STATUS ``onboard_control_sensors_health`` 0x10000000) when the autopilot
  runs arming checks (PX4: always; it sets the bit in ``health`` only, not in ``present``, ~5 s
  after boot in SITL, with "Preflight Fail: ..." texts before; ArduPilot: unless
  ``ARMING_CHECK`` is 0, when the bit never comes on; another autopilot: when it reports the
  bit present);
- ArduPilot also: its EKF origin (GPS_GLOBAL_ORIGIN; LOCAL_POSITION_NED appears only once the
  origin is set and the EKF uses GPS: origin 20 s, position 42 s after boot, measured on
  ``../shared/ardupilot-sitl``), a healthy EKF (SYS_STATUS AHRS bit, when present) and a GPS 3D
  fix (GPS_RAW_INT). GPS_RAW_INT and GPS_GLOBAL_ORIGIN are requested at 2 Hz; an autopilot that
  refuses one (vehiclesim) has that fact left unchecked, and says so. (EKF_STATUS_REPORT would
  say more, but it is in ArduPilot's dialect, which the codec does not decode.)

Every :data:`READY_REPEAT_S` the streams behind what is still missing are asked for again (a
request can be lost, or ignored by an autopilot still booting). A vehicle not ready in time
raises :class:`NotReady` naming what is missing (and the last ``PreArm:`` / ``Preflight Fail:``
text).

Streams
-------
:meth:`Autopilot.request_streams` sets ATTITUDE and LOCAL_POSITION_NED to the rate,
EXTENDED_SYS_STATE to 5 Hz, SYS_STATUS to 2 Hz (HEARTBEAT stays at the autopilot's 1 Hz) and
turns the streams in ``FlightConfig.streams_off`` off with MAV_CMD_SET_MESSAGE_INTERVAL and an
interval of -1 (PX4's and ArduPilot's convention): by default ATTITUDE_QUATERNION and
GLOBAL_POSITION_INT (50 Hz each on PX4) and ATTITUDE_TARGET (10 Hz), which nothing in the
runtime reads (the quaternion is rebuilt from ATTITUDE). A rejected "off" is ignored.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

from pymavlink.dialects.v20 import common as mavlink

from coordinator.errors import EXIT_VEHICLE, ConfigError, FormupError, VehicleError
from coordinator.link.connection import ConnectionSpec
from coordinator.link.translate import euler_to_q_wxyz
from coordinator.link.vehicle import CommandRejected, LinkConfig, LinkTimeout, VehicleLink
from mavcodec.messages import MAVLinkMessage

log = logging.getLogger(__name__)

G_MPS2 = 9.80665
FORCE_ARM_MAGIC = 21196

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


@dataclass(frozen=True)
class FlightConfig:
    """How to fly one vehicle (see the module docstring for the thrust semantics)."""

    autopilot: Literal["auto", "px4", "ardupilot"] = "auto"
    hover_thrust: float = 0.5  # raw thrust at hover; 0 on ArduPilot raw: read MOT_THST_HOVER
    estimate_hover: bool = True
    stream_rate_hz: float = 50.0
    setpoint_rate_hz: float = 50.0
    prefeed_s: float = 0.3
    mode_timeout_s: float = 3.0
    ardupilot_thrust: Literal["raw", "climb_rate"] = "raw"
    climb_gain: float = 0.5
    takeoff_kp_per_m: float = 0.5
    takeoff_kd_s_per_m: float = 0.6
    takeoff_ki_per_m_s: float = 0.3
    #: wall seconds the take-off climb may take (``formup run --takeoff-timeout``)
    takeoff_timeout_s: float = 20.0
    #: wall seconds the vehicle may take to send its first HEARTBEAT (``--connect-timeout``)
    connect_timeout_s: float = 15.0
    streams_off: tuple[int, ...] = (
        mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET,
    )

    def __post_init__(self) -> None:
        if not 0.0 <= self.hover_thrust < 1.0:
            raise ConfigError("<input>", "hover_thrust", f"{self.hover_thrust} not in [0, 1)")
        if self.autopilot not in ("auto", "px4", "ardupilot"):
            raise ConfigError("<input>", "autopilot", f"unknown autopilot {self.autopilot!r}")
        if self.ardupilot_thrust not in ("raw", "climb_rate"):
            raise ConfigError("<input>", "ardupilot_thrust", f"{self.ardupilot_thrust!r}")
        if self.setpoint_rate_hz < 2.0:
            raise ConfigError("<input>", "setpoint_rate_hz", "must be >= 2 Hz (keep-alive)")


@dataclass(frozen=True)
class AttitudeTarget:
    """An attitude target: FRD -> NED quaternion, thrust in hover units, optional body rates."""

    q_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    thrust_norm: float = 0.0
    body_rates_radps: tuple[float, float, float] | None = None


class ModeTimeout(LinkTimeout):
    """The heartbeat did not show the requested mode (or arming state) in time."""


class VehicleUnreachable(VehicleError):
    """No HEARTBEAT of the configured system id on a connection within the timeout."""


class NotReady(FormupError):
    """``vehicle`` did not become ready within ``waited_s``; ``missing`` says what it lacked."""

    exit_code = EXIT_VEHICLE

    def __init__(self, vehicle: str, waited_s: float, missing: list[str]) -> None:
        self.vehicle, self.waited_s, self.missing = vehicle, waited_s, list(missing)
        super().__init__(
            f"{vehicle}: not ready within {waited_s:.0f} s: no {'; no '.join(missing)}"
        )


SYS_STATUS_PREARM_CHECK = 0x10000000  # MAV_SYS_STATUS_PREARM_CHECK
MAV_STATE_BOOT, MAV_STATE_CALIBRATING = 1, 2
SYS_STATUS_AHRS = 0x200000  # MAV_SYS_STATUS_AHRS: ArduPilot's EKF health
READY_STREAM_HZ = 2.0
#: how often :meth:`Autopilot.wait_ready` repeats an unchanged progress line (s)
READY_REPEAT_S = 5.0
#: a vehicle ready within this long (s) prints no progress line (its first SYS_STATUS may take
#: a few hundred ms: a fleet of vehiclesim or PX4 vehicles starts silently)
READY_QUIET_S = 0.5


@dataclass
class ReadyFacts:
    """What the readiness messages said last (None: not received yet; ``unchecked``: the
    streams the autopilot refused)."""

    sys_present: int | None = None
    sys_health: int | None = None
    gps_fix: int | None = None
    origin_set: bool = False
    prearm_text: str = ""
    unchecked: set[str] = field(default_factory=set)

    def observe(self, m: MAVLinkMessage) -> None:
        t = m.get_type()
        if t == "SYS_STATUS":
            self.sys_present = int(m.onboard_control_sensors_present)
            self.sys_health = int(m.onboard_control_sensors_health)
        elif t == "GPS_RAW_INT":
            self.gps_fix = int(m.fix_type)
        elif t == "GPS_GLOBAL_ORIGIN":
            self.origin_set = True
        elif t == "STATUSTEXT":
            text = m.text.decode(errors="replace") if isinstance(m.text, bytes) else str(m.text)
            if text.startswith(("PreArm:", "Preflight Fail:")):  # ArduPilot, PX4
                self.prearm_text = text.rstrip("\x00").strip()


class HoverThrustEstimator:
    """Online estimate of the raw thrust that hovers, from the climb response.

    Model: vertical acceleration ``a_up = g (T cos(roll) cos(pitch) / h - 1)`` for raw thrust T and
    hover thrust h, so each sample gives ``h_k = T cos(roll) cos(pitch) g / (g + a_up)``.
    ``a_up`` is the finite difference of the up velocity between samples. Samples are used only
    in flight (``airborne``), nearly level (cos tilt > 0.85), with 0.05 < T and |a_up| < 0.3 g;
    the estimate is low-passed with time constant ``tau_s`` and clamped to [h_min, h_max].
    """

    def __init__(
        self, initial: float, tau_s: float = 2.0, h_min: float = 0.1, h_max: float = 0.9
    ) -> None:
        self.hover_thrust = initial
        self.tau_s = tau_s
        self.h_min, self.h_max = h_min, h_max
        self._prev: tuple[float, float] | None = None  # (t_s, vel_up_mps)
        self.samples = 0

    def update(
        self, t_s: float, vel_up_mps: float, thrust_raw: float, cos_tilt: float, airborne: bool
    ) -> float:
        prev, self._prev = self._prev, (t_s, vel_up_mps)
        if prev is None or not airborne:
            return self.hover_thrust
        dt = t_s - prev[0]
        if not 0.005 < dt < 0.5:
            return self.hover_thrust
        a_up = (vel_up_mps - prev[1]) / dt
        if cos_tilt < 0.85 or thrust_raw <= 0.05 or abs(a_up) > 0.3 * G_MPS2:
            return self.hover_thrust
        h_k = thrust_raw * cos_tilt * G_MPS2 / (G_MPS2 + a_up)
        alpha = min(1.0, dt / self.tau_s)
        h = self.hover_thrust + alpha * (h_k - self.hover_thrust)
        self.hover_thrust = min(max(h, self.h_min), self.h_max)
        self.samples += 1
        return self.hover_thrust


# ---- the common interface ----------------------------------------------------------------


class Autopilot:
    """Common flight interface over a :class:`VehicleLink`; subclasses encode the autopilot."""

    name = "generic"

    def __init__(self, link: VehicleLink, config: FlightConfig | None = None) -> None:
        self.link = link
        self.config = config or FlightConfig()
        self.hover = HoverThrustEstimator(self.config.hover_thrust or 0.5)
        #: the last target sent, as ``(q_wxyz, thrust_norm, body_rates)`` (see :attr:`_target`)
        self._last: tuple[Any, float, Any, int | None] | None = None
        self._t_sent_s = -math.inf
        self._state_t_used_s = math.nan
        self.ready_facts = ReadyFacts()
        link.tracker.mode_name = self.mode_name

    # -- encodings (subclasses) --
    def mode_name(self, custom_mode: int, base_mode: int = 0) -> str:
        return str(custom_mode)

    def thrust_raw(self, thrust_norm: float) -> float:
        """The autopilot's thrust field for ``thrust_norm`` (1 = hover), clipped to [0, 1]."""
        return min(max(thrust_norm * self.hover.hover_thrust, 0.0), 1.0)

    # -- connection --
    async def connect(self, timeout_s: float = 10.0) -> MAVLinkMessage:
        return await self.link.connect(timeout_s)

    async def wait_heartbeat(self, timeout_s: float = 10.0) -> MAVLinkMessage:
        return await self.link.wait_heartbeat(timeout_s)

    async def request_streams(self, rate_hz: float | None = None) -> None:
        """ATTITUDE and LOCAL_POSITION_NED at ``rate_hz`` (>= 50), status messages slower,
        ``config.streams_off`` off (interval -1; a rejection is logged and ignored)."""
        rate = rate_hz or self.config.stream_rate_hz
        for msg_id, r in (
            (mavlink.MAVLINK_MSG_ID_ATTITUDE, rate),
            (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, rate),
            (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 5.0),
            (mavlink.MAVLINK_MSG_ID_SYS_STATUS, 2.0),
        ):
            await self.link.set_message_interval(msg_id, r)
        for msg_id in self.config.streams_off:
            try:
                await self.link.set_message_interval(msg_id, 0.0)  # 0 -> interval -1: off
            except CommandRejected as e:
                log.info("%s: stream %d not turned off: %s", self.link.name, msg_id, e)

    # -- readiness (see the module docstring) --
    #: readiness streams this profile requests (message id, what it tells), at READY_STREAM_HZ
    ready_streams: ClassVar[tuple[tuple[int, str], ...]] = ()

    def _requires_prearm(self) -> bool:
        """Whether the pre-arm bit must be on (PX4: whenever SYS_STATUS reports it present)."""
        f = self.ready_facts
        return f.sys_present is not None and bool(f.sys_present & SYS_STATUS_PREARM_CHECK)

    def missing(self) -> list[str]:
        """What the vehicle still lacks before it may arm ([] = ready), in words."""
        s, f = self.link.state, self.ready_facts
        out: list[str] = []
        if s.system_status in (MAV_STATE_BOOT, MAV_STATE_CALIBRATING):
            out.append("end of boot (HEARTBEAT system_status BOOT/CALIBRATING)")
        if not s.has_attitude:
            out.append("ATTITUDE")
        if not s.has_position:
            out.append(self._position_missing())
        out += self._estimator_missing()
        if (
            s.has_position and not self.link.origin_known
        ):  # positions enter the law in the swarm frame
            out.append(f"its origin in the swarm frame ({self.link.origin_status})")
        if self._requires_prearm() and not (f.sys_health or 0) & SYS_STATUS_PREARM_CHECK:
            why = f" (last: {f.prearm_text!r})" if f.prearm_text else ""
            out.append(f"pre-arm checks passed (SYS_STATUS pre-arm bit){why}")
        return out

    def _position_missing(self) -> str:
        return "LOCAL_POSITION_NED (position estimate)"

    def _estimator_missing(self) -> list[str]:
        return []

    async def _start_ready_streams(self, say: Any) -> None:
        for msg_id, what in self.ready_streams:
            try:
                await self.link.set_message_interval(msg_id, READY_STREAM_HZ)
            except (CommandRejected, LinkTimeout) as exc:
                self.ready_facts.unchecked.add(what)
                say(f"{self.link.name}: {what} not checked (stream {msg_id} refused: {exc})")

    async def _ask_again(self) -> None:
        """Ask again for the streams behind what is still missing (a request may be lost, or
        ignored by an autopilot still booting); a refusal or silence is left to the timeout."""
        s, f = self.link.state, self.ready_facts
        wants = []
        if not s.has_attitude:
            wants.append((mavlink.MAVLINK_MSG_ID_ATTITUDE, self.config.stream_rate_hz))
        if not s.has_position:
            wants.append((mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, self.config.stream_rate_hz))
        if f.sys_health is None or not f.sys_health & SYS_STATUS_PREARM_CHECK:
            wants.append((mavlink.MAVLINK_MSG_ID_SYS_STATUS, READY_STREAM_HZ))
        for msg_id, rate in wants:
            with contextlib.suppress(CommandRejected, LinkTimeout):
                await self.link.set_message_interval(msg_id, rate)

    async def wait_ready(self, timeout_s: float, say: Any = None, poll_s: float = 0.1) -> None:
        """Wait until :meth:`missing` is empty; :class:`NotReady` after ``timeout_s``.

        ``say(line)`` gets one progress line once something has been missing for
        :data:`READY_QUIET_S`, again when what is missing changes, and every
        :data:`READY_REPEAT_S` seconds: ``vehicle 1: waiting for
        ... (12 s of 90 s)``; then ``vehicle 1: ready`` after a wait."""
        say = say or (lambda line: log.info("%s", line))
        link = self.link
        link.listeners.append(self.ready_facts.observe)
        try:
            await self._start_ready_streams(say)
            t0 = link.clock()
            shown, t_shown, t_asked = None, -math.inf, t0
            while True:
                now = link.clock()
                missing = self.missing()
                if not missing:
                    if shown is not None:
                        say(f"{link.name}: ready after {now - t0:.0f} s")
                    return
                if now - t0 > timeout_s:
                    raise NotReady(link.name, now - t0, missing)
                if now - t_asked >= READY_REPEAT_S:
                    t_asked = now
                    await self._ask_again()
                quiet = now - t0 < READY_QUIET_S  # ready at once (the usual case): no lines
                if not quiet and (missing != shown or now - t_shown >= READY_REPEAT_S):
                    say(f"{link.name}: waiting for {'; '.join(missing)} "
                        f"({now - t0:.0f} s of {timeout_s:.0f} s)")  # fmt: skip
                    shown, t_shown = missing, now
                await asyncio.sleep(poll_s)
        finally:
            with contextlib.suppress(ValueError):
                link.listeners.remove(self.ready_facts.observe)

    # -- setpoints --
    def send_attitude_target(
        self,
        q_wxyz: tuple[float, float, float, float],
        thrust_norm: float,
        body_rates: tuple[float, float, float] | None = None,
        answers_ms: int | None = None,
    ) -> None:
        """Send one attitude target (thrust in hover units) and make it the keep-alive target.

        The target's ``time_boot_ms`` is the vehicle time of the telemetry it answers:
        ``answers_ms`` (the law and the take-off climb: the telemetry they read; the keep-alive
        pump re-sends such a target with the same stamp, so it answers nothing new), else
        (targets that do not depend on the state: level, hover, zero thrust) the newest
        telemetry's."""
        self._feed_hover_estimate()
        self._last = (q_wxyz, thrust_norm, body_rates, answers_ms)  # a plain tuple: 50 Hz
        stamp = self.link.tracker.time_boot_ms() if answers_ms is None else answers_ms
        self.link.send_attitude_target(
            q_wxyz, self.thrust_raw(thrust_norm), body_rates, stamp if stamp > 0 else None
        )
        self._t_sent_s = self.link.clock()

    @property
    def _target(self) -> AttitudeTarget | None:
        """The last target sent (the keep-alive pump re-sends it)."""
        last = self._last
        if last is None:
            return None
        return AttitudeTarget(tuple(last[0]), float(last[1]), last[2])

    def _feed_hover_estimate(self) -> None:
        last = self._last  # the previous target (not the _target property: no object built)
        if not self.config.estimate_hover or last is None:
            return
        s = self.link.state
        if s.t_position_s == self._state_t_used_s or not s.has_position or not s.has_attitude:
            return
        self._state_t_used_s = s.t_position_s
        roll, pitch, _ = s.euler_rad
        airborne = s.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR or (
            s.landed_state == 0 and -s.pos_ned_m[2] > 0.5
        )
        self.hover.update(
            s.t_position_s, -s.vel_ned_mps[2], self.thrust_raw(float(last[1])),
            math.cos(roll) * math.cos(pitch), airborne,
        )  # fmt: skip

    def start_keepalive(self, target: AttitudeTarget) -> None:
        """Send ``target`` and keep re-sending the last target (see the module docstring)."""
        self.send_attitude_target(target.q_wxyz, target.thrust_norm, target.body_rates_radps)
        KeepAlivePump.for_running_loop().add(self)

    async def stop_keepalive(self) -> None:
        """Stop re-sending (the agent's own sends are unaffected)."""
        pump = KeepAlivePump.existing()
        if pump is not None:
            pump.discard(self)

    @property
    def keepalive_active(self) -> bool:
        pump = KeepAlivePump.existing()
        return pump is not None and self in pump.members

    def _keepalive_due_s(self) -> float:
        """Time (link clock) at which the pump must re-send: last send + 1.1 periods."""
        return self._t_sent_s + KEEPALIVE_AFTER / self.config.setpoint_rate_hz

    def _keepalive_resend(self) -> None:
        t = self._target
        if t is not None:
            self.send_attitude_target(
                t.q_wxyz, t.thrust_norm, t.body_rates_radps, self._last[3] if self._last else None
            )

    # -- modes and arming --
    async def wait_heartbeat_where(
        self, pred: Callable[[MAVLinkMessage], bool], what: str, timeout_s: float
    ) -> None:
        """Wait for a HEARTBEAT satisfying ``pred`` (ModeTimeout otherwise)."""
        t0 = self.link.clock()
        hb = self.link.heartbeat
        if hb is not None and pred(hb):
            return
        fut = self.link.expect("HEARTBEAT", pred)
        try:
            await asyncio.wait_for(fut, timeout_s)
        except TimeoutError:
            raise ModeTimeout(self.link.name, self.link.clock() - t0, what) from None

    async def arm(self) -> None:
        """MAV_CMD_COMPONENT_ARM_DISARM(1); returns when the heartbeat shows armed."""
        await self.link.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))
        await self.wait_heartbeat_where(
            lambda m: bool(m.base_mode & 128), "armed HEARTBEAT", self.config.mode_timeout_s
        )

    async def disarm(self, force: bool = False) -> None:
        """MAV_CMD_COMPONENT_ARM_DISARM(0[, 21196 to force]); returns when shown disarmed."""
        await self.link.command_long(
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, FORCE_ARM_MAGIC if force else 0.0)
        )
        await self.stop_keepalive()
        await self.wait_heartbeat_where(
            lambda m: not (m.base_mode & 128), "disarmed HEARTBEAT", self.config.mode_timeout_s
        )

    async def set_mode(self, custom_mode: int, params: tuple[float, ...]) -> None:
        """MAV_CMD_DO_SET_MODE(params) and wait for the heartbeat's custom_mode."""
        await self.link.command_long(mavlink.MAV_CMD_DO_SET_MODE, params)
        await self.wait_heartbeat_where(
            lambda m: m.custom_mode == custom_mode,
            f"mode {self.mode_name(custom_mode)}",
            self.config.mode_timeout_s,
        )

    async def prepare_offboard(self, initial_target: AttitudeTarget | None = None) -> None:
        raise NotImplementedError

    async def hold(self) -> None:
        raise NotImplementedError

    async def land(self) -> None:
        raise NotImplementedError

    def level_target(self, thrust_norm: float) -> AttitudeTarget:
        """Level attitude at the current yaw (north if unknown)."""
        yaw = self.link.state.euler_rad[2]
        return AttitudeTarget(euler_to_q_wxyz(0.0, 0.0, 0.0 if math.isnan(yaw) else yaw),
                              thrust_norm)  # fmt: skip

    async def takeoff(
        self,
        alt_m: float,
        climb_rate_mps: float = 1.0,
        tol_m: float = 0.15,
        timeout_s: float | None = None,
    ) -> float:
        """Attitude-target climb to ``alt_m`` above the EKF origin; returns the altitude reached.

        PID on altitude around hover: ``thrust_norm = 1 + kp e + ki int(e) dt + kd (w_ref - w)``
        with ``e = z_ref - z`` (z, w up), clipped to [0.6, 1.4], ``z_ref`` ramping at
        ``climb_rate_mps``; level at the current yaw. The integral (``takeoff_ki_per_m_s``, from
        the end of the ramp on, its share clamped to +-0.4) removes the offset a wrong hover
        thrust leaves: with PD alone a configured hover of 0.5 on an ArduCopter hovering at 0.39
        (MOT_THST_HOVER) settles
        ``(1 - 0.39 / 0.5) / kp`` = 0.44 m high, outside ``tol_m``, and the takeoff never ends
        (seen on ArduPilot SITL). Done when |z - alt_m| < ``tol_m`` and |w| < 0.3 m/s;
        otherwise :class:`LinkTimeout` after ``timeout_s`` (default the configuration's
        ``takeoff_timeout_s``) saying where the vehicle was.
        ``z_ref`` and the integral run on the telemetry's time stamps (``t_position_s``: the
        vehicle's own time on the vehicle time base), the ``timeout_s`` on the link's wall clock.
        """
        cfg = self.config
        link = self.link
        timeout_s = cfg.takeoff_timeout_s if timeout_s is None else timeout_s
        period = 1.0 / cfg.setpoint_rate_hz
        t0 = link.clock()
        s = link.state
        if not s.has_position:
            raise LinkTimeout(link.name, 0.0, "LOCAL_POSITION_NED before takeoff")
        z0 = -s.pos_ned_m[2]
        ts0 = s.t_position_s
        level = self.level_target(1.0)
        integral, t_prev = 0.0, ts0
        while True:
            now = link.clock()
            s = link.state
            z, w = -s.pos_ned_m[2], -s.vel_ned_mps[2]
            if abs(z - alt_m) < tol_m and abs(w) < 0.3:
                return z
            if now - t0 > timeout_s:
                raise LinkTimeout(
                    link.name, now - t0,
                    f"altitude {alt_m:.1f} +- {tol_m:.2f} m above its EKF origin (at {z:.2f} m, "
                    f"{w:+.2f} m/s; it started at {z0:.2f} m)",
                )  # fmt: skip
            ts = s.t_position_s
            z_ref = min(alt_m, z0 + climb_rate_mps * (ts - ts0))
            w_ref = climb_rate_mps if z_ref < alt_m else 0.0
            e = z_ref - z
            if z_ref >= alt_m:  # integrate once the ramp is over: no wind-up while climbing
                integral += e * min(max(ts - t_prev, 0.0), 2.0 * period)
            t_prev = ts
            lim = 0.4 / max(cfg.takeoff_ki_per_m_s, 1e-9)
            integral = min(max(integral, -lim), lim)
            u = 1.0 + cfg.takeoff_kp_per_m * e + cfg.takeoff_ki_per_m_s * integral
            u += cfg.takeoff_kd_s_per_m * (w_ref - w)
            self.send_attitude_target(
                level.q_wxyz, min(max(u, 0.6), 1.4), None, link.tracker.time_boot_ms()
            )
            await asyncio.sleep(period)

    async def close(self) -> None:
        await self.stop_keepalive()
        await self.link.close()


KEEPALIVE_AFTER = 1.1  # periods without a setpoint before the pump re-sends
KEEPALIVE_MIN_SLEEP = 0.1  # periods: the pump never wakes more often than this


class KeepAlivePump:
    """One timer per event loop that re-sends every member Autopilot's last target when due.

    Each wake re-sends the members whose ``last_sent + 1.1 period`` has come (within half the
    minimum sleep) and re-arms the timer for the earliest next due time, at least
    ``KEEPALIVE_MIN_SLEEP`` periods (of the fastest member) ahead. A loop callback, not a task:
    a wake costs one timer, no coroutine switch. A member whose send raises is dropped (logged).
    """

    _by_loop: ClassVar[weakref.WeakKeyDictionary[asyncio.AbstractEventLoop, KeepAlivePump]] = (
        weakref.WeakKeyDictionary()
    )

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self.loop = loop
        self.members: dict[Autopilot, None] = {}
        self._timer: asyncio.TimerHandle | None = None
        self._timer_at_s = math.inf  # loop time of the armed timer
        self.wakes = 0
        self.resends = 0

    @classmethod
    def for_running_loop(cls) -> KeepAlivePump:
        loop = asyncio.get_running_loop()
        pump = cls._by_loop.get(loop)
        if pump is None:
            pump = cls._by_loop[loop] = cls(loop)
        return pump

    @classmethod
    def existing(cls) -> KeepAlivePump | None:
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:
            return None
        return cls._by_loop.get(loop)

    def add(self, ap: Autopilot) -> None:
        self.members[ap] = None
        self._arm(ap._keepalive_due_s() - ap.link.clock())

    def discard(self, ap: Autopilot) -> None:
        self.members.pop(ap, None)
        if not self.members and self._timer is not None:
            self._timer.cancel()
            self._timer, self._timer_at_s = None, math.inf

    def _arm(self, delay_s: float) -> None:
        at = self.loop.time() + max(delay_s, 0.0)
        if self._timer is not None:
            if self._timer_at_s <= at:
                return
            self._timer.cancel()
        self._timer_at_s = at
        self._timer = self.loop.call_at(at, self._wake)

    def _wake(self) -> None:
        self._timer, self._timer_at_s = None, math.inf
        self.wakes += 1
        next_s = math.inf
        min_sleep_s = math.inf
        for ap in list(self.members):
            period = 1.0 / ap.config.setpoint_rate_hz
            min_sleep_s = min(min_sleep_s, KEEPALIVE_MIN_SLEEP * period)
            left = ap._keepalive_due_s() - ap.link.clock()
            if left <= 0.5 * KEEPALIVE_MIN_SLEEP * period:
                try:
                    ap._keepalive_resend()
                except Exception:
                    log.exception("%s: keep-alive send failed; keep-alive stopped", ap.link.name)
                    self.members.pop(ap, None)
                    continue
                self.resends += 1
                left = ap._keepalive_due_s() - ap.link.clock()
            next_s = min(next_s, left)
        if self.members:
            self._arm(max(next_s, min_sleep_s))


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
