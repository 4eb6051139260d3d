"""The one root of formup's errors, its narrow subclasses, and the CLI's exit statuses.

Every error carries the fields a caller needs to act on it; ``str(error)`` is one line
that a CLI prints without a traceback.

Exit statuses (documented in README.md, "Exit statuses"); :func:`exit_code` maps an error to one:

====  =======================================================================================
0     done (a mission flown to its end, or stopped by Ctrl-C with every vehicle landed)
1     internal error: a bug in formup (the one line says so; ``--debug`` shows the traceback)
2     configuration or command line: a file, a field, an option
3     vehicle or link: a port in use, no heartbeat, a wrong system id, a vehicle not ready,
      a command the autopilot refused
4     mission failed: a step failed or was rejected (the swarm held or landed as its policy says)
5     swarm not reachable: no coordinator or agent answered on Zenoh within ``--timeout``
130   interrupted (Ctrl-C) before anything flew
====  =======================================================================================
"""

from __future__ import annotations

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_CONFIG = 2
EXIT_VEHICLE = 3
EXIT_MISSION = 4
EXIT_SWARM = 5
EXIT_INTERRUPTED = 130

#: the exit status of an error raised in a package that does not set ``exit_code`` itself
_BY_PACKAGE = (
    ("coordinator.link.", EXIT_VEHICLE),
    ("vehiclesim.", EXIT_VEHICLE),
    ("coordinator.bus.", EXIT_SWARM),
)


class FormupError(Exception):
    """Root of every error formup raises on purpose (``exit_code``: see the module docstring;
    a subclass without its own is mapped by its package, else 2)."""

    exit_code: int | None = None


class ConfigError(FormupError):
    """A configuration file (or an in-code configuration) is malformed.

    ``path`` is the file (or ``"<input>"``), ``field`` the dotted field, ``reason`` what is wrong.
    """

    exit_code = EXIT_CONFIG

    def __init__(self, path: str, field: str, reason: str) -> None:
        self.path = path
        self.field = field
        self.reason = reason
        super().__init__(f"{path}: {field}: {reason}")


class GraphError(FormupError):
    """A communication graph cannot serve the formation (disconnected, leader unreachable...)."""

    exit_code = EXIT_CONFIG


class FormationError(FormupError):
    """Formation offsets are inconsistent or do not fit the swarm."""

    exit_code = EXIT_CONFIG


class GainError(FormupError):
    """A gain or saturation level breaks a stability condition; ``gain`` names it."""

    exit_code = EXIT_CONFIG

    def __init__(self, gain: str, reason: str) -> None:
        self.gain = gain
        self.reason = reason
        super().__init__(f"{gain}: {reason}")


class VehicleError(FormupError):
    """A vehicle or its link cannot serve: unreachable, a wrong system id, not ready..."""

    exit_code = EXIT_VEHICLE


class MissionFailed(FormupError):
    """A mission stopped at a failed step (``step`` its label, ``reason`` why); the swarm did
    what the step's policy says (``policy``: hold or land)."""

    exit_code = EXIT_MISSION

    def __init__(self, step: str, reason: str, policy: str = "land") -> None:
        self.step, self.reason, self.policy = step, reason, policy
        super().__init__(f"mission failed at step {step}: {reason}")


class SwarmUnreachable(FormupError):
    """Nothing answered on Zenoh: ``swarm`` by name, on ``endpoints``, ``missing`` what was
    waited for (the coordinator, agents), within ``waited_s``."""

    exit_code = EXIT_SWARM

    def __init__(self, swarm: str, endpoints: str, missing: str, waited_s: float) -> None:
        self.swarm, self.endpoints, self.missing = swarm, endpoints, missing
        self.waited_s = waited_s
        super().__init__(
            f"swarm {swarm!r} on {endpoints}: no {missing} within {waited_s:.0f} s "
            "(is `formup run` up, with the same swarm name and Zenoh endpoint?)"
        )


def exit_code(exc: BaseException) -> int:
    """The CLI's exit status for ``exc`` (see the module docstring)."""
    if isinstance(exc, KeyboardInterrupt):
        return EXIT_INTERRUPTED
    if not isinstance(exc, FormupError):
        return EXIT_INTERNAL
    code = type(exc).exit_code
    if code is not None:
        return code
    module = type(exc).__module__ + "."
    for prefix, pkg_code in _BY_PACKAGE:
        if module.startswith(prefix):
            return pkg_code
    return EXIT_CONFIG


def leaves(exc: BaseException) -> list[BaseException]:
    """The errors inside ``exc``: itself, or every leaf of an (ExceptionGroup) tree, in order,
    without the cancellations that a task group adds around the real error."""
    if isinstance(exc, BaseExceptionGroup):
        out: list[BaseException] = []
        for e in exc.exceptions:
            out += leaves(e)
        # asyncio.CancelledError is a BaseException (this module imports no asyncio: the law
        # imports it), KeyboardInterrupt is kept
        real: list[BaseException] = [
            e for e in out if isinstance(e, (Exception, KeyboardInterrupt))
        ]
        return real or out
    return [exc]
