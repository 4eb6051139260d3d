"""One vehicle's MAVLink link: heartbeat, streams, commands with acknowledgement, params, health.

:class:`VehicleLink` owns one transport (:func:`make_transport`'s: one fixed socket) and one
:class:`~.codec.Codec`. Every received message goes through a table from message type to handler
(state messages into the :class:`~.translate.StateTracker`, replies to the registered
expectations); an unknown type is logged once.

The requests and their replies are :mod:`coordinator.link.requests`, the health queries
:mod:`coordinator.link.health`, the parameters :mod:`coordinator.link.linkconfig` and the errors
:mod:`coordinator.link.linkerrors`.

Lost and regained
-----------------
The vehicle is *lost* when no HEARTBEAT came for ``lost_timeout_s`` (default 1.5 s; a watchdog
checks every 0.1 s, so the loss is reported within 1.6 s < 2 s), *regained* on the next
heartbeat.

Above 254 vehicles a vehicle is identified by its link and its system id together:
:attr:`VehicleLink.key` = (link name, system id).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from coordinator.errors import FormupError
from coordinator.link.connection import ConnectionSpec, parse_connection
from coordinator.link.health import Health, Rates
from coordinator.link.linkconfig import LinkConfig
from coordinator.link.linkerrors import LinkTimeout
from coordinator.link.requests import MSG_ID, Expectation, Requests
from coordinator.link.streams import SerialTransport, TcpTransport
from coordinator.link.translate import StateTracker, VehicleState
from coordinator.link.transport import OnData, Transport
from coordinator.link.udp import UdpTransport
from mavcodec.parser import Codec, MAVLinkMessage
from mavcodec.signing import Signing

log = logging.getLogger(__name__)


def make_transport(spec: ConnectionSpec, on_data: OnData) -> Transport:
    """The transport for a connection spec (not yet opened: ``await t.open()``)."""
    if spec.kind in ("udpin", "udpout"):
        return UdpTransport(spec, on_data)
    if spec.kind == "tcp":
        return TcpTransport(spec, on_data)
    return SerialTransport(spec, on_data)


class VehicleLink(Requests, Health):
    """The coordinator's MAVLink link to one vehicle (see the module docstring).

    ``connection`` is a connection string or a :class:`ConnectionSpec`; ``name`` labels errors
    and logs (default: the connection string). ``clock`` is the monotonic clock (injectable).
    """

    def __init__(
        self,
        connection: str | ConnectionSpec,
        config: LinkConfig | None = None,
        name: str | None = None,
        clock: Callable[[], float] = time.monotonic,
        mode_name: Callable[[int, int], str] | None = None,
    ) -> None:
        self.spec = parse_connection(connection) if isinstance(connection, str) else connection
        self.config = config or LinkConfig()
        self.name = name or str(self.spec)
        self.clock = clock
        self.codec = Codec(self.config.gcs_system_id, self.config.gcs_component_id,
                           fast=self.config.fast_codec)  # fmt: skip
        self.transport: Transport = make_transport(self.spec, self._on_data)
        if self.config.on_link is not None:
            self.config.on_link(self)
        self.target_system = self.config.target_system
        self.target_component = self.config.target_component
        if self.config.signing_key is not None:
            self.codec.signing = Signing(self.config.signing_key, self.config.signing_link_id)
        if isinstance(self.transport, UdpTransport):
            self.transport.peer_silence_s = self.config.peer_silence_s
            self.transport.proof = lambda data: self.codec.proves(
                data, self.target_system, self.target_component
            )
        self._accept_sources()
        self.tracker = StateTracker(
            self.target_system, mode_name, self.config.frame, self.config.adopt_origin,
            self.config.adopt_at_ned_m, self.config.velocity_source, self.config.velocity_tau_s,
        )  # fmt: skip
        self._t_origin_request_s = -math.inf
        self.listeners: list[Callable[[MAVLinkMessage], None]] = []
        self.lost = False
        self.lost_callbacks: list[Callable[[VehicleLink, bool], None]] = []
        #: called (no arguments) after a datagram that carried attitude or position telemetry
        #: of the target system has been folded into :attr:`state` (the agent group steps on it)
        self.on_telemetry: Callable[[], None] | None = None
        self.heartbeat: MAVLinkMessage | None = None
        self._t0_s = clock()
        self._t_heartbeat_s = math.nan
        self._waiters: dict[str, list[Expectation]] = {}
        self._rates = Rates(t_prev_s=self._t0_s)
        self._unknown_logged: set[str] = set()
        self._tasks: list[asyncio.Task[None]] = []
        self._handlers: dict[str, Callable[[MAVLinkMessage], None]] = {
            "COMMAND_ACK": _noop, "PARAM_VALUE": _noop, "STATUSTEXT": self._on_statustext,
        }  # fmt: skip
        # message ids worth decoding: handlers, the tracker, awaited replies (see _on_data)
        self._wanted_ids: set[int] = {
            MSG_ID[t] for t in (*self._handlers, *self.tracker._handlers) if t in MSG_ID
        }
        self._gcs_heartbeat = mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
        )

    # ---- identity and state ------------------------------------------------------------
    @property
    def key(self) -> tuple[str, int]:
        """(link name, system id): unique even above 254 vehicles."""
        return (self.name, self.target_system)

    def _accept_sources(self) -> None:
        """Accept frames of the target system's components only (all until it is known)."""
        if self.target_system:
            comps = (self.target_component, *self.config.extra_components)
            self.codec.sources = frozenset((self.target_system, c) for c in comps)

    @property
    def state(self) -> VehicleState:
        return self.tracker.state

    @property
    def origin_known(self) -> bool:
        """The vehicle's positions are in the swarm frame (its origin and the swarm's known):
        until then it is not ready to arm."""
        return bool(self.tracker._f.get("origin_known", False))

    @property
    def origin_status(self) -> str:
        """One line on the vehicle's origin (known and where, what it waits for, what is wrong)."""
        return str(self.tracker._f.get("origin_status", "no origin yet"))

    def request_origin(self) -> None:
        """Ask for GPS_GLOBAL_ORIGIN and HOME_POSITION (MAV_CMD_REQUEST_MESSAGE, unacknowledged
        here: the watchdog asks again every ``origin_request_period_s`` until the origin is
        known; ArduPilot sets its EKF origin only once GPS is good)."""
        for msg_id in _ORIGIN_MESSAGES:
            self.send(
                mavlink.MAVLink_command_long_message(
                    self.target_system, self.target_component,
                    mavlink.MAV_CMD_REQUEST_MESSAGE, 0, msg_id, 0, 0, 0, 0, 0, 0,
                )
            )  # fmt: skip

    def time_boot_ms(self) -> int:
        """Milliseconds since this link started (our outgoing time_boot_ms)."""
        return int((self.clock() - self._t0_s) * 1000.0) & 0xFFFFFFFF

    # ---- lifecycle ---------------------------------------------------------------------
    async def open(self) -> None:
        """Open the transport and start the GCS heartbeat and the watchdog."""
        await self.transport.open()
        loop = asyncio.get_running_loop()
        self._tasks.append(loop.create_task(self._heartbeat_loop()))
        self._tasks.append(loop.create_task(self._watchdog_loop()))

    async def connect(self, timeout_s: float = 10.0) -> MAVLinkMessage:
        """Open and wait for the vehicle's first autopilot HEARTBEAT (LinkTimeout otherwise)."""
        if not self._tasks:
            await self.open()
        return await self.wait_heartbeat(timeout_s)

    async def wait_heartbeat(self, timeout_s: float = 10.0) -> MAVLinkMessage:
        """The next autopilot HEARTBEAT of the target (any autopilot if none chosen yet)."""
        t0 = self.clock()
        if self.heartbeat is not None and self.clock() - self._t_heartbeat_s < 0.05:
            return self.heartbeat
        fut = self.expect("HEARTBEAT", _is_autopilot_heartbeat, self.target_system)
        try:
            return await asyncio.wait_for(fut, timeout_s)
        except TimeoutError:
            raise LinkTimeout(self.name, self.clock() - t0, "HEARTBEAT") from None

    async def close(self) -> None:
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await asyncio.wait_for(t, 1.0)
        self._tasks.clear()
        self.transport.close()
        for waiters in self._waiters.values():
            for w in waiters:
                if not w.future.done():
                    w.future.cancel()
        self._waiters.clear()

    async def __aenter__(self) -> VehicleLink:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # ---- receive -----------------------------------------------------------------------
    def _on_data(self, data: bytes, is_datagram: bool) -> None:
        codec = self.codec
        # with a listener every message is wanted; else only the types something consumes
        codec.wanted = None if self.listeners else self._wanted_ids
        msgs = codec.feed_datagram(data) if is_datagram else codec.feed_stream(data)
        if not msgs:
            return
        now = self.clock()
        target = self.target_system
        counts = self._rates.counts
        tracker = self.tracker
        telemetry = False
        for m in msgs:
            mtype = m.get_type()
            sysid = m.get_srcSystem()
            if mtype == "HEARTBEAT":
                if not _is_autopilot_heartbeat(m):
                    continue
                self._on_heartbeat(m, now)
                target = self.target_system
            if target and sysid != target:
                continue
            counts[mtype] = counts.get(mtype, 0) + 1
            if mtype in _TELEMETRY:
                telemetry = True
            if not tracker.fold(mtype, m, now):
                h = self._handlers.get(mtype)
                if h is not None:
                    h(m)
                elif mtype not in self._unknown_logged:
                    self._unknown_logged.add(mtype)
                    log.debug("%s: unhandled message type %s", self.name, mtype)
            waiters = self._waiters.get(mtype)
            if waiters:
                self._resolve(waiters, m, sysid)
            for fn in self.listeners:
                fn(m)
        if telemetry and self.on_telemetry is not None:
            self.on_telemetry()

    def _on_heartbeat(self, m: MAVLinkMessage, now: float) -> None:
        sysid = m.get_srcSystem()
        if not self.target_system:
            self.target_system = sysid
            self.tracker.system_id = sysid
            self.tracker._f["system_id"] = sysid
            self._accept_sources()
        if sysid != self.target_system:
            return
        self.heartbeat = m
        self._t_heartbeat_s = now
        if self.lost:
            self.lost = False
            log.info("%s: regained", self.name)
            for cb in self.lost_callbacks:
                cb(self, False)

    def _on_statustext(self, m: MAVLinkMessage) -> None:
        log.info("%s: STATUSTEXT %s", self.name, getattr(m, "text", ""))

    # ---- send --------------------------------------------------------------------------
    def send(self, msg: MAVLinkMessage) -> None:
        """Encode and send one pymavlink message (never blocks)."""
        self.transport.send(self.codec.encode(msg))

    def send_heartbeat(self) -> None:
        self.send(self._gcs_heartbeat)

    def send_attitude_target(
        self,
        q_wxyz: tuple[float, float, float, float],
        thrust: float,
        body_rates_radps: tuple[float, float, float] | None = None,
        time_boot_ms: int | None = None,
    ) -> None:
        """SET_ATTITUDE_TARGET with the autopilot's raw ``thrust`` (0..1).

        ``time_boot_ms``: the vehicle's time of the telemetry this target answers (PX4 and
        ArduPilot ignore the field on receipt; vehiclesim's ``--sync-gcs`` waits for it); None:
        this link's own milliseconds since it started.

        type_mask 7 (ignore body rates: quaternion + thrust) without rates, 0 with them; the
        thrust-ignore bit (64) is never set. ``q_wxyz`` (FRD -> NED) is normalised here
        (ArduPilot rejects a quaternion off unit length by more than 1e-3).
        """
        w, x, y, z = q_wxyz
        n = math.sqrt(w * w + x * x + y * y + z * z)
        if not n > 0.0 or not math.isfinite(n):
            raise ValueError(f"quaternion {q_wxyz!r} cannot be normalised")
        q = (w / n, x / n, y / n, z / n)
        if body_rates_radps is None:
            mask, rates = 7, (0.0, 0.0, 0.0)
        else:
            mask, rates = 0, body_rates_radps
        thrust = min(max(float(thrust), 0.0), 1.0)
        self.transport.send(
            self.codec.encode_set_attitude_target(
                self.time_boot_ms() if time_boot_ms is None else time_boot_ms,
                self.target_system,
                self.target_component,
                mask,
                q,
                rates,
                thrust,
            )
        )

    def send_position_target_local_ned(
        self,
        pos_ned_m: tuple[float, float, float],
        yaw_rad: float | None = None,
        vel_ned_mps: tuple[float, float, float] | None = None,
    ) -> None:
        """SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED (z down).

        ``pos_ned_m`` and ``vel_ned_mps`` are in the swarm frame (as :attr:`state`) and are
        converted into the vehicle's own local frame here (FormupError while its origin is not
        known). type_mask 0x0DF8 (position only), yaw used when given (0x09F8), velocity
        feed-forward when given (clears the velocity-ignore bits).
        """
        xf = self.tracker.transform
        if xf is None:
            raise FormupError(f"{self.name}: no position target before its origin is known "
                              f"({self.origin_status})")  # fmt: skip
        pos_ned_m = xf.pos_to_local(*pos_ned_m)
        if vel_ned_mps is not None:
            vel_ned_mps = xf.vel_to_local(*vel_ned_mps)
        mask = 0x0DF8
        if yaw_rad is not None:
            mask &= ~0x0400
        if vel_ned_mps is not None:
            mask &= ~0x0038
        vx, vy, vz = vel_ned_mps or (0.0, 0.0, 0.0)
        self.send(
            mavlink.MAVLink_set_position_target_local_ned_message(
                self.time_boot_ms(),
                self.target_system,
                self.target_component,
                mavlink.MAV_FRAME_LOCAL_NED,
                mask,
                *pos_ned_m,
                vx,
                vy,
                vz,
                0.0,
                0.0,
                0.0,
                yaw_rad or 0.0,
                0.0,
            )
        )

    async def _heartbeat_loop(self) -> None:
        period = 1.0 / self.config.heartbeat_rate_hz
        while True:
            self.send_heartbeat()
            await asyncio.sleep(period)

    async def _watchdog_loop(self) -> None:
        r = self._rates
        while True:
            await asyncio.sleep(0.1)
            now = self.clock()
            if now - r.t_prev_s >= self.config.rate_window_s:
                dt = now - r.t_prev_s
                counts = self.message_counts()
                r.rates_hz = {k: (v - r.prev.get(k, 0)) / dt for k, v in counts.items()}
                r.prev = counts
                r.t_prev_s = now
            if (
                self.heartbeat is not None
                and not self.origin_known
                and now - self._t_origin_request_s >= self.config.origin_request_period_s
            ):
                self._t_origin_request_s = now
                self.request_origin()
            if self.heartbeat is not None and not self.lost:
                age = now - self._t_heartbeat_s
                if age > self.config.lost_timeout_s:
                    self.lost = True
                    log.warning("%s: lost (no heartbeat for %.2f s)", self.name, age)
                    for cb in self.lost_callbacks:
                        cb(self, True)


#: the message types whose arrival :attr:`VehicleLink.on_telemetry` announces
_TELEMETRY = frozenset({"ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED"})
_ORIGIN_MESSAGES = (mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, mavlink.MAVLINK_MSG_ID_HOME_POSITION)


def _noop(m: Any) -> None:
    return None


def _is_autopilot_heartbeat(m: MAVLinkMessage) -> bool:
    return m.type != mavlink.MAV_TYPE_GCS and m.autopilot != mavlink.MAV_AUTOPILOT_INVALID
