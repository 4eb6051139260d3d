"""vehiclesim in step with its ground station (``--sync-gcs``): sim time waits for the answers.

What it does
------------
The fleet runs its lockstep loop (sim time as fast as allowed, at most ``max_speed`` times real
time when given) with one rule: after a physics tick that sent telemetry, the next tick does not
start until every *gated* vehicle has received a SET_ATTITUDE_TARGET whose ``time_boot_ms`` is at
least that of the newest telemetry it was sent (the ground station puts there the vehicle time
of the telemetry its setpoint answers; PX4 and ArduPilot ignore the field on receipt, so the
coordinator's stamp is wire-compatible). While it waits the gate reads the sockets and handles
every datagram (commands and mode changes too) at the held sim time.

A vehicle is gated while it is armed in its attitude-target mode (PX4 OFFBOARD, ArduPilot
GUIDED_NOGPS: :attr:`~vehiclesim.personality.Behaviour.OFFBOARD`), i.e. while it flies the
setpoints. On the ground, in AUTO modes, or before the ground station streams, sim time runs
free. A wait longer than ``timeout_s`` of wall time goes on without the answer, counts one
``timeouts``, and leaves that vehicle ungated until its next answer (a ground station that
stopped answering must not turn the simulation into slow motion).

A wait holds sim time, and so every stream scheduled on it, HEARTBEAT too; but a ground station
judges a link lost on its own wall clock (formup: no HEARTBEAT for 1.5 s), as it must for a real
vehicle. So while a wait lasts, every vehicle whose ground station is known sends its HEARTBEAT
every ``HEARTBEAT_WAIT_S`` of wall time (its state at the held sim time; HEARTBEAT carries no
time, so the closed loop's sequence of states is unchanged). A long ``timeout_s`` then costs a
slow ground station nothing but the wait: a vehicle waiting for one agent among several (agents
in other processes, still starting) stays alive to all of them.

Every 50 Hz stream of every vehicle leaves at the same ticks (phase 0 of the 50 Hz period, the
schedule's phases are aligned at :meth:`SyncGate.attach`), so a ground station that runs its law
on the vehicles' time (:mod:`coordinator.runtime.vehicleclock`: the slowest vehicle's) sees one
instant of the whole fleet, answers it, and the fleet moves on: the closed loop is then the same
sequence of states and setpoints whatever the speed and load of the machine.

The fleet calls :meth:`SyncGate.after_tick` at the end of every tick (the one hook in
:mod:`vehiclesim.fleet`). Pure sockets and wall-clock waits; no import of the coordinator's
link, bus or runtime (the MAVLink wire is the contract).
"""

from __future__ import annotations

import logging
import math
import select
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from vehiclesim import personality as pers
from vehiclesim import telemetry as tel
from vehiclesim.schedule import COLUMN

if TYPE_CHECKING:
    from vehiclesim.fleet import Fleet

log = logging.getLogger("vehiclesim")

#: default wall-clock cap (s) on one wait for the ground station's answers
SYNC_TIMEOUT_S = 0.5
#: a wait polls the sockets at least this often (s of wall time)
POLL_S = 0.05
#: behind the speed ceiling by more than this (s of wall time), the ceiling is re-anchored
CEILING_SLACK_S = 0.1
#: during a wait, each vehicle's HEARTBEAT leaves this often (s of wall time): PX4's and
#: ArduPilot's 1 Hz, well inside formup's 1.5 s link-loss timeout
HEARTBEAT_WAIT_S = 1.0


class SyncGate:
    """Holds a fleet's ticks until its gated vehicles' answers are in (module docstring).

    Counters: ``holds`` ticks that waited, ``timeouts`` waits that hit ``timeout_s``,
    ``held_s`` wall time spent waiting, ``wait_heartbeats`` HEARTBEAT rounds sent during waits.
    """

    def __init__(
        self, fleet: Fleet, timeout_s: float = SYNC_TIMEOUT_S, max_speed: float = math.inf
    ) -> None:
        if not timeout_s > 0:
            raise ValueError(f"sync timeout {timeout_s!r} s must be > 0")
        if not max_speed > 0:
            raise ValueError(f"speed ceiling {max_speed!r} must be > 0")
        self.fleet = fleet
        self.timeout_s = timeout_s
        self.max_speed = max_speed
        n = fleet.n
        #: time_boot_ms of the newest ATTITUDE/LOCAL_POSITION_NED sent to each vehicle (-1: none)
        self.sent_ms = np.full(n, -1, dtype=np.int64)
        #: the highest SET_ATTITUDE_TARGET.time_boot_ms received that answers something sent
        self.answered_ms = np.full(n, -1, dtype=np.int64)
        #: vehicles left ungated after a timeout, until their next answer
        self.excused = np.zeros(n, dtype=bool)
        self.holds = 0
        self.timeouts = 0
        self.held_s = 0.0
        self.wait_heartbeats = 0
        self._cols = [COLUMN[m] for m in (pers.MSG_ATTITUDE, pers.MSG_LOCAL_POSITION_NED)]
        self._next = fleet.schedule.next_s[:, self._cols].copy()
        self._t0_wall = math.nan
        self._t0_sim = 0.0

    def attach(self) -> None:
        """Align every stream's phase to 0 and watch every vehicle's attitude targets."""
        f = self.fleet
        sch = f.schedule
        sch.next_s = np.where(np.isfinite(sch.interval_s), f.now_s, np.inf)
        self._next = sch.next_s[:, self._cols].copy()
        for i, ep in enumerate(f.endpoints):
            handler = ep.handlers["SET_ATTITUDE_TARGET"]
            ep.handlers["SET_ATTITUDE_TARGET"] = self._watch(i, handler)

    def _watch(self, i: int, handler: Any) -> Any:
        answered, sent, excused = self.answered_ms, self.sent_ms, self.excused

        def on_attitude_target(msg: Any) -> None:
            t = int(msg.time_boot_ms)
            if answered[i] < t <= sent[i]:  # an answer to telemetry sent (not a GCS's own ms)
                answered[i] = t
                excused[i] = False
            handler(msg)

        return on_attitude_target

    def gated(self) -> list[int]:
        """Vehicles whose newest telemetry is unanswered and that fly attitude setpoints."""
        waiting = np.flatnonzero((self.answered_ms < self.sent_ms) & ~self.excused).tolist()
        aps = self.fleet.autopilots
        return [i for i in waiting if aps[i].armed and aps[i].mode.behaviour == _OFFBOARD]

    def after_tick(self) -> None:
        """The end of a tick: note the telemetry sent, keep the ceiling, hold for answers."""
        f = self.fleet
        nxt = f.schedule.next_s[:, self._cols]
        moved = (nxt != self._next).any(axis=1) & f.remote_known
        self._next = nxt.copy()
        if moved.any():
            self.sent_ms[moved] = tel.time_boot_ms(f.now_s)
        self._ceiling()
        waiting = self.gated() if moved.any() else []
        if not waiting:
            return
        self.holds += 1
        t_start = time.perf_counter()
        t_end = t_start + self.timeout_s
        t_beat = t_start + HEARTBEAT_WAIT_S
        socks = f.sockets
        while waiting:
            now = time.perf_counter()
            if now >= t_beat:
                self._heartbeats()
                t_beat = now + HEARTBEAT_WAIT_S
            left = t_end - now
            if left <= 0:
                self.timeouts += 1
                self.excused[waiting] = True
                log.warning(
                    "sync timeout at sim time %.3f s: vehicles %s have no answer to %s ms "
                    "within %.2f s", f.now_s, [i + 1 for i in waiting],
                    self.sent_ms[waiting].tolist(), self.timeout_s,
                )  # fmt: skip
                break
            try:
                wait_s = min(left, POLL_S, max(t_beat - now, 0.0))
                select.select([socks[i] for i in waiting], [], [], wait_s)
            except (OSError, ValueError):  # a socket closed under us: stop waiting
                break
            f._receive(f.now_s)
            waiting = self.gated()
        held = time.perf_counter() - t_start
        self.held_s += held
        if held > CEILING_SLACK_S:
            self._t0_wall = math.nan  # the ceiling counts from here, not from before the wait

    def _heartbeats(self) -> None:
        """Every vehicle with a known ground station sends its HEARTBEAT now (a wait's wall-clock
        keep-alive, module docstring), at once, outside the stream schedule."""
        f = self.fleet
        snap = f.snapshot()
        for i in np.flatnonzero(f.remote_known).tolist():
            ep = f.endpoints[i]
            ep.send(tel.build(pers.MSG_HEARTBEAT, i, snap, ep.tx, f.statuses[i]))
            ep.flush()
        self.wait_heartbeats += 1

    def _ceiling(self) -> None:
        """Sleep so that sim time runs at most ``max_speed`` times the wall clock."""
        if not math.isfinite(self.max_speed):
            return
        f = self.fleet
        now = time.perf_counter()
        if self._t0_wall != self._t0_wall:
            self._t0_wall, self._t0_sim = now, f.now_s
            return
        ahead = self._t0_wall + (f.now_s - self._t0_sim) / self.max_speed - now
        if ahead > 0:
            time.sleep(ahead)
        elif ahead < -CEILING_SLACK_S:
            self._t0_wall, self._t0_sim = now, f.now_s

    def summary(self) -> str:
        """One line: holds, timeouts, wall time held and the sim/wall speed so far."""
        return (
            f"sync: {self.holds} holds, {self.timeouts} timeouts "
            f"({self.timeout_s:g} s cap), {self.held_s:.1f} s held"
        )


_OFFBOARD = pers.Behaviour.OFFBOARD
