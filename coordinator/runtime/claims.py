"""Which process flies which vehicle: claims as Zenoh liveliness tokens (issue #15, item 1).

Before a process opens any vehicle's port it declares, for each vehicle it means to fly, a token
``formup/<swarm>/alive/claim-<vehicle>-<t_ms>-<command>.<pid>.<host>`` (``t_ms``: its start,
Unix milliseconds), waits :data:`SETTLE_S` for the others' tokens (liveliness history brings the
existing ones; a process started at the same moment shows up within it), and then compares:
of two claims on one vehicle the earlier (``t_ms``, then the tag) keeps it. The caller then
drops the vehicles it lost (``formup run`` without ``--vehicles``: it hosts what nobody else
does) or stops, naming the vehicle and the other process (an explicit ``--vehicle``). Tokens
vanish with their process, so a vehicle whose agent died can be claimed again.
"""

from __future__ import annotations

import asyncio
import os
import re
import socket
import time
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

PREFIX = "claim-"
#: how long a process waits for the other processes' claims before it opens any port (s)
SETTLE_S = 1.0
_UNSAFE = re.compile(r"[^A-Za-z0-9_.]")


@dataclass(frozen=True, order=True)
class Claim:
    """One process's claim on one vehicle; ordered by (start time, tag)."""

    t_ms: int
    tag: str  #: ``<command>.<pid>.<host>``
    vehicle: str

    @property
    def token(self) -> str:
        return f"{PREFIX}{self.vehicle}-{self.t_ms}-{self.tag}"

    @staticmethod
    def parse(token: str) -> Claim | None:
        """The claim of a liveliness id, None if it is not one."""
        if not token.startswith(PREFIX):
            return None
        parts = token[len(PREFIX) :].split("-", 2)
        if len(parts) != 3 or not parts[1].isdigit():
            return None
        return Claim(int(parts[1]), parts[2], parts[0])

    def describe(self) -> str:
        """``formup agent (pid 1234 on host ground, since 12:01:02)``."""
        command, _, rest = self.tag.partition(".")
        pid, _, host = rest.partition(".")
        since = time.strftime("%H:%M:%S", time.localtime(self.t_ms / 1000.0))
        return f"formup {command} (pid {pid} on host {host}, since {since})"


def own_tag(command: str) -> str:
    """This process's tag: ``<command>.<pid>.<host>`` with only key-safe characters."""
    host = _UNSAFE.sub("_", socket.gethostname())[:16] or "host"
    return f"{_UNSAFE.sub('_', command)[:10] or 'formup'}.{os.getpid()}.{host}"


def is_claim(agent_id: str) -> bool:
    return agent_id.startswith(PREFIX)


async def claim(
    bus: Any, vehicles: Iterable[str], command: str, settle_s: float = SETTLE_S
) -> dict[str, Claim]:
    """Claim ``vehicles`` on ``bus``; returns, for each vehicle another process claimed first,
    that process's claim (this process's claim on it is withdrawn)."""
    t_ms = int(time.time() * 1000)
    tag = own_tag(command)
    mine = {v: Claim(t_ms, tag, v) for v in vehicles}
    watch = bus.watch_alive()
    try:
        for c in mine.values():
            bus.declare_alive(c.token)
        await asyncio.sleep(settle_s)
        lost: dict[str, Claim] = {}
        for agent in list(watch.alive):
            other = Claim.parse(agent)
            if other is None or other.tag == tag or other.vehicle not in mine:
                continue
            if other < mine[other.vehicle] and (
                other.vehicle not in lost or other < lost[other.vehicle]
            ):
                lost[other.vehicle] = other
        for v in lost:
            bus.withdraw_alive(mine[v].token)
        return lost
    finally:
        watch.close()
