"""N simulated MAVLink vehicles in one process: one vectorised state, one loop.

Each physics tick (``dt = 1 / physics_rate_hz`` of sim time) :meth:`Fleet.step`:

1. reads every socket that epoll reports readable and handles its messages;
2. at ``supervisor_rate_hz`` runs each :class:`~vehiclesim.autopilot.Autopilot`'s timeouts,
   failsafes and landed state, and copies changed commands into the command arrays;
3. computes every vehicle's thrust and angular-acceleration command at once (attitude targets
   through :func:`vehiclesim.attitude.attitude_torque`, AUTO modes and position targets through
   :func:`vehiclesim.position.position_hold`, ArduPilot's climb-rate thrust through
   :func:`vehiclesim.attitude.altitude_thrust`) and advances the (N, 15) state by
   :func:`vehiclesim.dynamics.step`;
4. sends the telemetry that the :class:`~vehiclesim.telemetry.Schedule` says is due: all the
   frames of a vehicle's tick in one datagram, packed for the whole fleet at once by
   :func:`vehiclesim.telemetry.pack_due` (``telemetry_encoder="batch"``) or message by message
   with pymavlink (``"pymavlink"``, the reference; the bytes are the same). ``"auto"`` (the
   default) takes the batch when at least :data:`BATCH_MIN_FRAMES` frames are due in the tick
   (below that numpy's per-call overhead costs more than pymavlink).
   In real time with ``pace_telemetry`` (the default) the datagrams are not sent at the tick's
   end but spread over the wait to the next tick, each at its vehicle's phase
   (:meth:`Fleet._send_paced`): the vehicles' streams are staggered over the 50 Hz period as
   independent autopilots' are, and a tick must not turn that into bursts of N/5 vehicles.

System ids: vehicle ``i`` has ``1 + (sysid_base - 1 + i) mod 254`` -- beyond 254 vehicles the ids
repeat; every vehicle has its own UDP port, so a ground station with one link per port still
tells them apart.

:meth:`Fleet.run` paces the ticks against the wall clock scaled by ``realtime_factor`` on an
absolute schedule (a late tick never shifts it) and reports how well it keeps it
(:mod:`vehiclesim.realtime`); ``lockstep=True`` runs them back to back (sim time only). Tests
drive :meth:`Fleet.step` directly, or :meth:`Fleet.run` on a clock of their own.
``sync_gcs=True`` runs the lockstep loop in step with the ground station: after a tick that sent
telemetry, :class:`vehiclesim.sync.SyncGate` holds the next until the flying vehicles' answers are
in (the one hook: the end of :meth:`Fleet._tick`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import select
import socket
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from coordinator.errors import ConfigError, FormupError
from coordinator.law.frames import euler_to_quat_wxyz
from vehiclesim import dynamics, inner
from vehiclesim import personality as pers
from vehiclesim import telemetry as tel
from vehiclesim.attitude import altitude_thrust, attitude_torque
from vehiclesim.autopilot import AIR_UP_M, ON_GROUND, Autopilot, CtrlKind
from vehiclesim.endpoint import GCS_REMOTE, Endpoint, GcsLinks
from vehiclesim.params import InnerLoopGains, VehicleParams
from vehiclesim.position import position_hold
from vehiclesim.realtime import STATUS_INTERVAL_S, Clock, RealTimeStatus, WallClock
from vehiclesim.sync import SyncGate

log = logging.getLogger("vehiclesim")

BATCH_MIN_FRAMES = 12  # "auto": fewer frames due in a tick go through pymavlink
# paced telemetry: shorter waits are not slept (their datagrams leave together), so a 4 ms tick
# takes at most 8 sleeps (6 at 50-300 vehicles); a sleep costs ~20 us of CPU on the busy 2-core
# machine. Was 5e-5: 22 / 29 / 47 sleeps a tick at 50 / 100 / 300 vehicles, ~0.15 CPU s per sim
# s at 100 -- the pacing's whole cost, and why 50 vehicles fell 13 % behind on a slower machine
PACE_MIN_SLEEP_S = 5e-4
#: the most a paced run catches up back to back (s of schedule); further behind, the schedule
#: slips by the rest. Unbounded, a run that fell 1.7 s behind at start-up (CPU starved on a
#: loaded machine) flew that backlog in 0.47 s of wall time while the ground station was
#: starved too: 1.7 s of sim time without a setpoint, PX4's offboard-loss failsafe (RTL to 30 m)
#: after a 0.47 s stall that real PX4 (COM_OF_LOSS_T 1 s) rides out
CATCH_UP_MAX_S = 0.1

PX4_HOME = (47.397742, 8.545594, 488.0)  # PX4 SITL's default home (lat deg, lon deg, alt m)


class PortInUse(FormupError):
    """A vehicle's UDP port is taken by another process."""

    def __init__(self, host: str, port: int, vehicle: int) -> None:
        self.host, self.port, self.vehicle = host, port, vehicle
        super().__init__(
            f"vehicle {vehicle}: UDP port {host}:{port} is already in use "
            "(another vehiclesim or PX4 SITL?); choose --bind-port-base"
        )


@dataclass(frozen=True)
class FleetConfig:
    """Everything a fleet needs; ``bind_port_base = 0`` binds ephemeral ports (tests)."""

    count: int = 1
    autopilot: str = "px4"
    sysid_base: int = 1
    bind_host: str = "127.0.0.1"
    bind_port_base: int = 14580
    remote_host: str = "127.0.0.1"
    remote_port_base: int | None = 14540  # None: listen only, answer whoever talks first
    physics_rate_hz: float = 250.0
    supervisor_rate_hz: float = 50.0
    realtime_factor: float = 1.0
    lockstep: bool = False
    positions_ned_m: tuple[tuple[float, float, float], ...] | None = None
    spacing_m: float = 2.0
    home_lat_deg: float = PX4_HOME[0]
    home_lon_deg: float = PX4_HOME[1]
    home_alt_m: float = PX4_HOME[2]
    hover_thrust: float = 0.5
    params: tuple[tuple[str, float], ...] = ()
    vehicle: VehicleParams | None = None
    gains: InnerLoopGains = field(default_factory=InnerLoopGains)
    inner_loop: str | None = None  # vehiclesim.inner model; None: the personality's
    report_interval_s: float = 10.0
    seed: int = 0
    telemetry_encoder: str = "auto"  # "auto", "batch" (numpy) or "pymavlink" (reference)
    # in real time (run, not lockstep): each vehicle's datagram of a tick leaves at its own phase
    # within the tick, as independent autopilots' do; False: all at the tick's end (see _tick)
    pace_telemetry: bool = True
    # PX4 SITL's GCS link (endpoint.GcsLinks): vehicle i binds gcs_bind_port_base + i (18570 + i;
    # 0: ephemeral ports) and sends to gcs_remote (127.0.0.1:14550); None: no GCS link
    gcs_bind_port_base: int | None = None
    gcs_remote: tuple[str, int] = GCS_REMOTE
    # in step with the ground station (vehiclesim.sync): the lockstep loop, each tick after
    # telemetry held until the flying vehicles' answers are in (at most sync_timeout_s of wall
    # time), at most sync_max_speed times real time
    sync_gcs: bool = False
    sync_timeout_s: float = 0.5
    sync_max_speed: float = math.inf

    def sysid(self, i: int) -> int:
        """System id of vehicle ``i`` (1..254, wrapping past 254: MAVLink keeps 255 for ground
        stations, and a coordinator refuses a vehicle with its own id)."""
        return 1 + (self.sysid_base - 1 + i) % 254

    def start_positions(self) -> np.ndarray:
        """(N, 3) NED start positions: given, or a line along east ``spacing_m`` apart."""
        if self.positions_ned_m is not None:
            pos = np.asarray(self.positions_ned_m, dtype=float).reshape(-1, 3)
            if len(pos) != self.count:
                raise FormupError(f"{len(pos)} initial positions for {self.count} vehicles")
            return pos
        pos = np.zeros((self.count, 3))
        pos[:, 1] = np.arange(self.count) * self.spacing_m
        return pos


class Fleet:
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
        self._batch_min = {"auto": BATCH_MIN_FRAMES, "batch": 1, "pymavlink": math.inf}[
            config.telemetry_encoder
        ]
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
        # command arrays
        self.kind = np.zeros(n, dtype=np.int8)
        self.euler_d = np.zeros((n, 3))
        self.rates_d = np.zeros((n, 3))
        self.yaw_ff = np.zeros(n)
        self.thrust_norm = np.zeros(n)
        self.climb_up = np.zeros(n)
        self.pos_d = start.copy()
        self.pos_used = np.zeros((n, 3), dtype=bool)
        self.vel_d = np.zeros((n, 3))
        self.yaw_d = np.zeros(n)
        self.thrust_mps2 = np.zeros(n)
        self.armed = np.zeros(n, dtype=bool)
        # battery: 4S 5000 mAh
        self.battery_used_mah = np.zeros(n)
        self.battery_a = np.full(n, 0.3)
        self.capacity_mah = 5000.0
        self.schedule = tel.Schedule(n, dict(self.personality.default_rates_hz))
        self.seq = np.zeros(n, dtype=np.int64)  # next MAVLink sequence number per vehicle
        self.remote_known = np.zeros(n, dtype=bool)
        self.sysids = np.array([config.sysid(i) for i in range(n)], dtype=np.int64)
        self._snapshot: tel.Snapshot | None = None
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
        self.statuses: list[tel.VehicleStatus] = []
        self.sockets: list[socket.socket] = []
        self.poller = select.epoll() if hasattr(select, "epoll") else None
        self._fd_index: dict[int, int] = {}
        self._pending: set[int] = set()  # endpoints that may have queued frames (Endpoint.send)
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
                status = tel.VehicleStatus(autopilot=self.personality.autopilot)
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
        self.pacing = False  # set by run(): see FleetConfig.pace_telemetry and _send_paced
        # datagrams of the last tick waiting for their phase: (fraction of the tick, vehicle,
        # concatenated frames, frame count)
        self._paced: list[tuple[float, int, bytes | memoryview, int]] = []
        self._overshoot_s = 85e-6  # how late a sleep wakes (measured as the fleet runs)
        # start-up readiness (Autopilot.origin_set / prearm_ok): LOCAL_POSITION_NED and
        # HOME_POSITION (telemetry.NEEDS_ORIGIN) are masked until the origin is set; checked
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
    def snapshot(self) -> tel.Snapshot:
        """The telemetry view of the current state (cached per tick)."""
        if self._snapshot is not None and self._snapshot_tick == self.ticks:
            return self._snapshot
        s = self.state
        euler = s[:, dynamics.ATT]
        remaining = np.clip(1.0 - self.battery_used_mah / self.capacity_mah, 0.0, 1.0)
        volts = 4 * (3.5 + 0.7 * remaining) - 0.01 * self.battery_a
        self._snapshot = tel.Snapshot(
            time_s=self.now_s,
            pos_ned_m=s[:, dynamics.POS],
            vel_ned_mps=s[:, dynamics.VEL],
            euler_rad=euler,
            body_rates_radps=tel.body_rates(euler, s[:, dynamics.RATE]),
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
        self._send_telemetry(self.now_s)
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

    def _supervise(self, now: float) -> None:
        """Run every :meth:`~vehiclesim.autopilot.Autopilot.update` and refresh the statuses.

        Fast path, same result: a vehicle that is disarmed, ON_GROUND, at most ``AIR_UP_M``
        above the ground, with no pending command, events or error counters, and whose status
        was refreshed since its endpoint last handled a datagram (``_quiet``), gets only its
        position and yaw stored -- its ``update`` would change nothing else and its status
        already shows its state.
        """
        if now <= self._ready_until_s + 1.0:
            self._start_up(now)
        s = self.state
        pos = s[:, dynamics.POS].tolist()
        vel = s[:, dynamics.VEL].tolist()
        yaw = s[:, dynamics.YAW].tolist()
        low = (s[:, dynamics.POS.start + 2] >= -AIR_UP_M).tolist()  # ground_up <= _AIR_UP_M
        quiet = self._quiet
        eps = self.endpoints
        for i, ap in enumerate(self.autopilots):
            if (
                quiet[i]
                and low[i]
                and not ap.armed
                and ap.landed_state == ON_GROUND
                and not ap.dirty
                and not ap.events
                and not eps[i].counters
            ):
                ap.pos_ned_m = tuple(pos[i])
                ap.yaw_rad = yaw[i]
                continue
            ap.update(now, tuple(pos[i]), tuple(vel[i]), yaw[i])
            if ap.dirty:
                self._apply_command(i, now)
            self._refresh_status(i)
            if ap.events:
                eps[i].drain_events()
            quiet[i] = True

    def _start_up(self, now: float) -> None:
        """The start-up delays: the origin mask and the pre-arm bits (vehiclesim.autopilot)."""
        for i, ap in enumerate(self.autopilots):
            self.origin_set[i] = ap.origin_set(now)
            self.statuses[i].prearm_ok = ap.prearm_ok(now)
        self._ready_until_s = max(ap.ready_until_s for ap in self.autopilots)

    def _refresh_status(self, i: int) -> None:
        ap = self.autopilots[i]
        st = self.statuses[i]
        armed = ap.armed
        if armed != st.armed:
            self.armed[i] = armed
            st.armed = armed
        mode = ap.mode
        if ap.is_px4:
            flags = 1 | 16 | (4 | 8 if mode.behaviour != pers.Behaviour.IDLE else 64)
        else:
            flags = 0x59
        st.base_mode = flags | (128 if armed else 0)
        st.custom_mode = mode.custom_mode
        st.system_status = (
            mavlink.MAV_STATE_CRITICAL
            if ap.failsafe
            else (mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY)
        )
        st.landed_state = ap.landed_state
        c = self.endpoints[i].counters
        st.dropped = sum(c.values()) if c else 0

    def _apply_command(self, i: int, now: float) -> None:
        ap = self.autopilots[i]
        c = ap.command(now)
        self.kind[i] = int(c.kind)
        yaw_now = float(self.state[i, dynamics.YAW])
        self.euler_d[i] = c.euler_rad
        self.rates_d[i] = c.rates_radps
        self.yaw_ff[i] = c.yaw_rate_ff_radps
        self.thrust_norm[i] = c.thrust_norm
        self.climb_up[i] = c.climb_up_mps
        self.pos_d[i] = c.pos_ned_m
        self.pos_used[i] = c.pos_used
        self.vel_d[i] = c.vel_ned_mps
        self.yaw_d[i] = yaw_now if c.yaw_rad is None else c.yaw_rad

    def _control_and_integrate(self) -> None:
        s = self.state
        g = self.gains
        vp = self.vehicle
        kind = self.kind
        roll_d = self.euler_d[:, 0].copy()
        pitch_d = self.euler_d[:, 1].copy()
        yaw_d = np.where(kind == CtrlKind.POSITION, self.yaw_d, self.euler_d[:, 2])
        idle = kind == CtrlKind.IDLE
        yaw_d = np.where(idle, s[:, dynamics.YAW], yaw_d)
        roll_d[idle] = 0.0
        pitch_d[idle] = 0.0
        thrust = self.thrust_norm * vp.thrust_max_mps2
        thrust[idle] = 0.0
        posm = kind == CtrlKind.POSITION
        if posm.any():
            pos_d = np.where(self.pos_used, self.pos_d, np.nan)
            r, p, f = position_hold(s, pos_d, self.vel_d, self.yaw_d, g, vp)
            roll_d = np.where(posm, r, roll_d)
            pitch_d = np.where(posm, p, pitch_d)
            thrust = np.where(posm, f, thrust)
        climb = kind == CtrlKind.CLIMB
        if climb.any():  # ArduPilot's thrust as a climb rate: a pure vertical-velocity loop
            nan_down = np.full(self.n, np.nan)
            f = altitude_thrust(s, nan_down, g, vp.g_mps2, -self.climb_up)
            thrust = np.where(climb, f, thrust)
        if not self.inner_loop_state.passthrough:
            roll_d, pitch_d, yaw_d, thrust = self.inner_loop_state.step(
                roll_d, pitch_d, yaw_d, thrust
            )
        tau = attitude_torque(s, roll_d, pitch_d, yaw_d, g, self.yaw_ff)
        rates = kind == CtrlKind.RATES
        if rates.any():
            rate_err = s[:, dynamics.RATE] - self.rates_d
            tau_r = np.empty_like(tau)
            tau_r[:, :2] = -np.clip(g.k_rate * rate_err[:, :2], -g.m_rate, g.m_rate)
            tau_r[:, 2] = -np.clip(g.k_yaw_rate * rate_err[:, 2], -g.m_yaw_rate, g.m_yaw_rate)
            tau = np.where(rates[:, None], tau_r, tau)
        thrust = np.where(self.armed, thrust, 0.0)
        self.thrust_mps2 = thrust
        self.state = dynamics.step(s, thrust, tau, self.dt_s, vp, self.rng)
        self.battery_a = 0.3 + self.armed * (1.5 + 14.0 * thrust / vp.g_mps2)
        self.battery_used_mah += self.battery_a * self.dt_s / 3.6

    def _send_telemetry(self, now: float) -> None:
        """Send (or, when :attr:`pacing`, queue for :meth:`_send_paced`) the due telemetry."""
        before = self.schedule.next_s  # due() replaces the array: these stay the due times
        due = self.schedule.due(now)
        due &= self.remote_known[:, None]
        if now <= self._ready_until_s + 1.0:  # no LOCAL_POSITION_NED, home before the origin
            due[:, tel.NEEDS_ORIGIN_COLUMNS] &= self.origin_set[:, None]
        eps = self.endpoints
        frames = int(np.count_nonzero(due))
        phase: list[float] | None = None
        if self.pacing and frames:
            # the fraction of the tick (now - dt, now] at which each vehicle's first due stream
            # fell due: its datagram leaves at that fraction of the time to the next tick
            first = np.where(due, before, np.inf).min(axis=1)
            phase = np.clip((first - (now - self.dt_s)) / self.dt_s, 0.0, 1.0).tolist()
        paced = self._paced
        if frames >= self._batch_min:
            if frames:
                packed = tel.pack_due(
                    due, self.snapshot(), self.statuses, self.seq, self.sysids, self._fallback
                )
                mv = memoryview(packed.buffer)
                for i, a, b, k in zip(
                    packed.vehicle.tolist(),
                    packed.start.tolist(),
                    packed.end.tolist(),
                    packed.count.tolist(),
                    strict=True,
                ):
                    if phase is not None:
                        paced.append((phase[i], i, mv[a:b], k))
                        continue
                    self._send_datagram(eps[i], mv[a:b], k)
        elif frames:
            rows = np.flatnonzero(due.any(axis=1))
            if len(rows):
                snap = self.snapshot()
                for i in rows.tolist():
                    ep = eps[i]
                    st = self.statuses[i]
                    cols = np.flatnonzero(due[i]).tolist()
                    if phase is not None:
                        block = b"".join(
                            ep.pack(tel.build(tel.STREAMED[k], i, snap, ep.tx, st)) for k in cols
                        )
                        paced.append((phase[i], i, block, len(cols)))
                        continue
                    for k in cols:
                        ep.send(tel.build(tel.STREAMED[k], i, snap, ep.tx, st))
        pending = self._pending
        if pending:
            for i in sorted(pending):  # the others have nothing queued
                eps[i].flush()
            pending.clear()

    @staticmethod
    def _send_datagram(ep: Endpoint, block: bytes | memoryview, frames: int) -> None:
        """One vehicle's telemetry of a tick: after its queued frames, else alone in a datagram."""
        if ep.out:
            ep.flush(block, frames)
            return
        try:  # Endpoint.send_block, inlined: one datagram per vehicle and tick
            ep.sock.sendto(block, ep._remote)  # type: ignore[arg-type]
        except OSError:
            ep.counters["send_error"] += 1
            return
        ep.sent_datagrams += 1
        ep.sent_frames += frames

    def _send_paced(self, start_wall_s: float, end_wall_s: float, clock: Clock) -> None:
        """Send the queued datagrams of the last tick spread over ``[start, end)`` (``clock``
        seconds), each at ``start + phase (end - start)``, in phase order.

        Why: the schedule staggers the vehicles' phases over the 50 Hz period (independent
        autopilots each send on their own clock), but a physics tick (4 ms at 250 Hz) would send
        all the datagrams due in it at once: bursts of N/5 vehicles within ~0.1 ms, which a
        ground station must queue. The state sent is the tick's (at most one tick old, as a real
        autopilot's mavlink thread sends the latest estimate). Each sleep is shortened by the
        running estimate of how late sleeps wake (EWMA, 0.1); sleeps shorter than
        ``PACE_MIN_SLEEP_S`` are not taken (their datagrams leave together), so a tick costs at
        most ``dt / PACE_MIN_SLEEP_S`` sleeps. ``end <= start`` (the tick is late): all at once,
        no sleep -- pacing never costs real time.
        """
        paced, self._paced = self._paced, []
        paced.sort(key=lambda item: item[0])
        eps = self.endpoints
        span = end_wall_s - start_wall_s
        now_s, sleep = clock.now_s, clock.sleep
        for phase, i, block, k in paced:
            if span > 0:
                # a sleep wakes late (the kernel's timer slack and the wake-up): ask for the
                # wait less the running estimate of that overshoot
                wait = start_wall_s + phase * span - now_s() - self._overshoot_s
                if wait >= PACE_MIN_SLEEP_S:
                    t0 = now_s()
                    sleep(wait)
                    late = now_s() - t0 - wait
                    self._overshoot_s += 0.1 * (min(late, 1e-3) - self._overshoot_s)
            self._send_datagram(eps[i], block, k)

    def _fallback(self, msg_id: int, i: int, seq: int) -> bytes:
        """One frame packed by pymavlink (messages without a batch layout)."""
        tx = self.endpoints[i].tx
        tx.seq = seq  # given by the batch: the shared counter is already advanced
        return tel.build(msg_id, i, self.snapshot(), tx, self.statuses[i]).pack(tx)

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
        """Run until :meth:`stop` (or ``duration_s`` of sim time), paced or lockstep; return the
        run's :class:`~vehiclesim.realtime.RealTimeStatus`.

        Paced: tick ``k`` of the run is due to end at ``t0 + k dt / realtime_factor`` on
        ``clock`` (the wall clock unless a test gives its own). A tick that ends before its
        deadline spreads its datagrams up to it (:meth:`_send_paced`) and sleeps the rest; a
        late tick (computed after its deadline) sends at once and the next starts at once, so
        the loop catches up and a lateness up to :data:`CATCH_UP_MAX_S` never shifts the
        schedule (``late_ticks``, ``max_lag_s``). A tick later than that shifts the schedule by
        the excess (the run slips; its real-time factor shows it): sim time never runs more than
        ``CATCH_UP_MAX_S`` ahead of the wall clock's pace, so a ground station stalled together
        with the simulator misses at most its stall plus that much of sim time, as on a real
        vehicle. ``on_status`` gets the window's figures every ``status_interval_s`` of
        ``clock`` time.
        """
        cfg = self.config
        clock = clock or WallClock()
        now_s = clock.now_s
        t0_wall = now_s()
        t0_sim = self.now_s
        self._run_t0_sim_s, self._run_t0_ticks = t0_sim, self.ticks
        self._run_t0_datagrams = self.datagrams_sent()
        self.late_ticks, self.max_lag_s = 0, 0.0
        last = self.status(0.0)
        window_lag_s = 0.0
        slip_s = 0.0  # how far the schedule has slipped (CATCH_UP_MAX_S)
        next_status = t0_wall + status_interval_s
        end = math.inf if duration_s is None else self.now_s + duration_s
        self.pacing = cfg.pace_telemetry and not cfg.lockstep
        try:
            while not self._stop.is_set() and self.now_s < end - 1e-9:
                self._tick()
                t = now_s()
                if not cfg.lockstep:
                    deadline = t0_wall + slip_s + (self.now_s - t0_sim) / cfg.realtime_factor
                    if t > deadline:
                        self.late_ticks += 1
                        window_lag_s = max(window_lag_s, t - deadline)
                        if t - deadline > CATCH_UP_MAX_S:  # too far behind to sprint: slip
                            slip_s += t - deadline - CATCH_UP_MAX_S
                            deadline = t - CATCH_UP_MAX_S
                    if self._paced:
                        self._send_paced(t, deadline, clock)
                        t = now_s()
                    if t < deadline:
                        clock.sleep(deadline - t)
                if t >= next_status:
                    t = now_s()  # (after the sleep)
                    self.max_lag_s = max(self.max_lag_s, window_lag_s)
                    total = self.status(t - t0_wall)
                    if on_status is not None:
                        on_status(total.since(last, window_lag_s))
                    last, window_lag_s = total, 0.0
                    next_status = t + status_interval_s
        finally:  # step() after run() sends at the tick's end again; nothing stays queued
            self.pacing = False
            if self._paced:
                self._send_paced(0.0, 0.0, clock)
            self.max_lag_s = max(self.max_lag_s, window_lag_s)
        return self.status(now_s() - t0_wall)
