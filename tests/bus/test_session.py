"""Real Zenoh sessions on 127.0.0.1 (peer mode, no scouting, free ports), and a real router in
its own process: delivery, latest-wins coalescing, key isolation on the wire, liveliness,
the snapshot queryable, decode-error counting."""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from coordinator.bus.codec import (
    SnapshotMsg,
    StatusMsg,
    VehicleStateMsg,
    encode,
)
from coordinator.bus.keys import SwarmKeys
from coordinator.bus.session import Bus, open_bus
from coordinator.bus.zconfig import BusOpenError, load_config
from coordinator.errors import ConfigError
from tests.ports import free_tcp_port as free_port

ROOT = Path(__file__).resolve().parents[2]
LOOPBACK = ROOT / "configs" / "zenoh" / "loopback.json5"
CLIENT = ROOT / "configs" / "zenoh" / "client.json5"
SWARM = "test"


def state(vid: int | str, seq: int, x: float = 0.0) -> VehicleStateMsg:
    return VehicleStateMsg(vid, seq, time.monotonic(), (x, 2.0, -3.0), (0.5, 0, 0), (0, 0, 1.5))


async def until(pred: Callable[[], bool], timeout_s: float, poll_s: float = 0.005) -> float:
    """Wait (in the loop) until ``pred()``; return the seconds it took, fail after timeout."""
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"condition not met within {timeout_s} s")
        await asyncio.sleep(poll_s)
    return time.monotonic() - t0


@pytest.fixture(scope="module")
def pair() -> Iterator[tuple[Bus, Bus, int]]:
    """Two peer sessions: ``a`` listens on a free port, ``b`` connects to it."""
    port = free_port()
    a = open_bus(LOOPBACK, SWARM, listen=[f"tcp/127.0.0.1:{port}"], connect=[])
    b = open_bus(LOOPBACK, SWARM, listen=[], connect=[f"tcp/127.0.0.1:{port}"])
    yield a, b, port
    b.close()
    a.close()


async def warm_up(pub: Bus, sub_pred: Callable[[], bool], vid: int | str) -> None:
    """Publish until the subscriber's declaration has reached the publisher."""
    t0 = time.monotonic()
    seq = 0
    while not sub_pred():
        pub.publish_state(state(vid, seq))
        seq += 1
        await asyncio.sleep(0.01)
        assert time.monotonic() - t0 < 10.0, "subscription never matched"


# ------------------------------------------------------------------ configuration


def test_bad_config_files_raise_config_error_naming_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: 'peer', bogus_field: 1 }")
    with pytest.raises(ConfigError) as info:
        load_config(bad)
    assert info.value.path == str(bad) and "bogus_field" in info.value.reason
    broken = tmp_path / "broken.json5"
    broken.write_text("{ mode: ")
    with pytest.raises(ConfigError, match=r"broken\.json5"):
        load_config(broken)
    with pytest.raises(ConfigError, match="no such file"):
        load_config(tmp_path / "absent.json5")
    with pytest.raises(ConfigError) as info:
        load_config(LOOPBACK, mode="satellite")
    assert info.value.field == "mode"


def test_overrides_replace_the_files_endpoints() -> None:
    c = load_config(LOOPBACK, mode="client", listen=[], connect=["tcp/127.0.0.1:1234"])
    assert c.get_json("mode") == '"client"'
    assert c.get_json("connect/endpoints") == '["tcp/127.0.0.1:1234"]'
    assert c.get_json("listen/endpoints") == "[]"
    assert load_config(LOOPBACK).get_json("scouting/multicast/enabled") == "false"


def test_listening_on_a_taken_port_is_a_bus_open_error(pair: tuple[Bus, Bus, int]) -> None:
    _, _, port = pair
    strict = ROOT / "configs" / "zenoh" / "router.json5"  # listen.exit_on_failure defaults true
    with pytest.raises(BusOpenError):
        open_bus(strict, SWARM, mode="peer", listen=[f"tcp/127.0.0.1:{port}"])


# ------------------------------------------------------------------ delivery


async def test_states_cross_between_two_peer_sessions(pair: tuple[Bus, Bus, int]) -> None:
    a, b, _ = pair
    queue: asyncio.Queue[VehicleStateMsg] = asyncio.Queue()
    sub = b.subscribe_state(1, queue.put_nowait)
    try:
        await warm_up(a, lambda: sub.stats.received > 0, 1)
        while not queue.empty():
            queue.get_nowait()
        sent, got = [], []
        for seq in range(100, 120):
            m = state(1, seq, x=seq * 0.5)
            sent.append(m)
            a.publish_state(m)
            # each state is awaited before the next goes out (generous timeout): none can be
            # coalesced away, however slowly a loaded machine runs the loop
            got.append(await asyncio.wait_for(queue.get(), 10.0))
        assert got == sent  # every state, in order, exact (values are float32-representable)
        assert sub.latest == sent[-1]
        assert sub.stats.decode_errors == 0
    finally:
        sub.close()


async def test_latest_wins_while_the_loop_is_busy(pair: tuple[Bus, Bus, int]) -> None:
    a, b, _ = pair
    seen: list[int] = []
    sub = b.subscribe_state(4, lambda m: seen.append(m.seq))
    try:
        await warm_up(a, lambda: sub.stats.received > 0, 4)
        await asyncio.sleep(0.05)
        base = sub.stats.received
        seen.clear()
        for seq in range(1000, 1100):  # the loop is blocked while these arrive
            a.publish_state(state(4, seq))
            time.sleep(0.0005)  # paced: a back-to-back burst may overflow Zenoh's DROP queue
        # deliberately block the loop until all 100 have arrived, or none has for 1 s (Zenoh
        # shed the rest): a count awaited, not counted in a fixed window of wall clock
        t_last, n_last = time.monotonic(), sub.stats.received
        while sub.stats.received < base + 100 and time.monotonic() - t_last < 1.0:
            time.sleep(0.01)
            if sub.stats.received != n_last:
                t_last, n_last = time.monotonic(), sub.stats.received
        received = sub.stats.received - base
        await until(lambda: bool(seen), 2.0)
        await asyncio.sleep(0.05)
        # states use CongestionControl.DROP: under load (parallel test workers) Zenoh sheds some
        assert received >= 50
        assert seen == [1099]  # ~100 samples, one wake-up, only the newest delivered
        assert sub.stats.coalesced >= received - 1
    finally:
        sub.close()


async def test_a_subscriber_on_vehicle_2_gets_no_vehicle_3_bytes_on_the_wire(
    pair: tuple[Bus, Bus, int],
) -> None:
    """c reaches a only through a byte-counting TCP relay, and subscribes to vehicle 2 only."""
    a, _, port = pair
    relay_port, counted = free_port(), [0]
    server = socket.create_server(("127.0.0.1", relay_port))

    def pump(src: socket.socket, dst: socket.socket, count: bool) -> None:
        try:
            while data := src.recv(65536):
                if count:
                    counted[0] += len(data)
                dst.sendall(data)
        except OSError:
            pass
        finally:
            for s in (src, dst):
                with contextlib.suppress(OSError):
                    s.shutdown(socket.SHUT_RDWR)

    def accept() -> None:
        try:
            down, _ = server.accept()
        except OSError:
            return
        up = socket.create_connection(("127.0.0.1", port))
        threading.Thread(target=pump, args=(down, up, False), daemon=True).start()
        threading.Thread(target=pump, args=(up, down, True), daemon=True).start()

    threading.Thread(target=accept, daemon=True).start()
    c = open_bus(LOOPBACK, SWARM, listen=[], connect=[f"tcp/127.0.0.1:{relay_port}"])
    try:
        sub2 = c.subscribe_state(2)
        await warm_up(a, lambda: sub2.stats.received > 0, 2)
        await asyncio.sleep(0.3)
        n, frame = 200, len(encode(state(3, 0)))
        before = counted[0]
        for seq in range(n):
            a.publish_state(state(3, seq))
            if seq % 20 == 0:
                await asyncio.sleep(0.002)
        await asyncio.sleep(0.3)
        bytes_v3 = counted[0] - before
        before, rx_before = counted[0], sub2.stats.received
        for seq in range(n):
            a.publish_state(state(2, seq))
            if seq % 20 == 0:
                await asyncio.sleep(0.002)
        # Zenoh's best-effort, drop-on-congestion publishers may shed a few of a burst under
        # load, so require 90 % of vehicle 2's states, against under 5 % of one burst's bytes
        # for vehicle 3's.
        await until(lambda: sub2.stats.received >= rx_before + 0.9 * n, 2.0)
        await asyncio.sleep(0.2)
        bytes_v2 = counted[0] - before
        assert bytes_v2 >= 0.9 * n * frame  # vehicle 2's states did cross the relay...
        assert bytes_v3 < 0.05 * n * frame  # ...vehicle 3's did not (keep-alives at most)
        assert sub2.stats.received <= rx_before + n
        assert sub2.latest is not None and sub2.latest.vehicle_id == "2"
    finally:
        c.close()
        server.close()


async def test_malformed_payloads_are_counted_and_delivery_carries_on(
    pair: tuple[Bus, Bus, int],
) -> None:
    a, b, _ = pair
    got: list[VehicleStateMsg] = []
    sub = b.subscribe_state(5, got.append)
    try:
        await warm_up(a, lambda: sub.stats.received > 0, 5)
        await asyncio.sleep(0.05)
        got.clear()
        errors0, bus_errors0 = sub.stats.decode_errors, b.decode_errors
        key = a.keys.state(5)
        a.session.put(key, b"\x00garbage")
        a.session.put(key, encode(state(5, 1))[:-1])
        a.session.put(key, encode(state(6, 1)))  # a valid state, but of another vehicle
        a.session.put(key, encode(StatusMsg(5, 0, 0.0, "x", False, "px4", 0.0, 0.0)))
        a.publish_state(state(5, 777))
        await until(lambda: bool(got) and got[-1].seq == 777, 2.0)
        # the bad payloads went out by session.put, the good one by the bus's state publisher (its
        # own priority, DATA_HIGH): Zenoh may deliver them in either order (fresh-clone hog run
        # h25: 777 came first, 1 of the 4 errors counted), so the counts are waited for
        await until(
            lambda: sub.stats.decode_errors - errors0 >= 4 and b.decode_errors - bus_errors0 >= 4,
            2.0,
        )
        assert sub.stats.decode_errors - errors0 == 4
        assert b.decode_errors - bus_errors0 == 4
        assert [m.seq for m in got] == [777]
    finally:
        sub.close()


# ------------------------------------------------------------------ liveliness


async def test_liveliness_join_and_loss_are_seen_in_order(
    pair: tuple[Bus, Bus, int],
) -> None:
    """A join, a close and an explicit withdrawal each reach the watcher, in order (the time
    they take is a figure of bench/bench_bus.py: liveliness join / loss latency)."""
    a, b, port = pair
    events: list[tuple[str, bool]] = []
    watch = a.watch_alive(lambda agent, up: events.append((agent, up)))
    b.declare_alive(7)  # present before c appears; withdrawn explicitly below
    c = open_bus(LOOPBACK, SWARM, listen=[], connect=[f"tcp/127.0.0.1:{port}"])
    closed = False
    try:
        c.declare_alive("udp14540-1")
        await until(lambda: {"7", "udp14540-1"} <= watch.alive, 10.0)
        c.close()
        closed = True
        await until(lambda: "udp14540-1" not in watch.alive, 10.0)
        mine = [e for e in events if e[0] == "udp14540-1"]
        assert mine == [("udp14540-1", True), ("udp14540-1", False)]
        b.withdraw_alive(7)
        await until(lambda: "7" not in watch.alive, 10.0)
        assert [e for e in events if e[0] == "7"] == [("7", True), ("7", False)]
        assert watch.joins >= 2 and watch.losses >= 2
    finally:
        if not closed:
            c.close()
        watch.close()


async def test_a_late_watcher_sees_existing_tokens_from_history(
    pair: tuple[Bus, Bus, int],
) -> None:
    a, b, _ = pair
    b.declare_alive("mission")
    await asyncio.sleep(0.2)
    watch = a.watch_alive()
    try:
        await until(lambda: "mission" in watch.alive, 2.0)
    finally:
        watch.close()
        b.withdraw_alive("mission")


# ------------------------------------------------------------------ snapshot queryable


async def test_the_queryable_answers_the_current_snapshot(pair: tuple[Bus, Bus, int]) -> None:
    a, b, _ = pair
    current = [SnapshotMsg(1.0, (state(1, 1),), ())]
    a.serve_snapshot(lambda: current[0])
    await asyncio.sleep(0.1)
    assert await b.query_snapshot(timeout_s=2.0) == current[0]
    current[0] = SnapshotMsg(
        2.0,
        tuple(state(i, 10 + i) for i in (1, 2, 3)),
        (StatusMsg(1, 0, 2.0, "OFFBOARD", True, "px4", 0.25, 50.0),),
    )
    snap = await b.query_snapshot(timeout_s=2.0)
    assert snap == current[0] and len(snap.states) == 3
    # another swarm on the same session: nobody answers, None (at the latest after the timeout;
    # Zenoh may know sooner that no queryable matches)
    other = Bus(b.session, SwarmKeys("nobody-here"))
    assert await other.query_snapshot(timeout_s=0.3) is None
    assert a.snapshots_served >= 2


# ------------------------------------------------------------------ separate processes

PUBLISHER = textwrap.dedent(
    """
    import sys, time
    from coordinator.bus.codec import VehicleStateMsg
    from coordinator.bus.session import open_bus
    bus = open_bus(sys.argv[1], "test", connect=[sys.argv[2]])
    bus.declare_alive("pub-9")
    print("ready", flush=True)
    for seq in range(1500):  # 30 s at 50 Hz at most; the test kills it long before
        t = time.monotonic()
        bus.publish_state(VehicleStateMsg(9, seq, t, (seq, 0, -1), (1, 0, 0), (0, 0, 0)))
        time.sleep(0.02)
    """
)


async def test_separate_processes_reach_each_other_through_a_router() -> None:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    router = subprocess.Popen(
        [sys.executable, "-m", "coordinator", "router", "--listen", endpoint],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        text=True,
    )
    publisher = None
    try:
        line = await asyncio.wait_for(asyncio.to_thread(router.stdout.readline), 10.0)
        assert f"listening on {endpoint}" in line
        publisher = subprocess.Popen(
            [sys.executable, "-c", PUBLISHER, str(CLIENT), endpoint],
            cwd=ROOT,
            env=env,
            stdout=subprocess.PIPE,
            text=True,
        )
        with open_bus(CLIENT, SWARM, connect=[endpoint]) as bus:
            got: list[VehicleStateMsg] = []
            sub = bus.subscribe_state(9, got.append)
            watch = bus.watch_alive()
            await until(lambda: len(got) >= 20, 15.0)
            seqs = [m.seq for m in got]
            assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
            assert got[-1].pos_ned_m[0] == float(got[-1].seq)
            await until(lambda: "pub-9" in watch.alive, 2.0)
            publisher.kill()  # no clean close: the router sees the link drop
            publisher.wait(5)
            # the loss reaches this client through the router (how soon: bench_bus)
            await until(lambda: "pub-9" not in watch.alive, 15.0)
            assert sub.stats.decode_errors == 0
        router.send_signal(signal.SIGINT)
        assert router.wait(20) == 0  # Ctrl-C stops it cleanly (5 s was too short on a loaded CI)
    finally:
        for p in (publisher, router):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(5)
