"""vehiclesim ``--sync-gcs`` (vehiclesim/sync.py): the fleet holds each telemetry tick until the
flying vehicles' answers are in, so a closed loop through a ground station of any speed is the
same sequence of states and setpoints. Real UDP on 127.0.0.1; the ground station is a pymavlink
encoder on its own thread."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from tests.vehiclesim.test_endpoint_px4 import Client


class AltitudeGcs:
    """A ground station on a thread: answers every LOCAL_POSITION_NED with a PD altitude
    thrust (``u = 0.5 (1 + 2 (2 - up) - 1.5 w)``) stamped with that telemetry's time_boot_ms,
    after a delay drawn (seeded) from ``[0, delay_max_s]`` of wall time."""

    def __init__(self, client: Client, delay_max_s: float, seed: int = 1) -> None:
        self.client = client
        self.delay_max_s = delay_max_s
        self.rng = np.random.default_rng(seed)
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        self.answered: list[int] = []
        self.answering = True
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> AltitudeGcs:
        self.client.sock.setblocking(True)
        self.client.sock.settimeout(0.05)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.client.sock.setblocking(False)

    def _run(self) -> None:
        port = self.client.fleet.ports[0]
        while not self._stop.is_set():
            try:
                data, _ = self.client.sock.recvfrom(65535)
            except TimeoutError:
                continue
            except OSError:
                return
            self.rx.buf = bytearray()
            self.rx.buf_index = 0
            for m in self.rx.parse_buffer(data) or []:
                if m.get_type() != "LOCAL_POSITION_NED" or not self.answering:
                    continue
                if self.delay_max_s > 0:
                    time.sleep(float(self.rng.uniform(0.0, self.delay_max_s)))
                up, w = -m.z, -m.vz
                u = min(max(0.5 * (1.0 + 2.0 * (2.0 - up) - 1.5 * w), 0.0), 1.0)
                sat = self.mav.set_attitude_target_encode(
                    m.time_boot_ms, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, u
                )
                self.client.sock.sendto(sat.pack(self.mav), ("127.0.0.1", port))
                self.answered.append(m.time_boot_ms)


def _armed_offboard(timeout_s: float) -> Client:
    """One PX4-personality vehicle in sync mode, armed in OFFBOARD on the ground (50 Hz
    streams, as the coordinator asks for them), with nothing held or excused yet: the arming
    runs with a short cap (nobody answers the ticks after it in this thread), then the gate's
    counters and excuses are cleared and its cap set to ``timeout_s``."""
    c = Client(sync_gcs=True, sync_timeout_s=0.01)
    c.fleet.step(1)
    for msg_id in (mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
        assert c.command(511, msg_id, 20000) == 0
    c.attitude(0.0)
    c.step(1)
    assert c.command(176, 1, 6) == 0
    assert c.command(400, 1) == 0
    c.recv()
    assert c.fleet.autopilots[0].armed and c.fleet.autopilots[0].mode.name == "OFFBOARD"
    gate = c.fleet.sync
    assert gate is not None
    gate.timeouts = gate.holds = 0
    gate.excused[:] = False
    gate.answered_ms[:] = gate.sent_ms  # the ticks so far count as answered
    gate.timeout_s = timeout_s
    return c


def _climb(delay_max_s: float, seed: int) -> tuple[np.ndarray, dict[str, float]]:
    c = _armed_offboard(5.0)
    gate = c.fleet.sync
    assert gate is not None
    try:
        with AltitudeGcs(c, delay_max_s, seed) as gcs:
            c.fleet.step(750)  # 3 s of sim time
            state = c.fleet.state.copy()
            figures = {
                "holds": gate.holds, "timeouts": gate.timeouts, "answers": len(gcs.answered),
                "sent_ms": int(gate.sent_ms[0]), "answered_ms": int(gate.answered_ms[0]),
            }  # fmt: skip
    finally:
        c.close()
    return state, figures


@pytest.mark.timeout(60)
def test_a_closed_loop_through_a_slow_ground_station_is_the_same_as_through_a_fast_one() -> None:
    """The same altitude loop, answered at once or after random delays of up to 15 ms (a slow
    or loaded ground station, against 4 ms physics ticks): the states are identical to the bit
    after 3 s of sim time, every telemetry tick was held for its answer, none timed out."""
    fast, f1 = _climb(0.0, 1)
    slow, f2 = _climb(0.015, 2)
    print("fast:", f1, "slow:", f2, "altitude", -fast[0, 2], "m")
    assert np.array_equal(fast, slow), (fast - slow)[0]
    assert 1.0 < -fast[0, 2] < 2.5  # it climbed towards the 2 m of the loop
    for f in (f1, f2):
        assert f["timeouts"] == 0
        # 50 Hz LOCAL_POSITION_NED for 3 s: about 150 ticks, each held until answered
        assert 140 <= f["holds"] <= 160, f
        assert f["answered_ms"] >= f["sent_ms"] - 20, f


@pytest.mark.timeout(30)
def test_a_silent_ground_station_costs_one_timeout_then_the_vehicle_runs_free() -> None:
    """Nobody answers: the first held tick goes on after ``sync_timeout_s`` and counts one
    timeout; the vehicle is then excused (not held again) until an answer comes."""
    c = _armed_offboard(0.1)
    gate = c.fleet.sync
    assert gate is not None
    try:
        c.fleet.step(250)
        assert gate.timeouts == 1 and gate.holds == 1, gate.summary()
        assert bool(gate.excused[0])
        assert c.fleet.now_s > 1.0
    finally:
        c.close()


@pytest.mark.timeout(30)
def test_a_wait_keeps_sending_heartbeats_on_the_wall_clock() -> None:
    """Nobody answers, 2.5 s cap: the wait holds sim time (no scheduled stream leaves), yet the
    vehicle's HEARTBEAT leaves every second of wall time, so a ground station's link-loss
    timeout (formup: 1.5 s) never fires while it is slow to answer; the state stays the held
    tick's (HEARTBEATs only, no sim time passes)."""
    c = _armed_offboard(2.5)
    gate = c.fleet.sync
    assert gate is not None
    try:
        c.recv()
        for _ in range(10):  # up to the next 50 Hz tick (5 physics ticks), one tick a time:
            c.fleet.step(1)  # it sends its telemetry, then waits 2.5 s for the answer
            if gate.holds:
                break
        assert gate.holds == 1, gate.summary()
        t_held_s = c.fleet.now_s
        got = [m.get_type() for m in c.recv()]
        assert gate.timeouts == 1 and gate.wait_heartbeats == 2, gate.summary()
        # the tick's own telemetry, then two HEARTBEATs of the wait and nothing else
        assert got[-2:] == ["HEARTBEAT", "HEARTBEAT"], got
        assert c.fleet.now_s == t_held_s
    finally:
        c.close()


@pytest.mark.timeout(30)
def test_a_vehicle_on_the_ground_is_never_held() -> None:
    """Disarmed (not flying attitude targets): sim time runs free, no tick is held."""
    c = Client(sync_gcs=True, sync_timeout_s=5.0)
    try:
        c.fleet.step(500)
        assert c.fleet.sync is not None and c.fleet.sync.holds == 0
        assert c.fleet.config.lockstep  # the gate paces a sync fleet, not the wall clock
    finally:
        c.close()


def test_sync_aligns_every_vehicles_streams_to_one_phase() -> None:
    """With several vehicles, every 50 Hz stream leaves at the same ticks (phase 0), so a
    ground station on the slowest vehicle's time sees one instant of the whole fleet."""
    c = Client(count=5, sync_gcs=True)
    try:
        sch = c.fleet.schedule
        finite = np.isfinite(sch.next_s)
        assert np.all(sch.next_s[finite] == sch.next_s[finite][0])
    finally:
        c.close()
