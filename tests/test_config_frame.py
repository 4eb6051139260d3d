"""The swarm file's [frame] table and the optional hover_thrust (coordinator.swarmfile)."""

from __future__ import annotations

from pathlib import Path

import pytest

from coordinator import config, swarmfile
from coordinator.errors import ConfigError
from coordinator.law import geodesy

ROOT = Path(__file__).resolve().parents[1]
SWARM = (ROOT / "configs/swarms/paper-triangle.toml").read_text()


def _load(tmp_path: Path, text: str) -> config.SwarmConfig:
    p = tmp_path / "s.toml"
    p.write_text(text)
    return swarmfile.load_swarm(p)


def test_default_frame_is_global_origin_at_vehicle_1s_and_built_fresh_per_process(
    tmp_path: Path,
) -> None:
    s = _load(tmp_path, SWARM)
    assert s.frame == config.FrameConfig("global_origin", None, "own_origin", 5000.0)
    a, b = s.frame.build(), s.frame.build()
    assert a is not b and a.origin is None and not a.shared_local


def test_frame_table_with_an_origin(tmp_path: Path) -> None:
    text = SWARM.replace(
        "[graph]",
        '[frame]\nkind = "global_origin"\norigin = [47.397742, 8.545594, 488.0]\n'
        'vertical = "swarm"\nmax_origin_offset_m = 200\n\n[graph]',
    )
    f = _load(tmp_path, text).frame.build()
    assert f.origin == geodesy.Geodetic(47.397742, 8.545594, 488.0)
    assert (f.vertical, f.max_offset_m, f.origin_source) == ("swarm", 200.0, "configured")


@pytest.mark.parametrize(
    ("table", "field", "reason"),
    [
        ('kind = "mocap"', "frame.kind", "is not one of global_origin, shared_local"),
        ('kind = "shared_local"\norigin = [47.0, 8.0, 400.0]', "frame.origin", "no geodetic"),
        ("origin = [97.0, 8.0, 400.0]", "frame.origin", "out of range"),
        ("origin = [47.0, 8.0]", "frame.origin", "array of 3"),
        ('vertical = "up"', "frame.vertical", "own_origin, swarm"),
        ("max_origin_offset_m = 0", "frame.max_origin_offset_m", "positive"),
        ("radius = 3", "frame.radius", "unknown key"),
    ],
)
def test_bad_frame_field_is_one_line(tmp_path: Path, table: str, field: str, reason: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(SWARM.replace("[graph]", f"[frame]\n{table}\n\n[graph]"))
    with pytest.raises(ConfigError) as exc:
        swarmfile.load_swarm(p)
    msg = str(exc.value)
    assert "\n" not in msg and exc.value.field == field and reason in msg, msg


def test_hover_thrust_is_an_optional_override(tmp_path: Path) -> None:
    s = _load(tmp_path, SWARM)
    assert [v.hover_thrust for v in s.vehicles] == [0.5, 0.5, 0.5]
    s = _load(tmp_path, SWARM.replace("hover_thrust = 0.5\n", "", 2))
    assert [v.hover_thrust for v in s.vehicles] == [None, None, 0.5]
