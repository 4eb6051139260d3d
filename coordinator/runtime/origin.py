"""The swarm frame's origin across processes.

Positions enter the law in one swarm frame (:class:`coordinator.law.geodesy.SwarmFrame`). With no
origin in the swarm file, the frame takes vehicle 1's EKF origin; the process hosting vehicle 1
announces it on the bus (:data:`SWARM_ORIGIN_COMMAND`, once when known, then in answer to
:data:`SWARM_ORIGIN_REQUEST`), and a process waiting for the origin asks once a second: no
traffic once every process has it.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable
from typing import Any

from coordinator.bus.codec import CommandMsg
from coordinator.bus.session import Bus
from coordinator.errors import FormupError
from coordinator.law.geodesy import Geodetic, SwarmFrame
from coordinator.link.autopilot import Autopilot
from coordinator.runtime.clock import Clock

#: the bus command that carries vehicle 1's origin to the processes hosting the other vehicles
SWARM_ORIGIN_COMMAND = "swarm_origin"
#: the request a process waiting for the swarm origin sends once a second
SWARM_ORIGIN_REQUEST = "swarm_origin?"


class OriginExchange:
    """This process's side of the exchange for ``frame`` (None: the links have no swarm frame)."""

    def __init__(
        self, bus: Bus, process_id: str, frame: SwarmFrame | None, clock: Clock,
        say: Callable[[str], None],
    ) -> None:  # fmt: skip
        self.bus = bus
        self.process_id = process_id
        self.frame = frame
        self.clock = clock
        self._say = say
        self._clash = False

    def announces(self) -> bool:
        """This process took the swarm origin from a vehicle it hosts (vehicle 1's origin, no
        origin in the swarm file): it tells the processes hosting the others."""
        f = self.frame
        return f is not None and f.origin is not None and f.origin_source.startswith("vehicle")

    def waiting(self) -> bool:
        """The links share a swarm frame whose origin is not known yet."""
        return self.frame is not None and self.frame.origin is None

    def publish(self) -> None:
        """Announce the origin (call when :meth:`announces`)."""
        o = self.frame.origin if self.frame is not None else None
        if o is None:
            return
        args = {"lat_deg": o.lat_deg, "lon_deg": o.lon_deg, "alt_m": o.alt_m}
        self._publish(SWARM_ORIGIN_COMMAND, args)

    def _publish(self, command: str, args: dict[str, Any]) -> None:
        with contextlib.suppress(FormupError):
            cid = f"{self.process_id}-{command}"
            now = self.clock.now_s()
            self.bus.publish_command(CommandMsg(command, cid, args, self.process_id, now))

    def on_command(self, msg: CommandMsg) -> bool:
        """Handle ``msg`` if it is part of the exchange (True), else leave it (False)."""
        if msg.command == SWARM_ORIGIN_COMMAND:
            self._adopt(msg)
            return True
        if msg.command == SWARM_ORIGIN_REQUEST:
            if msg.source != self.process_id and self.announces():
                self.publish()
            return True
        return False

    def _adopt(self, msg: CommandMsg) -> None:
        f = self.frame
        if f is None or f.shared_local or msg.source == self.process_id:
            return
        try:
            origin = Geodetic(float(msg.args["lat_deg"]), float(msg.args["lon_deg"]),
                              float(msg.args["alt_m"]))  # fmt: skip
        except (KeyError, TypeError, ValueError):
            return
        if not f.adopt(origin, "vehicle 1's origin (announced)") and not self._clash:
            self._clash = True
            self._say(f"swarm origin: another process announces {origin}, this one has "
                      f"{f.origin} ({f.origin_source}); keeping this one")  # fmt: skip

    async def ask_until_known(self, ap: Autopilot) -> None:
        """Once a second until the vehicle's origin is known: ask for the swarm origin (the
        process hosting vehicle 1 answers with it)."""
        while not ap.link.origin_known and self.waiting():
            self._publish(SWARM_ORIGIN_REQUEST, {})
            await asyncio.sleep(1.0)
