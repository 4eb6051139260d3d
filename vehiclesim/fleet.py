"""N simulated MAVLink vehicles in one process: one vectorised state, one loop.

Each physics tick (``dt = 1 / physics_rate_hz`` of sim time) :meth:`Fleet.step`:

1. reads every socket that epoll reports readable and handles its messages
   (:class:`~vehiclesim.endpoint.Endpoint`);
2. at ``supervisor_rate_hz`` runs each :class:`~vehiclesim.autopilot.Autopilot`'s timeouts,
   failsafes and landed state, and copies changed commands into the command arrays
   (:class:`vehiclesim.supervision.Supervision`, :class:`vehiclesim.control.Commands`);
3. computes every vehicle's thrust and angular-acceleration command at once
   (:func:`vehiclesim.control.thrust_and_torque`) and advances the (N, 15) state by
   :func:`vehiclesim.dynamics.step`; the battery (4S, 5000 mAh) draws
   ``0.3 + armed (1.5 + 14 thrust / g)`` A;
4. sends the telemetry that the :class:`~vehiclesim.schedule.Schedule` says is due
   (:class:`vehiclesim.downlink.Downlink`), and the GCS link's (:mod:`vehiclesim.gcslink`).

The configuration is a :class:`vehiclesim.fleetconfig.FleetConfig`. :meth:`Fleet.run` paces the
ticks against the wall clock scaled by ``realtime_factor`` (:func:`vehiclesim.realtime.run`);
``lockstep=True`` runs them back to back (sim time only). Tests drive :meth:`Fleet.step`
directly, or :meth:`Fleet.run` on a clock of their own. ``sync_gcs=True`` runs the lockstep loop
in step with the ground station: after a tick that sent telemetry,
:class:`vehiclesim.sync.SyncGate` holds the next until the flying vehicles' answers are in (the
one hook: the end of :meth:`Fleet._tick`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import select
import socket
import threading
from collections.abc import Callable, Sequence

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from coordinator.errors import ConfigError, FormupError
from coordinator.law.frames import euler_to_quat_wxyz
from vehiclesim import dynamics, estimator, inner, realtime
from vehiclesim import personality as pers
from vehiclesim.autopilot import Autopilot
from vehiclesim.control import Commands, thrust_and_torque
from vehiclesim.downlink import Downlink
from vehiclesim.endpoint import Endpoint
from vehiclesim.fleetconfig import FleetConfig
from vehiclesim.gcslink import GcsLinks
from vehiclesim.params import VehicleParams
from vehiclesim.realtime import STATUS_INTERVAL_S, Clock, RealTimeStatus
from vehiclesim.schedule import Schedule
from vehiclesim.snapshot import Snapshot, VehicleStatus, body_rates
from vehiclesim.supervision import Supervision
from vehiclesim.sync import SyncGate

log = logging.getLogger("vehiclesim")


class PortInUse(FormupError):
    """A vehicle's UDP port is taken by another process."""

    def __init__(self, host: str, port: int, vehicle: int) -> None:
        self.host, self.port, self.vehicle = host, port, vehicle
        super().__init__(
            f"vehicle {vehicle}: UDP port {host}:{port} is already in use "
            "(another vehiclesim or PX4 SITL?); choose --bind-port-base"
        )


class Fleet(Supervision):
    """N vehicles with their sockets (see the module docstring)."""

    def __init__(self, config: FleetConfig) -> None:
        if config.sync_gcs and not config.lockstep:  # the gate paces it (vehiclesim.sync)
            config = dataclasses.replace(config, lockstep=True)
        self.config = config
        n = config.count
        self.n = n
        self.personality = pers.get(config.autopilot)
        vp = config.vehicle or VehicleParams(thrust_max_mps2=9.81 / config.hover_thrust)
        if config.vehicle is not None and config.hover_thrust != 0.5:
            vp = VehicleParams(
                **{**vp.__dict__, "thrust_max_mps2": vp.g_mps2 / config.hover_thrust}
            )
        vp.validate()
        if not 1 <= config.sysid_base <= 254:
            reason = f"{config.sysid_base} is not in 1..254 (255 is the ground stations')"
            raise ConfigError("<input>", "sysid_base", reason)
        if config.telemetry_encoder not in ("auto", "batch", "pymavlink"):
            raise ConfigError(
                "<input>",
                "telemetry_encoder",
                f"{config.telemetry_encoder!r}: auto, batch or pymavlink",
            )
        if config.estimator not in estimator.MODELS:
            raise ConfigError(
                "<input>", "estimator", f"{config.estimator!r}: {', '.join(estimator.MODELS)}"
            )
        self.vehicle = vp
        self.inner_model = inner.model(config.inner_loop or self.personality.inner_loop)
        self.gains = inner.inner_gains(config.gains, self.inner_model)
        self.dt_s = 1.0 / config.physics_rate_hz
        self.inner_loop_state = inner.InnerLoopState(n, self.inner_model, self.dt_s)
        self.now_s = 0.0
        self.ticks = 0
        start = config.start_positions()
        self.home_ned_m = start.copy()
        self.state = dynamics.initial_state(start)
        self.rng = np.random.default_rng(config.seed)
        # what the vehicles report is the truth plus this (vehiclesim.estimator): a generator of
        # its own, so that the dynamics' draws are the same with and without
        self.estimator = estimator.make(
            config.estimator, n, np.random.default_rng([config.seed, 0xE57])
        )
        self.cmd = Commands(start)
        self.thrust_mps2 = np.zeros(n)
        self.armed = np.zeros(n, dtype=bool)
        # battery: 4S 5000 mAh
        self.battery_used_mah = np.zeros(n)
        self.battery_a = np.full(n, 0.3)
        self.capacity_mah = 5000.0
        self.schedule = Schedule(n, dict(self.personality.default_rates_hz))
        self.seq = np.zeros(n, dtype=np.int64)  # next MAVLink sequence number per vehicle
        self.remote_known = np.zeros(n, dtype=bool)
        self.sysids = np.array([config.sysid(i) for i in range(n)], dtype=np.int64)
        self._snapshot: Snapshot | None = None
        self._snapshot_tick = -1
        overrides = dict(config.params)
        allowed = set(self.personality.params) | {"MPC_THR_HOVER", "MOT_THST_HOVER"}
        unknown = sorted(set(overrides) - allowed)
        if unknown:
            raise ConfigError(
                "<input>", "params", f"unknown {config.autopilot} parameters {unknown}"
            )
        self.autopilots: list[Autopilot] = []
        self.endpoints: list[Endpoint] = []
        self.statuses: list[VehicleStatus] = []
        self.sockets: list[socket.socket] = []
        self.poller = select.epoll() if hasattr(select, "epoll") else None
        self._fd_index: dict[int, int] = {}
        self._pending: set[int] = set()  # endpoints that may have queued frames (Endpoint.send)
        self.downlink = Downlink(
            self.endpoints,
            self.statuses,
            self.schedule,
            self.snapshot,
            self.seq,
            self.sysids,
            self.remote_known,
            self._pending,
            self.dt_s,
            config.telemetry_encoder,
        )
        try:
            for i in range(n):
                sysid = config.sysid(i)
                params = dict(overrides)
                params.setdefault("MPC_THR_HOVER", config.hover_thrust)
                if self.personality.name != "px4":
                    params.pop("MPC_THR_HOVER")
                    params.setdefault("MOT_THST_HOVER", config.hover_thrust)
                ap = Autopilot(
                    self.personality,
                    sysid=sysid,
                    home_ned_m=tuple(start[i]),
                    params={k: v for k, v in params.items() if k in self.personality.params},
                )
                sock = self._bind(i)
                remote = (
                    None
                    if config.remote_port_base is None
                    else (config.remote_host, config.remote_port_base + i)
                )
                status = VehicleStatus(autopilot=self.personality.autopilot)
                ep = Endpoint(
                    i,
                    ap,
                    sock,
                    remote,
                    self.schedule,
                    self.snapshot,
                    status,
                    seq=self.seq,
                    remote_known=self.remote_known,
                    pending=self._pending,
                )
                self.autopilots.append(ap)
                self.endpoints.append(ep)
                self.statuses.append(status)
                self.sockets.append(sock)
                if self.poller is not None:
                    self.poller.register(sock.fileno(), select.EPOLLIN)
                self._fd_index[sock.fileno()] = i
            self.gcs = self._gcs_links() if config.gcs_bind_port_base is not None else None
        except BaseException:
            self.close()
            raise
        self._next_supervise_s = 0.0
        self._quiet: list[bool] = [False] * n  # see _supervise
        self._next_report_s = config.report_interval_s
        self._reported: list[int] = [0] * n
        self._stop = threading.Event()
        self.late_ticks = 0  # of the last run(): see vehiclesim.realtime
        self.max_lag_s = 0.0
        self._run_t0_sim_s, self._run_t0_ticks, self._run_t0_datagrams = 0.0, 0, 0
        # start-up readiness (Autopilot.origin_set / prearm_ok): LOCAL_POSITION_NED and
        # HOME_POSITION (schedule.NEEDS_ORIGIN) are masked until the origin is set; checked
        # each supervision until the last delay is over
        self.origin_set = np.array([ap.origin_set(0.0) for ap in self.autopilots], dtype=bool)
        self._ready_until_s = max((ap.ready_until_s for ap in self.autopilots), default=0.0)
        for i in range(n):
            self._refresh_status(i)
        self.sync: SyncGate | None = None
        if config.sync_gcs:
            self.sync = SyncGate(self, config.sync_timeout_s, config.sync_max_speed)
            self.sync.attach()

    # ------------------------------------------------------------------ sockets
    def _gcs_links(self) -> GcsLinks:
        base = self.config.gcs_bind_port_base
        socks = [self._bind(i, base) for i in range(self.n)]
        return GcsLinks(
            self.autopilots, socks, self.config.gcs_remote, self.snapshot, self.statuses,
            self.sysids,
        )  # fmt: skip

    def _bind(self, i: int, port_base: int | None = None) -> socket.socket:
        cfg = self.config
        base = cfg.bind_port_base if port_base is None else port_base
        port = 0 if base == 0 else base + i
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 18)
            sock.bind((cfg.bind_host, port))
        except OSError as exc:
            sock.close()
            if exc.errno in (98, 48, 10048):  # EADDRINUSE
                raise PortInUse(cfg.bind_host, port, i + 1) from None
            raise FormupError(
                f"vehicle {i + 1}: cannot bind {cfg.bind_host}:{port}: {exc}"
            ) from None
        sock.setblocking(False)
        return sock

    @property
    def ports(self) -> list[int]:
        """The bound UDP port of each vehicle."""
        return [s.getsockname()[1] for s in self.sockets]

    def close(self) -> None:
        """Close every socket."""
        gcs = getattr(self, "gcs", None)
        if gcs is not None:
            gcs.close()
        for s in self.sockets:
            with contextlib.suppress(OSError):
                s.close()
        self.sockets = []
        if self.poller is not None:
            self.poller.close()
            self.poller = None

    def __enter__(self) -> Fleet:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ state views
    def snapshot(self) -> Snapshot:
        """The telemetry view of the current state (cached per tick)."""
        if self._snapshot is not None and self._snapshot_tick == self.ticks:
            return self._snapshot
        s = self.state
        euler = s[:, dynamics.ATT]
        if self.estimator is not None and self.config.estimator_tilt:
            euler = euler.copy()
            euler[:, :2] += self.estimator.tilt_err_rad  # the attitude estimate
        remaining = np.clip(1.0 - self.battery_used_mah / self.capacity_mah, 0.0, 1.0)
        volts = 4 * (3.5 + 0.7 * remaining) - 0.01 * self.battery_a
        pos, vel = s[:, dynamics.POS], s[:, dynamics.VEL]
        if self.estimator is not None:  # reported: the estimate, not the truth
            pos = pos + self.estimator.pos_err_m
            vel = vel + self.estimator.vel_err_mps
        self._snapshot = Snapshot(
            time_s=self.now_s,
            pos_ned_m=pos,
            vel_ned_mps=vel,
            euler_rad=euler,
            body_rates_radps=body_rates(euler, s[:, dynamics.RATE]),
            q_wxyz=euler_to_quat_wxyz(euler[:, 0], euler[:, 1], euler[:, 2]),
            home_ned_m=self.home_ned_m,
            origin_lat_deg=self.config.home_lat_deg,
            origin_lon_deg=self.config.home_lon_deg,
            origin_alt_m=self.config.home_alt_m,
            battery_v=volts,
            battery_a=self.battery_a,
            battery_used_mah=self.battery_used_mah,
            battery_remaining=remaining,
        )
        self._snapshot_tick = self.ticks
        return self._snapshot

    def counters(self, i: int) -> dict[str, int]:
        """Dropped/corrected input counters of vehicle ``i``."""
        return dict(self.endpoints[i].counters)

    # ------------------------------------------------------------------ loop
    def step(self, ticks: int = 1) -> None:
        """Advance ``ticks`` physics ticks (each: receive, supervise, control, integrate, send)."""
        for _ in range(ticks):
            self._tick()

    def run_for(self, sim_s: float) -> None:
        """Advance ``sim_s`` seconds of sim time as fast as possible."""
        self.step(max(1, round(sim_s / self.dt_s)))

    def _tick(self) -> None:
        now = self.now_s
        self._receive(now)
        if now >= self._next_supervise_s:
            self._supervise(now)
            self._next_supervise_s = now + 1.0 / self.config.supervisor_rate_hz - 1e-9
        self._control_and_integrate()
        self.ticks += 1
        self.now_s = self.ticks * self.dt_s
        self.downlink.send(self.now_s, self._ready_until_s, self.origin_set)
        if self.gcs is not None:
            self.gcs.tick(self.now_s)
        if self.sync is not None:
            self.sync.after_tick()
        if self.now_s >= self._next_report_s:
            self._report()
            self._next_report_s += self.config.report_interval_s

    def _receive(self, now: float) -> None:
        if self.poller is not None:
            try:
                events = self.poller.poll(0)
            except OSError:
                return
            ready: list[int] = []
            for fd, _ in events:
                i = self._fd_index.get(fd)
                if i is not None:
                    self.endpoints[i].poll(now)
                    ready.append(i)
            polled: Sequence[int] = ready
        else:
            for ep in self.endpoints:
                ep.poll(now)
            polled = range(self.n)
        # only handlers (and the supervisor, which checks itself) make an autopilot dirty
        aps = self.autopilots
        quiet = self._quiet
        for i in polled:
            quiet[i] = False  # a handler may have changed what the status shows
            if aps[i].dirty:
                self._apply_command(i, now)

    def _control_and_integrate(self) -> None:
        s = self.state
        vp = self.vehicle
        seen = s
        if self.estimator is not None and self.config.estimator_tilt:
            # the autopilot flies its attitude estimate: the truth settles off the target by
            # the estimate's error (vehiclesim.estimator.TiltError); this changes the dynamics
            seen = s.copy()
            seen[:, dynamics.ROLL : dynamics.PITCH + 1] += self.estimator.tilt_err_rad
        thrust, tau = thrust_and_torque(
            seen, self.cmd, self.armed, self.gains, vp, self.inner_loop_state
        )
        self.thrust_mps2 = thrust
        self.state = dynamics.step(s, thrust, tau, self.dt_s, vp, self.rng)
        if self.estimator is not None:
            self.estimator.step(self.dt_s)
        self.battery_a = 0.3 + self.armed * (1.5 + 14.0 * thrust / vp.g_mps2)
        self.battery_used_mah += self.battery_a * self.dt_s / 3.6

    def _report(self) -> None:
        for i, ep in enumerate(self.endpoints):
            total = ep.dropped
            if total != self._reported[i]:
                self._reported[i] = total
                text = "dropped " + " ".join(f"{k}={v}" for k, v in sorted(ep.counters.items()))
                log.warning("vehicle %d (sysid %d): %s", i + 1, ep.sysid, text)
                ep.send(ep.tx.statustext_encode(mavlink.MAV_SEVERITY_WARNING, text.encode()[:50]))
                ep.flush()

    def stop(self) -> None:
        """Ask :meth:`run` to return."""
        self._stop.set()

    def datagrams_sent(self) -> int:
        """Telemetry and reply datagrams sent by every vehicle so far."""
        return sum(ep.sent_datagrams for ep in self.endpoints)

    def status(self, wall_s: float) -> RealTimeStatus:
        """The totals of the current (or last) :meth:`run` after ``wall_s`` of its clock."""
        cfg = self.config
        return RealTimeStatus(
            wall_s=wall_s,
            sim_s=self.now_s - self._run_t0_sim_s,
            ticks=self.ticks - self._run_t0_ticks,
            late_ticks=self.late_ticks,
            datagrams=self.datagrams_sent() - self._run_t0_datagrams,
            max_lag_s=self.max_lag_s,
            target=None if cfg.lockstep else cfg.realtime_factor,
        )

    def run(
        self,
        duration_s: float | None = None,
        *,
        clock: Clock | None = None,
        on_status: Callable[[RealTimeStatus], None] | None = None,
        status_interval_s: float = STATUS_INTERVAL_S,
    ) -> RealTimeStatus:
        """Run until :meth:`stop` (or ``duration_s`` of sim time), paced or lockstep, by
        :func:`vehiclesim.realtime.run`; return the run's
        :class:`~vehiclesim.realtime.RealTimeStatus`."""
        return realtime.run(
            self, duration_s, clock=clock, on_status=on_status, status_interval_s=status_interval_s
        )
