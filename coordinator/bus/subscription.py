"""The receive side of the bus: latest-wins subscriptions and liveliness watches, which hop from
Zenoh's threads to the asyncio loop.

Threads: Zenoh runs every callback on its own threads. A callback here only decodes the payload
(counting, never raising, on a bad one) and hands the message to the asyncio loop with
``loop.call_soon_threadsafe``. High-rate subscriptions coalesce: while a message for a key waits
for the loop, a newer one for the same key replaces it (latest wins), and the loop is woken once
per batch, not once per sample; commands and events are never coalesced.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import zenoh

from coordinator.bus.codec import BusDecodeError, decode_as
from coordinator.bus.keys import KeyNameError, SwarmKeys

M = TypeVar("M")


def zenoh_callback(fn: Callable[[Any], None]) -> Any:
    """Run ``fn`` directly on Zenoh's receive thread (``indirect=False``: no extra Python thread
    hop; ``fn`` is short and never blocks)."""
    try:
        return zenoh.handlers.Callback(fn, indirect=False)
    except TypeError:  # an eclipse-zenoh without the (unstable) indirect flag
        return fn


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
