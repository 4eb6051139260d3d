"""Mission files (``configs/missions/*.toml``): one ``[[step]]`` table per step, validated whole
before anything flies.

::

    name = "reshape"
    swarm = "../swarms/paper-triangle.toml"   # relative to this file
    [overrides]                                # optional
    law = "B"
    [[step]]
    kind = "takeoff"                           # arm | takeoff | form | topology | law | leader |
    altitude_m = 2.0                           # hold | move | track | wait | land | disarm
    [[step]]
    kind = "form"
    shape = "line"
    size_m = 1.0
    transition_s = 5.0
    [[step]]
    kind = "track"
    duration_s = 10
    [step.reference]
    kind = "ramp"
    end_m = [3.0, 0.0]

A step table holds ``kind``, optional ``label`` and the fields of its command
(:mod:`coordinator.mission.steps`); ``topology`` and ``law`` give theirs as ``graph`` /
``law`` would clash with ``kind``: ``kind = "topology"`` + ``graph = "chain"`` and
``kind = "law"`` + ``law = "B"`` + ``[step.gains]``.

The paper's form step keeps its meaning: ``kind = "form"`` with ``duration_s`` (and optional
``centroid_m``, default [0, 0], and optional ``shape``/``size_m``/``rotation_deg``) holds the
formation (the swarm's, or the one given) with the centroid reference at ``centroid_m`` for
``duration_s``: it becomes a :class:`~coordinator.mission.steps.Form` when a shape is given, then a
``Track`` of a constant reference labelled ``form``. In a file ``hold`` needs its ``duration_s``.

Every problem is one :class:`~coordinator.errors.ConfigError` line
``FILE: step[K] (KIND).FIELD: reason`` (K 0-based): unknown step kinds, missing, unknown,
mistyped or out-of-range fields, a formation the graph cannot hold, an altitude outside the
swarm's fence, a vehicle id that does not exist, bad gains, a reference leaving the fence.
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from coordinator.config import LAW_KINDS, SwarmConfig
from coordinator.errors import ConfigError
from coordinator.law import reference as ref_mod
from coordinator.mission import steps as st
from coordinator.swarmfile import check_swarm, load_swarm, parse_swarm
from coordinator.tomlread import Table, read_toml


@dataclass(frozen=True)
class MissionConfig:
    """A validated mission file, with its swarm loaded (and overrides applied).

    ``steps`` are :mod:`coordinator.mission.steps` steps (``step_origin[i]``: the index of the
    ``[[step]]`` table step i came from); ``reference`` and ``phase_list`` are the nominal
    schedule (:func:`nominal_timeline`: untimed steps take no time).
    """

    path: str
    name: str
    swarm: SwarmConfig
    steps: tuple[st.Step, ...]
    reference: ref_mod.Reference = field(repr=False)
    phase_list: tuple[tuple[str, float, float], ...] = ()
    step_origin: tuple[int, ...] = ()

    @property
    def duration_s(self) -> float:
        return float(self.phase_list[-1][2]) if self.phase_list else 0.0

    def phases(self) -> list[tuple[str, float, float]]:
        """``(label, t_start_s, t_end_s)`` of each timed step, e.g. ``("2 track ramp", 20, 30)``."""
        return list(self.phase_list)


#: the kinds a file's step table may have
FILE_KINDS = tuple(st.COMMANDS)


def _step_tables(
    k: int, t: Table, swarm: SwarmConfig
) -> tuple[str, list[tuple[str, dict[str, Any]]]]:
    """``(kind, [(command, args), ...])`` of one step table (the paper's form gives two)."""
    kind = t.str("kind")
    cls = st.COMMANDS.get(kind)
    if cls is None:
        raise ConfigError(
            t.path,
            f"step[{k}] ({kind}).kind",
            f"unknown step {kind!r}: not one of {', '.join(FILE_KINDS)}",
        )
    return kind, cls.file_commands(f"step[{k}] ({kind})", t, swarm)


def parse_steps(
    tables: list[Table], swarm: SwarmConfig, path: str
) -> tuple[tuple[st.Step, ...], tuple[int, ...]]:
    """Checked steps of the ``[[step]]`` tables, and the table index each came from.

    Each step is checked against the swarm as it is when the step starts (earlier steps' graph,
    leader, law and formation changes applied), with the nominal reference point.
    """
    out: list[st.Step] = []
    origin: list[int] = []
    point = np.zeros(2)
    slots = np.asarray(swarm.build_formation().slots_m)
    for k, t in enumerate(tables):
        kind, commands = _step_tables(k, t, swarm)
        for command, args in commands:
            where = f"step[{k}] ({kind})"
            try:
                step = st.from_command(command, args)
                step.check(st.Situation(swarm, None, point, slots))
            except st.StepError as exc:
                fld = st.COMMANDS[kind].file_field(exc.field)
                raise ConfigError(path, f"{where}.{fld}" if fld else where, exc.reason) from None
            swarm = step.apply(swarm)
            if isinstance(step, st.Form):
                slots = np.asarray(step.formation(swarm.n).slots_m)
            point = step.end_point(point)
            out.append(step)
            origin.append(k)
    return tuple(out), tuple(origin)


def nominal_timeline(
    steps: tuple[st.Step, ...],
) -> tuple[ref_mod.Reference, tuple[tuple[str, float, float], ...]]:
    """The centroid reference and the phases ``(label, t0, t1)`` if every untimed step (takeoff,
    wait, land, an indefinite hold) took no time: the schedule of a mission made of timed steps.

    Phase labels are ``"<n> <describe(step)>"``, n counting the phases from 1."""
    segments: list[tuple[float, ref_mod.Reference]] = []
    phases: list[tuple[str, float, float]] = []
    point = np.zeros(2)
    t = 0.0
    for step in steps:
        d = step.duration()
        if d:
            ref = step.reference_from(point)
            assert ref is not None
            segments.append((d, ref))
            phases.append((f"{len(phases) + 1} {step.describe()}", t, t + d))
            t += d
        point = step.end_point(point)
    reference: ref_mod.Reference = (
        ref_mod.Piecewise(segments) if segments else ref_mod.Constant(point)
    )
    return reference, tuple(phases)


def parse_mission(
    data: Mapping[str, Any],
    path: str,
    base_dir: Path | None = None,
    swarm_loader: Callable[[str], SwarmConfig] | None = None,
) -> MissionConfig:
    """Validate a parsed mission table; the swarm file is loaded relative to ``base_dir``."""
    top = Table(dict(data), path)
    name = top.str("name")
    swarm_rel = top.str("swarm")
    if swarm_loader is not None:
        swarm = swarm_loader(swarm_rel)
    else:
        swarm_path = (base_dir or Path(".")) / swarm_rel
        if not swarm_path.is_file():
            raise top.error("swarm", f"no such swarm file: {swarm_path}")
        swarm = load_swarm(swarm_path)
    if top.has("overrides"):
        ot = top.table("overrides")
        law = ot.str("law", swarm.law.kind, LAW_KINDS)
        ot.done()
        if law != swarm.law.kind:
            swarm = replace(swarm, law=replace(swarm.law, kind=law))
            try:
                check_swarm(swarm)
            except ConfigError as exc:
                raise ConfigError(path, "overrides.law", f"{exc.field}: {exc.reason}") from None
    tables = top.tables("step")
    if not tables:
        raise top.error("step", "at least one [[step]] table is required")
    steps, origin = parse_steps(tables, swarm, path)
    top.done()
    reference, phases = nominal_timeline(steps)
    return MissionConfig(path, name, swarm, steps, reference, phases, origin)


def load_mission(path: str | Path) -> MissionConfig:
    """Read and validate a mission file and the swarm file it names."""
    p = Path(path)
    return parse_mission(read_toml(p), str(p), p.parent)


def load_default_mission() -> MissionConfig:
    """The embedded paper mission (``coordinator/data/paper.toml`` and its swarm): what
    ``formup demo`` and ``formup simulate`` fly from an install without ``configs/``."""
    pkg = resources.files("coordinator.data")

    def swarm_loader(rel: str) -> SwarmConfig:
        data = tomllib.loads((pkg / rel).read_text(encoding="utf-8"))
        return parse_swarm(data, f"<formup>/data/{rel}", None)

    data = tomllib.loads((pkg / "paper.toml").read_text(encoding="utf-8"))
    return parse_mission(data, "<formup>/data/paper.toml", None, swarm_loader)


def load(path: str | Path) -> MissionConfig | SwarmConfig:
    """A mission file (has ``[[step]]``/``swarm``) or a swarm file, by its content."""
    p = Path(path)
    data = read_toml(p)
    if "swarm" in data or "step" in data:
        return parse_mission(data, str(p), p.parent)
    return parse_swarm(data, str(p), p.parent)
