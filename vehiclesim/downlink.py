"""The fleet's telemetry downlink: which frames each vehicle sends in a tick, packed and paced.

Each physics tick the :class:`~vehiclesim.schedule.Schedule` says which streams are due; all the
frames of a vehicle's tick leave in one datagram, packed for the whole fleet at once by
:func:`vehiclesim.telemetry.pack_due` (``telemetry_encoder="batch"``) or message by message with
pymavlink (``"pymavlink"``, the reference; the bytes are the same). ``"auto"`` (the default) takes
the batch when at least :data:`BATCH_MIN_FRAMES` frames are due in the tick (below that numpy's
per-call overhead costs more than pymavlink).

Pacing: in real time with ``FleetConfig.pace_telemetry`` (the default) the datagrams are not sent
at the tick's end but spread over the wait to the next tick, each at its vehicle's phase
(:meth:`Downlink.send_paced`): the vehicles' streams are staggered over the 50 Hz period as
independent autopilots' are, and a tick must not turn that into bursts of N/5 vehicles. A
vehicle's phase is the fraction of the tick ``(now - dt, now]`` at which its first due stream
fell due; its datagram leaves at ``start + phase (end - start)`` of the wait.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from vehiclesim import telemetry as tel
from vehiclesim.endpoint import Endpoint
from vehiclesim.realtime import Clock
from vehiclesim.schedule import NEEDS_ORIGIN_COLUMNS, STREAMED, Schedule
from vehiclesim.snapshot import Snapshot, VehicleStatus

BATCH_MIN_FRAMES = 12  # "auto": fewer frames due in a tick go through pymavlink
#: paced telemetry: shorter waits are not slept (their datagrams leave together), so a 4 ms tick
#: takes at most 8 sleeps
PACE_MIN_SLEEP_S = 5e-4


class Downlink:
    """The telemetry of N vehicles over their :class:`~vehiclesim.endpoint.Endpoint` s.

    ``schedule``, ``seq``, ``sysids``, ``remote_known`` and ``pending`` are the fleet's arrays
    (shared with the endpoints); ``snapshot`` returns the fleet's current
    :class:`~vehiclesim.snapshot.Snapshot`; ``dt_s`` is the physics tick (s); ``encoder`` is
    ``FleetConfig.telemetry_encoder`` (checked by the fleet).
    """

    def __init__(
        self,
        endpoints: list[Endpoint],
        statuses: list[VehicleStatus],
        schedule: Schedule,
        snapshot: Callable[[], Snapshot],
        seq: np.ndarray,
        sysids: np.ndarray,
        remote_known: np.ndarray,
        pending: set[int],
        dt_s: float,
        encoder: str,
    ) -> None:
        self.endpoints = endpoints
        self.statuses = statuses
        self.schedule = schedule
        self.snapshot = snapshot
        self.seq = seq
        self.sysids = sysids
        self.remote_known = remote_known
        self._pending = pending  # endpoints that may have queued frames (Endpoint.send)
        self.dt_s = dt_s
        self._batch_min = {"auto": BATCH_MIN_FRAMES, "batch": 1, "pymavlink": math.inf}[encoder]
        self.pacing = False  # set by the run loop (vehiclesim.realtime.run): see send_paced
        # datagrams of the last tick waiting for their phase: (fraction of the tick, vehicle,
        # concatenated frames, frame count)
        self.queued: list[tuple[float, int, bytes | memoryview, int]] = []
        self._overshoot_s = 85e-6  # how late a sleep wakes (measured as the fleet runs)

    def send(self, now: float, ready_until_s: float, origin_set: np.ndarray) -> None:
        """Send (or, when :attr:`pacing`, queue for :meth:`send_paced`) the telemetry due at
        ``now``; until ``ready_until_s`` + 1 s, a vehicle without ``origin_set`` sends none of
        :data:`~vehiclesim.schedule.NEEDS_ORIGIN`."""
        before = self.schedule.next_s  # due() replaces the array: these stay the due times
        due = self.schedule.due(now)
        due &= self.remote_known[:, None]
        if now <= ready_until_s + 1.0:  # no LOCAL_POSITION_NED, home before the origin
            due[:, NEEDS_ORIGIN_COLUMNS] &= origin_set[:, None]
        eps = self.endpoints
        frames = int(np.count_nonzero(due))
        phase: list[float] | None = None
        if self.pacing and frames:
            # the fraction of the tick (now - dt, now] at which each vehicle's first due stream
            # fell due: its datagram leaves at that fraction of the time to the next tick
            first = np.where(due, before, np.inf).min(axis=1)
            phase = np.clip((first - (now - self.dt_s)) / self.dt_s, 0.0, 1.0).tolist()
        paced = self.queued
        if frames >= self._batch_min:
            if frames:
                packed = tel.pack_due(
                    due, self.snapshot(), self.statuses, self.seq, self.sysids, self._fallback
                )
                mv = memoryview(packed.buffer)
                for i, a, b, k in zip(
                    packed.vehicle.tolist(),
                    packed.start.tolist(),
                    packed.end.tolist(),
                    packed.count.tolist(),
                    strict=True,
                ):
                    if phase is not None:
                        paced.append((phase[i], i, mv[a:b], k))
                        continue
                    self._send_datagram(eps[i], mv[a:b], k)
        elif frames:
            rows = np.flatnonzero(due.any(axis=1))
            if len(rows):
                snap = self.snapshot()
                for i in rows.tolist():
                    ep = eps[i]
                    st = self.statuses[i]
                    cols = np.flatnonzero(due[i]).tolist()
                    if phase is not None:
                        block = b"".join(
                            ep.pack(tel.build(STREAMED[k], i, snap, ep.tx, st)) for k in cols
                        )
                        paced.append((phase[i], i, block, len(cols)))
                        continue
                    for k in cols:
                        ep.send(tel.build(STREAMED[k], i, snap, ep.tx, st))
        pending = self._pending
        if pending:
            for i in sorted(pending):  # the others have nothing queued
                eps[i].flush()
            pending.clear()

    @staticmethod
    def _send_datagram(ep: Endpoint, block: bytes | memoryview, frames: int) -> None:
        """One vehicle's telemetry of a tick: after its queued frames, else alone in a datagram."""
        if ep.out:
            ep.flush(block, frames)
            return
        try:  # Endpoint.send_block, inlined: one datagram per vehicle and tick
            ep.sock.sendto(block, ep._remote)  # type: ignore[arg-type]
        except OSError:
            ep.counters["send_error"] += 1
            return
        ep.sent_datagrams += 1
        ep.sent_frames += frames

    def send_paced(self, start_wall_s: float, end_wall_s: float, clock: Clock) -> None:
        """Send the queued datagrams of the last tick spread over ``[start, end)`` (``clock``
        seconds), each at ``start + phase (end - start)``, in phase order.

        Why: the schedule staggers the vehicles' phases over the 50 Hz period (independent
        autopilots each send on their own clock), but a physics tick (4 ms at 250 Hz) would send
        all the datagrams due in it at once: bursts of N/5 vehicles within ~0.1 ms, which a
        ground station must queue. The state sent is the tick's (at most one tick old, as a real
        autopilot's mavlink thread sends the latest estimate). Each sleep is shortened by the
        running estimate of how late sleeps wake (EWMA, 0.1); sleeps shorter than
        ``PACE_MIN_SLEEP_S`` are not taken (their datagrams leave together), so a tick costs at
        most ``dt / PACE_MIN_SLEEP_S`` sleeps. ``end <= start`` (the tick is late): all at once,
        no sleep -- pacing never costs real time.
        """
        paced, self.queued = self.queued, []
        paced.sort(key=lambda item: item[0])
        eps = self.endpoints
        span = end_wall_s - start_wall_s
        now_s, sleep = clock.now_s, clock.sleep
        for phase, i, block, k in paced:
            if span > 0:
                # a sleep wakes late (the kernel's timer slack and the wake-up): ask for the
                # wait less the running estimate of that overshoot
                wait = start_wall_s + phase * span - now_s() - self._overshoot_s
                if wait >= PACE_MIN_SLEEP_S:
                    t0 = now_s()
                    sleep(wait)
                    late = now_s() - t0 - wait
                    self._overshoot_s += 0.1 * (min(late, 1e-3) - self._overshoot_s)
            self._send_datagram(eps[i], block, k)

    def _fallback(self, msg_id: int, i: int, seq: int) -> bytes:
        """One frame packed by pymavlink (messages without a batch layout)."""
        tx = self.endpoints[i].tx
        tx.seq = seq  # given by the batch: the shared counter is already advanced
        return tel.build(msg_id, i, self.snapshot(), tx, self.statuses[i]).pack(tx)
