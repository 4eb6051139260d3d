"""Coordinator benchmark (issue #4): loop latency, CPU, largest swarm at 50 Hz, Zenoh state age.

Set-up per swarm size N (all on 127.0.0.1, free ports chosen at run time):

* a swarm file and a mission file generated in a temp dir: N PX4-like vehicles on
  ``udpin:127.0.0.1:P+i`` (vehiclesim's vehicle i binds ``B+i`` and sends to ``P+i``; both blocks
  are probed free below the kernel's ephemeral range, so 1000 vehicles need 2000 free UDP ports),
  system id ``1 + (i mod 254)`` (ids repeat above 254 vehicles, one connection each), a complete
  graph for N <= 10 and an undirected cycle above, a grid formation (2 m spacing), law A at
  50 Hz, 1 m altitude; the mission is one long "form" step;
* ``python -m vehiclesim`` for the N vehicles in its own subprocess (its CPU is read from
  ``/proc/<pid>/stat``, so it never counts against the coordinator);
* one Zenoh peer session on a free tcp/127.0.0.1 port, multicast scouting off;
* the coordinator's :class:`~coordinator.runtime.supervisor.Supervisor` hosting every agent in
  this process, built by ``formup run``'s own composition (``swarmrun.build_supervisor``).

RLIMIT_NOFILE's soft limit is raised to the hard one here (the vehiclesim subprocess inherits it):
N link sockets + N simulator sockets + Zenoh's must fit.

Two modes
---------
* **flying** (N = 3, 10, 100): the mission as ``formup run`` flies it: arm, take off, the form
  step; the window starts ``WARM_S`` after the mission clock. vehiclesim sends each vehicle's
  telemetry at its own phase (as independent autopilots do); the row **burst** flies
  ``BURST_N`` once more with ``--burst-telemetry`` (all the datagrams of a 4 ms physics tick
  together, ~N/5 vehicles at once): the worst case for the latency, and the cheapest for the
  loop's CPU (a wake-up serves many vehicles).
* **parked** (N = 100, 250, 500, 1000): the same composition built with no steps and
  ``auto_takeoff=False``; the vehicles stay disarmed on the ground, streaming ATTITUDE +
  LOCAL_POSITION_NED at 50 Hz (requested by the supervisor on connect). Once every vehicle is
  connected with position and attitude, the bench calls ``Supervisor.start_agent(i)`` for each
  and starts the mission clock (so the recording runs as in flight): the coordinator runs exactly
  its flying loop (law, SET_ATTITUDE_TARGET out at 50 Hz, states and setpoints on Zenoh, metrics,
  recording), only the simulator is cheaper. Why: on 2 cores vehiclesim's flight physics for
  100 vehicles already takes ~65 % of the other core, so a flying simulator cannot carry 1000
  vehicles; its idle vehicles are far cheaper (but still answer 50 Hz setpoints and stream 50 Hz
  telemetry, so the simulator can still be what limits a parked size: the row says so). Parked
  100 is measured next to flying 100 in the same run (the ratio of loop CPU per vehicle-cycle
  shows what parking changes on the coordinator side).

Measured window (``MEASURE_S``, ``MEASURE_LARGE_S`` from ``LARGE_N`` vehicles on, to keep the run
short):

* loop latency: every agent's ``stats.latency_s`` (newest telemetry receive -> setpoint handed to
  the socket), pooled, median and p99;
* CPU: ``time.process_time`` delta / wall (every thread of the process: the asyncio loop and
  Zenoh's threads) and ``time.thread_time`` delta / wall of the loop thread alone (the "one
  core" figure: the loop is single-threaded), and the per vehicle-cycle CPU;
* ticks missed: 50 Hz x window x N minus the cycles the agents ran (the supervisor's
  ``agent_group.missed`` counts the same skipped periods);
* neighbour-state age in the store: sampled at 50 Hz for at most ``AGE_SAMPLE`` vehicles
  (evenly spread, so the sampling's own cost stays bounded); for each new (vehicle, seq) the age
  is ``received_s - stamp_s`` (both ``time.monotonic``). Every agent is hosted here, so this is
  the in-process hand-over (coordinator.runtime.supervisor.publish_state), not Zenoh;
* Zenoh state age: a Zenoh session in a process of its own (a peer connected to the
  coordinator's over tcp/127.0.0.1, as another host's agent would be) subscribes to
  ``ZENOH_SAMPLE`` vehicles' state keys (evenly spread); the age is the callback's
  ``time.monotonic() - stamp_s`` (CLOCK_MONOTONIC, one clock for both processes): from the
  agent's sample time through its loop, the put, the transport and Zenoh's thread hand-over,
  without an asyncio hop;
* vehiclesim: its CPU share and the ATTITUDE rate the coordinator receives (>= 47.5 Hz for every
  vehicle means the simulator keeps up).

"Held" = < 1 % ticks missed, loop thread < 95 % CPU, and the simulator kept up. The parked sizes
grow (250, 500, 1000) while the previous held and stop at the first that does not, naming what
limited it (loop CPU, missed ticks, the simulator, or a failure such as the swarm file's
validation), after one more size halfway back to the last that held; if parked 100 did not hold,
sizes below it are bisected.

Baselines measured in the same run: pymavlink decode (ATTITUDE + LOCAL_POSITION_NED) + encode
(SET_ATTITUDE_TARGET) per vehicle-cycle, the link's fast codec for the same, the law step
(``coordinator.law.kernel.run`` on one law A follower's row, outer loop included) and the bus
encode of the two messages an agent publishes per cycle.
"""

from __future__ import annotations

import asyncio
import contextlib
import cProfile
import json
import logging
import math
import os
import random
import resource
import select
import socket
import statistics
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from bench.reference import per_call_us

REPO = Path(__file__).resolve().parents[1]
LOOPBACK = REPO / "configs" / "zenoh" / "loopback.json5"
RATE_HZ = 50.0
WARM_S = 1.0
MEASURE_S = 4.0
MEASURE_LARGE_S = 3.0
LARGE_N = 500
ALTITUDE_M = 1.0
FLYING = (3, 10, 100)
PARKED_GROW = (250, 500, 1000)
AGE_SAMPLE = 100
#: vehicles whose state the Zenoh age probe (its own process) subscribes to
ZENOH_SAMPLE = 20
#: a size that did not hold while its loop thread waited this share of the window for a CPU
#: (other processes on the cores) is measured once more
CONTENDED = 0.10
# shorter landings so each size tears down in a couple of seconds (vehicle parameters)
SIM_PARAMS = ("COM_DISARM_LAND=0.3", "MPC_LAND_SPEED=2.0")
#: the size measured once more with vehiclesim's ``--burst-telemetry`` (a physics tick's
#: datagrams sent together: ~N/5 vehicles at once, the worst case a ground station sees; by
#: default each vehicle's datagram leaves at its own phase, as independent autopilots send)
BURST_N = 100


# ---------------------------------------------------------------------------------------------
# helpers


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else math.nan


def _ephemeral_lo() -> int:
    """The first port of the kernel's ephemeral range (other processes' bind-0 ports)."""
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, IndexError, ValueError):
        return 32768


def _free_udp_block(count: int, lo: int = 10000, hi: int | None = None) -> int:
    """A base port such that base .. base+count-1 are free UDP ports on 127.0.0.1 (below the
    ephemeral range by default, so other processes' bind-0 sockets cannot land in the block
    between this probe and the binds)."""
    hi = _ephemeral_lo() if hi is None else hi
    if hi - lo <= count:
        lo, hi = 1024, 65535
    rng = random.Random()
    for _ in range(200):
        base = rng.randrange(lo, hi - count)
        socks: list[socket.socket] = []
        try:
            for p in range(base, base + count):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", p))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError(f"no block of {count} free UDP ports")


def _raise_nofile(need: int) -> int:
    """Raise RLIMIT_NOFILE's soft limit to the hard one (children inherit it); returns it.
    Raises if ``need`` descriptors would not fit."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if hard == resource.RLIM_INFINITY or soft < hard:
        with contextlib.suppress(ValueError, OSError):
            resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
    soft = resource.getrlimit(resource.RLIMIT_NOFILE)[0]
    if soft != resource.RLIM_INFINITY and soft < need:
        raise RuntimeError(f"RLIMIT_NOFILE is {soft}, {need} file descriptors needed")
    return int(soft)


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _runq_wait_s() -> float:
    """Seconds the calling thread has waited, runnable, for a CPU (``/proc/thread-self/schedstat``:
    on-CPU ns, run-queue wait ns, timeslices). High when other processes contend for the cores."""
    try:
        return int(Path("/proc/thread-self/schedstat").read_text().split()[1]) / 1e9
    except (OSError, IndexError, ValueError):
        return math.nan


@contextlib.contextmanager
def _quiet_logs() -> Iterator[None]:
    """Keep the link's and supervisor's per-vehicle warnings (lost heartbeats...) off the output;
    the bench counts them instead."""
    loggers = [logging.getLogger(name) for name in ("coordinator", "formup")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        for lg, lv in zip(loggers, levels, strict=True):
            lg.setLevel(lv)


def _proc_cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` (all its threads), from /proc."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return math.nan
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


# ---------------------------------------------------------------------------------------------
# baselines


@dataclass(frozen=True)
class Baseline:
    """Per vehicle-cycle costs measured in this run (microseconds)."""

    mav_pymavlink_us: float  # decode ATTITUDE + LOCAL_POSITION_NED, encode SET_ATTITUDE_TARGET
    mav_fast_us: float  # the same through the link's Codec (fixed-layout fast path)
    law_us: float  # the kernel's cycle for one law A follower (2 neighbours), outer loop included
    bus_us: float  # encode VehicleStateMsg + SetpointMsg
    agent_us: float  # Agent.step (law A, follower, 2 neighbours), publishes encoded, no sockets
    leader_us: float  # the same for the leader of a 100-vehicle cycle (centroid of 99 states)
    law_obs_us: float  # the law step with the disturbance observer on (the px4 profile's law A)

    @property
    def total_us(self) -> float:
        """The irreducible work of one vehicle-cycle with the link's codec."""
        return self.mav_fast_us + self.law_us + self.bus_us


def measure_baseline() -> Baseline:
    from coordinator.bus.codec import SetpointMsg, VehicleStateMsg, encode
    from coordinator.law import gains, kernel
    from coordinator.law.outer import OuterGains
    from mavcodec.parser import Codec

    peer = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    att = mavlink.MAVLink_attitude_message(1234, 0.1, -0.2, 0.3, 0.01, 0.02, 0.03).pack(peer)
    lpn = mavlink.MAVLink_local_position_ned_message(1234, 1.0, 2.0, -1.0, 0.1, 0.2, 0.0).pack(peer)
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    q = [0.99, 0.01, -0.02, 0.1]

    def pymav() -> None:
        gcs.parse_buffer(att)
        gcs.parse_buffer(lpn)
        mavlink.MAVLink_set_attitude_target_message(1, 1, 1, 7, q, 0, 0, 0, 0.5).pack(gcs)

    fast = Codec(fast=True)
    qt = tuple(q)

    def fastc() -> None:
        fast.feed_datagram(att)
        fast.feed_datagram(lpn)
        fast.encode_set_attitude_target(1, 1, 1, 7, qt, (0.0, 0.0, 0.0), 0.5)

    st_a = kernel.LawSettings(
        "A", gains.LawAGains(), gains.LawBGains(), gains.InnerLoop(), OuterGains(), 1.0
    )
    # a follower with 2 neighbours: its own state, the neighbours' position and slot sums
    row = kernel.AgentIn(
        0.3, -0.2, -1.0, 0.1, 0.0, 0.0, 0.0, 0.0, 0.1, 0.1, 0.0, 0.0,
        2, 0.1, 0.1, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
    )  # fmt: skip
    rows = [row]

    def law() -> None:
        kernel.run(st_a, rows)

    px4_inner = gains.profile_inner(["px4"])
    st_obs = kernel.LawSettings(
        "A", gains.PROFILE_GAINS["px4"][0], gains.LawBGains(), px4_inner,
        OuterGains(tilt_max_rad=px4_inner.tilt_max_rad), 1.0,
    )  # fmt: skip
    assert st_obs.a.k_obs > 0
    rows_obs = [row._replace(dt_s=0.02)]

    def law_obs() -> None:
        kernel.run(st_obs, rows_obs)

    st = VehicleStateMsg(
        "1", 1, 1.0, (1.0, 2.0, -1.0), (0.1, 0.2, 0.0), (0.0, 0.0, 0.1), (0.1, 0.2), (0.0, 0.0), 0
    )
    sp = SetpointMsg("1", 1, 1.0, (1.0, 0.0, 0.0, 0.0), 1.0, (0.1, 0.2), (0.3, 0.4), (0.0, 0.0))

    def bus() -> None:
        encode(st)
        encode(sp)

    return Baseline(
        per_call_us(pymav),
        per_call_us(fastc),
        per_call_us(law, 2000),
        per_call_us(bus),
        _agent_step_us(False),
        _agent_step_us(True),
        per_call_us(law_obs, 2000),
    )


def _agent_step_us(leader: bool, n: int = 100) -> float:
    """Median cost of one :meth:`Agent.step` on a static own state with every other vehicle's
    state fresh in the store; the publish sinks only encode (no Zenoh), the setpoint sink drops."""
    from types import SimpleNamespace

    from coordinator.bus.codec import VehicleStateMsg, encode
    from coordinator.law import gains
    from coordinator.law.formation import grid
    from coordinator.law.outer import OuterGains
    from coordinator.law.reference import Constant
    from coordinator.law.topologies import cycle
    from coordinator.runtime.agent import Agent, LawSettings, VehicleIO
    from coordinator.runtime.clock import MonotonicClock
    from coordinator.runtime.plan import Plan
    from coordinator.runtime.store import LatestStore

    clock = MonotonicClock()
    now = clock.now_s()
    own = SimpleNamespace(
        has_position=True,
        has_attitude=True,
        pos_ned_m=(0.3, -0.2, -1.0),
        vel_ned_mps=(0.1, 0.0, 0.0),
        euler_rad=(0.0, 0.0, 0.1),
        t_position_s=now,
        t_attitude_s=now,
    )
    ids = [str(k + 1) for k in range(n)]
    store: LatestStore[str, VehicleStateMsg] = LatestStore()
    for k, vid in enumerate(ids):
        msg = VehicleStateMsg(
            vid,
            1,
            now,
            (2.0 * k, 0.0, -1.0),
            (0.0, 0.0, 0.0),
            (0.0, 0.0, 0.0),
            (0.0, 0.0),
            (0.0, 0.0),
            0,
        )
        store.put(vid, msg, now + 3600.0)  # "received" in the future: never stale here
    settings = LawSettings(
        "A", gains.LawAGains(), gains.LawBGains(), gains.InnerLoop(), OuterGains(), 1.0
    )
    ref = Constant(np.zeros(2))
    plan = Plan(
        cycle(n), grid(n, 2.0), settings, reference=ref.sample if leader else None, ref_t0_s=now
    )
    agent = Agent(
        0 if leader else 1,
        ids,
        plan,
        VehicleIO(lambda: own, lambda q, t: None),
        store,
        clock,
        encode,
        encode,
    )
    return per_call_us(lambda: agent.step(clock.now_s()), 500)


# ---------------------------------------------------------------------------------------------
# one swarm


@dataclass
class RunResult:
    """The figures of one swarm size (seconds, fractions; NaN where not measured)."""

    n: int
    parked: bool = False
    burst: bool = False  # vehiclesim's --burst-telemetry
    ok: bool = False
    error: str = ""
    graph: str = ""
    window_s: float = math.nan
    latency_s: list[float] = field(default_factory=list)
    lateness_s: list[float] = field(default_factory=list)
    age_s: list[float] = field(default_factory=list)
    zenoh_age_s: list[float] = field(default_factory=list)
    window_t0_s: float = math.nan
    cpu_process: float = math.nan  # process CPU / wall (all threads; may exceed 1)
    cpu_loop: float = math.nan  # loop thread CPU / wall
    cpu_sim: float = math.nan  # vehiclesim CPU / wall
    runq_wait: float = math.nan  # loop thread's run-queue wait / wall (contention)
    load_avg: float = math.nan  # 1-minute load average at the window's end
    lost: int = 0  # vehicles reported lost (heartbeat) by the end of the window
    cycles: int = 0
    expected_cycles: float = math.nan
    stale: int = 0
    att_rate_min_hz: float = math.nan
    att_rate_med_hz: float = math.nan
    bringup_s: float = math.nan
    group_missed: int = 0  # the AgentGroup's skipped periods in the window
    event_steps: int = 0  # cycles the telemetry triggered (coordinator.runtime.batch)
    timer_steps: int = 0  # cycles the timer ran (telemetry late or lost)
    run_error: str = ""  # the supervisor's run ended during the window (liveliness, links...)

    @property
    def mode(self) -> str:
        return "parked" if self.parked else "burst" if self.burst else "flying"

    @property
    def event_frac(self) -> float:
        """Share of the window's cycles that their telemetry triggered (the rest: the timer)."""
        total = self.event_steps + self.timer_steps
        return self.event_steps / total if total else math.nan

    @property
    def missed_frac(self) -> float:
        if not self.expected_cycles > 0:
            return math.nan
        return max(0.0, 1.0 - self.cycles / self.expected_cycles)

    @property
    def cpu_per_cycle_us(self) -> float:
        return self.cpu_process * self.window_s / self.cycles * 1e6 if self.cycles else math.nan

    @property
    def loop_per_cycle_us(self) -> float:
        return self.cpu_loop * self.window_s / self.cycles * 1e6 if self.cycles else math.nan

    @property
    def sim_kept_up(self) -> bool:
        """Every vehicle's ATTITUDE arrived at >= 95 % of the rate (its CPU share is shown, not
        judged: a simulator at 99 % of a core that still delivers 50 Hz kept up)."""
        return self.att_rate_min_hz >= 0.95 * RATE_HZ

    @property
    def coordinator_held(self) -> bool:
        return self.missed_frac < 0.01 and self.cpu_loop < 0.95

    @property
    def held(self) -> bool:
        return self.ok and self.sim_kept_up and self.coordinator_held

    def limiter(self) -> str:
        """What stopped this size from holding ("-" if it held)."""
        if not self.ok:
            return "failed"
        parts = []
        if self.cpu_loop >= 0.95:
            parts.append(f"loop CPU {self.cpu_loop * 100:.0f} %")
        if self.missed_frac >= 0.01:
            text = f"missed ticks {self.missed_frac * 100:.1f} %"
            if self.runq_wait >= CONTENDED:
                text += (
                    f" (loop thread waited for a CPU {self.runq_wait * 100:.0f} % of the window)"
                )
            parts.append(text)
        if not self.sim_kept_up:
            parts.append(
                f"vehiclesim (ATTITUDE min {self.att_rate_min_hz:.1f} Hz, "
                f"CPU {self.cpu_sim * 100:.0f} %)"
            )
        if self.lost:
            parts.append(f"{self.lost} vehicles lost (no heartbeat)")
        return ", ".join(parts) or "-"


def _grid_positions(n: int, spacing_m: float) -> list[list[float]]:
    """Start positions (NED, on the ground): the grid slots, each 0.3 m off along north."""
    from coordinator.law.formation import grid

    slots = np.asarray(grid(n, spacing_m).slots_m)
    return [[float(s[0]) + 0.3 * ((k % 3) - 1), float(s[1]), 0.0] for k, s in enumerate(slots)]


def write_swarm(directory: Path, n: int, port_base: int, graph: str) -> tuple[Path, list]:
    """Swarm + mission TOML for ``n`` vehicles on udpin ports ``port_base + i``."""
    positions = _grid_positions(n, 2.0)
    lines = [
        f'name = "bench{n}"',
        f"altitude_m = {ALTITUDE_M}",
        f"rate_hz = {RATE_HZ:g}",
        "",
        "[graph]",
        f'kind = "{graph}"',
        "leader = 1",
        "",
        "[formation]",
        'shape = "grid"',
        "size_m = 2.0",
        "",
        "[law]",
        'kind = "A"',
        "",
        # gains that pass the px4 lag margins (coordinator.law.margins) on the bench's graphs:
        # the complete graph of 10 (largest Laplacian eigenvalue 10) needs k_pos 2, gamma 0.2,
        # the cycle (eigenvalues up to 4) k_pos 3.9, gamma 0.5; the px4 profile's k_pos 10 and
        # gamma 1.5 pass neither
        "[law.a]",
        f"k_pos = {2.0 if graph == 'complete' else 3.9}",
        "k_cm = 1.0",
        "",
        "[law.b]",
        f"gamma = {0.2 if graph == 'complete' else 0.5}",
        "",
    ]
    for i in range(n):
        p = positions[i]
        lines += [
            "[[vehicle]]",
            f"id = {i + 1}",
            f"system_id = {i % 254 + 1}",
            f'connection = "udpin:127.0.0.1:{port_base + i}"',
            'autopilot = "px4"',
            f"initial_pos_ned_m = [{p[0]:.3f}, {p[1]:.3f}, 0.0]",
            "",
        ]
    (directory / "swarm.toml").write_text("\n".join(lines))
    mission = directory / "mission.toml"
    mission.write_text(
        'name = "bench"\nswarm = "swarm.toml"\n\n[[step]]\nkind = "form"\n'
        "duration_s = 600.0\ncentroid_m = [0.0, 0.0]\n"
    )
    return mission, positions


def start_sim(
    n: int, remote_base: int, bind_base: int, positions: list, err: object, burst: bool = False
) -> object:
    """``python -m vehiclesim`` for ``n`` PX4-like vehicles; returns once it printed ready.

    A daemon thread drains its stdout (so the pipe never fills) and flags the ready line.
    """
    cmd = [
        sys.executable,
        "-m",
        "vehiclesim",
        "--count",
        str(n),
        "--autopilot",
        "px4",
        "--sysid-base",
        "1",
        "--remote-port-base",
        str(remote_base),
        "--bind-port-base",
        str(bind_base),
        "--positions",
        json.dumps(positions),
        "--quiet",
    ]
    for p in SIM_PARAMS:
        cmd += ["--param", p]
    if burst:
        cmd.append("--burst-telemetry")
    sim = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=err, text=True)
    ready = threading.Event()

    def drain() -> None:
        assert sim.stdout is not None
        for line in sim.stdout:
            if "vehiclesim ready" in line:
                ready.set()

    threading.Thread(target=drain, daemon=True).start()
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline and sim.poll() is None:
        if ready.wait(0.1):
            return sim
    code = sim.poll()
    stop_sim(sim)
    raise RuntimeError(f"vehiclesim did not start (exit {code})")


def stop_sim(sim: object) -> None:
    p: subprocess.Popen[str] = sim  # type: ignore[assignment]
    if p.poll() is None:
        p.terminate()
        try:
            p.wait(5.0)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5.0)


async def _bring_up_flying(sup: object, run: asyncio.Task[None], timeout_s: float) -> None:
    """Wait for the mission clock (arm, take off: the supervisor's own steps)."""
    t_start = time.monotonic()
    while sup.mission_t0_s is None:  # type: ignore[attr-defined]
        if run.done():
            run.result()  # raises the bring-up error
            raise RuntimeError("supervisor ended before the mission clock started")
        if time.monotonic() - t_start > timeout_s:
            raise RuntimeError(f"bring-up took over {timeout_s:.0f} s")
        await asyncio.sleep(0.05)


async def _bring_up_parked(sup: object, run: asyncio.Task[None], n: int, timeout_s: float) -> None:
    """Wait until every vehicle is connected with position and attitude, then start every agent
    (``Supervisor.start_agent``: no arming, no take-off) and the mission clock."""
    t_start = time.monotonic()

    def ready() -> bool:
        aps = sup.autopilots  # type: ignore[attr-defined]
        return len(aps) == n and all(
            ap.link.state.has_position and ap.link.state.has_attitude for ap in aps.values()
        )

    while not ready():
        if run.done():
            run.result()
            raise RuntimeError("supervisor ended before every vehicle connected")
        if time.monotonic() - t_start > timeout_s:
            have = len(sup.autopilots)  # type: ignore[attr-defined]
            raise RuntimeError(f"bring-up took over {timeout_s:.0f} s ({have}/{n} connected)")
        await asyncio.sleep(0.05)
    for index in sorted(sup.autopilots):  # type: ignore[attr-defined]
        sup.start_agent(index)  # type: ignore[attr-defined]
    sup.start_mission_clock()  # type: ignore[attr-defined]


async def _measure(
    sup: object,
    res: RunResult,
    sim_pid: int,
    bringup_timeout_s: float,
    measure_s: float,
    profiler: cProfile.Profile | None = None,
) -> None:
    """Bring ``sup`` up (flying or parked); measure one window; then stop (and land)."""
    run = asyncio.get_running_loop().create_task(sup.run())  # type: ignore[attr-defined]
    t_start = time.monotonic()
    try:
        if res.parked:
            await _bring_up_parked(sup, run, res.n, bringup_timeout_s)
        else:
            await _bring_up_flying(sup, run, bringup_timeout_s)
        res.bringup_s = time.monotonic() - t_start
        await asyncio.sleep(WARM_S)
        if run.done():
            run.result()
            raise RuntimeError("supervisor ended during the warm-up")
        agents = list(sup.agents.values())  # type: ignore[attr-defined]
        links = [ap.link for ap in sup.autopilots.values()]  # type: ignore[attr-defined]
        for a in agents:
            a.stats.latency_s.clear()
            a.stats.lateness_s.clear()
        ticks0 = sum(a.stats.cycles + a.stats.skipped_no_state for a in agents)
        stale0 = sum(a.stats.stale_neighbour for a in agents)
        missed0 = sup.agent_group.missed  # type: ignore[attr-defined]
        group = sup.agent_group  # type: ignore[attr-defined]
        ev0, tm0 = group.event_steps, group.timer_steps
        att0 = [lk.message_counts().get("ATTITUDE", 0) for lk in links]
        ids = list(sup.ids)  # type: ignore[attr-defined]
        sample = ids[:: max(1, math.ceil(len(ids) / AGE_SAMPLE))]
        seen: dict[str, int] = {}
        ages: list[float] = []
        w0, p0, l0 = time.monotonic(), time.process_time(), time.thread_time()
        res.window_t0_s = w0
        s0, q0 = _proc_cpu_s(sim_pid), _runq_wait_s()
        if profiler is not None:
            profiler.enable()
        end = w0 + measure_s
        get = sup.states.get  # type: ignore[attr-defined]
        while time.monotonic() < end:
            await asyncio.sleep(1.0 / RATE_HZ)
            for vid in sample:
                e = get(vid)
                if e is not None and seen.get(vid) != e.value.seq:
                    seen[vid] = e.value.seq
                    ages.append(e.received_s - e.value.stamp_s)
        if profiler is not None:
            profiler.disable()
        wall = time.monotonic() - w0
        res.runq_wait = (_runq_wait_s() - q0) / wall
        res.load_avg = os.getloadavg()[0]
        res.lost = len(sup.lost)  # type: ignore[attr-defined]
        res.cpu_process = (time.process_time() - p0) / wall
        res.cpu_loop = (time.thread_time() - l0) / wall
        res.cpu_sim = (_proc_cpu_s(sim_pid) - s0) / wall
        res.window_s = wall
        res.cycles = sum(a.stats.cycles + a.stats.skipped_no_state for a in agents) - ticks0
        res.expected_cycles = RATE_HZ * wall * res.n
        res.stale = sum(a.stats.stale_neighbour for a in agents) - stale0
        res.group_missed = sup.agent_group.missed - missed0  # type: ignore[attr-defined]
        res.event_steps, res.timer_steps = group.event_steps - ev0, group.timer_steps - tm0
        rates = [
            (lk.message_counts().get("ATTITUDE", 0) - c0) / wall
            for lk, c0 in zip(links, att0, strict=True)
        ]
        res.att_rate_min_hz = min(rates) if rates else math.nan
        res.att_rate_med_hz = statistics.median(rates) if rates else math.nan
        res.latency_s = [x for a in agents for x in a.stats.latency_s]
        res.lateness_s = [x for a in agents for x in a.stats.lateness_s]
        res.age_s = ages
        if run.done():  # the figures stand, but say the supervisor did not survive the window
            with contextlib.suppress(asyncio.CancelledError):
                exc = run.exception()
                res.run_error = _describe(exc) if exc else "supervisor returned in the window"
        res.ok = True
    finally:
        sup.stop()  # type: ignore[attr-defined]
        try:
            await asyncio.wait_for(asyncio.shield(run), 30.0 + 0.02 * res.n)
        except Exception as exc:  # the figures are taken; report a bad landing, go on
            if res.ok and not isinstance(exc, asyncio.CancelledError) and not res.run_error:
                res.error = f"teardown: {_describe(exc)}"


_PROBE = textwrap.dedent(
    """
    import json, math, sys, time
    from coordinator.bus.codec import VehicleStateMsg, decode_as
    from coordinator.bus.keys import SwarmKeys
    from coordinator.bus.zconfig import open_session
    loopback, endpoint, swarm, n, sample = sys.argv[1:6]
    n, sample = int(n), int(sample)
    samples = []
    session = open_session(loopback, listen=[], connect=[endpoint])
    keys = SwarmKeys(swarm)

    def on_sample(s):
        t = time.monotonic()
        try:
            msg = decode_as(s.payload.to_bytes(), VehicleStateMsg)
        except Exception:
            return
        samples.append((t, t - msg.stamp_s))

    step = max(1, math.ceil(n / sample))
    subs = [session.declare_subscriber(keys.state(str(i + 1)), on_sample)
            for i in range(0, n, step)]
    print("ready", flush=True)
    sys.stdin.read()  # until the bench closes our stdin
    for sub in subs:
        sub.undeclare()
    got = list(samples)
    session.close()
    print(json.dumps(got), flush=True)
    """
)


class _ZenohAgeProbe:
    """A Zenoh session in its own process (as another host's agent would be), subscribed to at
    most ``ZENOH_SAMPLE`` vehicles' state keys (module docstring): records ``(t_rx, t_rx -
    stamp_s)`` in Zenoh's callback thread (``time.monotonic`` is the system's CLOCK_MONOTONIC,
    the same in both processes). In its own process its callbacks neither wait for the
    coordinator's GIL nor take it from the loop (an in-process second session did both: its
    ages included the loop's GIL holds, and 100 subscriptions cost the loop a fifth of a core)."""

    def __init__(self, endpoint: str, swarm: str, n: int) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-c", _PROBE, str(LOOPBACK), endpoint, swarm, str(n),
             str(ZENOH_SAMPLE)],
            cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert self.proc.stdout is not None
        ready, _, _ = select.select([self.proc.stdout], [], [], 30.0)
        line = self.proc.stdout.readline() if ready else ""
        if line.strip() != "ready":
            self.proc.kill()
            self.proc.wait()
            raise RuntimeError(f"Zenoh age probe did not start within 30 s: {line!r}")

    def close(self) -> list[tuple[float, float]]:
        try:
            out, _ = self.proc.communicate("", timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return []
        try:
            return [tuple(x) for x in json.loads(out.strip().splitlines()[-1])]  # type: ignore[misc]
        except (ValueError, IndexError):
            return []


def _describe(exc: BaseException) -> str:
    """One line for an error, unwrapping (nested) exception groups to their first leaf."""
    while isinstance(exc, BaseExceptionGroup) and exc.exceptions:
        exc = exc.exceptions[0]
    text = str(exc).splitlines()[0] if str(exc) else ""
    return f"{type(exc).__name__}: {text}"


def run_swarm(
    n: int, parked: bool = False, profiler: cProfile.Profile | None = None, burst: bool = False
) -> RunResult:
    """Bring up ``n`` simulated vehicles and the coordinator; measure one window (see module);
    ``burst``: vehiclesim's ``--burst-telemetry``."""
    from coordinator.bus.session import open_bus
    from coordinator.commands import swarmrun
    from coordinator.mission import file as mission_file

    graph = "complete" if n <= 10 else "cycle"
    res = RunResult(n, parked=parked, burst=burst, graph=graph)
    measure_s = MEASURE_LARGE_S if n >= LARGE_N else MEASURE_S
    with tempfile.TemporaryDirectory(prefix="formup-bench-") as tmp:
        d = Path(tmp)
        err_path = d / "vehiclesim.err"
        bus = None
        sim = None
        probe = None
        with open(err_path, "w") as err:
            try:
                _raise_nofile(2 * n + 256)
                ports = _free_udp_block(2 * n)
                remote_base, bind_base = ports, ports + n
                mission_path, positions = write_swarm(d, n, remote_base, graph)
                mission = mission_file.load_mission(mission_path)  # before the simulator: fail fast
                sim = start_sim(n, remote_base, bind_base, positions, err, burst)
                endpoint = f"tcp/127.0.0.1:{_free_tcp_port()}"
                bus = open_bus(LOOPBACK, mission.swarm.name, listen=[endpoint], connect=[])
                probe = _ZenohAgeProbe(endpoint, mission.swarm.name, n)
                if parked:  # no steps, no take-off: the bench starts the agents on the ground
                    sup = swarmrun.build_supervisor(
                        mission.swarm, None, None, bus, auto_takeoff=False
                    )
                else:
                    sup = swarmrun.build_supervisor(mission.swarm, mission, None, bus)
                lines: list[str] = []
                sup.say = lines.append
                timeout_s = 20.0 + (0.03 if parked else 0.1) * n
                with _quiet_logs():
                    asyncio.run(
                        _measure(sup, res, sim.pid, timeout_s, measure_s, profiler)  # type: ignore[attr-defined]
                    )
            except Exception as exc:
                res.error = _describe(exc)
            finally:
                if probe is not None:
                    t0, t1 = res.window_t0_s, res.window_t0_s + res.window_s
                    res.zenoh_age_s = [a for t, a in probe.close() if t0 <= t <= t1]
                if bus is not None:
                    with contextlib.suppress(Exception):
                        bus.close()
                if sim is not None:
                    stop_sim(sim)
        if not res.ok and sim is not None:
            tail = err_path.read_text().strip().splitlines()[-3:]
            if tail:
                res.error += " | vehiclesim: " + " / ".join(tail)
    return res


# ---------------------------------------------------------------------------------------------
# report


def _ms(x: float) -> str:
    return f"{x * 1e3:6.2f}" if math.isfinite(x) else "   nan"


def _row(r: RunResult) -> str:
    if not r.ok:
        return f"{r.n:5d}  {r.mode:6s}  {r.graph:8s}  FAILED: {r.error}"
    note = f"  [{r.run_error}]" if r.run_error else ""
    note += f"  [{r.error}]" if r.error else ""
    return (
        f"{r.n:5d}  {r.mode:6s}  {r.graph:8s} {_ms(_pct(r.latency_s, 50))} "
        f"{_ms(_pct(r.latency_s, 99))}  "
        f"{r.event_frac * 100:5.1f}  {_ms(_pct(r.zenoh_age_s, 50))} "
        f"{_ms(_pct(r.zenoh_age_s, 99))} {_ms(_pct(r.age_s, 99))}  "
        f"{r.cpu_loop * 100:5.1f} {r.cpu_process * 100:6.1f} {r.loop_per_cycle_us:7.1f}  "
        f"{r.missed_frac * 100:6.2f} {r.runq_wait * 100:5.1f}  {r.cpu_sim * 100:5.1f} "
        f"{r.att_rate_min_hz:5.1f}  {r.window_s:4.1f} "
        f"{r.bringup_s:5.1f}  {'yes' if r.held else 'no':3s}  {r.limiter()}{note}"
    )


HEADER = (
    "    N  mode    graph     lat p50 lat p99   ev%  zen p50 zen p99  hand99  loop%  proc% "
    "us/cyc  miss %  wait%  sim%  attHz  win s  up s  held limit\n"
    "                             (ms)    (ms)           (ms)    (ms)    (ms)"
)


def print_baseline(b: Baseline) -> None:
    print("baseline per vehicle-cycle (this run, median us):")
    print(
        f"  MAVLink decode ATTITUDE + LOCAL_POSITION_NED + encode SET_ATTITUDE_TARGET: "
        f"pymavlink {b.mav_pymavlink_us:6.1f} us, link fast codec {b.mav_fast_us:6.1f} us"
    )
    print(f"  law step (kernel.run, 1 follower, 2 neighbours, outer loop): {b.law_us:6.1f} us")
    print(
        f"  the same with the disturbance observer (px4 law A, k_obs > 0): {b.law_obs_us:6.1f} us"
        f" = {b.law_obs_us / b.law_us:4.2f} x"
    )
    print(f"  bus encode VehicleStateMsg + SetpointMsg:               {b.bus_us:6.1f} us")
    print(
        f"  Agent.step (follower, 2 neighbours, encodes its 2 messages): {b.agent_us:6.1f} us "
        f"= {b.agent_us / (b.law_us + b.bus_us):4.2f} x (law + bus)"
    )
    print(f"  Agent.step (leader of 100, centroid of 99 states):           {b.leader_us:6.1f} us")
    print(
        f"  sum (fast codec + law + bus) {b.total_us:6.1f} us -> at most "
        f"{1e6 / (RATE_HZ * b.total_us):5.0f} vehicles per core at {RATE_HZ:.0f} Hz"
    )


def _largest(results: list[RunResult]) -> RunResult | None:
    held = [r for r in results if r.held]
    return max(held, key=lambda r: (r.n, not r.parked)) if held else None


def main() -> None:
    nofile = _raise_nofile(0)
    print(
        f"machine: {os.cpu_count()} cores; vehiclesim in its own process shares them; "
        f"window {MEASURE_S:.0f} s ({MEASURE_LARGE_S:.0f} s from {LARGE_N} vehicles) after "
        f"{WARM_S:.0f} s of mission clock; RLIMIT_NOFILE {nofile}"
    )
    print(
        "modes: flying = armed, airborne, the mission's form step; parked = disarmed on the "
        "ground, agents started by Supervisor.start_agent: the same coordinator loop (law, "
        "attitude targets at 50 Hz, Zenoh), but the simulator's idle vehicles cost far less "
        "than its flight physics (which cannot carry 1000 vehicles on this machine)"
    )
    base = measure_baseline()
    print_baseline(base)
    results: list[RunResult] = []
    print(HEADER, flush=True)

    def do(n: int, parked: bool, burst: bool = False) -> RunResult:
        r = run_swarm(n, parked, burst=burst)
        if r.ok and not r.held and r.runq_wait >= CONTENDED:
            print(_row(r) + "  <- contended, measured again", flush=True)
            r = run_swarm(n, parked, burst=burst)
        results.append(r)
        print(_row(r), flush=True)
        return r

    flying = {n: do(n, False) for n in FLYING}
    burst = do(BURST_N, False, burst=True)
    parked = {100: do(100, True)}
    stop_note = ""
    if parked[100].held:
        last_held = 100
        for n in PARKED_GROW:
            r = do(n, True)
            parked[n] = r
            if not r.held:
                stop_note = f"stopped at parked {n}: {r.limiter()}" + (
                    f" ({r.error})" if not r.ok else ""
                )
                mid = (last_held + n) // 2  # one step back between the last that held and this
                if r.ok and n - last_held >= 100:
                    rm = do(mid, True)
                    parked[mid] = rm
                    stop_note += f"; parked {mid} {'held' if rm.held else 'did not hold'}"
                break
            last_held = n
        else:
            stop_note = f"parked {PARKED_GROW[-1]} held: the largest size tried"
    else:  # bisect between the largest parked size that held and 100
        lo, hi = 1, 100
        stop_note = f"parked 100 did not hold: {parked[100].limiter()}"
        for _ in range(3):
            if hi - lo < 4:
                break
            mid = (lo + hi) // 2
            r = do(mid, True)
            parked[mid] = r
            if r.held:
                lo = mid
            else:
                hi = mid
    best = _largest(results)
    largest = best.n if best else 0
    print(
        f"largest swarm held at {RATE_HZ:.0f} Hz: {largest} vehicles"
        + (f" ({best.mode})" if best else "")
        + f"; {stop_note}"
    )
    for r in results:
        if r.ok and r.cycles:
            print(
                f"  {r.mode} N={r.n:4d}: loop thread {r.loop_per_cycle_us:6.1f} us per "
                f"vehicle-cycle = {r.loop_per_cycle_us / base.total_us:4.1f} x the baseline sum, "
                f"{r.loop_per_cycle_us / base.agent_us:4.1f} x Agent.step; {r.stale} stale-"
                f"neighbour cycles, {r.group_missed} group-missed periods, {r.lost} vehicles "
                f"reported lost, load avg {r.load_avg:.1f}"
            )
    f100, p100 = flying[100], parked[100]
    if f100.ok and p100.ok and f100.cycles and p100.cycles:
        print(
            f"parked / flying at N=100 (same run): loop CPU per vehicle-cycle "
            f"{p100.loop_per_cycle_us:.1f} / {f100.loop_per_cycle_us:.1f} us = "
            f"{p100.loop_per_cycle_us / f100.loop_per_cycle_us:.2f}; process CPU "
            f"{p100.cpu_per_cycle_us / f100.cpu_per_cycle_us:.2f}; vehiclesim CPU "
            f"{p100.cpu_sim * 100:.0f} % / {f100.cpu_sim * 100:.0f} %"
        )
    fit = [r for r in results if r.ok and r.parked and r.missed_frac < 0.05 and r.sim_kept_up]
    if len(fit) >= 2:
        slope, icpt = np.polyfit([r.n for r in fit], [r.cpu_loop for r in fit], 1)
        if slope > 0:
            print(
                f"loop-thread CPU (parked) ~ {icpt * 100:.1f} % + N x {slope * 100:.3f} % (fit "
                f"over N = {', '.join(str(r.n) for r in fit)}: {slope / RATE_HZ * 1e6:.0f} us per "
                f"vehicle-cycle) -> about {(0.95 - icpt) / slope:.0f} vehicles at 95 % of one "
                "core, if nothing else ran on it"
            )
    lat99 = _pct(f100.latency_s, 99)
    burst99 = _pct(burst.latency_s, 99)
    note100 = "" if f100.held else ", and 100 flying vehicles did not hold 50 Hz"
    aged = [r for r in results if r.held and r.zenoh_age_s]
    print("aims (issue #4):")
    print(
        f"  1000 vehicles at 50 Hz on one core, law + Zenoh: "
        f"{'met' if largest >= 1000 else 'NOT met'} (largest held: {largest}"
        + (f" {best.mode}" if best else "")
        + (f"; {stop_note}" if largest < 1000 else "")
        + ")"
    )
    print(
        f"  loop latency p99 < 2 ms at 100 flying vehicles: "
        f"{'met' if lat99 < 2e-3 else 'NOT met'} ({lat99 * 1e3:.2f} ms{note100}; "
        f"{burst99 * 1e3:.2f} ms with vehiclesim's bursts; each agent's cycle runs on its "
        "telemetry's arrival, coordinator.runtime.batch)"
    )
    met = [r for r in aged if _pct(r.zenoh_age_s, 99) < 5e-3]
    over = [r for r in aged if _pct(r.zenoh_age_s, 99) >= 5e-3]

    def sizes(rs: list[RunResult]) -> str:
        return ", ".join(f"{r.mode} {r.n} ({_pct(r.zenoh_age_s, 99) * 1e3:.2f} ms)" for r in rs)

    print(
        "  Zenoh state age p99 < 5 ms (sample time to a subscriber in another process), sizes "
        f"that held: met at {sizes(met) or 'none'}"
        + (f"; NOT met at {sizes(over)}" if over else "")
    )


def profile(n: int = 50, top: int = 30, parked: bool = False) -> None:
    """cProfile of the loop thread over one measured window at ``n`` vehicles (by own time)."""
    import pstats

    prof = cProfile.Profile()
    r = run_swarm(n, parked, prof)
    print(_row(r))
    pstats.Stats(prof).sort_stats("tottime").print_stats(top)
    pstats.Stats(prof).sort_stats("cumulative").print_stats(top)


if __name__ == "__main__":
    main()
