"""The link's errors: an awaited reply that did not come, a command unanswered or rejected (one
class per MAV_RESULT), a vehicle lost.
"""

from __future__ import annotations

from coordinator.errors import FormupError

MAV_RESULT_NAMES = {
    0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
    5: "IN_PROGRESS", 6: "CANCELLED", 7: "COMMAND_LONG_ONLY", 8: "COMMAND_INT_ONLY",
    9: "COMMAND_UNSUPPORTED_MAV_FRAME",
}  # fmt: skip


class LinkTimeout(FormupError):
    """No awaited answer from ``vehicle`` within ``waited_s`` seconds."""

    def __init__(self, vehicle: str, waited_s: float, what: str = "reply") -> None:
        self.vehicle = vehicle
        self.waited_s = waited_s
        self.what = what
        super().__init__(f"{vehicle}: no {what} within {waited_s:.2f} s")


class CommandTimeout(LinkTimeout):
    """A COMMAND_LONG got no COMMAND_ACK after ``attempts`` sends (``waited_s`` in total)."""

    def __init__(self, vehicle: str, command: int, attempts: int, waited_s: float) -> None:
        self.command = command
        self.attempts = attempts
        super().__init__(vehicle, waited_s, f"COMMAND_ACK for command {command} ({attempts} sends)")


class CommandRejected(FormupError):
    """COMMAND_ACK with a result other than ACCEPTED; ``result`` is the MAV_RESULT code."""

    def __init__(self, command: int, result: int, vehicle: str = "") -> None:
        self.command = command
        self.result = result
        self.result_name = MAV_RESULT_NAMES.get(result, str(result))
        self.vehicle = vehicle
        super().__init__(f"{vehicle}: command {command} rejected: MAV_RESULT_{self.result_name}")


class CommandTemporarilyRejected(CommandRejected):
    """MAV_RESULT_TEMPORARILY_REJECTED (1): retry later may work."""


class CommandDenied(CommandRejected):
    """MAV_RESULT_DENIED (2)."""


class CommandUnsupported(CommandRejected):
    """MAV_RESULT_UNSUPPORTED (3)."""


class CommandFailed(CommandRejected):
    """MAV_RESULT_FAILED (4)."""


class VehicleLost(FormupError):
    """No HEARTBEAT from ``vehicle`` for ``waited_s`` seconds."""

    def __init__(self, vehicle: str, waited_s: float) -> None:
        self.vehicle = vehicle
        self.waited_s = waited_s
        super().__init__(f"{vehicle}: lost (no heartbeat for {waited_s:.2f} s)")


_REJECTED_BY_RESULT: dict[int, type[CommandRejected]] = {
    1: CommandTemporarilyRejected, 2: CommandDenied, 3: CommandUnsupported, 4: CommandFailed,
}  # fmt: skip


def rejection(command: int, result: int, vehicle: str = "") -> CommandRejected:
    """The typed error for a non-ACCEPTED MAV_RESULT."""
    return _REJECTED_BY_RESULT.get(result, CommandRejected)(command, result, vehicle)
