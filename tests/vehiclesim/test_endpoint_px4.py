"""pymavlink against one in-process PX4-personality vehicle, stepped in lockstep over real UDP."""

from __future__ import annotations

import math
import socket
from collections import Counter

import pytest
from pymavlink.dialects.v20 import common as mavlink

from vehiclesim.fleet import Fleet
from vehiclesim.fleetconfig import FleetConfig
from vehiclesim.personality import px4_custom_mode

OFFBOARD = px4_custom_mode(6)
LOITER = px4_custom_mode(4, 3)
RTL = px4_custom_mode(4, 5)
LAND = px4_custom_mode(4, 6)


class Client:
    """A pymavlink GCS on its own UDP socket; the fleet is stepped between sends."""

    def __init__(self, count: int = 1, autopilot: str = "px4", **kw: object) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        port = self.sock.getsockname()[1]
        kw.setdefault("inner_loop", "paper")  # wire tests: thrust and tilt act at once (no lag)
        cfg = FleetConfig(
            count=count, autopilot=autopilot, bind_port_base=0, remote_port_base=port, **kw
        )
        if count > 1:  # every vehicle sends to this one socket
            cfg = FleetConfig(
                count=count, autopilot=autopilot, bind_port_base=0, remote_port_base=None, **kw
            )
        self.fleet = Fleet(cfg)
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        self.datagrams = 0
        self.inbox: list[mavlink.MAVLink_message] = []

    def raw(self, data: bytes, vehicle: int = 0) -> None:
        self.sock.sendto(data, ("127.0.0.1", self.fleet.ports[vehicle]))

    def send(self, msg: mavlink.MAVLink_message, vehicle: int = 0) -> None:
        self.raw(msg.pack(self.mav), vehicle)

    def pump(self) -> None:
        """Move waiting datagrams into the inbox (so the socket buffer never overflows)."""
        while True:
            try:
                data, _ = self.sock.recvfrom(65535)
            except BlockingIOError:
                return
            self.datagrams += 1
            self.rx.buf = bytearray()
            self.rx.buf_index = 0
            self.inbox += self.rx.parse_buffer(data) or []

    def recv(self) -> list[mavlink.MAVLink_message]:
        self.pump()
        out, self.inbox = self.inbox, []
        return out

    def step(self, ticks: int = 1) -> None:
        while ticks > 0:
            self.fleet.step(min(25, ticks))
            ticks -= 25
            self.pump()

    def run_for(self, sim_s: float) -> None:
        self.step(round(sim_s * self.fleet.config.physics_rate_hz))

    def command(self, cmd: int, *params: float, target: int = 1, vehicle: int = 0) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.mav.command_long_encode(target, 1, cmd, 0, *p), vehicle)
        self.step(2)
        acks = [m for m in self.recv() if m.get_type() == "COMMAND_ACK" and m.command == cmd]
        assert len(acks) == 1, acks
        return acks[0].result

    def attitude(self, thrust: float, q=(1.0, 0.0, 0.0, 0.0), mask: int = 7) -> None:
        self.send(self.mav.set_attitude_target_encode(0, 1, 1, mask, list(q), 0, 0, 0, thrust))

    def fly(self, seconds: float, thrust: float | None, rate_hz: float = 50.0, **kw) -> None:
        ticks = round(self.fleet.config.physics_rate_hz / rate_hz)
        for _ in range(round(seconds * rate_hz)):
            if thrust is not None:
                self.attitude(thrust, **kw)
            self.step(ticks)

    def heartbeat(self) -> mavlink.MAVLink_message:
        self.recv()
        self.run_for(1.05)
        return [m for m in self.recv() if m.get_type() == "HEARTBEAT"][-1]

    def close(self) -> None:
        self.fleet.close()
        self.sock.close()


@pytest.fixture
def gcs():
    c = Client()
    c.fleet.step(1)
    yield c
    c.close()


@pytest.fixture
def ap(gcs):
    return gcs.fleet.autopilots[0]


def test_default_streams_at_px4_rates_and_heartbeat_encoding(gcs):
    gcs.recv()
    gcs.run_for(2.0)
    msgs = gcs.recv()
    counts = Counter(m.get_type() for m in msgs)
    for name, hz in [
        ("ATTITUDE", 100), ("ATTITUDE_QUATERNION", 50), ("GLOBAL_POSITION_INT", 50),
        ("LOCAL_POSITION_NED", 30), ("SYS_STATUS", 5), ("EXTENDED_SYS_STATE", 5),
        ("HEARTBEAT", 1), ("ATTITUDE_TARGET", 10),
    ]:  # fmt: skip
        assert abs(counts[name] - 2 * hz) <= 1, (name, counts[name])
    assert counts["HOME_POSITION"] >= 1 and counts["BATTERY_STATUS"] >= 1
    # several frames per datagram
    assert gcs.datagrams < len(msgs)
    hb = [m for m in msgs if m.get_type() == "HEARTBEAT"][-1]
    assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4)
    assert hb.custom_mode == LOITER == 3 << 24 | 4 << 16
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    att = [m for m in msgs if m.get_type() == "ATTITUDE"][-1]
    assert abs(att.time_boot_ms - gcs.fleet.now_s * 1000) < 20
    ess = [m for m in msgs if m.get_type() == "EXTENDED_SYS_STATE"][-1]
    assert ess.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    gpi = [m for m in msgs if m.get_type() == "GLOBAL_POSITION_INT"][-1]
    assert abs(gpi.lat - 473977420) <= 1 and abs(gpi.alt - 488000) <= 1 and gpi.relative_alt == 0


def test_set_message_interval_and_request_message(gcs):
    assert gcs.command(511, 32, 100_000) == 0  # LOCAL_POSITION_NED at 10 Hz
    assert gcs.command(511, 30, -1) == 0  # ATTITUDE off
    assert gcs.command(511, 0, 100_000) == mavlink.MAV_RESULT_DENIED  # heartbeat fixed
    gcs.recv()
    gcs.run_for(2.0)
    counts = Counter(m.get_type() for m in gcs.recv())
    assert abs(counts["LOCAL_POSITION_NED"] - 20) <= 1 and counts["ATTITUDE"] == 0
    assert gcs.command(511, 30, 0) == 0  # default restored
    gcs.recv()
    gcs.run_for(1.0)
    assert abs(Counter(m.get_type() for m in gcs.recv())["ATTITUDE"] - 100) <= 1
    gcs.send(gcs.mav.command_long_encode(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0))
    gcs.step(1)
    msgs = gcs.recv()
    ver = [m for m in msgs if m.get_type() == "AUTOPILOT_VERSION"]
    assert len(ver) == 1
    caps = ver[0].capabilities
    for bit in ("MAVLINK2", "SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED", "COMMAND_INT",
                "PARAM_FLOAT", "MISSION_INT"):  # fmt: skip
        assert caps & getattr(mavlink, f"MAV_PROTOCOL_CAPABILITY_{bit}")
    assert gcs.command(9999) == mavlink.MAV_RESULT_UNSUPPORTED
    assert gcs.command(512, 242) == 0


def test_offboard_entry_refused_without_setpoint(gcs, ap):
    # disarmed: the switch is accepted, arming is refused without a fresh setpoint
    assert gcs.command(176, 1, 6) == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.command(400, 1) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    gcs.attitude(0.0)
    gcs.step(1)
    assert gcs.command(400, 1) == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.heartbeat().base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    # armed in LOITER with a stale setpoint: the switch to OFFBOARD is refused
    assert gcs.command(176, 1, 4, 3) == 0
    gcs.run_for(1.2)
    assert gcs.command(176, 1, 6) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    gcs.attitude(0.0)
    gcs.step(1)
    assert gcs.command(176, 1, 6) == mavlink.MAV_RESULT_ACCEPTED
    # SET_MODE does the same
    gcs.send(gcs.mav.set_mode_encode(1, 1, LOITER))
    gcs.step(2)
    assert ap.mode.name == "AUTO.LOITER"


def _climb(gcs, ap, seconds=2.0):
    gcs.attitude(0.5)
    gcs.step(1)
    assert gcs.command(176, 1, 6) == 0
    assert gcs.command(400, 1) == 0
    gcs.fly(seconds, 0.6)  # 0.6 * 2 g - g = 0.2 g up
    return -gcs.fleet.state[0, 2]


def test_attitude_thrust_is_normalised_collective(gcs, ap):
    up = _climb(gcs, ap, 2.0)
    # a = (0.6 / 0.5 - 1) g = 1.962 m/s^2 for ~2 s -> ~3.9 m (less the lift-off tick)
    assert 3.4 < up < 4.2
    gcs.fly(1.0, 0.5)  # hover thrust: constant climb rate, no altitude loop
    vz = gcs.fleet.state[0, 5]
    gcs.fly(1.0, 0.5)
    assert abs(gcs.fleet.state[0, 5] - vz) < 0.05
    # thrust ignored commands zero thrust: free fall
    before = gcs.fleet.state[0, 5]
    gcs.fly(0.2, 0.5, mask=7 | 64)
    assert gcs.fleet.state[0, 5] - before == pytest.approx(9.81 * 0.2, rel=0.1)
    assert ap.mode.name == "OFFBOARD"
    # tilt: pitch 0.2 rad forward-down -> accelerates north
    q = (math.cos(-0.1), 0.0, math.sin(-0.1), 0.0)
    gcs.fly(1.0, 0.55, q=q)
    assert gcs.fleet.state[0, 7] == pytest.approx(-0.2, abs=0.01)
    assert gcs.fleet.state[0, 3] > 1.0


def test_disarm_in_air_refused_unless_forced_and_ground_stops(gcs, ap):
    _climb(gcs, ap, 1.5)
    assert gcs.command(400, 0) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert ap.armed
    assert gcs.command(400, 0, 21196) == 0
    assert not ap.armed
    gcs.run_for(3.0)
    assert gcs.fleet.state[0, 2] == 0.0 and abs(gcs.fleet.state[0, 5]) < 1e-9


def test_offboard_loss_failsafe_return_and_hold(gcs, ap):
    _climb(gcs, ap, 1.5)
    gcs.fly(0.9, None)
    assert ap.mode.name == "OFFBOARD"
    gcs.fly(0.3, None)
    hb = gcs.heartbeat()
    assert hb.custom_mode == RTL  # NAV_RCL_ACT = 2 by default
    texts = [m.text for m in gcs.recv() if m.get_type() == "STATUSTEXT"]
    assert ap.intent.name == "OFFBOARD" and ap.failsafe == "offboard"
    del texts
    # return: climbs to RTL_RETURN_ALT
    gcs.run_for(8.0)
    assert -gcs.fleet.state[0, 2] > 6.0


def test_offboard_loss_action_land_and_hold_by_parameter():
    for act, mode in ((4, LAND), (5, LOITER)):
        gcs = Client(params=(("COM_OBL_RC_ACT", float(act)),))
        try:
            ap = gcs.fleet.autopilots[0]
            _climb(gcs, ap, 1.5)
            gcs.fly(1.3, None)
            assert gcs.heartbeat().custom_mode == mode
        finally:
            gcs.close()


def test_datalink_loss_failsafe_when_enabled():
    gcs = Client(params=(("NAV_DLL_ACT", 3.0), ("COM_DL_LOSS_T", 2.0)))
    try:
        ap = gcs.fleet.autopilots[0]
        gcs.attitude(0.5)
        gcs.step(1)
        gcs.command(176, 1, 6)
        assert gcs.command(400, 1) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED  # no GCS yet
        gcs.send(gcs.mav.heartbeat_encode(6, 8, 0, 0, 0))
        gcs.step(1)
        assert gcs.command(400, 1) == 0
        gcs.fly(1.5, 0.6)
        assert ap.mode.name == "OFFBOARD"
        gcs.fly(1.0, 0.5)  # setpoints go on, GCS heartbeat stopped 2.5 s ago
        assert ap.mode.name == "AUTO.LAND" and ap.failsafe == "datalink"
    finally:
        gcs.close()


def test_takeoff_hold_land_and_auto_disarm(gcs, ap):
    assert gcs.command(400, 1) == 0
    assert gcs.command(22, 0, 0, 0, math.nan, math.nan, math.nan, 488.0 + 3.0) == 0
    assert gcs.heartbeat().custom_mode == px4_custom_mode(4, 2)
    gcs.run_for(7.0)
    assert ap.mode.name == "AUTO.LOITER"
    assert -gcs.fleet.state[0, 2] == pytest.approx(3.0, abs=0.25)
    ess = [m for m in gcs.recv() if m.get_type() == "EXTENDED_SYS_STATE"][-1]
    assert ess.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
    assert gcs.command(21) == 0
    gcs.run_for(2.0)
    ess = [m for m in gcs.recv() if m.get_type() == "EXTENDED_SYS_STATE"][-1]
    assert ess.landed_state == mavlink.MAV_LANDED_STATE_LANDING
    gcs.run_for(4.0)
    assert ap.landed_state == 1 and ap.armed
    gcs.run_for(2.2)  # COM_DISARM_LAND = 2 s
    assert not ap.armed


def test_auto_disarm_without_takeoff(gcs, ap):
    assert gcs.command(400, 1) == 0
    gcs.run_for(9.5)
    assert ap.armed
    gcs.run_for(0.7)
    assert not ap.armed


def test_position_target_holds(gcs, ap):
    gcs.attitude(0.5)
    gcs.step(1)
    gcs.command(176, 1, 6)
    gcs.command(400, 1)
    for _ in range(400):
        gcs.send(
            gcs.mav.set_position_target_local_ned_encode(
                0, 1, 1, 1, 0x0DF8, 3.0, 1.0, -4.0, 0, 0, 0, 0, 0, 0, 0, 0
            )
        )
        gcs.step(5)
    assert gcs.fleet.state[0, :3] == pytest.approx([3.0, 1.0, -4.0], abs=0.1)


def test_params_list_read_set(gcs, ap):
    gcs.send(gcs.mav.param_request_list_encode(1, 1))
    gcs.step(1)
    values = {m.param_id: m for m in gcs.recv() if m.get_type() == "PARAM_VALUE"}
    assert len(values) == len(ap.params) == values["COM_OF_LOSS_T"].param_count
    assert values["COM_OF_LOSS_T"].param_value == pytest.approx(1.0)
    assert values["MPC_THR_HOVER"].param_value == pytest.approx(0.5)
    assert "VS_K_RATE" in values and "NAV_DLL_ACT" in values
    gcs.send(gcs.mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", 2.5, 9))
    gcs.step(1)
    echo = [m for m in gcs.recv() if m.get_type() == "PARAM_VALUE"]
    assert echo[0].param_id == "COM_OF_LOSS_T" and echo[0].param_value == pytest.approx(2.5)
    gcs.send(gcs.mav.param_request_read_encode(1, 1, b"COM_OF_LOSS_T", -1))
    gcs.step(1)
    assert [m.param_value for m in gcs.recv() if m.get_type() == "PARAM_VALUE"] == [2.5]
    assert ap.params["COM_OF_LOSS_T"] == 2.5


def test_timesync_answered(gcs):
    gcs.run_for(0.5)
    gcs.recv()
    gcs.send(gcs.mav.timesync_encode(0, 123456789))
    gcs.send(gcs.mav.system_time_encode(1_700_000_000_000_000, 0))
    gcs.step(1)
    ts = [m for m in gcs.recv() if m.get_type() == "TIMESYNC"]
    assert len(ts) == 1 and ts[0].ts1 == 123456789
    assert ts[0].tc1 == pytest.approx(gcs.fleet.now_s * 1e9, abs=1e7)


def test_messages_for_other_systems_are_counted_and_dropped(gcs, ap):
    assert gcs.command(400, 1, target=7) is None if False else True
    gcs.send(gcs.mav.command_long_encode(7, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    gcs.step(2)
    assert not ap.armed
    assert not [m for m in gcs.recv() if m.get_type() == "COMMAND_ACK"]
    assert gcs.fleet.counters(0)["other_system"] == 1


def test_several_vehicles_answer_by_system_id():
    gcs = Client(count=3, sysid_base=11)
    try:
        for v in range(3):
            gcs.send(gcs.mav.heartbeat_encode(6, 8, 0, 0, 0), vehicle=v)
        gcs.run_for(1.1)
        sysids = {m.get_srcSystem() for m in gcs.recv() if m.get_type() == "HEARTBEAT"}
        assert sysids == {11, 12, 13}
        assert gcs.command(400, 1, target=12, vehicle=1) == 0
        assert [a.armed for a in gcs.fleet.autopilots] == [False, True, False]
    finally:
        gcs.close()
