"""A vehicle whose autopilot leaves the law's mode on its own fails the running step, end to end.

Real vehiclesim (three PX4 vehicles, with PX4 SITL's second MAVLink link, the ground station's:
``--gcs-link``), a real ``formup run`` and Zenoh on loopback. While the swarm holds, the test acts
as QGroundControl on vehicle 2's ground-station link and switches it to AUTO.LOITER (what a
pilot, or PX4's offboard-loss failsafe with ``COM_OBL_RC_ACT = 5``, does): formup did not ask for
it. The run must say so (one event naming the vehicle and both modes), stop the vehicle's agent,
fail the hold step with that reason (no later step runs), keep the others holding (the hold
step's policy), then land every vehicle on ``formup cmd land`` and exit 4 with one line.

The same for a vehicle whose autopilot reports a sensor of its estimate unhealthy while staying in
OFFBOARD (PX4 SIH's own fault: tests/data/px4_sih_sensor_fault.npz), set as a ground station on
vehiclesim's ``SIM_SENSOR_FAIL``: formup lands that vehicle by itself and fails the running step
(the hold: the others hold; the takeoff: every vehicle lands).
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from coordinator import errors
from coordinator.link.profiles import PX4_AUTO, PX4_AUTO_LOITER
from tests.integration.e2e_helpers import (
    PY,
    Proc,
    ProcessGroup,
    SwarmFiles,
    processes,
    run_argv,
    vehiclesim_argv,
    write_swarm_files,
    write_zenoh_config,
)
from tests.ports import free_udp_block

pytestmark = [pytest.mark.integration, pytest.mark.xdist_group("flights")]

STEPS = (
    {"kind": "form", "duration_s": 3.0, "centroid_m": [0.0, 0.0]},
    {"kind": "hold", "duration_s": 60.0},
    {"kind": "hold", "duration_s": 5.0},
)
LEFT = ("vehicle 2: the autopilot left OFFBOARD for AUTO.LOITER on its own (a failsafe?): "
        "the formation law no longer flies it")  # fmt: skip


def _fly(group: ProcessGroup, files: SwarmFiles, until: str) -> tuple[int, Proc]:
    """vehiclesim with PX4 SITL's ground-station links (``--gcs-link``: vehicle i on the
    returned port base + i, sending to a port nobody reads) and ``formup run`` on the swarm,
    once the run has printed a line matching ``until``."""
    gcs_base = free_udp_block(files.n)
    qgc_port = free_udp_block(1)
    sim = group.start("sim", [
        *vehiclesim_argv(files), "--gcs-link", "--gcs-bind-port-base", str(gcs_base),
        "--gcs-remote", f"127.0.0.1:{qgc_port}",
    ])  # fmt: skip
    sim.wait_line("vehiclesim ready", 15.0)
    co = group.start("run", run_argv(files))
    co.wait_line(until, 90.0)
    return gcs_base, co


def _switch_to_loiter(gcs_port: int, target_system: int, timeout_s: float = 20.0) -> bool:
    """As a ground station on ``gcs_port``: DO_SET_MODE AUTO.LOITER until the vehicle's
    heartbeat on this link shows it (True) or ``timeout_s`` passes (False)."""
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{gcs_port}", source_system=255)
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            gcs.mav.heartbeat_send(6, 8, 0, 0, 0)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID
            gcs.mav.command_long_send(
                target_system, 1, 176, 0, 1.0, float(PX4_AUTO), float(PX4_AUTO_LOITER),
                0, 0, 0, 0,
            )  # fmt: skip
            hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
            if (
                hb is not None
                and (hb.custom_mode >> 16) & 0xFF == PX4_AUTO
                and (hb.custom_mode >> 24) & 0xFF == PX4_AUTO_LOITER
            ):
                return True
        return False
    finally:
        gcs.close()


@pytest.mark.timeout(180)
def test_a_vehicle_switched_out_of_offboard_fails_the_step_and_the_swarm_holds(
    tmp_path: Path,
) -> None:
    files = write_swarm_files(tmp_path, "failsafe", steps=STEPS)
    peer = write_zenoh_config(tmp_path / "peer.json5", "peer", [], [files.endpoint()])
    with processes() as group:
        gcs_base, co = _fly(group, files, until=r"step .*: running: 2 hold started")
        time.sleep(1.0)
        assert _switch_to_loiter(gcs_base + 1, files.sysid_base + 1), co.text()[-2000:]
        t_left = co.wait_line(r"vehicle 2: the autopilot left OFFBOARD", 20.0)
        t_hold = co.wait_line(r"holding: `formup cmd land` or Ctrl-C lands the swarm", 20.0)
        time.sleep(2.0)
        assert co.popen.poll() is None, co.text()[-2000:]  # the others still up, holding
        land = group.start("land", [PY, "-m", "coordinator", "cmd", "--swarm", str(files.swarm),
                                    "--zenoh", str(peer), "land"])  # fmt: skip
        rc_land = land.wait_exit(60.0)
        rc = co.wait_exit(90.0)
        out = co.text()
    print(out[-3000:])
    assert rc_land == 0, land.text()
    assert rc == errors.EXIT_MISSION, out[-3000:]
    assert "Traceback" not in out, out[-3000:]
    assert t_hold >= t_left
    assert LEFT in out
    assert f"failed: {LEFT}" in out  # the hold step failed with the event's reason
    assert "3 hold started" not in out and "failed: not run: step '2 hold' failed" in out
    for k in (1, 2, 3):
        assert f"vehicle {k}: landed" in out
    errors_out = [line for line in out.splitlines() if line.startswith("formup run: ")]
    assert errors_out == [f"formup run: mission failed at step 2 hold: {LEFT}"], out[-2000:]


# ---------------------------------------------------------------------------------------------
# A vehicle's own sensor fault (coordinator.link.sensorwatch)

#: compass and barometer, what PX4 SIH lost in its own fault (tests/data/px4_sih_sensor_fault.npz)
FAILED_SENSORS = 0x4 | 0x8
FAULT = "vehicle 2: its autopilot reports compass, barometer unhealthy (SYS_STATUS): landing it"


def _fail_sensors(gcs_port: int, target_system: int, mask: int, timeout_s: float = 20.0) -> bool:
    """As a ground station on ``gcs_port``: PARAM_SET SIM_SENSOR_FAIL = ``mask`` until the
    vehicle echoes the value (True) or ``timeout_s`` passes (False)."""
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{gcs_port}", source_system=255)
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            gcs.mav.heartbeat_send(6, 8, 0, 0, 0)
            gcs.mav.param_set_send(target_system, 1, b"SIM_SENSOR_FAIL", float(mask), 9)
            pv = gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=1.0)
            if pv is not None and pv.param_id == "SIM_SENSOR_FAIL" and pv.param_value == mask:
                return True
        return False
    finally:
        gcs.close()


@pytest.mark.timeout(180)
def test_a_vehicle_whose_sensors_fail_is_landed_and_fails_the_step(tmp_path: Path) -> None:
    """vehiclesim's vehicle 2 reports its compass and barometer unhealthy in the hold (as PX4
    SIH's own fault did, while PX4 stayed in OFFBOARD): formup names the vehicle and the sensors
    in one event within 2 s of SYS_STATUS saying so (1 s persistence, SYS_STATUS at 2 Hz), lands
    that vehicle by itself, fails the hold step with that reason, keeps the other two holding,
    lands them on ``formup cmd land`` and exits 4 with one line."""
    files = write_swarm_files(tmp_path, "sensors", steps=STEPS)
    peer = write_zenoh_config(tmp_path / "peer.json5", "peer", [], [files.endpoint()])
    with processes() as group:
        gcs_base, co = _fly(group, files, until=r"step .*: running: 2 hold started")
        time.sleep(1.0)
        t_set = time.monotonic()
        assert _fail_sensors(gcs_base + 1, files.sysid_base + 1, FAILED_SENSORS), co.text()[-2000:]
        t_fault = co.wait_line(r"vehicle 2: its autopilot reports", 20.0)
        t_landed2 = co.wait_line(r"vehicle 2: landed after its fault", 60.0)
        co.wait_line(r"holding: `formup cmd land` or Ctrl-C lands the swarm", 20.0)
        assert co.popen.poll() is None, co.text()[-2000:]  # the others still up, holding
        assert "vehicle 1: landed" not in co.text() and "vehicle 3: landed" not in co.text()
        land = group.start("land", [PY, "-m", "coordinator", "cmd", "--swarm", str(files.swarm),
                                    "--zenoh", str(peer), "land"])  # fmt: skip
        t_land = time.monotonic()
        rc_land = land.wait_exit(60.0)
        rc = co.wait_exit(90.0)
        out = co.text()
    print(out[-3000:])
    print(f"fault named {t_fault - t_set:.2f} s after the PARAM_SET, vehicle 2 landed "
          f"{t_landed2 - t_fault:.1f} s after")  # fmt: skip
    assert rc_land == 0, land.text()
    assert rc == errors.EXIT_MISSION, out[-3000:]
    assert "Traceback" not in out, out[-3000:]
    # SYS_STATUS at 2 Hz, unhealthy for 1 s, the watch at 20 Hz: 1.0-1.6 s, a margin for load
    assert 0.9 < t_fault - t_set < 3.0
    assert t_landed2 < t_land  # landed on its own fault, before anybody told the swarm to
    assert out.splitlines().count(FAULT) == 1  # one event; then the step's failure says it
    assert f"failed: {FAULT}" in out
    assert "3 hold started" not in out and "failed: not run: step '2 hold' failed" in out
    assert "the autopilot left OFFBOARD" not in out  # its landing is the fault, not a second one
    for k in (1, 2, 3):
        assert f"vehicle {k}: landed" in out
    errors_out = [line for line in out.splitlines() if line.startswith("formup run: ")]
    assert errors_out == [f"formup run: mission failed at step 2 hold: {FAULT}"], out[-2000:]


@pytest.mark.timeout(120)
def test_a_sensor_fault_in_the_takeoff_lands_every_vehicle(tmp_path: Path) -> None:
    """PX4 SIH's own fault came 0.3 s after arming (tests/data/px4_sih_sensor_fault.npz): the
    same on vehiclesim's vehicle 2 as the takeoff starts fails the takeoff under its policy
    (land): every vehicle lands, no mission step runs, formup exits 4 naming the fault."""
    files = write_swarm_files(tmp_path, "sensors-takeoff", steps=STEPS)
    with processes() as group:
        gcs_base, co = _fly(group, files, until=r"step .*: running: takeoff started")
        assert _fail_sensors(gcs_base + 1, files.sysid_base + 1, FAILED_SENSORS), co.text()[-2000:]
        rc = co.wait_exit(90.0)
        out = co.text()
    print(out[-3000:])
    assert rc == errors.EXIT_MISSION, out[-3000:]
    assert "Traceback" not in out, out[-3000:]
    assert out.splitlines().count(FAULT) == 1
    assert f"failed: {FAULT}" in out and "step 'takeoff' failed: landing every vehicle" in out
    assert "mission clock started" not in out and "1 form started" not in out
    # (its own landing's line may not come: the takeoff's policy lands every vehicle and the run
    # ends as soon as all are down, cancelling the wait behind that line)
    for k in (1, 2, 3):
        assert f"vehicle {k}: landed" in out
    errors_out = [line for line in out.splitlines() if line.startswith("formup run: ")]
    assert errors_out == [f"formup run: mission failed at step takeoff: {FAULT}"], out[-2000:]
