"""SETUP_SIGNING against the real SITLs (docs/signing.md): the autopilot takes the key over an
unsigned link, signs everything afterwards and drops unsigned commands; a formup link with the
key locks on its signed HEARTBEAT and gets its commands acknowledged; the all-zero key, signed,
turns signing off. Runs one SITL at a time on its default ports; skipped when none is found
(FORMUP_PX4_SITL / FORMUP_ARDUPILOT_SITL, or ../shared/ next to the repository)."""

from __future__ import annotations

import asyncio
import os
import subprocess
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from coordinator.link.linkconfig import LinkConfig
from coordinator.link.linkerrors import CommandTimeout
from coordinator.link.vehicle import VehicleLink
from mavcodec.signing import timestamp_of

ROOT = Path(__file__).resolve().parents[2]
KEY = bytes.fromhex("3a" * 32)

pytestmark = [pytest.mark.sitl, pytest.mark.xdist_group("sitl")]

#: ArduCopter SITL runs this many times faster than real time (``SPEEDUP``): its start-up (EKF
#: origin ~18 s, ready ~40 s of its own time) then takes a third of the wall time; every figure
#: the tests read is counted on its own clock
ARDUPILOT_SPEEDUP = 3


def _find(env: str, name: str) -> Path | None:
    candidates = (
        os.environ.get(env),
        ROOT.parent / "shared" / name,
        ROOT.parents[1] / "shared" / name,
    )
    for p in candidates:
        if p and (Path(p) / "start.sh").is_file():
            return Path(p)
    return None


@contextmanager
def _sitl(kind: str, run_dir: Path) -> Iterator[str]:
    path = _find("FORMUP_PX4_SITL" if kind == "px4" else "FORMUP_ARDUPILOT_SITL",
                 "px4-sitl" if kind == "px4" else "ardupilot-sitl")  # fmt: skip
    if path is None:
        pytest.skip(f"no {kind} SITL (set FORMUP_{'PX4' if kind == 'px4' else 'ARDUPILOT'}_SITL)")
    env = dict(os.environ)
    if kind == "ardupilot":
        env["UDP_BASE"] = "14540"  # SERIAL1 -> udpin:127.0.0.1:14540 (not SERIAL0: USB-like)
        env["SPEEDUP"] = str(ARDUPILOT_SPEEDUP)
    subprocess.run([str(path / "start.sh"), "1", str(run_dir)], check=True, env=env,
                   capture_output=True, timeout=60)  # fmt: skip
    try:
        yield "udpin:127.0.0.1:14540"
    finally:
        subprocess.run([str(path / "stop.sh"), str(run_dir)], capture_output=True, timeout=60)


def _signed_frames(link: VehicleLink) -> dict[str, int]:
    c = {"signed": 0, "unsigned": 0}

    def on(m: Any) -> None:
        h = getattr(m, "_header", None)
        c["signed" if h is not None and h.incompat_flags & 1 else "unsigned"] += 1

    link.listeners.append(on)
    return c


async def _acked(link: VehicleLink) -> bool:
    try:  # MAV_CMD_REQUEST_MESSAGE AUTOPILOT_VERSION: harmless, answered by both
        await link.command_long(512, (148,), timeout_s=0.5, attempts=3)
    except CommandTimeout:
        return False
    return True


async def _sequence(conn: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    link = VehicleLink(conn, LinkConfig(target_system=1))
    try:
        await link.connect(30.0)
        out["unsigned_acked_before"] = await _acked(link)
        link.send(mavlink.MAVLink_setup_signing_message(1, 1, KEY, timestamp_of(time.time())))
        await asyncio.sleep(1.5)
        seen = _signed_frames(link)
        await asyncio.sleep(1.5)
        out["after"] = dict(seen)
        out["unsigned_acked_after"] = await _acked(link)
    finally:
        await link.close()
    link = VehicleLink(conn, LinkConfig(target_system=1, signing_key=KEY))
    try:
        await link.connect(10.0)
        out["signed_acked"] = await _acked(link)
        out["signing"] = dict(vars(link.codec.signing.counters))  # type: ignore[union-attr]
        link.send(mavlink.MAVLink_setup_signing_message(1, 1, bytes(32), 0))
        await asyncio.sleep(1.0)
    finally:
        await link.close()
    link = VehicleLink(conn, LinkConfig(target_system=1))
    try:
        await link.connect(10.0)
        out["unsigned_acked_at_end"] = await _acked(link)
    finally:
        await link.close()
    return out


@pytest.mark.timeout(150)
@pytest.mark.parametrize("kind", ["px4", "ardupilot"])
def test_setup_signing_on_the_real_autopilot(kind: str, tmp_path: Path) -> None:
    with _sitl(kind, tmp_path / kind) as conn:
        r = asyncio.run(_sequence(conn))
    print(kind, r)
    assert r["unsigned_acked_before"]
    assert r["after"]["signed"] > 0 and r["after"]["unsigned"] == 0  # it signs everything
    assert not r["unsigned_acked_after"]  # and drops our unsigned command
    assert r["signed_acked"]
    assert r["signing"]["accepted"] > 0 and r["signing"]["bad_signature"] == 0
    assert r["unsigned_acked_at_end"]  # the zero key, signed, turned signing off
