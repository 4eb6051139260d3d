"""Replay timing on real Zenoh sessions, under an injectable clock: a seek puts the latest
state before it at once (and no earlier event), the clock runs at ``speed``, a pause holds it;
the bytes put are the recorded codec bytes."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest
import zenoh

from coordinator.bus.codec import EventMsg, VehicleStateMsg, decode, encode
from coordinator.bus.zconfig import open_session
from coordinator.record.jsonform import ALIVE, message_json
from coordinator.record.mcapfile import McapRecording
from coordinator.record.replay import Replayer
from tests.ports import free_tcp_port

ZENOH = Path(__file__).resolve().parents[2] / "configs" / "zenoh" / "loopback.json5"
T0_NS = 1_800_000_000_000_000_000


def _state(k: int) -> VehicleStateMsg:
    return decode(encode(VehicleStateMsg("1", k, k * 0.1, (0.1 * k, 0.0, -1.0), (0, 0, 0),
                                         (0, 0, 0))))  # type: ignore[return-value]  # fmt: skip


def _recording(path: Path) -> None:
    f = McapRecording(path)
    f.add("formup/s/alive/1", ALIVE, {"agent_id": "1", "alive": True}, T0_NS)
    for k in range(41):  # states every 0.1 s for 4 s
        f.add("formup/s/vehicle/1/state", "formup.VehicleState", message_json(_state(k)),
              T0_NS + k * 100_000_000)  # fmt: skip
        if k == 10:
            ev = EventMsg("info", "", "one second in", {}, 1.0)
            f.add("formup/s/mission/event", "formup.Event", message_json(ev), T0_NS + 10**9 + 1)
    f.close()


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _until(pred, timeout_s: float = 5.0) -> bool:  # type: ignore[no-untyped-def]
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(0.01)
    return False


@pytest.mark.timeout(60)
def test_seek_speed_and_pause(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    _recording(path)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    pub = open_session(ZENOH, listen=[endpoint], connect=[])
    sub = open_session(ZENOH, listen=[], connect=[endpoint])
    got: list[tuple[str, bytes]] = []
    alive: list[str] = []
    lock = threading.Lock()

    def on_sample(s: zenoh.Sample) -> None:
        with lock:
            got.append((str(s.key_expr), s.payload.to_bytes()))

    subs = [
        sub.declare_subscriber("formup/s/**", on_sample),
        sub.liveliness().declare_subscriber(
            "formup/s/alive/*", lambda s: alive.append(str(s.key_expr)), history=True
        ),
    ]
    clock = Clock()
    rp = Replayer(pub, path, speed=2.0, start_s=2.0, clock=clock)
    stop = threading.Event()
    worker = threading.Thread(target=rp.run, args=(stop, 0.005), daemon=True)
    try:
        time.sleep(0.5)  # the subscriber's session has joined
        worker.start()
        assert rp.started.wait(5.0)
        # the seek: the latest state before 2.0 s (k = 19), the token, no event; then the
        # state of 2.0 s itself (k = 20), due at once
        assert _until(lambda: len(got) >= 2 and alive == ["formup/s/alive/1"])
        time.sleep(0.2)
        assert [decode(p).seq for _, p in got] == [19, 20]  # type: ignore[union-attr]
        assert got[0][1] == encode(_state(19))  # the recorded bytes
        clock.t += 0.5  # 0.5 s of wall = 1 s of recording at 2x: states 20..30
        assert _until(lambda: len(got) == 12)
        time.sleep(0.2)
        assert [decode(p).seq for _, p in got][-1] == 30  # type: ignore[union-attr]
        assert rp.position_s() == pytest.approx(3.0)
        rp.pause()
        clock.t += 10.0  # paused: the replay clock holds
        time.sleep(0.2)
        assert len(got) == 12 and rp.position_s() == pytest.approx(3.0)
        rp.resume()
        clock.t += 0.25  # 0.5 s more: 31..35
        assert _until(lambda: len(got) == 17)
        assert rp.position_s() == pytest.approx(3.5)
        clock.t += 100.0
        worker.join(5.0)
        assert not worker.is_alive() and rp.published == 1 + 22
        assert _until(lambda: len(got) == 22)
        assert [decode(p).seq for _, p in got] == [19, *range(20, 41)]  # type: ignore[union-attr]
        assert all(k == "formup/s/vehicle/1/state" for k, _ in got)  # the event was before
    finally:
        stop.set()
        worker.join(5.0)
        for s in subs:
            s.undeclare()
        rp.close()
        pub.close()
        sub.close()
