"""Where the dashboard's data comes from, and where its commands go.

* :class:`BusSource`: the live swarm over Zenoh, through :class:`coordinator.bus.session.Bus`
  (states, statuses, setpoints and metrics latest-wins; events and liveliness in order); commands
  are published on ``formup/<swarm>/mission/command``. It never speaks MAVLink.
* :class:`RecordedSource`: a fixed synthetic mission (takeoff, form, track) generated from a seed,
  replayed into the model against a :class:`FrozenClock`, so that a redraw is the same on every
  run (snapshot tests, ``formup dash --replay``). Commands sent to it are recorded and answered
  with ``accepted`` then ``done`` events.

Both expose ``swarm``, ``clock()``, ``start(model)``, ``send(cmd)`` and ``close()``.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Protocol

from coordinator.bus.codec import (
    CommandMsg,
    EventMsg,
    MetricsMsg,
    SetpointMsg,
    StateFlags,
    StatusMsg,
    VehicleStateMsg,
)
from coordinator.dashboard.model import SwarmModel

Message = VehicleStateMsg | StatusMsg | SetpointMsg | MetricsMsg | EventMsg


class DashSource(Protocol):
    """What the app needs from a data source."""

    swarm: str

    def clock(self) -> float: ...

    def start(self, model: SwarmModel) -> None: ...

    def send(self, cmd: CommandMsg) -> None: ...

    def close(self) -> None: ...


def dispatch(model: SwarmModel, msg: object) -> None:
    """Hand one bus message to the model's matching ``on_*`` method."""
    if isinstance(msg, VehicleStateMsg):
        model.on_state(msg)
    elif isinstance(msg, StatusMsg):
        model.on_status(msg)
    elif isinstance(msg, SetpointMsg):
        model.on_setpoint(msg)
    elif isinstance(msg, MetricsMsg):
        model.on_metrics(msg)
    elif isinstance(msg, EventMsg):
        model.on_event(msg)


# ---------------------------------------------------------------------------------- live bus


class BusSource:
    """The live swarm on a :class:`~coordinator.bus.session.Bus` (which it closes on ``close``).

    ``agent_id`` if given is announced as a liveliness token (``formup/<swarm>/alive/<id>``),
    so the mission runner can see that a dashboard is attached.
    """

    def __init__(self, bus: Any, *, agent_id: str | None = None) -> None:
        self.bus = bus
        self.swarm: str = bus.swarm
        self.agent_id = agent_id
        self.subscriptions: list[Any] = []
        self.watch: Any = None
        self.sent = 0

    def clock(self) -> float:
        """Receiver time base: ``time.monotonic()`` (s)."""
        return time.monotonic()

    def start(self, model: SwarmModel) -> None:
        """Subscribe the model to the swarm (call inside the running asyncio loop)."""
        b = self.bus
        self.subscriptions = [
            b.subscribe_states(model.on_state),
            b.subscribe_status(model.on_status),
            b.subscribe_setpoints(model.on_setpoint),
            b.subscribe_metrics(model.on_metrics),
            b.subscribe_events(model.on_event),
        ]
        self.watch = b.watch_alive(model.on_alive)
        if self.agent_id:
            b.declare_alive(self.agent_id)

    def send(self, cmd: CommandMsg) -> None:
        """Publish ``cmd`` on ``formup/<swarm>/mission/command``."""
        self.bus.publish_command(cmd)
        self.sent += 1

    def close(self) -> None:
        """Close the bus (undeclares every subscription and token)."""
        self.bus.close()


# ---------------------------------------------------------------------------------- recorded


class FrozenClock:
    """A clock that returns ``t_s`` until moved (seconds)."""

    def __init__(self, t_s: float = 0.0) -> None:
        self.t_s = t_s

    def __call__(self) -> float:
        return self.t_s


@dataclass(frozen=True)
class Scenario:
    """The synthetic mission: ``n_vehicles`` on a polygon of radius ``size_m``, a directed-cycle
    plus reverse (undirected cycle) graph, phases takeoff [0, t_form), form [t_form, t_track),
    track [t_track, duration_s) with the reference ``r(t) = (v t, A (1 - cos(2 pi t / T)))``.

    Vehicles obey first-order lags toward their slots (time constant ``tau_s``); the centroid lags
    the reference the same way. ``lost_vehicle_after_s``: the last vehicle stops publishing then
    (from 5 vehicles up), so the table shows a stale row.
    """

    n_vehicles: int = 3
    duration_s: float = 30.0
    rate_hz: float = 10.0
    status_rate_hz: float = 2.0
    size_m: float = 2.0
    altitude_m: float = 2.5
    t_form_s: float = 4.0
    t_track_s: float = 14.0
    ramp_speed_mps: float = 0.15
    sine_amp_m: float = 0.5
    sine_period_s: float = 20.0
    tau_s: float = 1.8
    lost_vehicle_after_s: float = 24.0


def _ids(n: int) -> list[str]:
    return [str(i + 1) for i in range(n)] if n <= 254 else [f"sim-{i + 1}" for i in range(n)]


def _lambda2_cycle(n: int) -> float:
    """Algebraic connectivity of the undirected cycle C_n (n >= 3): 2 - 2 cos(2 pi / n)."""
    if n <= 1:
        return 0.0
    if n == 2:
        return 2.0
    return 2.0 - 2.0 * math.cos(2.0 * math.pi / n)


def synthetic_messages(sc: Scenario) -> Iterator[tuple[float, Message]]:
    """Yield ``(t_s, message)`` of the scenario in time order (deterministic: no randomness)."""
    ids = _ids(sc.n_vehicles)
    n = len(ids)
    slots = {
        vid: (
            sc.size_m * math.cos(2 * math.pi * k / n),
            sc.size_m * math.sin(2 * math.pi * k / n),
        )
        for k, vid in enumerate(ids)
    }
    # start on a scattered grid south-west of the origin
    pos = {
        vid: (-3.0 + 1.3 * (k % 4) + 0.4 * math.sin(k * 1.7), -2.5 + 1.1 * (k // 4))
        for k, vid in enumerate(ids)
    }
    alt = dict.fromkeys(ids, 0.0)
    cen = (0.0, 0.0)
    edges = tuple((ids[k], ids[(k + j) % n]) for k in range(n) for j in (-1, 1)) if n > 1 else ()
    edges = tuple(dict.fromkeys(e for e in edges if e[0] != e[1]))
    dt = 1.0 / sc.rate_hz
    steps = round(sc.duration_s * sc.rate_hz)
    status_every = max(1, round(sc.rate_hz / sc.status_rate_hz))
    phase = ""
    seq = 0
    for step in range(steps + 1):
        t = step * dt
        new_phase = "takeoff" if t < sc.t_form_s else "form" if t < sc.t_track_s else "track"
        if new_phase != phase:
            phase = new_phase
            yield t, EventMsg("running", "", f"mission step {phase}", {"phase": phase}, t)
        tt = max(0.0, t - sc.t_track_s)
        ref = (
            sc.ramp_speed_mps * tt,
            sc.sine_amp_m * (1.0 - math.cos(2 * math.pi * tt / sc.sine_period_s)),
        )
        a = dt / sc.tau_s
        if phase != "takeoff":
            cen = (cen[0] + a * (ref[0] - cen[0]), cen[1] + a * (ref[1] - cen[1]))
        for k, vid in enumerate(ids):
            alt[vid] += a * (sc.altitude_m - alt[vid]) * 1.5
            if phase != "takeoff":
                gx, gy = cen[0] + slots[vid][0], cen[1] + slots[vid][1]
                ak = a * (0.7 + 0.6 * ((k * 7) % 5) / 4.0)
                x, y = pos[vid]
                pos[vid] = (x + ak * (gx - x), y + ak * (gy - y))
        lost = {ids[-1]} if n >= 5 and t >= sc.lost_vehicle_after_s else set()
        for k, vid in enumerate(ids):
            if vid in lost:
                continue
            x, y = pos[vid]
            flags = StateFlags.POS_VALID | StateFlags.VEL_VALID | StateFlags.ATT_VALID
            if alt[vid] > 0.1:
                flags |= StateFlags.ARMED | StateFlags.OFFBOARD
            if k == 0:
                flags |= StateFlags.LEADER
            yaw = 0.1 * k
            yield (
                t,
                VehicleStateMsg(
                    vid, seq, t, (x, y, -alt[vid]), (0.1, 0.05, 0.0), (0.0, 0.0, yaw), flags=flags
                ),
            )
            if step % status_every == 0:
                battery = 0.95 - 0.004 * t - (0.55 if k == 2 else 0.0)
                yield (
                    t,
                    StatusMsg(
                        vid,
                        seq,
                        t,
                        "OFFBOARD" if alt[vid] > 0.1 else "HOLD",
                        alt[vid] > 0.1,
                        "px4" if k % 2 == 0 else "ardupilot",
                        0.1 + 0.05 * (k % 3),
                        40.0 + k % 7,
                        dropped=k % 4,
                        battery_frac=battery,
                        battery_v=16.8 * battery,
                    ),
                )
                yield (
                    t,
                    SetpointMsg(
                        vid, seq, t, (1.0, 0.0, 0.0, 0.0), 1.0 + 0.01 * k, (0.02 * k, -0.01 * k)
                    ),
                )
        seq += 1
        if step % status_every == 0:
            live = [v for v in ids if v not in lost]
            px = sum(pos[v][0] for v in ids) / n
            py = sum(pos[v][1] for v in ids) / n
            verr = {
                v: math.hypot(pos[v][0] - px - slots[v][0], pos[v][1] - py - slots[v][1])
                for v in live
            }
            eerr = {
                (i, j): math.hypot(
                    (pos[i][0] - pos[j][0]) - (slots[i][0] - slots[j][0]),
                    (pos[i][1] - pos[j][1]) - (slots[i][1] - slots[j][1]),
                )
                for i, j in edges
            }
            ages: dict[str, dict[str, float]] = {}
            for k, (i, j) in enumerate(edges):
                ages.setdefault(i, {})[j] = (
                    t - sc.lost_vehicle_after_s if j in lost else 0.02 + 0.01 * ((seq + k) % 5)
                )
            yield (
                t,
                MetricsMsg(
                    seq=seq,
                    stamp_s=t,
                    vehicle_err_m=verr,
                    edge_err_m=eerr,
                    centroid_err_m=math.hypot(px - ref[0], py - ref[1]),
                    lambda2=_lambda2_cycle(n),
                    neighbour_age_s=ages,
                    loop_latency_s={v: 0.004 + 0.001 * (k % 3) for k, v in enumerate(live)},
                    loop_jitter_s=dict.fromkeys(live, 0.001),
                    centroid_m=(px, py),
                    reference_m=ref,
                    desired_m={v: (px + slots[v][0], py + slots[v][1]) for v in ids},
                    edges=edges,
                    leader=ids[0],
                    phase=phase,
                ),
            )


class RecordedSource:
    """Replays :func:`synthetic_messages` of ``scenario`` (or a given list of ``(t_s, msg)``).

    ``realtime=False`` (snapshot tests): ``start`` feeds everything at once, moving the frozen
    clock message by message, and leaves it at the end, so every redraw is identical.
    ``realtime=True`` (``formup dash --replay``): messages are fed as the loop's time passes.
    Commands are recorded in ``sent`` and answered with ``accepted`` and ``done``.
    """

    def __init__(
        self,
        scenario: Scenario | None = None,
        *,
        messages: list[tuple[float, Message]] | None = None,
        swarm: str = "replay",
        realtime: bool = False,
    ) -> None:
        self.scenario = scenario or Scenario()
        self.swarm = swarm
        self.realtime = realtime
        self.clock = FrozenClock(0.0)
        self._messages = (
            list(messages) if messages is not None else list(synthetic_messages(self.scenario))
        )
        self.end_s = self._messages[-1][0] if self._messages else 0.0
        self.sent: list[CommandMsg] = []
        self._model: SwarmModel | None = None
        self._task: asyncio.Task[None] | None = None

    @property
    def messages(self) -> list[tuple[float, Message]]:
        """The ``(t_s, msg)`` sequence replayed."""
        return list(self._messages)

    def start(self, model: SwarmModel) -> None:
        """Feed the model (all at once, or in real time inside the running loop)."""
        self._model = model
        if not self.realtime:
            for t, msg in self._messages:
                self.clock.t_s = t
                dispatch(model, msg)
            self.clock.t_s = self.end_s
            return
        self._task = asyncio.get_running_loop().create_task(self._play(model))

    async def _play(self, model: SwarmModel, poll_s: float = 0.05) -> None:
        t0 = time.monotonic()
        k = 0
        while k < len(self._messages):
            now = time.monotonic() - t0
            while k < len(self._messages) and self._messages[k][0] <= now:
                self.clock.t_s = self._messages[k][0]
                dispatch(model, self._messages[k][1])
                k += 1
            self.clock.t_s = now
            await asyncio.sleep(poll_s)

    def send(self, cmd: CommandMsg) -> None:
        """Record ``cmd`` and answer it (accepted, then done) at the frozen time."""
        self.sent.append(cmd)
        if self._model is not None:
            t = self.clock()
            self._model.on_event(EventMsg("accepted", cmd.command_id, "", {}, t))
            self._model.on_event(EventMsg("done", cmd.command_id, "replayed", {}, t))

    def close(self) -> None:
        """Stop a real-time replay."""
        if self._task is not None:
            self._task.cancel()
            self._task = None
