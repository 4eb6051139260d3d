"""The common flight interface over a :class:`~coordinator.link.vehicle.VehicleLink`
(:class:`Autopilot`): streams, setpoints and their keep-alive, modes and arming, the take-off
climb; the PX4 and ArduPilot encodings are :mod:`coordinator.link.profiles`.

The agent code calls, whatever the autopilot (``connect_vehicle`` is
:func:`coordinator.link.profiles.connect_vehicle`)::

    ap = await connect_vehicle("udpin:0.0.0.0:14540", FlightConfig())
    await ap.request_streams()                 # ATTITUDE, LOCAL_POSITION_NED at >= 50 Hz
    await ap.prepare_offboard(AttitudeTarget())  # setpoints first, then OFFBOARD / GUIDED_NOGPS
    await ap.arm()
    await ap.takeoff(2.0)                      # attitude-target climb (no AUTO takeoff)
    ap.send_attitude_target(q_wxyz, thrust_norm)   # the law, at 50 Hz
    await ap.hold(); await ap.land(); await ap.disarm()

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
import logging
import math
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from coordinator.link.flight import AttitudeTarget, FlightConfig, HoverThrustEstimator
from coordinator.link.keepalive import KEEPALIVE_AFTER, KeepAlivePump
from coordinator.link.linkerrors import CommandRejected, LinkTimeout
from coordinator.link.readiness import Readiness, ReadyFacts
from coordinator.link.translate import euler_to_q_wxyz
from coordinator.link.vehicle import VehicleLink
from mavcodec.messages import MAVLinkMessage

log = logging.getLogger(__name__)

FORCE_ARM_MAGIC = 21196


class ModeTimeout(LinkTimeout):
    """The heartbeat did not show the requested mode (or arming state) in time."""


class Autopilot(Readiness):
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
        ``(1 - 0.39 / 0.5) / kp`` = 0.44 m high, outside ``tol_m``, and the takeoff never ends.
        Done when |z - alt_m| < ``tol_m`` and |w| < 0.3 m/s;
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
