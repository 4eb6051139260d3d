"""``formup check`` (issue #15 item 5), end to end: real vehiclesim processes on free UDP ports,
real ``formup check`` / ``formup agent`` processes, real Zenoh on a free loopback port.

The table has one row per vehicle; each row's figures are asserted: the heartbeat (autopilot,
type, system/component id), the rates of ATTITUDE and LOCAL_POSITION_NED counted on the
vehicle's time_boot_ms (vehiclesim streams 50 Hz when asked), the hover thrust, the mode and
the armed state. A vehicle that never answers, a port another process holds, and an ArduPilot
still booting (vehiclesim ``SIM_ORIGIN_DELAY`` / ``SIM_PREARM_DELAY``) each make the verdict "not
ready" with exit 3 and say why in the row; a vehicle a running ``formup agent`` has claimed is
reported flown by it, and is not connected. Nothing is armed.
"""

from __future__ import annotations

import os
import re
import socket
import subprocess
from pathlib import Path

import pytest

from coordinator import errors
from tests.ports import free_tcp_port

from .e2e_helpers import PY, Proc, processes, vehiclesim_argv, write_swarm_files, write_zenoh_config

# no xdist group (issue 11: the suite stays short): independent tests, one vehicle or swarm each;
# xdist spreads them over both workers (a group keeps a shared fixture's tests on one worker)
pytestmark = [pytest.mark.integration]

COLUMNS = ("vehicle", "connection", "heartbeat", "mode", "armed", "signing", "ATT Hz",
           "LPOS Hz", "hover thrust", "origin", "link", "status")  # fmt: skip


def check_argv(swarm: Path, zenoh: Path, timeout_s: float = 8.0) -> list[str]:
    return [PY, "-m", "coordinator", "check", "--swarm", str(swarm), "--zenoh", str(zenoh),
            "--timeout", str(timeout_s)]  # fmt: skip


def parse_table(out: str) -> dict[str, dict[str, str]]:
    """The table's rows by vehicle id, each as ``{column: cell}`` (cells cut at the header's
    column offsets: the table pads every column to its widest cell)."""
    lines = out.splitlines()
    k = next(i for i, line in enumerate(lines) if line.startswith("vehicle  "))
    head = lines[k]
    starts = [head.index(c) for c in COLUMNS]
    rows: dict[str, dict[str, str]] = {}
    for line in lines[k + 1 :]:
        if not line.startswith("vehicle "):
            break
        cells = [line[a:b].strip() for a, b in zip(starts, [*starts[1:], None], strict=True)]
        row = dict(zip(COLUMNS, cells, strict=True))
        rows[row["vehicle"].removeprefix("vehicle ")] = row
    return rows


def run_check(proc: Proc, timeout_s: float = 30.0) -> tuple[int, str]:
    rc = proc.wait_exit(timeout_s)
    out = proc.text()
    print(out)
    assert "Traceback" not in out and "ExceptionGroup" not in out, out
    return rc, out


def _assert_ready_px4(row: dict[str, str], sysid: int) -> None:
    assert row["heartbeat"] == f"PX4 QUADROTOR {sysid}/1", row
    assert row["armed"] == "disarmed", row
    assert row["mode"].startswith("AUTO."), row  # vehiclesim PX4 boots in AUTO.LOITER
    assert row["signing"] == "off", row
    assert row["hover thrust"] == "0.500 (swarm file)", row
    assert row["origin"] == "known", row
    # vehiclesim streams 50 Hz when asked; counted on its own time_boot_ms: exact to the message
    assert 45.0 <= float(row["ATT Hz"]) <= 55.0, row
    assert 45.0 <= float(row["LPOS Hz"]) <= 55.0, row
    assert row["link"] == "0 foreign, 0 other ids, 0 bad", row
    assert row["status"] == "ready", row


@pytest.mark.timeout(60)
def test_check_passes_a_ready_swarm_and_names_a_vehicle_that_never_answers(tmp_path: Path) -> None:
    """Vehicles 1 and 2 of a 3-vehicle swarm are served; vehicle 3's port is not. First with
    all three served: exit 0, every row ready. Then with vehicle 3 missing: its row says no
    HEARTBEAT on its connection, the verdict names it, exit 3."""
    files = write_swarm_files(tmp_path, "check")
    with processes() as group:
        sim = group.start("sim", vehiclesim_argv(files))
        sim.wait_line("vehiclesim ready", 15.0)
        rc, out = run_check(group.start("check", check_argv(files.swarm, files.zenoh)))
    assert rc == 0, out
    rows = parse_table(out)
    assert sorted(rows) == ["1", "2", "3"]
    for k in (1, 2, 3):
        _assert_ready_px4(rows[str(k)], k)
    assert re.search(r"^verdict: ready to fly: 3 vehicle\(s\) ready", out, re.M), out
    assert "coordinator not running, agents alive: none; vehicles claimed: none" in out

    with processes() as group:
        sim = group.start("sim 1-2", vehiclesim_argv(files, 0, 2))
        sim.wait_line("vehiclesim ready", 15.0)
        # the check waits its whole timeout for vehicle 3: 5 s (the ArduPilot boot test's; the
        # served vehicles' rows need about 1 s of it)
        rc, out = run_check(group.start("check", check_argv(files.swarm, files.zenoh, 5.0)))
    assert rc == errors.EXIT_VEHICLE == 3, out
    rows = parse_table(out)
    for k in (1, 2):
        _assert_ready_px4(rows[str(k)], k)
    v3 = rows["3"]
    assert v3["status"] == (
        f"no HEARTBEAT on udpin:127.0.0.1:{files.udp_base + 2} within the check's 5 s"
    ), v3
    assert v3["heartbeat"] == v3["ATT Hz"] == "-"
    assert re.search(r"^verdict: NOT ready to fly: vehicle 3 not ready", out, re.M), out


@pytest.mark.timeout(60)
def test_check_says_what_a_booting_ardupilot_waits_for(tmp_path: Path) -> None:
    """ArduPilot vehicles with no EKF origin (no LOCAL_POSITION_NED) for 60 s and the pre-arm
    bit off (ARMING_CHECK 1): each row says "waiting for" the EKF origin and the pre-arm
    checks, ATTITUDE still at 50 Hz, no position rate; verdict not ready, exit 3."""
    files = write_swarm_files(tmp_path, "boot", autopilot="ardupilot")
    delays = ["--param", "SIM_ORIGIN_DELAY=60", "--param", "SIM_PREARM_DELAY=60"]
    with processes() as group:
        sim = group.start("sim", [*vehiclesim_argv(files), *delays, "--param", "ARMING_CHECK=1"])
        sim.wait_line("vehiclesim ready", 15.0)
        rc, out = run_check(group.start("check", check_argv(files.swarm, files.zenoh, 5.0)))
    assert rc == errors.EXIT_VEHICLE, out
    rows = parse_table(out)
    for k in (1, 2, 3):
        row = rows[str(k)]
        assert row["heartbeat"] == f"ArduPilot QUADROTOR {k}/1", row
        assert row["armed"] == "disarmed" and row["mode"] == "STABILIZE", row
        assert row["status"].startswith("waiting for "), row
        assert "LOCAL_POSITION_NED" in row["status"], row
        assert "pre-arm checks passed" in row["status"], row
        assert 45.0 <= float(row["ATT Hz"]) <= 55.0, row
        assert row["LPOS Hz"] == "-", row
    assert re.search(r"^verdict: NOT ready to fly: vehicle 1, 2, 3 not ready", out, re.M), out


@pytest.mark.timeout(60)
def test_check_names_the_process_that_holds_a_port(tmp_path: Path) -> None:
    """This test process holds vehicle 2's udpin port: the row names it (pid), exit 3."""
    files = write_swarm_files(tmp_path, "port")
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind(("127.0.0.1", files.udp_base + 1))
    try:
        with processes() as group:
            sim = group.start("sim", vehiclesim_argv(files))
            sim.wait_line("vehiclesim ready", 15.0)
            rc, out = run_check(group.start("check", check_argv(files.swarm, files.zenoh, 8.0)))
    finally:
        holder.close()
    assert rc == errors.EXIT_VEHICLE, out
    rows = parse_table(out)
    status = rows["2"]["status"]
    assert re.fullmatch(
        rf"port in use by pid {os.getpid()} \(\S+\) \(udpin:127\.0\.0\.1:{files.udp_base + 1}\)",
        status,
    ), status
    _assert_ready_px4(rows["1"], 1)
    _assert_ready_px4(rows["3"], 3)


@pytest.mark.timeout(90)
def test_check_leaves_a_vehicle_flown_by_an_agent_to_it(tmp_path: Path) -> None:
    """A ``formup agent --vehicle 2`` runs: the check does not connect to vehicle 2 (its port is
    the agent's), reports it flown by that agent, and passes with vehicles 1 and 3 ready."""
    files = write_swarm_files(tmp_path, "claim")
    client = write_zenoh_config(tmp_path / "check.json5", "peer", [], [files.endpoint()])
    with processes() as group:
        sim = group.start("sim", vehiclesim_argv(files))
        sim.wait_line("vehiclesim ready", 15.0)
        agent = group.start("agent", [
            PY, "-m", "coordinator", "agent", "--swarm", str(files.swarm), "--vehicle", "2",
            "--zenoh", str(files.zenoh), "--no-record",
        ])  # fmt: skip
        agent.wait_line(r"vehicle 2: px4 on udpin", 30.0)
        rc, out = run_check(group.start("check", check_argv(files.swarm, client, 8.0)))
        assert agent.popen.poll() is None, agent.text()  # the check did not disturb it
    assert rc == 0, out
    rows = parse_table(out)
    pid = agent.pid
    # its agent waits for vehicle 1's origin, which only a coordinator sends: not alive yet
    flown = rf"flown by formup agent \(pid {pid} on host \S+, since [\d:]+\)"
    assert re.fullmatch(flown + ", its agent not ready yet", rows["2"]["status"]), rows["2"]
    assert rows["2"]["heartbeat"] == "-", rows["2"]  # not connected
    _assert_ready_px4(rows["1"], 1)
    _assert_ready_px4(rows["3"], 3)
    assert "vehicles claimed: 2 (formup agent" in out, out
    assert re.search(r"^verdict: ready to fly: 2 vehicle\(s\) ready, 1 flown by", out, re.M), out


@pytest.mark.timeout(60)
def test_check_without_zenoh_is_not_ready_with_exit_5(tmp_path: Path) -> None:
    """Every vehicle ready, but a client-mode Zenoh whose router is not there: the Zenoh line
    says so (one line, no Rust source location), the verdict names Zenoh, exit 5."""
    files = write_swarm_files(tmp_path, "nozenoh")
    nobody = f"tcp/127.0.0.1:{free_tcp_port()}"
    client = write_zenoh_config(tmp_path / "client.json5", "client", [], [nobody])
    with processes() as group:
        sim = group.start("sim", vehiclesim_argv(files))
        sim.wait_line("vehiclesim ready", 15.0)
        rc, out = run_check(group.start("check", check_argv(files.swarm, client, 8.0)))
    assert rc == errors.EXIT_SWARM == 5, out
    rows = parse_table(out)
    for k in (1, 2, 3):
        _assert_ready_px4(rows[str(k)], k)
    zline = next(line for line in out.splitlines() if line.startswith("zenoh: "))
    assert zline.startswith(f"zenoh: {nobody}: not reachable: "), zline
    assert ".rs:" not in zline, zline
    assert re.search(r"^verdict: NOT ready to fly: Zenoh not reachable", out, re.M), out


KEY_HEX = "5c" * 32


@pytest.mark.timeout(60)
def test_check_reports_signing_and_a_vehicle_that_signs_with_another_key(tmp_path: Path) -> None:
    """The swarm file gives every vehicle a signing key; vehiclesim signs vehicles 1-2 with it
    and vehicle 3 with another key: rows 1-2 "on (0 rejected)" and ready, row 3 no HEARTBEAT
    with the signing hint; exit 3."""
    files = write_swarm_files(tmp_path, "sign")
    text = files.swarm.read_text().replace(
        "hover_thrust = 0.5", f'hover_thrust = 0.5\nsigning_key = "{KEY_HEX}"'
    )
    files.swarm.write_text(text)
    with processes() as group:
        s12 = group.start("sim 1-2", [*vehiclesim_argv(files, 0, 2), "--signing-key", KEY_HEX])
        s3 = group.start("sim 3", [*vehiclesim_argv(files, 2, 1), "--signing-key", "a7" * 32])
        s12.wait_line("vehiclesim ready", 15.0)
        s3.wait_line("vehiclesim ready", 15.0)
        # vehicle 3 is waited for the check's whole timeout: 5 s (as above)
        rc, out = run_check(group.start("check", check_argv(files.swarm, files.zenoh, 5.0)))
    assert rc == errors.EXIT_VEHICLE, out
    rows = parse_table(out)
    for k in (1, 2):
        row = rows[str(k)]
        assert row["signing"] == "on (0 rejected)", row
        assert row["status"] == "ready", row
        assert 45.0 <= float(row["ATT Hz"]) <= 55.0, row
    assert rows["3"]["status"] == (
        f"no HEARTBEAT on udpin:127.0.0.1:{files.udp_base + 2} within the check's 5 s "
        "(signing on: does the vehicle sign with this key?)"
    ), rows["3"]


def test_check_with_a_bad_swarm_file_or_timeout_is_one_line_and_exit_2(tmp_path: Path) -> None:
    """No such swarm file, or ``--timeout 0``: one ``formup check:`` line naming the file or the
    option, exit 2, nothing probed."""
    missing = tmp_path / "nope.toml"
    argv = [PY, "-m", "coordinator", "check", "--swarm", str(missing)]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    assert done.returncode == errors.EXIT_CONFIG == 2, done
    assert done.stdout == "", done.stdout
    lines = done.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"formup check: {missing}"), done.stderr
    files = write_swarm_files(tmp_path, "zero")
    done = subprocess.run([*check_argv(files.swarm, files.zenoh, 0.0)], capture_output=True,
                          text=True, timeout=60)  # fmt: skip
    assert done.returncode == 2, done
    assert done.stderr.splitlines() == ["formup check: <command line>: --timeout: 0 must be > 0 s"]
