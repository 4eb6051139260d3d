"""The flight steps: arm, take off, land, disarm (every vehicle at once).

They wait on the autopilots: their timeouts (:class:`~.port.Timeouts`) run on the wall clock
(:attr:`~.base.StepBase.wall_timed`) and count from when their command has been carried out;
a failed flight step lands the swarm (:attr:`~.base.StepBase.on_failure`), some vehicles may
be armed or in the air.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, ClassVar, Self

from coordinator.config import SwarmConfig
from coordinator.mission import checks
from coordinator.mission.base import Situation, StepBase, hold_here
from coordinator.mission.port import Ended, SwarmPort, Timeouts, VehicleState
from coordinator.tomlread import Table


def _every(port: SwarmPort, state: VehicleState, what: str, limit_s: float, elapsed_s: float,
           limits: Timeouts) -> Ended | None:  # fmt: skip
    """Done once every vehicle is ``state``; failed after ``limit_s``, naming the others."""
    missing = port.vehicles_not(state)
    if not missing:
        return Ended()
    if elapsed_s >= limit_s - limits.early_s:
        return Ended("failed", f"vehicle {', '.join(missing)} not {what} within {limit_s:g} s")
    return None


class _FlightStep(StepBase):
    on_failure: ClassVar[str] = "land"
    wall_timed: ClassVar[bool] = True


@dataclass(frozen=True)
class Arm(_FlightStep):
    """Arm every vehicle; done once every vehicle shows armed."""

    kind: ClassVar[str] = "arm"
    label: str = ""

    def begin(self, port: SwarmPort) -> Ended | None:
        port.arm()
        return None if port.vehicles_not("armed") else Ended()

    def poll(self, port: SwarmPort, elapsed_s: float, limits: Timeouts) -> Ended | None:
        return _every(port, "armed", "armed", limits.arm_s, elapsed_s, limits)


@dataclass(frozen=True)
class Takeoff(_FlightStep):
    """Climb to ``altitude_m`` (m, up); the step ends when every vehicle is there with the law
    flying it."""

    kind: ClassVar[str] = "takeoff"
    altitude_m: float
    label: str = ""

    @classmethod
    def parse(cls, t: Table, label: str) -> Self:
        return cls(t.num("altitude_m", positive=True), label)

    def args(self) -> dict[str, Any]:
        return {"altitude_m": self.altitude_m}

    def check(self, at: Situation) -> None:
        checks.altitude_check(self.kind, "altitude_m", self.altitude_m, at.swarm.fence)

    def apply(self, swarm: SwarmConfig) -> SwarmConfig:
        return replace(swarm, altitude_m=self.altitude_m)

    def begin(self, port: SwarmPort) -> Ended | None:
        if port.vehicles_not("armed"):
            return Ended("failed", "not armed (arm first)")
        port.takeoff(self.altitude_m)
        hold_here(port)
        return None

    def poll(self, port: SwarmPort, elapsed_s: float, limits: Timeouts) -> Ended | None:
        what = f"at {self.altitude_m} m with the law on"
        return _every(port, "at_altitude", what, limits.takeoff_s, elapsed_s, limits)


@dataclass(frozen=True)
class Land(_FlightStep):
    """Descend to the ground (altitude target 0); the step ends on touchdown."""

    kind: ClassVar[str] = "land"
    label: str = ""

    def begin(self, port: SwarmPort) -> Ended | None:
        port.land()
        hold_here(port)
        return None

    def poll(self, port: SwarmPort, elapsed_s: float, limits: Timeouts) -> Ended | None:
        return _every(port, "landed", "landed", limits.land_s, elapsed_s, limits)


@dataclass(frozen=True)
class Disarm(_FlightStep):
    """Disarm every vehicle (on the ground only)."""

    kind: ClassVar[str] = "disarm"
    label: str = ""

    def begin(self, port: SwarmPort) -> Ended | None:
        if port.vehicles_not("landed"):
            return Ended("failed", "the vehicles are airborne (land first)")
        port.disarm()
        return None if port.vehicles_not("disarmed") else Ended()

    def poll(self, port: SwarmPort, elapsed_s: float, limits: Timeouts) -> Ended | None:
        return _every(port, "disarmed", "disarmed", limits.disarm_s, elapsed_s, limits)
