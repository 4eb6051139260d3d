"""``formup demo`` on a real terminal: tmux runs the demo (free UDP ports, a free Zenoh port, a
one-step mission) in a 160x50 pane, so stdout is a tty and the Textual dashboard takes the
screen while the supervisor flies on its background thread.

Read off the screen (``capture-pane``): the fleet table lists the 3 vehicles flying the law
(mode OFFBOARD, armed, at the swarm's 2 m altitude) with each one's formation error under 5 cm,
and the formation plot's max and the centroid plot's |pc - r| agree. Then ``q``: the app closes,
the supervisor stops and lands every vehicle ("vehicle i: landed"), and the per-phase table and
the dashboard's control-loop figures are printed on the normal screen; the demo exits 0.
"""

from __future__ import annotations

import contextlib
import os
import re
import shlex
import shutil
import signal
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.integration.e2e_helpers import PY, ROOT, parse_phase_table, write_swarm_files

TMUX = shutil.which("tmux")
pytestmark = [
    pytest.mark.skipif(
        TMUX is None, reason="tmux is not installed (apt-get install tmux; `make test` installs it)"
    ),
]

COLS, ROWS = 160, 50
ALTITUDE_M = 2.0
#: a formed formation: every vehicle within this of its slot about the centroid (m)
FORMED_M = 0.05
#: the mission: form about the origin, long enough that only ``q`` ends it
STEPS = ({"kind": "form", "duration_s": 90.0, "centroid_m": [0.0, 0.0]},)
#: where the vehicles start (NED, m): 0.2-0.4 m from their triangle slots about the origin
#: (vehicle 1 ahead at (0.58, 0), 2 and 3 at (-0.29, +-0.5)), the centroid 0.1 m off, so the
#: screen shows the formation converging and then formed sooner than from the paper's 1-2 m
#: offsets (issue 11: the suite stays short; the dashboard is what this test reads)
POSITIONS_NED_M = ((0.9, 0.1, 0.0), (-0.6, 0.6, 0.0), (-0.6, -0.6, 0.0))
EXIT_MARK = "formup-demo-exit"

_NUM = r"(-?\d+\.\d+|nan|-)"
#: a fleet-table row: id, health, mode, armed, x, y, alt, speed, err, hb, battery
_ROW = re.compile(
    rf"│ (?P<id>\d+)\*?\s+(?P<health>ok|warn|bad|lost)\s+(?P<mode>\S+)\s+(?P<armed>yes|no)\s+"
    rf"{_NUM}\s+{_NUM}\s+(?P<alt>{_NUM[1:-1]})\s+{_NUM}\s+(?P<err>{_NUM[1:-1]})\s"
)
_FORM_PLOT = re.compile(r"formation m ━max (?P<max>\d+\.\d+) ━rms (?P<rms>\d+\.\d+)")
_CENTROID_PLOT = re.compile(r"centroid m ━\|pc-r\| (?P<err>\d+\.\d+)")
_DASH_LINE = re.compile(
    r"dashboard: (?P<redraws>\d+) redraws, (?P<metrics>\d+) metrics; worst loop latency "
    r"\(median\) (?P<lat>\d+\.\d+) ms, worst jitter (?P<jit>\d+\.\d+) ms"
)


@dataclass(frozen=True)
class FleetRow:
    vehicle_id: str
    health: str
    mode: str
    armed: bool
    alt_m: float
    err_m: float


def _float(text: str) -> float:
    return float(text) if re.fullmatch(r"-?\d+\.\d+", text) else float("nan")


def fleet_rows(screen: str) -> dict[str, FleetRow]:
    """The fleet table's rows on a captured screen, by vehicle id."""
    rows = {}
    for line in screen.splitlines():
        m = _ROW.search(line)
        if m:
            rows[m["id"]] = FleetRow(
                m["id"], m["health"], m["mode"], m["armed"] == "yes", _float(m["alt"]),
                _float(m["err"]),
            )  # fmt: skip
    return rows


class Tmux:
    """A private tmux server (its own socket, no user configuration)."""

    def __init__(self, socket_path: Path) -> None:
        self.base = [str(TMUX), "-S", str(socket_path), "-f", "/dev/null"]

    def __call__(self, *args: str) -> str:
        out = subprocess.run(
            [*self.base, *args], capture_output=True, text=True, timeout=10, check=True
        )
        return out.stdout

    def screen(self) -> str:
        return self("capture-pane", "-p", "-t", "demo")

    def history(self) -> str:
        return self("capture-pane", "-p", "-t", "demo", "-S", "-1000")


def test_demo_dashboard_under_tmux_shows_the_formation_and_q_lands_every_vehicle(
    tmp_path: Path,
) -> None:
    files = write_swarm_files(tmp_path, "tmux", steps=STEPS, altitude_m=ALTITUDE_M,
                              positions_ned_m=POSITIONS_NED_M)  # fmt: skip
    # --no-record: the demo's recording is tests/records' business
    demo = [
        PY, "-m", "coordinator", "demo", "--mission", str(files.mission),
        "--zenoh", str(files.zenoh), "--refresh-hz", "10", "--no-record",
    ]  # fmt: skip
    # tmux exports COLUMNS/LINES of the window's first size (80x24) to the pane, and Textual
    # believes them over the tty: drop them, so the app asks the terminal (160x50)
    shell = (
        f"cd {shlex.quote(str(ROOT))} && unset COLUMNS LINES && PYTHONUNBUFFERED=1 "
        f"{shlex.join(demo)}; echo {EXIT_MARK} $?; sleep 120"
    )
    tmux = Tmux(tmp_path / "tmux.sock")
    pane_pid = None
    t0 = time.monotonic()
    try:
        # default-size first: the window is born at 160x50, never resized
        size = f"{COLS}x{ROWS}"
        tmux(
            "start-server", ";", "set-option", "-g", "default-size", size, ";",
            "new-session", "-d", "-s", "demo", "-x", str(COLS), "-y", str(ROWS), shell,
        )  # fmt: skip
        pane_pid = int(tmux("display-message", "-p", "-t", "demo", "#{pane_pid}").strip())
        assert tmux("display-message", "-p", "-t", "demo", "#{pane_width}x#{pane_height}").strip() \
            == size  # fmt: skip

        # -- in formation, as the dashboard shows it
        screen, rows = "", {}
        deadline = time.monotonic() + 60.0
        formed_since: float | None = None
        while time.monotonic() < deadline:
            screen = tmux.screen()
            assert EXIT_MARK not in screen, f"the demo exited early:\n{tmux.history()}"
            rows = fleet_rows(screen)
            if (
                sorted(rows) == ["1", "2", "3"]
                and all(r.mode == "OFFBOARD" for r in rows.values())
                and all(r.err_m <= FORMED_M for r in rows.values())
            ):
                # formed on every screen for 1.5 s: q at the first such screen could end the
                # phase while the error still crossed 5 cm, and the table says "never" formed
                now = time.monotonic()
                formed_since = now if formed_since is None else formed_since
                if now - formed_since >= 1.5:
                    break
            else:
                formed_since = None
            time.sleep(0.5)
        else:
            raise AssertionError(f"no formation on screen within 60 s; last screen:\n{screen}")
        t_formed = time.monotonic() - t0
        assert f"formup demo — swarm {files.name}" in screen  # the dashboard, not plain lines
        assert "3 vehicles" in screen
        for r in rows.values():
            assert r.armed, r
            assert r.alt_m == pytest.approx(ALTITUDE_M, abs=0.15), r
            assert 0.0 <= r.err_m <= FORMED_M, r
        form = _FORM_PLOT.search(screen)
        cen = _CENTROID_PLOT.search(screen)
        assert form and cen, screen
        # the plot's max is the table's worst error, maybe one metrics message later
        assert float(form["max"]) <= FORMED_M + 0.02, screen
        assert float(form["rms"]) <= float(form["max"])
        assert float(cen["err"]) <= FORMED_M, screen

        # -- q: the app closes, the supervisor lands every vehicle, the table is printed
        tmux("send-keys", "-t", "demo", "q")
        t_q = time.monotonic()
        out = ""
        while time.monotonic() - t_q < 30.0:
            out = tmux.history()
            if EXIT_MARK in out:
                break
            time.sleep(0.25)
        else:
            raise AssertionError(f"the demo did not exit within 30 s of q:\n{out}")
        t_exit = time.monotonic() - t_q
        rc = re.search(rf"{EXIT_MARK} (\d+)", out)
        assert rc and rc[1] == "0", out
        for vid in ("1", "2", "3"):
            assert re.search(rf"^vehicle {vid}: landed$", out, re.M), out
        assert "still armed" not in out and "landing failed" not in out
        table = parse_phase_table(out)
        assert [row.label for row in table] == ["1 form"], out
        assert table[0].formed_s == table[0].formed_s  # it formed (not "never")
        assert table[0].formed_s < t_formed
        dash = _DASH_LINE.search(out)
        assert dash, out
        assert int(dash["metrics"]) > 50  # ~10 Hz metrics reached the dashboard's session
        # the loop's latency and jitter next to the app are printed, not asserted (wall-clock
        # figures of a loaded machine; the loop's latency is a figure of bench_coordinator)
        print(
            f"formed on screen {t_formed:.1f} s after start (table: {table[0].formed_s:.1f} s of "
            f"mission), landed and exited {t_exit:.1f} s after q; worst loop latency "
            f"{dash['lat']} ms, jitter {dash['jit']} ms, {dash['redraws']} redraws"
        )
    finally:
        with contextlib.suppress(Exception):
            tmux("kill-server")
        if pane_pid is not None:  # the pane's process group (the demo and its vehiclesim)
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(pane_pid, signal.SIGTERM)
