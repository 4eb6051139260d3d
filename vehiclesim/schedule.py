"""Which telemetry streams exist and when each is due, vectorised over the fleet.

:class:`Schedule` holds, for N vehicles and the streamed message ids (:data:`STREAMED`, one
column each), the interval (s of sim time, inf = off) and the next due time (s). Each physics
tick :meth:`Schedule.due` returns the (N, M) boolean table of the messages to send and advances
their due times by one interval (re-anchored to now when more than one interval late, so a
stalled loop never bursts). A stream whose interval is set is phase-aligned on another stream of
the same vehicle running at an integer multiple or divisor of its interval
(:meth:`Schedule.set_interval`), so same-rate streams fall due on the same ticks and leave in one
datagram, as PX4 sends them. The vehicles' phases are staggered over a 50 Hz period: vehicle
``i`` at the fraction ``(i / golden ratio) mod 1`` of it.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from vehiclesim import personality as pers

#: Message ids that can be streamed, in the column order of :class:`Schedule`.
STREAMED: tuple[int, ...] = (
    pers.MSG_HEARTBEAT,
    pers.MSG_SYS_STATUS,
    pers.MSG_EXTENDED_SYS_STATE,
    pers.MSG_ATTITUDE,
    pers.MSG_ATTITUDE_QUATERNION,
    pers.MSG_LOCAL_POSITION_NED,
    pers.MSG_GLOBAL_POSITION_INT,
    pers.MSG_HOME_POSITION,
    pers.MSG_BATTERY_STATUS,
    pers.MSG_ATTITUDE_TARGET,
)
COLUMN: dict[int, int] = {m: k for k, m in enumerate(STREAMED)}

MSG_GPS_GLOBAL_ORIGIN = 49  # answered on request (MAV_CMD_REQUEST_MESSAGE), not streamed
#: what a vehicle without its EKF origin (``Autopilot.origin_set`` false: ``SIM_ORIGIN_DELAY``)
#: never sends, streamed or requested: ArduPilot's GPS_GLOBAL_ORIGIN and HOME_POSITION senders
#: return with nothing while the AHRS has no origin and no home (Copter sets home with the
#: origin), and its LOCAL_POSITION_NED waits for the origin; a request is ACCEPTED all the same
NEEDS_ORIGIN = frozenset({pers.MSG_LOCAL_POSITION_NED, pers.MSG_HOME_POSITION,
                          MSG_GPS_GLOBAL_ORIGIN})  # fmt: skip
#: the streamed columns of :data:`NEEDS_ORIGIN` (masked by the fleet until the origin is set)
NEEDS_ORIGIN_COLUMNS = sorted(COLUMN[m] for m in NEEDS_ORIGIN if m in COLUMN)

GOLDEN_FRACTION = (math.sqrt(5.0) - 1.0) / 2.0  # 1 / golden ratio: the vehicles' phase step


class Schedule:
    """Per-vehicle, per-message intervals and due times (sim time, s)."""

    def __init__(self, n: int, default_rates_hz: dict[int, float], t0_s: float = 0.0) -> None:
        self.n = n
        self.default_interval_s = np.full(len(STREAMED), np.inf)
        for msg_id, rate in default_rates_hz.items():
            if msg_id in COLUMN and rate > 0:
                self.default_interval_s[COLUMN[msg_id]] = 1.0 / rate
        self.interval_s = np.tile(self.default_interval_s, (n, 1))
        # stagger the vehicles' phases over a whole 50 Hz period, as independent autopilots':
        # vehicle i at the fraction (i / golden ratio) mod 1 of it, a low-discrepancy sequence
        # (any first n vehicles are spread evenly: no two closer than ~0.38 / n of the period).
        phase = (np.arange(n)[:, None] * GOLDEN_FRACTION) % 1.0
        self.next_s = t0_s + np.where(np.isfinite(self.interval_s), phase * 0.02, np.inf)

    def set_interval(self, i: int, msg_id: int, interval_s: float, now_s: float) -> None:
        """Set the interval of ``msg_id`` for vehicle ``i``: > 0 sets it, inf stops, nan restores
        the default.

        Phase rule (PX4's mavlink module sends every stream updated on the same loop iteration
        in one burst, so same-rate streams share a datagram): with the new finite interval
        ``T``, look for another stream ``j`` of the same vehicle whose interval ``T_j`` is an
        integer multiple or divisor of ``T`` (``r = max(T, T_j) / min(T, T_j)`` within
        ``1e-9 r`` of an integer). If there is one, the new stream is anchored on ``j``'s phase:
        its next due time is the earliest point ``>= now_s`` of the common grid
        ``next_j + n min(T, T_j)`` (``n`` integer), so every due time of the slower of the two
        is also a due time of the faster one. Otherwise (no such stream) it is ``now_s``.
        Of several candidates ``j``, one with ``T_j == T`` wins, else the fastest, then the
        lowest column of :data:`STREAMED`.
        """
        k = COLUMN[msg_id]
        if math.isnan(interval_s):
            interval_s = float(self.default_interval_s[k])
        self.interval_s[i, k] = interval_s
        if not math.isfinite(interval_s):
            self.next_s[i, k] = math.inf
            return
        self.next_s[i, k] = self._phase_aligned(i, k, interval_s, now_s)

    def _phase_aligned(self, i: int, k: int, interval_s: float, now_s: float) -> float:
        """The first due time of stream ``k`` of vehicle ``i`` (see :meth:`set_interval`)."""
        best: tuple[int, float, int] | None = None  # (not same rate, T_j, column)
        for j, t_j in enumerate(self.interval_s[i].tolist()):
            if j == k or not math.isfinite(t_j) or t_j <= 0 or not math.isfinite(self.next_s[i, j]):
                continue
            r = max(interval_s, t_j) / min(interval_s, t_j)
            if abs(r - round(r)) > 1e-9 * r:
                continue
            key = (0 if round(r) == 1 else 1, t_j, j)
            if best is None or key < best:
                best = key
        if best is None:
            return now_s
        j = best[2]
        step = min(interval_s, best[1])
        anchor = float(self.next_s[i, j])
        n = math.ceil((now_s - anchor) / step - 1e-9)
        return anchor + n * step

    def rate_hz(self, i: int, msg_id: int) -> float:
        """The current rate of a message for vehicle ``i`` (0 when off)."""
        iv = float(self.interval_s[i, COLUMN[msg_id]])
        return 0.0 if not math.isfinite(iv) else 1.0 / iv

    def due(self, now_s: float) -> NDArray[np.bool_]:
        """(N, M) messages due at ``now_s``; their due times advance."""
        due = self.next_s <= now_s + 1e-9
        if due.any():
            nxt = self.next_s + self.interval_s
            late = nxt <= now_s
            nxt = np.where(late, now_s + self.interval_s, nxt)
            self.next_s = np.where(due, nxt, self.next_s)
        return due
