"""Flight records: what the tlogs and the bus recording cost, and how big they are.

The micro figures are CPU time of the calling thread (``time.thread_time``), so a loaded machine
(other processes on the 2 cores) inflates them less than wall time would.

1. **tlog per vehicle-cycle** (micro): one vehicle-cycle of the link's traffic through a tapped
   transport (:func:`coordinator.link.tlog.tap`): the ATTITUDE and LOCAL_POSITION_NED datagrams
   in, the SET_ATTITUDE_TARGET out, and the flushes (``os.write`` every 0.5 s of records),
   minus the same calls on the untapped transport; baseline: the loop thread's CPU per
   vehicle-cycle at 100 vehicles measured below.
2. **the loop at 100 parked vehicles** (the coordinator runs its flying loop for them:
   bench_coordinator's "parked" mode; 0.86-1.01 of the flying cost per cycle, README), with
   and without the run's recording, with
   bench_coordinator's own set-up (:func:`bench.bench_coordinator.run_swarm`: vehiclesim in its
   own process, the coordinator built by ``formup run``'s composition): run A records nothing,
   run B records what ``formup run`` records by default (tlogs in the loop's process, a
   ``formup record`` child on the run's Zenoh endpoint). Two runs differ by the machine's noise
   too (README: 10-20 % between runs), so the micro figure is the precise one and the A/B the
   check that nothing else costs. The hooks are put in by wrapping
   ``swarmrun.build_supervisor`` and ``coordinator.bus.session.open_bus`` (to learn the
   endpoint) for run B only. A run whose bring-up fails (a loaded machine) is tried once more.
3. **sizes**: bytes per vehicle-minute of the tlogs and of the MCAP written in run B.
4. **the recorder** (micro): :meth:`BusRecorder.pump`'s cost per message (decode, JSON,
   MCAP, zstd) for 100 vehicles' mix of messages, as the share of one core the ``formup
   record`` process needs at 100 vehicles.
"""

from __future__ import annotations

import contextlib
import math
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

N = 100
RATE_HZ = 50.0


def _frames() -> tuple[bytes, bytes, bytes]:
    m = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    att = mavlink.MAVLink_attitude_message(10, 0.1, -0.2, 0.3, 0.01, 0.02, 0.03).pack(m)
    pos = mavlink.MAVLink_local_position_ned_message(10, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3).pack(m)
    g = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    sat = mavlink.MAVLink_set_attitude_target_message(
        10, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.5
    ).pack(g)
    return att, pos, sat


class _Sink:
    """A stand-in transport end: ``on_data`` and ``send`` that do nothing (the tap's own cost)."""

    def __init__(self) -> None:
        self.on_data = lambda data, is_datagram: None
        self.send = lambda data: None


def tlog_cycle_us(cycles: int = 50_000, repeats: int = 5) -> tuple[float, float]:
    """(us per vehicle-cycle with the tap, without it): median of ``repeats``."""
    from coordinator.link.tlog import TlogWriter, tap

    att, pos, sat = _frames()
    out: list[float] = []
    base: list[float] = []
    with tempfile.TemporaryDirectory(prefix="formup-bench-tlog-") as d:
        for r in range(repeats):
            plain, tapped = _Sink(), _Sink()
            w = TlogWriter(Path(d) / f"b{r}.tlog")
            tap(tapped, w)
            for sink, acc in ((plain, base), (tapped, out)):
                rx, tx = sink.on_data, sink.send
                t0 = time.thread_time()
                for _ in range(cycles):
                    rx(att, True)
                    rx(pos, True)
                    tx(sat)
                acc.append((time.thread_time() - t0) / cycles * 1e6)
            w.close()
    out.sort()
    base.sort()
    return out[len(out) // 2], base[len(base) // 2]


def recorder_message_us(seconds: float = 2.0) -> tuple[float, float]:
    """(us per message of BusRecorder.pump, messages per second at N vehicles) for the mix one
    second of a 100-vehicle swarm puts on the bus (states 50 Hz, setpoints 10 Hz, statuses
    2 Hz per vehicle, metrics 10 Hz), written through a real MCAP file."""
    import numpy as np

    from coordinator.bus.codec import MetricsMsg, SetpointMsg, StatusMsg, VehicleStateMsg, encode
    from coordinator.bus.keys import SwarmKeys
    from coordinator.record.recorder import BusRecorder

    keys = SwarmKeys("bench")
    rng = np.random.default_rng(1)
    ids = [str(i + 1) for i in range(N)]
    per_s: list[tuple[str, bytes]] = []
    for k in range(50):
        for v in ids:
            p = rng.normal(size=9)
            per_s.append(
                (
                    keys.state(v),
                    encode(
                        VehicleStateMsg(
                            v, k, k * 0.02, p[:3], p[3:6], p[6:9] * 0.1, (0.1, 0.2), (0.0, 0.0), 7
                        )
                    ),
                )
            )
            if k % 5 == 0:
                per_s.append(
                    (
                        keys.setpoint(v),
                        encode(
                            SetpointMsg(
                                v, k, k * 0.02, (1.0, 0.0, 0.0, 0.0), 1.0, p[:2], p[2:4], (0.0, 0.0)
                            )
                        ),
                    )
                )
            if k % 25 == 0:
                per_s.append(
                    (
                        keys.status(v),
                        encode(
                            StatusMsg(
                                v, k, k * 0.02, "OFFBOARD", True, "px4", 0.3, 140.0, 0, 0.9, 16.2
                            )
                        ),
                    )
                )
        if k % 5 == 0:
            per_s.append((keys.metrics, encode(MetricsMsg(
                k, k * 0.02, {v: float(rng.random()) for v in ids},
                {(ids[i], ids[(i + 1) % N]): 0.1 for i in range(N)}, 0.05, 0.4,
                {v: {ids[(i + 1) % N]: 0.01} for i, v in enumerate(ids)},
                dict.fromkeys(ids, 0.0002), dict.fromkeys(ids, 0.0001), (0.0, 0.0), (0.0, 0.0),
                {v: (0.0, 0.0) for v in ids}, tuple((ids[i], ids[(i + 1) % N]) for i in range(N)),
                "1", "1 form"))))  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="formup-bench-mcap-") as d:
        rec = BusRecorder(None, keys, Path(d) / "b.mcap")  # type: ignore[arg-type]
        n = 0
        t0 = time.thread_time()
        t_ns = time.time_ns()
        while time.thread_time() - t0 < seconds:
            rec._pending = [(key, data, t_ns) for key, data in per_s]
            n += rec.pump(force_flush=True)  # one chunk per simulated 0.5 s would be coarser
        dt = time.thread_time() - t0
        rec.close()
    return dt / n * 1e6, float(len(per_s))


@contextlib.contextmanager
def _recording_hooks(directory: Path, found: dict[str, Any]) -> Iterator[None]:
    """While active, ``swarmrun.build_supervisor`` builds the run's recording as ``formup run``
    does (tlogs on every link, a ``formup record`` child on the bus's listen endpoint)."""
    from coordinator.bus import session as session_mod
    from coordinator.commands import swarmrun
    from coordinator.record.rundir import RunRecording

    real_open, real_build = session_mod.open_bus, swarmrun.build_supervisor

    def open_bus(config_path: Any, swarm: str, **kw: Any) -> Any:
        found["zenoh"], found["listen"] = config_path, list(kw.get("listen") or [])
        return real_open(config_path, swarm, **kw)

    def build(swarm: Any, *a: Any, **kw: Any) -> Any:
        rec = RunRecording(directory)
        rec.start_bus_recorder(swarm.name, found["zenoh"], found["listen"])
        found["rec"] = rec
        return real_build(swarm, *a, **kw, on_link=rec.on_link)

    session_mod.open_bus, swarmrun.build_supervisor = open_bus, build  # type: ignore[assignment]
    try:
        yield
    finally:
        session_mod.open_bus, swarmrun.build_supervisor = real_open, real_build  # type: ignore[assignment]
        if "rec" in found:
            found["rec"].close()


def _tlog_span_s(paths: list[Path]) -> float:
    from pymavlink import mavutil

    spans = []
    for p in paths:
        log = mavutil.mavlink_connection(str(p))
        first = last = math.nan
        while (m := log.recv_match()) is not None:
            if math.isnan(first):
                first = m._timestamp
            last = m._timestamp
        spans.append(last - first)
    return sum(spans) / len(spans) if spans else math.nan


def main() -> None:
    from bench.bench_coordinator import run_swarm
    from coordinator.record.mcapfile import read_messages

    with_us, without_us = tlog_cycle_us()
    tlog_us = with_us - without_us
    print(
        f"tlog tap per vehicle-cycle (2 datagrams in, 1 frame out, flushes): "
        f"{tlog_us:.2f} us ({with_us:.2f} tapped - {without_us:.2f} untapped)",
        flush=True,
    )
    rec_us, msgs_per_s = recorder_message_us()
    print(
        f"bus recorder: {rec_us:.1f} us per message; {msgs_per_s:.0f} messages/s at {N} "
        f"vehicles -> {rec_us * msgs_per_s / 1e4:.0f} % of one core (the formup record "
        "process, not the loop's)",
        flush=True,
    )

    def swarm() -> Any:
        r = run_swarm(N, True)
        return r if r.ok else run_swarm(N, True)

    a = swarm()
    print(
        f"run A ({N} parked, no recording): loop {a.loop_per_cycle_us:.1f} us per vehicle-"
        f"cycle, loop thread {a.cpu_loop * 100:.0f} %, latency p50 "
        f"{_pct(a.latency_s, 50) * 1e3:.2f} ms, missed {a.missed_frac * 100:.2f} % "
        f"{'' if a.ok else a.error}",
        flush=True,
    )
    with tempfile.TemporaryDirectory(prefix="formup-bench-rec-") as tmp:
        d = Path(tmp)
        found: dict[str, Any] = {}
        with _recording_hooks(d, found):
            b = swarm()
        print(
            f"run B ({N} parked, tlogs + formup record): loop {b.loop_per_cycle_us:.1f} us "
            f"per vehicle-cycle, loop thread {b.cpu_loop * 100:.0f} %, latency p50 "
            f"{_pct(b.latency_s, 50) * 1e3:.2f} ms, missed {b.missed_frac * 100:.2f} % "
            f"{'' if b.ok else b.error}",
            flush=True,
        )
        tlogs = sorted(d.glob("*.tlog"))
        tlog_bytes = sum(p.stat().st_size for p in tlogs)
        span = _tlog_span_s(tlogs[:5])
        mcap = d / "bus.mcap"
        times = [m.t_ns for m in read_messages(mcap)] if mcap.exists() else []
        mspan = (times[-1] - times[0]) / 1e9 if len(times) > 1 else math.nan
        n_t = max(1, len(tlogs))
        print(
            f"sizes: tlog {tlog_bytes / n_t / span * 60 / 1e3:.0f} kB per vehicle-minute "
            f"({n_t} tlogs, {span:.0f} s each); MCAP "
            f"{(mcap.stat().st_size if mcap.exists() else 0) / N / mspan * 60 / 1e3:.0f} kB "
            f"per vehicle-minute ({len(times)} messages over {mspan:.0f} s)",
            flush=True,
        )
    base = a.loop_per_cycle_us if a.ok and math.isfinite(a.loop_per_cycle_us) else math.nan
    print(
        f"tlog cost = {tlog_us / base * 100:.1f} % of the loop's {base:.0f} us per "
        f"vehicle-cycle at {N} parked (budget 5 %); run B / run A loop per cycle = "
        f"{b.loop_per_cycle_us / a.loop_per_cycle_us:.2f}",
        flush=True,
    )


def _pct(values: list[float], q: float) -> float:
    import numpy as np

    return float(np.percentile(values, q)) if values else math.nan


if __name__ == "__main__":
    main()
