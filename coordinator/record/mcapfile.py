"""The bus recording as an MCAP file: writing it incrementally, reading it back (also cut short).

Layout: one channel per Zenoh key (its topic is the key, e.g. ``formup/paper/vehicle/1/state``),
one ``jsonschema`` schema per message type (:mod:`coordinator.record.jsonform`), ``json``
messages whose ``log_time`` is the receive time (ns since the UNIX epoch). Chunks are zstd
compressed; :meth:`McapRecording.flush` closes the chunk in progress and writes it, so a killed
recorder leaves every message up to its last flush (``formup record`` flushes every 0.5 s).
:func:`read_messages` streams the records in file order and stops quietly at a cut tail, so it
reads a file whose writer died (the file then has no summary; Foxglove scans it, and
``mcap recover`` rewrites it whole).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from coordinator.record.jsonform import SCHEMAS, dumps

#: the MCAP profile field (free-form; no standard profile fits)
PROFILE = ""
LIBRARY = "formup"


class McapRecording:
    """An MCAP file being written (not thread-safe: one writer thread)."""

    def __init__(self, path: str | Path, chunk_size: int = 4 << 20) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open("wb")
        self._w = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._w.start(PROFILE, LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.messages = 0
        self.closed = False

    def _channel(self, topic: str, schema: str) -> int:
        ch = self._channels.get(topic)
        if ch is None:
            sid = self._schemas.get(schema)
            if sid is None:
                data = json.dumps(SCHEMAS[schema]).encode()
                sid = self._schemas[schema] = self._w.register_schema(schema, "jsonschema", data)
            ch = self._channels[topic] = self._w.register_channel(topic, "json", sid)
        return ch

    def add(self, topic: str, schema: str, obj: Any, t_ns: int) -> None:
        """One message of ``schema`` on ``topic`` received at ``t_ns`` (``obj``: its JSON
        object, or its JSON text as bytes)."""
        data = obj if isinstance(obj, bytes) else dumps(obj)
        self._w.add_message(self._channel(topic, schema), t_ns, data, t_ns, self.messages)
        self.messages += 1

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._w.add_metadata(name, data)

    def flush(self) -> None:
        """Write the chunk in progress to the file (the kernel's page cache)."""
        self._w.flush()

    def close(self) -> None:
        """Write the summary and close (idempotent)."""
        if self.closed:
            return
        self.closed = True
        self._w.finish()
        self._file.close()


@dataclass(frozen=True)
class Recorded:
    """One recorded message: receive time (ns, UNIX epoch), topic (the Zenoh key), schema name
    and its JSON object."""

    t_ns: int
    topic: str
    schema: str
    obj: Any


MAGIC = b"\x89MCAP0\r\n"


def read_messages(path: str | Path) -> Iterator[Recorded]:
    """Every message of the recording in file order (receive order); a cut tail ends it. A file
    that is not an MCAP raises :class:`~coordinator.errors.ConfigError` naming it."""
    from coordinator.errors import ConfigError

    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    with Path(path).open("rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            raise ConfigError(str(path), "<file>", "not an MCAP file (no MCAP magic at the start)")
        f.seek(0)
        records = StreamReader(f).records
        while True:
            try:
                r = next(records)
            except StopIteration:
                return
            except Exception:  # a record cut short by a killed writer: the end of the data
                return
            if isinstance(r, Schema):
                schemas[r.id] = r.name
            elif isinstance(r, Channel):
                channels[r.id] = (r.topic, schemas.get(r.schema_id, ""))
            elif isinstance(r, Message):
                topic, schema = channels[r.channel_id]
                yield Recorded(r.log_time, topic, schema, json.loads(r.data))


def find_recording(run: str | Path) -> Path:
    """The MCAP of a run: ``run`` itself if it is a file, else the one ``*.mcap`` in it."""
    from coordinator.errors import ConfigError

    p = Path(run)
    if p.is_file():
        return p
    if not p.is_dir():
        raise ConfigError(str(p), "<run>", "no such file or directory")
    found = sorted(p.glob("*.mcap"))
    if not found:
        raise ConfigError(str(p), "<run>", "no .mcap recording in this directory")
    return found[0]
