"""The fleet's supervision: the autopilots' slow loop, and what their state shows on the wire.

At ``supervisor_rate_hz`` (a few tens of Hz) :meth:`Supervision._supervise` runs every
:meth:`~vehiclesim.autopilot.Autopilot.update` (timeouts, failsafes, landed state, auto-disarm)
on the vehicle's position (m, NED), velocity (m/s, NED) and yaw (rad), copies a changed command
into the fleet's command arrays (:class:`vehiclesim.control.Commands`) and refreshes the
vehicle's :class:`~vehiclesim.snapshot.VehicleStatus`: the HEARTBEAT's base mode
(``MAV_MODE_FLAG_*``; PX4: custom mode and stabilize enabled, with auto and guided, or manual
input in an idle mode; ArduPilot: 0x59; both with safety armed when armed), its custom mode, the
system status (CRITICAL in a failsafe, else ACTIVE armed, STANDBY disarmed) and the landed
state. Until the start-up delays are over it also updates the origin mask and the pre-arm bit
(:meth:`Supervision._start_up`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from vehiclesim import dynamics
from vehiclesim import personality as pers
from vehiclesim.autopilot import Autopilot
from vehiclesim.autopilot_loop import AIR_UP_M
from vehiclesim.autopilot_types import ON_GROUND
from vehiclesim.control import Commands
from vehiclesim.snapshot import VehicleStatus

if TYPE_CHECKING:
    from vehiclesim.endpoint import Endpoint


class Supervision:
    """A mixin of :class:`vehiclesim.fleet.Fleet` (which defines the attributes declared here)."""

    autopilots: list[Autopilot]
    endpoints: list[Endpoint]
    statuses: list[VehicleStatus]
    state: np.ndarray
    armed: np.ndarray
    cmd: Commands
    origin_set: np.ndarray
    _ready_until_s: float
    _quiet: list[bool]

    def _supervise(self, now: float) -> None:
        """Run every :meth:`~vehiclesim.autopilot.Autopilot.update` and refresh the statuses.

        Fast path, same result: a vehicle that is disarmed, ON_GROUND, at most ``AIR_UP_M``
        above the ground, with no pending command, events or error counters, and whose status
        was refreshed since its endpoint last handled a datagram (``_quiet``), gets only its
        position and yaw stored -- its ``update`` would change nothing else and its status
        already shows its state.
        """
        if now <= self._ready_until_s + 1.0:
            self._start_up(now)
        s = self.state
        pos = s[:, dynamics.POS].tolist()
        vel = s[:, dynamics.VEL].tolist()
        yaw = s[:, dynamics.YAW].tolist()
        low = (s[:, dynamics.POS.start + 2] >= -AIR_UP_M).tolist()  # ground_up <= _AIR_UP_M
        quiet = self._quiet
        eps = self.endpoints
        for i, ap in enumerate(self.autopilots):
            if (
                quiet[i]
                and low[i]
                and not ap.armed
                and ap.landed_state == ON_GROUND
                and not ap.dirty
                and not ap.events
                and not eps[i].counters
            ):
                ap.pos_ned_m = tuple(pos[i])
                ap.yaw_rad = yaw[i]
                continue
            ap.update(now, tuple(pos[i]), tuple(vel[i]), yaw[i])
            if ap.dirty:
                self._apply_command(i, now)
            self._refresh_status(i)
            if ap.events:
                eps[i].drain_events()
            quiet[i] = True

    def _start_up(self, now: float) -> None:
        """The start-up delays: the origin mask and the pre-arm bits (vehiclesim.autopilot)."""
        for i, ap in enumerate(self.autopilots):
            self.origin_set[i] = ap.origin_set(now)
            self.statuses[i].prearm_ok = ap.prearm_ok(now)
        self._ready_until_s = max(ap.ready_until_s for ap in self.autopilots)

    def _refresh_status(self, i: int) -> None:
        ap = self.autopilots[i]
        st = self.statuses[i]
        armed = ap.armed
        if armed != st.armed:
            self.armed[i] = armed
            st.armed = armed
        mode = ap.mode
        if ap.is_px4:
            flags = 1 | 16 | (4 | 8 if mode.behaviour != pers.Behaviour.IDLE else 64)
        else:
            flags = 0x59
        st.base_mode = flags | (128 if armed else 0)
        st.custom_mode = mode.custom_mode
        st.system_status = (
            mavlink.MAV_STATE_CRITICAL
            if ap.failsafe
            else (mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY)
        )
        st.landed_state = ap.landed_state
        st.sensors_failed = int(ap.params.get("SIM_SENSOR_FAIL", 0.0))
        c = self.endpoints[i].counters
        st.dropped = sum(c.values()) if c else 0

    def _apply_command(self, i: int, now: float) -> None:
        ap = self.autopilots[i]
        c = ap.command(now)
        self.cmd.set(i, c, float(self.state[i, dynamics.YAW]))
