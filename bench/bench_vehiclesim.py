"""How many vehiclesim vehicles one process keeps in real time (250 Hz, PX4 default telemetry).

For N = 1, 10, 100, 1000 (stopping once a size falls behind) the fleet runs lockstep (as fast as
it can) for a few seconds of sim time, every vehicle sending its default PX4 streams to a sink
socket that drains them. Reported per N: the real-time factor it sustains (sim s per wall s, >= 1
means it keeps real time), CPU seconds per sim second, telemetry datagrams and frames per second.
Baseline in the same run: the same fleet with telemetry off (physics, control and socket
polling only), and the ratio between the two.
"""

from __future__ import annotations

import contextlib
import math
import socket
import statistics
import threading
import time

from vehiclesim import telemetry as tel
from vehiclesim.fleet import Fleet, FleetConfig


def _sink() -> tuple[socket.socket, threading.Event]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    s.settimeout(0.2)
    stop = threading.Event()

    def drain() -> None:
        while not stop.is_set():
            with contextlib.suppress(OSError):
                s.recv(65535)

    threading.Thread(target=drain, daemon=True).start()
    return s, stop


def measure(n: int, sim_s: float, telemetry: bool) -> dict[str, float]:
    sink, stop = _sink()
    fleet = Fleet(FleetConfig(count=n, bind_port_base=0, remote_port_base=None, lockstep=True))
    try:
        for ep in fleet.endpoints:
            ep.remote = sink.getsockname()
            ep.locked_remote = True
        if not telemetry:
            for k in range(len(tel.STREAMED)):
                fleet.schedule.interval_s[:, k] = math.inf
                fleet.schedule.next_s[:, k] = math.inf
        fleet.run_for(0.2)  # warm-up
        d0 = sum(ep.sent_datagrams for ep in fleet.endpoints)
        f0 = sum(ep.sent_frames for ep in fleet.endpoints)
        w0, c0 = time.perf_counter(), time.process_time()
        fleet.run_for(sim_s)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        dg = sum(ep.sent_datagrams for ep in fleet.endpoints) - d0
        fr = sum(ep.sent_frames for ep in fleet.endpoints) - f0
    finally:
        fleet.close()
        stop.set()
        sink.close()
    return {
        "rtf": sim_s / wall,
        "cpu_per_sim_s": cpu / sim_s,
        "datagrams_per_s": dg / sim_s,
        "frames_per_s": fr / sim_s,
    }


def main() -> None:
    print("N     RTF(tel)  CPU s/sim s  datagrams/s  frames/s   | RTF(no tel)  ratio")
    for n in (1, 10, 100, 1000):
        sim_s = 2.0 if n <= 100 else 1.0
        runs = [measure(n, sim_s, True) for _ in range(2 if n < 1000 else 1)]
        base = measure(n, sim_s, False)
        rtf = statistics.median(r["rtf"] for r in runs)
        r = runs[0]
        print(
            f"{n:<5} {rtf:8.2f}  {r['cpu_per_sim_s']:11.3f}  {r['datagrams_per_s']:11.0f}"
            f"  {r['frames_per_s']:9.0f}  | {base['rtf']:11.2f}  {base['rtf'] / rtf:5.1f}x",
            flush=True,
        )
        if rtf < 1.0:
            print(f"falls behind real time at N = {n}")
            break


if __name__ == "__main__":
    main()
