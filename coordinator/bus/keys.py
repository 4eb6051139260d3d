"""Every Zenoh key expression formup uses, built in this one module.

Keyspace (``<swarm>`` and ``<id>`` are validated single chunks, never wildcards)::

    formup/<swarm>/vehicle/<id>/state      VehicleStateMsg, high rate, latest wins
    formup/<swarm>/vehicle/<id>/setpoint   SetpointMsg, high rate, latest wins
    formup/<swarm>/vehicle/<id>/status     StatusMsg, ~1-5 Hz
    formup/<swarm>/alive/<id>              liveliness token of each agent (or mission, dashboard)
    formup/<swarm>/mission/command         CommandMsg from scripts and the dashboard
    formup/<swarm>/mission/event           EventMsg: replies to commands and mission progress
    formup/<swarm>/metrics                 MetricsMsg (formation errors, lambda2, ages, latency)
    formup/<swarm>/snapshot                queryable answering SnapshotMsg (latest states)

Vehicle ids
-----------
An id is either the swarm's vehicle number -- an ``int`` in 1..:data:`MAX_VEHICLES` (65535),
the vehicle's 1-based ``id`` in the swarm file, *not* its MAVLink system id (system ids repeat
above 254 vehicles: a vehicle is identified by its link and system id together, issue #4) -- or
a string naming the vehicle by its link and system id, ``"<link>-<sysid>"`` (for example
``"udp14540-1"``, :func:`link_vehicle_id`), for agents that know a vehicle only from the wire.
The canonical form is always a ``str``: ``vehicle_id(2) == vehicle_id("2") == "2"``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from coordinator.errors import FormupError

#: first chunk of every formup key
PREFIX = "formup"

#: highest MAVLink system id :func:`link_vehicle_id` takes (255 is the GCS, 0 broadcast)
MAX_SYSID = 254

#: highest vehicle number (the swarm file's 1-based ``id``) a numeric vehicle id may have: a u16,
#: five digits in a key chunk
MAX_VEHICLES = 65535

#: longest swarm name or id, in characters (ids travel in the codec with a u8 length)
MAX_NAME_LEN = 63

_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.\-]*")

#: topics under ``formup/<swarm>/vehicle/<id>/``
VEHICLE_TOPICS = ("state", "setpoint", "status")


class KeyNameError(FormupError):
    """A swarm name or a vehicle/agent id cannot be one chunk of a Zenoh key.

    ``what`` is ``"swarm"``, ``"vehicle id"``, ``"link"`` or ``"key"``; ``value`` is the rejected
    value.
    """

    def __init__(self, what: str, value: object, reason: str) -> None:
        self.what = what
        self.value = value
        self.reason = reason
        super().__init__(f"{what} {value!r}: {reason}")


def _chunk(what: str, value: str) -> str:
    if not value:
        raise KeyNameError(what, value, "empty")
    if len(value) > MAX_NAME_LEN:
        raise KeyNameError(what, value, f"longer than {MAX_NAME_LEN} characters")
    if not _NAME_RE.fullmatch(value):
        raise KeyNameError(
            what, value, "use letters, digits, '_', '.', '-' (starting with a letter or digit)"
        )
    return value


def swarm_name(name: str) -> str:
    """Validate a swarm name (one key chunk: letters, digits, ``_ . -``); returns it unchanged."""
    if not isinstance(name, str):
        raise KeyNameError("swarm", name, "must be a string")
    return _chunk("swarm", name)


def vehicle_id(value: int | str) -> str:
    """Canonical string form of a vehicle (or agent) id.

    ``int`` (or an all-digit string) -> the swarm's vehicle number (1-based ``id`` in the swarm
    file, not a MAVLink system id) in 1..:data:`MAX_VEHICLES`, returned as its decimal string
    without leading zeros; any other string -> validated as one key chunk.
    """
    if isinstance(value, bool):
        raise KeyNameError("vehicle id", value, "a bool is not an id")
    if isinstance(value, int):
        if not 1 <= value <= MAX_VEHICLES:
            raise KeyNameError(
                "vehicle id",
                value,
                f"a vehicle number (the swarm file's id) must be in 1..{MAX_VEHICLES}",
            )
        return str(value)
    if isinstance(value, str):
        if value.isascii() and value.isdigit():
            return vehicle_id(int(_chunk("vehicle id", value)))
        return _chunk("vehicle id", value)
    raise KeyNameError("vehicle id", value, "must be an int or a string")


def link_vehicle_id(link: str, sysid: int) -> str:
    """Id of system ``sysid`` (1..254) seen on link ``link``: ``"<link>-<sysid>"``.

    ``link_vehicle_id("udp14540", 1) == "udp14540-1"``.
    """
    if not isinstance(link, str) or not link:
        raise KeyNameError("link", link, "must be a non-empty string")
    if isinstance(sysid, bool) or not isinstance(sysid, int):
        raise KeyNameError("vehicle id", sysid, "a system id must be an int")
    if not 1 <= sysid <= MAX_SYSID:
        raise KeyNameError("vehicle id", sysid, f"a system id must be in 1..{MAX_SYSID}")
    sys_part = str(sysid)
    return _chunk("vehicle id", f"{_chunk('link', link)}-{sys_part}")


@dataclass(frozen=True)
class SwarmKeys:
    """The key expressions of one swarm. ``SwarmKeys("paper").state(2)`` is
    ``"formup/paper/vehicle/2/state"``."""

    swarm: str

    def __post_init__(self) -> None:
        swarm_name(self.swarm)

    @property
    def root(self) -> str:
        """``formup/<swarm>``."""
        return f"{PREFIX}/{self.swarm}"

    def _vehicle(self, vid: int | str, topic: str) -> str:
        return f"{self.root}/vehicle/{vehicle_id(vid)}/{topic}"

    def state(self, vid: int | str) -> str:
        """``formup/<swarm>/vehicle/<id>/state``."""
        return self._vehicle(vid, "state")

    def setpoint(self, vid: int | str) -> str:
        """``formup/<swarm>/vehicle/<id>/setpoint``."""
        return self._vehicle(vid, "setpoint")

    def status(self, vid: int | str) -> str:
        """``formup/<swarm>/vehicle/<id>/status``."""
        return self._vehicle(vid, "status")

    def alive(self, agent_id: int | str) -> str:
        """``formup/<swarm>/alive/<id>``: an agent's liveliness token."""
        return f"{self.root}/alive/{vehicle_id(agent_id)}"

    @property
    def all_states(self) -> str:
        """``formup/<swarm>/vehicle/*/state`` (subscribe to every vehicle's state)."""
        return f"{self.root}/vehicle/*/state"

    @property
    def all_setpoints(self) -> str:
        """``formup/<swarm>/vehicle/*/setpoint``."""
        return f"{self.root}/vehicle/*/setpoint"

    @property
    def all_status(self) -> str:
        """``formup/<swarm>/vehicle/*/status``."""
        return f"{self.root}/vehicle/*/status"

    @property
    def all_alive(self) -> str:
        """``formup/<swarm>/alive/*`` (liveliness subscription of the whole swarm)."""
        return f"{self.root}/alive/*"

    @property
    def mission_command(self) -> str:
        """``formup/<swarm>/mission/command``."""
        return f"{self.root}/mission/command"

    @property
    def mission_event(self) -> str:
        """``formup/<swarm>/mission/event``: replies to commands and mission progress."""
        return f"{self.root}/mission/event"

    @property
    def metrics(self) -> str:
        """``formup/<swarm>/metrics``."""
        return f"{self.root}/metrics"

    @property
    def everything(self) -> str:
        """``formup/<swarm>/**``: every key of the swarm (the bus recorder's subscription)."""
        return f"{self.root}/**"

    @property
    def snapshot(self) -> str:
        """``formup/<swarm>/snapshot``: the queryable answering the latest swarm snapshot."""
        return f"{self.root}/snapshot"

    def parse_vehicle(self, key: str) -> tuple[str, str]:
        """``"formup/<swarm>/vehicle/<id>/<topic>"`` -> ``(id, topic)``; else KeyNameError."""
        parts = str(key).split("/")
        if (
            len(parts) != 5
            or parts[0] != PREFIX
            or parts[1] != self.swarm
            or parts[2] != "vehicle"
            or parts[4] not in VEHICLE_TOPICS
        ):
            raise KeyNameError("key", key, f"not a vehicle key of swarm {self.swarm!r}")
        return vehicle_id(parts[3]), parts[4]

    def parse_alive(self, key: str) -> str:
        """``"formup/<swarm>/alive/<id>"`` -> ``id``; else KeyNameError."""
        parts = str(key).split("/")
        if len(parts) != 4 or parts[:3] != [PREFIX, self.swarm, "alive"]:
            raise KeyNameError("key", key, f"not an alive key of swarm {self.swarm!r}")
        return vehicle_id(parts[3])
