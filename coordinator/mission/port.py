"""What a running mission step sees of the swarm (:class:`SwarmPort`), how it ends
(:class:`Ended`) and how long it may wait on the vehicles (:class:`Timeouts`); the interpreter
(:mod:`coordinator.mission.interpreter`) drives the steps.

Two implementations: the offline runner's simulated swarm (:mod:`coordinator.offline.missions`:
every command takes effect at once) and the networked executor's adapter over the coordinator
(:mod:`coordinator.runtime.executor`: a command is a broadcast to every process, carried out
while the interpreter keeps ticking: :meth:`SwarmPort.pending`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, Protocol

import numpy as np

from coordinator.law import reference as ref_mod

if TYPE_CHECKING:
    from coordinator.mission.steps import StepBase

#: what a flight step waits for every vehicle to be (:meth:`SwarmPort.vehicles_not`)
VehicleState = Literal["armed", "at_altitude", "landed", "disarmed"]


@dataclass(frozen=True)
class Ended:
    """How a step ended: ``result`` ``done`` | ``failed``, and why (one line)."""

    result: str = "done"
    reason: str = ""


@dataclass(frozen=True)
class Timeouts:
    """How long (s) a flight step waits for every vehicle, counted from when its command has
    been carried out (:meth:`SwarmPort.pending`): armed, at the takeoff altitude with the law
    on, on the ground, disarmed."""

    arm_s: float = 15.0
    takeoff_s: float = 60.0
    land_s: float = 60.0
    disarm_s: float = 10.0
    #: a duration or timeout is over this early (s): float sums offline, the driver clock's
    #: wake-up tolerance networked (a vehicle clock wakes a sleeper up to 0.2 ms early)
    early_s: float = 1e-9


class SwarmPort(Protocol):
    """What a running step may do to the swarm and read from it."""

    def reference_point(self) -> np.ndarray:
        """The centroid reference's current point (2,), paper axes (m)."""
        ...

    def set_reference(self, reference: ref_mod.Reference) -> None:
        """Fly ``reference`` from now (its time 0 is now)."""
        ...

    def apply(self, step: StepBase) -> None:
        """Carry out a plan change (form, topology, law, leader) on every vehicle; a
        :class:`~coordinator.errors.FormupError` if the swarm cannot (the step fails)."""
        ...

    def arm(self) -> None: ...
    def disarm(self) -> None: ...

    def takeoff(self, altitude_m: float) -> None:
        """Climb every vehicle to ``altitude_m`` (m, up)."""
        ...

    def land(self) -> None:
        """Descend every vehicle to the ground."""
        ...

    def pending(self) -> bool:
        """The commands given are still being carried out (a broadcast to every process takes
        time; offline never): the running step is polled only once they are done."""
        ...

    def vehicles_not(self, state: VehicleState) -> list[str]:
        """The ids of the vehicles not (yet) ``state`` (empty: every vehicle is):
        ``armed``; ``at_altitude`` (at the takeoff altitude, the law flying it); ``landed``
        (on the ground: never took off, or touched down after a land); ``disarmed``."""
        ...

    def condition_value(self, condition: str) -> float:
        """A wait's value (m): the formation error ``max_i ||(x_i - x_cm) - s_i||``
        (``formation_below``) or the centroid error ``||x_cm - x^d||`` (``centroid_within``);
        ``inf`` when not known."""
        ...
