"""The link's parameters (:class:`LinkConfig`): ids, rates, timeouts and retries, the peer lock,
signing, the swarm frame and origin, the velocity source.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from coordinator.law import geodesy
from coordinator.link.posvel import DEFAULT_TAU_S


@dataclass(frozen=True)
class LinkConfig:
    """Link parameters (seconds, hertz; ids are MAVLink system/component ids)."""

    gcs_system_id: int = 255
    gcs_component_id: int = 190
    heartbeat_rate_hz: float = 1.0
    lost_timeout_s: float = 1.5
    command_timeout_s: float = 0.5
    command_attempts: int = 3
    in_progress_timeout_s: float = 5.0
    param_timeout_s: float = 0.5
    param_attempts: int = 3
    rate_window_s: float = 1.0
    fast_codec: bool = True
    target_system: int = 0  # 0: the first autopilot HEARTBEAT chooses it
    target_component: int = 1
    # issue 16 (see coordinator/link/udp.py and signing.py): a UDP link locks to the
    # address whose autopilot HEARTBEAT (target_system, target_component) came first and moves
    # only after the peer has been silent this long; frames of other (system, component) pairs
    # than the target's (target_component and extra_components) are dropped and counted
    peer_silence_s: float = 3.0
    extra_components: tuple[int, ...] = ()
    signing_key: bytes | None = field(default=None, repr=False)  # 32 bytes: MAVLink 2 signing
    signing_link_id: int = 0
    #: the swarm frame shared by the process's links (None: this vehicle's own local frame)
    frame: geodesy.SwarmFrame | None = None
    #: this vehicle's origin becomes the swarm origin when the frame has none (vehicle 1)
    adopt_origin: bool = False
    #: where that vehicle's origin is in the swarm frame (north, east used; m)
    adopt_at_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: while the origin is unknown, GPS_GLOBAL_ORIGIN and HOME_POSITION are requested this often
    origin_request_period_s: float = 1.0
    #: called with each new link before it opens (coordinator.link.tlog.TlogSet.attach)
    on_link: Callable[[Any], None] | None = None
    #: horizontal velocity: "autopilot" (LOCAL_POSITION_NED vx, vy) or "position" (the filtered
    #: derivative of its position, coordinator.link.posvel; time constant velocity_tau_s)
    velocity_source: str = "autopilot"
    velocity_tau_s: float = DEFAULT_TAU_S
