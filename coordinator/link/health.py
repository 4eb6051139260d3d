"""The link's health: message rates, counts (decoded or not), heartbeat age, codec and transport
counters in one snapshot (:class:`LinkHealth`; :class:`Health`, which
:class:`~coordinator.link.vehicle.VehicleLink` inherits).

Health
------
Only message types something consumes (handlers, the tracker, :meth:`VehicleLink.expect`; every
type while :attr:`VehicleLink.listeners` is non-empty) are decoded; the others are counted
undecoded and still appear in :meth:`VehicleLink.message_counts` and the rates (those counts are
not filtered by system id). Heartbeat age, per-type message rates over the last
``rate_window_s``, codec counters (bad data, truncated datagrams, frames lost from sequence
gaps) and transport counters.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from coordinator.link.requests import MSG_ID
from coordinator.link.transport import Transport
from mavcodec.parser import Codec, MAVLinkMessage

_MSG_NAME: dict[int, str] = {i: name for name, i in MSG_ID.items()}


@dataclass(frozen=True)
class LinkHealth:
    """A health snapshot; rates in Hz over the last window, counters since the link opened."""

    heartbeat_age_s: float
    lost: bool
    rates_hz: dict[str, float]
    frames_in: int
    bad_data: int
    truncated: int
    lost_frames: int
    frames_out: int
    send_dropped: int
    foreign: int = 0  # datagrams from foreign addresses (and before the peer proved itself)
    foreign_ids: int = 0  # frames of other (system, component) ids
    signing_rejected: int = 0  # unsigned, badly signed, replayed or stale frames


@dataclass
class Rates:
    counts: dict[str, int] = field(default_factory=dict)
    prev: dict[str, int] = field(default_factory=dict)
    t_prev_s: float = 0.0
    rates_hz: dict[str, float] = field(default_factory=dict)


class Health:
    """The health queries of :class:`~coordinator.link.vehicle.VehicleLink`."""

    clock: Callable[[], float]
    codec: Codec
    transport: Transport
    heartbeat: MAVLinkMessage | None
    lost: bool
    _t_heartbeat_s: float
    _rates: Rates

    def heartbeat_age_s(self) -> float:
        return self.clock() - self._t_heartbeat_s if self.heartbeat is not None else math.inf

    def rates_hz(self) -> dict[str, float]:
        """Message rates over the last completed window (updated by the watchdog)."""
        return dict(self._rates.rates_hz)

    def message_counts(self) -> dict[str, int]:
        """Messages received from the target per type, including those counted undecoded."""
        counts = dict(self._rates.counts)
        for msgid, n in self.codec.counters.skipped.items():
            name = _MSG_NAME.get(msgid, str(msgid))
            counts[name] = counts.get(name, 0) + n
        return counts

    def health(self) -> LinkHealth:
        c, t = self.codec.counters, self.transport.counters
        return LinkHealth(
            heartbeat_age_s=self.heartbeat_age_s(), lost=self.lost, rates_hz=self.rates_hz(),
            frames_in=c.frames_in, bad_data=c.bad_data, truncated=c.truncated,
            lost_frames=c.lost_frames, frames_out=c.frames_out,
            send_dropped=t.send_dropped + t.send_errors, foreign=t.foreign + t.unproven,
            foreign_ids=c.foreign_ids,
            signing_rejected=self.codec.signing.counters.rejected if self.codec.signing else 0,
        )  # fmt: skip
