"""Record an autopilot's closed-loop attitude/thrust response over the wire (attitude targets).

Run against one SITL instance (PX4: sends its API link to 127.0.0.1:14540, listens on 14580;
ArduPilot started with ``UDP_BASE=14540``: SERIAL1 sends to 127.0.0.1:14540)::

    python tests/data/sitl_ident.py OUT.npz [--autopilot px4|ardupilot] [--port 14540] [--sysid 1]

It arms, takes off (MAV_CMD_NAV_TAKEOFF: PX4 to MIS_TAKEOFF_ALT in AUTO.TAKEOFF, ArduPilot to
2.5 m in GUIDED), streams SET_ATTITUDE_TARGET (type_mask 7, quaternion + thrust, as formup
sends) at 50 Hz and switches to formup's attitude mode (PX4 OFFBOARD; ArduPilot GUIDED_NOGPS with
GUID_OPTIONS bit 3, raw thrust, set and read back first). The targets are a gentle horizontal
position hold and altitude hold (so the vehicle stays put) plus an excitation schedule: roll /
pitch doublets, yaw steps, roll / pitch chirps, thrust pulses, and a random-step segment for
validation. It records every target sent (wall time), the autopilot's ATTITUDE_TARGET echo
(where it sends one), ATTITUDE and LOCAL_POSITION_NED (the autopilot's time_boot_ms and the wall
time of arrival), then lands. Prints the SITL's real-time factor (d time_boot / d wall).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from pymavlink import mavutil

RATE_HZ = 50.0


def quat_wxyz(roll: float, pitch: float, yaw: float) -> list[float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]


def euler_from_q(q: list[float]) -> tuple[float, float, float]:
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def excitation(t: float, rng_steps: np.ndarray) -> tuple[float, float, float, float]:
    """(d_roll, d_pitch, yaw, d_thrust) added to the hold loop at time t (s since OFFBOARD)."""
    deg = math.radians
    a = deg(5.0)
    segs: list[tuple[float, float]] = []
    t0 = 4.0
    # roll doublets (+a 0.8 s, -a 0.8 s, 0 2.4 s), twice
    for axis in (0, 1):
        for _ in range(2):
            segs.append((t0, axis))
            t0 += 4.0
    r = p = dy = dt = 0.0
    for start, axis in segs:
        u = t - start
        if 0 <= u < 0.8:
            v = a
        elif 0.8 <= u < 1.6:
            v = -a
        else:
            v = 0.0
        if 0 <= u < 4.0:
            if axis == 0:
                r = v
            else:
                p = v
    # t0 = 20: yaw steps +30 deg 4 s, back 4 s
    if 20.0 <= t < 24.0:
        dy = deg(30.0)
    elif 24.0 <= t < 26.0:
        dy = deg(-20.0)
    # chirps 0.2 -> 3 Hz in 14 s, 3 deg, roll at 28, pitch at 44
    for start, axis in ((28.0, 0), (44.0, 1)):
        u = t - start
        if 0 <= u < 14.0:
            f0, f1, dur = 0.2, 3.0, 14.0
            k = (f1 - f0) / dur
            v = deg(3.0) * math.sin(2 * math.pi * (f0 * u + 0.5 * k * u * u))
            if axis == 0:
                r = v
            else:
                p = v
    # thrust pulses at 60: +0.06 0.6 s, -0.06 0.6 s, every 3 s, 3 times
    for i in range(3):
        u = t - (60.0 + 3.0 * i)
        if 0 <= u < 0.6:
            dt = 0.06
        elif 0.6 <= u < 1.2:
            dt = -0.06
    # random steps (validation) 70..90 s: roll and pitch, 0.5 s hold, +-4 deg
    if 70.0 <= t < 90.0:
        k = int((t - 70.0) / 0.5)
        r = deg(4.0) * rng_steps[k, 0]
        p = deg(4.0) * rng_steps[k, 1]
        dt = 0.03 * rng_steps[k, 2]
    return r, p, dy, dt


DURATION_S = 92.0

#: per autopilot: formup's attitude mode (MAV_CMD_DO_SET_MODE param1, param2)
ATTITUDE_MODE = {"px4": (1, 6), "ardupilot": (1, 20)}  # OFFBOARD; GUIDED_NOGPS
GUIDED = 4
LAND = 9
GUID_OPTIONS_RAW_THRUST = 8


def param_get(m, sysid: int, name: str, timeout_s: float = 5.0) -> float:
    """A parameter's value (PARAM_REQUEST_READ, PARAM_VALUE)."""
    m.mav.param_request_read_send(sysid, 1, name.encode(), -1)
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        msg = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
        if msg is not None and msg.param_id == name:
            return float(msg.param_value)
    raise TimeoutError(f"no PARAM_VALUE for {name}")


def param_set(m, sysid: int, name: str, value: float) -> None:
    m.mav.param_set_send(sysid, 1, name.encode(), value, 2)  # MAV_PARAM_TYPE_UINT8
    time.sleep(0.3)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--autopilot", choices=sorted(ATTITUDE_MODE), default="px4")
    ap.add_argument("--port", type=int, default=14540)
    ap.add_argument("--sysid", type=int, default=1)
    ap.add_argument("--duration", type=float, default=DURATION_S)
    args = ap.parse_args()
    ardupilot = args.autopilot == "ardupilot"
    m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{args.port}", source_system=255)
    m.wait_heartbeat(timeout=20)
    sysid = args.sysid
    mav = m.mav

    def cmd(command: int, *p: float) -> None:
        p = list(p) + [0.0] * (7 - len(p))
        mav.command_long_send(sysid, 1, command, 0, *p)

    hover = 0.47  # PX4 SIH under an external altitude loop (MPC_THR_HOVER 0.5)
    if ardupilot:
        opts = int(param_get(m, sysid, "GUID_OPTIONS"))
        param_set(m, sysid, "GUID_OPTIONS", opts | GUID_OPTIONS_RAW_THRUST)
        if not int(param_get(m, sysid, "GUID_OPTIONS")) & GUID_OPTIONS_RAW_THRUST:
            raise SystemExit("GUID_OPTIONS bit 3 not set")
        hover = param_get(m, sysid, "MOT_THST_HOVER")
        print(f"ardupilot: GUID_OPTIONS raw thrust, MOT_THST_HOVER {hover:.3f}")
    att_hz = 100.0 if ardupilot else 250.0
    for msgid, hz in ((30, att_hz), (32, 50.0), (83, 50.0), (245, 5.0)):
        cmd(511, msgid, 1e6 / hz)
        time.sleep(0.05)
    rows: dict[str, list] = {"att": [], "pos": [], "tgt_echo": [], "sent": []}
    state = {"pos": None, "att": None, "landed": 0, "armed": False}
    t_wall0 = time.monotonic()

    def drain() -> None:
        while True:
            msg = m.recv_match(blocking=False)
            if msg is None:
                return
            if msg.get_srcSystem() != sysid:
                continue
            tw = time.monotonic() - t_wall0
            typ = msg.get_type()
            if typ == "ATTITUDE":
                rows["att"].append(
                    (
                        tw,
                        msg.time_boot_ms,
                        msg.roll,
                        msg.pitch,
                        msg.yaw,
                        msg.rollspeed,
                        msg.pitchspeed,
                        msg.yawspeed,
                    )
                )
                state["att"] = rows["att"][-1]
            elif typ == "LOCAL_POSITION_NED":
                rows["pos"].append(
                    (tw, msg.time_boot_ms, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
                )
                state["pos"] = rows["pos"][-1]
            elif typ == "ATTITUDE_TARGET":
                r, p, y = euler_from_q(list(msg.q))
                rows["tgt_echo"].append((tw, msg.time_boot_ms, r, p, y, msg.thrust))
            elif typ == "EXTENDED_SYS_STATE":
                state["landed"] = msg.landed_state
            elif typ == "HEARTBEAT" and msg.get_srcComponent() == 1:
                state["armed"] = bool(msg.base_mode & 0x80)

    def pump(dur: float) -> None:
        end = time.monotonic() + dur
        while time.monotonic() < end:
            drain()
            time.sleep(0.005)

    pump(2.0)
    # wait for position
    while state["pos"] is None or state["att"] is None:
        pump(0.2)
    if ardupilot:
        # GUIDED, then arm once the pre-arm checks pass (GPS in use: ~40 s after boot)
        t_end = time.monotonic() + 120
        while not state["armed"] and time.monotonic() < t_end:
            cmd(176, 1, GUIDED)
            pump(0.3)
            cmd(400, 1)
            pump(2.0)
        if not state["armed"]:
            raise SystemExit("ardupilot: not armed within 120 s")
        cmd(22, 0, 0, 0, 0, 0, 0, 2.5)  # takeoff to 2.5 m
    else:
        cmd(400, 1)  # arm
        pump(1.0)
        cmd(22, 0, 0, 0, float("nan"), float("nan"), float("nan"), float("nan"))  # takeoff
    t_end = time.monotonic() + 30
    while time.monotonic() < t_end:
        pump(0.2)
        if state["pos"] is not None and state["pos"][4] < -2.3:
            break
    pump(3.0)
    x0, y0, z0 = state["pos"][2], state["pos"][3], -2.5
    yaw0 = state["att"][4]
    rng = np.random.default_rng(13)
    rng_steps = rng.uniform(-1, 1, size=(64, 3))
    integ = 0.0
    g = 9.81
    period = 1.0 / RATE_HZ
    t_next = time.monotonic()
    t_off = None
    n = 0
    while True:
        now = time.monotonic()
        if now < t_next:
            drain()
            time.sleep(min(0.002, t_next - now))
            continue
        t_next += period
        drain()
        if n == 25:
            cmd(176, *ATTITUDE_MODE[args.autopilot])  # OFFBOARD / GUIDED_NOGPS
            t_off = now
        n += 1
        t = 0.0 if t_off is None else now - t_off
        if t > args.duration:
            break
        _, _, x, y, z, vx, vy, vz = state["pos"]
        roll, pitch, yaw = state["att"][2:5]
        # gentle hold (NED): accel targets, then tilt (yaw ~ yaw0)
        ax = -0.3 * (x - x0) - 0.8 * vx
        ay = -0.3 * (y - y0) - 0.8 * vy
        cy, sy = math.cos(yaw), math.sin(yaw)
        a_f = cy * ax + sy * ay
        a_r = -sy * ax + cy * ay
        pitch_h = max(-0.1, min(0.1, -a_f / g))
        roll_h = max(-0.1, min(0.1, a_r / g))
        ez = z - z0
        integ = max(-0.1, min(0.1, integ + 0.02 * ez * period))
        az_up = 1.5 * ez + 2.0 * vz  # want up accel when below (z > z0)
        thrust_h = (hover + integ) * (1 + az_up / g) / max(0.5, math.cos(roll) * math.cos(pitch))
        dr, dp, dyaw, dthr = excitation(t, rng_steps) if t_off is not None else (0, 0, 0, 0)
        r_c, p_c, y_c = roll_h + dr, pitch_h + dp, yaw0 + dyaw
        th = max(0.05, min(0.95, thrust_h + dthr))
        q = quat_wxyz(r_c, p_c, y_c)
        mav.set_attitude_target_send(0, sysid, 1, 7, q, 0, 0, 0, th)
        rows["sent"].append((now - t_wall0, t, r_c, p_c, y_c, th, dr, dp, dyaw, dthr))
    # land
    if ardupilot:
        cmd(176, 1, LAND)
    else:
        cmd(21, 0, 0, 0, float("nan"), float("nan"), float("nan"), float("nan"))
    t_end = time.monotonic() + 30
    while time.monotonic() < t_end:
        pump(0.5)
        if state["landed"] == 1:
            break
    pump(3.0)
    cmd(400, 0)
    att = np.array(rows["att"])
    wall, boot = att[:, 0], att[:, 1] / 1e3
    sel = wall > wall[0] + 5
    rtf = np.polyfit(wall[sel], boot[sel], 1)[0]
    np.savez_compressed(
        args.out,
        att=np.array(rows["att"]),
        pos=np.array(rows["pos"]),
        tgt_echo=np.array(rows["tgt_echo"]).reshape(-1, 6),
        sent=np.array(rows["sent"]),
        rtf=rtf,
        hover=hover,
        autopilot=args.autopilot,
    )
    print(
        f"real-time factor {rtf:.4f}; att {len(att)} pos {len(rows['pos'])} "
        f"echo {len(rows['tgt_echo'])} sent {len(rows['sent'])}"
    )


if __name__ == "__main__":
    main()
