"""The latest state of every vehicle this process needs, in and out.

Hosted vehicles' states go into the store as they are published (the in-process hand-over: no
encode, no Zenoh round trip, no thread hop) and onto Zenoh for every other process. The states of
vehicles hosted elsewhere arrive by subscription: this process subscribes to its agents'
in-neighbours, or to every vehicle when it hosts the leader (the centroid) or coordinates (the
steps' conditions); never to a vehicle hosted here. The subscriptions follow the plan's graph
(:meth:`StateExchange.resubscribe` after a plan change).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from coordinator.bus.codec import VehicleStateMsg
from coordinator.bus.session import Bus
from coordinator.runtime.clock import Clock
from coordinator.runtime.plan import Plan
from coordinator.runtime.store import LatestStore


class StateExchange:
    """The store of latest states (``store``) and the subscriptions that feed it."""

    def __init__(self, bus: Bus, ids: Sequence[str], plan: Plan, clock: Clock) -> None:
        self.bus = bus
        self.ids = list(ids)
        self.plan = plan
        self.clock = clock
        self.store: LatestStore[str, VehicleStateMsg] = LatestStore()
        self._subs: dict[str, Any] = {}
        self._version = -1

    def sources(self, hosted: Sequence[int], coordinates: bool) -> list[str]:
        """Vehicle ids to subscribe to, for the ``hosted`` indices (module docstring)."""
        g = self.plan.graph
        here = {self.ids[k] for k in hosted}
        if coordinates or g.leader in hosted:
            return [v for v in self.ids if v not in here]
        wanted: set[str] = set()
        for k in hosted:
            wanted.update(self.ids[j] for j in g.neighbours[k])
        return sorted(wanted - here)

    def publish(self, msg: VehicleStateMsg) -> None:
        """A hosted vehicle's state: into the store as it is, and onto Zenoh. An agent here reads
        a hosted neighbour's state exactly as published."""
        self.store.put(msg.vehicle_id, msg, self.clock.now_s())
        self.bus.publish_state(msg)

    def resubscribe(self, sources: Callable[[], list[str]], force: bool = False) -> None:
        """Match the subscriptions to ``sources()`` once per plan version (``force``: again)."""
        if self._version == self.plan.version and not force:
            return
        self._version = self.plan.version
        want = set(sources())
        for vid in list(self._subs):
            if vid not in want:
                self._subs.pop(vid).close()
        for vid in want:
            if vid not in self._subs:
                self._subs[vid] = self.bus.subscribe_state(vid, self._on_state)

    def _on_state(self, msg: VehicleStateMsg) -> None:
        self.store.put(msg.vehicle_id, msg, self.clock.now_s())
