"""Every key expression comes from coordinator.bus.keys, with validated names and ids."""

from __future__ import annotations

import pytest

from coordinator.bus.keys import (
    MAX_SYSID,
    MAX_VEHICLES,
    KeyNameError,
    SwarmKeys,
    link_vehicle_id,
    swarm_name,
    vehicle_id,
)
from coordinator.errors import FormupError


def test_keyspace_matches_the_design() -> None:
    k = SwarmKeys("paper")
    assert k.root == "formup/paper"
    assert k.state(2) == "formup/paper/vehicle/2/state"
    assert k.setpoint("udp14540-1") == "formup/paper/vehicle/udp14540-1/setpoint"
    assert k.status(3) == "formup/paper/vehicle/3/status"
    assert k.alive(1) == "formup/paper/alive/1"
    assert k.mission_command == "formup/paper/mission/command"
    assert k.mission_event == "formup/paper/mission/event"
    assert k.metrics == "formup/paper/metrics"
    assert k.snapshot == "formup/paper/snapshot"
    assert k.all_states == "formup/paper/vehicle/*/state"
    assert k.all_setpoints == "formup/paper/vehicle/*/setpoint"
    assert k.all_status == "formup/paper/vehicle/*/status"
    assert k.all_alive == "formup/paper/alive/*"


def test_int_and_digit_string_ids_have_one_canonical_form() -> None:
    assert vehicle_id(2) == vehicle_id("2") == vehicle_id("002") == "2"
    assert vehicle_id(MAX_SYSID) == "254"
    assert SwarmKeys("s").state(7) == SwarmKeys("s").state("7")


def test_numeric_ids_are_vehicle_numbers_up_to_65535_not_system_ids() -> None:
    # vehicle number 300 of a 300-vehicle swarm (its system id wraps to 45): id "300"
    assert MAX_VEHICLES == 65535
    assert vehicle_id(300) == vehicle_id("300") == vehicle_id("0300") == "300"
    assert vehicle_id(255) == "255" and vehicle_id(MAX_VEHICLES) == "65535"
    assert SwarmKeys("big").state(300) == "formup/big/vehicle/300/state"
    assert SwarmKeys("big").parse_alive("formup/big/alive/65535") == "65535"
    ids = {vehicle_id(k) for k in range(1, 1001)}
    assert len(ids) == 1000


@pytest.mark.parametrize(
    "bad", [0, MAX_VEHICLES + 1, 10**6, -1, True, 2.0, None, "0", "65536", "9" * 64, "9" * 5000]
)
def test_out_of_range_or_wrong_type_ids_are_rejected(bad: object) -> None:
    with pytest.raises(KeyNameError) as info:
        vehicle_id(bad)  # type: ignore[arg-type]
    assert isinstance(info.value, FormupError)
    assert info.value.what == "vehicle id"


def test_above_254_vehicles_are_named_by_link_and_system_id() -> None:
    ids = {link_vehicle_id(f"udp{14540 + link}", sysid) for link in range(3) for sysid in (1, 254)}
    assert len(ids) == 6
    assert link_vehicle_id("udp14540", 1) == "udp14540-1"
    assert vehicle_id("udp14540-1") == "udp14540-1"
    with pytest.raises(KeyNameError):
        link_vehicle_id("udp14540", 255)
    with pytest.raises(KeyNameError):
        link_vehicle_id("udp/14540", 1)


@pytest.mark.parametrize(
    "bad", ["", "a/b", "*", "**", "a*", "$x", "a?b", "a#b", "a b", "-lead", ".", "é", "x" * 64]
)
def test_names_that_are_not_one_plain_key_chunk_are_rejected(bad: str) -> None:
    with pytest.raises(KeyNameError):
        swarm_name(bad)
    with pytest.raises(KeyNameError):
        vehicle_id(bad)
    with pytest.raises(KeyNameError):
        SwarmKeys(bad)


def test_longest_accepted_name_is_63_characters() -> None:
    assert swarm_name("s" * 63) == "s" * 63
    assert vehicle_id("v" * 63) == "v" * 63


def test_parse_inverts_build() -> None:
    k = SwarmKeys("chain-5")
    for vid in (1, "udp14541-3"):
        for topic, build in (("state", k.state), ("setpoint", k.setpoint), ("status", k.status)):
            assert k.parse_vehicle(build(vid)) == (vehicle_id(vid), topic)
        assert k.parse_alive(k.alive(vid)) == vehicle_id(vid)
    for bad in (
        "formup/other/vehicle/1/state",
        "formup/chain-5/vehicle/1/odometry",
        "formup/chain-5/vehicle/1",
        "formup/chain-5/vehicle/0/state",
        "formup/chain-5/vehicle/65536/state",
        "formup/chain-5/metrics",
    ):
        with pytest.raises(KeyNameError):
            k.parse_vehicle(bad)
    with pytest.raises(KeyNameError):
        k.parse_alive("formup/other/alive/1")
