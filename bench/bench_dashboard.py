"""Dashboard redraw cost at 3, 10 and 100 vehicles (headless Textual, ``App.run_test``).

Per redraw cycle (medians over repeats, milliseconds; baselines measured in the same run):
1. baseline: the model update for one control tick of messages (N states + N setpoints +
   one metrics), what the bus handlers cost between redraws at one tick per redraw;
2. ``model.snapshot()`` alone;
3. the model -> widgets refresh (``DashApp.redraw``: snapshot + every widget's ``show``,
   including the braille map and plots rendered to rich Text);
4. the whole frame: refresh + Textual's layout and paint of the dirty widgets, as CPU time
   (``time.process_time`` around ``redraw`` + ``pilot.pause()``: the pause's idle wait is not
   counted, but the process's other threads - Textual's headless driver - are).
Ratios are against (1); "budget" is the share of a second spent redrawing at 8 Hz.
"""

from __future__ import annotations

import asyncio
import statistics
import time
from dataclasses import replace

from coordinator.bus.codec import SetpointMsg, VehicleStateMsg
from coordinator.dashboard.app import DashApp
from coordinator.dashboard.source import RecordedSource, Scenario, dispatch

SIZES = (3, 10, 100)
REFRESH_HZ = 8.0


def _tick(src: RecordedSource, k: int) -> list[object]:
    """One control tick: every vehicle's latest state moved a little, its setpoint, metrics."""
    last: dict[str, object] = {}
    metrics = None
    for _t, msg in src.messages[-5 * src.scenario.n_vehicles :]:
        if isinstance(msg, (VehicleStateMsg, SetpointMsg)):
            last[f"{type(msg).__name__}{msg.vehicle_id}"] = msg
        elif type(msg).__name__.endswith("MetricsMsg") or hasattr(msg, "vehicle_err_m"):
            metrics = msg
    out: list[object] = []
    for msg in last.values():
        if isinstance(msg, VehicleStateMsg):
            n, e, d = msg.pos_ned_m
            out.append(replace(msg, seq=msg.seq + k, pos_ned_m=(n + 0.06 * k, e, d)))
        else:
            out.append(msg)
    if metrics is not None:
        out.append(metrics)
    return out


async def _measure(n: int, repeats: int) -> dict[str, float]:
    src = RecordedSource(Scenario(n_vehicles=n, duration_s=20.0))
    app = DashApp(src, refresh_hz=REFRESH_HZ)
    upd, snap, redraw, frame = [], [], [], []
    async with app.run_test(size=(160, 50)) as pilot:
        await pilot.pause()
        for k in range(repeats):
            msgs = _tick(src, k + 1)
            t0 = time.perf_counter()
            for m in msgs:
                dispatch(app.model, m)
            t1 = time.perf_counter()
            app.model.snapshot()
            t2 = time.perf_counter()
            c2 = time.process_time()
            app.redraw(force=True)
            t3 = time.perf_counter()
            await pilot.pause()
            c4 = time.process_time()
            upd.append(t1 - t0)
            snap.append(t2 - t1)
            redraw.append(t3 - t2)
            frame.append(c4 - c2)
    med = {
        k: statistics.median(v) * 1e3
        for k, v in (("update", upd), ("snapshot", snap), ("redraw", redraw), ("frame", frame))
    }
    return med


def main() -> None:
    print(
        f"{'N':>4} {'update ms':>10} {'snapshot ms':>12} {'redraw ms':>10} {'frame ms':>9} "
        f"{'redraw/update':>14} {'budget @8Hz':>12}"
    )
    for n in SIZES:
        m = asyncio.run(_measure(n, repeats=30 if n < 100 else 15))
        ratio = m["redraw"] / m["update"] if m["update"] > 0 else float("nan")
        budget = m["frame"] * REFRESH_HZ / 1e3
        print(
            f"{n:>4} {m['update']:>10.3f} {m['snapshot']:>12.3f} {m['redraw']:>10.2f} "
            f"{m['frame']:>9.2f} {ratio:>14.1f} {budget:>11.1%}",
            flush=True,
        )


if __name__ == "__main__":
    main()
