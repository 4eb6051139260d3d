"""Fixtures that run ``python -m vehiclesim`` as a subprocess on free UDP ports."""

from __future__ import annotations

import contextlib
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass

import pytest

from tests.ports import free_udp_block


def free_udp_range(count: int) -> int:
    """A base port such that base .. base + count - 1 are free for UDP on 127.0.0.1 now."""
    return free_udp_block(count)


@dataclass
class SimProcess:
    proc: subprocess.Popen
    bind_base: int
    remote_base: int
    count: int
    lines: list[str]


@contextlib.contextmanager
def run_vehiclesim(count: int = 1, *extra: str, timeout_s: float = 15.0) -> Iterator[SimProcess]:
    """Start vehiclesim on free ports; stop it on exit."""
    bind_base = free_udp_range(count)
    remote_base = free_udp_range(count)
    cmd = [sys.executable, "-m", "vehiclesim", "--count", str(count)]
    cmd += ["--bind-port-base", str(bind_base), "--remote-port-base", str(remote_base), *extra]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    deadline = time.monotonic() + timeout_s
    try:
        assert proc.stdout is not None
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                raise RuntimeError(
                    f"vehiclesim exited: {proc.stderr.read() if proc.stderr else ''}"
                )
            lines.append(line.rstrip())
            if line.startswith("vehiclesim ready"):
                break
        yield SimProcess(proc, bind_base, remote_base, count, lines)
    finally:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.fixture
def vehiclesim_factory():
    """``with vehiclesim_factory(count, *args) as sim: ...``"""
    return run_vehiclesim


@pytest.fixture(scope="session")
def flights(tmp_path_factory: pytest.TempPathFactory):
    """``flights(topology, autopilot)``: the paper scenario's short mission
    (``e2e_helpers.MISSIONS[topology]``) flown on sim time the first time it is asked for (one
    swarm at a time, never several at once), the same :class:`~e2e_helpers.Flight` afterwards;
    the directed cycle with PX4 runs ``--record``. Per session (per xdist worker: the tests
    that read it are in the group "flights"), so test_e2e and test_spoof share its flights."""
    from tests.integration.e2e_helpers import Flight, fly

    tmp = tmp_path_factory.mktemp("e2e-flights")
    done: dict[tuple[str, str], Flight] = {}

    def get(topology: str, autopilot: str) -> Flight:
        key = (topology, autopilot)
        if key not in done:
            done[key] = fly(tmp, topology, autopilot, sync=True,
                            record=key == ("directed_cycle", "px4"))  # fmt: skip
        return done[key]

    return get
