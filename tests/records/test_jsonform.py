"""The bus messages' JSON form (MCAP ``json`` + ``jsonschema``): exact round trips, no NaN on
the wire, every message valid against its schema; an MCAP written and read back, also cut."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from coordinator.bus.codec import (
    CommandMsg,
    EventMsg,
    MetricsMsg,
    SetpointMsg,
    StatusMsg,
    VehicleStateMsg,
    decode,
    encode,
)
from coordinator.record.jsonform import (
    ALIVE,
    SCHEMAS,
    dumps,
    from_obj,
    message_json,
    schema_name,
    to_obj,
)
from coordinator.record.mcapfile import McapRecording, read_messages

MESSAGES = [
    VehicleStateMsg("1", 7, 12.25, (1.1, -2.2, -3.3), (0.1, 0.2, -0.3), (0.01, -0.02, 3.1),
                    (0.5, -0.25), (0.01, 0.02), 0x45),
    SetpointMsg("2", 8, 12.5, (0.99, 0.01, -0.02, 0.1), 1.03, (0.1, 0.2), (-0.3, 0.4),
                (0.0, 0.05)),
    StatusMsg("3", 9, 13.0, "OFFBOARD", True, "px4", 0.4, 141.5, 2, math.nan, 16.1),
    MetricsMsg(10, 13.5, {"1": 0.1, "2": 0.2, "3": math.nan}, {("1", "2"): 0.3, ("2", "3"): 0.4},
               0.05, 1.5, {"1": {"2": 0.02}}, {"1": 0.0002}, {"1": 0.0001}, (0.5, 0.25),
               (math.nan, math.nan), {"1": (1.0, 2.0)}, (("1", "2"), ("2", "3")), "1", "1 form"),
    CommandMsg("takeoff", "c-1", {"altitude_m": 2.0}, "dash", 14.0),
    EventMsg("done", "c-1", "takeoff done", {"phase": "x"}, 14.5),
]  # fmt: skip


def _no_nan(text: str) -> None:
    def bad(c: str) -> None:
        raise AssertionError(f"{c} in the JSON")

    json.loads(text, parse_constant=bad)


def _valid(value: Any, schema: dict[str, Any], where: str = "") -> None:
    """The subset of JSON Schema our schemas use: type, properties, required, items,
    additionalProperties, minItems, maxItems; ``null`` stands for NaN in a number."""
    types = schema.get("type")
    if types is not None and not (value is None and types == "number"):
        names = types if isinstance(types, list) else [types]
        py = {"object": dict, "array": list, "string": str, "boolean": bool, "null": type(None),
              "integer": int, "number": (int, float)}  # fmt: skip
        ok = any(
            isinstance(value, py[t])
            and not (t in ("integer", "number") and isinstance(value, bool))
            for t in names
        )
        assert ok, f"{where}: {value!r} is not {types}"
    if isinstance(value, dict):
        props = schema.get("properties", {})
        for k in schema.get("required", []):
            assert k in value, f"{where}: missing {k}"
        for k, v in value.items():
            # JSON Schema's default: additional properties are allowed, of any type
            _valid(v, props.get(k, schema.get("additionalProperties", {})), f"{where}.{k}")
    if isinstance(value, list):
        assert len(value) >= schema.get("minItems", 0), where
        assert len(value) <= schema.get("maxItems", 1 << 30), where
        for i, v in enumerate(value):
            _valid(v, schema.get("items", {}), f"{where}[{i}]")


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: type(m).__name__)
def test_a_message_round_trips_to_the_same_wire_bytes(msg: object) -> None:
    wire = encode(msg)  # type: ignore[arg-type]
    m = decode(wire)  # float32 fields as the bus carries them
    text = message_json(m).decode()
    assert json.loads(text) == json.loads(dumps(to_obj(m)))  # the fast path is the same JSON
    _no_nan(text)
    name = schema_name(m)
    _valid(json.loads(text), SCHEMAS[name], name)
    assert encode(from_obj(name, json.loads(text))) == wire


def test_nan_is_null_in_json_and_nan_again_after() -> None:
    st = MESSAGES[2]
    obj = json.loads(dumps(to_obj(st)))  # type: ignore[arg-type]
    assert obj["battery_frac"] is None and obj["battery_v"] == pytest.approx(16.1)
    back = from_obj("formup.Status", obj)
    assert math.isnan(back.battery_frac)  # type: ignore[union-attr]
    met = json.loads(dumps(to_obj(MESSAGES[3])))  # type: ignore[arg-type]
    assert met["reference_m"] == [None, None] and met["vehicle_err_m"]["3"] is None
    assert met["edge_err_m"][0] == {"i": "1", "j": "2", "err_m": 0.3}


def _write(path: Path) -> list[tuple[str, str]]:
    f = McapRecording(path)
    sent = []
    for k, m in enumerate(MESSAGES * 50):
        topic = f"formup/s/{type(m).__name__}"
        f.add(topic, schema_name(m), message_json(m), 1_000_000_000 + k * 1_000_000)  # type: ignore[arg-type]
        sent.append((topic, schema_name(m)))  # type: ignore[arg-type]
        if k % 40 == 39:
            f.flush()
    f.add("formup/s/alive/1", ALIVE, {"agent_id": "1", "alive": False}, 2_000_000_000)
    sent.append(("formup/s/alive/1", ALIVE))
    f.close()
    return sent


def test_an_mcap_reads_back_every_message_in_order(tmp_path: Path) -> None:
    sent = _write(tmp_path / "a.mcap")
    got = list(read_messages(tmp_path / "a.mcap"))
    assert [(r.topic, r.schema) for r in got] == sent
    assert got[0].t_ns == 1_000_000_000 and got[-1].obj == {"agent_id": "1", "alive": False}


def test_a_cut_mcap_reads_up_to_its_last_complete_chunk(tmp_path: Path) -> None:
    sent = _write(tmp_path / "a.mcap")
    data = (tmp_path / "a.mcap").read_bytes()
    counts = []
    for frac in (0.1, 0.3, 0.5, 0.7, 0.9, 0.999):
        cut = tmp_path / "cut.mcap"
        cut.write_bytes(data[: int(len(data) * frac)])
        got = list(read_messages(cut))  # never raises on the cut tail
        assert [(r.topic, r.schema) for r in got] == sent[: len(got)]
        counts.append(len(got))
    assert counts == sorted(counts) and counts[0] < counts[-1] and counts[-2] >= 200


def _foxglove_rules(schema: dict[str, Any], where: str) -> None:
    """What Foxglove's JSON Schema reader (parseJsonSchema) takes: every field one ``type``
    string, ``properties`` on every object, array items of boolean, string, number, integer or
    object (an array of arrays, or a ``["number", "null"]`` union, stops it reading the
    channel)."""
    t = schema.get("type")
    assert isinstance(t, str), f"{where}: type {t!r}"
    if t == "object":
        assert isinstance(schema.get("properties"), dict), f"{where}: object without properties"
        for k, sub in schema["properties"].items():
            _foxglove_rules(sub, f"{where}.{k}")
    if t == "array":
        items = schema["items"]
        assert items.get("type") in ("boolean", "string", "number", "integer", "object"), where
        _foxglove_rules(items, f"{where}[]")


@pytest.mark.parametrize("name", sorted(SCHEMAS))
def test_every_schema_is_one_foxglove_reads(name: str) -> None:
    assert SCHEMAS[name]["type"] == "object"
    _foxglove_rules(SCHEMAS[name], name)
