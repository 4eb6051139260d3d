"""Zenoh's configuration and its raw session: read a json5 file, apply the caller's overrides
(``mode``, ``listen.endpoints``, ``connect.endpoints``), open the session, and say in one line
why it could not be opened.

The overrides let tests and several processes on one host use free ports; a missing or malformed
file, or a bad override, is a :class:`~coordinator.errors.ConfigError` naming the file and field.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import zenoh

from coordinator.errors import ConfigError, FormupError

MODES = ("peer", "client", "router")


class BusOpenError(FormupError):
    """Zenoh could not open a session (a port in use, a router unreachable in client mode...)."""

    def __init__(self, path: str, reason: str) -> None:
        self.path = path
        self.reason = reason
        super().__init__(f"cannot open a Zenoh session from {path}: {reason}")


def load_config(
    path: str | Path,
    *,
    mode: str | None = None,
    listen: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
) -> zenoh.Config:
    """Read a json5 Zenoh configuration and apply overrides.

    ``mode`` replaces ``mode``; ``listen``/``connect`` replace ``listen.endpoints`` and
    ``connect.endpoints`` (``[]`` clears them). A missing or malformed file, or a bad override,
    raises ConfigError naming the file.
    """
    p = Path(path)
    if not p.is_file():
        raise ConfigError(str(p), "<file>", "no such file")
    try:
        config = zenoh.Config.from_file(str(p))
    except Exception as exc:  # zenoh.ZError: json5 syntax, unknown field, bad value
        raise ConfigError(str(p), "<file>", str(exc).splitlines()[0]) from None
    if mode is not None:
        if mode not in MODES:
            raise ConfigError(str(p), "mode", f"{mode!r} is not one of {', '.join(MODES)}")
        _insert(config, p, "mode", mode)
    if listen is not None:
        _insert(config, p, "listen/endpoints", list(listen))
    if connect is not None:
        _insert(config, p, "connect/endpoints", list(connect))
    return config


def _insert(config: zenoh.Config, path: Path, key: str, value: Any) -> None:
    try:
        config.insert_json5(key, json.dumps(value))
    except Exception as exc:
        raise ConfigError(str(path), key.replace("/", "."), str(exc).splitlines()[0]) from None


def open_session(
    config_path: str | Path,
    *,
    mode: str | None = None,
    listen: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
) -> zenoh.Session:
    """Open a raw Zenoh session from a json5 file with overrides (see :func:`load_config`)."""
    config = load_config(config_path, mode=mode, listen=listen, connect=connect)
    try:
        return zenoh.open(config)
    except Exception as exc:
        raise BusOpenError(str(config_path), str(exc).splitlines()[0]) from None
