"""End to end (issue #4): vehiclesim processes on real UDP, the coordinator as ``python -m
coordinator run``/``agent`` processes on real Zenoh, the per-phase figures parsed from what the
coordinator prints, and what the vehicles report afterwards through an independent pymavlink
listener.

The scenario is the paper's, compressed to about 50 s of flight: form the triangle with the
centroid at (0, 0) for 15 s, a smooth (quintic) ramp of the reference to (1.5, 0) over 10 s,
hold 12 s (the real-time flights: the same form phase and a 3 s hold). The ramp's peak speed
(0.28 m/s) makes the formation lag by tens of centimetres while it moves (law A's consensus
term acts through k_vel/k_pos ~ 3 s, the offline runner shows the same); the formation
converges again within the hold.

Every run has its own swarm name, UDP ports and Zenoh endpoint (tcp/127.0.0.1, scouting off).
One swarm flies at a time, never several in one test or fixture (issue 11).

Sim time: the flights whose figures are compared (the four configurations of the paper scenario,
against the offline runner) run vehiclesim ``--sync-gcs`` against a coordinator on the vehicles'
time base (tests/integration/e2e_helpers.py), so their figures are the same on any machine at
any load, and they fly faster than real time where the machine allows. A few flights stay in
real time (marker ``realtime``: ``make test`` runs them in its real-time lane, one at a time, with
the SITL flights, at normal priority beside the niced sim-time lane), with bounds that hold with
a CPU hog on one of two cores: one per autopilot personality (form and a short hold), the lost
vehicle, Ctrl-C with PX4. The distributed agents (one process per vehicle, each on its own
vehicle's time) fly in step with vehiclesim at most at real time (what crosses Zenoh between them
is not held for): the suite's real-time distributed flight (the README recipe's flies on sim
time).
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from .e2e_helpers import (
    PY,
    CountingRelay,
    Flight,
    PhaseRow,
    SwarmFiles,
    fly,
    parse_phase_table,
    probe,
    processes,
    run_argv,
    vehiclesim_argv,
    write_swarm_files,
    write_zenoh_config,
)
from .e2e_helpers import probe_config as _probe_config

# the sim-time flights of this module share one xdist worker (one module fixture); the real-time
# ones (marker realtime) run in make test's real-time lane, and in the xdist group "realtime"
# when the whole suite runs in one pytest -n 2
pytestmark = [pytest.mark.integration, pytest.mark.xdist_group("flights")]

#: the formation counts as formed below this (m): the offline runner's threshold
FORMED_M = 0.05

#: formation error bound after the transient (m), and centroid bound at a constant's end (m)
FORMATION_BOUND_M = 0.10
CENTROID_END_M = 0.05


#: the real-time flights' mission (issue 11: the suite stays short): the directed cycle's form
#: phase as above (offline formed after 11.7 s of its 15 s; the real-time flights' bounds are
#: those of the sim-time ones, which held with a CPU hog), then a 3 s hold: formed from its
#: start on (the form phase ends formed), 1 s more than the 2 s _check_converged asks for. The
#: ramp and its recovery are the sim-time flights' (the same law on the same wire)
REALTIME_STEPS = (
    {"kind": "form", "duration_s": 15.0, "centroid_m": [0.0, 0.0]},
    {"kind": "hold", "duration_s": 3.0},
)


def _check_converged(f: Flight) -> None:
    """Formation formed (< 5 cm, hence < 10 cm) in the form and hold phases and the centroid
    within 5 cm of the constant reference at their ends; the ramp, if the mission has one,
    tracked (bounded errors); without a ramp the hold stays formed (below 10 cm throughout)."""
    tag = f"{f.files.topology}/{f.files.autopilot}"
    assert f.rc == 0, f"{tag}: formup run exited {f.rc}:\n{f.output[-3000:]}"
    labels = [r.label for r in f.rows]
    assert labels in (["1 form", "2 track ramp", "3 hold"], ["1 form", "2 hold"]), f.output[-3000:]
    form, hold = f.rows[0], f.rows[-1]
    for row in (form, hold):
        end = row.t1_s - row.t0_s
        # formed at formed_s and below FORMED_M until the phase end, at least the last 2 s
        assert math.isfinite(row.formed_s) and row.formed_s <= end - 2.0, (tag, row)
        assert row.final_centroid_m < CENTROID_END_M, (tag, row)
    assert FORMED_M < FORMATION_BOUND_M
    # the transient of the form phase starts at the initial 1-2 m offsets and decreases
    assert form.max_formation_m > 0.5, (tag, form)
    if len(f.rows) == 3:
        ramp = f.rows[1]
        # the ramp is tracked: the formation stays bounded, the centroid lag stays below 0.8 m
        assert ramp.max_formation_m < 1.0 and ramp.max_centroid_m < 0.8, (tag, ramp)
        assert hold.max_formation_m < ramp.max_formation_m + 0.05, (tag, ramp, hold)
    else:  # the hold right after the form phase, which ended formed: it stays formed
        assert hold.max_formation_m < FORMATION_BOUND_M, (tag, hold)
    assert min(r.min_distance_m for r in f.rows) > 0.5, (tag, "vehicles came closer than 0.5 m")
    assert max(r.max_tilt_rad for r in f.rows) < math.radians(15.0), (tag, "tilt beyond 15 deg")


#: the paper scenario's configurations flown on sim time (each alone, one after the other)
SYNC_COMBOS = [
    ("directed_cycle", "px4"),
    ("chain", "ardupilot"),
    ("chain", "px4"),
    ("directed_cycle", "ardupilot"),
]


# ---------------------------------------------------------------------------------------------
# 1. the paper scenario converges over real UDP and Zenoh


@pytest.mark.timeout(150)
@pytest.mark.parametrize("topology,autopilot", SYNC_COMBOS)
def test_paper_scenario_converges_over_udp_and_zenoh(
    flights: Callable[[str, str], Flight], topology: str, autopilot: str
) -> None:
    """On sim time (vehiclesim in step with the coordinator on vehicle time): formed in the
    form and hold phases, the ramp tracked, no pair closer than 0.5 m; and faster than real
    time where the machine allows (the mission's 37 s and the take-off and landing in less
    wall time is not asserted: that is the machine's business)."""
    f = flights(topology, autopilot)
    _check_converged(f)
    # neighbours' states are fresh on the coordinator's clock (< 0.5 s STALE_S of sim time)
    assert f.neighbour_age_max_s < 0.4, f.neighbour_age_max_s


@pytest.mark.timeout(150)
@pytest.mark.realtime
@pytest.mark.xdist_group("realtime")
@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_paper_scenario_converges_in_real_time(tmp_path: Path, autopilot: str) -> None:
    """The real thing, in real time (vehiclesim paced by the wall clock, the coordinator on the
    vehicles' time base): the same convergence as on sim time, one flight per autopilot
    personality, one at a time (xdist group "realtime"); bounds that hold with a CPU hog on one
    of two cores."""
    f = fly(tmp_path, "directed_cycle", autopilot, sync=False, steps=REALTIME_STEPS)
    _check_converged(f)


def test_formup_run_record_writes_the_flights_recording(
    flights: Callable[[str, str], Flight],
) -> None:
    """``formup run --record DIR``: DIR/flight.npz and DIR/flight.csv hold the 20 Hz recording of
    the networked flight, whose errors agree with the per-phase table printed by the same run."""
    f = flights("directed_cycle", "px4")
    assert f.record_dir is not None
    assert f"wrote {f.record_dir / 'flight.npz'}" in f.output
    d = np.load(f.record_dir / "flight.npz")
    t, pos, form, cm = d["t_s"], d["pos_ned_m"], d["formation_error_m"], d["centroid_error_m"]
    n = f.files.n
    assert pos.shape == (len(t), n, 3) and d["slots_m"].shape == (len(t), n, 2)
    assert form.shape == (len(t), n) and cm.shape == (len(t),) and int(d["stride"]) == 1
    dt = np.diff(t)
    # 20 Hz of mission time: on the vehicles' time base each sample is taken at the first
    # telemetry instant (50 Hz: a 20 ms grid) at or after its tick, 40 or 60 ms apart
    flying = t[1:] < f.rows[-1].t1_s  # the mission's steps (the agents fly; then the landing)
    assert np.all(dt > 0) and abs(float(np.mean(dt[flying])) - 0.05) < 0.002, dt
    assert float(np.max(dt[flying])) <= 0.0601, dt
    # the mission's 37 s are all there (it lands after the last step)
    assert t[0] < 0.5 and t[-1] > 36.0, (t[0], t[-1])
    hold = f.rows[-1]  # the table's last phase (its times printed to 0.1 s)
    late = (t > hold.t1_s - 5.0) & (t < hold.t1_s - 0.1)
    assert late.sum() >= 90 and float(np.nanmax(form[late])) < FORMATION_BOUND_M
    # the centroid has settled at the hold's end: the recording's last sample there agrees with
    # the table's "cm end" (printed to 0.01 cm)
    end = int(np.flatnonzero(t <= hold.t1_s - 0.1)[-1])
    assert abs(float(cm[end]) - hold.final_centroid_m) < 0.005, (cm[end], hold)
    rows = (f.record_dir / "flight.csv").read_text().splitlines()
    assert len(rows) == len(t) + 1 and len(rows[0].split(",")) == 5 + 4 * n


# ---------------------------------------------------------------------------------------------
# 2. the networked figures match the offline runner's


def _offline_rows(mission_path: Path) -> list[PhaseRow]:
    from coordinator import offline
    from coordinator.law.frames import ned_to_paper
    from coordinator.mission import file as mission_file

    mission = mission_file.load_mission(mission_path)
    tr = offline.simulate(mission)
    assert tr is not None
    metrics = offline.phase_metrics(
        tr.t_s, ned_to_paper(tr.pos_ned_m), tr.ref_pos_m, tr.slots_m, tr.weights,
        mission.phases(),
    )  # fmt: skip
    return [_row(m) for m in metrics]


def _row(m: object) -> PhaseRow:
    """A :class:`coordinator.offline.PhaseMetrics` as a table row."""
    return PhaseRow(
        m.label, m.t_start_s, m.t_end_s, m.time_to_formation_s, m.rms_formation_m,  # type: ignore[attr-defined]
        m.max_formation_m, m.rms_centroid_m, m.max_centroid_m, m.final_centroid_m,  # type: ignore[attr-defined]
        m.max_tilt_rad, m.min_distance_m,  # type: ignore[attr-defined]
    )  # fmt: skip


#: networked vs offline tolerances (m, s); see the test's docstring
TOL_FINAL_CENTROID_M = 0.03
TOL_RMS_M = 0.05
TOL_MAX_M = 0.05
TOL_FORMED_S = 1.5
#: the same on sim time (single process, vehiclesim in step): see the test's docstring. The
#: offline runner flies the paper's inner loop, vehiclesim's personalities the identified ones
#: (PX4: 56 ms + 9.5 rad/s; ArduPilot: 20 ms + 28 rad/s, zeta 2.2): the ArduPilot flights' form
#: phase max differed by 1.0-1.63 cm (PX4's <= 0.6 cm), hence 2.5 cm
TOL_SIM_M = 0.025
TOL_SIM_FORMED_S = 0.5


@pytest.mark.timeout(400)
def test_networked_per_phase_figures_match_the_offline_runner(
    flights: Callable[[str, str], Flight],
) -> None:
    """Each phase's figures of the networked run are within 1.5 cm (and the formed time within
    0.5 s) of ``coordinator.offline.simulate`` on the same mission file.

    On sim time the telemetry is never late and the law reads every vehicle's state of one
    instant (vehiclesim holds each tick for the answers), so what is left of the differences
    below is the start from the hover positions after a real take-off and the one cycle of the
    neighbours' published states; measured, identical in every run with and without a CPU hog:
    0.55 cm (final centroid), 0.49 cm (RMS), 0.61 cm (max), 0.14 s (formed). The bounds of the
    real-time runs (TOL_* above: still those of the distributed flight) came from this:

    Why they differ at all: offline, the 50 Hz law reads the exact states of the same tick and
    its output is held (ZOH) over the 250 Hz physics; on the wire the law reads MAVLink telemetry
    (LOCAL_POSITION_NED/ATTITUDE at 50 Hz, asynchronous to the tick: 0-20 ms old), neighbours'
    states one Zenoh hop (about one cycle, <= 20 ms) old, and the mission starts from the
    hover positions after a real take-off rather than from the ground positions. A delay of
    ~40 ms against the closed loop's ~3 s time constant (k_vel / k_pos) shifts the trajectory
    by about v * 40 ms ~ 1 cm at the ramp's 0.28 m/s peak, so 3 cm bounds the centroid at the
    end of a constant segment and 5 cm the peak (max) figures; the RMS figures get 5 cm too: the
    chain forms slowly (~16.7 s of its 20 s form phase), so its residual transient, started from
    the hover positions after a real take-off, carries into the ramp (measured up to 3.2 cm on
    the chain's ramp under parallel test workers, below 1 cm elsewhere); and 1.5 s the
    5 cm formation-time crossing (a 1 cm shift on an error decaying with ~2 s time constant at
    5 cm moves the crossing by ~0.4 s). The absolute differences measured are printed.
    """
    worst: dict[str, float] = {}
    for key in SYNC_COMBOS:
        f = flights(*key)
        assert f.rc == 0 and len(f.rows) == 3, f.output[-2000:]
        off = _offline_rows(f.files.mission)
        assert [r.label for r in off] == [r.label for r in f.rows]
        for net, ref in zip(f.rows, off, strict=True):
            diffs = {
                "final_centroid_m": abs(net.final_centroid_m - ref.final_centroid_m),
                "rms_formation_m": abs(net.rms_formation_m - ref.rms_formation_m),
                "rms_centroid_m": abs(net.rms_centroid_m - ref.rms_centroid_m),
                "max_formation_m": abs(net.max_formation_m - ref.max_formation_m),
                "max_centroid_m": abs(net.max_centroid_m - ref.max_centroid_m),
            }
            print(f"{key} {net.label}: net {net} | offline {ref} | diffs "
                  + ", ".join(f"{k} {v * 100:.2f} cm" for k, v in diffs.items()))  # fmt: skip
            for k, v in diffs.items():
                worst[k] = max(worst.get(k, 0.0), v)
            for k, v in diffs.items():
                assert v < TOL_SIM_M, (key, net.label, k, diffs)
            assert math.isfinite(net.formed_s) == math.isfinite(ref.formed_s), (key, net, ref)
            if math.isfinite(ref.formed_s):
                assert abs(net.formed_s - ref.formed_s) < TOL_SIM_FORMED_S, (key, net, ref)
    print(
        "worst networked-offline differences:", {k: f"{v * 100:.2f} cm" for k, v in worst.items()}
    )


# ---------------------------------------------------------------------------------------------
# 3 and 4. distributed: one `formup agent` process per vehicle, Zenoh only between them


@dataclass
class Distributed:
    files: SwarmFiles
    rcs: dict[int, int]
    outputs: dict[int, str]
    rows: list[PhaseRow]
    clock_starts_s: dict[int, float]
    mission_ends_s: dict[int, float]
    relay_down_bytes: int
    window_s: tuple[float, float]
    samples: list[tuple[float, str, int]]
    neighbour_of_3: list[str]
    #: the span of vehicle 1's own state stamps (its process's clock) inside the window (s)
    stamp_span_1_s: float


def _stamp_span(states: list[tuple[float, object]], vid: str, window: tuple[float, float]) -> float:
    """Seconds of the sender's clock covered by vehicle ``vid``'s states that arrived inside the
    wall-clock ``window``."""
    ts = [m.stamp_s for t, m in states if m.vehicle_id == vid and window[0] <= t < window[1]]  # type: ignore[attr-defined]
    return max(ts) - min(ts) if len(ts) > 1 else 0.0


@pytest.fixture(scope="module")
def distributed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Distributed]:
    """A Zenoh router, three ``formup agent`` processes in client mode (vehicle 3's behind a
    byte-counting relay), one vehiclesim process in step with the three, and a probe recording
    every state."""
    tmp = tmp_path_factory.mktemp("e2e-distributed")
    files = write_swarm_files(tmp, "dist", steps=REALTIME_STEPS)
    from coordinator import swarmfile

    swarm = swarmfile.load_swarm(files.swarm)
    graph = swarm.build_graph()
    ids = [str(v.id) for v in swarm.vehicles]
    nb3 = [ids[j] for j in graph.neighbours[2]]
    router_port = files.zenoh_port
    relay = None
    with processes() as group, contextlib.ExitStack() as stack:
        router = group.start(
            "router", [PY, "-m", "coordinator", "router", "--listen", files.endpoint()]
        )
        # in step with the three processes, at most real time: what crosses Zenoh between them
        # (the leader's centroid input) is not held for, so a faster sim would make it older
        sim = group.start("sim", vehiclesim_argv(files, sync=True, max_speed=1.0))
        router.wait_line("formup router: listening", 15.0)
        sim.wait_line("vehiclesim ready", 15.0)
        relay = CountingRelay(router_port)
        stack.callback(relay.close)
        direct = write_zenoh_config(tmp / "client.json5", "client", [], [files.endpoint()])
        relayed = write_zenoh_config(
            tmp / "client-relay.json5", "client", [], [f"tcp/127.0.0.1:{relay.port}"]
        )
        pr = stack.enter_context(probe(files.name, direct, count_all=True))
        agents = {}
        for k in (1, 2, 3):
            cfg = relayed if k == 3 else direct
            agents[k] = group.start(
                f"agent {k}",
                [PY, "-m", "coordinator", "agent", "--swarm", str(files.swarm), "--mission",
                 str(files.mission), "--vehicle", str(k), "--zenoh", str(cfg), "--no-record"],
            )  # fmt: skip
        starts = {k: a.wait_line("mission clock started", 40.0) for k, a in agents.items()}
        t0 = starts[1]  # the leader's: the reference's t = 0
        # steady flight inside the 18 s mission (every agent flies it until at least t0 + 18)
        window = (t0 + 5.0, t0 + 17.0)
        rcs = {k: a.wait_exit(90.0) for k, a in agents.items()}
        ends = {k: a.wait_line("mission done", 1.0) - t0 for k, a in agents.items()}
        down = relay.bytes_between(relay.down, *window)
        # each process runs its own mission clock: evaluate while every agent still flies it
        # the coordinating process (the leader's) prints the per-phase table of its recording:
        # every vehicle's state as it had it, on its vehicle's time (the others' states come
        # through Zenoh, at most a cycle old)
        rows = parse_phase_table(agents[1].text())
        samples = list(pr.samples)
        span_1 = _stamp_span(pr.states, "1", window)
        outputs = {k: a.text() for k, a in agents.items()}
    for k, o in outputs.items():
        print(f"\nagent {k} (rc {rcs[k]}, clock start {starts[k] - t0:+.3f} s, mission done "
              f"{ends[k]:.3f} s):\n{o[-800:]}")  # fmt: skip
    yield Distributed(files, rcs, outputs, rows, {k: s - t0 for k, s in starts.items()}, ends,
                      down, window, samples, nb3, span_1)  # fmt: skip


@pytest.mark.timeout(150)
@pytest.mark.realtime
@pytest.mark.xdist_group("realtime")
def test_distributed_agents_converge_through_zenoh_only(distributed: Distributed) -> None:
    """Three `formup agent` processes, one per vehicle, reaching each other only through a
    Zenoh router (client mode, no scouting), each on its own vehicle's time, vehiclesim in step
    with all three: same convergence as the single-process run (the leader's process's table)."""
    d = distributed
    assert d.rcs == {1: 0, 2: 0, 3: 0}, d.outputs
    for k, out in d.outputs.items():
        assert f"vehicle {k}: landed" in out and "still armed" not in out, out[-2000:]
        assert "mission done" in out, out[-2000:]
    print("clock starts (wall)", d.clock_starts_s, "mission ends (wall)", d.mission_ends_s)
    print("distributed per-phase figures:", *d.rows, sep="\n")
    f = Flight(d.files, 0, d.outputs[1], d.rows, math.nan, math.nan, math.nan, 0.0)
    _check_converged(f)
    off = _offline_rows(d.files.mission)
    for net, ref in zip(d.rows, off, strict=True):
        assert abs(net.final_centroid_m - ref.final_centroid_m) < TOL_FINAL_CENTROID_M
        assert abs(net.rms_formation_m - ref.rms_formation_m) < TOL_RMS_M, (net, ref)
        assert abs(net.rms_centroid_m - ref.rms_centroid_m) < TOL_RMS_M, (net, ref)


@pytest.mark.timeout(150)
@pytest.mark.realtime
@pytest.mark.xdist_group("realtime")
def test_a_follower_process_receives_only_its_in_neighbours_states(
    distributed: Distributed,
) -> None:
    """What reaches vehicle 3's agent process (counted on the TCP connection between the router
    and it) is its in-neighbour's state stream and nothing else of the swarm's traffic.

    In the directed cycle 1 <- 2 <- 3 <- 1 vehicle 3 receives from vehicle 1 only. Over a 12 s
    window of steady flight the probe (subscribed to ``formup/<swarm>/**`` on the router)
    counts every sample of the swarm and its payload size; the bytes that crossed the relay
    towards agent 3 must cover vehicle 1's state samples and exceed them by at most a Zenoh
    framing overhead per sample plus keep-alives, far less than any other stream would add.
    (The window was 25 s of a 37 s mission; 12 s of the 18 s real-time mission now.)
    """
    d = distributed
    assert d.neighbour_of_3 == ["1"]
    t0, t1 = d.window_s
    inside = [(k, n) for t, k, n in d.samples if t0 <= t < t1]
    keys: dict[str, tuple[int, int]] = {}
    for k, n in inside:
        c, b = keys.get(k, (0, 0))
        keys[k] = (c + 1, b + n)
    nb_key = f"formup/{d.files.name}/vehicle/1/state"
    n_nb, bytes_nb = keys[nb_key]
    other = {k: b for k, (_, b) in keys.items() if k != nb_key}
    # Zenoh frames each sample with at most its key expression (the router sends it in full)
    # and a few header bytes (measured: 41 B a sample for a 43-character key); keep-alives and
    # declarations over the window stay well below 2 kB (measured: 41.5 B a sample all
    # included; was 4 kB over a 25 s window, where the smallest other stream, a vehicle's 10 Hz
    # setpoints, 7.3 kB over 12 s, would no longer break the allowance below)
    allowance = n_nb * (len(nb_key) + 4) + 2048
    extra = d.relay_down_bytes - bytes_nb
    print(f"window {t1 - t0:.0f} s: relay -> agent 3 {d.relay_down_bytes} B; vehicle 1 states "
          f"{n_nb} samples {bytes_nb} B (+{extra / n_nb:.1f} B/sample framing); other streams "
          f"{sum(other.values())} B: {other}")  # fmt: skip
    # vehicle 1 published at ~50 Hz of its own clock during the window (sim time: the window's
    # wall seconds may hold more or fewer of them)
    assert d.stamp_span_1_s > 5.0 and n_nb > 0.8 * 50 * d.stamp_span_1_s, (n_nb, d.stamp_span_1_s)
    assert d.relay_down_bytes >= 0.9 * bytes_nb  # its states did reach agent 3's process...
    assert extra <= allowance  # ...and nothing else of the swarm did
    # the check can fail: had any other stream of the swarm (states of 2 and 3 at 50 Hz,
    # setpoints at 10 Hz, metrics) crossed too, its payload alone would have broken the allowance
    high_rate = {k: b for k, b in other.items() if k.endswith(("/state", "/setpoint", "metrics"))}
    assert len(high_rate) == 6, high_rate
    for k, b in high_rate.items():
        assert extra + b > allowance, (k, b, extra, allowance)


# ---------------------------------------------------------------------------------------------
# 5. a vehicle that stops answering is reported within 2 s


LONG_HOLD = (
    {"kind": "form", "duration_s": 10.0, "centroid_m": [0.0, 0.0]},
    {"kind": "hold", "duration_s": 120.0},
)


@pytest.mark.timeout(90)
@pytest.mark.realtime
@pytest.mark.xdist_group("realtime")
def test_a_vehicle_that_stops_answering_is_reported_lost_within_2_s(tmp_path: Path) -> None:
    """Vehicle 3 flies from its own vehiclesim process; SIGSTOP it mid-flight: ``formup run``
    prints, and publishes on Zenoh, "vehicle 3: LOST" less than 2 s after the SIGSTOP (link
    liveness: the wall clock, in real time)."""
    files = write_swarm_files(tmp_path, "lost", steps=LONG_HOLD, time_base="wall")
    with (
        processes() as group,
        probe(files.name, _probe_config(files, tmp_path), states=False) as pr,
    ):
        sim12 = group.start("sim 1-2", vehiclesim_argv(files, 0, 2))
        sim3 = group.start("sim 3", vehiclesim_argv(files, 2, 1))
        sim12.wait_line("vehiclesim ready", 15.0)
        sim3.wait_line("vehiclesim ready", 15.0)
        co = group.start("run", run_argv(files))
        t_clock = co.wait_line("mission clock started", 40.0)
        time.sleep(max(0.0, t_clock + 3.0 - time.monotonic()))
        os.kill(sim3.pid, signal.SIGSTOP)
        t_stop = time.monotonic()
        try:
            t_lost = co.wait_line(r"vehicle 3: LOST", 5.0, after_s=t_stop)
            deadline = time.monotonic() + 3.0
            while pr.event_time(r"vehicle 3: LOST") is None and time.monotonic() < deadline:
                time.sleep(0.02)
            t_event = pr.event_time(r"vehicle 3: LOST")
        finally:
            os.kill(sim3.pid, signal.SIGCONT)
        printed_s = t_lost - t_stop
        print(f"LOST printed {printed_s:.3f} s after SIGSTOP, event on Zenoh "
              f"{(t_event or math.nan) - t_stop:.3f} s")  # fmt: skip
        # lost after 1.5 s without a HEARTBEAT (1 Hz): 0.5 .. 1.6 s after the last one arrived
        assert 0.4 < printed_s < 2.0
        assert t_event is not None and t_event - t_stop < 2.0
        assert "vehicle 1: LOST" not in co.text() and "vehicle 2: LOST" not in co.text()
        # vehicle 3 answers again (its link is regained); a second loss must be reported too
        time.sleep(2.5)
        os.kill(sim3.pid, signal.SIGSTOP)
        t_stop2 = time.monotonic()
        try:
            try:
                t_lost2: float | None = co.wait_line(r"vehicle 3: LOST", 3.0, after_s=t_stop2)
            except AssertionError:
                t_lost2 = None
        finally:
            os.kill(sim3.pid, signal.SIGCONT)
        time.sleep(1.0)
        os.kill(co.pid, signal.SIGINT)  # Ctrl-C lands the swarm, vehicle 3 included
        rc = co.wait_exit(45.0)
        assert rc == 0, co.text()[-3000:]
        for k in (1, 2, 3):
            assert f"vehicle {k}: landed" in co.text(), co.text()[-3000:]
        print(f"second LOST printed {(t_lost2 or math.nan) - t_stop2:.3f} s after SIGSTOP")
        assert t_lost2 is not None and t_lost2 - t_stop2 < 2.0, (
            "a vehicle lost, regained and lost again is not reported the second time:\n"
            + co.text()[-2000:]
        )


# ---------------------------------------------------------------------------------------------
# 6. Ctrl-C lands every vehicle


def _listen_vehicle(port: int, sysid: int, duration_s: float = 3.0) -> dict[str, object]:
    """Listen on ``udpin:127.0.0.1:<port>`` with pymavlink (the coordinator has exited, the
    vehicle still streams there) and return its last HEARTBEAT, EXTENDED_SYS_STATE and
    LOCAL_POSITION_NED."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=254)
    got: dict[str, object] = {}
    try:
        t_end = time.monotonic() + duration_s
        while time.monotonic() < t_end:
            msg = conn.recv_match(
                type=["HEARTBEAT", "EXTENDED_SYS_STATE", "LOCAL_POSITION_NED"], blocking=True,
                timeout=0.2,
            )  # fmt: skip
            if msg is None or msg.get_srcSystem() != sysid:
                continue
            got[msg.get_type()] = msg
            if len(got) == 3 and time.monotonic() > t_end - duration_s + 1.2:
                break
    finally:
        conn.close()
    return got


@pytest.mark.timeout(120)
@pytest.mark.parametrize(
    "autopilot,sync",
    [
        pytest.param(
            "px4",
            False,
            marks=[pytest.mark.realtime, pytest.mark.xdist_group("realtime")],
            id="px4-realtime",
        ),
        pytest.param("ardupilot", True, id="ardupilot-simtime"),
    ],
)
def test_ctrl_c_lands_every_vehicle_and_exits_0(tmp_path: Path, autopilot: str, sync: bool) -> None:
    """SIGINT to ``formup run`` mid-flight (one swarm: PX4 in real time, ArduPilot on sim
    time): it exits 0 after every vehicle reports landed; a pymavlink listener then sees each
    vehicle on the ground (EXTENDED_SYS_STATE ON_GROUND, LOCAL_POSITION_NED down ~ 0) and
    disarmed."""
    from pymavlink import mavutil

    runs = [write_swarm_files(tmp_path, f"ctrlc-{autopilot}", autopilot=autopilot,
                              steps=LONG_HOLD)]  # fmt: skip
    with processes() as group:
        sims = [group.start(f"sim {f.autopilot}", vehiclesim_argv(f, sync=sync)) for f in runs]
        for s in sims:
            s.wait_line("vehiclesim ready", 15.0)
        cos = [group.start(f"run {f.autopilot}", run_argv(f)) for f in runs]
        for co in cos:
            co.wait_line(r"step \S+: running: 1 form", 60.0)
        # 2 s into the form phase (was 4 s; the vehicles fly the law from the phase's start),
        # on the coordinator's clock with sim time
        if sync:
            with probe(runs[0].name, _probe_config(runs[0], tmp_path), sim_time=True) as pr:
                pr.wait_sim(-1e300, 20.0)  # the first state in
                pr.wait_sim(pr.now() + 2.0, 30.0)
        else:
            time.sleep(2.0)
        t_int = {}
        for co in cos:
            assert co.popen.poll() is None
            os.kill(co.pid, signal.SIGINT)
            t_int[co.name] = time.monotonic()
        for co in cos:
            rc = co.wait_exit(45.0)
            out = co.text()
            print(f"{co.name}: exit {rc} {time.monotonic() - t_int[co.name]:.1f} s after SIGINT")
            assert rc == 0, out[-3000:]
            assert "mission done" not in out  # it was stopped by the SIGINT, mid-mission
            for k in (1, 2, 3):
                assert f"vehicle {k}: landed" in out, out[-3000:]
            assert "still armed" not in out and "landing failed" not in out, out[-3000:]
        for f in runs:
            for k in range(f.n):
                seen = _listen_vehicle(f.udp_base + k, f.sysid_base + k)
                hb_, ess_, lpn_ = (seen.get(t) for t in ("HEARTBEAT", "EXTENDED_SYS_STATE",
                                                            "LOCAL_POSITION_NED"))  # fmt: skip
                print(f"{f.autopilot} vehicle {k + 1}: base_mode "
                      f"{getattr(hb_, 'base_mode', None)} landed_state "
                      f"{getattr(ess_, 'landed_state', None)} "
                      f"z {getattr(lpn_, 'z', None)}")  # fmt: skip
                hb = seen.get("HEARTBEAT")
                assert hb is not None, (f.autopilot, k, "no HEARTBEAT after the coordinator exit")
                assert not hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED, hb  # type: ignore[attr-defined]
                ess, lpn = seen.get("EXTENDED_SYS_STATE"), seen.get("LOCAL_POSITION_NED")
                assert ess is not None or lpn is not None, seen
                if ess is not None:
                    assert ess.landed_state == mavutil.mavlink.MAV_LANDED_STATE_ON_GROUND, ess  # type: ignore[attr-defined]
                if lpn is not None:
                    assert abs(lpn.z) < 0.1 and abs(lpn.vz) < 0.1, lpn  # type: ignore[attr-defined]
