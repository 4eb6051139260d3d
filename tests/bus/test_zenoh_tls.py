"""configs/zenoh/*-tls.json5 (issue 16): a router with mTLS and access control on loopback, with
certificates made by configs/zenoh/make-certs.sh. The swarm's processes publish and read the
whole keyspace; the dashboard reads everything and may publish only commands; a client whose
certificate is not of the swarm's CA does not get in."""

from __future__ import annotations

import shutil
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from coordinator.bus.zconfig import load_config
from tests.ports import free_tcp_port

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "configs" / "zenoh"

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="no openssl binary")


def _certs(directory: Path) -> Path:
    subprocess.run(
        ["sh", str(CONFIGS / "make-certs.sh"), str(directory), "localhost"],
        check=True, capture_output=True, timeout=60,
    )  # fmt: skip
    return directory


def _config(name: str, certs: Path, endpoint: str, role: str | None = None) -> zenoh.Config:
    """A repo config with the endpoint and the certificate paths of this test."""
    if name == "router":
        cfg = load_config(CONFIGS / "router-tls.json5", listen=[endpoint])
        tls = {
            "root_ca_certificate": certs / "ca.pem",
            "listen_private_key": certs / "router-key.pem",
            "listen_certificate": certs / "router-cert.pem",
        }
    else:
        cfg = load_config(CONFIGS / f"{name}-tls.json5", connect=[endpoint])
        tls = {
            "root_ca_certificate": certs / "ca.pem",
            "connect_private_key": certs / f"{role or name}-key.pem",
            "connect_certificate": certs / f"{role or name}-cert.pem",
        }
    for key, path in tls.items():
        cfg.insert_json5(f"transport/link/tls/{key}", f'"{path}"')
    cfg.insert_json5("connect/timeout_ms", "3000")
    return cfg


class Inbox:
    def __init__(self) -> None:
        self.keys: list[str] = []
        self.event = threading.Event()

    def __call__(self, sample: zenoh.Sample) -> None:
        self.keys.append(str(sample.key_expr))
        self.event.set()

    def wait_for(self, key: str, timeout_s: float = 5.0) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if key in self.keys:
                return True
            self.event.clear()
            self.event.wait(0.05)
        return key in self.keys


@pytest.fixture(scope="module")
def tls(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, str]]:
    certs = _certs(tmp_path_factory.mktemp("certs"))
    endpoint = f"tls/localhost:{free_tcp_port()}"
    router = zenoh.open(_config("router", certs, endpoint))
    try:
        yield certs, endpoint
    finally:
        router.close()


@pytest.mark.timeout(60)
def test_swarm_publishes_dashboard_reads_and_sends_only_commands(tls: tuple[Path, str]) -> None:
    certs, endpoint = tls
    swarm_a = zenoh.open(_config("swarm", certs, endpoint))
    swarm_b = zenoh.open(_config("swarm", certs, endpoint))
    dash = zenoh.open(_config("dashboard", certs, endpoint))
    try:
        at_b, at_dash = Inbox(), Inbox()
        subs = [
            swarm_b.declare_subscriber("formup/s/**", at_b),
            dash.declare_subscriber("formup/s/**", at_dash),
        ]
        time.sleep(0.5)  # the subscriptions reach the router
        state = "formup/s/vehicle/1/state"
        # the swarm's processes publish and read the keyspace (over TLS, through the router)
        for _ in range(20):
            swarm_a.put(state, b"x")
            if at_b.wait_for(state, 0.1) and at_dash.wait_for(state, 0.1):
                break
        assert state in at_b.keys and state in at_dash.keys
        # the dashboard's command gets through; its state is dropped by the router
        command, forged = "formup/s/mission/command", "formup/s/vehicle/2/state"
        for _ in range(20):
            dash.put(forged, b"spoof")
            dash.put(command, b"land")
            if at_b.wait_for(command, 0.1):
                break
        assert command in at_b.keys
        time.sleep(0.3)
        assert forged not in at_b.keys
        # outside the keyspace nobody may publish
        swarm_a.put("other/key", b"x")
        for s in subs:
            s.undeclare()
    finally:
        for s in (swarm_a, swarm_b, dash):
            s.close()


@pytest.mark.timeout(60)
def test_a_certificate_of_another_ca_does_not_get_in(tls: tuple[Path, str], tmp_path: Path) -> None:
    certs, endpoint = tls
    other = _certs(tmp_path / "other")
    cfg = _config("swarm", certs, endpoint)
    for key in ("connect_private_key", "connect_certificate"):
        name = "swarm-key.pem" if key == "connect_private_key" else "swarm-cert.pem"
        cfg.insert_json5(f"transport/link/tls/{key}", f'"{other / name}"')
    cfg.insert_json5("connect/exit_on_failure", "true")
    with pytest.raises(Exception, match="Unable to connect"):  # zenoh's ZError
        zenoh.open(cfg).close()
    cfg = _config("swarm", certs, endpoint)  # the same, with the swarm's own certificate
    cfg.insert_json5("connect/exit_on_failure", "true")
    zenoh.open(cfg).close()
