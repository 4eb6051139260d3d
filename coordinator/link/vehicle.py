"""One vehicle's MAVLink link: heartbeat, streams, commands with acknowledgement, params, health.

:class:`VehicleLink` owns one transport (one fixed socket) and one :class:`~.codec.Codec`. Every
received message goes through a table from message type to handler (state messages into the
:class:`~.translate.StateTracker`, replies to the registered expectations); an unknown type is
logged once.

Expect, then send
-----------------
:meth:`VehicleLink.expect` registers the awaited reply (type, predicate, system id) *before* the
request is written, so a fast reply cannot be missed. :meth:`command_long` keeps one expectation
for all attempts (a late ACK of attempt 1 still counts), resends with ``confirmation`` = 0, 1, 2...
every ``command_timeout_s``, waits longer after MAV_RESULT_IN_PROGRESS, and maps the result:
ACCEPTED returns, any other MAV_RESULT raises :class:`CommandRejected` (a subclass per code), no
answer raises :class:`CommandTimeout` after ``attempts * command_timeout_s``.

Health
------
Only message types something consumes (handlers, the tracker, :meth:`VehicleLink.expect`; every
type while :attr:`VehicleLink.listeners` is non-empty) are decoded; the others are counted
undecoded and still appear in :meth:`VehicleLink.message_counts` and the rates (those counts are
not filtered by system id). Heartbeat age, per-type message rates over the last
``rate_window_s``, codec counters (bad data, truncated datagrams, frames lost from sequence
gaps) and transport counters. The vehicle is
*lost* when no HEARTBEAT came for ``lost_timeout_s`` (default 1.5 s; a watchdog checks every
0.1 s, so the loss is reported within 1.6 s < 2 s), *regained* on the next heartbeat.

Above 254 vehicles a vehicle is identified by its link and its system id together:
:attr:`VehicleLink.key` = (link name, system id).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from coordinator.errors import FormupError
from coordinator.law import geodesy
from coordinator.link.connection import ConnectionSpec, parse_connection
from coordinator.link.posvel import DEFAULT_TAU_S
from coordinator.link.translate import StateTracker, VehicleState
from coordinator.link.transport import Transport, UdpTransport, make_transport
from mavcodec.parser import Codec, MAVLinkMessage
from mavcodec.signing import Signing

log = logging.getLogger(__name__)

MAV_RESULT_NAMES = {
    0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
    5: "IN_PROGRESS", 6: "CANCELLED", 7: "COMMAND_LONG_ONLY", 8: "COMMAND_INT_ONLY",
    9: "COMMAND_UNSUPPORTED_MAV_FRAME",
}  # fmt: skip

# ---- errors ------------------------------------------------------------------------------


class LinkTimeout(FormupError):
    """No awaited answer from ``vehicle`` within ``waited_s`` seconds."""

    def __init__(self, vehicle: str, waited_s: float, what: str = "reply") -> None:
        self.vehicle = vehicle
        self.waited_s = waited_s
        self.what = what
        super().__init__(f"{vehicle}: no {what} within {waited_s:.2f} s")


class CommandTimeout(LinkTimeout):
    """A COMMAND_LONG got no COMMAND_ACK after ``attempts`` sends (``waited_s`` in total)."""

    def __init__(self, vehicle: str, command: int, attempts: int, waited_s: float) -> None:
        self.command = command
        self.attempts = attempts
        super().__init__(vehicle, waited_s, f"COMMAND_ACK for command {command} ({attempts} sends)")


class CommandRejected(FormupError):
    """COMMAND_ACK with a result other than ACCEPTED; ``result`` is the MAV_RESULT code."""

    def __init__(self, command: int, result: int, vehicle: str = "") -> None:
        self.command = command
        self.result = result
        self.result_name = MAV_RESULT_NAMES.get(result, str(result))
        self.vehicle = vehicle
        super().__init__(f"{vehicle}: command {command} rejected: MAV_RESULT_{self.result_name}")


class CommandTemporarilyRejected(CommandRejected):
    """MAV_RESULT_TEMPORARILY_REJECTED (1): retry later may work."""


class CommandDenied(CommandRejected):
    """MAV_RESULT_DENIED (2)."""


class CommandUnsupported(CommandRejected):
    """MAV_RESULT_UNSUPPORTED (3)."""


class CommandFailed(CommandRejected):
    """MAV_RESULT_FAILED (4)."""


class VehicleLost(FormupError):
    """No HEARTBEAT from ``vehicle`` for ``waited_s`` seconds."""

    def __init__(self, vehicle: str, waited_s: float) -> None:
        self.vehicle = vehicle
        self.waited_s = waited_s
        super().__init__(f"{vehicle}: lost (no heartbeat for {waited_s:.2f} s)")


_REJECTED_BY_RESULT: dict[int, type[CommandRejected]] = {
    1: CommandTemporarilyRejected, 2: CommandDenied, 3: CommandUnsupported, 4: CommandFailed,
}  # fmt: skip


def rejection(command: int, result: int, vehicle: str = "") -> CommandRejected:
    """The typed error for a non-ACCEPTED MAV_RESULT."""
    return _REJECTED_BY_RESULT.get(result, CommandRejected)(command, result, vehicle)


# ---- configuration -----------------------------------------------------------------------


@dataclass(frozen=True)
class LinkConfig:
    """Link parameters (seconds, hertz; ids are MAVLink system/component ids)."""

    gcs_system_id: int = 255
    gcs_component_id: int = 190
    heartbeat_rate_hz: float = 1.0
    lost_timeout_s: float = 1.5
    command_timeout_s: float = 0.5
    command_attempts: int = 3
    in_progress_timeout_s: float = 5.0
    param_timeout_s: float = 0.5
    param_attempts: int = 3
    rate_window_s: float = 1.0
    fast_codec: bool = True
    target_system: int = 0  # 0: the first autopilot HEARTBEAT chooses it
    target_component: int = 1
    # issue 16 (see coordinator/link/transport.py and signing.py): a UDP link locks to the
    # address whose autopilot HEARTBEAT (target_system, target_component) came first and moves
    # only after the peer has been silent this long; frames of other (system, component) pairs
    # than the target's (target_component and extra_components) are dropped and counted
    peer_silence_s: float = 3.0
    extra_components: tuple[int, ...] = ()
    signing_key: bytes | None = field(default=None, repr=False)  # 32 bytes: MAVLink 2 signing
    signing_link_id: int = 0
    #: the swarm frame shared by the process's links (None: this vehicle's own local frame)
    frame: geodesy.SwarmFrame | None = None
    #: this vehicle's origin becomes the swarm origin when the frame has none (vehicle 1)
    adopt_origin: bool = False
    #: where that vehicle's origin is in the swarm frame (north, east used; m)
    adopt_at_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: while the origin is unknown, GPS_GLOBAL_ORIGIN and HOME_POSITION are requested this often
    origin_request_period_s: float = 1.0
    #: called with each new link before it opens (coordinator.link.tlog.TlogSet.attach)
    on_link: Callable[[Any], None] | None = None
    #: horizontal velocity: "autopilot" (LOCAL_POSITION_NED vx, vy) or "position" (the filtered
    #: derivative of its position, coordinator.link.posvel; time constant velocity_tau_s)
    velocity_source: str = "autopilot"
    velocity_tau_s: float = DEFAULT_TAU_S


@dataclass(frozen=True)
class LinkHealth:
    """A health snapshot; rates in Hz over the last window, counters since the link opened."""

    heartbeat_age_s: float
    lost: bool
    rates_hz: dict[str, float]
    frames_in: int
    bad_data: int
    truncated: int
    lost_frames: int
    frames_out: int
    send_dropped: int
    foreign: int = 0  # datagrams from foreign addresses (and before the peer proved itself)
    foreign_ids: int = 0  # frames of other (system, component) ids
    signing_rejected: int = 0  # unsigned, badly signed, replayed or stale frames


@dataclass
class _Expectation:
    msg_type: str
    predicate: Callable[[MAVLinkMessage], bool] | None
    sysid: int
    future: asyncio.Future[MAVLinkMessage]


@dataclass
class _Rates:
    counts: dict[str, int] = field(default_factory=dict)
    prev: dict[str, int] = field(default_factory=dict)
    t_prev_s: float = 0.0
    rates_hz: dict[str, float] = field(default_factory=dict)


class VehicleLink:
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
        self._waiters: dict[str, list[_Expectation]] = {}
        self._rates = _Rates(t_prev_s=self._t0_s)
        self._unknown_logged: set[str] = set()
        self._tasks: list[asyncio.Task[None]] = []
        self._handlers: dict[str, Callable[[MAVLinkMessage], None]] = {
            "COMMAND_ACK": _noop, "PARAM_VALUE": _noop, "STATUSTEXT": self._on_statustext,
        }  # fmt: skip
        # message ids worth decoding: handlers, the tracker, awaited replies (see _on_data)
        self._wanted_ids: set[int] = {
            _MSG_ID[t] for t in (*self._handlers, *self.tracker._handlers) if t in _MSG_ID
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

    def _resolve(self, waiters: list[_Expectation], m: MAVLinkMessage, sysid: int) -> None:
        keep = []
        for w in waiters:
            if w.future.done():
                continue
            if (w.sysid == 0 or w.sysid == sysid) and (w.predicate is None or w.predicate(m)):
                w.future.set_result(m)
            else:
                keep.append(w)
        waiters[:] = keep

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

    def expect(
        self,
        msg_type: str,
        predicate: Callable[[MAVLinkMessage], bool] | None = None,
        sysid: int | None = None,
    ) -> asyncio.Future[MAVLinkMessage]:
        """Register an awaited message (before sending the request); resolve with the message.

        ``sysid`` None means the link's target system (0: any). Cancel the future to withdraw.
        """
        fut: asyncio.Future[MAVLinkMessage] = asyncio.get_running_loop().create_future()
        sid = self.target_system if sysid is None else sysid
        if msg_type in _MSG_ID:
            self._wanted_ids.add(_MSG_ID[msg_type])
        self._waiters.setdefault(msg_type, []).append(_Expectation(msg_type, predicate, sid, fut))
        return fut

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

    # ---- commands ----------------------------------------------------------------------
    async def command_long(
        self,
        command: int,
        params: tuple[float, ...] = (),
        timeout_s: float | None = None,
        attempts: int | None = None,
    ) -> MAVLinkMessage:
        """COMMAND_LONG with acknowledgement (see the module docstring); returns the ACK."""
        cfg = self.config
        per_try = cfg.command_timeout_s if timeout_s is None else timeout_s
        n_try = cfg.command_attempts if attempts is None else attempts
        p = (tuple(float(v) for v in params) + (0.0,) * 7)[:7]
        t0 = self.clock()
        fut = self.expect("COMMAND_ACK", lambda m: m.command == command)
        try:
            for confirmation in range(n_try):
                self.send(
                    mavlink.MAVLink_command_long_message(
                        self.target_system, self.target_component, command, confirmation, *p
                    )
                )
                done, _ = await asyncio.wait({fut}, timeout=per_try)
                if done:
                    break
            else:
                raise CommandTimeout(self.name, command, n_try, self.clock() - t0)
            ack = fut.result()
            while ack.result == mavlink.MAV_RESULT_IN_PROGRESS:
                fut = self.expect("COMMAND_ACK", lambda m: m.command == command)
                try:
                    ack = await asyncio.wait_for(fut, cfg.in_progress_timeout_s)
                except TimeoutError:
                    raise CommandTimeout(self.name, command, n_try, self.clock() - t0) from None
            if ack.result != mavlink.MAV_RESULT_ACCEPTED:
                raise rejection(command, ack.result, self.name)
            return ack
        finally:
            if not fut.done():
                fut.cancel()

    async def set_message_interval(self, msg_id: int, rate_hz: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL: ``rate_hz`` > 0 sets 1e6 / rate_hz us, 0 stops (-1)."""
        interval_us = 1e6 / rate_hz if rate_hz > 0 else -1.0
        await self.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, interval_us))

    def request_data_stream(self, stream_id: int, rate_hz: int, start: bool = True) -> None:
        """REQUEST_DATA_STREAM (ArduPilot's stream groups; no acknowledgement exists)."""
        self.send(
            mavlink.MAVLink_request_data_stream_message(
                self.target_system, self.target_component, stream_id, int(rate_hz), int(start)
            )
        )

    # ---- parameters --------------------------------------------------------------------
    async def param_get(self, name: str, bytewise_int: bool = False) -> float:
        """Read one parameter (PARAM_REQUEST_READ -> PARAM_VALUE), retried; LinkTimeout if mute.

        ``bytewise_int``: an INT32 value arrives bit-cast in the float (PX4); returned as int.
        """
        cfg = self.config
        t0 = self.clock()
        fut = self.expect("PARAM_VALUE", lambda m: _param_name(m) == name)
        try:
            for _ in range(cfg.param_attempts):
                self.send(
                    mavlink.MAVLink_param_request_read_message(
                        self.target_system, self.target_component, name.encode(), -1
                    )
                )
                done, _ = await asyncio.wait({fut}, timeout=cfg.param_timeout_s)
                if done:
                    return _param_value(fut.result(), bytewise_int)
            raise LinkTimeout(self.name, self.clock() - t0, f"PARAM_VALUE {name}")
        finally:
            if not fut.done():
                fut.cancel()

    async def param_set(
        self, name: str, value: float, param_type: int = 9, bytewise_int: bool = False
    ) -> float:
        """Set a parameter (PARAM_SET) and return the value echoed in PARAM_VALUE.

        ``param_type`` is MAV_PARAM_TYPE (9 REAL32, 6 INT32); with ``bytewise_int`` an INT32 is
        bit-cast into the float (PX4), otherwise sent as a float (ArduPilot).
        """
        cfg = self.config
        wire = (
            struct.unpack("<f", struct.pack("<i", int(value)))[0]
            if bytewise_int and param_type == mavlink.MAV_PARAM_TYPE_INT32
            else float(value)
        )
        t0 = self.clock()
        fut = self.expect("PARAM_VALUE", lambda m: _param_name(m) == name)
        try:
            for _ in range(cfg.param_attempts):
                self.send(
                    mavlink.MAVLink_param_set_message(
                        self.target_system, self.target_component, name.encode(), wire, param_type
                    )
                )
                done, _ = await asyncio.wait({fut}, timeout=cfg.param_timeout_s)
                if done:
                    return _param_value(fut.result(), bytewise_int)
            raise LinkTimeout(self.name, self.clock() - t0, f"PARAM_VALUE {name} after PARAM_SET")
        finally:
            if not fut.done():
                fut.cancel()

    # ---- health ------------------------------------------------------------------------
    def heartbeat_age_s(self) -> float:
        return self.clock() - self._t_heartbeat_s if self.heartbeat is not None else math.inf

    def rates_hz(self) -> dict[str, float]:
        """Message rates over the last completed window (updated by the watchdog)."""
        return dict(self._rates.rates_hz)

    def message_counts(self) -> dict[str, int]:
        """Messages received from the target per type, including those counted undecoded."""
        counts = dict(self._rates.counts)
        for msgid, n in self.codec.counters.skipped.items():
            name = _MSG_NAME.get(msgid, str(msgid))
            counts[name] = counts.get(name, 0) + n
        return counts

    def health(self) -> LinkHealth:
        c, t = self.codec.counters, self.transport.counters
        return LinkHealth(
            heartbeat_age_s=self.heartbeat_age_s(), lost=self.lost, rates_hz=self.rates_hz(),
            frames_in=c.frames_in, bad_data=c.bad_data, truncated=c.truncated,
            lost_frames=c.lost_frames, frames_out=c.frames_out,
            send_dropped=t.send_dropped + t.send_errors, foreign=t.foreign + t.unproven,
            foreign_ids=c.foreign_ids,
            signing_rejected=self.codec.signing.counters.rejected if self.codec.signing else 0,
        )  # fmt: skip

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


_MSG_ID: dict[str, int] = {cls.msgname: i for i, cls in mavlink.mavlink_map.items()}
#: the message types whose arrival :attr:`VehicleLink.on_telemetry` announces
_TELEMETRY = frozenset({"ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED"})
_ORIGIN_MESSAGES = (mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
_MSG_NAME: dict[int, str] = {i: name for name, i in _MSG_ID.items()}


def _noop(m: Any) -> None:
    return None


def _is_autopilot_heartbeat(m: MAVLinkMessage) -> bool:
    return m.type != mavlink.MAV_TYPE_GCS and m.autopilot != mavlink.MAV_AUTOPILOT_INVALID


def _param_name(m: MAVLinkMessage) -> str:
    pid = m.param_id
    if isinstance(pid, bytes):
        pid = pid.decode("ascii", "replace")
    return pid.rstrip("\x00")


def _param_value(m: MAVLinkMessage, bytewise_int: bool) -> float:
    if bytewise_int and m.param_type in (
        mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_UINT32, mavlink.MAV_PARAM_TYPE_INT8,
        mavlink.MAV_PARAM_TYPE_UINT8, mavlink.MAV_PARAM_TYPE_INT16, mavlink.MAV_PARAM_TYPE_UINT16,
    ):  # fmt: skip
        return float(struct.unpack("<i", struct.pack("<f", m.param_value))[0])
    return float(m.param_value)
