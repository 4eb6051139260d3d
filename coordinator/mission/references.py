"""Reference specs of mission steps: checked, frozen, thawed to JSON and built into references.

A *spec* is what a mission file's ``[step.reference]`` table or a ``track`` command's
``reference`` object says, checked and frozen into a tuple of ``(key, value)`` pairs, ``kind``
first (vectors become tuples of floats, lists of points tuples of tuples, piecewise segments
tuples of specs). Fields left out stay out: their defaults depend on where the reference starts,
known only when the step runs (:func:`reference_from_spec`). Paper axes (x north, y east), metres,
seconds, segment-local time (``t = 0`` when the step starts).

Kinds and fields (``start_m`` is the reference point when the step starts)::

    constant   point_m = start_m
    ramp       end_m; start_m = start_m; duration_s = the step's; smooth = true (quintic)
    sinusoid   amplitude_m, period_s; centre_m = start_m; phase_rad = [0, 0]; drift_mps = [0, 0]
    circle     radius_m, period_s (non-zero; negative turns the other way); centre_m = start_m;
               phase_rad = 0
    waypoints  points_m = [[x, y], ...]; exactly one of speed_mps (m/s along each leg) or
               times_s (arrival time at each point, increasing, from the step start);
               smooth = true (quintic legs: stop at every point; false: constant speed legs)
    piecewise  segments = [{kind, duration_s, ...}, ...]: each a reference of the kinds above
               played for its ``duration_s`` (a ramp inside takes the segment's duration), each
               starting where the previous one ended

The references themselves are :mod:`coordinator.law.reference` objects (exact derivatives).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from coordinator.errors import ConfigError, FormupError
from coordinator.law import reference as ref_mod
from coordinator.tomlread import Table

KINDS = ("constant", "ramp", "sinusoid", "circle", "waypoints", "piecewise")

Spec = tuple[tuple[str, Any], ...]


class ReferenceError(FormupError):
    """A reference spec is malformed: ``field`` (dotted, e.g. ``segments[1].period_s``)."""

    def __init__(self, field: str, reason: str) -> None:
        self.field = field
        self.reason = reason
        super().__init__(f"{field}: {reason}")


def _points(t: Table, key: str) -> tuple[tuple[float, float], ...]:
    raw = t.raw(key)
    if not isinstance(raw, list | tuple) or not raw:
        raise t.error(key, f"expected a non-empty array of [x, y] points, got {raw!r}")
    out = []
    for p in raw:
        if (
            not isinstance(p, list | tuple)
            or len(p) != 2
            or not all(
                isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
                for x in p
            )
        ):
            raise t.error(key, f"expected [x, y] pairs of finite numbers, got {p!r}")
        out.append((float(p[0]), float(p[1])))
    return tuple(out)


def _check(t: Table, in_segment: bool) -> Spec:
    kind = t.str("kind", choices=KINDS)
    out: dict[str, Any] = {"kind": kind}

    def opt_vec(key: str) -> None:
        if t.has(key):
            out[key] = t.vec(key, 2)
        else:
            t.raw(key, None)

    if in_segment:
        out["duration_s"] = t.num("duration_s", positive=True)
    if kind == "constant":
        opt_vec("point_m")
    elif kind == "ramp":
        opt_vec("start_m")
        out["end_m"] = t.vec("end_m", 2)
        if not in_segment and t.has("duration_s"):
            out["duration_s"] = t.num("duration_s", positive=True)
        out["smooth"] = t.bool("smooth", True)
    elif kind == "sinusoid":
        opt_vec("centre_m")
        out["amplitude_m"] = t.vec("amplitude_m", 2)
        out["period_s"] = t.num("period_s", positive=True)
        out["phase_rad"] = t.vec("phase_rad", 2, [0.0, 0.0])
        out["drift_mps"] = t.vec("drift_mps", 2, [0.0, 0.0])
    elif kind == "circle":
        opt_vec("centre_m")
        out["radius_m"] = t.num("radius_m", positive=True)
        out["period_s"] = t.num("period_s")
        if out["period_s"] == 0:
            raise t.error("period_s", "must be non-zero")
        out["phase_rad"] = t.num("phase_rad", 0.0)
    elif kind == "waypoints":
        pts = _points(t, "points_m")
        out["points_m"] = pts
        has_speed, has_times = t.has("speed_mps"), t.has("times_s")
        if has_speed == has_times:
            raise t.error("speed_mps", "give exactly one of speed_mps or times_s")
        if has_speed:
            out["speed_mps"] = t.num("speed_mps", positive=True)
        else:
            raw = t.raw("times_s")
            if (
                not isinstance(raw, list | tuple)
                or len(raw) != len(pts)
                or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in raw)
            ):
                raise t.error(
                    "times_s", f"expected {len(pts)} numbers (one per point), got {raw!r}"
                )
            times = tuple(float(x) for x in raw)
            if not all(math.isfinite(x) for x in times) or times[0] <= 0:
                raise t.error("times_s", f"must be finite and start after 0, got {list(times)}")
            if any(b <= a for a, b in itertools.pairwise(times)):
                raise t.error("times_s", f"must increase strictly, got {list(times)}")
            out["times_s"] = times
        out["smooth"] = t.bool("smooth", True)
    else:  # piecewise
        segs = t.tables("segments")
        if not segs:
            raise t.error("segments", "expected a non-empty array of reference tables")
        out["segments"] = tuple(_check(s, True) for s in segs)
    t.done()
    return tuple(out.items())


def check_reference(spec: Spec | Mapping[str, Any], field: str = "reference") -> Spec:
    """Check a reference table (JSON object) and freeze it; :class:`ReferenceError` naming the
    dotted field (``reference.period_s``) otherwise."""
    try:
        return _check(Table(_plain(spec), "<reference>", field), False)
    except ConfigError as exc:
        raise ReferenceError(exc.field, exc.reason) from None


def _plain(obj: Any) -> Any:
    """Frozen specs (tuples of pairs) back to dicts; anything else unchanged."""
    if isinstance(obj, Mapping):
        return {k: _plain_value(k, v) for k, v in obj.items()}
    if (
        isinstance(obj, tuple)
        and obj
        and all(isinstance(p, tuple) and len(p) == 2 and isinstance(p[0], str) for p in obj)
    ):
        return {k: _plain_value(k, v) for k, v in obj}
    return obj


def _plain_value(key: str, v: Any) -> Any:
    if key == "segments" and isinstance(v, list | tuple):
        return [_plain(s) for s in v]
    return v


def thaw(spec: Spec | Mapping[str, Any]) -> dict[str, Any]:
    """A frozen spec as a JSON-able dict (tuples become lists)."""

    def js(key: str, v: Any) -> Any:
        if key == "segments":
            return [thaw(s) for s in v]
        if isinstance(v, tuple | list):
            return [js("", x) for x in v]
        return v

    items = spec.items() if isinstance(spec, Mapping) else spec
    return {k: js(k, v) for k, v in items}


def reference_kind(spec: Spec | Mapping[str, Any]) -> str:
    """The ``kind`` of a spec."""
    return str(dict(spec)["kind"])


def reference_from_spec(
    spec: Spec | Mapping[str, Any], start_m: ArrayLike, duration_s: float | None = None
) -> ref_mod.Reference:
    """The :mod:`coordinator.law.reference` object of a (checked) spec, in segment-local time.

    ``start_m`` (2,) fills the start/centre/point left out; ``duration_s`` (the step's) is a
    ramp's default duration. Raises :class:`ReferenceError` for a spec the law refuses.
    """
    p = _plain(spec) if not isinstance(spec, Mapping) else dict(spec)
    start = np.asarray(start_m, dtype=float).reshape(2)
    kind = p["kind"]
    try:
        if kind == "constant":
            return ref_mod.Constant(p.get("point_m", start))
        if kind == "ramp":
            dur = p.get("duration_s", duration_s)
            if dur is None:
                raise ReferenceError("reference.duration_s", "a ramp needs a duration")
            return ref_mod.Ramp(p.get("start_m", start), p["end_m"], dur, p.get("smooth", True))
        if kind == "sinusoid":
            return ref_mod.Sinusoid(
                p.get("centre_m", start),
                p["amplitude_m"],
                p["period_s"],
                p.get("phase_rad", (0.0, 0.0)),
                p.get("drift_mps", (0.0, 0.0)),
            )
        if kind == "circle":
            return ref_mod.Circle(
                p.get("centre_m", start), p["radius_m"], p["period_s"], p.get("phase_rad", 0.0)
            )
        if kind == "waypoints":
            return _waypoints(start, p)
        if kind == "piecewise":
            segments: list[tuple[float, ref_mod.Reference]] = []
            at = start
            for seg in p["segments"]:
                d = float(dict(seg)["duration_s"])
                ref = reference_from_spec(seg, at, d)
                segments.append((d, ref))
                at = np.asarray(ref.sample(d).pos_m, dtype=float)
            return ref_mod.Piecewise(segments)
    except ref_mod.ReferenceSpecError as exc:
        raise ReferenceError("reference", str(exc)) from None
    raise ReferenceError("reference.kind", f"{kind!r} is not one of {', '.join(KINDS)}")


def _waypoints(start: np.ndarray, p: Mapping[str, Any]) -> ref_mod.Reference:
    """Legs ``start -> p_0 -> p_1 ...`` as ramps (quintic when smooth); a zero-length leg is a
    hold. With ``speed_mps`` each leg lasts ``|leg| / speed`` (a linear leg flies at that speed,
    a quintic one peaks at 1.875 times it); with ``times_s`` the legs end at those times."""
    pts: Sequence[Sequence[float]] = p["points_m"]
    smooth = bool(p.get("smooth", True))
    segments: list[tuple[float, ref_mod.Reference]] = []
    at, t_prev = start, 0.0
    for k, q in enumerate(pts):
        q_arr = np.asarray(q, dtype=float)
        dist = float(np.hypot(*(q_arr - at)))
        if "times_s" in p:
            d = float(p["times_s"][k]) - t_prev
            t_prev = float(p["times_s"][k])
        else:
            d = dist / float(p["speed_mps"])
        if d <= 0.0:
            continue
        leg: ref_mod.Reference = (
            ref_mod.Ramp(at, q_arr, d, smooth) if dist > 0 else ref_mod.Constant(q_arr)
        )
        segments.append((d, leg))
        at = q_arr
    if not segments:
        return ref_mod.Constant(at)
    return ref_mod.Piecewise(segments)


def nominal_duration_s(spec: Spec | Mapping[str, Any], start_m: ArrayLike) -> float:
    """How long a reference naturally lasts (waypoints: the last arrival; piecewise: the sum of
    the segments; others 0 = no natural end)."""
    p = _plain(spec) if not isinstance(spec, Mapping) else dict(spec)
    if p["kind"] == "piecewise":
        return float(sum(float(dict(s)["duration_s"]) for s in p["segments"]))
    if p["kind"] == "waypoints":
        ref = _waypoints(np.asarray(start_m, dtype=float).reshape(2), p)
        return float(ref.duration_s) if isinstance(ref, ref_mod.Piecewise) else 0.0
    return 0.0
