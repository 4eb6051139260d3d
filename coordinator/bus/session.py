"""formup's messages on one Zenoh session, for one swarm: :class:`Bus` publishes each message
kind on its key, declares the subscriptions and liveliness watches
(:mod:`coordinator.bus.subscription`), the liveliness tokens and the snapshot queryable, and
closes them all; :func:`open_bus` opens one from a json5 file (:mod:`coordinator.bus.zconfig`).

``open_bus(config_path, swarm, listen=[...], connect=[...], mode=...)`` overrides the file's
endpoints, so tests and several processes on one host can use free ports.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import zenoh

from coordinator.bus.codec import (
    BusDecodeError,
    CommandMsg,
    EventMsg,
    Message,
    MetricsMsg,
    SetpointMsg,
    SnapshotMsg,
    StatusMsg,
    VehicleStateMsg,
    decode_as,
    encode,
)
from coordinator.bus.keys import KeyNameError, SwarmKeys, vehicle_id
from coordinator.bus.subscription import AliveWatch, M, Subscription, zenoh_callback
from coordinator.bus.zconfig import BusOpenError, open_session
from coordinator.errors import FormupError


def open_bus(
    config_path: str | Path,
    swarm: str,
    *,
    mode: str | None = None,
    listen: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
    loop: asyncio.AbstractEventLoop | None = None,
) -> Bus:
    """Open a :class:`Bus` for ``swarm`` from a json5 Zenoh configuration file."""
    keys = SwarmKeys(swarm)
    session = open_session(config_path, mode=mode, listen=listen, connect=connect)
    return Bus(session, keys, loop=loop)


#: the real-time publishers' ``express`` flag (see :meth:`Bus._publisher`)
REALTIME_EXPRESS = False


class Bus:
    """formup's messages on one Zenoh session, for one swarm.

    Publishing is synchronous and cheap (encode + a non-blocking put). Subscriptions hop to the
    asyncio loop given at construction, or else the running loop where ``subscribe_*`` is called.
    """

    def __init__(
        self,
        session: zenoh.Session,
        keys: SwarmKeys,
        *,
        loop: asyncio.AbstractEventLoop | None = None,
    ) -> None:
        self.session = session
        self.keys = keys
        self.query_decode_errors = 0
        self.snapshots_served = 0
        self._loop = loop
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._by_vehicle: dict[tuple[str, str], zenoh.Publisher] = {}
        self._subscriptions: list[Subscription[Any]] = []
        self._watches: list[AliveWatch] = []
        self._tokens: dict[str, zenoh.LivelinessToken] = {}
        self._queryables: list[Any] = []
        self._closed = False

    @property
    def swarm(self) -> str:
        """The swarm's name."""
        return self.keys.swarm

    # ------------------------------------------------------------------ publishing

    def _publisher(self, key: str, realtime: bool) -> zenoh.Publisher:
        pub = self._publishers.get(key)
        if pub is None:
            if realtime:
                # drop rather than queue a stale state; not express: Zenoh's batching adds about
                # 0.5 ms of median latency to a subscriber on another session and saves the
                # publisher about 10 us of CPU a put
                pub = self.session.declare_publisher(
                    key,
                    congestion_control=zenoh.CongestionControl.DROP,
                    priority=zenoh.Priority.DATA_HIGH,
                    express=REALTIME_EXPRESS,
                )
            else:  # commands, events, metrics: every one matters
                pub = self.session.declare_publisher(
                    key,
                    congestion_control=zenoh.CongestionControl.BLOCK,
                    priority=zenoh.Priority.INTERACTIVE_HIGH,
                )
            self._publishers[key] = pub
        return pub

    def _put(self, key: str, msg: Message, realtime: bool) -> None:
        if self._closed:
            raise BusOpenError("<bus>", "publish on a closed bus")
        self._publisher(key, realtime).put(encode(msg))

    def _vehicle_publisher(self, vid: str, topic: str) -> zenoh.Publisher:
        """The real-time publisher of one vehicle's topic, looked up by ``(id, topic)`` without
        rebuilding and re-validating its key (states and setpoints go out 50 times a second per
        vehicle)."""
        pub = self._by_vehicle.get((vid, topic))
        if pub is None:
            key = self.keys.state(vid) if topic == "state" else self.keys.setpoint(vid)
            pub = self._by_vehicle[(vid, topic)] = self._publisher(key, True)
        return pub

    def publish_state(self, msg: VehicleStateMsg) -> None:
        """Put ``msg`` on ``formup/<swarm>/vehicle/<id>/state``."""
        if self._closed:
            raise BusOpenError("<bus>", "publish on a closed bus")
        self._vehicle_publisher(msg.vehicle_id, "state").put(encode(msg))

    def publish_setpoint(self, msg: SetpointMsg) -> None:
        """Put ``msg`` on ``formup/<swarm>/vehicle/<id>/setpoint``."""
        if self._closed:
            raise BusOpenError("<bus>", "publish on a closed bus")
        self._vehicle_publisher(msg.vehicle_id, "setpoint").put(encode(msg))

    def publish_status(self, msg: StatusMsg) -> None:
        """Put ``msg`` on ``formup/<swarm>/vehicle/<id>/status``."""
        self._put(self.keys.status(msg.vehicle_id), msg, True)

    def publish_metrics(self, msg: MetricsMsg) -> None:
        """Put ``msg`` on ``formup/<swarm>/metrics``."""
        self._put(self.keys.metrics, msg, False)

    def publish_command(self, msg: CommandMsg) -> None:
        """Put ``msg`` on ``formup/<swarm>/mission/command``."""
        self._put(self.keys.mission_command, msg, False)

    def publish_event(self, msg: EventMsg) -> None:
        """Put ``msg`` on ``formup/<swarm>/mission/event``."""
        self._put(self.keys.mission_event, msg, False)

    # ------------------------------------------------------------------ subscribing

    def _loop_for(self, handler: object) -> asyncio.AbstractEventLoop | None:
        if self._loop is not None:
            return self._loop
        try:
            return asyncio.get_running_loop()
        except RuntimeError:
            if handler is not None:
                raise FormupError(
                    "a bus subscription with a handler needs a running asyncio loop "
                    "(or Bus(loop=...))"
                ) from None
            return None

    def _subscribe(
        self,
        key_expr: str,
        cls: type[M],
        handler: Callable[[M], object] | None,
        *,
        coalesce: bool,
        expected_id: Callable[[str], str | None],
    ) -> Subscription[M]:
        sub = Subscription(key_expr, cls, handler, self._loop_for(handler), coalesce, expected_id)
        sub._zsub = self.session.declare_subscriber(key_expr, zenoh_callback(sub._on_sample))
        self._subscriptions.append(sub)
        return sub

    def _vehicle_id_of_key(self, key: str) -> str | None:
        try:
            return self.keys.parse_vehicle(key)[0]
        except KeyNameError:
            return None

    def subscribe_state(
        self, vid: int | str, handler: Callable[[VehicleStateMsg], object] | None = None
    ) -> Subscription[VehicleStateMsg]:
        """Latest-wins subscription to one vehicle's state."""
        want = vehicle_id(vid)
        return self._subscribe(
            self.keys.state(want),
            VehicleStateMsg,
            handler,
            coalesce=True,
            expected_id=lambda _k: want,
        )

    def subscribe_states(
        self, handler: Callable[[VehicleStateMsg], object] | None = None
    ) -> Subscription[VehicleStateMsg]:
        """Every vehicle's state, latest wins per vehicle (dashboard, supervisor, store)."""
        return self._subscribe(
            self.keys.all_states,
            VehicleStateMsg,
            handler,
            coalesce=True,
            expected_id=self._vehicle_id_of_key,
        )

    def subscribe_setpoints(
        self,
        handler: Callable[[SetpointMsg], object] | None = None,
        vid: int | str | None = None,
    ) -> Subscription[SetpointMsg]:
        """Setpoints of one vehicle (``vid``) or all, latest wins per vehicle."""
        key = self.keys.all_setpoints if vid is None else self.keys.setpoint(vid)
        return self._subscribe(
            key, SetpointMsg, handler, coalesce=True, expected_id=self._vehicle_id_of_key
        )

    def subscribe_status(
        self,
        handler: Callable[[StatusMsg], object] | None = None,
        vid: int | str | None = None,
    ) -> Subscription[StatusMsg]:
        """Statuses of one vehicle (``vid``) or all, latest wins per vehicle."""
        key = self.keys.all_status if vid is None else self.keys.status(vid)
        return self._subscribe(
            key, StatusMsg, handler, coalesce=True, expected_id=self._vehicle_id_of_key
        )

    def subscribe_metrics(
        self, handler: Callable[[MetricsMsg], object] | None = None
    ) -> Subscription[MetricsMsg]:
        """Swarm metrics, latest wins."""
        return self._subscribe(
            self.keys.metrics, MetricsMsg, handler, coalesce=True, expected_id=lambda _k: None
        )

    def subscribe_commands(
        self, handler: Callable[[CommandMsg], object]
    ) -> Subscription[CommandMsg]:
        """Every mission command, in arrival order (never coalesced)."""
        return self._subscribe(
            self.keys.mission_command,
            CommandMsg,
            handler,
            coalesce=False,
            expected_id=lambda _k: None,
        )

    def subscribe_events(self, handler: Callable[[EventMsg], object]) -> Subscription[EventMsg]:
        """Every mission event and command reply, in arrival order (never coalesced)."""
        return self._subscribe(
            self.keys.mission_event,
            EventMsg,
            handler,
            coalesce=False,
            expected_id=lambda _k: None,
        )

    @property
    def decode_errors(self) -> int:
        """Payloads rejected so far, over every subscription and snapshot query."""
        return self.query_decode_errors + sum(s.stats.decode_errors for s in self._subscriptions)

    # ------------------------------------------------------------------ liveliness

    def declare_alive(self, agent_id: int | str) -> None:
        """Announce ``agent_id`` with a liveliness token on ``formup/<swarm>/alive/<id>``; it is
        withdrawn by :meth:`withdraw_alive`, on :meth:`close`, or when this process dies."""
        aid = vehicle_id(agent_id)
        if aid not in self._tokens:
            self._tokens[aid] = self.session.liveliness().declare_token(self.keys.alive(aid))

    def withdraw_alive(self, agent_id: int | str) -> None:
        """Undeclare the liveliness token of ``agent_id`` (a loss for every watcher)."""
        token = self._tokens.pop(vehicle_id(agent_id), None)
        if token is not None:
            token.undeclare()

    def watch_alive(self, on_change: Callable[[str, bool], object] | None = None) -> AliveWatch:
        """Watch the swarm's liveliness tokens (needs a running loop or ``Bus(loop=...)``)."""
        loop = self._loop_for(True)
        assert loop is not None
        watch = AliveWatch(self.keys, on_change, loop)
        watch._zsub = self.session.liveliness().declare_subscriber(
            self.keys.all_alive, zenoh_callback(watch._on_sample), history=True
        )
        self._watches.append(watch)
        return watch

    # ------------------------------------------------------------------ snapshot queryable

    def serve_snapshot(self, provider: Callable[[], SnapshotMsg]) -> None:
        """Answer queries on ``formup/<swarm>/snapshot`` with ``provider()``.

        ``provider`` runs on a Zenoh thread: it must be thread-safe and quick, e.g. return an
        immutable :class:`SnapshotMsg` that the loop replaces as states arrive. An exception in
        it becomes an error reply.
        """
        key = self.keys.snapshot

        def on_query(query: zenoh.Query) -> None:
            try:
                payload = encode(provider())
            except Exception as exc:
                query.reply_err(f"{type(exc).__name__}: {exc}")
                return
            query.reply(key, payload)
            self.snapshots_served += 1

        self._queryables.append(self.session.declare_queryable(key, on_query))

    def get_snapshot(self, timeout_s: float = 1.0) -> SnapshotMsg | None:
        """Blocking query of the swarm snapshot: the first valid reply, or ``None`` if nobody
        answered within ``timeout_s``. Do not call it in the event loop; see
        :meth:`query_snapshot`."""
        for reply in self.session.get(self.keys.snapshot, timeout=timeout_s):
            ok = reply.ok
            if ok is None:
                continue
            try:
                return decode_as(ok.payload.to_bytes(), SnapshotMsg)
            except BusDecodeError:
                self.query_decode_errors += 1
        return None

    async def query_snapshot(self, timeout_s: float = 1.0) -> SnapshotMsg | None:
        """:meth:`get_snapshot` off the event loop (in a worker thread)."""
        return await asyncio.to_thread(self.get_snapshot, timeout_s)

    # ------------------------------------------------------------------ closing

    def close(self) -> None:
        """Undeclare everything and close the session (idempotent)."""
        if self._closed:
            return
        self._closed = True
        for sub in self._subscriptions:
            sub.close()
        for watch in self._watches:
            watch.close()
        for token in self._tokens.values():
            with contextlib.suppress(Exception):
                token.undeclare()
        self._tokens.clear()
        for obj in [*self._queryables, *self._publishers.values()]:
            with contextlib.suppress(Exception):
                obj.undeclare()
        self._queryables.clear()
        self._publishers.clear()
        self._by_vehicle.clear()
        self.session.close()

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` ran."""
        return self._closed

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    async def __aenter__(self) -> Bus:
        return self

    async def __aexit__(self, *_exc: object) -> None:
        self.close()
