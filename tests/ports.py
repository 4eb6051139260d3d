"""Free loopback ports for tests (one helper for every test that starts a real peer).

Ports are bound and released, so another process could take them in between: callers start
their peer right away, and ports are drawn at random to keep parallel test workers apart, below
the kernel's ephemeral range (``/proc/sys/net/ipv4/ip_local_port_range``, 32768-60999 by
default). A port drawn inside it could be handed, between the draw and the peer's bind, to any
socket bound to port 0 or any outgoing connection (a fresh-clone run: formup could not listen on
UDP 45214, drawn a few seconds before).

Each pytest process draws from its own slice of that range (:func:`_slice`): ``make test`` runs
the real-time lane and three sim-time workers at once, and two of them drawing overlapping blocks
in the same second is a collision no bind check catches (a fresh-clone run: a vehiclesim of
tests/integration/test_check.py and an agent of tests/integration/test_e2e.py's distributed
swarm, in the two lanes, met on UDP 26095; both tests failed).
"""

from __future__ import annotations

import os
import random
import socket
import time

#: the lowest port drawn (above the well-known defaults the suite also uses: PX4's 14540-14580,
#: 14550, 18570, Zenoh's 7447)
LOW_PORT = 20000


def _draw_end() -> int:
    """One past the highest port drawn: the start of the kernel's ephemeral range."""
    try:
        with open("/proc/sys/net/ipv4/ip_local_port_range") as f:
            low = int(f.read().split()[0])
    except (OSError, ValueError, IndexError):
        low = 32768  # Linux's default, and what the other systems' ranges stay clear of mostly
    return max(low, LOW_PORT + 1000)


#: the slices the drawn range is cut into: the real-time lane (no xdist worker) and up to
#: ``SLICES - 1`` xdist workers (gw0, gw1, ...; further workers share slices, modulo)
SLICES = 8


def _slice() -> tuple[int, int]:
    """[low, end) of this pytest process's ports: slice 0 without an xdist worker
    (``PYTEST_XDIST_WORKER`` unset), else 1 + the worker's number (modulo ``SLICES - 1``)."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    k = 1 + int(worker[2:]) % (SLICES - 1) if worker[2:].isdigit() else 0
    width = (_draw_end() - LOW_PORT) // SLICES
    return LOW_PORT + k * width, LOW_PORT + (k + 1) * width


def _free_block(kind: int, n: int, attempts: int) -> int:
    rng = random.Random(os.getpid() ^ time.monotonic_ns())
    low, end = _slice()
    for _ in range(attempts):
        base = rng.randrange(low, end - n)
        socks: list[socket.socket] = []
        try:
            for k in range(n):
                s = socket.socket(socket.AF_INET, kind)
                socks.append(s)
                s.bind(("127.0.0.1", base + k))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError(f"no block of {n} free ports found")


def free_tcp_port(attempts: int = 200) -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (below the ephemeral range)."""
    return _free_block(socket.SOCK_STREAM, 1, attempts)


def free_udp_block(n: int, attempts: int = 200) -> int:
    """Base of ``n`` consecutive UDP ports on 127.0.0.1 that are free (bound and released),
    below the ephemeral range."""
    return _free_block(socket.SOCK_DGRAM, n, attempts)


def udp_bound(port: int) -> bool:
    """Whether a process already listens on 127.0.0.1:``port`` (UDP)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return True
    return False
