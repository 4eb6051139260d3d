"""The reference steps: hold, move, track, wait (the leader's centroid reference)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Self

import numpy as np
from numpy.typing import ArrayLike

from coordinator.config import SwarmConfig
from coordinator.errors import ConfigError
from coordinator.law import reference as ref_mod
from coordinator.mission import checks
from coordinator.mission.base import Situation, StepBase, hold_here
from coordinator.mission.checks import StepError
from coordinator.mission.port import Ended, SwarmPort, Timeouts
from coordinator.mission.references import (
    ReferenceError,
    Spec,
    check_reference,
    reference_from_spec,
    thaw,
)
from coordinator.tomlread import Table

CONDITIONS = ("formation_below", "centroid_within")
POLICIES = ("hold", "land", "abort")


@dataclass(frozen=True)
class Hold(StepBase):
    """Freeze the reference at its current point for ``duration_s`` (None: until the next
    step; a mission file must give it)."""

    kind: ClassVar[str] = "hold"
    duration_s: float | None = None
    label: str = ""

    @classmethod
    def parse(cls, t: Table, label: str) -> Self:
        d = t.raw("duration_s", None)
        return cls(None if d is None else t.num("duration_s", positive=True), label)

    def args(self) -> dict[str, Any]:
        return {} if self.duration_s is None else {"duration_s": self.duration_s}

    @classmethod
    def file_commands(
        cls, where: str, t: Table, swarm: SwarmConfig
    ) -> list[tuple[str, dict[str, Any]]]:
        if "duration_s" not in t.data:
            raise ConfigError(t.path, f"{where}.duration_s", "required key is missing (in a file)")
        return super().file_commands(where, t, swarm)

    def duration(self) -> float | None:
        return self.duration_s

    def reference_from(self, point_m: ArrayLike) -> ref_mod.Reference | None:
        return ref_mod.Constant(point_m)

    def begin(self, port: SwarmPort) -> Ended | None:
        hold_here(port)
        return None if self.duration_s else Ended()


@dataclass(frozen=True)
class MoveTo(StepBase):
    """Move the centroid reference from its current point to ``point_m`` in ``duration_s``
    along the quintic ramp (zero velocity and acceleration at both ends)."""

    kind: ClassVar[str] = "move"
    point_m: tuple[float, float]
    duration_s: float
    label: str = ""

    @classmethod
    def parse(cls, t: Table, label: str) -> Self:
        point = t.vec("point_m", 2)
        return cls((point[0], point[1]), t.num("duration_s", positive=True), label)

    def args(self) -> dict[str, Any]:
        return {"point_m": list(self.point_m), "duration_s": self.duration_s}

    def duration(self) -> float | None:
        return self.duration_s

    def check(self, at: Situation) -> None:
        pts = np.array([at.start_m, self.point_m], dtype=float)  # a ramp stays on its segment
        checks.fence_check(self.kind, "point_m", pts, at.slots(), at.swarm.fence)

    def reference_from(self, point_m: ArrayLike) -> ref_mod.Reference:
        return ref_mod.Ramp(np.asarray(point_m, float), self.point_m, self.duration_s, True)

    def end_point(self, point_m: np.ndarray) -> np.ndarray:
        return np.asarray(self.point_m, dtype=float)

    def begin(self, port: SwarmPort) -> Ended | None:
        port.set_reference(self.reference_from(np.array(port.reference_point(), dtype=float)))
        return None


@dataclass(frozen=True)
class Track(StepBase):
    """Track ``reference`` (a frozen spec, :mod:`coordinator.mission.references`) for
    ``duration_s``, in step-local time, starting from the current reference point."""

    kind: ClassVar[str] = "track"
    reference: Spec
    duration_s: float
    label: str = ""

    @classmethod
    def parse(cls, t: Table, label: str) -> Self:
        raw_ref = t.raw("reference")
        if not isinstance(raw_ref, Mapping | tuple):
            raise t.error("reference", f"expected a table with a kind, got {raw_ref!r}")
        try:
            spec = check_reference(raw_ref)
        except ReferenceError as exc:
            raise ConfigError(t.path, exc.field, exc.reason) from None
        return cls(spec, t.num("duration_s", positive=True), label)

    def args(self) -> dict[str, Any]:
        return {"reference": thaw(self.reference), "duration_s": self.duration_s}

    def describe(self) -> str:
        return self.label or f"track {dict(self.reference)['kind']}"

    def duration(self) -> float | None:
        return self.duration_s

    def reference_from(self, point_m: ArrayLike) -> ref_mod.Reference:
        """The reference flown from ``point_m`` (:class:`ReferenceError` if the law refuses)."""
        return reference_from_spec(self.reference, point_m, self.duration_s)

    def check(self, at: Situation) -> None:
        try:
            ref = self.reference_from(at.start_m)
        except ReferenceError as exc:
            raise StepError(self.kind, exc.field, exc.reason) from None
        ts = np.linspace(0.0, self.duration_s, max(2, int(self.duration_s * 10) + 1))
        pts = np.array([ref.sample(float(t)).pos_m for t in ts])
        checks.fence_check(self.kind, "reference", pts, at.slots(), at.swarm.fence)

    def end_point(self, point_m: np.ndarray) -> np.ndarray:
        ref = self.reference_from(point_m)
        return np.asarray(ref.sample(self.duration_s).pos_m, dtype=float)

    def begin(self, port: SwarmPort) -> Ended | None:
        port.set_reference(self.reference_from(np.array(port.reference_point(), dtype=float)))
        return None


@dataclass(frozen=True)
class WaitUntil(StepBase):
    """Hold the reference until ``condition`` holds, at most ``timeout_s``.

    ``formation_below``: the swarm's formation error ``max_i ||(x_i - x_cm) - s_i||`` is below
    ``value_m``; ``centroid_within``: ``||x_cm - x^d|| < value_m`` (both strict; a value not
    known, ``inf`` or NaN, never holds). On timeout the step fails and ``policy`` applies:
    ``hold`` (stay, run no further step), ``land`` (land, then stop), ``abort`` (stop the
    mission at once, as hold; the runtime's abort brings the vehicles down).
    """

    kind: ClassVar[str] = "wait"
    condition: str
    value_m: float
    timeout_s: float
    policy: str = "hold"
    label: str = ""

    @classmethod
    def parse(cls, t: Table, label: str) -> Self:
        return cls(
            t.str("condition", choices=CONDITIONS),
            t.num("value_m", positive=True),
            t.num("timeout_s", positive=True),
            t.str("policy", "hold", POLICIES),
            label,
        )

    def args(self) -> dict[str, Any]:
        return {
            "condition": self.condition,
            "value_m": self.value_m,
            "timeout_s": self.timeout_s,
            "policy": self.policy,
        }

    def describe(self) -> str:
        return self.label or f"wait {self.condition}"

    def holds(self, value_m: float) -> bool:
        """Whether the condition's value (m) is below the bound (a value not known never is)."""
        return math.isfinite(value_m) and value_m < self.value_m

    def reference_from(self, point_m: ArrayLike) -> ref_mod.Reference | None:
        return ref_mod.Constant(point_m)

    def failure_policy(self) -> str:
        return self.policy

    def failure_outcome(self) -> str:
        return {"hold": "held", "land": "landed", "abort": "aborted"}[self.policy]

    def begin(self, port: SwarmPort) -> Ended | None:
        hold_here(port)
        return None

    def poll(self, port: SwarmPort, elapsed_s: float, limits: Timeouts) -> Ended | None:
        if self.holds(port.condition_value(self.condition)):
            return Ended()
        if elapsed_s < self.timeout_s - limits.early_s:
            return None
        return Ended(
            "failed", f"{self.condition} < {self.value_m} m: not within {self.timeout_s:g} s"
        )
