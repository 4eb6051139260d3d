"""The bus messages as JSON objects, and a JSON Schema for each type (MCAP ``jsonschema``).

Foxglove opens an MCAP whose channels carry ``json`` messages with a ``jsonschema`` schema and
plots their fields by name (``formup/paper/vehicle/1/state.pos_ned_m[2]``). The JSON form of a
message is its dataclass fields with these changes, all undone by :func:`from_json`:

* non-finite floats (NaN: unknown) become ``null`` (JSON has no NaN, and Foxglove's parser
  rejects it);
* ``MetricsMsg.edge_err_m`` (keyed by ``(i, j)``) becomes a list of ``{"i", "j", "err_m"}``
  and ``MetricsMsg.edges`` a list of ``{"i", "j"}``;
* an agent's liveliness change, which is not a message, is ``{"agent_id", "alive"}``
  (:data:`ALIVE`).

Floats round-trip exactly (``repr``), so a replayed message encodes to the bytes recorded.

The schemas keep to what Foxglove's JSON Schema reader takes (its ``parseJsonSchema``): one
``type`` string per field (no ``["number", "null"]`` union: a null is still read, as a missing
value), ``properties`` on every object (``{}`` for the maps keyed by vehicle id, whose values
are then read as they are but not listed by name), and arrays of booleans, strings, numbers or
objects only (no arrays of arrays).
"""

from __future__ import annotations

import json
import math
from dataclasses import fields
from typing import Any

from coordinator.bus.codec import (
    CommandMsg,
    EventMsg,
    Message,
    MetricsMsg,
    SetpointMsg,
    StatusMsg,
    VehicleStateMsg,
    trusted,
)

#: schema name of a liveliness change
ALIVE = "formup.Alive"

#: schema name per recorded message type
NAMES: dict[type, str] = {
    VehicleStateMsg: "formup.VehicleState",
    SetpointMsg: "formup.Setpoint",
    StatusMsg: "formup.Status",
    MetricsMsg: "formup.Metrics",
    CommandMsg: "formup.Command",
    EventMsg: "formup.Event",
}
_BY_NAME: dict[str, type] = {v: k for k, v in NAMES.items()}

_NUM: dict[str, Any] = {"type": "number"}
_INT: dict[str, Any] = {"type": "integer"}
_STR: dict[str, Any] = {"type": "string"}
_BOOL: dict[str, Any] = {"type": "boolean"}
_OBJ: dict[str, Any] = {"type": "object", "properties": {}}


def _vec(n: int, what: str) -> dict[str, Any]:
    return {"type": "array", "items": _NUM, "minItems": n, "maxItems": n, "description": what}


def _map(value: dict[str, Any], what: str) -> dict[str, Any]:
    return {"type": "object", "properties": {}, "additionalProperties": value, "description": what}


def _schema(title: str, props: dict[str, dict[str, Any]]) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": props, "required": list(props)}


SCHEMAS: dict[str, dict[str, Any]] = {
    "formup.VehicleState": _schema("formup.VehicleState", {
        "vehicle_id": _STR, "seq": _INT, "stamp_s": _NUM,
        "pos_ned_m": _vec(3, "position, NED (m)"), "vel_ned_mps": _vec(3, "velocity, NED (m/s)"),
        "euler_rad": _vec(3, "roll, pitch, yaw (rad)"), "xi": _vec(2, "xi, paper axes"),
        "xi_dot": _vec(2, "xi rate"), "flags": _INT,
    }),
    "formup.Setpoint": _schema("formup.Setpoint", {
        "vehicle_id": _STR, "seq": _INT, "stamp_s": _NUM, "q_wxyz": _vec(4, "FRD->NED"),
        "thrust_norm": _NUM, "consensus_err_m": _vec(2, "paper axes (m)"),
        "acc_cmd_mps2": _vec(2, "paper axes (m/s^2)"), "leader_u_mps2": _vec(2, "paper axes"),
    }),
    "formup.Status": _schema("formup.Status", {
        "vehicle_id": _STR, "seq": _INT, "stamp_s": _NUM, "mode": _STR, "armed": _BOOL,
        "autopilot": _STR, "heartbeat_age_s": _NUM, "msg_rate_hz": _NUM, "dropped": _INT,
        "battery_frac": _NUM, "battery_v": _NUM,
    }),
    "formup.Metrics": _schema("formup.Metrics", {
        "seq": _INT, "stamp_s": _NUM,
        "vehicle_err_m": _map(_NUM, "|p_i - p_c - d_i| per vehicle (m)"),
        "edge_err_m": {"type": "array", "items": _schema("edge", {
            "i": _STR, "j": _STR, "err_m": _NUM})},
        "centroid_err_m": _NUM, "lambda2": _NUM,
        "neighbour_age_s": _map(_map(_NUM, ""), "age of j's state at i (s)"),
        "loop_latency_s": _map(_NUM, "per vehicle (s)"),
        "loop_jitter_s": _map(_NUM, "per vehicle (s)"),
        "centroid_m": _vec(2, "paper axes (m)"), "reference_m": _vec(2, "paper axes (m)"),
        "desired_m": _map(_vec(2, ""), "centroid + slot (m)"),
        "edges": {"type": "array", "items": _schema("graph_edge", {"i": _STR, "j": _STR})},
        "leader": _STR, "phase": _STR,
    }),
    "formup.Command": _schema("formup.Command", {
        "command": _STR, "command_id": _STR, "args": _OBJ, "source": _STR, "stamp_s": _NUM,
    }),
    "formup.Event": _schema("formup.Event", {
        "state": _STR, "command_id": _STR, "detail": _STR, "data": _OBJ, "stamp_s": _NUM,
    }),
    ALIVE: _schema(ALIVE, {"agent_id": _STR, "alive": _BOOL}),
}  # fmt: skip


def schema_name(msg: Message) -> str:
    """The schema name of a recorded message (``KeyError`` for a snapshot)."""
    return NAMES[type(msg)]


def to_obj(msg: Message) -> dict[str, Any]:
    """The JSON object of ``msg`` (NaN kept: :func:`dumps` turns it into ``null``)."""
    obj = {f.name: getattr(msg, f.name) for f in fields(msg)}
    if isinstance(msg, MetricsMsg):
        obj["edge_err_m"] = [{"i": i, "j": j, "err_m": e} for (i, j), e in msg.edge_err_m.items()]
        obj["edges"] = [{"i": i, "j": j} for i, j in msg.edges]
    return obj


def dumps(obj: Any) -> bytes:
    """Compact UTF-8 JSON with every non-finite float as ``null``."""
    try:
        text = json.dumps(obj, separators=(",", ":"), allow_nan=False)
    except ValueError:
        text = json.dumps(_nulls(obj), separators=(",", ":"), allow_nan=False)
    return text.encode("utf-8")


_STATE_JSON = (
    '{"vehicle_id":%s,"seq":%d,"stamp_s":%r,"pos_ned_m":[%r,%r,%r],"vel_ned_mps":[%r,%r,%r],'
    '"euler_rad":[%r,%r,%r],"xi":[%r,%r],"xi_dot":[%r,%r],"flags":%d}'
)
_SETPOINT_JSON = (
    '{"vehicle_id":%s,"seq":%d,"stamp_s":%r,"q_wxyz":[%r,%r,%r,%r],"thrust_norm":%r,'
    '"consensus_err_m":[%r,%r],"acc_cmd_mps2":[%r,%r],"leader_u_mps2":[%r,%r]}'
)


def message_json(msg: Message) -> bytes:
    """``dumps(to_obj(msg))``; states and setpoints (every value finite: the codec checks it)
    are formatted directly, 3-4 times faster (``repr`` of a float is what ``json`` writes)."""
    if type(msg) is VehicleStateMsg:
        m: Any = msg
        return (_STATE_JSON % (
            json.dumps(m.vehicle_id), m.seq, m.stamp_s, *m.pos_ned_m, *m.vel_ned_mps,
            *m.euler_rad, *m.xi, *m.xi_dot, m.flags,
        )).encode()  # fmt: skip
    if type(msg) is SetpointMsg:
        m = msg
        return (_SETPOINT_JSON % (
            json.dumps(m.vehicle_id), m.seq, m.stamp_s, *m.q_wxyz, m.thrust_norm,
            *m.consensus_err_m, *m.acc_cmd_mps2, *m.leader_u_mps2,
        )).encode()  # fmt: skip
    return dumps(to_obj(msg))


def _nulls(x: Any) -> Any:
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _nulls(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_nulls(v) for v in x]
    return x


def _floats(x: Any) -> tuple[float, ...]:
    return tuple(math.nan if v is None else float(v) for v in x)


def from_obj(name: str, obj: dict[str, Any]) -> Message:
    """The message of schema ``name`` from its JSON object (``KeyError``/``TypeError``/
    ``ValueError`` when it is not one)."""
    cls = _BY_NAME[name]
    if cls is VehicleStateMsg:
        return trusted(VehicleStateMsg, (
            str(obj["vehicle_id"]), int(obj["seq"]), float(obj["stamp_s"]),
            _floats(obj["pos_ned_m"]), _floats(obj["vel_ned_mps"]), _floats(obj["euler_rad"]),
            _floats(obj["xi"]), _floats(obj["xi_dot"]), int(obj["flags"]),
        ))  # fmt: skip
    if cls is SetpointMsg:
        return trusted(SetpointMsg, (
            str(obj["vehicle_id"]), int(obj["seq"]), float(obj["stamp_s"]),
            _floats(obj["q_wxyz"]), float(obj["thrust_norm"]), _floats(obj["consensus_err_m"]),
            _floats(obj["acc_cmd_mps2"]), _floats(obj["leader_u_mps2"]),
        ))  # fmt: skip
    if cls is StatusMsg:
        o: dict[str, Any] = {k: (math.nan if v is None else v) for k, v in obj.items()}
        return StatusMsg(**o)
    if cls is MetricsMsg:
        o = dict(obj)
        o["edge_err_m"] = {(e["i"], e["j"]): _nan1(e["err_m"]) for e in obj["edge_err_m"]}
        for k in ("vehicle_err_m", "loop_latency_s", "loop_jitter_s"):
            o[k] = {i: _nan1(v) for i, v in obj[k].items()}
        o["neighbour_age_s"] = {
            i: {j: _nan1(v) for j, v in d.items()} for i, d in obj["neighbour_age_s"].items()
        }
        o["centroid_m"] = _floats(obj["centroid_m"])
        o["reference_m"] = _floats(obj["reference_m"])
        o["desired_m"] = {i: _floats(p) for i, p in obj["desired_m"].items()}
        o["edges"] = tuple(_pair_ij(e) for e in obj["edges"])
        for k in ("centroid_err_m", "lambda2", "stamp_s"):
            o[k] = _nan1(obj[k])
        return MetricsMsg(**o)
    return cls(**obj)


def _pair_ij(e: Any) -> tuple[str, str]:
    """An edge ``{"i", "j"}`` (or ``[i, j]``, as recordings before the Foxglove-readable schema
    had it)."""
    return (str(e["i"]), str(e["j"])) if isinstance(e, dict) else (str(e[0]), str(e[1]))


def _nan1(v: Any) -> float:
    return math.nan if v is None else float(v)
