"""What a simulated fleet is made of: the frozen :class:`FleetConfig` and its derived numbers.

Units: rates in Hz, positions in m (NED, the fleet's world frame), the home in degrees and m
AMSL. System ids: vehicle ``i`` has ``1 + (sysid_base - 1 + i) mod 254`` -- beyond 254 vehicles
the ids repeat; every vehicle has its own UDP port, so a ground station with one link per port
still tells them apart. :class:`vehiclesim.fleet.Fleet` validates the fields it cannot check
here (the personality's parameters, the telemetry encoder) when it starts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from coordinator.errors import FormupError
from vehiclesim.gcslink import GCS_REMOTE
from vehiclesim.params import InnerLoopGains, VehicleParams

PX4_HOME = (47.397742, 8.545594, 488.0)  # PX4 SITL's default home (lat deg, lon deg, alt m)


@dataclass(frozen=True)
class FleetConfig:
    """Everything a fleet needs; ``bind_port_base = 0`` binds ephemeral ports (tests)."""

    count: int = 1
    autopilot: str = "px4"
    sysid_base: int = 1
    bind_host: str = "127.0.0.1"
    bind_port_base: int = 14580
    remote_host: str = "127.0.0.1"
    remote_port_base: int | None = 14540  # None: listen only, answer whoever talks first
    physics_rate_hz: float = 250.0
    supervisor_rate_hz: float = 50.0
    realtime_factor: float = 1.0
    lockstep: bool = False
    positions_ned_m: tuple[tuple[float, float, float], ...] | None = None
    spacing_m: float = 2.0
    home_lat_deg: float = PX4_HOME[0]
    home_lon_deg: float = PX4_HOME[1]
    home_alt_m: float = PX4_HOME[2]
    hover_thrust: float = 0.5
    params: tuple[tuple[str, float], ...] = ()
    vehicle: VehicleParams | None = None
    gains: InnerLoopGains = field(default_factory=InnerLoopGains)
    inner_loop: str | None = None  # vehiclesim.inner model; None: the personality's
    report_interval_s: float = 10.0
    seed: int = 0
    # the estimator error added to what the vehicles report, not to the dynamics
    # (vehiclesim.estimator.MODELS: "none", "px4-sih", "px4-sih-trim", "ardupilot-sitl")
    estimator: str = "none"
    # the autopilot flies its attitude estimate, off the truth by the estimator model's tilt
    # error (vehiclesim.estimator.TiltError): unlike ``estimator``, this changes the dynamics
    estimator_tilt: bool = False
    telemetry_encoder: str = "auto"  # "auto", "batch" (numpy) or "pymavlink" (reference)
    # in real time (run, not lockstep): each vehicle's datagram of a tick leaves at its own phase
    # within the tick, as independent autopilots' do; False: all at the tick's end (see _tick)
    pace_telemetry: bool = True
    # PX4 SITL's GCS link (gcslink.GcsLinks): vehicle i binds gcs_bind_port_base + i (18570 + i;
    # 0: ephemeral ports) and sends to gcs_remote (127.0.0.1:14550); None: no GCS link
    gcs_bind_port_base: int | None = None
    gcs_remote: tuple[str, int] = GCS_REMOTE
    # in step with the ground station (vehiclesim.sync): the lockstep loop, each tick after
    # telemetry held until the flying vehicles' answers are in (at most sync_timeout_s of wall
    # time), at most sync_max_speed times real time
    sync_gcs: bool = False
    sync_timeout_s: float = 0.5
    sync_max_speed: float = math.inf

    def sysid(self, i: int) -> int:
        """System id of vehicle ``i`` (1..254, wrapping past 254: MAVLink keeps 255 for ground
        stations, and a coordinator refuses a vehicle with its own id)."""
        return 1 + (self.sysid_base - 1 + i) % 254

    def start_positions(self) -> np.ndarray:
        """(N, 3) NED start positions: given, or a line along east ``spacing_m`` apart."""
        if self.positions_ned_m is not None:
            pos = np.asarray(self.positions_ned_m, dtype=float).reshape(-1, 3)
            if len(pos) != self.count:
                raise FormupError(f"{len(pos)} initial positions for {self.count} vehicles")
            return pos
        pos = np.zeros((self.count, 3))
        pos[:, 1] = np.arange(self.count) * self.spacing_m
        return pos
