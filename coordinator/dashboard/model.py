"""The dashboard's model: the latest swarm picture, built from bus messages, with no Textual.

:class:`SwarmModel` takes every message (``on_state``, ``on_status``, ``on_setpoint``,
``on_metrics``, ``on_event``, ``on_alive``, ``on_command_sent``) in O(1) and keeps bounded
histories; :meth:`SwarmModel.snapshot` returns an immutable
:class:`~coordinator.dashboard.snapshot.SwarmView` that the widgets redraw from on a timer (never
per message).

Axes: positions are shown in the paper's axes, x north and y east (metres), so a state's
``pos_ned_m`` (n, e, d) becomes ``(n, e)`` and its altitude ``-d``.

Time: every age and history time is the *receiver's* clock (``clock()``, seconds, by default
``time.monotonic``) at the moment a message arrived, so that senders' clocks never need to agree
with ours. A frozen clock makes the view deterministic (snapshot tests).

Health of a vehicle, worst first (thresholds in :class:`HealthLimits`):

* ``lost``: its liveliness token was withdrawn, or no state for ``lost_after_s``;
* ``bad``: FAILSAFE flag, heartbeat older than ``hb_bad_s``, battery below ``battery_bad_frac``,
  or state older than ``stale_bad_s``;
* ``warn``: heartbeat older than ``hb_warn_s``, battery below ``battery_warn_frac``, formation
  error above ``err_warn_m`` or state older than ``stale_warn_s``;
* ``ok`` otherwise.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from coordinator.bus.codec import (
    CommandMsg,
    EventMsg,
    MetricsMsg,
    SetpointMsg,
    StateFlags,
    StatusMsg,
    VehicleStateMsg,
)
from coordinator.dashboard.snapshot import CommandRecord, EventLine, Point, SwarmView, VehicleRow

#: health levels, best first
HEALTH = ("ok", "warn", "bad", "lost")


@dataclass(frozen=True)
class HealthLimits:
    """Thresholds of the health colours (seconds, fractions of a full battery, metres).

    A heartbeat's age as shown is its age in the status (0..1 s at PX4's and ArduPilot's 1 Hz)
    plus the status's own age (0..0.5 s at 2 Hz): up to ~1.5 s on a healthy link, so the warning
    starts at 2 s (a missed heartbeat)."""

    hb_warn_s: float = 2.0
    hb_bad_s: float = 3.0
    stale_warn_s: float = 0.5
    stale_bad_s: float = 2.0
    lost_after_s: float = 5.0
    battery_warn_frac: float = 0.35
    battery_bad_frac: float = 0.2
    err_warn_m: float = 1.0


@dataclass
class _Vehicle:
    vehicle_id: str
    state: VehicleStateMsg | None = None
    state_rx_s: float = math.nan
    status: StatusMsg | None = None
    status_rx_s: float = math.nan
    setpoint: SetpointMsg | None = None
    track: deque[Point] = field(default_factory=deque)
    err_hist: deque[tuple[float, float]] = field(default_factory=deque)
    alive: bool | None = None


def _sort_key(vid: str) -> tuple[int, int, str]:
    return (0, int(vid), "") if vid.isdigit() else (1, 0, vid)


def _pair(value: Any) -> Point | None:
    try:
        x, y = value
        x, y = float(x), float(y)
    except (TypeError, ValueError):
        return None
    return (x, y) if math.isfinite(x) and math.isfinite(y) else None


class SwarmModel:
    """Latest state of one swarm, updated message by message, snapshotted for redraws.

    ``track_len`` positions kept per vehicle (one per ``track_min_step_m`` of travel);
    ``history_s`` seconds of error history kept; ``max_events`` lines in the event log.
    """

    def __init__(
        self,
        swarm: str,
        *,
        clock: Callable[[], float] = time.monotonic,
        track_len: int = 200,
        track_min_step_m: float = 0.05,
        history_s: float = 120.0,
        history_len: int = 2000,
        max_events: int = 500,
        limits: HealthLimits | None = None,
    ) -> None:
        self.swarm = swarm
        self.clock = clock
        self.limits = limits or HealthLimits()
        self.track_len = track_len
        self.track_min_step_m = track_min_step_m
        self.history_s = history_s
        self.history_len = history_len
        self._vehicles: dict[str, _Vehicle] = {}
        self._order: list[str] = []
        self._metrics: MetricsMsg | None = None
        self._metrics_rx_s = math.nan
        self._form_hist: deque[tuple[float, float, float]] = deque(maxlen=history_len)
        self._cent_hist: deque[tuple[float, float]] = deque(maxlen=history_len)
        self._phase = ""
        self._phase_marks: deque[tuple[float, str]] = deque(maxlen=64)
        self._events: deque[EventLine] = deque(maxlen=max_events)
        self._events_total = 0
        self._commands: dict[str, CommandRecord] = {}
        self._agents: set[str] = set()
        self.counts: dict[str, int] = {
            k: 0 for k in ("state", "status", "setpoint", "metrics", "event", "alive")
        }
        self.version = 0  #: bumped on every message (a redraw may skip when unchanged)

    # ------------------------------------------------------------------ helpers

    def _vehicle(self, vid: str) -> _Vehicle:
        v = self._vehicles.get(vid)
        if v is None:
            v = _Vehicle(
                vid,
                track=deque(maxlen=self.track_len),
                err_hist=deque(maxlen=self.history_len),
                alive=True if vid in self._agents else None,
            )
            self._vehicles[vid] = v
            self._order.append(vid)
            self._order.sort(key=_sort_key)
        return v

    def _log(self, state: str, command_id: str, text: str) -> None:
        self._events.append(EventLine(self.clock(), state, command_id, text))
        self._events_total += 1

    def vehicle_ids(self) -> list[str]:
        """Known vehicle ids in display order (numeric ids first, ascending)."""
        return list(self._order)

    def error_history(self, vehicle_id: str) -> tuple[tuple[float, float], ...]:
        """(t_s, |p_i - p_c - d_i|) history of one vehicle."""
        v = self._vehicles.get(vehicle_id)
        return tuple(v.err_hist) if v else ()

    # ------------------------------------------------------------------ inputs

    def on_state(self, msg: VehicleStateMsg) -> None:
        """A vehicle's state: position, track point, flags (latest wins)."""
        now = self.clock()
        v = self._vehicle(msg.vehicle_id)
        v.state, v.state_rx_s = msg, now
        p = (msg.pos_ned_m[0], msg.pos_ned_m[1])
        if not v.track:
            v.track.append(p)
        else:
            q = v.track[-1]
            if abs(p[0] - q[0]) + abs(p[1] - q[1]) >= self.track_min_step_m:
                v.track.append(p)
        self.counts["state"] += 1
        self.version += 1

    def on_status(self, msg: StatusMsg) -> None:
        """A vehicle's link and autopilot health."""
        v = self._vehicle(msg.vehicle_id)
        v.status, v.status_rx_s = msg, self.clock()
        self.counts["status"] += 1
        self.version += 1

    def on_setpoint(self, msg: SetpointMsg) -> None:
        """A vehicle's latest attitude target and law terms."""
        self._vehicle(msg.vehicle_id).setpoint = msg
        self.counts["setpoint"] += 1
        self.version += 1

    def on_metrics(self, msg: MetricsMsg) -> None:
        """Swarm metrics: error histories, graph, phase (marked on the plots when it changes)."""
        now = self.clock()
        self._metrics, self._metrics_rx_s = msg, now
        errs = [e for e in msg.vehicle_err_m.values() if math.isfinite(e)]
        if errs:
            rms = math.sqrt(sum(e * e for e in errs) / len(errs))
            self._form_hist.append((now, max(errs), rms))
        for vid, e in msg.vehicle_err_m.items():
            self._vehicle(vid).err_hist.append((now, float(e)))
        if math.isfinite(msg.centroid_err_m):
            self._cent_hist.append((now, float(msg.centroid_err_m)))
        phase = str(getattr(msg, "phase", "") or "")
        if phase and phase != self._phase:
            self._set_phase(now, phase)
        self.counts["metrics"] += 1
        self.version += 1

    def _set_phase(self, now: float, phase: str) -> None:
        self._phase = phase
        self._phase_marks.append((now, phase))
        self._log("info", "", f"phase: {phase}")

    def on_event(self, msg: EventMsg) -> None:
        """A mission event or a reply to a command (updates that command's state)."""
        rec = self._commands.get(msg.command_id) if msg.command_id else None
        name = rec.command if rec else ""
        if rec is not None:
            self._commands[msg.command_id] = CommandRecord(
                rec.command_id, rec.command, rec.args, rec.sent_s, msg.state, msg.detail
            )
        phase = msg.data.get("phase") if isinstance(msg.data, Mapping) else None
        if isinstance(phase, str) and phase and phase != self._phase:
            self._set_phase(self.clock(), phase)
        head = f"{name} " if name else ""
        ident = f"[{msg.command_id}] " if msg.command_id else ""
        self._log(msg.state, msg.command_id, f"{ident}{head}{msg.state}: {msg.detail}".rstrip(": "))
        self.counts["event"] += 1
        self.version += 1

    def on_alive(self, agent_id: str, up: bool) -> None:
        """A liveliness join (``up``) or loss of an agent."""
        if up:
            self._agents.add(agent_id)
        else:
            self._agents.discard(agent_id)
        v = self._vehicles.get(agent_id)
        if v is not None:
            v.alive = up
        self._log("info", "", f"agent {agent_id} {'joined' if up else 'lost'}")
        self.counts["alive"] += 1
        self.version += 1

    def on_command_sent(self, cmd: CommandMsg) -> None:
        """Record a command this dashboard published (its replies update it)."""
        self._commands[cmd.command_id] = CommandRecord(
            cmd.command_id, cmd.command, dict(cmd.args), self.clock()
        )
        while len(self._commands) > 100:
            self._commands.pop(next(iter(self._commands)))
        args = " ".join(f"{k}={v}" for k, v in cmd.args.items())
        self._log("sent", cmd.command_id, f"[{cmd.command_id}] {cmd.command} {args}".rstrip())
        self.version += 1

    def command(self, command_id: str) -> CommandRecord | None:
        """The record of a command sent from here."""
        return self._commands.get(command_id)

    # ------------------------------------------------------------------ snapshot

    def _row(self, v: _Vehicle, now: float, m: MetricsMsg | None, leader: str) -> VehicleRow:
        lim = self.limits
        s, st, sp = v.state, v.status, v.setpoint
        reasons: list[str] = []
        level = 0

        def flag(lv: int, why: str) -> None:
            nonlocal level
            level = max(level, lv)
            reasons.append(why)

        state_age = now - v.state_rx_s if s is not None else math.nan
        if v.alive is False:
            flag(3, "liveliness lost")
        if s is None:
            flag(2, "no state")
        elif state_age > lim.lost_after_s:
            flag(3, f"no state for {state_age:.0f} s")
        elif state_age > lim.stale_bad_s:
            flag(2, f"state {state_age:.1f} s old")
        elif state_age > lim.stale_warn_s:
            flag(1, f"state {state_age:.1f} s old")
        flags = s.flags if s is not None else 0
        if flags & StateFlags.FAILSAFE:
            flag(2, "failsafe")
        hb = math.nan
        if st is not None:
            hb = st.heartbeat_age_s + (now - v.status_rx_s)
            if hb > lim.hb_bad_s:
                flag(2, f"heartbeat {hb:.1f} s")
            elif hb > lim.hb_warn_s:
                flag(1, f"heartbeat {hb:.1f} s")
            b = st.battery_frac
            if math.isfinite(b):
                if b < lim.battery_bad_frac:
                    flag(2, f"battery {b:.0%}")
                elif b < lim.battery_warn_frac:
                    flag(1, f"battery {b:.0%}")
        err = float(m.vehicle_err_m.get(v.vehicle_id, math.nan)) if m is not None else math.nan
        if math.isfinite(err) and err > lim.err_warn_m:
            flag(1, f"formation error {err:.2f} m")
        pos = (s.pos_ned_m[0], s.pos_ned_m[1]) if s else (math.nan, math.nan)
        return VehicleRow(
            vehicle_id=v.vehicle_id,
            health=HEALTH[level],
            reasons=tuple(reasons),
            alive=v.alive,
            is_leader=(v.vehicle_id == leader) or bool(flags & StateFlags.LEADER),
            pos_m=pos,
            alt_m=-s.pos_ned_m[2] if s else math.nan,
            speed_mps=math.hypot(s.vel_ned_mps[0], s.vel_ned_mps[1]) if s else math.nan,
            yaw_rad=s.euler_rad[2] if s else math.nan,
            flags=flags,
            state_age_s=state_age,
            mode=st.mode if st else "",
            armed=st.armed if st else bool(flags & StateFlags.ARMED),
            autopilot=st.autopilot if st else "",
            heartbeat_age_s=hb,
            msg_rate_hz=st.msg_rate_hz if st else math.nan,
            dropped=st.dropped if st else 0,
            battery_frac=st.battery_frac if st else math.nan,
            battery_v=st.battery_v if st else math.nan,
            err_m=err,
            thrust_norm=sp.thrust_norm if sp else math.nan,
            consensus_err_m=sp.consensus_err_m if sp else (math.nan, math.nan),
            acc_cmd_mps2=sp.acc_cmd_mps2 if sp else (math.nan, math.nan),
            loop_latency_s=(float(m.loop_latency_s.get(v.vehicle_id, math.nan)) if m else math.nan),
            loop_jitter_s=float(m.loop_jitter_s.get(v.vehicle_id, math.nan)) if m else math.nan,
            xi=(s.xi[0], s.xi[1]) if s else (math.nan, math.nan),
            state_seq=s.seq if s else -1,
        )

    def snapshot(self) -> SwarmView:
        """An immutable view at ``clock()``: rows, tracks, graph, histories, log."""
        now = self.clock()
        m = self._metrics
        leader = str(getattr(m, "leader", "") or "") if m else ""
        rows = tuple(self._row(self._vehicles[vid], now, m, leader) for vid in self._order)
        tracks = {vid: tuple(self._vehicles[vid].track) for vid in self._order}
        desired: dict[str, Point] = {}
        edges: tuple[tuple[str, str], ...] = ()
        centroid = reference = None
        if m is not None:
            for vid, p in dict(getattr(m, "desired_m", {}) or {}).items():
                q = _pair(p)
                if q is not None:
                    desired[str(vid)] = q
            edges = tuple((str(i), str(j)) for i, j in (getattr(m, "edges", ()) or ()))
            if not edges:
                edges = tuple((str(i), str(j)) for i, j in m.edge_err_m)
            centroid = _pair(getattr(m, "centroid_m", None))
            reference = _pair(getattr(m, "reference_m", None))
        if centroid is None:  # fall back to the mean of the known positions
            pts = [r.pos_m for r in rows if math.isfinite(r.pos_m[0])]
            if pts:
                centroid = (
                    sum(p[0] for p in pts) / len(pts),
                    sum(p[1] for p in pts) / len(pts),
                )
        t_min = now - self.history_s
        return SwarmView(
            swarm=self.swarm,
            now_s=now,
            rows=rows,
            tracks=tracks,
            desired_m=desired,
            edges=edges,
            centroid_m=centroid,
            reference_m=reference,
            leader=leader,
            phase=self._phase,
            lambda2=float(m.lambda2) if m else math.nan,
            neighbour_age_s={i: dict(d) for i, d in m.neighbour_age_s.items()} if m else {},
            edge_err_m=dict(m.edge_err_m) if m else {},
            centroid_err_m=float(m.centroid_err_m) if m else math.nan,
            metrics_age_s=now - self._metrics_rx_s if m else math.nan,
            formation_err_hist=tuple(x for x in self._form_hist if x[0] >= t_min),
            centroid_err_hist=tuple(x for x in self._cent_hist if x[0] >= t_min),
            phase_marks=tuple(self._phase_marks),
            events=tuple(self._events),
            events_total=self._events_total,
            commands=tuple(self._commands.values()),
            agents_alive=frozenset(self._agents),
            counts=dict(self.counts),
        )
