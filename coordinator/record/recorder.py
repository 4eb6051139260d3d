"""The bus recorder: every message of a swarm's keyspace, and every liveliness change, into an
MCAP file (:mod:`coordinator.record.mcapfile`).

It subscribes like the dashboard (``formup/<swarm>/**`` and the liveliness tokens under
``formup/<swarm>/alive/*``, with their history), so any process on the swarm's Zenoh network can
record it without touching the agents. Zenoh's callback only appends ``(key, payload, receive
time)`` to a list (a few microseconds); :meth:`BusRecorder.pump`, called by the owner's thread,
decodes them with the bus codec, writes them and flushes the chunk every ``flush_s``. A payload
the codec rejects is counted (:attr:`BusRecorder.bad`) and dropped.
"""

from __future__ import annotations

import contextlib
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

from coordinator.bus.codec import BusDecodeError, SnapshotMsg, decode
from coordinator.bus.keys import KeyNameError, SwarmKeys
from coordinator.record.jsonform import ALIVE, message_json, schema_name
from coordinator.record.mcapfile import McapRecording

FLUSH_S = 0.5


class BusRecorder:
    """Record ``keys``' swarm from ``session`` into ``path`` (see the module docstring)."""

    def __init__(
        self, session: zenoh.Session, keys: SwarmKeys, path: str | Path, flush_s: float = FLUSH_S
    ) -> None:
        self.session = session
        self.keys = keys
        self.flush_s = flush_s
        self.file = McapRecording(path)
        self.file.add_metadata("formup", {"swarm": keys.swarm, "started_ns": str(time.time_ns())})
        self.bad = 0
        self.received = 0
        self._pending: list[tuple[str, bytes | bool, int]] = []
        self._lock = threading.Lock()
        self._subs: list[Any] = []
        self._next_flush = time.monotonic() + flush_s

    def start(self) -> None:
        """Declare the subscribers (messages start arriving on Zenoh's threads)."""
        self._subs.append(self.session.declare_subscriber(self.keys.everything, self._on_sample))
        self._subs.append(
            self.session.liveliness().declare_subscriber(
                self.keys.all_alive, self._on_alive, history=True
            )
        )

    def _on_sample(self, sample: zenoh.Sample) -> None:
        item = (str(sample.key_expr), sample.payload.to_bytes(), time.time_ns())
        with self._lock:
            self._pending.append(item)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        up = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            self._pending.append((str(sample.key_expr), up, time.time_ns()))

    def pump(self, force_flush: bool = False) -> int:
        """Write what arrived; flush the chunk when ``flush_s`` has passed. Returns the count."""
        with self._lock:
            items, self._pending = self._pending, []
        f = self.file
        for key, payload, t_ns in items:
            if isinstance(payload, bool):
                try:
                    agent = self.keys.parse_alive(key)
                except KeyNameError:
                    self.bad += 1
                    continue
                f.add(key, ALIVE, {"agent_id": agent, "alive": payload}, t_ns)
                continue
            try:
                msg = decode(payload)
            except BusDecodeError:
                self.bad += 1
                continue
            if isinstance(msg, SnapshotMsg):  # a query reply, not a publication
                continue
            f.add(key, schema_name(msg), message_json(msg), t_ns)
        self.received += len(items)
        now = time.monotonic()
        if force_flush or now >= self._next_flush:
            f.flush()
            self._next_flush = now + self.flush_s
        return len(items)

    def run(self, stop: threading.Event, poll_s: float = 0.05) -> None:
        """Pump until ``stop`` is set (then write the rest and close)."""
        try:
            while not stop.wait(poll_s):
                self.pump()
        finally:
            self.close()

    def close(self) -> None:
        """Undeclare, write what is left, write the summary (idempotent)."""
        for s in self._subs:
            with contextlib.suppress(Exception):  # the session may be closed already
                s.undeclare()
        self._subs.clear()
        if not self.file.closed:
            self.pump(force_flush=True)
            self.file.close()
