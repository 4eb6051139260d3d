"""Centroid references with exact first and second derivatives (paper axes, metres, seconds).

Each reference maps a time ``t`` (s) to a :class:`RefSample` ``(p(t), p'(t), p''(t))`` in the
horizontal plane of the paper's axes (x north, y east). The xi law needs ``xi_CM^d = p' + kappa p``
and its derivative ``p'' + kappa p'`` (eqs. 39, 44), hence the exact derivatives.

- :class:`Constant`: ``p = c``.
- :class:`Ramp`: from ``a`` to ``b`` in ``T`` seconds. Smooth (default): ``p = a + (b - a) s(tau)``,
  ``tau = t / T``, with the quintic ``s = 10 tau^3 - 15 tau^4 + 6 tau^5`` (``s' = s'' = 0`` at both
  ends). Linear: ``s = tau`` (velocity ``(b - a)/T`` inside, 0 outside; the acceleration impulses
  at the corners are not represented).
- :class:`Sinusoid`: ``p = c + A sin(w t + phi) + v t``, ``w = 2 pi / period`` (per axis).
- :class:`Circle`: ``p = c + R (cos(w t + phi), sin(w t + phi))``: positive ``w`` turns from +x
  towards +y (the yaw sense); a negative period reverses it.
- :class:`Piecewise`: segments ``(duration, reference)`` played one after the other, each in its
  own local time ``t - T_k`` (``T_k`` the start of segment k). Before 0 the first segment's value
  at local time 0 is held, after the end the last segment's value at its local end time, both
  with zero velocity and acceleration.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coordinator.errors import FormupError

FloatArray = NDArray[np.float64]


class ReferenceSpecError(FormupError):
    """A reference trajectory is mis-specified (non-positive duration, wrong shape...)."""


def _vec2(value: ArrayLike, what: str) -> FloatArray:
    v = np.array(value, dtype=float, copy=True).reshape(-1)
    if v.shape == (1,):
        v = np.repeat(v, 2)
    if v.shape != (2,) or not np.isfinite(v).all():
        raise ReferenceSpecError(
            f"{what} must be a finite (x, y) pair in paper axes, got {value!r}"
        )
    v.setflags(write=False)
    return v


def _positive(value: float, what: str) -> float:
    if not (math.isfinite(value) and value > 0):
        raise ReferenceSpecError(
            f"{what} must be a positive finite number of seconds, got {value!r}"
        )
    return float(value)


_ZERO2 = np.zeros(2)
_ZERO2.setflags(write=False)


@dataclass(frozen=True, eq=False)
class RefSample:
    """Reference position (m), velocity (m/s) and acceleration (m/s^2), each shape (2,)."""

    pos_m: FloatArray
    vel_mps: FloatArray
    acc_mps2: FloatArray

    def held(self) -> RefSample:
        """The same position with zero velocity and acceleration."""
        return RefSample(self.pos_m, np.zeros(2), np.zeros(2))


@runtime_checkable
class Reference(Protocol):
    """Anything with ``sample(t_s) -> RefSample`` (exact derivatives)."""

    def sample(self, t_s: float) -> RefSample: ...


@dataclass(frozen=True, eq=False)
class Constant:
    """``p(t) = point_m``; zero velocity and acceleration."""

    point_m: ArrayLike

    def __post_init__(self) -> None:
        object.__setattr__(self, "point_m", _vec2(self.point_m, "Constant.point_m"))

    def sample(self, t_s: float) -> RefSample:
        return RefSample(np.array(self.point_m), np.zeros(2), np.zeros(2))


@dataclass(frozen=True, eq=False)
class Ramp:
    """From ``start_m`` (t <= 0) to ``end_m`` (t >= duration_s); quintic when ``smooth``."""

    start_m: ArrayLike
    end_m: ArrayLike
    duration_s: float
    smooth: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "start_m", _vec2(self.start_m, "Ramp.start_m"))
        object.__setattr__(self, "end_m", _vec2(self.end_m, "Ramp.end_m"))
        object.__setattr__(self, "duration_s", _positive(self.duration_s, "Ramp.duration_s"))

    def sample(self, t_s: float) -> RefSample:
        a = np.asarray(self.start_m)
        delta = np.asarray(self.end_m) - a
        big_t = float(self.duration_s)
        if t_s <= 0.0:
            return RefSample(a.copy(), np.zeros(2), np.zeros(2))
        if t_s >= big_t:
            return RefSample(a + delta, np.zeros(2), np.zeros(2))
        tau = t_s / big_t
        if self.smooth:
            s = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
            ds = 30.0 * tau**2 * (1.0 - tau) ** 2 / big_t
            dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / big_t**2
        else:
            s, ds, dds = tau, 1.0 / big_t, 0.0
        return RefSample(a + s * delta, ds * delta, dds * delta)


@dataclass(frozen=True, eq=False)
class Sinusoid:
    """``p = centre + A sin(2 pi t / period + phase) + drift t`` per axis.

    ``amplitude_m``, ``phase_rad`` and ``drift_mps`` are (x, y) pairs (a scalar applies to both).
    ``p' = A w cos(.) + drift``, ``p'' = -A w^2 sin(.)``.
    """

    centre_m: ArrayLike
    amplitude_m: ArrayLike
    period_s: float
    phase_rad: ArrayLike = 0.0
    drift_mps: ArrayLike = (0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "centre_m", _vec2(self.centre_m, "Sinusoid.centre_m"))
        object.__setattr__(self, "amplitude_m", _vec2(self.amplitude_m, "Sinusoid.amplitude_m"))
        object.__setattr__(self, "period_s", _positive(self.period_s, "Sinusoid.period_s"))
        object.__setattr__(self, "phase_rad", _vec2(self.phase_rad, "Sinusoid.phase_rad"))
        object.__setattr__(self, "drift_mps", _vec2(self.drift_mps, "Sinusoid.drift_mps"))

    def sample(self, t_s: float) -> RefSample:
        w = 2.0 * math.pi / float(self.period_s)
        arg = w * t_s + np.asarray(self.phase_rad)
        amp = np.asarray(self.amplitude_m)
        drift = np.asarray(self.drift_mps)
        pos = np.asarray(self.centre_m) + amp * np.sin(arg) + drift * t_s
        vel = amp * w * np.cos(arg) + drift
        acc = -amp * w**2 * np.sin(arg)
        return RefSample(pos, vel, acc)


@dataclass(frozen=True, eq=False)
class Circle:
    """``p = centre + R (cos(w t + phase), sin(w t + phase))``, ``w = 2 pi / period_s``.

    Positive ``period_s`` turns from +x towards +y (yaw sense); negative reverses the sense.
    Speed ``|R w|``, centripetal acceleration ``R w^2`` towards the centre.
    """

    centre_m: ArrayLike
    radius_m: float
    period_s: float
    phase_rad: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "centre_m", _vec2(self.centre_m, "Circle.centre_m"))
        if not (math.isfinite(self.radius_m) and self.radius_m > 0):
            raise ReferenceSpecError(f"Circle.radius_m must be positive, got {self.radius_m!r}")
        if not (math.isfinite(self.period_s) and self.period_s != 0):
            raise ReferenceSpecError(f"Circle.period_s must be non-zero, got {self.period_s!r}")

    def sample(self, t_s: float) -> RefSample:
        w = 2.0 * math.pi / float(self.period_s)
        a = w * t_s + float(self.phase_rad)
        r = float(self.radius_m)
        u = np.array([math.cos(a), math.sin(a)])
        du = np.array([-math.sin(a), math.cos(a)])
        return RefSample(np.asarray(self.centre_m) + r * u, r * w * du, -r * w**2 * u)


@dataclass(frozen=True, eq=False)
class Piecewise:
    """Segments ``[(duration_s, reference), ...]`` in sequence, each in segment-local time.

    Segment k is active on ``[T_k, T_k + d_k)``, sampled at ``t - T_k``. ``t < 0`` holds the first
    segment's sample at 0, ``t >= sum(d)`` holds the last segment's sample at ``d_last``, both with
    zero velocity and acceleration. Continuity across segments is the caller's choice;
    :meth:`jumps` measures it.
    """

    segments: Sequence[tuple[float, Reference]]
    starts_s: tuple[float, ...] = field(init=False)

    def __post_init__(self) -> None:
        segs = tuple((float(d), ref) for d, ref in self.segments)
        if not segs:
            raise ReferenceSpecError("Piecewise needs at least one (duration_s, reference) segment")
        starts: list[float] = []
        t = 0.0
        for k, (d, ref) in enumerate(segs):
            _positive(d, f"Piecewise segment {k} duration")
            if not isinstance(ref, Reference):
                raise ReferenceSpecError(f"Piecewise segment {k} is not a reference: {ref!r}")
            starts.append(t)
            t += d
        object.__setattr__(self, "segments", segs)
        object.__setattr__(self, "starts_s", tuple(starts))

    @property
    def duration_s(self) -> float:
        """Total duration ``sum(d_k)`` (s)."""
        return self.starts_s[-1] + self.segments[-1][0]

    def segment_at(self, t_s: float) -> int:
        """Index of the segment active at ``t_s`` (clamped to the first / last)."""
        k = int(np.searchsorted(np.asarray(self.starts_s), t_s, side="right")) - 1
        return min(max(k, 0), len(self.segments) - 1)

    def sample(self, t_s: float) -> RefSample:
        if t_s < 0.0:
            return self.segments[0][1].sample(0.0).held()
        if t_s >= self.duration_s:
            d_last, ref_last = self.segments[-1]
            return ref_last.sample(d_last).held()
        k = self.segment_at(t_s)
        return self.segments[k][1].sample(t_s - self.starts_s[k])

    def jumps(self) -> list[tuple[float, float, float]]:
        """``(t_k, |dp|, |dv|)`` at each boundary between segments (m, m/s): 0 when continuous."""
        out: list[tuple[float, float, float]] = []
        for k in range(1, len(self.segments)):
            d_prev, ref_prev = self.segments[k - 1]
            before = ref_prev.sample(d_prev)
            after = self.segments[k][1].sample(0.0)
            out.append(
                (
                    self.starts_s[k],
                    float(np.linalg.norm(after.pos_m - before.pos_m)),
                    float(np.linalg.norm(after.vel_mps - before.vel_mps)),
                )
            )
        return out


def sample_series(ref: Reference, times_s: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Sample at every time: ``(pos_m, vel_mps, acc_mps2)``, each shape ``(T, 2)``."""
    ts = np.asarray(times_s, dtype=float).reshape(-1)
    samples = [ref.sample(float(t)) for t in ts]
    return (
        np.array([s.pos_m for s in samples]).reshape(-1, 2),
        np.array([s.vel_mps for s in samples]).reshape(-1, 2),
        np.array([s.acc_mps2 for s in samples]).reshape(-1, 2),
    )
