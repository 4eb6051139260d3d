"""The bus codec's public API: the messages (:mod:`coordinator.bus.messages`: kinds, fields,
units, checks) and their wire format (:mod:`coordinator.bus.wire` with the JSON bodies in
:mod:`coordinator.bus.wire_json`: a versioned 3-byte header, fixed binary layouts for STATE,
SETPOINT, STATUS and SNAPSHOT, JSON for METRICS, COMMAND and EVENT).

:func:`encode` gives a message's bytes (:class:`BusEncodeError` when a value is out of its wire
range); :func:`decode` and :func:`decode_as` never raise anything but :class:`BusDecodeError`, so
a receive callback counts the error and carries on.
"""

from __future__ import annotations

from coordinator.bus.messages import (
    BusDecodeError,
    BusEncodeError,
    CommandMsg,
    EventMsg,
    Message,
    MetricsMsg,
    MsgKind,
    SetpointMsg,
    SnapshotMsg,
    StateFlags,
    StatusMsg,
    VehicleStateMsg,
    trusted,
)
from coordinator.bus.wire import (
    HEADER,
    MAGIC,
    SETPOINT_BODY,
    STATE_BODY,
    STATUS_BODY,
    VERSION,
    decode,
    decode_as,
    encode,
    peek_kind,
)

__all__ = [
    "HEADER", "MAGIC", "SETPOINT_BODY", "STATE_BODY", "STATUS_BODY", "VERSION",
    "BusDecodeError", "BusEncodeError", "CommandMsg", "EventMsg", "Message", "MetricsMsg",
    "MsgKind", "SetpointMsg", "SnapshotMsg", "StateFlags", "StatusMsg", "VehicleStateMsg",
    "decode", "decode_as", "encode", "peek_kind", "trusted",
]  # fmt: skip
