"""The coordinator's MAVLink link to each vehicle.

connection  parse connection strings (udpin/udpout/tcp/serial)
transport   the byte transport contract (on_data, send, close, counters)
udp         one UDP socket per vehicle (small receive buffer), locked to its peer
reactor     one epoll set per loop for the UDP sockets; steps queued after its drain
streams     TCP, serial (reader thread)
vehicle     VehicleLink: heartbeat, lifecycle, receive, setpoints, loss watchdog
requests    expectations, commands with ACK and retries, params (VehicleLink inherits it)
health      rates, counts and counters in one LinkHealth snapshot (VehicleLink inherits it)
linkconfig  LinkConfig, the link's parameters
linkerrors  LinkTimeout, CommandTimeout, CommandRejected (one class per result), VehicleLost
translate   messages -> frozen VehicleState
flight      FlightConfig, AttitudeTarget, thrust semantics, the hover-thrust estimate
readiness   whether a vehicle may arm, and the bounded wait for it
keepalive   one timer per loop re-sending each Autopilot's last target
autopilot   Autopilot: the one flight interface over a VehicleLink
profiles    PX4 / ArduPilot behind that interface; autopilot_for, connect_vehicle

The codec (pymavlink with robust parsing, counters, the fixed-layout fast path, signing) is
:mod:`mavcodec`, which vehiclesim uses too.
"""

from coordinator.link.autopilot import Autopilot
from coordinator.link.connection import ConnectionSpec, parse_connection
from coordinator.link.flight import AttitudeTarget, FlightConfig
from coordinator.link.health import LinkHealth
from coordinator.link.linkconfig import LinkConfig
from coordinator.link.linkerrors import CommandRejected, CommandTimeout, LinkTimeout, VehicleLost
from coordinator.link.profiles import (
    ArduPilotAutopilot,
    Px4Autopilot,
    autopilot_for,
    connect_vehicle,
)
from coordinator.link.translate import VehicleState
from coordinator.link.vehicle import VehicleLink

__all__ = [
    "ArduPilotAutopilot",
    "AttitudeTarget",
    "Autopilot",
    "CommandRejected",
    "CommandTimeout",
    "ConnectionSpec",
    "FlightConfig",
    "LinkConfig",
    "LinkHealth",
    "LinkTimeout",
    "Px4Autopilot",
    "VehicleLink",
    "VehicleLost",
    "VehicleState",
    "autopilot_for",
    "connect_vehicle",
    "parse_connection",
]
