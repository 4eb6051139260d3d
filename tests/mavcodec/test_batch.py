"""The batch MAVLink 2 encoder against pymavlink, byte for byte."""

from __future__ import annotations

import itertools
import math
import socket
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from mavcodec import batch as bc
from mavcodec.crc import crc16_rows
from vehiclesim import personality as pers
from vehiclesim import telemetry as tel
from vehiclesim.fleet import Fleet
from vehiclesim.fleetconfig import FleetConfig
from vehiclesim.schedule import COLUMN, STREAMED
from vehiclesim.snapshot import Snapshot, VehicleStatus

SPECIALS = (0.0, -0.0, math.nan, -math.nan, math.inf, -math.inf, 1e-45, -3.4e38)


def test_row_crc_matches_the_check_value_and_pymavlinks_crc_for_every_length():
    check = np.frombuffer(b"123456789", np.uint8)[None]
    assert crc16_rows(check, np.array([9]))[0] == 0x6F91
    rng = np.random.default_rng(7)
    data = rng.integers(0, 256, (300, 265), dtype=np.uint8)
    lengths = rng.integers(0, 266, 300)
    lengths[:3] = (0, 1, 265)
    got = crc16_rows(data[:, 1:], np.minimum(lengths, 264))
    for r in range(300):
        n = min(int(lengths[r]), 264)
        assert got[r] == mavlink.x25crc(data[r, 1 : 1 + n].tobytes()).crc, r


def _random_value(rng: np.random.Generator, base: np.dtype, zero: bool) -> object:
    if zero:
        return 0.0 if base.kind == "f" else 0
    if base.kind == "f":
        if rng.random() < 0.3:
            return float(SPECIALS[rng.integers(len(SPECIALS))])
        return float(rng.normal(0.0, 10.0 ** rng.integers(-3, 6)))
    info = np.iinfo(base)
    return int(rng.integers(info.min, info.max, endpoint=True))


@pytest.mark.parametrize("msg_id", sorted(tel.LAYOUTS))
def test_encode_equals_pymavlink_pack_for_random_fields_seq_and_sysid(msg_id):
    lay = tel.LAYOUTS[msg_id]
    cls = mavlink.mavlink_map[msg_id]
    rng = np.random.default_rng(msg_id)
    rows = 200
    payload = lay.empty(rows)
    values: list[dict[str, object]] = []
    names = list(lay.dtype.names)
    for r in range(rows):
        # rows 0-2: all zero; then trailing runs of zeros of every length
        zero_from = 0 if r < 3 else int(rng.integers(0, len(names) + 1))
        row: dict[str, object] = {}
        for j, name in enumerate(names):
            base, shape = lay.dtype[name].base, lay.dtype[name].shape
            zero = j >= zero_from or rng.random() < 0.1
            if shape:
                row[name] = [_random_value(rng, base, zero) for _ in range(shape[0])]
            else:
                row[name] = _random_value(rng, base, zero)
            payload[name][r] = row[name]
        values.append(row)
    seq = rng.integers(0, 256, rows)
    sysid = rng.integers(1, 256, rows)
    frames = bc.encode(lay, payload, seq, sysid, 1)
    lengths = set()
    for r in range(rows):
        mav = mavlink.MAVLink(None, srcSystem=int(sysid[r]), srcComponent=1)
        mav.seq = int(seq[r])
        msg = cls(*(values[r][f] for f in cls.fieldnames))
        ref = msg.pack(mav)
        assert frames.frame(r) == ref, (r, values[r])
        lengths.add(len(ref))
        back = mavlink.MAVLink(None).parse_char(frames.frame(r))
        assert back is not None and back.get_seq() == seq[r] and back.get_srcSystem() == sysid[r]
    assert min(lengths) == bc.HEADER_LEN + 1 + bc.CRC_LEN  # the all-zero payload keeps one byte
    assert max(lengths) == bc.HEADER_LEN + lay.payload_len + bc.CRC_LEN
    assert len(lengths) >= min(4, lay.payload_len)


def _snapshot(rng: np.random.Generator, n: int) -> Snapshot:
    def arr(*shape: int, scale: float = 1.0) -> np.ndarray:
        x = rng.normal(0.0, scale, shape)
        x[rng.random(shape) < 0.1] = 0.0
        return x

    pos = arr(n, 3, scale=300.0)
    vel = arr(n, 3, scale=5.0)
    vel[:4] = [[0.125, -0.125, 0.005], [0.335, 327.68, -400.0], [0.0, 0.0, 0.0], [1, 2, 3]]
    euler = arr(n, 3)
    euler[:, 2] *= 4.0  # yaw beyond +-pi, negative headings
    euler[1, 2] = -math.pi / 2
    q = arr(n, 4)
    q[2] = (math.nan, -math.nan, math.inf, -0.0)
    rates = arr(n, 3)
    rates[3] = (math.nan, 0.0, 0.0)
    return Snapshot(
        time_s=float(rng.uniform(0, 5e6)),
        pos_ned_m=pos,
        vel_ned_mps=vel,
        euler_rad=euler,
        body_rates_radps=rates,
        q_wxyz=q,
        home_ned_m=arr(n, 3, scale=10.0),
        origin_lat_deg=47.397742,
        origin_lon_deg=8.545594,
        origin_alt_m=488.0,
        battery_v=rng.uniform(13.0, 16.8, n),
        battery_a=rng.uniform(0.0, 30.0, n),
        battery_used_mah=rng.uniform(0.0, 5000.0, n),
        battery_remaining=np.r_[0.125, 0.0, rng.uniform(0.0, 1.0, n - 2)],
    )


def _statuses(rng: np.random.Generator, n: int) -> list[VehicleStatus]:
    out = []
    for i in range(n):
        q = tuple(float(v) for v in rng.normal(size=4))
        out.append(
            VehicleStatus(
                autopilot=(pers.MAV_AUTOPILOT_PX4, 3)[i % 2],
                base_mode=int(rng.integers(0, 256)),
                custom_mode=int(rng.integers(0, 2**32)),
                system_status=int(rng.integers(0, 9)),
                landed_state=int(rng.integers(0, 5)),
                prearm_ok=bool(i % 3),
                dropped=int(rng.integers(0, 100000)),
                attitude_target=(int(rng.integers(0, 256)), q, *rng.normal(size=3), 0.0)
                if i % 4
                else (0, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0),
            )
        )
    return out


def test_payloads_and_pack_due_equal_build_and_pymavlink_pack():
    rng = np.random.default_rng(3)
    n = 60
    snap, statuses = _snapshot(rng, n), _statuses(rng, n)
    sysid = rng.integers(1, 256, n)
    seq = rng.integers(0, 256, n)
    due = rng.random((n, len(STREAMED))) < 0.5
    due[:, COLUMN[pers.MSG_ATTITUDE]] = True
    due[5] = False
    due[6] = True  # every message, HOME_POSITION and BATTERY_STATUS through the fallback
    nan_rows = {3}  # NaN in an integer-derived field: build raises, the batch sends 0
    macs = [mavlink.MAVLink(None, srcSystem=int(s), srcComponent=1) for s in sysid]

    def fallback(msg_id: int, i: int, s: int) -> bytes:
        macs[i].seq = s
        return tel.build(msg_id, i, snap, macs[i], statuses[i]).pack(macs[i])

    seq0 = seq.copy()
    packed = tel.pack_due(due, snap, statuses, seq, sysid, fallback)
    assert np.array_equal(seq, (seq0 + due.sum(axis=1)) % 256)
    assert 5 not in packed.vehicle.tolist()
    blocks = {
        i: packed.buffer[a:b]
        for i, a, b in zip(packed.vehicle.tolist(), packed.start, packed.end, strict=True)
    }
    assert np.array_equal(packed.count, due.sum(axis=1)[packed.vehicle])
    checked = 0
    for i in range(n):
        if not due[i].any() or i in nan_rows:
            continue
        macs[i].seq = int(seq0[i])
        ref = b""
        for k in np.flatnonzero(due[i]):
            msg = tel.build(STREAMED[k], i, snap, macs[i], statuses[i])
            ref += msg.pack(macs[i])
            macs[i].seq = (macs[i].seq + 1) % 256
        assert blocks[i] == ref, i
        checked += 1
    assert checked >= n - 3
    # the NaN row: float fields keep NaN, integer fields become 0
    with pytest.raises(ValueError), np.errstate(invalid="ignore"):
        tel.build(pers.MSG_GLOBAL_POSITION_INT, 0, _nan_snapshot(), macs[0], statuses[0])
    p = tel.payloads(pers.MSG_GLOBAL_POSITION_INT, np.array([0]), _nan_snapshot(), statuses)
    assert (p["vx"][0], p["alt"][0], p["lat"][0]) == (0, 0, 473977420)
    a = tel.payloads(pers.MSG_ATTITUDE, np.array([0]), _nan_snapshot(), statuses)
    assert math.isnan(a["roll"][0])


def _nan_snapshot() -> Snapshot:
    s = _snapshot(np.random.default_rng(0), 4)
    s.pos_ned_m[0] = math.nan
    s.vel_ned_mps[0] = math.nan
    s.euler_rad[0] = math.nan
    return s


def test_concat_by_vehicle_keeps_part_then_row_order():
    lay = tel.LAYOUTS[pers.MSG_EXTENDED_SYS_STATE]
    p = lay.empty(3)
    p["landed_state"] = [1, 2, 3]
    f1 = bc.encode(lay, p, [10, 11, 12], 1)
    f2 = bc.frames_from_bytes([b"AB", b"CDE"])
    packed = bc.concat_by_vehicle([(np.array([4, 0, 7]), f1), (np.array([7, 4]), f2)])
    assert packed.vehicle.tolist() == [0, 4, 7]
    assert packed.count.tolist() == [1, 2, 2]
    got = {
        v: packed.buffer[a:b]
        for v, a, b in zip(packed.vehicle, packed.start, packed.end, strict=True)
    }
    assert got[0] == f1.frame(1)
    assert got[4] == f1.frame(0) + b"CDE"
    assert got[7] == f1.frame(2) + b"AB"
    empty = bc.concat_by_vehicle([])
    assert empty.buffer == b"" and len(empty.vehicle) == 0


def _sink() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


def _drain(sock: socket.socket, fleet: Fleet) -> dict[int, list[bytes]]:
    by_vehicle: dict[int, list[bytes]] = {i: [] for i in range(fleet.n)}
    port_to_i = {p: i for i, p in enumerate(fleet.ports)}
    while True:
        try:
            data, addr = sock.recvfrom(65535)
        except BlockingIOError:
            return by_vehicle
        by_vehicle[port_to_i[addr[1]]].append(data)


def _run_and_capture(encoder: str, n: int) -> tuple[dict[int, list[bytes]], Fleet]:
    sink = _sink()
    cfg = FleetConfig(
        count=n,
        sysid_base=253,
        bind_port_base=0,
        remote_port_base=None,
        lockstep=True,
        telemetry_encoder=encoder,
    )
    fleet = Fleet(cfg)
    out: dict[int, list[bytes]] = {i: [] for i in range(n)}
    try:
        gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        for i, port in enumerate(fleet.ports):  # the GCS talks first: the vehicles answer it
            sink.sendto(gcs.heartbeat_encode(6, 8, 0, 0, 4).pack(gcs), ("127.0.0.1", port))
            if i == 1:
                arm = gcs.command_long_encode(fleet.sysids[i], 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
                sink.sendto(arm.pack(gcs), ("127.0.0.1", port))
                tko = gcs.command_long_encode(fleet.sysids[i], 1, 22, 0, 0, 0, 0, 0, 0, 0, 0)
                sink.sendto(tko.pack(gcs), ("127.0.0.1", port))
        time.sleep(0.05)
        for _ in range(25):  # 2.5 s of sim time in slices, draining the sink in between
            fleet.step(25)
            for i, d in _drain(sink, fleet).items():
                out[i] += d
    finally:
        fleet.close()
        sink.close()
    return out, fleet


def test_fleet_batch_datagrams_equal_the_pymavlink_path_byte_for_byte():
    n = 4
    batch, fb = _run_and_capture("batch", n)
    ref, fr = _run_and_capture("pymavlink", n)
    auto, _ = _run_and_capture("auto", n)  # mixes both paths tick by tick
    assert auto == ref
    assert [ep.sent_datagrams for ep in fb.endpoints] == [ep.sent_datagrams for ep in fr.endpoints]
    for i in range(n):
        assert len(batch[i]) == fb.endpoints[i].sent_datagrams > 250
        assert batch[i] == ref[i], i
    # sequence numbers run on without gaps across datagrams; sysids wrap past 254 (255: GCS)
    assert fb.sysids.tolist() == [253, 254, 1, 2]
    kinds: set[str] = set()
    for i in range(n):
        parser = mavlink.MAVLink(None)
        seqs = []
        for d in batch[i]:
            for m in parser.parse_buffer(d) or []:
                assert m.get_srcSystem() == fb.sysids[i]
                seqs.append(m.get_seq())
                kinds.add(m.get_type())
        assert len(seqs) == fb.endpoints[i].sent_frames
        assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(seqs))
    assert {"COMMAND_ACK", "HOME_POSITION", "ATTITUDE_TARGET", "GLOBAL_POSITION_INT"} <= kinds
    assert fb.autopilots[1].armed and fb.state[1, 2] < -0.5  # vehicle 1 took off


def test_fleet_config_rejects_unknown_encoder_and_bad_sysid():
    from coordinator.errors import ConfigError

    with pytest.raises(ConfigError):
        Fleet(FleetConfig(bind_port_base=0, telemetry_encoder="fast"))
    assert FleetConfig().telemetry_encoder == "auto"
    with pytest.raises(ConfigError):
        Fleet(FleetConfig(bind_port_base=0, sysid_base=0))
    with pytest.raises(ConfigError):
        Fleet(FleetConfig(bind_port_base=0, sysid_base=255))  # the ground stations' id
    cfg = FleetConfig(sysid_base=200)
    assert [cfg.sysid(i) for i in (0, 54, 55, 308)] == [200, 254, 1, 254]
