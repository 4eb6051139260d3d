"""Play a bus recording back onto a Zenoh session, as the swarm published it.

Every recorded message is put again on its key (encoded by the bus codec from its JSON form, so
the bytes are those recorded), and every liveliness change is replayed as a token declared or
undeclared: the unmodified dashboard (``formup dash``) and any other subscriber cannot tell a
replay from the live swarm. Timing: the message received ``t`` seconds after the recording's
first one is put when the replay clock reaches ``t``; the replay clock runs at ``speed`` times
real time from ``start_s`` and stops while :meth:`Replayer.pause` holds it.

Seek: starting at ``start_s > 0`` first puts the latest message of every latest-wins key
(states, setpoints, statuses, metrics) received before it and declares the tokens alive then,
so a subscriber sees the swarm as it was at ``start_s`` at once; earlier commands and events are
not replayed.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from coordinator.bus.codec import encode
from coordinator.record.jsonform import ALIVE, from_obj
from coordinator.record.mcapfile import Recorded, read_messages

#: schemas whose latest message before a seek point is put at the start (latest wins)
LATEST_WINS = frozenset(
    {"formup.VehicleState", "formup.Setpoint", "formup.Status", "formup.Metrics"}
)


def rename_swarm(topic: str, swarm: str | None) -> str:
    """``formup/<old>/rest`` -> ``formup/<swarm>/rest`` (unchanged when ``swarm`` is None)."""
    if swarm is None:
        return topic
    parts = topic.split("/", 2)
    return "/".join([parts[0], swarm, *parts[2:]]) if len(parts) == 3 else topic


class Replayer:
    """Replay ``path`` onto ``session`` (see the module docstring)."""

    def __init__(
        self,
        session: Any,
        path: str | Path,
        *,
        speed: float = 1.0,
        start_s: float = 0.0,
        end_s: float | None = None,
        swarm: str | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not speed > 0:
            raise ValueError(f"speed {speed} must be > 0")
        self.session = session
        self.path = Path(path)
        self.speed = speed
        self.start_s = start_s
        self.end_s = end_s
        self.swarm = swarm
        self.clock = clock
        self.published = 0
        self.t0_ns: int | None = None  #: receive time of the recording's first message
        self._publishers: dict[str, Any] = {}
        self._tokens: dict[str, Any] = {}
        self._lock = threading.Lock()
        self._wall0 = clock()
        self._paused_at: float | None = None
        self.started = threading.Event()

    # ---- the replay clock ----------------------------------------------------------------
    def position_s(self) -> float:
        """Seconds into the recording the replay has reached (its clock)."""
        with self._lock:
            now = self._paused_at if self._paused_at is not None else self.clock()
            return self.start_s + (now - self._wall0) * self.speed

    def recording_time_s(self) -> float:
        """The replay clock as the recording's receive time (UNIX seconds)."""
        return (self.t0_ns or 0) / 1e9 + self.position_s()

    def pause(self) -> None:
        with self._lock:
            if self._paused_at is None:
                self._paused_at = self.clock()

    def resume(self) -> None:
        with self._lock:
            if self._paused_at is not None:
                self._wall0 += self.clock() - self._paused_at
                self._paused_at = None

    @property
    def paused(self) -> bool:
        return self._paused_at is not None

    # ---- output --------------------------------------------------------------------------
    def _put(self, r: Recorded) -> None:
        topic = rename_swarm(r.topic, self.swarm)
        if r.schema == ALIVE:
            tok = self._tokens.pop(topic, None)
            if tok is not None:
                tok.undeclare()
            if r.obj.get("alive"):
                self._tokens[topic] = self.session.liveliness().declare_token(topic)
            self.published += 1
            return
        payload = encode(from_obj(r.schema, r.obj))
        pub = self._publishers.get(topic)
        if pub is None:
            pub = self._publishers[topic] = self.session.declare_publisher(topic)
        pub.put(payload)
        self.published += 1

    def _messages(self) -> Iterator[Recorded]:
        """The messages from ``start_s`` on, after the seek's latest-wins state."""
        seek_ns = None
        held: dict[str, Recorded] = {}
        for r in read_messages(self.path):
            if self.t0_ns is None:
                self.t0_ns = r.t_ns
                seek_ns = r.t_ns + int(self.start_s * 1e9)
            assert seek_ns is not None
            if r.t_ns < seek_ns:
                if r.schema in LATEST_WINS or r.schema == ALIVE:
                    held[r.topic] = r
                continue
            if held:
                yield from held.values()
                held = {}
            yield r
        yield from held.values()  # a seek past the end: the last picture

    def run(self, stop: threading.Event | None = None, poll_s: float = 0.05) -> int:
        """Replay until the end (or ``end_s``, or ``stop``); returns the messages put."""
        stop = stop or threading.Event()
        first = True
        for r in self._messages():
            if first:
                with self._lock:
                    self._wall0 = self.clock()
                self.started.set()
                first = False
            t = (r.t_ns - (self.t0_ns or 0)) / 1e9
            if self.end_s is not None and t > self.end_s:
                break
            while True:
                wait = (t - self.position_s()) / self.speed
                if wait <= 0 and not self.paused:
                    break
                if stop.wait(min(poll_s, wait) if wait > 0 and not self.paused else poll_s):
                    return self.published
            self._put(r)
            if stop.is_set():
                break
        self.started.set()
        return self.published

    def close(self) -> None:
        """Withdraw the replayed tokens and undeclare the publishers."""
        for tok in self._tokens.values():
            tok.undeclare()
        self._tokens.clear()
        for pub in self._publishers.values():
            pub.undeclare()
        self._publishers.clear()
