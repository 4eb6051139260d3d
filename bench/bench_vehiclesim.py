"""How many vehiclesim vehicles one process keeps in real time (250 Hz, PX4 default telemetry).

For N = 1, 10, 100, 300, 1000 the fleet runs lockstep (as fast as it can) for up to 2 s of sim
time (less when slow, so each run takes about 2 s of wall time), every vehicle sending its
default PX4 streams to a sink socket drained by a separate process (so the drain neither shares
the GIL nor counts in this process's CPU time). Reported per N and telemetry encoder: the
real-time factor it sustains (sim s per wall s, >= 1 keeps real time), CPU seconds per sim
second, telemetry datagrams and frames per sim second, and the fraction of the datagrams the
sink received.

Encoders, measured in the same run: ``auto`` (the default: numpy batch,
:func:`vehiclesim.telemetry.pack_due`, when a tick has enough frames due), ``pymavlink`` (one
pymavlink message built and packed per frame, the reference) and the same fleet with telemetry
off (physics, control, supervision and socket polling only).
"Vehicles in real time" is the largest N measured with RTF >= 1 and, past it, the estimate
N x RTF at the first N that falls behind (vehicle throughput is about constant there).
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing as mp
import socket
import statistics
import time
from multiprocessing.connection import Connection

from vehiclesim import telemetry as tel
from vehiclesim.fleet import Fleet, FleetConfig

SIZES = (1, 10, 100, 300, 1000)
MAX_SIM_S = 2.0
TARGET_WALL_S = 2.0


def _drain(conn: Connection) -> None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 23)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.05)
    conn.send(s.getsockname())
    count = 0
    while True:
        with contextlib.suppress(OSError):
            s.recv(65535)
            count += 1
            continue
        if conn.poll():
            msg = conn.recv()
            if msg == "stop":
                break
            conn.send(count)  # "count": datagrams so far
    conn.send(count)
    s.close()


class Sink:
    """A UDP sink in its own process; :meth:`received` counts the datagrams it got."""

    def __init__(self) -> None:
        ctx = mp.get_context("fork")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_drain, args=(child,), daemon=True)
        self._proc.start()
        self.addr: tuple[str, int] = self._conn.recv()

    def received(self) -> int:
        time.sleep(0.1)  # let it drain the socket buffer
        self._conn.send("count")
        return int(self._conn.recv())

    def close(self) -> None:
        self._conn.send("stop")
        self._conn.recv()
        self._proc.join(2.0)


def measure(sink: Sink, n: int, encoder: str, telemetry: bool = True) -> dict[str, float]:
    fleet = Fleet(
        FleetConfig(
            count=n,
            bind_port_base=0,
            remote_port_base=None,
            lockstep=True,
            telemetry_encoder=encoder,
        )
    )
    try:
        for ep in fleet.endpoints:
            ep.remote = sink.addr
            ep.locked_remote = True
        if not telemetry:
            for k in range(len(tel.STREAMED)):
                fleet.schedule.interval_s[:, k] = math.inf
                fleet.schedule.next_s[:, k] = math.inf
        w = time.perf_counter()
        fleet.run_for(0.2)  # warm-up, and a first estimate of the speed
        rtf0 = 0.2 / (time.perf_counter() - w)
        sim_s = min(MAX_SIM_S, max(0.2, round(TARGET_WALL_S * rtf0, 1)))
        r0 = sink.received()
        d0 = sum(ep.sent_datagrams for ep in fleet.endpoints)
        f0 = sum(ep.sent_frames for ep in fleet.endpoints)
        w0, c0 = time.perf_counter(), time.process_time()
        fleet.run_for(sim_s)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        dg = sum(ep.sent_datagrams for ep in fleet.endpoints) - d0
        fr = sum(ep.sent_frames for ep in fleet.endpoints) - f0
        got = sink.received() - r0
    finally:
        fleet.close()
    return {
        "rtf": sim_s / wall,
        "cpu_per_sim_s": cpu / sim_s,
        "datagrams_per_s": dg / sim_s,
        "frames_per_s": fr / sim_s,
        "delivered": got / dg if dg else math.nan,
    }


def _realtime(results: dict[int, float]) -> str:
    """Vehicles kept in real time from {N: RTF}."""
    ok = [n for n, r in results.items() if r >= 1.0]
    behind = [n for n, r in results.items() if r < 1.0]
    best = max(ok, default=0)
    if not behind:
        return f">= {best} (all sizes keep real time)"
    first = min(n for n in behind if n > best) if any(n > best for n in behind) else min(behind)
    est = max(best, first * results[first])
    return f"{best} measured; ~{est:.0f} estimated (N x RTF at N = {first})"


def main() -> None:
    sink = Sink()
    rtf: dict[str, dict[int, float]] = {"auto": {}, "pymavlink": {}}
    print(
        "N     encoder    RTF   CPU s/sim s  datagrams/s  frames/s  delivered"
        " | RTF(no tel)  auto/pymavlink"
    )
    try:
        for n in SIZES:
            rows: dict[str, dict[str, float]] = {}
            runs = [measure(sink, n, "auto") for _ in range(2)]
            rows["auto"] = runs[0] | {"rtf": statistics.median(r["rtf"] for r in runs)}
            rows["pymavlink"] = measure(sink, n, "pymavlink")
            base = measure(sink, n, "batch", telemetry=False)
            for enc, r in rows.items():
                rtf[enc][n] = r["rtf"]
                tail = (
                    f" | {base['rtf']:11.2f}  {r['rtf'] / rows['pymavlink']['rtf']:6.1f}x"
                    if enc == "auto"
                    else f" | CPU no tel {base['cpu_per_sim_s']:.3f}"
                )
                print(
                    f"{n:<5} {enc:<9} {r['rtf']:6.2f}  {r['cpu_per_sim_s']:11.3f}"
                    f"  {r['datagrams_per_s']:11.0f}  {r['frames_per_s']:8.0f}"
                    f"  {r['delivered']:9.3f}{tail}",
                    flush=True,
                )
    finally:
        sink.close()
    for enc, res in rtf.items():
        print(f"vehicles in real time, {enc}: {_realtime(res)}")


if __name__ == "__main__":
    main()
