"""Swarm and mission files: the shipped ones load; every bad field is one line naming it."""

from __future__ import annotations

from pathlib import Path

import pytest

from coordinator import swarmfile
from coordinator.errors import ConfigError
from coordinator.mission import file as mission_file

ROOT = Path(__file__).resolve().parents[1]
SWARM = (ROOT / "configs/swarms/paper-triangle.toml").read_text()


def test_shipped_files_load() -> None:
    m = mission_file.load_mission(ROOT / "configs/missions/paper.toml")
    assert m.swarm.n == 3 and m.swarm.graph.kind == "directed_cycle"
    assert [s.kind for s in m.steps] == ["track", "track", "hold", "track", "track"]
    assert [p[0] for p in m.phases()][:3] == ["1 form", "2 track ramp", "3 hold"]
    assert all(dp < 1e-12 and dv < 1e-12 for _, dp, dv in m.reference.jumps())
    assert m.swarm.build_graph().neighbours == ((1,), (2,), (0,))  # 1<-2, 2<-3, 3<-1
    d = mission_file.load_default_mission()
    assert d.duration_s == m.duration_s and d.swarm.vehicles == m.swarm.vehicles
    for name in ("paper-chain", "ten-random"):
        assert swarmfile.load_swarm(ROOT / f"configs/swarms/{name}.toml").n in (3, 10)


#: the package's copies of configs/ (what an install without the repository flies), each the
#: same text as its source but for the mission's relative swarm path
PACKAGED = {
    "paper.toml": "configs/missions/paper.toml",
    "paper-triangle.toml": "configs/swarms/paper-triangle.toml",
    "loopback.json5": "configs/zenoh/loopback.json5",
}


@pytest.mark.parametrize("name", sorted(PACKAGED))
def test_the_packaged_data_is_configs(name: str) -> None:
    packaged = (ROOT / "coordinator/data" / name).read_text().splitlines()
    source = (ROOT / PACKAGED[name]).read_text().splitlines()
    if name == "paper.toml":
        moved = 'swarm = "../swarms/paper-triangle.toml"'
        assert source.count(moved) == 1 and packaged.count('swarm = "paper-triangle.toml"') == 1
        source = [line if line != moved else 'swarm = "paper-triangle.toml"' for line in source]
    assert packaged == source, f"coordinator/data/{name} differs from {PACKAGED[name]}"
    data = (ROOT / "coordinator/data").iterdir()
    assert sorted(p.name for p in data if p.suffix in (".toml", ".json5")) == [
        "loopback.json5",
        "paper-triangle.toml",
        "paper.toml",
    ]


def test_time_base_defaults_to_wall_and_reads_vehicle(tmp_path: Path) -> None:
    assert swarmfile.load_swarm(ROOT / "configs/swarms/paper-triangle.toml").time_base == "wall"
    p = tmp_path / "s.toml"
    p.write_text(SWARM.replace("rate_hz = 50 ", 'rate_hz = 50\ntime_base = "vehicle" ', 1))
    assert swarmfile.load_swarm(p).time_base == "vehicle"


def _swarm_error(tmp_path: Path, text: str) -> ConfigError:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as exc:
        swarmfile.load_swarm(p)
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith(f"{p}: {exc.value.field}: ")
    return exc.value


@pytest.mark.parametrize(
    ("old", "new", "field", "reason"),
    [
        ("rate_hz = 50 ", "rate_hz = 50\nspeed = 3 ", "speed", "unknown key"),
        ("rate_hz = 50 ", 'rate_hz = 50\ntime_base = "gps" ', "time_base", "not one of"),
        ('name = "paper-triangle"', "", "name", "required key is missing"),
        ("altitude_m = 2.0", 'altitude_m = "high"', "altitude_m", "expected a finite number"),
        ("altitude_m = 2.0", "altitude_m = -1.0", "altitude_m", "must be positive"),
        ('kind = "directed_cycle"', 'kind = "ring"', "graph.kind", "not one of"),
        ("leader = 1", "leader = 7", "graph.leader", "does not exist"),
        (
            'kind = "directed_cycle"',
            'kind = "chain"\nedges = [[1, 2]]',
            "graph.edges",
            "only allowed",
        ),
        ('shape = "triangle"', 'shape = "blob"', "formation.shape", "not one of"),
        ('kind = "A"  ', 'kind = "C"  ', "law.kind", "not one of"),
        ("k_pos = 3.9", "k_pos = 40.0", "law.a.k_vel", "condition (8)"),
        ("gamma = 1.5", "gamma = 1.5\ngain = 2", "law.b.gain", "unknown key"),
        ("id = 2", "id = 5", "vehicle[1].id", "expected 2"),
        (
            'system_id = 3\nconnection = "udpin:127.0.0.1:14542"',
            'system_id = 2\nconnection = "udpin:127.0.0.1:14541"',
            "vehicle[2].system_id",
            "vehicles 2 and 3 both have system_id 2 on connection 'udpin:127.0.0.1:14541'",
        ),
        ("system_id = 3", "system_id = 256", "vehicle[2].system_id", "1..255"),
        ("system_id = 3", "system_id = 0", "vehicle[2].system_id", ">= 1"),
        (
            'connection = "udpin:127.0.0.1:14542"',
            'connection = "udp:127.0.0.1:14541"',
            "vehicle[2].connection",
            "one socket per vehicle",
        ),
        (
            'connection = "udpin:127.0.0.1:14541"',
            'connection = "serial"',
            "vehicle[1].connection",
            "pymavlink",
        ),
        ('autopilot = "auto"', 'autopilot = "betaflight"', "vehicle[0].autopilot", "not one of"),
        (
            "initial_pos_ned_m = [0.0, 0.1, 0.0]",
            "initial_pos_ned_m = [0.0, 0.1]",
            "vehicle[0].initial_pos_ned_m",
            "array of 3",
        ),
        ("hover_thrust = 0.5", "hover_thrust = 1.5", "vehicle[0].hover_thrust", "<= 1"),
        (
            "hover_thrust = 0.5",
            'velocity_source = "gps"',
            "vehicle[0].velocity_source",
            "'gps' is not one of auto, autopilot, position",
        ),
        (
            "[formation]",
            '[zenoh]\nconfig = "nope.json5"\n\n[formation]',
            "zenoh.config",
            "no such file",
        ),
    ],
)
def test_bad_swarm_field(tmp_path: Path, old: str, new: str, field: str, reason: str) -> None:
    assert old in SWARM, old
    err = _swarm_error(tmp_path, SWARM.replace(old, new, 1))
    assert err.field == field
    assert reason in err.reason


def test_graph_problems_become_config_errors(tmp_path: Path) -> None:
    text = SWARM.replace('kind = "directed_cycle"', 'kind = "edges"\nedges = [[2, 1]]')
    err = _swarm_error(tmp_path, text)  # vehicle 3 hears nobody: not reached from the leader
    assert err.field == "graph" and "not reached" in err.reason


def test_toml_syntax_error_is_one_line(tmp_path: Path) -> None:
    err = _swarm_error(tmp_path, SWARM.replace("altitude_m = 2.0", "altitude_m = = 2"))
    assert err.field == "(syntax)" and "invalid TOML" in err.reason


def _mission_error(tmp_path: Path, body: str) -> ConfigError:
    (tmp_path / "s.toml").write_text(SWARM)
    p = tmp_path / "m.toml"
    p.write_text('name = "m"\nswarm = "s.toml"\n' + body)
    with pytest.raises(ConfigError) as exc:
        mission_file.load_mission(p)
    assert str(exc.value).startswith(f"{p}: {exc.value.field}: ")
    return exc.value


@pytest.mark.parametrize(
    ("body", "field", "reason"),
    [
        ('[[step]]\nkind = "fly"\nduration_s = 1', "step[0] (fly).kind", "not one of"),
        ('[[step]]\nkind = "hold"', "step[0] (hold).duration_s", "missing"),
        (
            '[[step]]\nkind = "hold"\nduration_s = 1\nspeed = 2',
            "step[0] (hold).speed",
            "unknown key",
        ),
        (
            '[[step]]\nkind = "track"\nduration_s = 5\n[step.reference]\nkind = "sinusoid"\n'
            "amplitude_m = [1, 0]",
            "step[0] (track).reference.period_s",
            "missing",
        ),
        (
            '[[step]]\nkind = "track"\nduration_s = 5\n[step.reference]\nkind = "zigzag"',
            "step[0] (track).reference.kind",
            "not one of",
        ),
        (
            '[overrides]\nlaw = "Z"\n[[step]]\nkind = "hold"\nduration_s = 1',
            "overrides.law",
            "not one of",
        ),
        ("", "step", "at least one"),
    ],
)
def test_bad_mission_field(tmp_path: Path, body: str, field: str, reason: str) -> None:
    err = _mission_error(tmp_path, body)
    assert err.field == field and reason in err.reason


def test_missing_swarm_file(tmp_path: Path) -> None:
    p = tmp_path / "m.toml"
    p.write_text('name = "m"\nswarm = "absent.toml"\n[[step]]\nkind = "hold"\nduration_s = 1\n')
    with pytest.raises(ConfigError, match=r"m.toml: swarm: no such swarm file"):
        mission_file.load_mission(p)


def test_override_and_ramp_default_start(tmp_path: Path) -> None:
    (tmp_path / "s.toml").write_text(SWARM)
    p = tmp_path / "m.toml"
    p.write_text(
        'name = "m"\nswarm = "s.toml"\n[overrides]\nlaw = "B"\n'
        '[[step]]\nkind = "form"\nduration_s = 2\ncentroid_m = [1, 2]\n'
        '[[step]]\nkind = "track"\nduration_s = 4\n[step.reference]\nkind = "ramp"\n'
        "end_m = [3, 2]\n"
    )
    m = mission_file.load_mission(p)
    assert m.swarm.law.kind == "B"
    assert list(m.reference.sample(2.0).pos_m) == [1.0, 2.0]
    assert list(m.reference.sample(6.0).pos_m) == [3.0, 2.0]


# ---------------------------------------------------------------------------------------------
# more than 254 vehicles: a vehicle is its (connection, system_id) pair (issue #4)


def _big_swarm(n: int, connection: str = "udpin:127.0.0.1:{port}") -> str:
    lines = ['name = "big"', "altitude_m = 2.0", "[graph]", 'kind = "directed_cycle"']
    lines += ["[formation]", 'shape = "grid"', "size_m = 2.0"]
    for k in range(n):
        lines += [
            "[[vehicle]]",
            f"id = {k + 1}",
            f"system_id = {1 + k % 254}",
            f'connection = "{connection.format(port=20000 + k)}"',
            f"initial_pos_ned_m = [{k // 20 * 2.0}, {k % 20 * 2.0}, 0.0]",
        ]
    return "\n".join(lines) + "\n"


def test_300_vehicles_with_wrapping_system_ids_on_their_own_ports_parse(tmp_path: Path) -> None:
    p = tmp_path / "big.toml"
    p.write_text(_big_swarm(300))
    swarm = swarmfile.load_swarm(p)
    assert swarm.n == 300
    sysids = [v.system_id for v in swarm.vehicles]
    assert min(sysids) == 1 and max(sysids) == 254 and len(set(sysids)) == 254
    assert sysids[254] == sysids[0] == 1 and sysids[299] == 46
    pairs = {(v.connection, v.system_id) for v in swarm.vehicles}
    assert len(pairs) == 300
    assert swarm.vehicles[299].connection == "udpin:127.0.0.1:20299"


def test_same_connection_and_system_id_twice_is_one_line_naming_both(tmp_path: Path) -> None:
    text = _big_swarm(300).replace(
        'connection = "udpin:127.0.0.1:20299"', 'connection = "udpin:127.0.0.1:20045"'
    )  # vehicle 300 (system id 46) on vehicle 46's link (system id 46)
    err = _swarm_error(tmp_path, text)
    assert str(err) == (
        f"{tmp_path / 'bad.toml'}: vehicle[299].system_id: vehicles 46 and 300 both have "
        "system_id 46 on connection 'udpin:127.0.0.1:20045': a link tells its vehicles apart "
        "by system id"
    )


def test_a_vehicle_with_the_coordinators_own_system_id_is_refused(tmp_path: Path) -> None:
    text = _big_swarm(3).replace("system_id = 2", "system_id = 255")
    err = _swarm_error(tmp_path, text)
    assert str(err) == (
        f"{tmp_path / 'bad.toml'}: vehicle[1].system_id: 255 is the coordinator's own system id "
        "(gcs_system_id; MAVLink keeps 255 for ground stations): the vehicle's messages and ours "
        "could not be told apart"
    )
    # with another gcs_system_id the vehicle may be 255, and the links use that id
    ok = tmp_path / "ok.toml"
    ok.write_text("gcs_system_id = 250\n" + text)
    swarm = swarmfile.load_swarm(ok)
    assert swarm.gcs_system_id == 250 and swarm.vehicles[1].system_id == 255
    bad = _swarm_error(tmp_path, "gcs_system_id = 256\n" + _big_swarm(3))
    assert "gcs_system_id: must be in 1..255" in str(bad)


@pytest.mark.parametrize(
    ("first", "second", "refused"),
    [
        ("udpin:127.0.0.1:14541", "udpin:127.0.0.1:14541", True),
        ("udpin:127.0.0.1:14541", "UDP:127.0.0.1:14541", True),
        ("udpin:0.0.0.0:14541", "udpin:127.0.0.1:14541", True),
        ("udpin:127.0.0.1:14541", "udpin:127.0.0.2:14541", False),
        ("udpin:127.0.0.1:0", "udpin:127.0.0.1:0", False),  # each binds its own free port
        ("tcp:127.0.0.1:5760", "tcp:127.0.0.1:5760", False),  # a router: two system ids
        ("udpout:127.0.0.1:14541", "udpout:127.0.0.1:14541", False),
    ],
)
def test_two_vehicles_cannot_listen_on_one_udp_address(
    tmp_path: Path, first: str, second: str, refused: bool
) -> None:
    text = SWARM.replace('"udpin:127.0.0.1:14541"', f'"{first}"').replace(
        '"udpin:127.0.0.1:14542"', f'"{second}"'
    )  # vehicles 2 and 3, system ids 2 and 3
    if not refused:
        p = tmp_path / "ok.toml"
        p.write_text(text)
        swarm = swarmfile.load_swarm(p)
        assert [v.connection for v in swarm.vehicles[1:]] == [first, second]
        return
    err = _swarm_error(tmp_path, text)
    assert err.field == "vehicle[2].connection"
    assert err.reason.startswith(f"vehicles 2 ({first!r}) and 3 ({second!r}) listen on the same")
    assert "the coordinator opens one socket per vehicle" in err.reason
