"""The messages formup puts on Zenoh: their kinds, fields, units and checks.

The wire format (a 3-byte header, fixed binary layouts for the high-rate messages, JSON for the
low-rate ones) is :mod:`coordinator.bus.wire`; :mod:`coordinator.bus.codec` is the public API of
both.

Time base: ``stamp_s`` is the sender's clock at the moment the data was sampled (the agent's
injectable clock; by default ``time.monotonic()``, comparable only between processes of one host).
A multi-host swarm gives its agents a synchronised wall clock (NTP/PTP) so that receivers may take
``now - stamp_s`` as the data age; otherwise a receiver measures age from its own receipt time.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from enum import IntEnum, IntFlag
from typing import Any, TypeVar

from coordinator.bus.keys import vehicle_id
from coordinator.errors import FormupError


class MsgKind(IntEnum):
    """Third header byte."""

    STATE = 1
    SETPOINT = 2
    STATUS = 3
    METRICS = 4
    COMMAND = 5
    EVENT = 6
    SNAPSHOT = 7


class StateFlags(IntFlag):
    """Bits of ``VehicleStateMsg.flags`` (u16)."""

    NONE = 0
    ARMED = 1
    OFFBOARD = 2
    POS_VALID = 4
    VEL_VALID = 8
    ATT_VALID = 16
    LANDED = 32
    LEADER = 64
    FAILSAFE = 128


class BusDecodeError(FormupError):
    """A payload is not a message this codec version understands.

    ``reason`` says why; ``kind`` is the header's kind byte when it could be read, else ``None``.
    """

    def __init__(self, reason: str, kind: int | None = None) -> None:
        self.reason = reason
        self.kind = kind
        super().__init__(f"bus decode error (kind {kind}): {reason}")


class BusEncodeError(FormupError):
    """A message cannot be encoded (a value out of its wire range, a non-finite state value)."""

    def __init__(self, message: str, reason: str) -> None:
        self.message = message
        self.reason = reason
        super().__init__(f"cannot encode {message}: {reason}")


def _vec(values: Any, n: int, name: str) -> tuple[float, ...]:
    out = tuple(float(v) for v in values)
    if len(out) != n:
        raise ValueError(f"{name} needs {n} components, got {len(out)}")
    return out


def _set(obj: object, name: str, value: object) -> None:
    object.__setattr__(obj, name, value)


@dataclass(frozen=True)
class VehicleStateMsg:
    """One vehicle's state as the agent saw it (published at the control rate).

    ``pos_ned_m`` (m) and ``vel_ned_mps`` (m/s) are NED; ``euler_rad`` is MAVLink's ZYX
    (roll, pitch, yaw) of the FRD body; ``xi`` and ``xi_dot`` are the law's planar xi variable and
    its rate in the paper's axes (x north, y east); ``stamp_s`` is the sample time in the sender's
    time base (module docstring); ``seq`` is a u32 counter; ``flags`` are :class:`StateFlags`.
    """

    vehicle_id: str
    seq: int
    stamp_s: float
    pos_ned_m: tuple[float, float, float]
    vel_ned_mps: tuple[float, float, float]
    euler_rad: tuple[float, float, float]
    xi: tuple[float, float] = (0.0, 0.0)
    xi_dot: tuple[float, float] = (0.0, 0.0)
    flags: int = 0

    def __post_init__(self) -> None:
        _set(self, "vehicle_id", vehicle_id(self.vehicle_id))
        _set(self, "pos_ned_m", _vec(self.pos_ned_m, 3, "pos_ned_m"))
        _set(self, "vel_ned_mps", _vec(self.vel_ned_mps, 3, "vel_ned_mps"))
        _set(self, "euler_rad", _vec(self.euler_rad, 3, "euler_rad"))
        _set(self, "xi", _vec(self.xi, 2, "xi"))
        _set(self, "xi_dot", _vec(self.xi_dot, 2, "xi_dot"))
        _set(self, "flags", int(self.flags))


@dataclass(frozen=True)
class SetpointMsg:
    """The attitude target an agent sent, with the law's terms.

    ``q_wxyz`` FRD->NED unit quaternion; ``thrust_norm`` (1 = hover, eq. 3); in the paper's axes:
    ``consensus_err_m`` the neighbour consensus error sum_j a_ij((p_i - d_i) - (p_j - d_j)),
    ``acc_cmd_mps2`` the commanded horizontal acceleration, ``leader_u_mps2`` the leader's
    reference-tracking input (zeros on followers).
    """

    vehicle_id: str
    seq: int
    stamp_s: float
    q_wxyz: tuple[float, float, float, float]
    thrust_norm: float
    consensus_err_m: tuple[float, float] = (0.0, 0.0)
    acc_cmd_mps2: tuple[float, float] = (0.0, 0.0)
    leader_u_mps2: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        _set(self, "vehicle_id", vehicle_id(self.vehicle_id))
        _set(self, "q_wxyz", _vec(self.q_wxyz, 4, "q_wxyz"))
        _set(self, "thrust_norm", float(self.thrust_norm))
        _set(self, "consensus_err_m", _vec(self.consensus_err_m, 2, "consensus_err_m"))
        _set(self, "acc_cmd_mps2", _vec(self.acc_cmd_mps2, 2, "acc_cmd_mps2"))
        _set(self, "leader_u_mps2", _vec(self.leader_u_mps2, 2, "leader_u_mps2"))


@dataclass(frozen=True)
class StatusMsg:
    """Link and autopilot health of one vehicle (~1-5 Hz).

    ``mode`` the autopilot's mode name; ``autopilot`` its profile (``"px4"``, ``"ardupilot"``);
    ``heartbeat_age_s`` since the last HEARTBEAT; ``msg_rate_hz`` MAVLink messages received per
    second; ``dropped`` messages lost (sequence gaps, u32); ``battery_frac`` in 0..1 and
    ``battery_v`` (V), NaN when unknown.
    """

    vehicle_id: str
    seq: int
    stamp_s: float
    mode: str
    armed: bool
    autopilot: str
    heartbeat_age_s: float
    msg_rate_hz: float
    dropped: int = 0
    battery_frac: float = math.nan
    battery_v: float = math.nan

    def __post_init__(self) -> None:
        _set(self, "vehicle_id", vehicle_id(self.vehicle_id))
        _set(self, "armed", bool(self.armed))

    def __eq__(self, other: object) -> bool:  # NaN battery compares equal to NaN
        if not isinstance(other, StatusMsg):
            return NotImplemented
        return _status_tuple(self) == _status_tuple(other)

    __hash__ = None  # type: ignore[assignment]


def _status_tuple(m: StatusMsg) -> tuple[Any, ...]:
    def nan_safe(x: float) -> Any:
        return "nan" if math.isnan(x) else x

    return (
        m.vehicle_id,
        m.seq,
        m.stamp_s,
        m.mode,
        m.armed,
        m.autopilot,
        m.heartbeat_age_s,
        m.msg_rate_hz,
        m.dropped,
        nan_safe(m.battery_frac),
        nan_safe(m.battery_v),
    )


@dataclass(frozen=True)
class MetricsMsg:
    """Formation metrics of the swarm (published by the supervisor, ~1-10 Hz).

    ``vehicle_err_m[i]`` |p_i - p_c - d_i| (m); ``edge_err_m[(i, j)]`` |(p_i - p_j) - (d_i - d_j)|
    (m); ``centroid_err_m`` |p_c - p_ref| (m); ``lambda2`` algebraic connectivity of the graph;
    ``neighbour_age_s[i][j]`` age of j's latest state at agent i (s); ``loop_latency_s[i]`` and
    ``loop_jitter_s[i]`` agent i's state-in -> setpoint-out latency median and its spread (s);
    for the top-down view, in the paper's axes (x north, y east, m): ``centroid_m`` the weighted
    centroid, ``reference_m`` the leader's reference, ``desired_m[i]`` centroid + slot of i;
    ``edges`` (i, j): i receives from j; ``leader`` its id; ``phase`` the mission step's name.
    """

    seq: int
    stamp_s: float
    vehicle_err_m: Mapping[str, float] = field(default_factory=dict)
    edge_err_m: Mapping[tuple[str, str], float] = field(default_factory=dict)
    centroid_err_m: float = 0.0
    lambda2: float = 0.0
    neighbour_age_s: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    loop_latency_s: Mapping[str, float] = field(default_factory=dict)
    loop_jitter_s: Mapping[str, float] = field(default_factory=dict)
    centroid_m: tuple[float, float] = (math.nan, math.nan)
    reference_m: tuple[float, float] = (math.nan, math.nan)
    desired_m: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    edges: tuple[tuple[str, str], ...] = ()
    leader: str = ""
    phase: str = ""

    def __eq__(self, other: object) -> bool:  # NaN (unknown) positions compare equal
        if not isinstance(other, MetricsMsg):
            return NotImplemented
        return _comparable(self) == _comparable(other)

    __hash__ = None  # type: ignore[assignment]


def _comparable(m: MetricsMsg) -> tuple[Any, ...]:
    """The fields of ``m`` in order, mappings as their item sequences (insertion order, as their
    JSON text has them) and NaN as a string, so that unknown positions compare equal."""

    def norm(x: Any) -> Any:
        if isinstance(x, Mapping):
            return tuple((k, norm(v)) for k, v in x.items())
        if isinstance(x, tuple | list):
            return tuple(norm(v) for v in x)
        if isinstance(x, float) and math.isnan(x):
            return "nan"
        return x

    return tuple(norm(getattr(m, f.name)) for f in fields(m))


@dataclass(frozen=True)
class CommandMsg:
    """A command to the swarm from a mission script or the dashboard.

    ``command`` e.g. ``"takeoff"``, ``"start"``, ``"hold"``, ``"land"``; ``args`` JSON-able
    arguments; ``command_id`` correlates the :class:`EventMsg` replies; ``source`` who sent it.
    """

    command: str
    command_id: str
    args: Mapping[str, Any] = field(default_factory=dict)
    source: str = ""
    stamp_s: float = 0.0


@dataclass(frozen=True)
class EventMsg:
    """A reply to a command, or mission progress.

    ``state`` one of ``accepted, rejected, running, done, failed, info``; ``command_id`` the
    command it answers (``""`` for unsolicited events); ``detail`` one human line; ``data`` extras.
    """

    state: str
    command_id: str = ""
    detail: str = ""
    data: Mapping[str, Any] = field(default_factory=dict)
    stamp_s: float = 0.0


@dataclass(frozen=True)
class SnapshotMsg:
    """The swarm's latest states and statuses, as a queryable answers them."""

    stamp_s: float
    states: tuple[VehicleStateMsg, ...] = ()
    statuses: tuple[StatusMsg, ...] = ()

    def __post_init__(self) -> None:
        _set(self, "states", tuple(self.states))
        _set(self, "statuses", tuple(self.statuses))


Message = (
    VehicleStateMsg | SetpointMsg | StatusMsg | MetricsMsg | CommandMsg | EventMsg | SnapshotMsg
)
M = TypeVar("M")


def trusted(cls: type[M], values: tuple[Any, ...]) -> M:
    """Build a frozen message from already-normalised values (skips ``__post_init__``, which
    would only redo the float/tuple conversions): for decode and for senders on a hot path that
    hand in exactly the field types (``str`` id, ``int``, ``float`` and float tuples)."""
    obj = object.__new__(cls)
    names = _FIELD_NAMES.get(cls)
    if names is None:
        names = _FIELD_NAMES[cls] = tuple(f.name for f in fields(cls))  # type: ignore[arg-type]
    obj.__dict__.update(zip(names, values, strict=True))
    return obj


_FIELD_NAMES: dict[type, tuple[str, ...]] = {}
