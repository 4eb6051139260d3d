"""What one dashboard redraw shows: the immutable :class:`SwarmView` that
:meth:`~coordinator.dashboard.model.SwarmModel.snapshot` returns, with one :class:`VehicleRow` per
vehicle, the event log's lines and the commands sent from here.

Positions are in the paper's axes, x north and y east (metres), altitudes up (metres); every age
and history time is on the receiver's clock (seconds), as :mod:`coordinator.dashboard.model` says.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

Point = tuple[float, float]


@dataclass(frozen=True)
class VehicleRow:
    """One vehicle as the fleet table shows it (paper axes for positions, receiver ages)."""

    vehicle_id: str
    health: str
    reasons: tuple[str, ...]
    alive: bool | None  #: None while no liveliness information has arrived for it
    is_leader: bool
    pos_m: Point  #: (x north, y east), m
    alt_m: float  #: -down, m
    speed_mps: float  #: horizontal speed, m/s
    yaw_rad: float
    flags: int
    state_age_s: float  #: since the latest state arrived (nan: never)
    mode: str
    armed: bool
    autopilot: str
    heartbeat_age_s: float
    msg_rate_hz: float
    dropped: int
    battery_frac: float
    battery_v: float
    err_m: float  #: |p_i - p_c - d_i| from the latest metrics (nan: unknown)
    thrust_norm: float
    consensus_err_m: Point
    acc_cmd_mps2: Point
    loop_latency_s: float
    loop_jitter_s: float
    xi: Point
    state_seq: int


@dataclass(frozen=True)
class EventLine:
    """One line of the event log; ``t_s`` on the receiver's clock."""

    t_s: float
    state: str
    command_id: str
    text: str


@dataclass(frozen=True)
class CommandRecord:
    """A command this dashboard sent and the latest reply state to it."""

    command_id: str
    command: str
    args: Mapping[str, Any]
    sent_s: float
    state: str = "sent"
    detail: str = ""


@dataclass(frozen=True)
class SwarmView:
    """An immutable snapshot of the model at ``now_s`` (what one redraw shows)."""

    swarm: str
    now_s: float
    rows: tuple[VehicleRow, ...]
    tracks: Mapping[str, tuple[Point, ...]]
    desired_m: Mapping[str, Point]
    edges: tuple[tuple[str, str], ...]
    centroid_m: Point | None
    reference_m: Point | None
    leader: str
    phase: str
    lambda2: float
    neighbour_age_s: Mapping[str, Mapping[str, float]]
    edge_err_m: Mapping[tuple[str, str], float]
    centroid_err_m: float
    metrics_age_s: float
    #: formation error history: (t_s, max over vehicles, rms over vehicles)
    formation_err_hist: tuple[tuple[float, float, float], ...]
    centroid_err_hist: tuple[tuple[float, float], ...]
    phase_marks: tuple[tuple[float, str], ...]
    events: tuple[EventLine, ...]
    events_total: int  #: every event line ever appended (for incremental logs)
    commands: tuple[CommandRecord, ...]
    agents_alive: frozenset[str]
    counts: Mapping[str, int]  #: messages received per kind

    def row(self, vehicle_id: str) -> VehicleRow | None:
        """The row of ``vehicle_id`` or None."""
        for r in self.rows:
            if r.vehicle_id == vehicle_id:
                return r
        return None
