"""Connection strings parse into typed specs; malformed ones raise ConfigError."""

from __future__ import annotations

import pytest

from coordinator.errors import ConfigError
from coordinator.link.connection import ConnectionSpec, parse_connection


@pytest.mark.parametrize(
    ("text", "spec"),
    [
        ("udpin:0.0.0.0:14540", ConnectionSpec("udpin", "0.0.0.0", 14540)),
        ("udp:127.0.0.1:14550", ConnectionSpec("udpin", "127.0.0.1", 14550)),
        ("udpin:127.0.0.1:0", ConnectionSpec("udpin", "127.0.0.1", 0)),
        ("udpout:127.0.0.1:14580", ConnectionSpec("udpout", "127.0.0.1", 14580)),
        ("tcp:127.0.0.1:5760", ConnectionSpec("tcp", "127.0.0.1", 5760)),
        ("TCP:localhost:5770", ConnectionSpec("tcp", "localhost", 5770)),
        ("udpin:[::1]:14540", ConnectionSpec("udpin", "::1", 14540)),
        (
            "serial:/dev/ttyACM0:115200",
            ConnectionSpec("serial", device="/dev/ttyACM0", baud=115200),
        ),
        ("serial:/dev/ttyS1", ConnectionSpec("serial", device="/dev/ttyS1", baud=57600)),
        ("/dev/ttyUSB0,57600", ConnectionSpec("serial", device="/dev/ttyUSB0", baud=57600)),
        ("/dev/ttyUSB0:921600", ConnectionSpec("serial", device="/dev/ttyUSB0", baud=921600)),
        ("/dev/ttyUSB0", ConnectionSpec("serial", device="/dev/ttyUSB0", baud=57600)),
    ],
)
def test_valid_strings_parse_to_specs(text: str, spec: ConnectionSpec) -> None:
    assert parse_connection(text) == spec


@pytest.mark.parametrize(
    "text",
    [
        "",
        "udpin:14540",
        "udpout:127.0.0.1:0",
        "tcp:127.0.0.1:70000",
        "tcp:127.0.0.1:port",
        "zmq:127.0.0.1:5555",
        "127.0.0.1:14550",
        "serial:ttyUSB0:57600",
        "/dev/ttyUSB0,12345",
        "/dev/ttyUSB0,fast",
    ],
)
def test_malformed_strings_raise_config_error_naming_the_field(text: str) -> None:
    with pytest.raises(ConfigError) as e:
        parse_connection(text, path="fleet.toml", field="vehicles[3].connection")
    assert e.value.path == "fleet.toml"
    assert e.value.field == "vehicles[3].connection"


def test_spec_string_round_trips() -> None:
    for text in ("udpin:0.0.0.0:14540", "tcp:127.0.0.1:5760", "serial:/dev/ttyUSB0:57600"):
        assert str(parse_connection(text)) == text
        assert parse_connection(str(parse_connection(text))) == parse_connection(text)
