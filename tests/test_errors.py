"""Exit statuses and one-line reports (coordinator.errors, coordinator.cli.report)."""

from __future__ import annotations

import asyncio

import pytest

from coordinator import cli, errors
from coordinator.link.linkerrors import CommandRejected, LinkTimeout
from coordinator.link.readiness import NotReady
from coordinator.link.udp import PortInUse
from coordinator.mission.api import StepFailedError, StepRejected, StepTimeout
from coordinator.runtime.executor import StepFailed


def test_every_kind_of_error_has_its_documented_exit_status():
    cases = [
        (errors.ConfigError("f.toml", "vehicle[1].id", "must be >= 1"), 2),
        (errors.GainError("k_vel", "too small"), 2),
        (LinkTimeout("vehicle 1", 10.0, "HEARTBEAT"), 3),
        (CommandRejected(400, 4, "vehicle 2"), 3),
        (NotReady("vehicle 3", 90.0, ["EKF origin"]), 3),
        (errors.VehicleError("vehicle 1: wrong system id"), 3),
        (StepFailed("wait: not within 3 s"), 4),
        (StepFailedError("wait", "not within 3 s"), 4),
        (StepRejected("leader", "leader.vehicle: 9"), 4),
        (errors.MissionFailed("2 takeoff", "vehicle 3: no altitude"), 4),
        (errors.SwarmUnreachable("s", "tcp/127.0.0.1:1", "coordinator", 10.0), 5),
        (StepTimeout("land", 90.0, ""), 5),
        (ValueError("oops"), 1),
        (KeyboardInterrupt(), 130),
    ]
    for exc, code in cases:
        assert errors.exit_code(exc) == code, exc
    port = PortInUse.__new__(PortInUse)  # its fields do not matter here, its package does
    assert errors.exit_code(port) == 3


def test_an_exception_group_is_one_line_per_error_without_the_cancellations(capsys):
    inner = ExceptionGroup("vehicles", [NotReady("vehicle 2", 4.0, ["EKF origin"]),
                                        NotReady("vehicle 3", 4.0, ["GPS 3D fix"])])  # fmt: skip
    group = BaseExceptionGroup("tg", [asyncio.CancelledError(), inner])
    assert errors.leaves(group) == list(inner.exceptions)
    assert cli.report("run", group) == 3
    err = capsys.readouterr().err
    assert err.splitlines() == [
        "formup run: vehicle 2: not ready within 4 s: no EKF origin",
        "formup run: vehicle 3: not ready within 4 s: no GPS 3D fix",
    ]


def test_a_bug_says_so_in_one_line_and_debug_adds_the_traceback(capsys):
    try:
        raise ExceptionGroup("tg", [ZeroDivisionError("division by zero")])
    except ExceptionGroup as exc:
        assert cli.report("run", exc) == 1
        out = capsys.readouterr().err
        assert out == ("formup run: internal error: ZeroDivisionError: division by zero (a bug; "
                       "--debug shows where)\n")  # fmt: skip
        assert cli.report("run", exc, debug=True) == 1
        out = capsys.readouterr().err
        assert "Traceback" in out and "ZeroDivisionError" in out


def test_main_reports_a_bad_file_in_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("FORMUP_DEBUG", raising=False)
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\naltitude_m = "high"\n')
    assert cli.main(["run", "--swarm", str(bad)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"formup run: {bad}: "), err
    assert cli.main(["--debug", "run", "--swarm", str(bad), "--ready-timeout", "0"]) == 2
    assert "Traceback" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["--help"], ["run", "--help"], ["cmd", "--help"]])
def test_help_texts_speak_to_operators(argv, capsys):
    with pytest.raises(SystemExit):
        cli.main(argv)
    out = capsys.readouterr().out
    assert "composition root" not in out
    if argv == ["--help"]:
        assert "fly a group of MAVLink multirotors in formation" in out
        assert "connect to a swarm's vehicles, take off and fly them" in out
