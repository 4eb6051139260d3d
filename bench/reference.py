"""The machine's speed, measured the same way on every machine: ``make bench`` prints it first.

Figures from two machines compare as ratios of these (a benchmark that took 2x the time on a
machine whose reference is 2x slower says nothing about the code). Each is the median over 7
repeats of the mean cost of one call:

* ``heartbeat_us``: pymavlink's HEARTBEAT encode + pack (MAVLink 2, one message object and its
  CRC: the per-frame cost every MAVLink path here pays);
* ``python_loop_ns``: one iteration of a plain Python loop (``x += i`` over ``range``): the
  interpreter's speed;
* ``numpy_small_us``: ``np.add`` and a sum on a 100-element array: numpy's per-call overhead,
  which dominates vehiclesim's per-tick arrays.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink


def per_call_us(fn: Callable[[], object], n: int = 5000, repeats: int = 7) -> float:
    """Median over ``repeats`` of the mean cost of ``n`` calls of ``fn`` (microseconds)."""
    for _ in range(min(n, 100)):  # warm-up (caches, the first allocations)
        fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        out.append((time.perf_counter() - t0) / n * 1e6)
    return statistics.median(out)


def _python_loop() -> int:
    x = 0
    for i in range(1000):
        x += i
    return x


def measure() -> dict[str, float]:
    """The reference figures of this machine now (about 1 s)."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    a = np.linspace(0.0, 1.0, 100)

    def heartbeat() -> bytes:
        msg = mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0)
        return msg.pack(mav)

    def small() -> float:
        return float(np.add(a, a).sum())

    return {
        "heartbeat_us": per_call_us(heartbeat, 5000),
        "python_loop_ns": per_call_us(_python_loop, 200) * 1e3 / 1000,
        "numpy_small_us": per_call_us(small, 5000),
    }


def line(figures: dict[str, float]) -> str:
    """The figures as one line."""
    return (
        f"pymavlink HEARTBEAT encode+pack {figures['heartbeat_us']:.2f} us, "
        f"plain Python loop {figures['python_loop_ns']:.1f} ns/iteration, "
        f"numpy add+sum (100,) {figures['numpy_small_us']:.2f} us"
    )
