"""The coordinator as the step executor sees it: :class:`CoordinatorPort`, the executor's
whole contract.

:class:`~coordinator.runtime.executor.Executor` runs mission steps against this Protocol and
nothing else: it adapts it to the steps' :class:`~coordinator.mission.port.SwarmPort` (what a
running step sees of the swarm) and adds intake, replies and the mission clock.
:class:`~coordinator.runtime.supervisor.Supervisor` implements it over real links and the bus;
a test implements it over a manual clock (``tests/runtime/test_executor.py``).

Vehicles are indexed ``0..N-1`` in ``ids`` order; flags are :class:`~coordinator.bus.codec.
StateFlags` names (``ARMED``, ``OFFBOARD``, ``LANDED``, ``LEADER``). Reference points are in the
paper's axes (x = north, y = -east, metres).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Protocol

import numpy as np

from coordinator.errors import MissionFailed
from coordinator.runtime.clock import Clock


class Reference(Protocol):
    """A leader reference: ``sample(t)`` for ``t`` seconds after it was set
    (:mod:`coordinator.law.reference`)."""

    def sample(self, t_s: float) -> Any: ...


class CoordinatorPort(Protocol):
    """What the executor reads from and does to the swarm, and how it replies."""

    #: the first failed step of the mission (None: none failed); the executor sets it
    failure: MissionFailed | None

    @property
    def ids(self) -> Sequence[str]:
        """The swarm's vehicle ids, index order."""
        ...

    @property
    def clock(self) -> Clock:
        """The runtime clock: step durations and mission conditions run on it."""
        ...

    @property
    def wall(self) -> Clock:
        """The wall clock: waits on the autopilots (arming, landing, disarming)."""
        ...

    # -- replies and log --
    def say(self, line: str) -> None:
        """One line to the operator's log."""
        ...

    def reply(
        self, state: str, command_id: str, detail: str, data: Mapping[str, Any] | None = None
    ) -> None:
        """A step's event: ``accepted``, ``rejected``, ``running``, ``done`` or ``failed``."""
        ...

    def check_step(self, step: Any) -> None:
        """Raise :class:`~coordinator.errors.FormupError` if the swarm cannot do ``step``."""
        ...

    # -- the mission clock --
    def mission_time_s(self) -> float:
        """Seconds since the mission clock started (NaN before)."""
        ...

    def start_mission_clock(self) -> None:
        """Start the mission clock (once: later calls do nothing)."""
        ...

    # -- acting on every vehicle --
    async def apply(self, command: str, args: Mapping[str, Any]) -> None:
        """A plan change (form, topology, law, leader) or flight command (arm, takeoff, land,
        disarm) carried out by every process for its vehicles; raises FormupError here."""
        ...

    # -- what the vehicles look like --
    def flags_of(self, index: int) -> int | None:
        """Vehicle ``index``'s StateFlags bits (None: nothing known of it yet)."""
        ...

    def all_landed(self) -> bool:
        """Every vehicle is on the ground (all show ``LANDED``, or none ``ARMED``)."""
        ...

    def index_of(self, vehicle: int | str) -> int:
        """The index of vehicle id ``vehicle``; FormupError if the swarm has none."""
        ...

    def hosted_indices(self) -> set[int]:
        """Indices of the vehicles whose agents run in this (the coordinator's) process."""
        ...

    def condition_value(self, condition: str) -> float:
        """A wait step's measured value (m): ``formation_below`` or ``centroid_within``."""
        ...

    # -- the leader's reference --
    def reference_point(self) -> np.ndarray:
        """Where the reference is now (paper axes, m, shape (2,))."""
        ...

    def set_reference(self, reference: Reference) -> None:
        """The leader's reference from now on."""
        ...
