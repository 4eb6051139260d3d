"""Latest-state snapshot: the newest value per key with its local receive time.

Latest wins: a newer message replaces its predecessor, so a slow reader never works through a
backlog. Ages are measured on the injected clock's time base (seconds).
"""

from __future__ import annotations

from collections.abc import Hashable, Iterator
from dataclasses import dataclass
from typing import Generic, TypeVar

K = TypeVar("K", bound=Hashable)
V = TypeVar("V")


@dataclass(frozen=True)
class Entry(Generic[V]):
    """One stored value and when it arrived (``received_s``, clock seconds)."""

    value: V
    received_s: float


class LatestStore(Generic[K, V]):
    """Newest value per key; counts updates per key."""

    def __init__(self) -> None:
        self._entries: dict[K, Entry[V]] = {}
        self.updates: dict[K, int] = {}

    def put(self, key: K, value: V, received_s: float) -> None:
        self._entries[key] = Entry(value, received_s)
        self.updates[key] = self.updates.get(key, 0) + 1

    def get(self, key: K) -> Entry[V] | None:
        return self._entries.get(key)

    def age_s(self, key: K, now_s: float) -> float:
        """Seconds since ``key`` last arrived (``inf`` if never)."""
        entry = self._entries.get(key)
        return float("inf") if entry is None else now_s - entry.received_s

    def snapshot(self) -> dict[K, Entry[V]]:
        """A shallow copy: safe to read while new values arrive."""
        return dict(self._entries)

    def __contains__(self, key: object) -> bool:
        return key in self._entries

    def __iter__(self) -> Iterator[K]:
        return iter(list(self._entries))

    def __len__(self) -> int:
        return len(self._entries)
