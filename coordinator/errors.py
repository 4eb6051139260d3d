"""The one root of formup's errors and its narrow subclasses.

Every error carries the fields a caller needs to act on it; ``str(error)`` is one line
that a CLI prints without a traceback.
"""

from __future__ import annotations


class FormupError(Exception):
    """Root of every error formup raises on purpose."""


class ConfigError(FormupError):
    """A configuration file (or an in-code configuration) is malformed.

    ``path`` is the file (or ``"<input>"``), ``field`` the dotted field, ``reason`` what is wrong.
    """

    def __init__(self, path: str, field: str, reason: str) -> None:
        self.path = path
        self.field = field
        self.reason = reason
        super().__init__(f"{path}: {field}: {reason}")


class GraphError(FormupError):
    """A communication graph cannot serve the formation (disconnected, leader unreachable...)."""


class FormationError(FormupError):
    """Formation offsets are inconsistent or do not fit the swarm."""


class GainError(FormupError):
    """A gain or saturation level breaks a stability condition; ``gain`` names it."""

    def __init__(self, gain: str, reason: str) -> None:
        self.gain = gain
        self.reason = reason
        super().__init__(f"{gain}: {reason}")
