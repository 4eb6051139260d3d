"""vehiclesim's second link, PX4 SITL's GCS link (bind 18570 + i, send to 14550), to a pymavlink
ground station on one UDP port while the API link is used apart.

The ground station is a plain socket with pymavlink's codec (``MAVLink.parse_buffer``):
``mavutil``'s character-by-character parser falls behind 500 frames/s on this loaded machine.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from tests.ports import free_udp_block
from vehiclesim.personality import MSG_ATTITUDE

pytestmark = [pytest.mark.integration, pytest.mark.xdist_group("flights")]


class _Station:
    """A ground station on one UDP port: every vehicle's datagrams, replies to their sources."""

    def __init__(self, port: int, sysid: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        self.tx = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=190)
        self.sources: dict[int, tuple[str, int]] = {}  # vehicle system id -> its address

    def receive(
        self, seconds: float, until: Callable[[list[Any]], bool] | None = None
    ) -> list[Any]:
        """Every message for ``seconds`` of wall time, or until ``until(messages)`` holds (then
        ``seconds`` is only a deadline: a loaded machine gets as long as it needs)."""
        out: list[Any] = []
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end and not (until is not None and until(out)):
            try:
                data, addr = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            for m in self.rx.parse_buffer(data) or []:
                if m.get_type() != "BAD_DATA":
                    self.sources[m.get_srcSystem()] = addr
                    out.append(m)
        return out

    def flush(self) -> None:
        """Drop what waits in the socket (older than now)."""
        self.sock.setblocking(False)
        try:
            while True:
                self.sock.recvfrom(65535)
        except BlockingIOError:
            pass
        finally:
            self.sock.settimeout(0.05)

    def send(self, sysid: int, msg: Any) -> None:
        self.sock.sendto(msg.pack(self.tx), self.sources[sysid])

    def close(self) -> None:
        self.sock.close()


def _stamps_ms(messages: list[Any], sysid: int, msg_type: str) -> list[int]:
    """``time_boot_ms`` of one vehicle's messages of one type, in arrival order."""
    return [
        m.time_boot_ms for m in messages if (m.get_srcSystem(), m.get_type()) == (sysid, msg_type)
    ]


def _span_ms(messages: list[Any], sysid: int, msg_type: str) -> int:
    """How much of the vehicle's own clock the messages cover (ms)."""
    ms = _stamps_ms(messages, sysid, msg_type)
    return ms[-1] - ms[0] if len(ms) > 1 else 0


def _rate_hz(messages: list[Any], sysid: int, msg_type: str) -> float:
    """A stream's rate on the sender's clock: (n - 1) messages over their time_boot_ms span."""
    ms = _stamps_ms(messages, sysid, msg_type)
    assert len(ms) > 1, (sysid, msg_type, len(ms))
    return (len(ms) - 1) / ((ms[-1] - ms[0]) * 1e-3)


@pytest.mark.timeout(90)
def test_gcs_link_streams_every_vehicle_to_one_ground_station_and_answers_it() -> None:
    n = 2
    api = free_udp_block(n)  # the API link's remotes: the coordinator's side
    gcs_bind = free_udp_block(n)
    gcs_port = free_udp_block(1)
    sim = subprocess.Popen(
        [sys.executable, "-m", "vehiclesim", "--count", str(n), "--bind-port-base",
         str(free_udp_block(n)), "--remote-port-base", str(api), "--gcs-link",
         "--gcs-bind-port-base", str(gcs_bind), "--gcs-remote", f"127.0.0.1:{gcs_port}",
         "--positions", "[[0, 0, 0], [0, 5, 0]]", "--quiet"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )  # fmt: skip
    gcs = _Station(gcs_port, 250)
    onboard = _Station(api, 255)  # vehicle 1's API link
    try:
        t_end = time.monotonic() + 15.0  # start-up (imports on a loaded machine)
        while len(gcs.sources) < n and time.monotonic() < t_end:
            gcs.receive(0.2)
        gcs.receive(0.5)
        assert gcs.sources == {1: ("127.0.0.1", gcs_bind), 2: ("127.0.0.1", gcs_bind + 1)}
        # the API link turns ATTITUDE off for vehicle 1: the GCS link keeps its own rates
        onboard.receive(0.5)
        off = (MSG_ATTITUDE, -1, 0, 0, 0, 0, 0)
        onboard.send(1, mavlink.MAVLink_command_long_message(
            1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, *off))  # fmt: skip
        gcs.receive(0.5)
        window = gcs.receive(4.0)
        counts = Counter((m.get_srcSystem(), m.get_type()) for m in window)
        onboard.flush()  # what queued while the test read the GCS link
        # one second of the vehicle's own clock on the API link (time_boot_ms, not the wall
        # clock: a loaded machine runs the simulation slower): ATTITUDE stays off there, and
        # LOCAL_POSITION_NED keeps PX4's onboard rate (30 Hz)
        api_after = onboard.receive(
            20.0, until=lambda ms: _span_ms(ms, 1, "LOCAL_POSITION_NED") >= 1000
        )
        api_counts = Counter(m.get_type() for m in api_after)
        assert api_counts["ATTITUDE"] == 0, api_counts
        assert abs(_rate_hz(api_after, 1, "LOCAL_POSITION_NED") - 30.0) <= 1.0, api_counts
        for sysid in (1, 2):
            for t in ("ATTITUDE", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"):
                # rates on the vehicle's own clock (time_boot_ms): the loaded machine may run
                # the simulation slower than the wall clock
                rate_hz = _rate_hz(window, sysid, t)
                assert abs(rate_hz - 50.0) <= 1.0, (sysid, t, rate_hz)
            # HEARTBEAT at 1 Hz, SYS_STATUS and EXTENDED_SYS_STATE too, on the same clock
            span_s = counts[(sysid, "ATTITUDE")] / 50.0
            for t in ("HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE"):
                assert abs(counts[(sysid, t)] - span_s) <= 1.5, (sysid, t, counts)
        # the GCS asks vehicle 2 for its origin and a parameter: the answers come on this link
        gcs.send(2, mavlink.MAVLink_command_long_message(
            2, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
            0, 0, 0, 0, 0, 0))  # fmt: skip
        gcs.send(2, mavlink.MAVLink_param_request_read_message(2, 1, b"MPC_THR_HOVER", -1))
        gcs.send(1, mavlink.MAVLink_command_long_message(
            1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, mavlink.MAVLINK_MSG_ID_HOME_POSITION,
            0, 0, 0, 0, 0, 0))  # fmt: skip
        wanted = {
            (2, "COMMAND_ACK"),
            (2, "GPS_GLOBAL_ORIGIN"),
            (2, "PARAM_VALUE"),
            (1, "HOME_POSITION"),
        }

        def answered(ms: list[Any]) -> bool:
            return wanted <= {(m.get_srcSystem(), m.get_type()) for m in ms}

        got: dict[tuple[int, str], Any] = {}
        for m in gcs.receive(20.0, until=answered):
            if (m.get_srcSystem(), m.get_type()) in wanted:
                got[(m.get_srcSystem(), m.get_type())] = m
        assert got[(2, "COMMAND_ACK")].result == mavlink.MAV_RESULT_ACCEPTED
        assert got[(2, "PARAM_VALUE")].param_value == pytest.approx(0.5)
        home1, origin2 = got[(1, "HOME_POSITION")], got[(2, "GPS_GLOBAL_ORIGIN")]
        # vehicle 2 started 5 m east of vehicle 1: its origin is 5 m east (1e-7 deg of longitude
        # is 7.54 mm at 47.4 deg on WGS-84)
        assert origin2.latitude == home1.latitude
        assert abs((origin2.longitude - home1.longitude) * 7.54e-3 - 5.0) < 0.02
        assert sim.poll() is None
    finally:
        gcs.close()
        onboard.close()
        sim.terminate()
        sim.wait(10)
