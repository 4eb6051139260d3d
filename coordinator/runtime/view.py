"""What every vehicle of the swarm looks like from this process, and the leader's reference.

A vehicle hosted here is read from its link (:class:`~coordinator.runtime.vehicles.Fleet`); any
other from the latest state its process published (the store). Positions are NED metres in the
swarm frame; the reference and the centroid are in the paper's axes (x north, y = -east).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from coordinator.bus.codec import StateFlags, VehicleStateMsg
from coordinator.errors import FormupError
from coordinator.law.frames import ned_to_paper
from coordinator.law.metrics import formation_errors, weighted_centroid
from coordinator.runtime.batch import derived
from coordinator.runtime.clock import Clock
from coordinator.runtime.plan import Plan
from coordinator.runtime.port import Reference
from coordinator.runtime.store import LatestStore
from coordinator.runtime.vehicles import Fleet


class SwarmView:
    """Flags, positions and the reference of the ``ids`` vehicles, as known here."""

    def __init__(
        self, ids: Sequence[str], plan: Plan, clock: Clock, fleet: Fleet,
        states: LatestStore[str, VehicleStateMsg],
    ) -> None:  # fmt: skip
        self.ids = list(ids)
        self.plan = plan
        self.clock = clock
        self.fleet = fleet
        self.states = states

    # -- flags -------------------------------------------------------------------------------

    def flags_of(self, k: int) -> int | None:
        """Vehicle ``k``'s StateFlags (None: nothing heard of it yet)."""
        if k in self.fleet.autopilots:
            return self.fleet.flags(k)
        e = self.states.get(self.ids[k])
        return None if e is None else e.value.flags

    def all_flag(self, name: str) -> bool:
        bit = StateFlags[name]
        flags = [self.flags_of(k) for k in range(len(self.ids))]
        return all(f is not None and f & bit for f in flags)

    def any_flag(self, name: str) -> bool:
        bit = StateFlags[name]
        return any((f or 0) & bit for f in (self.flags_of(k) for k in range(len(self.ids))))

    def all_landed(self) -> bool:
        return self.all_flag("LANDED") or not self.any_flag("ARMED")

    # -- positions ---------------------------------------------------------------------------

    def positions(self) -> tuple[np.ndarray, np.ndarray]:
        """Latest (N, 3) NED positions and (N, 3) Euler angles of every vehicle (NaN unknown)."""
        nan3 = (math.nan, math.nan, math.nan)
        rows: list[tuple[Any, Any]] = []  # one np.array per call, not two row writes per vehicle
        aps, get = self.fleet.autopilots, self.states.get
        for k, vid in enumerate(self.ids):
            ap = aps.get(k)
            if ap is not None:
                s = ap.link.state
                rows.append((s.pos_ned_m, s.euler_rad))
                continue
            e = get(vid)
            rows.append((nan3, nan3) if e is None else (e.value.pos_ned_m, e.value.euler_rad))
        both = np.array(rows, dtype=float).reshape(len(self.ids), 2, 3)
        return both[:, 0], both[:, 1]

    # -- the leader's reference --------------------------------------------------------------

    def reference_point(self) -> np.ndarray:
        """Where the reference is now, else the swarm's centroid, else the origin (paper, m)."""
        ref = self.plan.ref_sample(self.clock.now_s())
        if ref is not None:
            return np.asarray(ref.pos_m, dtype=float)
        x = ned_to_paper(self.positions()[0])[:, :2]
        if np.all(np.isfinite(x)):
            return weighted_centroid(x, derived(self.plan).weights)
        return np.zeros(2)

    def set_reference(self, reference: Reference) -> None:
        """The leader's reference from now on (``reference.sample(t)``, t from now)."""
        self.plan.set_reference(reference.sample, self.clock.now_s())

    def leader_ref(self) -> np.ndarray:
        """The reference now (paper, m); NaN when this process has none."""
        ref = self.plan.ref_sample(self.clock.now_s())
        return np.full(2, np.nan) if ref is None else np.asarray(ref.pos_m, dtype=float)

    def condition_value(self, condition: str) -> float:
        """A wait step's value (m): :func:`swarm_condition`."""
        return swarm_condition(
            self.plan, self.positions()[0], self.clock.now_s(), self.leader_ref(), condition
        )


def swarm_condition(plan: Any, pos_ned_m: np.ndarray, now_s: float, ref_m: np.ndarray,
                    condition: str) -> float:  # fmt: skip
    """The value a wait step compares: max formation error or centroid distance (m)."""
    x = ned_to_paper(pos_ned_m)[:, :2]
    if not np.all(np.isfinite(x)):
        return math.inf
    w = plan.weights()
    if condition == "formation_below":
        return float(np.max(formation_errors(x, plan.slots_m(now_s), w)))
    if condition == "centroid_within":
        if not np.all(np.isfinite(ref_m)):
            return math.inf
        return float(np.linalg.norm(weighted_centroid(x, w) - ref_m))
    raise FormupError(f"unknown condition {condition!r}")
