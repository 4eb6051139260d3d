"""Bus benchmarks: codec cost against a json baseline, and neighbour-state age on loopback.

* codec: encode and decode of a VehicleStateMsg (median us over repeated batches), against
  ``json.dumps``/``json.loads`` of the same fields measured in the same run.
* liveliness: a third session connects to a listening one, declares a token and closes; a watch
  on a fourth (connected too) sees the join and the loss, and an explicit withdrawal on it: the
  time from the call to the watch's callback (median and max of ``LIVELINESS_REPEATS``).
* state age: two peer Zenoh sessions on tcp/127.0.0.1 (free port, no scouting) in this process;
  a publisher thread puts N vehicles' states at 50 Hz each (spread evenly over the period); the
  subscriber holds one latest-wins subscription per vehicle (as agents do) and measures, in the
  asyncio handler, age = time.monotonic() - stamp_s (publish -> callback in asyncio).
  Aim: p99 under 5 ms.
"""

from __future__ import annotations

import asyncio
import json
import math
import socket
import statistics
import threading
import time
from collections.abc import Callable
from pathlib import Path

from bench.reference import per_call_us
from coordinator.bus.codec import VehicleStateMsg, decode, encode
from coordinator.bus.session import open_bus

LOOPBACK = Path(__file__).resolve().parents[1] / "configs" / "zenoh" / "loopback.json5"
RATE_HZ = 50.0


def _median_us(fn: Callable[[], object], n: int = 2000, batches: int = 9) -> float:
    """Median over ``batches`` of the mean cost of ``n`` calls, in microseconds."""
    return per_call_us(fn, n, batches)


def bench_codec() -> None:
    m = VehicleStateMsg(
        "udp14540-1",
        12345,
        1234.5678,
        (1.1, -2.2, -10.3),
        (0.5, 0.25, -0.1),
        (0.01, -0.02, 1.57),
        (3.0, -4.0),
        (0.1, 0.2),
        7,
    )
    wire = encode(m)
    as_dict = {
        "vehicle_id": m.vehicle_id,
        "seq": m.seq,
        "stamp_s": m.stamp_s,
        "pos_ned_m": m.pos_ned_m,
        "vel_ned_mps": m.vel_ned_mps,
        "euler_rad": m.euler_rad,
        "xi": m.xi,
        "xi_dot": m.xi_dot,
        "flags": m.flags,
    }
    text = json.dumps(as_dict).encode()
    enc = _median_us(lambda: encode(m))
    dec = _median_us(lambda: decode(wire))
    jenc = _median_us(lambda: json.dumps(as_dict).encode())
    jdec = _median_us(lambda: json.loads(text))
    print(f"codec  VehicleStateMsg: {len(wire)} B binary vs {len(text)} B json")
    print(f"codec  encode {enc:6.2f} us  (json.dumps {jenc:6.2f} us, ratio {enc / jenc:4.2f})")
    print(f"codec  decode {dec:6.2f} us  (json.loads {jdec:6.2f} us, ratio {dec / jdec:4.2f})")
    print("       (decode builds a validated frozen message; json.loads only a dict)")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _age_run(n_vehicles: int, duration_s: float) -> tuple[list[float], int, int]:
    port = _free_port()
    pub = open_bus(LOOPBACK, "bench", listen=[f"tcp/127.0.0.1:{port}"], connect=[])
    sub = open_bus(LOOPBACK, "bench", listen=[], connect=[f"tcp/127.0.0.1:{port}"])
    ages: list[float] = []
    measuring = [False]

    def on_state(msg: VehicleStateMsg) -> None:
        if measuring[0]:
            ages.append(time.monotonic() - msg.stamp_s)

    subs = [sub.subscribe_state(i + 1, on_state) for i in range(n_vehicles)]
    stop = threading.Event()
    sent = [0]

    def publisher() -> None:
        period = 1.0 / RATE_HZ
        t0 = time.monotonic()
        k = 0
        while not stop.is_set():
            for i in range(n_vehicles):
                due = t0 + (k + i / n_vehicles) * period
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                pub.publish_state(
                    VehicleStateMsg(
                        i + 1, k, time.monotonic(), (k, i, -5.0), (1.0, 0.0, 0.0), (0.0, 0.0, 0.0)
                    )
                )
                sent[0] += 1
            k += 1

    thread = threading.Thread(target=publisher, daemon=True)
    thread.start()
    await asyncio.sleep(0.5)  # declarations propagate, warm-up
    measuring[0] = True
    sent0 = sent[0]
    await asyncio.sleep(duration_s)
    measuring[0] = False
    sent_n = sent[0] - sent0
    stop.set()
    thread.join(2.0)
    coalesced = sum(s.stats.coalesced for s in subs)
    sub.close()
    pub.close()
    return ages, sent_n, coalesced


def bench_age(duration_s: float = 3.0) -> None:
    for n in (3, 10, 100):
        ages, sent, coalesced = asyncio.run(_age_run(n, duration_s))
        ages_ms = sorted(a * 1e3 for a in ages)
        if not ages_ms:
            print(f"age    {n:3d} publishers: nothing received")
            continue
        p50 = statistics.median(ages_ms)
        p99 = ages_ms[min(len(ages_ms) - 1, int(0.99 * len(ages_ms)))]
        ok = "ok" if p99 < 5.0 else "ABOVE AIM"
        print(
            f"age    {n:3d} publishers x {RATE_HZ:.0f} Hz: "
            f"median {p50:5.2f} ms, p99 {p99:5.2f} ms, "
            f"max {ages_ms[-1]:6.2f} ms  ({len(ages)} delivered / {sent} sent, "
            f"{coalesced} coalesced)  [{ok}: p99 < 5 ms]"
        )


LIVELINESS_REPEATS = 5


async def _liveliness_run() -> tuple[float, float, float]:
    port = _free_port()
    a = open_bus(LOOPBACK, "bench", listen=[f"tcp/127.0.0.1:{port}"], connect=[])
    b = open_bus(LOOPBACK, "bench", listen=[], connect=[f"tcp/127.0.0.1:{port}"])
    seen: dict[tuple[str, bool], float] = {}
    watch = a.watch_alive(lambda agent, up: seen.setdefault((agent, up), time.monotonic()))

    async def wait_for(key: tuple[str, bool]) -> float:
        t0 = time.monotonic()
        while key not in seen and time.monotonic() - t0 < 10.0:
            await asyncio.sleep(0.001)
        return seen.get(key, math.nan)

    try:
        c = open_bus(LOOPBACK, "bench", listen=[], connect=[f"tcp/127.0.0.1:{port}"])
        await asyncio.sleep(0.3)  # connected
        t = time.monotonic()
        c.declare_alive("c1")
        join = await wait_for(("c1", True)) - t
        t = time.monotonic()
        c.close()
        loss = await wait_for(("c1", False)) - t
        b.declare_alive("b1")
        await wait_for(("b1", True))
        t = time.monotonic()
        b.withdraw_alive("b1")
        withdraw = await wait_for(("b1", False)) - t
    finally:
        watch.close()
        b.close()
        a.close()
    return join, loss, withdraw


def bench_liveliness() -> None:
    runs = [asyncio.run(_liveliness_run()) for _ in range(LIVELINESS_REPEATS)]
    for k, what in enumerate(("join (declare)", "loss (session closed)", "loss (withdrawn)")):
        ms = [r[k] * 1e3 for r in runs]
        print(
            f"liveliness {what:<22}: median {statistics.median(ms):6.2f} ms, "
            f"max {max(ms):6.2f} ms ({LIVELINESS_REPEATS} runs)"
        )


def main() -> None:
    bench_codec()
    bench_liveliness()
    bench_age()


if __name__ == "__main__":
    main()
