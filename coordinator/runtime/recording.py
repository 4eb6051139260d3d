"""The flight recording: the swarm's time series at ``record_hz`` of the mission clock.

:class:`Recording` holds the samples (bounded memory: it halves its rate rather than its span);
:class:`Recorder` decides when a sample is due and takes it. ``formup run`` writes the recording
as ``flight.npz``/``flight.csv`` and the per-phase table from it
(:mod:`coordinator.commands.swarmrun`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from coordinator.runtime.clock import Clock, Ticker

#: the recording's memory budget (bytes of sample arrays): past it, see :class:`Recording`
RECORD_BUDGET_BYTES = 256 * 1024 * 1024

#: one sample at time t (runtime clock): (N, 3) NED positions, (N, 3) Euler angles, the leader's
#: reference (2,) in the paper's axes (NaN where unknown here), the (N, 2) formation slots
Sample = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


@dataclass
class Recording:
    """Time series recorded at ``record_hz`` (mission time base, seconds).

    ``pos_ned_m`` ``(T, N, 3)`` from the vehicles' states; ``ref_m`` ``(T, 2)`` the leader's
    reference in the paper's axes (NaN where not known here); ``slots_m`` ``(T, N, 2)``.

    Bounded: once ``max_samples`` samples are held, every other one is dropped and the recording
    goes on at half its rate (``stride``, in record ticks, doubles), so a flight of any length
    keeps its whole span in bounded memory, at a coarser rate the longer it runs.
    :class:`Recorder` sizes ``max_samples`` to :data:`RECORD_BUDGET_BYTES` (at 20 Hz: 5.6 h
    for 3 vehicles, 33 min for 100, 3.5 min for 1000 before the first halving).
    """

    t_s: list[float] = field(default_factory=list)
    pos_ned_m: list[np.ndarray] = field(default_factory=list)
    euler_rad: list[np.ndarray] = field(default_factory=list)
    ref_m: list[np.ndarray] = field(default_factory=list)
    slots_m: list[np.ndarray] = field(default_factory=list)
    max_samples: int = 1 << 20
    stride: int = 1
    ticks: int = 0

    @staticmethod
    def samples_for(n_vehicles: int, budget_bytes: int = RECORD_BUDGET_BYTES) -> int:
        """``max_samples`` for ``n_vehicles`` within ``budget_bytes`` (8 floats per vehicle and
        3 per sample, plus ~100 bytes of array header for each of the 4 arrays); at least 1000."""
        per_sample = 8 * (8 * n_vehicles + 3) + 4 * 112
        return max(1000, budget_bytes // per_sample)

    def due(self) -> bool:
        """Count one record tick; True when this tick's sample is to be taken: ticks ``0,
        stride, 2 stride, ...`` (so after a halving the samples kept, at even multiples of the
        old stride, and the new ones are all multiples of the new one: evenly spaced)."""
        k = self.ticks
        self.ticks += 1
        return k % self.stride == 0

    def append(
        self, t_s: float, pos_ned_m: np.ndarray, euler_rad: np.ndarray, ref_m: np.ndarray,
        slots_m: np.ndarray,
    ) -> None:  # fmt: skip
        """Add one sample; at ``max_samples`` halve the samples held and the rate."""
        self.t_s.append(t_s)
        self.pos_ned_m.append(pos_ned_m)
        self.euler_rad.append(euler_rad)
        self.ref_m.append(ref_m)
        self.slots_m.append(slots_m)
        if len(self.t_s) >= self.max_samples:
            for series in (self.t_s, self.pos_ned_m, self.euler_rad, self.ref_m, self.slots_m):
                del series[1::2]
            self.stride *= 2


class Recorder:
    """Takes :class:`Recording` samples at ``record_hz`` of ``clock``, from the mission clock's
    start (``mission_t0_s()``, None before it) on; ``sample(t)`` reads the swarm at ``t``."""

    def __init__(
        self,
        record_hz: float,
        clock: Clock,
        n_vehicles: int,
        mission_t0_s: Callable[[], float | None],
        sample: Callable[[float], Sample],
    ) -> None:
        self.record_hz = record_hz
        self.clock = clock
        self.recording = Recording(max_samples=Recording.samples_for(n_vehicles))
        self._mission_t0_s = mission_t0_s
        self._sample = sample
        self._due_s = math.nan

    def record_at(self, now: float) -> None:
        """Take the recording's sample if its tick (``record_hz`` of the runtime clock, from the
        mission clock's start) has come by ``now``. Called by the agent group after each batch
        (on the vehicles' time base: at the telemetry instant every agent just read, whatever
        the load) and by :meth:`run` (the wall time base, and while no agent runs)."""
        t0 = self._mission_t0_s()
        if t0 is None:
            return
        period = 1.0 / self.record_hz
        due = self._due_s
        if due != due:
            due = t0
        if now < due - 1e-4:
            return
        self._due_s = due + period * (math.floor((now + 1e-4 - due) / period) + 1)
        if self.recording.due():
            pos, eul, ref, slots = self._sample(now)
            self.recording.append(now - t0, pos, eul, ref, slots)

    async def run(self) -> None:
        """The recording at ``record_hz`` of the runtime clock (vehicle time on that time base:
        a slow or fast vehicle clock gives the same samples per second of its own time)."""
        ticker = Ticker(self.record_hz, self.clock)
        while True:
            await ticker.wait()
            self.record_at(self.clock.now_s())
