"""The swarm schema: a validated swarm file's frozen dataclasses and the vocabularies of swarm and
mission files (graph kinds, shapes, autopilots, law kinds, time bases), each defined once.

:mod:`coordinator.swarmfile` reads and validates a swarm file into a :class:`SwarmConfig`; its
docstring gives the file's format. Positions are NED metres; the formation's size in metres and its
rotation in degrees (yaw sense); ids are 1-based, as in the file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from coordinator.law import formation as formation_mod
from coordinator.law import graph as graph_mod
from coordinator.law import topologies
from coordinator.law.gains import InnerLoop, LawAGains, LawBGains

#: the vocabularies of swarm and mission files, each defined once: a graph kind is the law's
#: (:data:`coordinator.law.topologies.KINDS`) or "edges" (the file's own pairs: the law's "custom");
#: a shape the law's (:data:`coordinator.law.formation.SHAPES`, which names the paper's triangle
#: and the V by their function names too)
GRAPH_KINDS = (*(k for k in topologies.KINDS if k != "custom"), "edges")
SHAPES = formation_mod.SHAPES
AUTOPILOTS = ("auto", "px4", "ardupilot")
LAW_KINDS = ("A", "B")
#: ``velocity_source = "auto"`` per autopilot profile: PX4's EKF velocity disagrees with its own
#: position's derivative by 0.1-0.5 m/s for tens of seconds (issue 13), so a px4 vehicle damps on
#: its position's derivative; so does an ardupilot vehicle (ArduCopter's velocity is biased by a
#: steady 2 cm/s against its position); "auto" (vehiclesim, or not yet known) damps on the
#: autopilot's velocity
VELOCITY_SOURCE_DEFAULTS = {"px4": "position", "ardupilot": "position", "auto": "autopilot"}

#: the runtime clock of a swarm (``time_base``): its vehicles' telemetry time, or the wall clock
TIME_BASES = ("vehicle", "wall")

# ---------------------------------------------------------------------------------------------
# dataclasses


@dataclass(frozen=True)
class GraphConfig:
    """Topology: ``kind``, the 1-based ``leader`` id, and 1-based ``edges`` for kind "edges"."""

    kind: str = "directed_cycle"
    leader: int = 1
    edges: tuple[tuple[int, int], ...] = ()
    directed: bool = True


@dataclass(frozen=True)
class FormationConfig:
    """Shape name, size (m) and rotation (degrees, yaw sense)."""

    shape: str = "triangle"
    size_m: float = 1.0
    rotation_deg: float = 0.0


@dataclass(frozen=True)
class LawConfig:
    """Which law flies, the gains of both, and the inner loop they assume (its tilt limit is the
    swarm file's ``law.tilt_max_deg``, by default the autopilot profile's)."""

    kind: str = "A"
    a: LawAGains = field(default_factory=LawAGains)
    b: LawBGains = field(default_factory=LawBGains)
    inner: InnerLoop = field(default_factory=InnerLoop)


@dataclass(frozen=True)
class FenceConfig:
    """Where the swarm may fly: altitude band (m, up) and horizontal radius (m) about the origin
    of the paper's axes. Missions are checked against it before anything flies."""

    altitude_min_m: float = 0.5
    altitude_max_m: float = 50.0
    radius_m: float = 100.0


@dataclass(frozen=True)
class FrameConfig:
    """The swarm frame (see :mod:`coordinator.law.geodesy`): kind, the origin (lat deg, lon deg,
    alt m; None: vehicle 1's own origin, placed at vehicle 1's ``initial_pos_ned_m`` north and
    east, so that a swarm file's start positions and mission points keep their meaning), the
    vertical mode and the largest origin offset (m)."""

    kind: str = "global_origin"
    origin: tuple[float, float, float] | None = None
    vertical: str = "own_origin"
    max_origin_offset_m: float = 5000.0

    def build(self) -> Any:
        """A fresh :class:`~coordinator.law.geodesy.SwarmFrame` (one per process: its links
        share it)."""
        from coordinator.law import geodesy

        origin = None if self.origin is None else geodesy.Geodetic(*self.origin)
        return geodesy.SwarmFrame(self.kind, origin, self.vertical, self.max_origin_offset_m)


@dataclass(frozen=True)
class VehicleConfig:
    """One vehicle: 1-based ``id``, MAVLink ``system_id``, pymavlink-style ``connection``."""

    id: int
    system_id: int
    connection: str
    autopilot: str = "auto"
    initial_pos_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    hover_thrust: float | None = None  # None: the autopilot's own (read at connect)
    signing_key: bytes | None = field(default=None, repr=False)  # MAVLink 2 signing, 32 bytes
    velocity_source: str = "autopilot"  # "autopilot" | "position" (resolved from "auto")


def make_graph(
    kind: str,
    n: int,
    leader: int,
    edges: tuple[tuple[int, int], ...] = (),
    directed: bool = True,
) -> graph_mod.Graph:
    """The graph of a file's ``kind`` over ``n`` agents, checked: 0-based ``leader``; for kind
    "edges" the 1-based pairs ``(i, j)`` (i receives from j), ``directed`` or not."""
    if kind == "edges":
        pairs = [(i - 1, j - 1) for i, j in edges]
        out = topologies.from_edges(n, pairs, leader, directed, "edges")
    else:
        out = topologies.make(kind, n, leader)
    out.validate()
    return out


@dataclass(frozen=True)
class SwarmConfig:
    """A validated swarm file (``path`` is the file it came from)."""

    path: str
    name: str
    altitude_m: float
    rate_hz: float
    graph: GraphConfig
    formation: FormationConfig
    law: LawConfig
    vehicles: tuple[VehicleConfig, ...]
    zenoh_config: Path | None = None
    fence: FenceConfig = field(default_factory=FenceConfig)
    gcs_system_id: int = 255  # the coordinator's own MAVLink system id (its heartbeat, commands)
    frame: FrameConfig = field(default_factory=FrameConfig)
    time_base: str = "wall"  # "vehicle" | "wall": see coordinator.runtime.vehicleclock

    @property
    def n(self) -> int:
        return len(self.vehicles)

    def build_graph(self, kind: str | None = None) -> graph_mod.Graph:
        """The communication graph (0-based agents); ``kind`` overrides the file's topology."""
        g = self.graph
        return make_graph(kind or g.kind, self.n, g.leader - 1, g.edges, g.directed)

    def build_formation(self) -> formation_mod.Formation:
        """The formation slots (paper axes, m)."""
        f = self.formation
        return formation_mod.make(f.shape, self.n, f.size_m, math.radians(f.rotation_deg))

    def initial_pos_ned_m(self) -> np.ndarray:
        """``(N, 3)`` initial NED positions, in vehicle-id order."""
        return np.array([v.initial_pos_ned_m for v in self.vehicles], dtype=float)
