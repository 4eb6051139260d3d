"""One swarm frame on the link: each vehicle's LOCAL_POSITION_NED through its own origin.

The tracker is fed real pymavlink messages; the link is driven by a pymavlink peer on a real
127.0.0.1 UDP socket (origin requests out, position targets back in the vehicle's own frame).
"""

from __future__ import annotations

import asyncio
import math
import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from coordinator.errors import FormupError
from coordinator.law import geodesy as geo
from coordinator.link.linkconfig import LinkConfig
from coordinator.link.translate import HOME_FALLBACK_S, StateTracker
from coordinator.link.vehicle import VehicleLink

SWARM_ORIGIN = geo.Geodetic(47.397742, 8.545594, 488.0)
_mav = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)


def _e7(g: geo.Geodetic) -> tuple[int, int, int]:
    return round(g.lat_deg * 1e7), round(g.lon_deg * 1e7), round(g.alt_m * 1000)


def _local(x: float, y: float, z: float, v: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> object:
    return mavlink.MAVLink_local_position_ned_message(1000, x, y, z, *v)


def _origin_msg(g: geo.Geodetic) -> object:
    return mavlink.MAVLink_gps_global_origin_message(*_e7(g), 0)


def _home_msg(g: geo.Geodetic, xyz: tuple[float, float, float]) -> object:
    return mavlink.MAVLink_home_position_message(*_e7(g), *xyz, [1, 0, 0, 0], 0, 0, 0, 0)


def _heartbeat() -> object:
    return mavlink.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3)


def _fold(tr: StateTracker, msg: object, t_s: float = 0.0) -> None:
    assert tr.fold(msg.get_type(), msg, t_s)  # type: ignore[attr-defined]


def test_positions_are_nan_until_the_origin_then_local_plus_the_origins_offset() -> None:
    tr = StateTracker(2, frame=geo.SwarmFrame(origin=SWARM_ORIGIN))
    _fold(tr, _local(1.0, 2.0, -3.0, (0.5, -0.25, 0.1)))
    s = tr.state
    assert s.has_position and not s.origin_known and all(map(math.isnan, s.pos_ned_m))
    assert s.pos_local_ned_m == (1.0, 2.0, -3.0)
    own = geo.shift(SWARM_ORIGIN, [0.0, 5.0, 0.0])  # it stands 5 m east of the swarm origin
    _fold(tr, _origin_msg(own))
    _fold(tr, _local(1.0, 2.0, -3.0, (0.5, -0.25, 0.1)))
    s = tr.state
    assert s.origin_known and "+5.00 m E" in s.origin_status
    # degE7 rounding of the origin: <= 0.6 cm north, 0.4 cm east
    assert s.pos_ned_m == pytest.approx((1.0, 7.0, -3.0), abs=0.007)
    assert s.vel_ned_mps == pytest.approx((0.5, -0.25, 0.1), abs=1e-5)  # rotated by ~1e-6 rad
    assert s.pos_local_ned_m == (1.0, 2.0, -3.0)


def test_home_stands_in_for_the_origin_only_after_the_fallback_and_ignores_its_jitter() -> None:
    tr = StateTracker(2, frame=geo.SwarmFrame(origin=SWARM_ORIGIN))
    own = geo.shift(SWARM_ORIGIN, [3.0, 0.0, 0.0])
    home = geo.shift(own, [0.2, 0.1, 0.0])  # home 0.2 m N, 0.1 m E of the origin
    _fold(tr, _heartbeat(), 10.0)
    _fold(tr, _home_msg(home, (0.2, 0.1, 0.0)), 10.5)
    assert tr.state.origin is None  # GPS_GLOBAL_ORIGIN may still come
    _fold(tr, _heartbeat(), 10.0 + HOME_FALLBACK_S)
    s = tr.state
    assert s.origin is not None
    assert geo.offset_ned_m(s.origin, own) == pytest.approx((0.0, 0.0, 0.0), abs=0.01)
    first = s.origin
    _fold(tr, _home_msg(geo.shift(home, [0.03, 0.0, 0.0]), (0.2, 0.1, 0.0)), 14.0)  # 3 cm noise
    assert tr.state.origin == first
    _fold(tr, _origin_msg(own), 15.0)  # the origin itself: it wins
    assert tr.state.origin == geo.Geodetic.from_e7(*_e7(own))
    _fold(tr, _home_msg(geo.shift(home, [5.0, 0.0, 0.0]), (0.2, 0.1, 0.0)), 16.0)
    assert tr.state.origin == geo.Geodetic.from_e7(*_e7(own))  # homes are ignored from now on


def test_vehicle_1_gives_the_swarm_origin_the_others_wait_for_it() -> None:
    frame = geo.SwarmFrame()
    t1 = StateTracker(1, frame=frame, adopt_origin=True)
    t2 = StateTracker(2, frame=frame)
    own2 = geo.shift(SWARM_ORIGIN, [0.0, 5.0, 0.0])
    _fold(t2, _origin_msg(own2))
    _fold(t2, _local(0.0, 0.0, 0.0))
    assert not t2.state.origin_known and "waiting for the swarm origin" in t2.state.origin_status
    _fold(t1, _origin_msg(SWARM_ORIGIN))
    _fold(t1, _local(0.0, 0.0, 0.0))
    assert frame.origin == geo.Geodetic.from_e7(*_e7(SWARM_ORIGIN)) and t1.state.origin_known
    _fold(t2, _local(0.5, 0.0, 0.0))
    assert t2.state.pos_ned_m == pytest.approx((0.5, 5.0, 0.0), abs=0.007)
    # vehicle 1 placed at its initial_pos_ned_m (0, 0.1): the swarm origin is 0.1 m west of it
    frame = geo.SwarmFrame()
    t1 = StateTracker(1, frame=frame, adopt_origin=True, adopt_at_ned_m=(0.0, 0.1, 0.0))
    _fold(t1, _origin_msg(SWARM_ORIGIN))
    _fold(t1, _local(0.0, 0.0, -1.0))
    assert t1.state.pos_ned_m == pytest.approx((0.0, 0.1, -1.0), abs=1e-6)
    assert frame.origin is not None
    assert geo.offset_ned_m(frame.origin, geo.Geodetic.from_e7(*_e7(SWARM_ORIGIN))) == (
        pytest.approx((0.0, -0.1, 0.0), abs=1e-6)
    )


def test_an_origin_far_from_the_swarm_is_refused_and_a_shared_frame_is_used_as_reported() -> None:
    tr = StateTracker(2, frame=geo.SwarmFrame(origin=SWARM_ORIGIN, max_offset_m=100.0))
    _fold(tr, _origin_msg(geo.shift(SWARM_ORIGIN, [0.0, 150.0, 0.0])))
    _fold(tr, _local(0.0, 0.0, 0.0))
    s = tr.state
    assert not s.origin_known and "150 m from the swarm origin" in s.origin_status
    assert all(map(math.isnan, s.pos_ned_m))
    # a vehicle whose origin jumps out of the field mid-flight: NaN, never the stale position
    ok = StateTracker(3, frame=geo.SwarmFrame(origin=SWARM_ORIGIN, max_offset_m=100.0))
    _fold(ok, _origin_msg(SWARM_ORIGIN))
    _fold(ok, _local(1.0, 0.0, -2.0))
    assert ok.state.pos_ned_m == pytest.approx((1.0, 0.0, -2.0), abs=0.01)
    _fold(ok, _origin_msg(geo.shift(SWARM_ORIGIN, [500.0, 0.0, 0.0])))
    _fold(ok, _local(1.0, 0.0, -2.0))
    assert not ok.state.origin_known and all(map(math.isnan, ok.state.pos_ned_m))
    shared = StateTracker(2, frame=geo.SwarmFrame("shared_local"))
    assert shared.state.origin_known
    _fold(shared, _local(1.0, 2.0, -3.0))
    assert shared.state.pos_ned_m == (1.0, 2.0, -3.0)


class _Peer:
    """A pymavlink vehicle on a UDP socket: telemetry to the link, everything it gets recorded."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        self.addr: tuple[str, int] | None = None
        self.received: list[object] = []

    def drain(self) -> None:
        while True:
            try:
                data, self.addr = self.sock.recvfrom(65535)
            except BlockingIOError:
                return
            self.received.extend(self.rx.parse_buffer(data) or [])

    def send(self, *msgs: object) -> None:
        if self.addr is not None:
            self.sock.sendto(b"".join(m.pack(_mav) for m in msgs), self.addr)  # type: ignore[attr-defined]


@pytest.mark.timeout(20)
async def test_link_asks_for_the_origin_until_known_and_sends_targets_in_the_vehicle_frame() -> (
    None
):
    peer = _Peer()
    frame = geo.SwarmFrame(origin=SWARM_ORIGIN)
    link = VehicleLink(f"udpout:127.0.0.1:{peer.port}", LinkConfig(target_system=2, frame=frame))
    own = geo.shift(SWARM_ORIGIN, [-2.0, 5.0, 0.0])
    try:
        await link.open()
        t_end = time.monotonic() + 10.0
        while (
            time.monotonic() < t_end
            and len(
                [m for m in peer.received if m.get_type() == "COMMAND_LONG"]  # type: ignore[attr-defined]
            )
            < 4
        ):
            peer.drain()
            peer.send(_heartbeat(), _local(0.0, 0.0, 0.0))
            await asyncio.sleep(0.05)
        asks = [m for m in peer.received if m.get_type() == "COMMAND_LONG"]  # type: ignore[attr-defined]
        assert {(m.command, int(m.param1)) for m in asks} == {  # type: ignore[attr-defined]
            (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN),
            (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION),
        }
        with pytest.raises(FormupError, match="origin"):
            link.send_position_target_local_ned((0.0, 0.0, -2.0))
        peer.send(_origin_msg(own), _local(0.0, 0.0, 0.0))
        for _ in range(100):
            await asyncio.sleep(0.02)
            if link.origin_known:
                break
        assert link.origin_known and link.state.pos_ned_m == pytest.approx((-2, 5, 0), abs=0.01)
        link.send_position_target_local_ned((0.0, 6.0, -2.0), vel_ned_mps=(1.0, 0.0, 0.0))
        await asyncio.sleep(1.5)  # one more watchdog round: no origin request once known
        peer.drain()
        (tgt,) = [m for m in peer.received if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]  # type: ignore[attr-defined]
        assert (tgt.vx, tgt.vy, tgt.vz) == pytest.approx((1.0, 0.0, 0.0), abs=1e-5)  # type: ignore[attr-defined]
        peer.received.clear()
        await asyncio.sleep(1.2)
        link.send_position_target_local_ned((0.0, 6.0, -2.0))
        await asyncio.sleep(0.1)
        peer.drain()
        assert not [m for m in peer.received if m.get_type() == "COMMAND_LONG"]  # type: ignore[attr-defined]
        (tgt,) = [m for m in peer.received if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]  # type: ignore[attr-defined]
        # the swarm's (0, 6, -2) is (2, 1, -2) in the vehicle's own frame (origin at (-2, 5))
        assert (tgt.x, tgt.y, tgt.z) == pytest.approx((2.0, 1.0, -2.0), abs=0.01)  # type: ignore[attr-defined]
    finally:
        await link.close()
        peer.sock.close()
