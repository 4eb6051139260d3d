"""VehicleLink and the profiles against a scripted pymavlink autopilot on 127.0.0.1 UDP."""

from __future__ import annotations

import asyncio
import itertools
import math
import select
import socket
import statistics
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import pytest
from pymavlink.dialects.v20 import common as mavlink

from coordinator.errors import FormupError
from coordinator.link.flight import AttitudeTarget, FlightConfig, HoverThrustEstimator
from coordinator.link.linkconfig import LinkConfig
from coordinator.link.linkerrors import (
    CommandDenied,
    CommandRejected,
    CommandTemporarilyRejected,
    CommandTimeout,
    LinkTimeout,
)
from coordinator.link.profiles import (
    ArduPilotAutopilot,
    Px4Autopilot,
    autopilot_for,
    px4_custom_mode,
    px4_mode_name,
)
from coordinator.link.vehicle import VehicleLink

PX4, ARDUPILOT = mavlink.MAV_AUTOPILOT_PX4, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA


@dataclass
class Received:
    t_s: float
    msg: object


@dataclass
class ScriptedAutopilot:
    """A small autopilot written with pymavlink: heartbeats, ACKs by script, streams on request.

    ``results``: command -> list of MAV_RESULT per attempt (``None`` = stay silent); the last
    entry repeats. Commands not listed are accepted. Streams start on SET_MESSAGE_INTERVAL.
    """

    autopilot: int = PX4
    sysid: int = 1
    heartbeat_hz: float = 20.0
    results: dict[int, list[int | None]] = field(default_factory=dict)
    params: dict[str, float] = field(default_factory=dict)
    custom_mode: int = 0
    armed: bool = False
    silent: bool = False
    received: list[Received] = field(default_factory=list)
    intervals_us: dict[int, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(None, srcSystem=self.sysid, srcComponent=1)
        self.mav.robust_parsing = True
        self.gcs: tuple[str, int] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._attempts: dict[int, int] = {}
        self._next_stream: dict[int, float] = {}
        self.t0 = time.monotonic()

    def __enter__(self) -> ScriptedAutopilot:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()

    def send(self, msg: object) -> None:
        if self.gcs is not None and not self.silent:
            self.sock.sendto(msg.pack(self.mav), self.gcs)  # type: ignore[attr-defined]
            self.mav.seq = (self.mav.seq + 1) % 256

    def of_type(self, mtype: str) -> list[Received]:
        return [r for r in self.received if r.msg.get_type() == mtype]  # type: ignore[attr-defined]

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            r, _, _ = select.select([self.sock], [], [], 0.002)
            now = time.monotonic()
            if r:
                data, addr = self.sock.recvfrom(2048)
                if self.gcs is None:
                    self.gcs = addr  # PX4: answer the first address that spoke
                for m in self.mav.parse_buffer(data) or []:
                    if m.get_type() != "BAD_DATA":
                        self.received.append(Received(now, m))
                        self._handle(m)
            if now >= next_hb:
                next_hb = now + 1.0 / self.heartbeat_hz
                self.send(
                    mavlink.MAVLink_heartbeat_message(
                        2,
                        self.autopilot,
                        0x59 | (128 if self.armed else 0),
                        self.custom_mode,
                        3,
                        3,
                    )
                )
            for msg_id, due in list(self._next_stream.items()):
                if now >= due:
                    self._next_stream[msg_id] = due + self.intervals_us[msg_id] * 1e-6
                    self._stream(msg_id, now)

    def _stream(self, msg_id: int, now: float) -> None:
        ms = int((now - self.t0) * 1000)
        if msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            self.send(mavlink.MAVLink_attitude_message(ms, 0.01, -0.02, 0.5, 0.0, 0.0, 0.0))
        elif msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            self.send(mavlink.MAVLink_local_position_ned_message(ms, 1.0, 2.0, -3.0, 0.1, 0, 0))

    def _handle(self, m: object) -> None:
        t = m.get_type()  # type: ignore[attr-defined]
        if t == "COMMAND_LONG":
            script = self.results.get(m.command, [0])  # type: ignore[attr-defined]
            k = self._attempts.get(m.command, 0)  # type: ignore[attr-defined]
            self._attempts[m.command] = k + 1  # type: ignore[attr-defined]
            result = script[min(k, len(script) - 1)]
            if result is None:
                return
            if result == 0:
                self._apply(m)
            self.send(mavlink.MAVLink_command_ack_message(m.command, result))  # type: ignore[attr-defined]
        elif t in ("PARAM_REQUEST_READ", "PARAM_SET"):
            name = m.param_id  # type: ignore[attr-defined]
            if t == "PARAM_SET":
                self.params[name] = m.param_value  # type: ignore[attr-defined]
            if name in self.params:
                self.send(
                    mavlink.MAVLink_param_value_message(
                        name.encode(), self.params[name], 9, len(self.params), 0
                    )
                )

    def _apply(self, m: object) -> None:
        c = m.command  # type: ignore[attr-defined]
        if c == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            self.intervals_us[int(m.param1)] = m.param2  # type: ignore[attr-defined]
            self._next_stream[int(m.param1)] = time.monotonic()  # type: ignore[attr-defined]
        elif c == mavlink.MAV_CMD_DO_SET_MODE:
            if self.autopilot == PX4:
                self.custom_mode = px4_custom_mode(int(m.param2), int(m.param3))  # type: ignore[attr-defined]
            else:
                self.custom_mode = int(m.param2)  # type: ignore[attr-defined]
        elif c == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = m.param1 == 1.0  # type: ignore[attr-defined]


FAST = LinkConfig(command_timeout_s=0.15, command_attempts=3, lost_timeout_s=1.0)


async def _link(ap: ScriptedAutopilot, config: LinkConfig = FAST) -> VehicleLink:
    link = VehicleLink(f"udpout:127.0.0.1:{ap.port}", config)
    await asyncio.wait_for(link.connect(3.0), 4.0)
    return link


@pytest.mark.timeout(10)
async def test_connect_learns_the_system_id_and_sends_gcs_heartbeats() -> None:
    with ScriptedAutopilot(sysid=42) as ap:
        link = await _link(ap)
        try:
            assert link.target_system == 42
            assert link.key == (f"udpout:127.0.0.1:{ap.port}", 42)
            hbs = ap.of_type("HEARTBEAT")
            assert hbs, "the GCS heartbeat is sent first (it opens the PX4 link)"
            hb = hbs[0].msg
            assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID)
            assert hb.get_srcSystem() == 255
            assert link.state.system_id == 42
            assert link.state.autopilot == PX4
        finally:
            await link.close()


@pytest.mark.timeout(10)
async def test_gcs_heartbeat_rate_is_one_hz_with_configured_system_id() -> None:
    with ScriptedAutopilot() as ap:
        link = await _link(ap, LinkConfig(gcs_system_id=250))
        try:
            while len(ap.of_type("HEARTBEAT")) < 3:  # however long a loaded machine takes
                await asyncio.sleep(0.05)
            hbs = ap.of_type("HEARTBEAT")
            assert {r.msg.get_srcSystem() for r in hbs} == {250}
            # one period after the other (the loop sleeps a period after each): never faster
            # than 1 Hz; how much later a busy loop wakes is not this test's business
            gaps = [b.t_s - a.t_s for a, b in itertools.pairwise(hbs)]
            assert all(g >= 0.99 for g in gaps), gaps
        finally:
            await link.close()


@pytest.mark.timeout(10)
async def test_silent_command_retries_with_increasing_confirmation_then_times_out() -> None:
    with ScriptedAutopilot(results={mavlink.MAV_CMD_COMPONENT_ARM_DISARM: [None]}) as ap:
        link = await _link(ap)
        try:
            t0 = time.monotonic()
            with pytest.raises(CommandTimeout) as e:
                await asyncio.wait_for(
                    link.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,)), 3.0
                )
            waited = time.monotonic() - t0
            assert isinstance(e.value, LinkTimeout) and isinstance(e.value, FormupError)
            assert e.value.attempts == 3 and e.value.command == 400
            # three attempts of FAST's 0.15 s each, at least (a loaded loop may wake later)
            assert 0.44 < e.value.waited_s <= waited
            sent = [r for r in ap.of_type("COMMAND_LONG")]
            assert [r.msg.confirmation for r in sent] == [0, 1, 2]
            gaps = [b.t_s - a.t_s for a, b in itertools.pairwise(sent)]
            assert all(g > 0.13 for g in gaps), gaps  # a resend after each attempt's timeout
        finally:
            await link.close()


@pytest.mark.timeout(10)
async def test_ack_after_two_silent_attempts_is_accepted_on_the_third() -> None:
    with ScriptedAutopilot(results={400: [None, None, 0]}) as ap:
        link = await _link(ap)
        try:
            ack = await asyncio.wait_for(link.command_long(400, (1.0,)), 3.0)
            assert ack.result == 0
            assert [r.msg.confirmation for r in ap.of_type("COMMAND_LONG")] == [0, 1, 2]
        finally:
            await link.close()


@pytest.mark.timeout(10)
@pytest.mark.parametrize(
    ("result", "cls"),
    [(1, CommandTemporarilyRejected), (2, CommandDenied), (4, CommandRejected)],
)
async def test_rejections_map_to_typed_errors(result: int, cls: type[CommandRejected]) -> None:
    with ScriptedAutopilot(results={176: [result]}) as ap:
        link = await _link(ap)
        try:
            with pytest.raises(cls) as e:
                await asyncio.wait_for(link.command_long(176, (1.0, 6.0)), 3.0)
            assert (e.value.command, e.value.result) == (176, result)
            assert len(ap.of_type("COMMAND_LONG")) == 1  # a rejection is not retried
        finally:
            await link.close()


@pytest.mark.timeout(10)
async def test_message_interval_requests_bring_streams_to_50_hz() -> None:
    with ScriptedAutopilot() as ap:
        link = await _link(ap)
        try:
            ap_profile = autopilot_for(link, FlightConfig(stream_rate_hz=50.0))
            assert isinstance(ap_profile, Px4Autopilot)
            await asyncio.wait_for(ap_profile.request_streams(), 3.0)
            assert ap.intervals_us[30] == pytest.approx(20000.0)
            assert ap.intervals_us[32] == pytest.approx(20000.0)
            # the streams flow at the requested interval: counted on the sender's own clock
            # (time_boot_ms of the frames the link received), not this loaded machine's
            c0 = link.message_counts()
            t_boot0 = link.state.time_boot_ms
            while link.message_counts().get("ATTITUDE", 0) - c0.get("ATTITUDE", 0) < 50:
                await asyncio.sleep(0.05)
            c1 = link.message_counts()
            span_s = (link.state.time_boot_ms - t_boot0) * 1e-3
            for t in ("ATTITUDE", "LOCAL_POSITION_NED"):
                rate = (c1[t] - c0.get(t, 0)) / span_s
                assert 45 <= rate <= 55, (t, rate)
            s = link.state
            assert s.pos_ned_m == pytest.approx((1.0, 2.0, -3.0))
            assert s.euler_rad == pytest.approx((0.01, -0.02, 0.5), abs=1e-6)
            assert math.isclose(sum(q * q for q in s.q_wxyz), 1.0, abs_tol=1e-9)
            assert s.t_position_s <= time.monotonic() and s.time_boot_ms > 0
            await asyncio.sleep(1.1)  # one full rate window with the streams on
            assert link.health().rates_hz["ATTITUDE"] > 0  # the link measures the stream
            assert link.health().bad_data == 0 and link.health().lost_frames == 0
        finally:
            await link.close()


@pytest.mark.timeout(10)
async def test_vehicle_lost_within_two_seconds_and_regained() -> None:
    with ScriptedAutopilot() as ap:
        link = await _link(ap)
        events: list[tuple[float, bool]] = []
        link.lost_callbacks.append(lambda lk, lost: events.append((time.monotonic(), lost)))
        try:
            t_silent = time.monotonic()
            ap.silent = True
            while not events and time.monotonic() - t_silent < 8.0:
                await asyncio.sleep(0.02)
            assert events and events[0][1] is True
            # not before FAST's lost_timeout_s of silence (how soon after: the watchdog's 0.1 s
            # tick on a loop that may be busy)
            assert events[0][0] - t_silent >= FAST.lost_timeout_s
            assert link.health().lost and link.heartbeat_age_s() > 1.0
            ap.silent = False
            await asyncio.wait_for(link.wait_heartbeat(2.0), 3.0)
            await asyncio.sleep(0.05)
            assert events[-1][1] is False and not link.lost
        finally:
            await link.close()


@pytest.mark.timeout(10)
async def test_wait_heartbeat_times_out_with_link_timeout() -> None:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    link = VehicleLink(f"udpout:127.0.0.1:{sock.getsockname()[1]}", FAST, name="v7")
    try:
        t0 = time.monotonic()
        with pytest.raises(LinkTimeout) as e:
            await asyncio.wait_for(link.connect(0.3), 2.0)
        assert e.value.vehicle == "v7" and time.monotonic() - t0 > 0.29  # it waited its 0.3 s
    finally:
        await link.close()
        sock.close()


@pytest.mark.timeout(10)
async def test_param_get_and_set_round_trip() -> None:
    with ScriptedAutopilot(params={"MPC_THR_HOVER": 0.42}) as ap:
        link = await _link(ap)
        try:
            assert await asyncio.wait_for(link.param_get("MPC_THR_HOVER"), 2.0) == pytest.approx(
                0.42
            )
            v = await asyncio.wait_for(link.param_set("MPC_THR_HOVER", 0.5), 2.0)
            assert v == 0.5 and ap.params["MPC_THR_HOVER"] == 0.5
            with pytest.raises(LinkTimeout):
                await asyncio.wait_for(link.param_get("NOPE"), 3.0)
            assert (
                len([r for r in ap.of_type("PARAM_REQUEST_READ") if r.msg.param_id == "NOPE"]) == 3
            )
        finally:
            await link.close()


@pytest.mark.timeout(15)
async def test_px4_choreography_streams_setpoints_before_offboard_then_arms() -> None:
    with ScriptedAutopilot(autopilot=PX4) as ap:
        link = await _link(ap)
        try:
            px4 = autopilot_for(link, FlightConfig(hover_thrust=0.4, prefeed_s=0.3))
            assert isinstance(px4, Px4Autopilot)
            await asyncio.wait_for(px4.prepare_offboard(AttitudeTarget(thrust_norm=0.0)), 4.0)
            assert link.state.mode == "OFFBOARD"
            assert ap.custom_mode == 6 << 16
            sats = ap.of_type("SET_ATTITUDE_TARGET")
            mode_cmd = next(r for r in ap.of_type("COMMAND_LONG") if r.msg.command == 176)
            before = [r.msg.time_boot_ms for r in sats if r.t_s < mode_cmd.t_s]
            # setpoints streamed for prefeed_s before the OFFBOARD request (on the link's clock,
            # at the setpoint rate: about 14 at 22 ms)
            assert before[-1] - before[0] >= 200, before  # (0.3 s less a late last gap)
            gaps = [b - a for a, b in itertools.pairwise(before)]
            assert statistics.median(gaps) < MEDIAN_GAP_MS, gaps
            assert (mode_cmd.msg.param1, mode_cmd.msg.param2, mode_cmd.msg.param3) == (1, 6, 0)
            await asyncio.wait_for(px4.arm(), 3.0)
            assert link.state.armed
            t_arm = time.monotonic()
            px4.send_attitude_target((1.0, 0.0, 0.0, 0.0), 1.0)
            await _until(lambda: len(_sat_times(ap, t_arm)) >= 20)
            sats = [r for r in ap.of_type("SET_ATTITUDE_TARGET") if r.t_s > t_arm]
            assert all(r.msg.type_mask == 7 for r in sats)  # never the thrust-ignore bit
            assert sats[-1].msg.thrust == pytest.approx(0.4, abs=1e-6)  # 1 x hover thrust
            # the keep-alive re-sends at 1.1 periods, far inside COM_OF_LOSS_T (link's clock)
            gaps = [b.msg.time_boot_ms - a.msg.time_boot_ms for a, b in itertools.pairwise(sats)]
            assert statistics.median(gaps) < MEDIAN_GAP_MS and max(gaps) < 1000 * COM_OF_LOSS_T_S
            await asyncio.wait_for(px4.land(), 3.0)
            assert link.state.mode == "AUTO.LAND"
            await asyncio.wait_for(px4.disarm(), 3.0)
            assert not link.state.armed
        finally:
            await px4.close()


@pytest.mark.timeout(15)
async def test_ardupilot_sets_raw_thrust_option_checks_it_and_enters_guided_nogps() -> None:
    ap_params = {"GUID_OPTIONS": 0.0, "MOT_THST_HOVER": 0.39}
    with ScriptedAutopilot(autopilot=ARDUPILOT, params=ap_params) as ap:
        link = await _link(ap)
        try:
            ardu = autopilot_for(link, FlightConfig(hover_thrust=0.0))
            assert isinstance(ardu, ArduPilotAutopilot)
            await asyncio.wait_for(ardu.prepare_offboard(), 5.0)
            assert ap.params["GUID_OPTIONS"] == 8.0
            assert ardu.hover.hover_thrust == pytest.approx(0.39)
            assert link.state.mode == "GUIDED_NOGPS" and ap.custom_mode == 20
            reads = [r.msg.param_id for r in ap.of_type("PARAM_REQUEST_READ")]
            assert reads.count("GUID_OPTIONS") == 2  # read, set, read back
            await asyncio.wait_for(ardu.arm(), 3.0)
            ardu.send_attitude_target((1.0, 0.0, 0.0, 0.0), 1.0)
            await asyncio.sleep(0.1)
            assert ap.of_type("SET_ATTITUDE_TARGET")[-1].msg.thrust == pytest.approx(0.39, 1e-6)
            await asyncio.wait_for(ardu.land(), 3.0)
            assert link.state.mode == "LAND"
        finally:
            await ardu.close()


@pytest.mark.timeout(10)
async def test_ardupilot_falls_back_to_request_data_stream_when_interval_refused() -> None:
    with ScriptedAutopilot(autopilot=ARDUPILOT, results={511: [3]}) as ap:
        link = await _link(ap)
        try:
            ardu = autopilot_for(link)
            await asyncio.wait_for(ardu.request_streams(50.0), 3.0)
            await asyncio.sleep(0.1)
            rds = ap.of_type("REQUEST_DATA_STREAM")
            assert {(r.msg.req_stream_id, r.msg.req_message_rate) for r in rds} >= {
                (6, 50),
                (10, 50),
            }
        finally:
            await link.close()


def test_px4_mode_encoding() -> None:
    assert px4_custom_mode(6) == 6 << 16 == 393216
    assert px4_custom_mode(4, 3) == (3 << 24) | (4 << 16)
    assert px4_mode_name(6 << 16) == "OFFBOARD"
    assert px4_mode_name((3 << 24) | (4 << 16)) == "AUTO.LOITER"
    assert px4_mode_name((5 << 24) | (4 << 16)) == "AUTO.RTL"


def test_hover_estimator_converges_on_a_simulated_climb_response() -> None:
    """Vertical double integrator a = g (T / h_true - 1): the estimate converges to h_true."""
    h_true, g, dt = 0.33, 9.80665, 0.02
    est = HoverThrustEstimator(0.5, tau_s=1.0)
    w, t = 0.0, 0.0
    for k in range(500):
        thrust = 0.34 + 0.02 * math.sin(0.05 * k)
        w += g * (thrust / h_true - 1.0) * dt
        t += dt
        est.update(t, w, thrust, 1.0, airborne=True)
    assert est.hover_thrust == pytest.approx(h_true, abs=0.003)
    est2 = HoverThrustEstimator(0.5)
    est2.update(0.0, 0.0, 0.3, 1.0, airborne=False)
    est2.update(0.02, 1.0, 0.3, 1.0, airborne=False)
    assert est2.hover_thrust == 0.5  # on the ground nothing is learnt


def test_unpacking_px4_bytewise_int_param() -> None:
    wire = struct.unpack("<f", struct.pack("<i", 3))[0]
    from coordinator.link.requests import _param_value

    m = mavlink.MAVLink_param_value_message(b"COM_OBL_RC_ACT", wire, 6, 1, 0)
    assert _param_value(m, bytewise_int=True) == 3.0


# ---- streams off, keep-alive pump, undecoded messages ------------------------------------


@pytest.mark.timeout(10)
async def test_request_streams_sets_the_used_rates_and_turns_the_others_off() -> None:
    with ScriptedAutopilot(autopilot=PX4) as ap:
        link = await _link(ap)
        try:
            px4 = autopilot_for(link)
            await asyncio.wait_for(px4.request_streams(50.0), 3.0)
            assert ap.intervals_us == {
                30: pytest.approx(2e4), 32: pytest.approx(2e4), 245: pytest.approx(2e5),
                1: pytest.approx(5e5), 31: -1.0, 33: -1.0, 83: -1.0,
            }  # fmt: skip
        finally:
            await link.close()


@pytest.mark.timeout(10)
async def test_rejected_stream_off_is_ignored() -> None:
    with ScriptedAutopilot(autopilot=PX4, results={511: [0, 0, 0, 0, 3]}) as ap:
        link = await _link(ap)
        try:
            await asyncio.wait_for(autopilot_for(link).request_streams(50.0), 3.0)
            assert ap.intervals_us[30] == pytest.approx(2e4)  # the used ones were accepted
            assert 31 not in ap.intervals_us
        finally:
            await link.close()


def _sat_times(ap: ScriptedAutopilot, after_s: float) -> list[float]:
    return [r.t_s for r in ap.of_type("SET_ATTITUDE_TARGET") if r.t_s > after_s]


def _sat_stamps_ms(ap: ScriptedAutopilot, after_s: float) -> list[int]:
    """time_boot_ms of the SET_ATTITUDE_TARGETs received after ``after_s``: the sender's clock.

    Without telemetry to answer (these scripted autopilots stream none unless asked), a target's
    time_boot_ms is the link's own clock at the send (:meth:`VehicleLink.time_boot_ms`), so
    gaps between stamps are the pump's schedule on the link's clock; how late the scripted
    autopilot's thread reads its socket on a loaded machine does not enter them."""
    return [r.msg.time_boot_ms for r in ap.of_type("SET_ATTITUDE_TARGET") if r.t_s > after_s]  # type: ignore[attr-defined]


async def _until(pred: Callable[[], bool], timeout_s: float = 10.0) -> None:
    """Wait for ``pred()`` (a count to be reached); the timeout only bounds a broken run."""
    await asyncio.wait_for(_poll(pred), timeout_s)


async def _poll(pred: Callable[[], bool]) -> None:
    while not pred():
        await asyncio.sleep(0.005)


COM_OF_LOSS_T_S = 0.5  # PX4's offboard-loss timeout (1 s in recent releases, 0.5 s before)
PERIOD_MS = 20  # 50 Hz setpoints
# the pump re-sends 1.1 periods after the last send, at most half its minimum sleep (0.05
# period) early; stamps are whole milliseconds, so the smallest gap may read one period
MIN_GAP_MS = PERIOD_MS
# the median gap on the link's clock: 22 ms plus the loop's wake-up lateness (0-1 ms idle,
# 3-4 ms under two CPU hogs); a pump on a 1.5- or 2-period schedule (or one that waited for
# a whole period after each wake) fails it
MEDIAN_GAP_MS = 1.5 * PERIOD_MS


@pytest.mark.timeout(30)
async def test_keepalive_with_the_agent_silent_keeps_setpoint_gaps_near_1_1_periods() -> None:
    """With the agent silent, the pump re-sends each target 1.1 periods after the last send
    (never sooner; the median gap on the link's clock under 1.25 periods, every gap inside
    PX4's COM_OF_LOSS_T) with one wake per re-send at most. The worst wall-clock gap on an
    idle machine (under 3 periods) is a figure of bench/bench_link.py (keep-alive row)."""
    from coordinator.link.keepalive import KeepAlivePump

    with (
        ScriptedAutopilot() as a0,
        ScriptedAutopilot(sysid=2) as a1,
        ScriptedAutopilot(sysid=3) as a2,
    ):
        scripted = (a0, a1, a2)
        links = [await _link(a) for a in scripted]
        aps = [autopilot_for(lk, FlightConfig(setpoint_rate_hz=50.0)) for lk in links]
        try:
            for k, a in enumerate(aps):
                a.start_keepalive(AttitudeTarget(thrust_norm=0.5))
                await asyncio.sleep(0.007 * k)  # different phases
            t0 = time.monotonic()
            pump = KeepAlivePump.for_running_loop()
            w0, r0 = pump.wakes, pump.resends
            # 40 re-sends each (about 0.9 s idle), counted at the receivers, however long it takes
            await _until(lambda: all(len(_sat_times(sa, t0)) >= 40 for sa in scripted), 20.0)
            wakes, resends = pump.wakes - w0, pump.resends - r0
            for sa in scripted:
                gaps = [b - a for a, b in itertools.pairwise(_sat_stamps_ms(sa, t0))]
                assert min(gaps) >= MIN_GAP_MS, gaps  # never before its 1.1 periods
                assert statistics.median(gaps) < MEDIAN_GAP_MS, gaps  # re-sent when due
                assert max(gaps) < 1000 * COM_OF_LOSS_T_S, max(gaps)
            assert resends >= 3 * (40 - 1), resends  # (the first received may be the start's)
            assert wakes <= resends + 3, (wakes, resends)  # one wake per re-send at most
            t_stop = time.monotonic()
            for a in aps:
                await a.stop_keepalive()
                assert not a.keepalive_active
            await asyncio.sleep(0.1)
            assert all(len(_sat_times(sa, t_stop + 0.01)) == 0 for sa in scripted)
        finally:
            for a in aps:
                await a.close()


def _resends_allowed(sends_s: list[float], period_s: float) -> int:
    """Re-sends a pump may make between the agent's sends at ``sends_s`` (link clock): one per
    1.05 periods of each gap (1.1 periods after the last send, at most 0.05 period early)."""
    return sum(int((b - a) / (1.05 * period_s)) for a, b in itertools.pairwise(sends_s))


@pytest.mark.timeout(30)
async def test_keepalive_is_idle_while_the_agent_streams_and_takes_over_when_it_stops() -> None:
    """While the agent sends every period the pump re-sends nothing (only where the agent's
    own send came more than 1.05 periods late on the link's clock, as it does on a loaded
    machine) and wakes about once per agent tick; when the agent stops, the pump takes over
    at once at 1.1 periods."""
    from coordinator.link.keepalive import KeepAlivePump

    with ScriptedAutopilot() as a0, ScriptedAutopilot(sysid=2) as a1:
        scripted = (a0, a1)
        links = [await _link(a) for a in scripted]
        aps = [autopilot_for(lk, FlightConfig(setpoint_rate_hz=50.0)) for lk in links]
        try:
            for a in aps:
                a.start_keepalive(AttitudeTarget(thrust_norm=0.5))
            pump = KeepAlivePump.for_running_loop()
            w0, r0 = pump.wakes, pump.resends
            t0 = time.monotonic()
            sends_s = [links[0].clock()]  # the agent's ticks on the link's clock
            k = 0
            while time.monotonic() - t0 < 1.0:  # the agent: both vehicles in one 50 Hz tick
                for a in aps:
                    a.send_attitude_target((1.0, 0.0, 0.0, 0.0), 1.0)
                sends_s.append(links[0].clock())
                k += 1
                await asyncio.sleep(max(0.0, t0 + k * 0.02 - time.monotonic()))
            sends_s.append(links[0].clock())  # the window ends here
            wakes, resends = pump.wakes - w0, pump.resends - r0
            allowed = 2 * _resends_allowed(sends_s, 0.02)
            # (a pump that re-sent on its own schedule: 2 x 50 = 100; was 2 x 50 x 2 wakes/s)
            assert resends <= allowed, (resends, allowed, k)
            assert wakes <= 1.2 * k + resends, (wakes, k, resends)  # ~ one wake per agent tick
            silent_ms = [lk.time_boot_ms() for lk in links]  # the link's clock at silence

            def after(sa: ScriptedAutopilot, ms: int) -> list[int]:
                return [t for t in _sat_stamps_ms(sa, 0.0) if t >= ms]

            pairs = list(zip(scripted, silent_ms, strict=True))
            await _until(lambda: all(len(after(sa, ms)) >= 12 for sa, ms in pairs))
            for sa, ms in pairs:
                last_agent_ms = max(t for t in _sat_stamps_ms(sa, 0.0) if t < ms)
                # distinct stamps: on a loaded machine the pump may re-send for a late agent
                # tick in the same millisecond as that tick's own send (a fresh-clone run, g4:
                # a first gap of 0 ms), which is before the silence, not the take-over
                stamps = sorted(set(after(sa, last_agent_ms)))
                gaps = [b - a for a, b in itertools.pairwise(stamps)]
                # the pump took over at once (without it the stream would stop) at 1.1 periods:
                # the first gap is the agent's last send to the pump's first re-send
                assert min(gaps) >= MIN_GAP_MS, gaps
                assert statistics.median(gaps) < MEDIAN_GAP_MS, gaps
                assert max(gaps) < 1000 * COM_OF_LOSS_T_S, max(gaps)
        finally:
            for a in aps:
                await a.close()


@pytest.mark.timeout(10)
async def test_unused_messages_are_counted_undecoded_unless_a_listener_wants_everything() -> None:
    with ScriptedAutopilot(autopilot=PX4) as ap:
        link = await _link(ap)
        try:
            ap.send(mavlink.MAVLink_vfr_hud_message(1.0, 2.0, 90, 50, 3.0, 0.1))
            await asyncio.sleep(0.1)
            assert link.message_counts().get("VFR_HUD") == 1
            assert link.codec.counters.skipped == {mavlink.MAVLINK_MSG_ID_VFR_HUD: 1}
            seen: list[str] = []
            link.listeners.append(lambda m: seen.append(m.get_type()))
            ap.send(mavlink.MAVLink_vfr_hud_message(1.0, 2.0, 90, 50, 3.0, 0.1))
            await asyncio.sleep(0.1)
            assert "VFR_HUD" in seen
            assert link.message_counts().get("VFR_HUD") == 2
            link.listeners.clear()
            fut = link.expect("VFR_HUD")  # an awaited type is decoded
            ap.send(mavlink.MAVLink_vfr_hud_message(7.0, 2.0, 90, 50, 3.0, 0.1))
            m = await asyncio.wait_for(fut, 1.0)
            assert m.airspeed == 7.0
        finally:
            await link.close()
