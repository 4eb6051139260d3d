"""A Zenoh session carrying formup's messages: publishers, latest-wins subscribers, liveliness,
the snapshot queryable.

Threads: Zenoh runs every callback on its own threads. A callback here only decodes the payload
(counting, never raising, on a bad one) and hands the message to the asyncio loop with
``loop.call_soon_threadsafe``. High-rate subscriptions coalesce: while a message for a key waits
for the loop, a newer one for the same key replaces it (latest wins), and the loop is woken once
per batch, not once per sample; commands and events are never coalesced.

``open_bus(config_path, swarm, listen=[...], connect=[...], mode=...)`` overrides the file's
endpoints, so tests and several processes on one host can use free ports.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, TypeVar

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
from coordinator.errors import ConfigError, FormupError

M = TypeVar("M")

MODES = ("peer", "client", "router")


class BusOpenError(FormupError):
    """Zenoh could not open a session (a port in use, a router unreachable in client mode...)."""

    def __init__(self, path: str, reason: str) -> None:
        self.path = path
        self.reason = reason
        super().__init__(f"cannot open a Zenoh session from {path}: {reason}")


def _zenoh_callback(fn: Callable[[Any], None]) -> Any:
    """Run ``fn`` directly on Zenoh's receive thread (``indirect=False``: no extra Python thread
    hop; ``fn`` is short and never blocks)."""
    try:
        return zenoh.handlers.Callback(fn, indirect=False)
    except TypeError:  # an eclipse-zenoh without the (unstable) indirect flag
        return fn


def load_config(
    path: str | Path,
    *,
    mode: str | None = None,
    listen: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
) -> zenoh.Config:
    """Read a json5 Zenoh configuration and apply overrides.

    ``mode`` replaces ``mode``; ``listen``/``connect`` replace ``listen.endpoints`` and
    ``connect.endpoints`` (``[]`` clears them). A missing or malformed file, or a bad override,
    raises ConfigError naming the file.
    """
    p = Path(path)
    if not p.is_file():
        raise ConfigError(str(p), "<file>", "no such file")
    try:
        config = zenoh.Config.from_file(str(p))
    except Exception as exc:  # zenoh.ZError: json5 syntax, unknown field, bad value
        raise ConfigError(str(p), "<file>", str(exc).splitlines()[0]) from None
    if mode is not None:
        if mode not in MODES:
            raise ConfigError(str(p), "mode", f"{mode!r} is not one of {', '.join(MODES)}")
        _insert(config, p, "mode", mode)
    if listen is not None:
        _insert(config, p, "listen/endpoints", list(listen))
    if connect is not None:
        _insert(config, p, "connect/endpoints", list(connect))
    return config


def _insert(config: zenoh.Config, path: Path, key: str, value: Any) -> None:
    try:
        config.insert_json5(key, json.dumps(value))
    except Exception as exc:
        raise ConfigError(str(path), key.replace("/", "."), str(exc).splitlines()[0]) from None


def open_session(
    config_path: str | Path,
    *,
    mode: str | None = None,
    listen: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
) -> zenoh.Session:
    """Open a raw Zenoh session from a json5 file with overrides (see :func:`load_config`)."""
    config = load_config(config_path, mode=mode, listen=listen, connect=connect)
    try:
        return zenoh.open(config)
    except Exception as exc:
        raise BusOpenError(str(config_path), str(exc).splitlines()[0]) from None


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


@dataclass
class SubscriptionStats:
    """Counters of one subscription (written on Zenoh's threads, read anywhere)."""

    received: int = 0  #: samples that arrived on the wire for this key expression
    decode_errors: int = 0  #: payloads rejected by the codec, or whose id contradicts the key
    coalesced: int = 0  #: messages replaced by a newer one before the loop took them
    delivered: int = 0  #: messages handed to the handler (or made ``latest``)


class Subscription(Generic[M]):
    """A live subscription. ``latest`` is the newest message delivered; ``stats`` its counters.

    ``handler(msg)`` runs in the asyncio loop; without a handler and without a loop, ``latest``
    is updated directly on Zenoh's thread (an atomic reference swap), for agents that poll it.
    """

    def __init__(
        self,
        key_expr: str,
        cls: type[M],
        handler: Callable[[M], object] | None,
        loop: asyncio.AbstractEventLoop | None,
        coalesce: bool,
        expected_id: Callable[[str], str | None],
    ) -> None:
        self.key_expr = key_expr
        self.cls = cls
        self.stats = SubscriptionStats()
        self.latest: M | None = None
        self.latest_rx_s: float = float("nan")  #: time.monotonic() when ``latest`` arrived
        self._handler = handler
        self._loop = loop
        self._coalesce = coalesce
        self._expected_id = expected_id
        self._lock = threading.Lock()
        self._pending: dict[str, tuple[M, float]] = {}
        self._queue: list[tuple[M, float]] = []
        self._scheduled = False
        self._closed = False
        self._zsub: Any = None

    # -- Zenoh thread
    def _on_sample(self, sample: zenoh.Sample) -> None:
        rx_s = time.monotonic()
        try:
            self.stats.received += 1
            key = str(sample.key_expr)
            try:
                msg = decode_as(sample.payload.to_bytes(), self.cls)
            except BusDecodeError:
                self.stats.decode_errors += 1
                return
            want = self._expected_id(key)
            if want is not None and getattr(msg, "vehicle_id", want) != want:
                self.stats.decode_errors += 1
                return
            if self._loop is None:
                self.stats.delivered += 1
                self.latest, self.latest_rx_s = msg, rx_s
                return
            with self._lock:
                if self._closed:
                    return
                if self._coalesce:
                    if key in self._pending:
                        self.stats.coalesced += 1
                    self._pending[key] = (msg, rx_s)
                else:
                    self._queue.append((msg, rx_s))
                if self._scheduled:
                    return
                self._scheduled = True
            self._loop.call_soon_threadsafe(self._drain)
        except RuntimeError:  # the loop was closed under us: nothing left to deliver to
            pass
        except Exception:  # never let an exception escape into Zenoh's thread
            self.stats.decode_errors += 1

    # -- asyncio loop
    def _drain(self) -> None:
        with self._lock:
            items = list(self._pending.values()) + self._queue
            self._pending = {}
            self._queue = []
            self._scheduled = False
            if self._closed:
                return
        for msg, rx_s in items:
            self.stats.delivered += 1
            self.latest, self.latest_rx_s = msg, rx_s
            if self._handler is not None:
                self._handler(msg)

    def close(self) -> None:
        """Undeclare the subscriber; nothing more is delivered."""
        with self._lock:
            self._closed = True
        if self._zsub is not None:
            with contextlib.suppress(Exception):  # the session may be closed already
                self._zsub.undeclare()
            self._zsub = None


class AliveWatch:
    """Joins and losses of liveliness tokens under ``formup/<swarm>/alive/*``.

    ``alive`` is the set of agent ids currently announced; ``on_change(agent_id, alive)`` runs in
    the asyncio loop for every join (``True``) and loss (``False``), in order. Tokens present when
    the watch is declared are reported as joins (liveliness history).
    """

    def __init__(
        self,
        keys: SwarmKeys,
        on_change: Callable[[str, bool], object] | None,
        loop: asyncio.AbstractEventLoop,
    ) -> None:
        self.alive: set[str] = set()
        self.joins = 0
        self.losses = 0
        self.bad_keys = 0
        self._keys = keys
        self._on_change = on_change
        self._loop = loop
        self._closed = False
        self._zsub: Any = None

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            agent = self._keys.parse_alive(str(sample.key_expr))
        except KeyNameError:
            self.bad_keys += 1
            return
        up = sample.kind == zenoh.SampleKind.PUT
        with contextlib.suppress(RuntimeError):
            self._loop.call_soon_threadsafe(self._apply, agent, up)

    def _apply(self, agent: str, up: bool) -> None:
        if self._closed:
            return
        if up:
            self.joins += 1
            self.alive.add(agent)
        else:
            self.losses += 1
            self.alive.discard(agent)
        if self._on_change is not None:
            self._on_change(agent, up)

    def close(self) -> None:
        """Undeclare the liveliness subscriber."""
        self._closed = True
        if self._zsub is not None:
            with contextlib.suppress(Exception):
                self._zsub.undeclare()
            self._zsub = None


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
                # drop rather than queue a stale state. Not express: Zenoh's batching costs a
                # subscriber on another session 0.5 ms at the median and nothing at p99, and saves
                # the publisher 10 us a put (250 publishers x 50 Hz to a second session on
                # loopback: express 13.4 us of caller CPU a put, age p50/p99 0.16/3.84 ms, 0.6 %
                # dropped; batched 3.2 us, 0.65/2.86 ms, none dropped)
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
        sub._zsub = self.session.declare_subscriber(key_expr, _zenoh_callback(sub._on_sample))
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
            self.keys.all_alive, _zenoh_callback(watch._on_sample), history=True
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
