"""README.md's command blocks, run as written (issue #15, item 2).

The blocks are parsed from README.md at test time (fenced ```sh and ```python blocks); nothing of
them is copied here. Each command runs as the README prints it, with only these substitutions
(:func:`substitute`):

- ``formup`` -> ``<this python> -m coordinator`` (the same entry point, without needing .venv/bin
  on the PATH);
- hosts: ``GROUND`` and ``0.0.0.0`` -> ``127.0.0.1`` (one machine plays every host);
- ports: ``7447`` -> a free TCP port (other tests and helpers run routers too);
- paths: ``S`` (the swarm) -> a copy of ``configs/swarms/paper-triangle.toml`` in tmp_path whose
  ``udpin:`` ports are vehiclesim's free ports (the connection ports only, plus ``time_base``
  for the flight's clock), ``M`` (the mission) -> a short mission in tmp_path;
- ``--no-record`` appended to the commands that record (``run``, ``agent``), so that tests leave
  nothing in ``runs/``.

Commands that take minutes (``make demo``, ``make test``, and every ``make X`` the README names)
are not run themselves: the test asserts that the Makefile has the target and that what the
target runs exists (``formup demo --help`` answers, ``ruff``, ``lint-imports`` and pytest are
installed, ``python -m bench`` is a module).

The several-hosts recipe is flown end to end against vehiclesim: a router, ``formup agent`` for
vehicles 2 and 3 (client mode), then ``formup run`` which hosts only vehicle 1 (the others are
claimed by the agents over Zenoh liveliness: :mod:`coordinator.runtime.claims`); the per-phase
table printed by ``formup run`` and the four processes' exit codes are asserted. It flies on sim
time (vehiclesim ``--sync-gcs``, ``time_base = "vehicle"``: in step across the four processes,
compared with the offline runner); the real-time distributed flight is test_e2e's (issue 11).

The Python API block is checked statically (names, signatures) and run as a script against
``formup run`` on vehiclesim (sim time), with the test's Zenoh configuration passed to
``Swarm.connect`` (a path substitution).
"""

from __future__ import annotations

import ast
import inspect
import json
import math
import re
import shlex
import shutil
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.integration.e2e_helpers import (
    PAPER_POSITIONS_NED_M,
    PY,
    ROOT,
    SYNC_MAX_SPEED,
    SYNC_MAX_SPEED_ZENOH,
    SYNC_TIMEOUT_S,
    parse_phase_table,
    processes,
    write_mission,
)
from tests.ports import free_tcp_port, free_udp_block

README = ROOT / "README.md"
MAKEFILE = ROOT / "Makefile"
PAPER_SWARM = ROOT / "configs" / "swarms" / "paper-triangle.toml"

#: the README's router port, replaced by a free one
README_PORT = "7447"


# ---------------------------------------------------------------------------------------------
# parsing README.md


def fenced_blocks(lang: str, text: str | None = None) -> list[str]:
    """The bodies of README.md's fenced blocks tagged ``lang`` (```sh, ```python), in order."""
    text = README.read_text() if text is None else text
    rx = re.compile(r"^```" + re.escape(lang) + r"[ \t]*\n(.*?)^```[ \t]*$", re.M | re.S)
    return [m.group(1) for m in rx.finditer(text)]


def commands(block: str) -> list[list[str]]:
    """A shell block's commands as argv lists (comments and blank lines dropped)."""
    out = []
    for line in block.splitlines():
        argv = shlex.split(line, comments=True)
        if argv:
            out.append(argv)
    return out


def sh_commands() -> list[list[str]]:
    return [argv for block in fenced_blocks("sh") for argv in commands(block)]


def substitute(argv: list[str], subs: dict[str, str]) -> list[str]:
    """``argv`` with the documented substitutions: ``formup`` -> this Python's ``-m
    coordinator``; whole words (``S``, ``M``) replaced; ``GROUND``, ``0.0.0.0`` and the
    README's port replaced inside endpoints."""
    out = [PY, "-m", "coordinator"] if argv[0] == "formup" else [argv[0]]
    for arg in argv[1:]:
        if arg in subs:
            out.append(subs[arg])
            continue
        if arg.startswith("tcp/"):
            host, _, port = arg[4:].rpartition(":")
            host = "127.0.0.1" if host in ("GROUND", "0.0.0.0") else host
            port = subs.get(port, port)
            arg = f"tcp/{host}:{port}"
        out.append(arg)
    return out


def test_the_readme_has_the_blocks_this_module_runs() -> None:
    """Every ```sh command is one this module runs (make X, or the several-hosts recipe): a new
    block must come with its test."""
    argvs = sh_commands()
    assert argvs, "README.md has no ```sh block"
    for argv in argvs:
        assert argv[0] in ("make", "formup"), f"README command not covered by a test: {argv}"
        if argv[0] == "formup":
            assert argv[1] in ("router", "agent", "run"), f"not covered by a test: {argv}"
    assert len(fenced_blocks("python")) >= 1


# ---------------------------------------------------------------------------------------------
# make targets: checked, not run


def make_targets() -> dict[str, list[str]]:
    """The Makefile's targets and their recipe lines."""
    targets: dict[str, list[str]] = {}
    current: str | None = None
    for line in MAKEFILE.read_text().splitlines():
        if line.startswith("\t") and current is not None:
            targets[current].append(line.strip())
            continue
        m = re.match(r"^([A-Za-z0-9_.$()/-]+)\s*:(?!=)\s*(.*)$", line)
        current = None
        if m and not m.group(1).startswith("."):
            current = m.group(1)
            targets[current] = []
            targets.setdefault(f"{current}:deps", []).extend(m.group(2).split())
    return targets


def _venv_bin(name: str) -> Path:
    return Path(PY).parent / name


#: what each long target runs, checked to exist (the target is not run: minutes of CPU)
def _check_demo() -> None:
    r = subprocess.run([PY, "-m", "coordinator", "demo", "--help"], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)  # fmt: skip
    assert r.returncode == 0 and "--law" in r.stdout, r.stderr


def _check_test() -> None:
    for tool in ("ruff", "lint-imports"):
        assert _venv_bin(tool).exists() or shutil.which(tool), f"{tool} is not installed"
    r = subprocess.run([PY, "-m", "pytest", "--version"], capture_output=True, text=True,
                       timeout=60)  # fmt: skip
    assert r.returncode == 0, r.stderr
    import xdist  # noqa: F401  (make pytest runs -n 2 --dist loadgroup)


def _check_module(module: str) -> None:
    import importlib.util

    assert importlib.util.find_spec(module) is not None, f"python -m {module}: no such module"


def test_every_make_target_the_readme_names_exists_and_what_it_runs_is_there() -> None:
    """``make demo`` and ``make test`` (the first block), and the ``make X`` named in the text:
    the target exists; for demo/test/bench/fuzz what the recipe runs is installed."""
    targets = make_targets()
    block_targets = [argv[1] for argv in sh_commands() if argv[0] == "make"]
    text_targets = re.findall(r"`make ([a-z]+)`", README.read_text())
    assert "demo" in block_targets and "test" in block_targets, block_targets
    for t in sorted(set(block_targets + text_targets)):
        assert t in targets, f"README names `make {t}`: no such Makefile target"
    assert "$(BIN)/formup demo" in targets["demo"]
    _check_demo()
    assert {"lint", "layering", "pytest"} <= set(targets["test:deps"])
    _check_test()
    if "bench" in text_targets:
        assert any("-m bench" in r for r in targets["bench"])
        _check_module("bench")
    if "fuzz" in text_targets:
        assert any("-m bench.fuzz_links" in r for r in targets["fuzz"])
        _check_module("bench.fuzz_links")


# ---------------------------------------------------------------------------------------------
# the Python API block


def test_the_python_api_example_names_real_api_with_matching_signatures() -> None:
    """The ```python block compiles (top-level ``async with``/``await``); every name it uses
    from ``s.`` (coordinator.mission.steps) and ``Swarm`` exists, and each call binds to the
    real signature; the exceptions the text names exist."""
    from coordinator.mission import api
    from coordinator.mission import steps as steps_mod

    (block,) = fenced_blocks("python")
    compile(block, "README.md", "exec", flags=ast.PyCF_ALLOW_TOP_LEVEL_AWAIT)
    tree = ast.parse(block)
    imports = [n for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    for imp in imports:
        mod = __import__(imp.module, fromlist=[a.name for a in imp.names])
        for a in imp.names:
            assert hasattr(mod, a.name), f"from {imp.module} import {a.name}: no such name"
    calls = 0
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)):
            continue
        owner = node.func.value
        if not isinstance(owner, ast.Name):
            continue
        target = {"s": steps_mod, "Swarm": api.Swarm}.get(owner.id)
        if target is None:
            continue
        fn = getattr(target, node.func.attr, None)
        assert fn is not None, f"{owner.id}.{node.func.attr}: no such name"
        args = [ast.literal_eval(a) for a in node.args]
        kwargs = {k.arg: ast.literal_eval(k.value) for k in node.keywords if k.arg}
        inspect.signature(fn).bind(*args, **kwargs)  # TypeError if the README's call is wrong
        if owner.id == "s":
            fn(*args, **kwargs)  # the step itself validates
        calls += 1
    assert calls >= 6, calls
    for method in ("run", "metrics"):
        assert callable(getattr(api.Swarm, method, None)), f"Swarm.{method}"
    for exc in re.findall(r"`(Step\w+)`", README.read_text()):
        assert issubclass(getattr(api, exc), Exception), exc


# ---------------------------------------------------------------------------------------------
# the several-hosts recipe, flown


#: the short mission (mission time, s): form the triangle at (0, 0), a short move, hold, land.
#: Offline the formation is formed (< 5 cm) 11.8 s after the start of the form step
#: (the README's table)
MISSION_STEPS = (
    {"kind": "form", "duration_s": 16.0, "centroid_m": [0.0, 0.0]},
    {"kind": "move", "point_m": [1.0, 0.0], "duration_s": 8.0},
    {"kind": "hold", "duration_s": 10.0},
    {"kind": "land"},
)


def several_hosts_recipe() -> list[list[str]]:
    """The ```sh block that starts ``formup router``: its commands in the README's order."""
    for block in fenced_blocks("sh"):
        argvs = commands(block)
        if any(a[:2] == ["formup", "router"] for a in argvs):
            return argvs
    raise AssertionError("README.md has no ```sh block with `formup router`")


def swarm_copy(tmp: Path, udp_base: int, time_base: str) -> Path:
    """configs/swarms/paper-triangle.toml with vehicle k's ``udpin:`` port -> udp_base + k."""
    text = PAPER_SWARM.read_text()
    ports = re.findall(r'connection = "udpin:127\.0\.0\.1:(\d+)"', text)
    assert len(ports) == 3, ports
    for k, p in enumerate(ports):
        text = text.replace(f"udpin:127.0.0.1:{p}", f"udpin:127.0.0.1:{udp_base + k}")
    assert "time_base" not in text
    text = text.replace("rate_hz = 50", f'rate_hz = 50\ntime_base = "{time_base}"', 1)
    path = tmp / "paper-triangle.toml"
    path.write_text(text)
    return path


@dataclass
class Recipe:
    rcs: dict[str, int]
    outputs: dict[str, str]


#: the several-hosts recipe's form phase peaks against the offline runner's (m): the take-off
#: and the mission clock's start cross processes over Zenoh in wall time (see the test)
TOL_HANDOFF_MAX_M = 0.12


def fly_recipe(tmp: Path, sync: bool) -> Recipe:
    """The README's several-hosts commands (substituted) against one vehiclesim process."""
    udp_base = free_udp_block(3)
    bind_base = free_udp_block(3)
    while abs(bind_base - udp_base) < 3:
        bind_base = free_udp_block(3)
    port = str(free_tcp_port())
    swarm = swarm_copy(tmp, udp_base, "vehicle" if sync else "wall")
    mission = write_mission(tmp / "mission.toml", swarm.name, MISSION_STEPS, name="readme")
    subs = {"S": str(swarm), "M": str(mission), README_PORT: port}
    recipe = several_hosts_recipe()
    positions = json.dumps([list(p) for p in PAPER_POSITIONS_NED_M])
    sim_argv = [PY, "-m", "vehiclesim", "--count", "3", "--bind-port-base", str(bind_base),
                "--remote-port-base", str(udp_base), "--positions", positions,
                "--quiet"]  # fmt: skip
    if sync:  # in step with the ground station (agents in other processes: at most 4x)
        sim_argv[3:3] = ["--sync-gcs", "--realtime-factor", str(SYNC_MAX_SPEED_ZENOH),
                         "--sync-timeout", str(SYNC_TIMEOUT_S)]  # fmt: skip
    with processes() as group:
        sim = group.start("vehiclesim", sim_argv)
        sim.wait_line("vehiclesim ready", 20.0)
        procs = {}
        for argv in recipe:  # in the README's order, each once the previous one is up
            argv = substitute(argv, subs)
            name = argv[3]
            if name in ("run", "agent"):
                argv.append("--no-record")
            if name == "agent":
                name += " " + argv[argv.index("--vehicle") + 1]
            procs[name] = p = group.start(name, argv)
            if name == "router":
                p.wait_line("formup router: listening", 15.0)
            elif name.startswith("agent"):  # its claim is declared before it opens its port
                p.wait_line(r"vehicle \d: \S+ on udpin:", 20.0)
        assert set(procs) == {"router", "agent 2", "agent 3", "run"}, list(procs)
        rcs = {"run": procs["run"].wait_exit(200.0)}
        rcs |= {n: procs[n].wait_exit(60.0) for n in ("agent 2", "agent 3")}
        group.close()  # SIGTERM: the router stops
        rcs["router"] = procs["router"].popen.returncode
        outputs = {n: p.text() for n, p in procs.items()}
        outputs["vehiclesim"] = sim.text()
    for n, o in outputs.items():
        print(f"\n--- {n} (rc {rcs.get(n)}):\n{o[-2500:]}")
    return Recipe(rcs, outputs)


@pytest.mark.integration
@pytest.mark.timeout(300)
def test_the_several_hosts_recipe_flies_a_mission(tmp_path: Path) -> None:
    """Router, two agents (vehicles 2 and 3), then ``formup run`` hosting only vehicle 1 and
    running the mission: every process exits 0 with its vehicles landed; the run's per-phase
    table shows the triangle formed in the form and hold phases and the move tracked; its
    figures are those of the offline runner within test_e2e's tolerances (the same reasons:
    telemetry and Zenoh delays of about a cycle, the take-off's hover start).

    On sim time: vehiclesim --sync-gcs and time_base = "vehicle" work across the four processes
    (measured: 0 sync timeouts, 2.4-2.9x real time; figures within 0.1 cm run to run idle, but
    the form phase's peaks moved by 6.9 cm once in a loaded run: TOL_HANDOFF_MAX_M). Its real-time
    variant (both in real time, xdist group "realtime", looser bounds) is gone (issue 11: one
    real-time distributed flight in the suite): test_e2e's distributed agents fly that, through
    a router and client-mode agents as here."""
    r = fly_recipe(tmp_path, sync=True)
    run = r.outputs["run"]
    assert r.rcs == {"run": 0, "agent 2": 0, "agent 3": 0, "router": 0}, r.rcs
    # formup run hosted only vehicle 1: 2 and 3 were claimed by the agents before it started
    assert "vehicle 2: flown by formup agent" in run and "vehicle 3: flown by formup agent" in run
    assert "vehicle 1: px4 on udpin:" in run, run[-2000:]
    assert not re.search(r"vehicle [23]: px4 on", run), run[-2000:]
    for k in (2, 3):
        agent = r.outputs[f"agent {k}"]
        assert f"vehicle {k}: landed" in agent and "still armed" not in agent, agent[-2000:]
        assert "mission clock started (coordinator)" in agent, agent[-2000:]
    assert "vehicle 1: landed" in run and "still armed" not in run, run[-2000:]
    m = re.search(r"sync: \d+ holds, (\d+) timeouts", r.outputs["vehiclesim"])
    assert m is not None, r.outputs["vehiclesim"][-2000:]
    print(f"vehiclesim {m.group(0)}")
    rows = parse_phase_table(run)
    assert [row.label for row in rows][:3] == ["1 form", "2 move", "3 hold"], run[-3000:]
    form, move, hold = rows[:3]
    print(*rows, sep="\n")
    assert form.max_formation_m > 0.5  # it started 1-2 m away from its slots
    for row in (form, hold):
        # formed (< 5 cm until the phase's end) at least 1 s before its end (offline: 11.7 s
        # and 7.4 s after the phase's start; the offline comparison below holds it within
        # TOL_FORMED_S). The steps' boundaries reach the agents over Zenoh, which sim time does
        # not wait for: a fresh-clone run (g1) ended the move 0.1 s late and formed in the hold
        # at 8.44 s (another, f2: 7.58 s)
        assert math.isfinite(row.formed_s) and row.formed_s <= row.t1_s - row.t0_s - 1.0, row
        assert row.final_centroid_m < 0.10, row
    # the move is tracked: the formation deforms (law A's lag) and the centroid lags, bounded
    # (offline 0.54 m and 0.53 m)
    assert move.max_formation_m < 1.0 and move.max_centroid_m < 0.8, move
    # the hold starts with the move's deformation and reduces it
    assert hold.max_formation_m < move.max_formation_m + 0.05, (move, hold)
    assert min(row.min_distance_m for row in rows) > 0.5
    assert max(row.max_tilt_rad for row in rows) < math.radians(15.0)
    from tests.integration.test_e2e import (
        TOL_FINAL_CENTROID_M,
        TOL_FORMED_S,
        TOL_MAX_M,
        TOL_RMS_M,
        _offline_rows,
    )

    offline = _offline_rows(tmp_path / "mission.toml")
    for net, ref in zip(rows[:3], offline[:3], strict=True):
        assert net.label == ref.label
        # the form phase's peaks are its first instant: where the vehicles stand when the
        # mission clock starts. Here the arm, the take-off and the clock's start reach the
        # agents over Zenoh, which sim time does not wait for (at up to 4x real time, 25 ms of
        # wall time is 0.1 s of flight), and a vehicle at 2 m flies the formation law until the
        # last one is up: a fresh-clone run (f2) started 6.9 cm nearer the slots than offline
        # (form max 102.5 cm against 109.3; its RMS, formed time and end within bounds)
        tol_max_m = TOL_HANDOFF_MAX_M if net.label.startswith("1 form") else TOL_MAX_M
        print(f"{net.label}: offline formed {ref.formed_s:.2f} s, form rms "
              f"{ref.rms_formation_m * 100:.2f} cm, "
              f"cm rms {ref.rms_centroid_m * 100:.2f} cm")  # fmt: skip
        assert abs(net.final_centroid_m - ref.final_centroid_m) < TOL_FINAL_CENTROID_M, (net, ref)
        assert abs(net.rms_formation_m - ref.rms_formation_m) < TOL_RMS_M, (net, ref)
        assert abs(net.rms_centroid_m - ref.rms_centroid_m) < TOL_RMS_M, (net, ref)
        assert abs(net.max_formation_m - ref.max_formation_m) < tol_max_m, (net, ref)
        assert abs(net.max_centroid_m - ref.max_centroid_m) < tol_max_m, (net, ref)
        assert math.isfinite(net.formed_s) == math.isfinite(ref.formed_s), (net, ref)
        if math.isfinite(ref.formed_s):
            assert abs(net.formed_s - ref.formed_s) < TOL_FORMED_S, (net, ref)


def api_script(block: str, zenoh_config: Path) -> str:
    """The README's ```python block as a script: its body in ``async def main()`` run by
    ``asyncio.run``, with one path substitution: ``Swarm.connect(NAME)`` ->
    ``Swarm.connect(NAME, <the test's Zenoh config>)`` (the packaged loopback configuration's
    port 7446 is shared by every helper on this machine)."""
    call = re.search(r"Swarm\.connect\((\"[^\"]+\")\)", block)
    assert call is not None, block
    body = block.replace(call.group(0), f"Swarm.connect({call.group(1)}, {str(zenoh_config)!r})")
    head = [line for line in body.splitlines() if line.startswith(("from ", "import "))]
    rest = [line for line in body.splitlines() if not line.startswith(("from ", "import "))]
    lines = ["import asyncio", *head, "", "", "async def main() -> None:"]
    lines += ["    " + line for line in rest] + ["", "", "asyncio.run(main())", ""]
    return "\n".join(lines)


@pytest.mark.integration
@pytest.mark.timeout(300)
def test_the_python_api_example_flies_a_live_swarm(tmp_path: Path) -> None:
    """The ```python block, run against ``formup run`` (no mission: it takes off and waits for
    steps; the block's Takeoff(2.0) then finds the swarm at 2 m) on vehiclesim in step with it
    (sim time): it exits 0 having printed 10 centroid errors below 10 cm, every vehicle landed,
    and ``formup run`` exits 0 on SIGINT."""
    from tests.integration.e2e_helpers import write_zenoh_config

    udp_base = free_udp_block(3)
    bind_base = free_udp_block(3)
    while abs(bind_base - udp_base) < 3:
        bind_base = free_udp_block(3)
    zport = free_tcp_port()
    swarm = swarm_copy(tmp_path, udp_base, "vehicle")
    cfg = write_zenoh_config(tmp_path / "peer.json5", "peer", [f"tcp/127.0.0.1:{zport}"], [])
    client = write_zenoh_config(tmp_path / "api.json5", "peer", [], [f"tcp/127.0.0.1:{zport}"])
    (block,) = fenced_blocks("python")
    script = tmp_path / "api_example.py"
    script.write_text(api_script(block, client))
    positions = json.dumps([list(p) for p in PAPER_POSITIONS_NED_M])
    with processes() as group:
        sim = group.start("vehiclesim", [
            PY, "-m", "vehiclesim", "--sync-gcs", "--realtime-factor", str(SYNC_MAX_SPEED),
            "--sync-timeout", str(SYNC_TIMEOUT_S), "--count", "3",
            "--bind-port-base", str(bind_base), "--remote-port-base", str(udp_base),
            "--positions", positions, "--quiet"])  # fmt: skip
        sim.wait_line("vehiclesim ready", 20.0)
        run = group.start("run", [PY, "-m", "coordinator", "run", "--swarm", str(swarm),
                                  "--zenoh", str(cfg), "--no-record"])  # fmt: skip
        run.wait_line("vehicle 1: at 2.0 m, formation law on", 60.0)
        api = group.start("api", [PY, str(script)])
        api_rc = api.wait_exit(200.0)
        run.popen.send_signal(signal.SIGINT)  # Ctrl-C: holds, lands, exits 0
        run_rc = run.wait_exit(60.0)
        api_out, run_out = api.text(), run.text()
    print(f"--- api (rc {api_rc}):\n{api_out[-2000:]}\n--- run (rc {run_rc}):\n{run_out[-2500:]}")
    assert api_rc == 0, api_out[-3000:]
    errs = [float(x) for x in re.findall(r"^(-?\d+\.\d+(?:e-?\d+)?)$", api_out, re.M)]
    assert len(errs) == 10, api_out[-2000:]
    # WaitUntil("centroid_within", 0.05) passed before Land, and landing moves the centroid
    # by at most a few cm (measured: 4.3 cm on the ground)
    assert all(0.0 <= e < 0.10 for e in errs), errs
    assert run_rc == 0, run_out[-3000:]
    for k in (1, 2, 3):
        assert f"vehicle {k}: landed" in run_out, run_out[-2000:]
    assert "still armed" not in run_out


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-s"]))
