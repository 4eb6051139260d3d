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

Then the paced real-time loop (:meth:`Fleet.run`, what ``formup sim`` runs by default) at 10, 100
and 300 vehicles, parked (disarmed on the ground) and flying (armed, hovering at 5 m after an
AUTO.TAKEOFF: the position controller runs), ``PACED_RUNS`` windows of ``PACED_S`` each: its
real-time factor (sim s / wall s), late ticks (computed after their deadline, see
:mod:`vehiclesim.realtime`), the largest lateness, datagrams per wall second, this process's CPU
per sim second, and at the sink (its own process) every vehicle's ATTITUDE rate by kernel receive
time (``SO_TIMESTAMPNS``) against PX4's 100 Hz -- the worst vehicle of every run and the median
-- and the burst sizes (datagrams within 250 us of each: median, 90th percentile). Beside each
row, the same fleet stepped back to back (lockstep) for ``LOCKSTEP_S``: the ceiling. One more row
flies ``BURST_N`` with ``--burst-telemetry`` (every datagram of a tick at its end). The machine
is shared: the 1-minute load average is printed with each row.
"""

from __future__ import annotations

import array
import math
import multiprocessing as mp
import os
import select
import socket
import statistics
import time
from multiprocessing.connection import Connection

import numpy as np

from vehiclesim import personality as pers
from vehiclesim.fleet import Fleet
from vehiclesim.fleetconfig import FleetConfig
from vehiclesim.schedule import STREAMED

SIZES = (1, 10, 100, 300, 1000)
MAX_SIM_S = 2.0
TARGET_WALL_S = 2.0
PACED_SIZES = (10, 100, 300)
PACED_S = 3.0  # wall (= sim) seconds per paced window
PACED_RUNS = 2
TAKEOFF_S = 6.0  # sim seconds of take-off before a flying fleet is measured
LOCKSTEP_S = 1.0
BURST_N = 100
ATT_HZ = pers.PX4.default_rates_hz[pers.MSG_ATTITUDE]


SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
ATTITUDE_ID = 30


def _attitude_frames(data: bytes) -> int:
    """ATTITUDE frames in one datagram of MAVLink 2 frames (header walk, no decode)."""
    count, off, end = 0, 0, len(data)
    while off + 12 <= end and data[off] == 0xFD:
        if data[off + 7] == ATTITUDE_ID and data[off + 8] == 0 and data[off + 9] == 0:
            count += 1
        off += 12 + data[off + 1] + (13 if data[off + 2] & 1 else 0)
    return count


def _drain(conn: Connection) -> None:
    """The sink process: counts datagrams; inside a window ("start" .. "stop") also the kernel
    receive time of each and the ATTITUDE frames of each sender (by source port)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 23)
    s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    conn.send(s.getsockname())
    count = 0
    window = False
    stamps: list[float] = []
    att: dict[int, list[float]] = {}  # port -> [frames, first stamp, last stamp]
    poller = select.epoll()
    poller.register(s.fileno(), select.EPOLLIN)
    poller.register(conn.fileno(), select.EPOLLIN)
    while True:
        poller.poll(0.05)
        while True:
            try:
                data, anc, _flags, addr = s.recvmsg(65535, 64)
            except BlockingIOError:
                break
            count += 1
            if not window:
                continue
            t = math.nan
            for level, kind, raw in anc:
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                    sec, nsec = array.array("q", raw[:16])
                    t = sec + nsec * 1e-9
            stamps.append(t)
            k = _attitude_frames(data)
            if k:
                row = att.get(addr[1])
                if row is None:
                    att[addr[1]] = [k, t, t]
                else:
                    row[0] += k
                    row[2] = t
        if conn.poll():
            msg = conn.recv()
            if msg == "quit":
                break
            if msg == "start":
                window, stamps, att = True, [], {}
                conn.send(None)
            elif msg == "stop":
                window = False
                conn.send(_window_figures(stamps, att))
            else:  # "count": datagrams so far
                conn.send(count)
    conn.send(count)
    poller.close()
    s.close()


def _window_figures(stamps: list[float], att: dict[int, list[float]]) -> dict[str, float]:
    """Burst sizes (datagrams within 250 us of each, kernel time) and ATTITUDE rate per sender
    (frames - 1 over the time from its first to its last, Hz)."""
    t = np.sort(np.array(stamps))
    within = np.searchsorted(t, t + 250e-6) - np.arange(len(t)) if len(t) else np.zeros(1)
    rates = [(k - 1) / (b - a) for k, a, b in att.values() if k > 1 and b > a]
    return {
        "datagrams": float(len(t)),
        "burst_p50": float(np.median(within)),
        "burst_p90": float(np.percentile(within, 90)),
        "att_hz": rates,  # type: ignore[dict-item]
        "senders": float(len(att)),
    }


class Sink:
    """A UDP sink in its own process; :meth:`received` counts the datagrams it got, and
    :meth:`start` .. :meth:`stop` measures a window (see :func:`_drain`)."""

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

    def start(self) -> None:
        time.sleep(0.05)  # what was sent before stays out of the window
        self._conn.send("start")
        self._conn.recv()

    def stop(self) -> dict:
        self._conn.send("stop")
        return self._conn.recv()  # type: ignore[no-any-return]

    def close(self) -> None:
        self._conn.send("quit")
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
            for k in range(len(STREAMED)):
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


def _aim_at(fleet: Fleet, sink: Sink) -> None:
    for ep in fleet.endpoints:
        ep.remote = sink.addr
        ep.locked_remote = True


def measure_paced(sink: Sink, n: int, flying: bool, pace: bool = True) -> dict[str, float]:
    """The paced real-time loop (``Fleet.run``, what ``formup sim`` runs) at ``n`` vehicles,
    ``PACED_RUNS`` windows of ``PACED_S``: medians (worst stream error: the worst of all), and
    the same fleet stepped back to back (lockstep) as the ceiling."""
    fleet = Fleet(
        FleetConfig(count=n, bind_port_base=0, remote_port_base=None, pace_telemetry=pace)
    )
    try:
        _aim_at(fleet, sink)
        if flying:  # armed, AUTO.TAKEOFF to 5 m, then PX4's hold: the position controller runs
            for ap in fleet.autopilots:
                ap.arm(fleet.now_s)
                ap.takeoff(fleet.now_s, 5.0)
            fleet.run_for(TAKEOFF_S)
            up_m = -fleet.state[:, 2]
            if up_m.min() < 4.0 or not all(ap.armed for ap in fleet.autopilots):
                raise RuntimeError(f"{n} vehicles did not take off (lowest {up_m.min():.1f} m)")
        else:
            fleet.run_for(0.2)
        w0, c0 = time.perf_counter(), time.process_time()
        fleet.run_for(LOCKSTEP_S)
        ceiling = LOCKSTEP_S / (time.perf_counter() - w0)
        ceiling_cpu = (time.process_time() - c0) / LOCKSTEP_S
        runs = []
        for _ in range(PACED_RUNS):
            sink.start()
            c0 = time.process_time()
            st = fleet.run(PACED_S)
            cpu = time.process_time() - c0
            fig = sink.stop()
            err = np.abs(np.array(fig["att_hz"]) / ATT_HZ - 1.0)
            runs.append(
                {
                    "rtf": st.factor,
                    "late": st.late_ticks / st.ticks,
                    "max_lag_ms": st.max_lag_s * 1e3,
                    "dg_per_s": st.datagrams_per_s,
                    "err_worst": float(err.max()) if len(err) == n else math.nan,
                    "err_median": float(np.median(err)) if len(err) else math.nan,
                    "burst_p50": fig["burst_p50"],
                    "burst_p90": fig["burst_p90"],
                    "cpu": cpu / st.sim_s,
                    "load": os.getloadavg()[0],
                }
            )
    finally:
        fleet.close()
    out = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    out["err_worst"] = max(r["err_worst"] for r in runs)
    out["rtf_min"] = min(r["rtf"] for r in runs)
    out["rtf_max"] = max(r["rtf"] for r in runs)
    out["ceiling"] = ceiling
    out["ceiling_cpu"] = ceiling_cpu
    return out


PACED_HEADER = (
    "N     state    pacing  RTF (min-max)        late ticks  max lag  datagrams/s"
    "  ATTITUDE err worst/median  burst p50/p90  CPU s/sim s | lockstep RTF  CPU s/sim s"
    "  load"
)


def _paced_row(n: int, state: str, pacing: str, r: dict[str, float]) -> str:
    return (
        f"{n:<5} {state:<8} {pacing:<6} {r['rtf']:6.3f} ({r['rtf_min']:.3f}-{r['rtf_max']:.3f})"
        f"  {100 * r['late']:9.1f} %  {r['max_lag_ms']:5.1f} ms  {r['dg_per_s']:11.0f}"
        f"  {100 * r['err_worst']:10.2f} % / {100 * r['err_median']:5.2f} %"
        f"  {r['burst_p50']:6.0f} / {r['burst_p90']:<4.0f}  {r['cpu']:11.3f} |"
        f" {r['ceiling']:12.2f}  {r['ceiling_cpu']:11.3f}  {r['load']:4.1f}"
    )


def main_paced(sink: Sink) -> None:
    print(
        f"\npaced real time (Fleet.run, the default path of formup sim): {PACED_RUNS} windows of "
        f"{PACED_S:.0f} s per row, medians; flying = armed and hovering at 5 m (position "
        "control), parked = disarmed on the ground; the ATTITUDE rate (100 Hz) of every vehicle "
        "at the sink, by kernel receive time, worst of all vehicles and runs; burst = datagrams "
        "within 250 us of each; lockstep = the same fleet stepped back to back (the ceiling); "
        "CPU s/sim s: this process's CPU time per sim second (paced minus lockstep: the cost of "
        "pacing); load: the 1-minute load average (the machine is shared)"
    )
    print(PACED_HEADER, flush=True)
    held = []
    for n in PACED_SIZES:
        for flying in (False, True):
            state = "flying" if flying else "parked"
            r = measure_paced(sink, n, flying)
            print(_paced_row(n, state, "phase", r), flush=True)
            if r["err_worst"] <= 0.02:
                held.append(f"{n} {state}")
    r = measure_paced(sink, BURST_N, True, pace=False)
    print(_paced_row(BURST_N, "flying", "burst", r), flush=True)
    print(f"every stream within 2 % of its rate (real time): {', '.join(held) or 'none'}")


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
        for enc, res in rtf.items():
            print(f"vehicles in real time (lockstep), {enc}: {_realtime(res)}")
        main_paced(sink)
    finally:
        sink.close()


if __name__ == "__main__":
    main()
