"""Requests to the vehicle and their awaited replies: expectations, COMMAND_LONG with
acknowledgement and retries, message intervals and data streams, parameters
(:class:`Requests`, which :class:`~coordinator.link.vehicle.VehicleLink` inherits).

Expect, then send
-----------------
:meth:`VehicleLink.expect` registers the awaited reply (type, predicate, system id) *before* the
request is written, so a fast reply cannot be missed. :meth:`command_long` keeps one expectation
for all attempts (a late ACK of attempt 1 still counts), resends with ``confirmation`` = 0, 1, 2...
every ``command_timeout_s``, waits longer after MAV_RESULT_IN_PROGRESS, and maps the result:
ACCEPTED returns, any other MAV_RESULT raises :class:`CommandRejected` (a subclass per code), no
answer raises :class:`CommandTimeout` after ``attempts * command_timeout_s``.
"""

from __future__ import annotations

import asyncio
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from coordinator.link.linkconfig import LinkConfig
from coordinator.link.linkerrors import CommandTimeout, LinkTimeout, rejection
from mavcodec.parser import MAVLinkMessage

#: message type -> message id (pymavlink's common dialect)
MSG_ID: dict[str, int] = {cls.msgname: i for i, cls in mavlink.mavlink_map.items()}


@dataclass
class Expectation:
    msg_type: str
    predicate: Callable[[MAVLinkMessage], bool] | None
    sysid: int
    future: asyncio.Future[MAVLinkMessage]


class Requests:
    """The request side of :class:`~coordinator.link.vehicle.VehicleLink` (see the module
    docstring); the link's receive path resolves the expectations."""

    name: str
    config: LinkConfig
    clock: Callable[[], float]
    target_system: int
    target_component: int
    _waiters: dict[str, list[Expectation]]
    _wanted_ids: set[int]

    if TYPE_CHECKING:

        def send(self, msg: MAVLinkMessage) -> None: ...

    def _resolve(self, waiters: list[Expectation], m: MAVLinkMessage, sysid: int) -> None:
        keep = []
        for w in waiters:
            if w.future.done():
                continue
            if (w.sysid == 0 or w.sysid == sysid) and (w.predicate is None or w.predicate(m)):
                w.future.set_result(m)
            else:
                keep.append(w)
        waiters[:] = keep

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
        if msg_type in MSG_ID:
            self._wanted_ids.add(MSG_ID[msg_type])
        self._waiters.setdefault(msg_type, []).append(Expectation(msg_type, predicate, sid, fut))
        return fut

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
