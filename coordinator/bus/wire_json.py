"""The JSON bodies of the low-rate bus messages: METRICS, COMMAND, EVENT.

A body is one compact UTF-8 JSON object (``separators=(",", ":")``, non-ASCII kept) after the
3-byte header that :mod:`coordinator.bus.wire` adds and strips. Field names on the wire:

* METRICS: ``seq, stamp_s, vehicle_err_m {i: e}, edge_err_m [[i, j, e]], centroid_err_m,
  lambda2, neighbour_age_s {i: {j: age}}, loop_latency_s {i: s}, loop_jitter_s {i: s},
  centroid_m [x, y], reference_m [x, y], desired_m {i: [x, y]}, edges [[i, j]], leader, phase``;
* COMMAND: ``command, id, args {}, source, stamp_s``;
* EVENT: ``state, id, detail, data {}, stamp_s`` (``state`` one of accepted, rejected, running,
  done, failed, info).

Decoding rejects (:class:`BusDecodeError`) bad UTF-8 or JSON, a body that is not an object, an
unknown or missing field, and a field of the wrong type (a bool is not a number).
"""

from __future__ import annotations

import json
from typing import Any

from coordinator.bus.messages import (
    BusDecodeError,
    BusEncodeError,
    CommandMsg,
    EventMsg,
    MetricsMsg,
    MsgKind,
)

__all__ = [
    "decode_command", "decode_event", "decode_metrics",
    "encode_command", "encode_event", "encode_metrics",
]  # fmt: skip


def _json(obj: dict[str, Any], message: str) -> bytes:
    try:
        text = json.dumps(obj, separators=(",", ":"), ensure_ascii=False)
    except (TypeError, ValueError) as exc:
        raise BusEncodeError(message, f"not JSON-able: {exc}") from None
    return text.encode("utf-8")


def encode_metrics(m: MetricsMsg) -> bytes:
    obj = {
        "seq": m.seq,
        "stamp_s": m.stamp_s,
        "vehicle_err_m": dict(m.vehicle_err_m),
        "edge_err_m": [[i, j, e] for (i, j), e in m.edge_err_m.items()],
        "centroid_err_m": m.centroid_err_m,
        "lambda2": m.lambda2,
        "neighbour_age_s": {i: dict(d) for i, d in m.neighbour_age_s.items()},
        "loop_latency_s": dict(m.loop_latency_s),
        "loop_jitter_s": dict(m.loop_jitter_s),
        "centroid_m": list(m.centroid_m),
        "reference_m": list(m.reference_m),
        "desired_m": {i: list(p) for i, p in m.desired_m.items()},
        "edges": [list(e) for e in m.edges],
        "leader": m.leader,
        "phase": m.phase,
    }
    return _json(obj, "MetricsMsg")


def encode_command(m: CommandMsg) -> bytes:
    obj = {
        "command": m.command,
        "id": m.command_id,
        "args": dict(m.args),
        "source": m.source,
        "stamp_s": m.stamp_s,
    }
    return _json(obj, "CommandMsg")


def encode_event(m: EventMsg) -> bytes:
    obj = {
        "state": m.state,
        "id": m.command_id,
        "detail": m.detail,
        "data": dict(m.data),
        "stamp_s": m.stamp_s,
    }
    return _json(obj, "EventMsg")


def _load_json(body: bytes, kind: int, fields: dict[str, tuple[type, ...]]) -> dict[str, Any]:
    try:
        obj = json.loads(body.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise BusDecodeError(f"bad JSON body: {exc}", kind) from None
    if not isinstance(obj, dict):
        raise BusDecodeError("JSON body is not an object", kind)
    if set(obj) != set(fields):
        extra = sorted(set(obj) - set(fields))
        missing = sorted(set(fields) - set(obj))
        raise BusDecodeError(f"JSON fields: unknown {extra}, missing {missing}", kind)
    for name, types in fields.items():
        value = obj[name]
        if isinstance(value, bool) and bool not in types:
            raise BusDecodeError(f"field {name!r} has type bool", kind)
        if not isinstance(value, types):
            raise BusDecodeError(f"field {name!r} has type {type(value).__name__}", kind)
    return obj


_NUM = (int, float)


def _str_float_map(value: dict[str, Any], name: str, kind: int) -> dict[str, float]:
    out: dict[str, float] = {}
    for k, v in value.items():
        if isinstance(v, bool) or not isinstance(v, _NUM):
            raise BusDecodeError(f"{name}[{k!r}] is not a number", kind)
        out[k] = float(v)
    return out


def decode_metrics(body: bytes) -> MetricsMsg:
    k = MsgKind.METRICS
    o = _load_json(
        body,
        k,
        {
            "seq": (int,),
            "stamp_s": _NUM,
            "vehicle_err_m": (dict,),
            "edge_err_m": (list,),
            "centroid_err_m": _NUM,
            "lambda2": _NUM,
            "neighbour_age_s": (dict,),
            "loop_latency_s": (dict,),
            "loop_jitter_s": (dict,),
            "centroid_m": (list,),
            "reference_m": (list,),
            "desired_m": (dict,),
            "edges": (list,),
            "leader": (str,),
            "phase": (str,),
        },
    )
    pairs = [o["centroid_m"], o["reference_m"], *o["desired_m"].values()]
    if not all(
        isinstance(p, list)
        and len(p) == 2
        and all(isinstance(c, _NUM) and not isinstance(c, bool) for c in p)
        for p in pairs
    ):
        raise BusDecodeError("centroid_m, reference_m, desired_m need [x, y] numbers", k)
    if not all(
        isinstance(e, list) and len(e) == 2 and all(isinstance(c, str) for c in e)
        for e in o["edges"]
    ):
        raise BusDecodeError("edges entries must be [i, j] strings", k)
    edges: dict[tuple[str, str], float] = {}
    for e in o["edge_err_m"]:
        ok = (
            isinstance(e, list)
            and len(e) == 3
            and isinstance(e[0], str)
            and isinstance(e[1], str)
            and isinstance(e[2], _NUM)
            and not isinstance(e[2], bool)
        )
        if not ok:
            raise BusDecodeError(f"edge_err_m entry {e!r} is not [i, j, err]", k)
        edges[(e[0], e[1])] = float(e[2])
    ages: dict[str, dict[str, float]] = {}
    for i, d in o["neighbour_age_s"].items():
        if not isinstance(d, dict):
            raise BusDecodeError(f"neighbour_age_s[{i!r}] is not an object", k)
        ages[i] = _str_float_map(d, f"neighbour_age_s[{i!r}]", k)
    return MetricsMsg(
        seq=o["seq"],
        stamp_s=float(o["stamp_s"]),
        vehicle_err_m=_str_float_map(o["vehicle_err_m"], "vehicle_err_m", k),
        edge_err_m=edges,
        centroid_err_m=float(o["centroid_err_m"]),
        lambda2=float(o["lambda2"]),
        neighbour_age_s=ages,
        loop_latency_s=_str_float_map(o["loop_latency_s"], "loop_latency_s", k),
        loop_jitter_s=_str_float_map(o["loop_jitter_s"], "loop_jitter_s", k),
        centroid_m=(float(o["centroid_m"][0]), float(o["centroid_m"][1])),
        reference_m=(float(o["reference_m"][0]), float(o["reference_m"][1])),
        desired_m={str(i): (float(p[0]), float(p[1])) for i, p in o["desired_m"].items()},
        edges=tuple((e[0], e[1]) for e in o["edges"]),
        leader=o["leader"],
        phase=o["phase"],
    )


def decode_command(body: bytes) -> CommandMsg:
    o = _load_json(
        body,
        MsgKind.COMMAND,
        {"command": (str,), "id": (str,), "args": (dict,), "source": (str,), "stamp_s": _NUM},
    )
    return CommandMsg(o["command"], o["id"], o["args"], o["source"], float(o["stamp_s"]))


_EVENT_STATES = frozenset({"accepted", "rejected", "running", "done", "failed", "info"})


def decode_event(body: bytes) -> EventMsg:
    k = MsgKind.EVENT
    o = _load_json(
        body,
        k,
        {"state": (str,), "id": (str,), "detail": (str,), "data": (dict,), "stamp_s": _NUM},
    )
    if o["state"] not in _EVENT_STATES:
        raise BusDecodeError(f"unknown event state {o['state']!r}", k)
    return EventMsg(o["state"], o["id"], o["detail"], o["data"], float(o["stamp_s"]))
