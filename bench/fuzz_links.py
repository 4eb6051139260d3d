"""Fuzz the MAVLink links (issue 16): random and mutated datagrams at a flying coordinator link
and at vehiclesim, from foreign addresses and from the peer's address; fixed seed, bounded time.

``python -m bench.fuzz_links [--datagrams N] [--seed S] [--time-limit S]`` (``make fuzz``: N =
10^6 at each target, half foreign, half from the peer) prints the figures; :func:`run` returns
them (tests/link/test_fuzz.py runs a short form and asserts them).

Datagrams (:class:`Mutator`, ``random.Random(seed)``): random bytes (mostly short, some longer
than any frame), runs of STX bytes, valid frames (HEARTBEAT, ATTITUDE, LOCAL_POSITION_NED,
COMMAND_LONG, COMMAND_ACK, SET_ATTITUDE_TARGET, SYS_STATUS, STATUSTEXT, PARAM_VALUE, unsigned and
signed, right and wrong key) unchanged, with bit flips, truncated, with random tails, with header
fields or payload bytes randomised and the CRC *recomputed* (so the decoders see wrong lengths,
flags, ids and payloads that pass the CRC), and several of these in one datagram. The valid
ATTITUDE frames sent from foreign addresses carry roll = pitch = :data:`MARKER` rad.

Coordinator (one asyncio loop, the fuzzer sends from the same loop in bursts of ``BURST`` and
waits until the link has read each burst: no kernel drop, so every datagram can be accounted):

1. *foreign*: vehiclesim (a subprocess, PX4 personality) flies one vehicle on its link, armed in
   OFFBOARD with 50 Hz setpoints (an altitude hold at 2 m), while ``FOREIGN_PORTS`` foreign
   sockets send fuzz (mode and altitude are reported at the start and the end: on a machine
   too loaded for vehiclesim's real time, its offboard-loss failsafe may take it to RTL; the
   heartbeat losses the link saw are reported too). Checked: the
   link's foreign counter equals the datagrams sent, no byte reaches a foreign socket, the peer
   never moves, no ATTITUDE with the marker ever reaches the state, the codec saw none of them.
2. *peer*: a scripted vehicle (its own socket, valid heartbeats among the fuzz) is the locked
   peer of a second link, plain and then signed (key :data:`KEY`): every datagram read is
   delivered to the codec (reads = datagrams_in = sent).

vehiclesim (in process, lockstep): the GCS socket locks the vehicle's remote; with signing on,
foreign fuzz must leave mode, arming and remote unchanged; then unsigned fuzz from the GCS's own
address. Every datagram read is counted (``Endpoint.poll`` returns how many).

Before the fuzz, :func:`costs` prints what the protection costs on the hot path, measured in the
same run: a datagram drained from the peer vs one dropped from a foreign address, one vehicle's
second of telemetry unsigned vs signed, a setpoint encoded unsigned vs signed.

"crashes" counts exceptions that reached the event loop's handler (the reactor hands it every
exception of a receive callback) or escaped the vehiclesim endpoint; "hangs" counts bursts not
absorbed within ``HANG_S``.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import random
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from mavcodec.crc import crc16_frame

KEY = bytes(range(32))
WRONG_KEY = bytes(range(100, 132))
MARKER = 0.777
BURST = 128
HANG_S = 5.0
FOREIGN_PORTS = 8
_CRC_EXTRA = {i: c.crc_extra for i, c in mavlink.mavlink_map.items()}
_IDS = sorted(_CRC_EXTRA)


def _mav(sysid: int, compid: int, key: bytes | None = None) -> Any:
    m = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        m.signing.secret_key = key
        m.signing.sign_outgoing = True
        m.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    return m


def corpus(roll: float, keys: tuple[bytes | None, ...] = (None, KEY, WRONG_KEY)) -> list[bytes]:
    """Valid frames of system 1 (component 1, some of other ids), unsigned and signed with
    each of ``keys``."""
    out: list[bytes] = []
    for key in keys:
        for sysid, compid in ((1, 1), (1, 190), (2, 1), (255, 190)):
            m = _mav(sysid, compid, key)
            msgs = [
                m.heartbeat_encode(2, 12, 0x81, 6 << 16, 4, 3),
                m.attitude_encode(1000, roll, roll, 0.1, 0.0, 0.0, 0.0),
                m.local_position_ned_encode(1000, 5.0, 5.0, -9.0, 1.0, 1.0, 1.0),
                m.command_long_encode(1, 1, 400, 0, 1, 21196, 0, 0, 0, 0, 0),
                m.command_long_encode(1, 1, 176, 0, 1, 4, 2, 0, 0, 0, 0),
                m.command_ack_encode(400, 0, 0, 0, 255, 190),
                m.set_attitude_target_encode(0, 1, 1, 7, [0.9, 0.3, 0.3, 0.0], 0, 0, 0, 1.0),
                m.sys_status_encode(*([0] * 13)),
                m.statustext_encode(2, b"fuzz"),
                m.param_value_encode(b"MPC_THR_HOVER", 0.9, 9, 1, 0),
            ]
            out += [msg.pack(m) for msg in msgs]
    return out


class Mutator:
    """Seeded fuzz datagrams (see the module docstring)."""

    def __init__(self, seed: int, roll: float = MARKER, with_key: bool = True) -> None:
        self.rng = random.Random(seed)
        self.corpus = corpus(roll, (None, KEY, WRONG_KEY) if with_key else (None, WRONG_KEY))
        self.kinds = (
            (self.random_bytes, 3), (self.stx_run, 1), (self.valid, 2), (self.flip, 3),
            (self.truncate, 2), (self.tail, 1), (self.recrc, 4), (self.multi, 2),
        )  # fmt: skip
        self._table = [fn for fn, w in self.kinds for _ in range(w)]

    def __iter__(self) -> Iterator[bytes]:
        while True:
            yield self.rng.choice(self._table)()

    def random_bytes(self) -> bytes:
        r = self.rng
        return r.randbytes(r.randint(0, 48) if r.random() < 0.9 else r.randint(49, 600))

    def stx_run(self) -> bytes:
        r = self.rng
        return bytes(r.choice((0xFD, 0xFE)) for _ in range(r.randint(1, 40)))

    def valid(self) -> bytes:
        return self.rng.choice(self.corpus)

    def flip(self) -> bytes:
        b = bytearray(self.valid())
        for _ in range(self.rng.randint(1, 4)):
            b[self.rng.randrange(len(b))] ^= 1 << self.rng.randrange(8)
        return bytes(b)

    def truncate(self) -> bytes:
        b = self.valid()
        return b[: self.rng.randrange(len(b))]

    def tail(self) -> bytes:
        return self.valid() + self.rng.randbytes(self.rng.randint(1, 30))

    def recrc(self) -> bytes:
        """A MAVLink 2 frame with randomised header fields or payload and a *valid* CRC."""
        r = self.rng
        b = bytearray(self.valid())
        if b[0] != 0xFD:
            return bytes(b)
        what = r.randrange(6)
        if what == 0:  # length byte (the frame then ends elsewhere)
            b[1] = r.randrange(256)
        elif what == 1:  # incompatibility / compatibility flags
            b[2], b[3] = r.choice((0, 1, 2, 0xFF)), r.randrange(256)
        elif what == 2:  # a random known message id with this payload
            mid = r.choice(_IDS)
            b[7:10] = mid.to_bytes(3, "little")
        elif what == 3:  # system / component ids
            b[5], b[6] = r.choice((0, 1, 2, 255)), r.choice((0, 1, 190, 255))
        else:  # payload bytes, including non-finite floats
            plen = b[1]
            for _ in range(r.randint(1, 6)):
                k = 10 + r.randrange(max(plen, 1))
                if k < len(b) - 2:
                    b[k] = r.randrange(256)
            if plen >= 8 and r.random() < 0.5:
                k = 10 + 4 * r.randrange(plen // 4)
                b[k : k + 4] = struct.pack("<f", r.choice((math.nan, math.inf, -math.inf, 1e30)))
        plen = b[1]
        end = 10 + plen
        if end + 2 > len(b):
            b = b[:10] + b[10:].ljust(plen + 2, b"\x00")
        mid = b[7] | (b[8] << 8) | (b[9] << 16)
        crc = crc16_frame(bytes(b[1:end]), bytes((_CRC_EXTRA.get(mid, 0),)))
        b[end : end + 2] = crc.to_bytes(2, "little")
        if b[2] & 1:
            b = b[: end + 2] + b[end + 2 :].ljust(13, b"\x00")[: 13 if r.random() < 0.8 else 5]
        return bytes(b)

    def multi(self) -> bytes:
        return b"".join(self.rng.choice(self._table[:-2])() for _ in range(self.rng.randint(2, 5)))


# ---- the coordinator ------------------------------------------------------------------------


class _Crashes:
    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self.n = 0
        self.first = ""
        loop.set_exception_handler(self)

    def __call__(self, loop: asyncio.AbstractEventLoop, ctx: dict[str, Any]) -> None:
        self.n += 1
        self.first = self.first or f"{ctx.get('message')}: {ctx.get('exception')!r}"


def _udp(host: str = "127.0.0.1") -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((host, 0))
    s.setblocking(False)
    return s


async def _send_all(socks: list[socket.socket], port: int, gen: Iterator[bytes], n: int,
                    read: Any, deadline: float, extra: Any = None) -> tuple[int, int]:  # fmt: skip
    """Send ``n`` datagrams in bursts, each absorbed (``read()`` reaches the count) before the
    next; returns (sent, hangs). ``extra(k)`` may send interleaved valid traffic."""
    sent = hangs = 0
    base = read()
    dest = ("127.0.0.1", port)
    while sent < n and time.monotonic() < deadline:
        k = min(BURST, n - sent)
        for j in range(k):
            socks[(sent + j) % len(socks)].sendto(next(gen), dest)
        sent += k
        if extra is not None:
            extra(sent)
        t0 = time.monotonic()
        while read() - base < sent:
            if time.monotonic() - t0 > HANG_S:
                hangs += 1
                base = read() - sent  # give up on this burst, keep counting the rest
                break
            await asyncio.sleep(0)
    return sent, hangs


@contextlib.contextmanager
def _vehiclesim(remote_port: int) -> Iterator[subprocess.Popen[bytes]]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "vehiclesim", "--count", "1", "--bind-port-base", "0",
         "--remote-port-base", str(remote_port), "--quiet"],
        stdout=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        yield proc
    finally:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()


async def fuzz_coordinator(n_foreign: int, n_peer: int, seed: int, deadline: float) -> dict:
    from coordinator.link.flight import AttitudeTarget, FlightConfig
    from coordinator.link.linkconfig import LinkConfig
    from coordinator.link.profiles import autopilot_for
    from coordinator.link.vehicle import VehicleLink

    loop = asyncio.get_running_loop()
    crashes = _Crashes(loop)
    out: dict[str, Any] = {}
    # 1. foreign fuzz at a link flying a vehiclesim vehicle
    link = VehicleLink("udpin:127.0.0.1:0", LinkConfig(target_system=1))
    await link.open()
    port = link.transport.local_address[1]  # type: ignore[index]
    foreign = [_udp() for _ in range(FOREIGN_PORTS)]
    spoofed = [0]

    def watch() -> None:
        if abs(link.state.euler_rad[0] - MARKER) < 1e-4:
            spoofed[0] += 1

    try:
        with _vehiclesim(port):
            await link.wait_heartbeat(15.0)
            peer0 = link.transport.peer
            ap = autopilot_for(link, FlightConfig(hover_thrust=0.5))
            await ap.request_streams(50.0)
            await ap.prepare_offboard(AttitudeTarget(thrust_norm=0.0))
            await ap.arm()
            link.on_telemetry = watch

            async def fly() -> None:
                while True:
                    z = -link.state.pos_ned_m[2]
                    ap.send_attitude_target((1.0, 0.0, 0.0, 0.0), 1.0 + 0.3 * (2.0 - z))
                    await asyncio.sleep(0.02)

            flyer = loop.create_task(fly())
            await asyncio.sleep(3.0)
            mode0, alt0_m = link.state.mode, -link.state.pos_ned_m[2]
            lost = [0]
            link.lost_callbacks.append(lambda _l, is_lost: lost.__setitem__(0, lost[0] + is_lost))
            c0 = link.codec.counters.datagrams_in
            r0 = link.transport.counters.reads
            t0 = time.perf_counter()
            tc = link.transport.counters
            sent, hangs = await _send_all(
                foreign, port, iter(Mutator(seed)), n_foreign, lambda: tc.foreign, deadline
            )
            dt = time.perf_counter() - t0
            await asyncio.sleep(0.2)
            alt_m = -link.state.pos_ned_m[2]
            flyer.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await flyer
            leaked = 0
            for s in foreign:
                with contextlib.suppress(BlockingIOError):
                    while True:
                        leaked += len(s.recv(4096))
            vehicle_dgrams = link.codec.counters.datagrams_in - c0
            out["coordinator_foreign"] = {
                "sent": sent, "foreign_counted": tc.foreign, "reads": tc.reads - r0,
                "vehicle_datagrams": vehicle_dgrams, "bytes_to_foreign_ports": leaked,
                "peer_moved": link.transport.peer != peer0, "spoofed_states": spoofed[0],
                "mode_at_start": mode0, "altitude_at_start_m": round(alt0_m, 2),
                "altitude_m": round(alt_m, 2), "mode": link.state.mode, "hangs": hangs,
                "heartbeat_losses": lost[0],
                "rate_per_s": round(sent / dt),
            }  # fmt: skip
    finally:
        await link.close()
        for s in foreign:
            s.close()
    # 2. fuzz from the peer's own address (a scripted vehicle), plain then signed
    for signed in (False, True):
        key = KEY if signed else None
        link = VehicleLink("udpin:127.0.0.1:0", LinkConfig(target_system=1, signing_key=key))
        await link.open()
        port = link.transport.local_address[1]  # type: ignore[index]
        vs = _udp()
        vm = _mav(1, 1, key)
        hb = vm.heartbeat_encode(2, 12, 0x81, 0, 4, 3)
        try:
            vs.sendto(hb.pack(vm), ("127.0.0.1", port))
            await link.wait_heartbeat(2.0)
            tc, cc = link.transport.counters, link.codec.counters
            r0, d0 = tc.reads, cc.datagrams_in
            t0 = time.perf_counter()
            n_hb = [0]

            def beat(k: int, vs: socket.socket = vs, vm: Any = vm, hb: Any = hb,
                     port: int = port, n_hb: list[int] = n_hb) -> None:  # fmt: skip
                vs.sendto(hb.pack(vm), ("127.0.0.1", port))
                n_hb[0] += 1

            sent, hangs = await _send_all(
                [vs], port, iter(Mutator(seed + 1 + signed)), n_peer,
                lambda tc=tc, n_hb=n_hb: tc.reads - n_hb[0], deadline, beat,
            )  # fmt: skip
            dt = time.perf_counter() - t0
            sig = link.codec.signing.counters if link.codec.signing else None
            out["coordinator_peer_signed" if signed else "coordinator_peer"] = {
                "sent": sent + n_hb[0], "reads": tc.reads - r0,
                "codec_datagrams": cc.datagrams_in - d0, "foreign": tc.foreign,
                "frames_in": cc.frames_in, "bad_data": cc.bad_data, "truncated": cc.truncated,
                "foreign_ids": cc.foreign_ids, "hangs": hangs, "rate_per_s": round(sent / dt),
                **({"signing_" + k: v for k, v in vars(sig).items()} if sig else {}),
            }  # fmt: skip
        finally:
            await link.close()
            vs.close()
    out["coordinator_crashes"] = crashes.n
    if crashes.first:
        out["coordinator_first_crash"] = crashes.first
    return out


# ---- vehiclesim ------------------------------------------------------------------------------


def fuzz_vehiclesim(n_foreign: int, n_peer: int, seed: int, deadline: float) -> dict:
    from vehiclesim.fleet import Fleet
    from vehiclesim.fleetconfig import FleetConfig

    gcs = _udp()
    gcs.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    fleet = Fleet(FleetConfig(count=1, bind_port_base=0, remote_port_base=gcs.getsockname()[1]))
    ep = fleet.endpoints[0]
    dest = ("127.0.0.1", fleet.ports[0])
    gm = _mav(255, 190)
    out: dict[str, Any] = {}
    crashes, first = 0, ""

    def drain_gcs() -> None:
        with contextlib.suppress(BlockingIOError):
            while True:
                gcs.recv(65535)

    resets = 0

    def run(
        socks: list[socket.socket], gen: Iterator[bytes], n: int, keep_signing_off: bool = False
    ) -> tuple[int, int, float]:
        nonlocal crashes, first, resets
        sent = read = 0
        t0 = time.perf_counter()
        while sent < n and time.monotonic() < deadline:
            k = min(BURST, n - sent)
            for j in range(k):
                socks[(sent + j) % len(socks)].sendto(next(gen), dest)
            sent += k
            try:
                got = 0
                t_burst = time.monotonic()
                while got < k and time.monotonic() - t_burst < HANG_S:
                    got += ep.poll(fleet.now_s)
                read += got
                fleet.step(1)
                if keep_signing_off and ep.signing is not None:
                    # a fuzzed SETUP_SIGNING turned signing on (PX4 would too): off again, so
                    # that the rest of the peer's fuzz still reaches every handler
                    ep.enable_signing(bytes(32))
                    resets += 1
            except Exception as exc:  # a crash: counted, reported
                crashes += 1
                first = first or repr(exc)
            drain_gcs()
        return sent, read, time.perf_counter() - t0

    try:
        gcs.sendto(gm.heartbeat_encode(6, 8, 0, 0, 4, 3).pack(gm), dest)
        fleet.step(2)
        remote0 = ep.remote
        ep.enable_signing(KEY)
        mode0, armed0 = ep.ap.mode.name, ep.ap.armed
        foreign = [_udp() for _ in range(FOREIGN_PORTS)]
        # a foreign process without the key (one with it is the vehicle's owner: signing
        # authenticates the key, not an address, and PX4 takes commands from any address)
        sent, read, dt = run(foreign, iter(Mutator(seed + 3, with_key=False)), n_foreign)
        out["vehiclesim_foreign_signed"] = {
            "sent": sent, "read": read, "remote_moved": ep.remote != remote0,
            "mode_changed": ep.ap.mode.name != mode0, "armed_changed": ep.ap.armed != armed0,
            "rate_per_s": round(sent / dt),
            **{k: v for k, v in sorted(ep.counters.items()) if k != "send_error"},
        }  # fmt: skip
        for s in foreign:
            s.close()
        ep.enable_signing(bytes(32))  # off: the peer's fuzz reaches every handler
        ep.counters.clear()
        sent, read, dt = run([gcs], iter(Mutator(seed + 4)), n_peer, keep_signing_off=True)
        out["vehiclesim_peer"] = {
            "sent": sent, "read": read, "rate_per_s": round(sent / dt),
            "signing_turned_on_by_fuzz": resets,
            "state_finite": bool(all(map(math.isfinite, fleet.state.ravel().tolist()))),
            **{k: v for k, v in sorted(ep.counters.items()) if k != "send_error"},
        }  # fmt: skip
    finally:
        fleet.close()
        gcs.close()
    out["vehiclesim_crashes"] = crashes
    if first:
        out["vehiclesim_first_crash"] = first
    return out


# ---- what the protection costs on the hot path (loop-thread CPU, min over repeats) ------------


def _cpu_us(fn: Any, reps: int = 15) -> float:
    best = math.inf
    for _ in range(reps):
        t0 = time.thread_time()
        fn()
        best = min(best, (time.thread_time() - t0) * 1e6)
    return best


def costs() -> dict:
    """Per datagram drained by the UDP transport, from the peer and from a foreign address (the
    same socket, the same frames); per second of one vehicle's ATTITUDE + LOCAL_POSITION_NED at
    50 Hz (one datagram per tick, 101 frames with the heartbeat) through ``VehicleLink._on_data``,
    unsigned and signed; per SET_ATTITUDE_TARGET encoded, unsigned and signed."""
    from coordinator.link.connection import ConnectionSpec
    from coordinator.link.linkconfig import LinkConfig
    from coordinator.link.udp import UdpTransport
    from coordinator.link.vehicle import VehicleLink

    out: dict[str, float] = {}

    async def drain(foreign: bool, n: int = 1000) -> float:
        t = UdpTransport(ConnectionSpec("udpin", "127.0.0.1", 0), lambda d, g: None)
        await t.open()
        port = t.local_address[1]  # type: ignore[index]
        mav = _mav(1, 1)
        att = mav.attitude_encode(1, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav)
        peer, other = _udp(), _udp()
        peer.sendto(mav.heartbeat_encode(2, 12, 0x59, 0, 3, 3).pack(mav), ("127.0.0.1", port))
        await asyncio.sleep(0.05)
        t._read_ready()
        src = other if foreign else peer
        best = math.inf
        for _ in range(15):
            for _ in range(n):
                src.sendto(att, ("127.0.0.1", port))
            c = t.counters
            r0 = c.reads
            t0 = time.thread_time()
            while True:
                k = c.reads
                t._read_ready()
                if c.reads == k:
                    break
            got = c.reads - r0
            if got >= n // 2:
                best = min(best, (time.thread_time() - t0) / got * 1e6)
        t.close()
        peer.close()
        other.close()
        return best

    out["drain_peer_us"] = asyncio.run(drain(False))
    out["drain_foreign_us"] = asyncio.run(drain(True))

    def second(key: bytes | None) -> list[bytes]:
        m = _mav(1, 1, key)
        d = [m.heartbeat_encode(2, 12, 0x59, 0, 3, 3).pack(m)]
        for k in range(50):
            d.append(m.attitude_encode(k, 0.01, 0.02, 0.3, 0, 0, 0.1).pack(m)
                     + m.local_position_ned_encode(k, 1, 2, -3, 0, 0, 0).pack(m))  # fmt: skip
        return d

    for key, name in ((None, "unsigned"), (KEY, "signed")):
        best = math.inf
        for _ in range(15):
            link = VehicleLink("udpin:127.0.0.1:0", LinkConfig(target_system=1, signing_key=key))
            data = second(key)  # fresh timestamps: a repeat would be a replay
            t0 = time.thread_time()
            for x in data:
                link._on_data(x, True)
            best = min(best, (time.thread_time() - t0) * 1e6)
            assert link.codec.counters.frames_in == 101
        out[f"receive_vehicle_second_{name}_us"] = best
        link = VehicleLink("udpin:127.0.0.1:0", LinkConfig(target_system=1, signing_key=key))
        enc = link.codec.encode_set_attitude_target

        def encode_2000(enc: Any = enc) -> None:
            for _ in range(2000):
                enc(1, 1, 1, 7, (1.0, 0, 0, 0), (0, 0, 0), 0.5)

        out[f"encode_setpoint_{name}_us"] = _cpu_us(encode_2000) / 2000
    return {k: round(v, 2) for k, v in out.items()}


def run(datagrams: int = 1_000_000, seed: int = 16, time_limit_s: float = 900.0) -> dict:
    """Fuzz both targets with ``datagrams`` each (half foreign, half from the peer; the peer's
    half split between the plain and the signed link at the coordinator)."""
    deadline = time.monotonic() + time_limit_s
    half = datagrams // 2
    t0 = time.perf_counter()
    out = asyncio.run(fuzz_coordinator(half, half // 2, seed, deadline))
    out.update(fuzz_vehiclesim(half, half, seed, deadline))
    out["seconds"] = round(time.perf_counter() - t0, 1)
    out["timed_out"] = time.monotonic() > deadline
    return out


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m bench.fuzz_links")
    p.add_argument("--datagrams", type=int, default=1_000_000, help="per target (default 10^6)")
    p.add_argument("--seed", type=int, default=16)
    p.add_argument("--time-limit", type=float, default=900.0, help="seconds in all")
    p.add_argument("--costs-only", action="store_true", help="only the hot-path costs")
    a = p.parse_args(argv)
    print("hot-path costs (loop-thread CPU, us):", costs(), flush=True)
    if a.costs_only:
        return
    res = run(a.datagrams, a.seed, a.time_limit)
    for k, v in res.items():
        if isinstance(v, dict):
            print(f"{k}:")
            for kk, vv in v.items():
                print(f"    {kk}: {vv}")
        else:
            print(f"{k}: {v}")


if __name__ == "__main__":
    main(sys.argv[1:])
