"""PX4 SITL's second MAVLink link per vehicle: the ground station's (QGroundControl, MAVProxy).

Vehicle ``i`` binds UDP port :data:`GCS_BIND_PORT_BASE` + ``i`` and sends to :data:`GCS_REMOTE`
at the :data:`GCS_RATES_HZ` rates (Hz), beside the API link of :mod:`vehiclesim.endpoint`.
"""

from __future__ import annotations

import contextlib
import socket
from collections.abc import Callable

import numpy as np

from vehiclesim import autopilot as apl
from vehiclesim import personality as pers
from vehiclesim import telemetry as tel
from vehiclesim.endpoint import Endpoint
from vehiclesim.schedule import Schedule
from vehiclesim.snapshot import Snapshot, VehicleStatus

#: PX4 SITL's GCS link ("Normal" mode), as measured on ../shared/px4-sitl with SIH (rates of the
#: messages vehiclesim has; the SITL's high link data rate scales its Normal rates up to ~50 Hz)
GCS_RATES_HZ: dict[int, float] = {
    pers.MSG_HEARTBEAT: 1.0,
    pers.MSG_SYS_STATUS: 1.0,
    pers.MSG_EXTENDED_SYS_STATE: 1.0,
    pers.MSG_ATTITUDE: 50.0,
    pers.MSG_ATTITUDE_QUATERNION: 50.0,
    pers.MSG_LOCAL_POSITION_NED: 50.0,
    pers.MSG_GLOBAL_POSITION_INT: 50.0,
    pers.MSG_HOME_POSITION: 0.5,
    pers.MSG_BATTERY_STATUS: 0.5,
    pers.MSG_ATTITUDE_TARGET: 50.0,
}
GCS_BIND_PORT_BASE = 18570  # PX4 SITL: instance i's GCS link binds 18570 + i ...
GCS_REMOTE = ("127.0.0.1", 14550)  # ... and sends to 14550 (every instance: one ground station)


class GcsLinks:
    """PX4 SITL's second MAVLink link per vehicle: the ground station's (QGroundControl, MAVProxy).

    Vehicle ``i`` binds ``sockets[i]`` (PX4: 18570 + i) and sends to ``remote`` (PX4: 14550) at
    the :data:`GCS_RATES_HZ` rates, with its own sequence numbers, its own message intervals and
    its own remote (the source of the first datagram that arrives, as on the API link).
    Datagrams from the ground station go through one :class:`Endpoint` per vehicle on the same
    autopilot (commands, parameters, heartbeats, SET_MESSAGE_INTERVAL for this link only).
    :meth:`tick` (once per physics tick) reads what arrived and sends what is due.
    """

    def __init__(
        self,
        autopilots: list[apl.Autopilot],
        sockets: list[socket.socket],
        remote: tuple[str, int] | None,
        snapshot: Callable[[], Snapshot],
        statuses: list[VehicleStatus],
        sysids: np.ndarray,
    ) -> None:
        n = len(autopilots)
        self.schedule = Schedule(n, GCS_RATES_HZ)
        self.seq = np.zeros(n, dtype=np.int64)
        self.remote_known = np.zeros(n, dtype=bool)
        self.pending: set[int] = set()
        self.snapshot = snapshot
        self.statuses = statuses
        self.sysids = sysids
        self.endpoints = [
            Endpoint(
                i, ap, sock, remote, self.schedule, snapshot, statuses[i],
                seq=self.seq, remote_known=self.remote_known, pending=self.pending,
            )
            for i, (ap, sock) in enumerate(zip(autopilots, sockets, strict=True))
        ]  # fmt: skip

    def tick(self, now_s: float) -> None:
        """Handle the ground station's datagrams, then send this link's telemetry due now."""
        for ep in self.endpoints:
            ep.poll(now_s)
        due = self.schedule.due(now_s)
        due &= self.remote_known[:, None]
        if due.any():
            packed = tel.pack_due(
                due, self.snapshot(), self.statuses, self.seq, self.sysids, self._fallback
            )
            eps = self.endpoints
            mv = memoryview(packed.buffer)
            for i, a, b, k in zip(
                packed.vehicle.tolist(), packed.start.tolist(), packed.end.tolist(),
                packed.count.tolist(), strict=True,
            ):  # fmt: skip
                eps[i].send_block(mv[a:b], k)
        for i in sorted(self.pending):
            self.endpoints[i].flush()
        self.pending.clear()

    def _fallback(self, msg_id: int, i: int, seq: int) -> bytes:
        tx = self.endpoints[i].tx
        tx.seq = seq
        return tel.build(msg_id, i, self.snapshot(), tx, self.statuses[i]).pack(tx)

    def close(self) -> None:
        for ep in self.endpoints:
            with contextlib.suppress(OSError):
                ep.sock.close()
