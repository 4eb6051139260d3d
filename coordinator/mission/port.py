"""What a running mission step sees of the swarm (:class:`SwarmPort`) and how it ends
(:class:`Ended`); the interpreter (:mod:`coordinator.mission.interpreter`) drives the steps."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from coordinator.law import reference as ref_mod

if TYPE_CHECKING:
    from coordinator.mission.steps import StepBase


@dataclass(frozen=True)
class Ended:
    """How a step ended: ``result`` ``done`` | ``failed`` and why; ``outcome`` stops the
    mission with that outcome; ``then`` runs in the step's place first (a wait's land)."""

    result: str = "done"
    reason: str = ""
    outcome: str | None = None
    then: StepBase | None = None


@dataclass(frozen=True)
class Timeouts:
    """How long the swarm may take to reach a takeoff's altitude and to land (s)."""

    takeoff_s: float = 60.0
    land_s: float = 60.0


class SwarmPort(Protocol):
    """What a running step may do to the swarm and read from it."""

    def reference_point(self) -> np.ndarray:
        """The centroid reference's current point (2,), paper axes (m)."""
        ...

    def set_reference(self, reference: ref_mod.Reference) -> None:
        """Fly ``reference`` from now (its time 0 is now)."""
        ...

    def apply(self, step: StepBase) -> None:
        """Carry out a plan change (form, topology, law, leader) on every vehicle."""
        ...

    def arm(self) -> None: ...
    def disarm(self) -> None: ...

    def takeoff(self, altitude_m: float) -> None:
        """Climb every vehicle to ``altitude_m`` (m, up)."""
        ...

    def land(self) -> None:
        """Descend every vehicle to the ground."""
        ...

    def armed(self) -> bool: ...
    def airborne(self) -> bool: ...

    def at_altitude(self) -> bool:
        """Every vehicle at the takeoff altitude (and no longer climbing)."""
        ...

    def landed(self) -> bool:
        """Every vehicle on the ground (then the motors stop)."""
        ...

    def condition_value(self, condition: str) -> float:
        """A wait's value (m): the formation error ``max_i ||(x_i - x_cm) - s_i||``
        (``formation_below``) or the centroid error ``||x_cm - x^d||`` (``centroid_within``)."""
        ...
