"""Failures a user meets, end to end (issues #13 item 5, #15 items 3-4): real vehiclesim
processes on free UDP ports, real ``formup`` processes, real Zenoh on a free loopback port.

Each failure must end in one line naming what failed and the documented exit status
(:mod:`coordinator.errors`), never a traceback; a mission whose step fails stops there (no later
step runs), the swarm lands, and the run exits 4. Readiness: an ArduPilot that sends no
LOCAL_POSITION_NED for its first seconds (vehiclesim ``SIM_ORIGIN_DELAY``, as SITL before its
EKF origin) and refuses to arm before its pre-arm checks (``SIM_PREARM_DELAY``) is waited for,
with progress lines, then flown.
"""

from __future__ import annotations

import re
import socket
import subprocess
import time
from pathlib import Path

import pytest

from coordinator import errors
from tests.ports import udp_bound

from .e2e_helpers import (
    PY,
    Proc,
    parse_phase_table,
    probe,
    probe_config,
    processes,
    run_argv,
    vehiclesim_argv,
    write_swarm_files,
    write_zenoh_config,
)

# no xdist group (issue 11: the suite stays short): independent tests (no shared fixture), one
# swarm each, on sim time where they fly; xdist spreads them over both workers
pytestmark = [pytest.mark.integration]

#: a short mission: form, then hold
SHORT = (
    {"kind": "form", "duration_s": 6.0, "centroid_m": [0.0, 0.0]},
    {"kind": "hold", "duration_s": 3.0},
)
#: a mission whose later steps must never run when the takeoff fails
AFTER_TAKEOFF = (
    {"kind": "form", "duration_s": 4.0, "centroid_m": [0.0, 0.0]},
    {"kind": "hold", "duration_s": 2.0},
    {"kind": "track", "duration_s": 3.0, "reference": {"kind": "ramp", "end_m": [0.5, 0.0]}},
)


def _no_traceback(out: str) -> None:
    assert "Traceback" not in out and "ExceptionGroup" not in out, out[-3000:]


def _error_lines(out: str, command: str = "run") -> list[str]:
    return [line for line in out.splitlines() if line.startswith(f"formup {command}: ")]


def _t(proc: Proc, pattern: str) -> float:
    rx = re.compile(pattern)
    return next(t for t, line in proc.lines if rx.search(line))


# ---------------------------------------------------------------------------------------------
# readiness


#: the readiness delays (s of the vehicles' sim time): the EKF origin, then the pre-arm bit
ORIGIN_DELAY_S, PREARM_DELAY_S = 20.0, 30.0


@pytest.mark.timeout(150)
def test_run_waits_for_an_ardupilot_that_is_not_ready_then_flies(tmp_path: Path) -> None:
    """Three ArduPilot vehicles with no LOCAL_POSITION_NED for their first 20 s and the pre-arm
    bit off for 30 s (arming refused meanwhile: ARMING_CHECK 1). ``formup run``, listening
    before the vehicles start, says per vehicle what it waits for, arms only once every vehicle
    is ready, flies the mission and exits 0 (before: ``LinkTimeout: no LOCAL_POSITION_NED and
    ATTITUDE within 10 s``).

    On sim time (issue 11): vehiclesim ``--sync-gcs`` runs free on the ground at up to
    SYNC_MAX_SPEED, so its delays are sim seconds (20 s and 30 s take 2 s and 3 s of wall time
    at 10x, above the 0.5 s of wall time the coordinator waits before its first progress line);
    the coordinator runs first, so that the vehicles' sim time 0 is its first contact (a
    coordinator started after them would meet vehicles already seconds of sim time old). That
    it was ready no earlier than the pre-arm bit came is measured on the coordinator's clock
    (the vehicles' time): its first progress line without the EKF origin comes when the
    position appears (at 20 s), its "ready" line 10 s of sim time later (before: >= 8.9 s of
    wall time after the start, in real time)."""
    files = write_swarm_files(tmp_path, "ready", autopilot="ardupilot", steps=SHORT)
    sim_args = ["--param", f"SIM_ORIGIN_DELAY={ORIGIN_DELAY_S:g}", "--param",
                f"SIM_PREARM_DELAY={PREARM_DELAY_S:g}", "--param", "ARMING_CHECK=1"]  # fmt: skip
    with (
        processes() as group,
        probe(files.name, probe_config(files, tmp_path), sim_time=True) as pr,
    ):
        co = group.start("run", run_argv(files))
        t_end = time.monotonic() + 30.0
        while not all(udp_bound(files.udp_base + k) for k in range(files.n)):
            assert co.popen.poll() is None and time.monotonic() < t_end, co.text()
            time.sleep(0.02)
        sim = group.start("sim", vehiclesim_argv(files, sync=True) + sim_args)
        sim.wait_line("vehiclesim ready", 15.0)
        rc = co.wait_exit(120.0)
        out = co.text()
        events = list(pr.events)
    print(out)
    assert rc == 0, out[-3000:]
    _no_traceback(out)
    for k in (1, 2, 3):
        waits = [line for _, line in co.lines if line.startswith(f"vehicle {k}: waiting for")]
        assert waits, out[-3000:]
        assert "EKF origin (no LOCAL_POSITION_NED yet)" in waits[0], waits
        assert any("pre-arm checks passed" in w for w in waits), waits
        assert f"vehicle {k}: ready after" in out, out[-3000:]
        # it armed and took off only after it was ready
        assert _t(co, rf"vehicle {k}: ready after") < _t(co, rf"vehicle {k}: at 2\.0 m")
        assert f"vehicle {k}: landed" in out

        def stamp(pattern: str, k: int = k) -> float:
            rx = re.compile(rf"^vehicle {k}: " + pattern)
            return next(t for t, d in events if rx.search(d))

        # the position came at 20 s (the first progress line without the EKF origin), the
        # ready at 30 s of sim time: >= 9 s later on the coordinator's clock (the progress lines
        # are polled every 0.1 s of wall time: <= 1 s of sim time at 10x; measured 9.6 s)
        t_origin = stamp(r"waiting for (?!EKF origin)")
        t_ready = stamp(r"ready after")
        print(f"vehicle {k}: origin in at {t_origin:.2f}, ready at {t_ready:.2f} "
              f"(coordinator clock, s): {t_ready - t_origin:.2f} s later")  # fmt: skip
        assert t_ready - t_origin >= PREARM_DELAY_S - ORIGIN_DELAY_S - 1.0
    rows = parse_phase_table(out)
    assert [r.label for r in rows] == ["1 form", "2 hold"], out[-2000:]
    assert "mission done" in out


@pytest.mark.timeout(90)
def test_a_vehicle_that_never_becomes_ready_is_named_in_one_line(tmp_path: Path) -> None:
    """Vehicle 3 never sets its EKF origin: with ``--ready-timeout 4`` the run stops with one
    line naming vehicle 3 and what it lacks, exit 3; no vehicle armed."""
    files = write_swarm_files(tmp_path, "never", autopilot="ardupilot", steps=SHORT)
    with processes() as group:
        s12 = group.start("sim 1-2", vehiclesim_argv(files, 0, 2))
        never = ["--param", "SIM_ORIGIN_DELAY=1e6"]
        s3 = group.start("sim 3", [*vehiclesim_argv(files, 2, 1), *never])
        s12.wait_line("vehiclesim ready", 15.0)
        s3.wait_line("vehiclesim ready", 15.0)
        co = group.start("run", run_argv(files, "--ready-timeout", "4"))
        rc = co.wait_exit(60.0)
        out = co.text()
    print(out)
    assert rc == errors.EXIT_VEHICLE == 3, out
    _no_traceback(out)
    lines = _error_lines(out)
    assert lines == [
        "formup run: vehicle 3: not ready within 4 s: no EKF origin (no LOCAL_POSITION_NED yet)"
    ], out
    assert "vehicle 1: ready" not in out or "armed" not in out
    assert "at 2.0 m" not in out


# ---------------------------------------------------------------------------------------------
# a failed step stops the mission


@pytest.mark.timeout(150)
def test_a_vehicle_that_does_not_climb_fails_the_takeoff_and_nothing_later_runs(
    tmp_path: Path,
) -> None:
    """Vehicle 3's engines give 30 % of their thrust (``SIM_ENGINE_MUL``): it cannot leave the
    ground. The takeoff fails naming vehicle 3, every later step is reported not run (never
    done), the other vehicles land, and ``formup run`` exits 4 with one line saying so.

    ``--takeoff-timeout 5`` (default 20 s; issue 11: the suite stays short): the others are at
    2 m within 3-4 s of sim time (a 2 s climb at 1 m/s, then settling), and vehicle 3 stays on
    the ground whatever the timeout, so 5 s proves the same as 20."""
    files = write_swarm_files(tmp_path, "noclimb", steps=AFTER_TAKEOFF)
    with processes() as group:
        # on sim time (issue 11), each process in step with the coordinator
        s12 = group.start("sim 1-2", vehiclesim_argv(files, 0, 2, sync=True))
        s3 = group.start("sim 3", [*vehiclesim_argv(files, 2, 1, sync=True),
                                   "--param", "SIM_ENGINE_MUL=0.3"])  # fmt: skip
        s12.wait_line("vehiclesim ready", 15.0)
        s3.wait_line("vehiclesim ready", 15.0)
        co = group.start("run", run_argv(files, "--takeoff-timeout", "5"))
        rc = co.wait_exit(120.0)
        out = co.text()
    print(out[-3000:])
    assert rc == errors.EXIT_MISSION == 4, out[-3000:]
    _no_traceback(out)
    assert re.search(r"step local-2: failed: vehicle 3: no altitude 2\.0 \+- 0\.15 m", out), out
    for later in ("1 form", "2 hold", "3 track ramp"):
        assert f"{later} started" not in out and f"{later} done" not in out, out[-3000:]
    not_run = re.findall(r"failed: not run: step 'takeoff' failed", out)
    assert len(not_run) == 3, out[-3000:]
    assert "mission done" not in out
    for k in (1, 2, 3):
        assert f"vehicle {k}: landed" in out, out[-3000:]
    last = _error_lines(out)
    assert len(last) == 1 and last[0].startswith(
        "formup run: mission failed at step takeoff: vehicle 3: no altitude 2.0 +- 0.15 m"
    ), out[-2000:]
    assert out.splitlines()[-1] == last[0]


@pytest.mark.timeout(120)
def test_a_wrong_hover_thrust_no_longer_fails_the_takeoff(tmp_path: Path) -> None:
    """Issue #13's ``takeoff: vehicle 3: no altitude 2.0 m within 20 s`` on ArduPilot: the swarm
    file says hover 0.5, the copters hover at 0.39 (MOT_THST_HOVER in SITL). With PD alone the
    climb settled (1 - 0.39 / 0.5) / 0.5 = 0.44 m high and never ended; the takeoff's integral
    brings every vehicle to 2.0 +- 0.15 m and the mission flies."""
    files = write_swarm_files(tmp_path, "hover", autopilot="ardupilot", steps=SHORT)
    with processes() as group:
        # on sim time (issue 11): the climb and the mission in step with the coordinator
        sim = group.start("sim", [*vehiclesim_argv(files, sync=True), "--hover-thrust", "0.39"])
        sim.wait_line("vehiclesim ready", 15.0)
        co = group.start("run", run_argv(files))
        rc = co.wait_exit(100.0)
        out = co.text()
    print(out[-2000:])
    assert rc == 0, out[-3000:]
    for k in (1, 2, 3):
        assert f"vehicle {k}: at 2.0 m, formation law on" in out, out[-3000:]
    assert "takeoff done" in out and "mission done" in out


# ---------------------------------------------------------------------------------------------
# vehicles and links


def _run(argv: list[str], timeout_s: float) -> subprocess.CompletedProcess[str]:
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout_s)


@pytest.mark.timeout(60)
def test_a_port_already_in_use_is_one_line_and_exit_3(tmp_path: Path) -> None:
    """Another process holds vehicle 2's udpin port: one line naming it, exit 3."""
    files = write_swarm_files(tmp_path, "port", steps=SHORT)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as holder:
        holder.bind(("127.0.0.1", files.udp_base + 1))
        r = _run(run_argv(files), 45.0)
    print(r.stdout[-1500:], r.stderr)
    assert r.returncode == errors.EXIT_VEHICLE, (r.stdout, r.stderr)
    _no_traceback(r.stdout + r.stderr)
    assert r.stderr.splitlines() == [
        f"formup run: udpin:127.0.0.1:{files.udp_base + 1}: cannot listen there "
        "(Address already in use)"
    ] or (len(r.stderr.splitlines()) == 1 and "Address already in use" in r.stderr
          and str(files.udp_base + 1) in r.stderr), r.stderr  # fmt: skip


@pytest.mark.timeout(60)
def test_a_vehicle_that_never_answers_is_one_line_and_exit_3(tmp_path: Path) -> None:
    """No vehicle at all on the swarm's ports: one line per vehicle naming its connection
    (``no HEARTBEAT on udpin:...``), exit 3, no traceback. ``--connect-timeout 3`` (default
    15 s; issue 11: the suite stays short): no vehicle answers whatever the wait."""
    files = write_swarm_files(tmp_path, "mute", steps=SHORT)
    r = _run(run_argv(files, "--connect-timeout", "3"), 45.0)
    print(r.stdout[-1500:], r.stderr)
    assert r.returncode == errors.EXIT_VEHICLE, (r.stdout, r.stderr)
    _no_traceback(r.stdout + r.stderr)
    lines = r.stderr.splitlines()
    assert len(lines) == 3, r.stderr
    for k, line in enumerate(sorted(lines)):
        assert line == (
            f"formup run: vehicle {k + 1}: no HEARTBEAT on udpin:127.0.0.1:{files.udp_base + k} "
            "within 3 s (is the vehicle up, and sending to this port?)"
        ), lines


@pytest.mark.timeout(60)
def test_a_wrong_system_id_names_the_one_heard(tmp_path: Path) -> None:
    """The vehicles answer with system ids 7-9, the swarm file says 1-3: one line saying which
    id the link hears, exit 3. ``--connect-timeout 3`` (default 15 s): the vehicles stream
    before the run starts, their HEARTBEATs (1 Hz) are heard within the first second."""
    files = write_swarm_files(tmp_path, "sysid", steps=SHORT)
    argv = vehiclesim_argv(files)
    argv[argv.index("--sysid-base") + 1] = "7"
    with processes() as group:
        sim = group.start("sim", argv)
        sim.wait_line("vehiclesim ready", 15.0)
        r = _run(run_argv(files, "--connect-timeout", "3"), 45.0)
    print(r.stdout[-1500:], r.stderr)
    assert r.returncode == errors.EXIT_VEHICLE, (r.stdout, r.stderr)
    _no_traceback(r.stdout + r.stderr)
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and re.search(r"hears system id [789], not [123]", lines[0]), lines


# ---------------------------------------------------------------------------------------------
# waiting for a swarm that is not there


def _lonely_zenoh(tmp_path: Path) -> Path:
    """A peer config that connects to a loopback port nobody listens on."""
    from tests.ports import free_tcp_port

    port = free_tcp_port()
    return write_zenoh_config(tmp_path / "lonely.json5", "peer", [], [f"tcp/127.0.0.1:{port}"])


@pytest.mark.timeout(60)
def test_formup_cmd_land_with_no_swarm_says_what_it_waits_for_and_gives_up(
    tmp_path: Path,
) -> None:
    """``formup cmd land --timeout 2`` with no swarm running: a line within its first second
    saying what it waits for (swarm name, endpoint), then one line and exit 5 after the
    timeout."""
    cfg = _lonely_zenoh(tmp_path)
    with processes() as group:
        p = group.start("cmd", [PY, "-m", "coordinator", "cmd", "--zenoh", str(cfg),
                                "--timeout", "2", "land"])  # fmt: skip
        rc = p.wait_exit(30.0)
        out = p.text()
    print(out)
    assert rc == errors.EXIT_SWARM == 5, out
    _no_traceback(out)
    lines = out.splitlines()
    assert lines[0].startswith("waiting for swarm 'paper-triangle' on tcp/127.0.0.1:"), lines
    assert "coordinator" in lines[0]
    assert lines[-1].startswith("formup cmd: swarm 'paper-triangle' on tcp/127.0.0.1:"), lines
    assert "no coordinator within 2 s" in lines[-1], lines
    assert len(lines) == 2, lines
    t_first = p.lines[0][0]
    t_last = p.lines[-1][0]
    assert t_last - t_first >= 1.5  # it waited its timeout, not less


@pytest.mark.timeout(60)
def test_a_zenoh_router_that_does_not_answer_is_one_line_and_exit_5(tmp_path: Path) -> None:
    """Client mode towards a router nobody runs: ``formup run`` and ``formup cmd`` each stop at
    once with one line naming the Zenoh config and the endpoint, exit 5."""
    from tests.ports import free_tcp_port

    dead = f"tcp/127.0.0.1:{free_tcp_port()}"
    cfg = write_zenoh_config(tmp_path / "client.json5", "client", [], [dead])
    files = write_swarm_files(tmp_path, "norouter", steps=SHORT)
    run = run_argv(files)
    run[run.index("--zenoh") + 1] = str(cfg)
    for command in (run,
                    [PY, "-m", "coordinator", "cmd", "--zenoh", str(cfg), "land"]):  # fmt: skip
        r = _run(command, 30.0)
        print(r.stdout, r.stderr)
        assert r.returncode == errors.EXIT_SWARM, (r.stdout, r.stderr)
        _no_traceback(r.stdout + r.stderr)
        lines = r.stderr.splitlines()
        assert len(lines) == 1 and f"cannot open a Zenoh session from {cfg}" in lines[0], lines
        assert dead.split("/")[1] in lines[0] and ".rs:" not in lines[0], lines


@pytest.mark.timeout(60)
def test_formup_mission_run_with_no_swarm_gives_up_in_one_line(tmp_path: Path) -> None:
    files = write_swarm_files(tmp_path, "nomission", steps=SHORT)
    cfg = _lonely_zenoh(tmp_path)
    r = _run([PY, "-m", "coordinator", "mission", "run", str(files.mission), "--zenoh", str(cfg),
              "--timeout", "2"], 30.0)  # fmt: skip
    print(r.stdout, r.stderr)
    assert r.returncode == errors.EXIT_SWARM, (r.stdout, r.stderr)
    _no_traceback(r.stdout + r.stderr)
    assert r.stdout.splitlines()[0].startswith(f"waiting for swarm {files.name!r} on tcp/")
    assert len(r.stderr.splitlines()) == 1 and "no coordinator within 2 s" in r.stderr


async def test_the_api_raises_a_typed_error_after_its_timeout(tmp_path: Path) -> None:
    from coordinator.mission.api import Swarm

    cfg = _lonely_zenoh(tmp_path)
    with pytest.raises(errors.SwarmUnreachable) as info:
        await Swarm.connect("nobody-here", cfg, timeout_s=1.0)
    assert info.value.swarm == "nobody-here" and info.value.missing == "coordinator"
    assert "tcp/127.0.0.1:" in info.value.endpoints
    assert errors.exit_code(info.value) == 5


# ---------------------------------------------------------------------------------------------
# mixed hosting: agents claim their vehicles, `formup run` flies the rest


@pytest.mark.timeout(150)
def test_run_flies_only_the_vehicles_no_agent_claims_and_a_second_claim_stops(
    tmp_path: Path,
) -> None:
    """The README's several-hosts recipe: a router, ``formup agent --vehicle 2`` and ``3`` in
    client mode, then ``formup run`` without ``--vehicles``: it leaves 2 and 3 to their agents
    (before: PortInUse on 2's port), flies vehicle 1 and the mission, every process exits 0. A
    second ``formup agent --vehicle 2`` stops in one line naming vehicle 2 and the agent that
    flies it, exit 3, before it opens any port."""
    files = write_swarm_files(tmp_path, "mixed", steps=SHORT)
    client = write_zenoh_config(tmp_path / "client.json5", "client", [], [files.endpoint()])
    base = ["--swarm", str(files.swarm), "--zenoh", str(client)]
    with processes() as group:
        router = group.start("router", [PY, "-m", "coordinator", "router", "--listen",
                                        files.endpoint()])  # fmt: skip
        # on sim time (issue 11): in step with the coordinator and both agents (as the README
        # recipe's flight, tests/integration/test_readme.py)
        sim = group.start("sim", vehiclesim_argv(files, sync=True))
        router.wait_line("formup router: listening", 15.0)
        sim.wait_line("vehiclesim ready", 15.0)
        agent = [PY, "-m", "coordinator", "agent", *base, "--no-record", "--vehicle"]
        agents = {k: group.start(f"agent {k}", [*agent, str(k)]) for k in (2, 3)}
        for k, a in agents.items():
            a.wait_line(rf"vehicle {k}: px4 on udpin", 30.0)
        dup = group.start("agent 2 again", [*agent, "2"])
        rc_dup = dup.wait_exit(30.0)
        co = group.start("run", [PY, "-m", "coordinator", "run", *base, "--mission",
                                 str(files.mission), "--no-record"])  # fmt: skip
        rc = co.wait_exit(100.0)
        rcs = {k: a.wait_exit(40.0) for k, a in agents.items()}
        out, dup_out = co.text(), dup.text()
    print(out[-2500:], "\n--- duplicate agent:\n", dup_out)
    assert rc_dup == errors.EXIT_VEHICLE, dup_out
    _no_traceback(dup_out)
    pid2 = agents[2].pid
    assert dup_out.splitlines() == [
        f"formup agent: vehicle 2 is already flown by formup agent (pid {pid2} on host "
        f"{dup_out.split(' on host ')[1].split(',')[0]}, since "
        f"{dup_out.split(', since ')[1].split(')')[0]}): this process opened no port"
    ], dup_out
    assert rc == 0, out[-3000:]
    _no_traceback(out)
    for k in (2, 3):
        assert re.search(rf"vehicle {k}: flown by formup agent \(pid {agents[k].pid} on host ",
                         out), out[:2000]  # fmt: skip
        assert f"vehicle {k}: px4 on" not in out
        assert rcs[k] == 0, agents[k].text()[-2000:]
        assert f"vehicle {k}: landed" in agents[k].text()
    assert "vehicle 1: px4 on udpin" in out and "vehicle 1: landed" in out
    assert [r.label for r in parse_phase_table(out)] == ["1 form", "2 hold"], out[-2000:]


@pytest.mark.timeout(150)
def test_a_wait_that_fails_under_hold_keeps_the_swarm_up_until_an_operator_lands_it(
    tmp_path: Path,
) -> None:
    """A wait step that cannot hold (formation below 1 mm in 2 s, policy hold): the later hold
    step is reported not run, the swarm stays in the air and ``formup run`` says how to land
    it; ``formup cmd land`` lands it, then the run exits 4 with one line naming the step."""
    steps = (
        {"kind": "form", "duration_s": 3.0, "centroid_m": [0.0, 0.0]},
        {"kind": "wait", "condition": "formation_below", "value_m": 0.001, "timeout_s": 2.0,
         "policy": "hold"},
        {"kind": "hold", "duration_s": 5.0},
    )  # fmt: skip
    files = write_swarm_files(tmp_path, "holdpolicy", steps=steps)
    peer = write_zenoh_config(tmp_path / "peer.json5", "peer", [], [files.endpoint()])
    with processes() as group:
        sim = group.start("sim", vehiclesim_argv(files, sync=True))  # on sim time (issue 11)
        sim.wait_line("vehiclesim ready", 15.0)
        co = group.start("run", run_argv(files))
        t_hold = co.wait_line(r"holding: `formup cmd land` or Ctrl-C lands the swarm", 60.0)
        time.sleep(2.0)
        assert co.popen.poll() is None, co.text()[-2000:]  # still flying, holding
        land = group.start("land", [PY, "-m", "coordinator", "cmd", "--swarm", str(files.swarm),
                                    "--zenoh", str(peer), "land"])  # fmt: skip
        rc_land = land.wait_exit(60.0)
        rc = co.wait_exit(60.0)
        out = co.text()
    print(out[-2500:], "\n--- cmd land:\n", land.text()[-500:])
    assert rc_land == 0, land.text()
    assert rc == errors.EXIT_MISSION, out[-3000:]
    _no_traceback(out)
    assert "3 hold started" not in out and "failed: not run: step '2 wait' failed" in out
    assert _t(co, r"step .*: running: land started") > t_hold
    for k in (1, 2, 3):
        assert f"vehicle {k}: landed" in out
    assert _error_lines(out) == [
        "formup run: mission failed at step 2 wait: formation_below < 0.001 m: not within 2 s"
    ], out[-2000:]
