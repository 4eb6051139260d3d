"""Free loopback ports for tests (one helper for every test that starts a real peer).

Ports are bound and released, so another process could take them in between: callers start
their peer right away, and blocks are drawn at random to keep parallel test workers apart.
"""

from __future__ import annotations

import os
import random
import socket
import time


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def free_udp_block(n: int, attempts: int = 200) -> int:
    """Base of ``n`` consecutive UDP ports on 127.0.0.1 that are free (bound and released)."""
    rng = random.Random(os.getpid() ^ time.monotonic_ns())
    for _ in range(attempts):
        base = rng.randrange(20000, 60000 - n)
        socks: list[socket.socket] = []
        try:
            for k in range(n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", base + k))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError(f"no block of {n} free UDP ports found")


def udp_bound(port: int) -> bool:
    """Whether a process already listens on 127.0.0.1:``port`` (UDP)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return True
    return False
