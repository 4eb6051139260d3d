"""A checked reader over TOML tables, the leaf that the swarm schema and mission files share.

:func:`read_toml` reads a file; :class:`Table` reads the keys of one table, recording the dotted
field path (``graph.kind``, ``vehicle[1].connection``, ``step[2].reference.period_s``; array
indices 0-based). Every problem is a :class:`~coordinator.errors.ConfigError` ``(path, field,
reason)`` whose ``str`` is one line: the file, the field and what is wrong. :meth:`Table.done`
rejects leftover keys: an unknown key is an error, never a silent default.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

from coordinator.errors import ConfigError

_REQUIRED = object()


def _type_name(v: object) -> str:
    return {bool: "a boolean", str: "a string", int: "an integer", float: "a number"}.get(
        type(v), "a table" if isinstance(v, dict) else "an array" if isinstance(v, list) else "?"
    )


class Table:
    """Reads keys from one table, recording the field path; :meth:`done` rejects leftovers.

    (:meth:`bool`, :meth:`int` and :meth:`str` come last: their names would shadow the
    builtins in the annotations of the methods after them.)"""

    def __init__(self, data: Any, path: str, prefix: str = "") -> None:
        self.path = path
        self.prefix = prefix
        if not isinstance(data, dict):
            raise self.error("", f"expected a table, got {_type_name(data)}")
        self.data: dict[str, Any] = data
        self.used: set[str] = set()

    def name(self, key: str) -> str:
        if not key:
            return self.prefix or "(top level)"
        return f"{self.prefix}.{key}" if self.prefix else key

    def error(self, key: str, reason: str) -> ConfigError:
        return ConfigError(self.path, self.name(key), reason)

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: Any = _REQUIRED) -> Any:
        self.used.add(key)
        if key not in self.data:
            if default is _REQUIRED:
                raise self.error(key, "required key is missing")
            return default
        return self.data[key]

    def num(
        self,
        key: str,
        default: Any = _REQUIRED,
        *,
        positive: bool = False,
        min_value: float | None = None,
        max_value: float | None = None,
    ) -> float:
        v = self.raw(key, default)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise self.error(key, f"expected a finite number, got {_type_name(v)} {v!r}")
        v = float(v)
        if positive and not v > 0:
            raise self.error(key, f"must be positive, got {v:g}")
        if min_value is not None and v < min_value:
            raise self.error(key, f"must be >= {min_value:g}, got {v:g}")
        if max_value is not None and v > max_value:
            raise self.error(key, f"must be <= {max_value:g}, got {v:g}")
        return v

    def vec(self, key: str, n: int, default: Any = _REQUIRED) -> tuple[float, ...]:
        v = self.raw(key, default)
        if (
            not isinstance(v, list | tuple)
            or len(v) != n
            or not all(
                isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
                for x in v
            )
        ):
            raise self.error(key, f"expected an array of {n} finite numbers, got {v!r}")
        return tuple(float(x) for x in v)

    def table(self, key: str, default: Any = _REQUIRED) -> Table:
        v = self.raw(key, default)
        return Table(v, self.path, self.name(key))

    def tables(self, key: str) -> list[Table]:
        v = self.raw(key, [])
        if not isinstance(v, list) or not all(isinstance(x, dict) for x in v):
            raise self.error(key, f"expected an array of tables ([[{key}]]), got {_type_name(v)}")
        return [Table(x, self.path, f"{self.name(key)}[{k}]") for k, x in enumerate(v)]

    def done(self) -> None:
        extra = sorted(set(self.data) - self.used)
        if extra:
            known = ", ".join(sorted(self.used)) or "none"
            raise self.error(extra[0], f"unknown key (known keys here: {known})")

    def bool(self, key: str, default: Any = _REQUIRED) -> bool:
        v = self.raw(key, default)
        if not isinstance(v, bool):
            raise self.error(key, f"expected true or false, got {_type_name(v)} {v!r}")
        return v

    def int(self, key: str, default: Any = _REQUIRED, *, min_value: int | None = None) -> int:
        v = self.raw(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(key, f"expected an integer, got {_type_name(v)} {v!r}")
        if min_value is not None and v < min_value:
            raise self.error(key, f"must be >= {min_value}, got {v}")
        return v

    def str(self, key: str, default: Any = _REQUIRED, choices: tuple[str, ...] = ()) -> str:
        v = self.raw(key, default)
        if not isinstance(v, str):
            raise self.error(key, f"expected a string, got {_type_name(v)} {v!r}")
        if choices and v not in choices:
            raise self.error(key, f"{v!r} is not one of {', '.join(choices)}")
        return v


def read_toml(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(str(path), "(file)", "no such file") from None
    except OSError as exc:
        raise ConfigError(str(path), "(file)", f"cannot read: {exc.strerror or exc}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(path), "(syntax)", f"invalid TOML: {exc}") from None
