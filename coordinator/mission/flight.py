"""The flight steps: arm, take off, land, disarm (every vehicle at once)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, ClassVar, Self

from coordinator.config import SwarmConfig
from coordinator.mission import checks
from coordinator.mission.base import Situation, StepBase, hold_here
from coordinator.mission.port import Ended, SwarmPort, Timeouts
from coordinator.tomlread import Table


@dataclass(frozen=True)
class Arm(StepBase):
    """Arm every vehicle."""

    kind: ClassVar[str] = "arm"
    label: str = ""

    def begin(self, port: SwarmPort) -> Ended | None:
        port.arm()
        return Ended()


@dataclass(frozen=True)
class Takeoff(StepBase):
    """Climb to ``altitude_m`` (m, up); the step ends when every vehicle is there."""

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
        if not port.armed():
            return Ended("failed", "not armed (arm first)", outcome="failed")
        port.takeoff(self.altitude_m)
        hold_here(port)
        return None

    def poll(self, port: SwarmPort, elapsed_s: float, limits: Timeouts) -> Ended | None:
        if port.at_altitude():
            return Ended()
        if elapsed_s >= limits.takeoff_s - 1e-9:
            reason = f"not at {self.altitude_m:g} m after {limits.takeoff_s:g} s"
            return Ended("failed", reason, outcome="failed")
        return None


@dataclass(frozen=True)
class Land(StepBase):
    """Descend to the ground (altitude target 0); the step ends on touchdown."""

    kind: ClassVar[str] = "land"
    label: str = ""

    def begin(self, port: SwarmPort) -> Ended | None:
        port.land()
        hold_here(port)
        return None

    def poll(self, port: SwarmPort, elapsed_s: float, limits: Timeouts) -> Ended | None:
        if port.landed():
            return Ended()
        if elapsed_s >= limits.land_s - 1e-9:
            return Ended("failed", f"not on the ground after {limits.land_s:g} s", outcome="failed")
        return None


@dataclass(frozen=True)
class Disarm(StepBase):
    """Disarm every vehicle (on the ground only)."""

    kind: ClassVar[str] = "disarm"
    label: str = ""

    def begin(self, port: SwarmPort) -> Ended | None:
        if port.airborne():
            return Ended("failed", "the vehicles are airborne (land first)", outcome="failed")
        port.disarm()
        return Ended()
