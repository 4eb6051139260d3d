"""What a networked run records, and where: ``runs/<UTC timestamp>/`` or ``--record DIR``.

* one tlog per vehicle link (:class:`coordinator.link.tlog.TlogSet`, in this process: the link's
  bytes are only here);
* the bus recording ``bus.mcap``, written by a ``formup record`` child process connected to
  this process's Zenoh endpoints, so decoding and compressing thousands of messages a second
  never runs on the control loop's core or holds its GIL. The child stops when asked
  (:meth:`RunRecording.close`, SIGINT) or when its parent is gone (``--parent``: a killed run
  still leaves a complete MCAP);
* at the end, ``flight.npz``/``flight.csv`` (the supervisor's 20 Hz recording), as before.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path

from coordinator.link.tlog import TlogSet

#: the directory under which runs record by default (relative to the working directory)
RUNS_DIR = "runs"
MCAP_NAME = "bus.mcap"


def new_run_dir(base: str | Path = RUNS_DIR) -> Path:
    """``base/<YYYYmmdd-HHMMSS>`` (UTC; ``-2``, ``-3``... if taken), created."""
    stamp = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
    root = Path(base)
    for k in range(1, 1000):
        d = root / (stamp if k == 1 else f"{stamp}-{k}")
        try:
            d.mkdir(parents=True)
            return d
        except FileExistsError:
            continue
    raise FileExistsError(f"{root}/{stamp}: too many runs in one second")


class RunRecording:
    """The recording of one run in :attr:`directory` (tlogs here, the MCAP in a child)."""

    def __init__(self, directory: Path, flush_s: float = 0.5) -> None:
        self.directory = directory
        self.tlogs = TlogSet(directory, flush_s=flush_s)
        self.recorder: subprocess.Popen[str] | None = None
        self.recorder_lines: list[str] = []

    def on_link(self, link: object) -> None:
        """``LinkConfig.on_link``: log this link's frames."""
        self.tlogs.attach(link)

    def start_bus_recorder(
        self, swarm: str, zenoh_path: str | Path, endpoints: Sequence[str],
        mode: str | None = None, ready_timeout_s: float = 10.0,
    ) -> None:  # fmt: skip
        """Start ``formup record`` on ``endpoints`` and wait until it is subscribed."""
        argv = [
            sys.executable, "-m", "coordinator", "record", "--swarm", swarm,
            "--out", str(self.directory), "--zenoh", str(zenoh_path), "--listen-none",
            "--parent", str(os.getpid()),
        ]  # fmt: skip
        for e in endpoints:
            argv += ["--connect", e]
        if mode:
            argv += ["--mode", mode]
        # its own session: a Ctrl-C at the terminal stops the run (which then lands every
        # vehicle, still recorded), not the recorder; close() stops it at the end
        proc = subprocess.Popen(
            argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            stdin=subprocess.DEVNULL, start_new_session=True,
        )  # fmt: skip
        self.recorder = proc
        ready = threading.Event()

        def read() -> None:
            assert proc.stdout is not None
            for line in proc.stdout:
                self.recorder_lines.append(line.rstrip())
                if line.startswith("recording "):
                    ready.set()
            ready.set()

        threading.Thread(target=read, name="formup-recorder-out", daemon=True).start()
        if not ready.wait(ready_timeout_s) or proc.poll() is not None:
            tail = " / ".join(self.recorder_lines[-3:]) or "no output"
            print(f"bus recorder not recording after {ready_timeout_s:.0f} s ({tail}); the "
                  "tlogs are still written", flush=True)  # fmt: skip

    def close(self, timeout_s: float = 10.0) -> list[Path]:
        """Flush and close the tlogs, stop the recorder (it writes the MCAP's summary); the
        files written."""
        self.tlogs.close()
        out = list(self.tlogs.paths())
        p = self.recorder
        if p is not None:
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    p.send_signal(signal.SIGINT)
                try:
                    p.wait(timeout_s)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(5)
            mcap = self.directory / MCAP_NAME
            if mcap.exists():
                out.append(mcap)
        return out
