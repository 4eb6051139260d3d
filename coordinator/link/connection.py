"""Parse pymavlink-style connection strings into a typed :class:`ConnectionSpec`.

Accepted forms (the ones ``mavutil.mavlink_connection`` accepts for the links we use)::

    udpin:HOST:PORT        listen on HOST:PORT, answer the address that spoke last (``udp:`` too)
    udpout:HOST:PORT       send to HOST:PORT from one fixed ephemeral socket, read replies on it
    tcp:HOST:PORT          connect to a TCP server (ArduPilot SITL: 5760 + 10 i)
    serial:/dev/ttyX:BAUD  a serial device (``serial:/dev/ttyX`` uses the default baud)
    /dev/ttyUSB0,57600     mavutil's device form (also ``/dev/ttyUSB0:57600``, ``/dev/ttyUSB0``)

A malformed string raises :class:`coordinator.errors.ConfigError` whose ``field`` is the field
name given by the caller (``"connection"`` by default).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from coordinator.errors import ConfigError

LinkKind = Literal["udpin", "udpout", "tcp", "serial"]

DEFAULT_BAUD = 57600
_BAUDS = frozenset(
    (1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000,
     921600, 1000000, 1152000, 1500000, 2000000, 3000000)
)  # fmt: skip


@dataclass(frozen=True)
class ConnectionSpec:
    """One link: ``kind`` with ``host``/``port`` (UDP, TCP) or ``device``/``baud`` (serial)."""

    kind: LinkKind
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"serial:{self.device}:{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


def _host_port(text: str, rest: str, path: str, field: str, allow_port0: bool) -> tuple[str, int]:
    host, sep, port_s = rest.rpartition(":")
    if not sep or not host:
        raise ConfigError(path, field, f"{text!r}: expected HOST:PORT")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    try:
        port = int(port_s)
    except ValueError:
        raise ConfigError(path, field, f"{text!r}: port {port_s!r} is not an integer") from None
    if not (0 if allow_port0 else 1) <= port <= 65535:
        raise ConfigError(path, field, f"{text!r}: port {port} out of range")
    return host, port


def _serial(text: str, rest: str, path: str, field: str) -> ConnectionSpec:
    device, baud_s = rest, ""
    for sep in (",", ":"):
        if sep in rest:
            device, _, baud_s = rest.rpartition(sep)
            break
    if not device.startswith("/") and not device.upper().startswith("COM"):
        raise ConfigError(path, field, f"{text!r}: serial device must be a path like /dev/ttyUSB0")
    if not baud_s:
        return ConnectionSpec(kind="serial", device=device, baud=DEFAULT_BAUD)
    try:
        baud = int(baud_s)
    except ValueError:
        raise ConfigError(path, field, f"{text!r}: baud {baud_s!r} is not an integer") from None
    if baud not in _BAUDS:
        raise ConfigError(path, field, f"{text!r}: unsupported baud {baud}")
    return ConnectionSpec(kind="serial", device=device, baud=baud)


def parse_connection(text: str, path: str = "<input>", field: str = "connection") -> ConnectionSpec:
    """Parse one connection string (see the module docstring); ``ConfigError`` when malformed.

    ``udpin`` accepts port 0 (bind any free port, for tests); the others need 1..65535.
    """
    s = text.strip()
    if not s:
        raise ConfigError(path, field, "empty connection string")
    if s.startswith("/") or s.upper().startswith("COM"):
        return _serial(text, s, path, field)
    scheme, sep, rest = s.partition(":")
    scheme = scheme.lower()
    if not sep:
        raise ConfigError(path, field, f"{text!r}: expected udpin:, udpout:, tcp: or serial:")
    if scheme in ("udpin", "udp"):
        host, port = _host_port(text, rest, path, field, allow_port0=True)
        return ConnectionSpec(kind="udpin", host=host, port=port)
    if scheme == "udpout":
        host, port = _host_port(text, rest, path, field, allow_port0=False)
        return ConnectionSpec(kind="udpout", host=host, port=port)
    if scheme == "tcp":
        host, port = _host_port(text, rest, path, field, allow_port0=False)
        return ConnectionSpec(kind="tcp", host=host, port=port)
    if scheme == "serial":
        return _serial(text, rest, path, field)
    raise ConfigError(path, field, f"{text!r}: unknown scheme {scheme!r}")
