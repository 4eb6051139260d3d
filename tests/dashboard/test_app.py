"""The dashboard driven by the pilot against REAL Zenoh sessions on 127.0.0.1 (peer mode, no
scouting, a free port): key presses and palette entries become CommandMsg on
``formup/<swarm>/mission/command``; land-all and disarm need a confirmation; replies come back
as events; enter opens the selected vehicle's detail view; states from the wire fill the table."""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from pathlib import Path

import pytest
from textual.pilot import Pilot

from coordinator.bus.codec import CommandMsg, EventMsg, StatusMsg, VehicleStateMsg
from coordinator.bus.session import Bus, open_bus
from coordinator.dashboard.app import DashApp
from coordinator.dashboard.screens import ConfirmScreen, DashboardScreen, DetailScreen
from coordinator.dashboard.source import BusSource
from coordinator.dashboard.widgets import FleetTable
from tests.ports import free_tcp_port as free_port

ROOT = Path(__file__).resolve().parents[2]
LOOPBACK = ROOT / "configs" / "zenoh" / "loopback.json5"
SWARM = "dashtest"
SIZE = (140, 45)


async def until(pilot: Pilot, pred: Callable[[], bool], timeout_s: float = 20.0) -> float:
    """Wait for ``pred()``; the generous timeout only bounds a broken run (a loaded machine
    may take seconds), it asserts no latency."""
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"condition not met within {timeout_s} s")
        await pilot.pause(0.01)
    return time.monotonic() - t0


@dataclass
class Rig:
    runtime: Bus  #: plays the mission runtime: publishes states, receives commands, replies
    app: DashApp
    pilot: Pilot
    commands: list[CommandMsg]

    async def wait_commands(self, n: int, timeout_s: float = 20.0) -> list[CommandMsg]:
        await until(self.pilot, lambda: len(self.commands) >= n, timeout_s)
        return self.commands


@pytest.fixture
async def rig() -> AsyncIterator[Rig]:
    port = free_port()
    runtime = open_bus(LOOPBACK, SWARM, listen=[f"tcp/127.0.0.1:{port}"], connect=[])
    commands: list[CommandMsg] = []

    def on_command(cmd: CommandMsg) -> None:
        commands.append(cmd)
        runtime.publish_event(EventMsg("accepted", cmd.command_id, "ok", {}, 0.0))

    runtime.subscribe_commands(on_command)
    dash_bus = open_bus(LOOPBACK, SWARM, listen=[], connect=[f"tcp/127.0.0.1:{port}"])
    app = DashApp(BusSource(dash_bus), refresh_hz=10.0, id_prefix="t")
    try:
        async with app.run_test(size=SIZE) as pilot:
            # the link is up both ways once a state from the runtime reaches the dashboard
            seq = 0
            t0 = time.monotonic()
            while len(app.model.vehicle_ids()) < 3:
                for vid in (1, 2, 3):
                    runtime.publish_state(
                        VehicleStateMsg(vid, seq, 0.0, (vid, -vid, -2.0), (0, 0, 0), (0, 0, 0))
                    )
                seq += 1
                await pilot.pause(0.02)
                assert time.monotonic() - t0 < 30.0, "the dashboard never saw the runtime"
            await pilot.pause(0.1)
            yield Rig(runtime, app, pilot, commands)
    finally:
        runtime.close()


async def test_states_on_the_wire_fill_the_fleet_table(rig: Rig) -> None:
    rig.runtime.publish_status(
        StatusMsg("2", 0, 0.0, "OFFBOARD", True, "px4", 0.1, 50.0, battery_frac=0.1)
    )
    await until(rig.pilot, lambda: rig.app.model.counts["status"] >= 1)
    await rig.pilot.pause(0.25)  # at least one timer redraw (10 Hz)
    table = rig.app.screen.query_one(FleetTable)
    assert table.row_count == 3
    assert [str(k.value) for k in table.rows] == ["1", "2", "3"]
    assert table.get_cell("2", "health").plain.strip() == "bad"  # battery 10 % < 20 %
    assert table.get_cell("3", "x").strip() == "3.00"  # x north = NED n
    assert rig.app.redraws >= 2


async def test_keys_send_takeoff_form_topology_track_hold(rig: Rig) -> None:
    p = rig.pilot
    await p.press("t")
    await p.pause()
    await p.press("enter")  # default altitude 2.0
    await p.press("f")
    await p.pause()
    await p.press("home", "ctrl+k", *"line", "tab", "home", "ctrl+k", *"4.5", "enter")
    await p.press("g")
    await p.pause()
    await p.press("home", "ctrl+k", *"complete", "enter")
    await p.press("r")
    await p.pause()
    await p.press("tab", "home", "ctrl+k", *"3, 1", "tab", "tab", "home", "ctrl+k", *"15", "enter")
    await p.press("h")
    cmds = await rig.wait_commands(5)
    assert [(c.command, dict(c.args)) for c in cmds] == [
        ("takeoff", {"altitude_m": 2.0}),
        ("form", {"shape": "line", "size_m": 4.5, "rotation_deg": 0.0}),
        ("topology", {"kind": "complete"}),
        (
            "track",
            {
                "reference": {"kind": "ramp", "end_m": [3.0, 1.0], "smooth": True},
                "duration_s": 15.0,
            },
        ),
        ("hold", {}),
    ]
    assert [c.command_id for c in cmds] == ["t-1", "t-2", "t-3", "t-4", "t-5"]
    # the runtime's replies come back over Zenoh and update the command records
    await until(
        p,
        lambda: all(
            (r := rig.app.model.command(c.command_id)) is not None and r.state == "accepted"
            for c in cmds
        ),
    )


async def test_a_bad_prompt_value_sends_nothing(rig: Rig) -> None:
    p = rig.pilot
    await p.press("f")
    await p.pause()
    await p.press("home", "ctrl+k", *"blob", "enter")  # not a shape
    await p.press("t")
    await p.pause()
    await p.press("home", "ctrl+k", "-", "1", "enter")  # negative altitude
    await p.press("escape")  # nothing open: harmless
    await p.press("h")
    cmds = await rig.wait_commands(1)
    await p.pause(0.2)
    assert [c.command for c in cmds] == ["hold"]


async def test_land_all_and_disarm_ask_for_confirmation(rig: Rig) -> None:
    p = rig.pilot
    await p.press("l")
    await p.pause()
    assert isinstance(rig.app.screen, ConfirmScreen)
    await p.press("n")
    await p.pause()
    assert isinstance(rig.app.screen, DashboardScreen)
    await p.press("d")
    await p.pause()
    assert isinstance(rig.app.screen, ConfirmScreen)
    await p.press("escape")
    await p.pause(0.3)
    assert rig.commands == []  # declined twice: nothing on the wire
    await p.press("l")
    await p.pause()
    await p.press("y")
    await p.press("d")
    await p.pause()
    await p.click("#yes")
    cmds = await rig.wait_commands(2)
    assert [(c.command, dict(c.args)) for c in cmds] == [("land", {}), ("disarm", {})]


async def test_command_palette_offers_the_mission_commands(rig: Rig) -> None:
    p = rig.pilot
    await p.press("ctrl+p")
    await p.pause(0.1)
    await p.press(*"hold")
    await p.pause(0.3)
    await p.press("enter")
    cmds = await rig.wait_commands(1)
    assert cmds[0].command == "hold"
    await p.pause(0.1)
    await p.press("ctrl+p")
    await p.pause(0.1)
    await p.press(*"land all")
    await p.pause(0.3)
    await p.press("enter")
    await p.pause()
    assert isinstance(rig.app.screen, ConfirmScreen)  # the palette asks too
    await p.press("y")
    cmds = await rig.wait_commands(2)
    assert cmds[1].command == "land"


async def test_enter_opens_the_selected_vehicles_detail_view(rig: Rig) -> None:
    p = rig.pilot
    await p.press("down", "enter")
    await p.pause()
    screen = rig.app.screen
    assert isinstance(screen, DetailScreen)
    assert screen.vehicle_id == "2"
    await p.pause(0.2)
    card = screen.query_one("#card").render()
    assert "vehicle 2" in str(card)
    assert "x 2.00 m N  y -2.00 m E  alt 2.00 m" in str(card)
    await p.press("escape")
    await p.pause()
    assert isinstance(rig.app.screen, DashboardScreen)
    assert rig.commands == []


async def test_a_burst_of_states_is_redrawn_at_the_timer_rate(rig: Rig) -> None:
    """2000 states in 0.5 s (100 vehicles x 20): redraws stay at the timer's rate (10 Hz)."""
    r0 = rig.app.redraws
    t0 = time.monotonic()
    for seq in range(20):
        for vid in range(1, 101):
            rig.runtime.publish_state(
                VehicleStateMsg(vid, seq, 0.0, (vid, seq, -2.0), (0, 0, 0), (0, 0, 0))
            )
        await asyncio.sleep(0.025)
    await until(rig.pilot, lambda: len(rig.app.model.vehicle_ids()) == 100)
    await rig.pilot.pause(0.3)
    dt = time.monotonic() - t0
    redraws = rig.app.redraws - r0
    assert redraws <= 10.0 * dt + 2
    assert rig.app.screen.query_one(FleetTable).row_count == 100


def test_the_dash_command_loads_textual_only_when_it_runs() -> None:
    import subprocess
    import sys

    code = (
        "import argparse, sys\n"
        "from coordinator.commands import dash\n"
        "p = argparse.ArgumentParser(); dash.add_arguments(p)\n"
        "a = p.parse_args(['--swarm', 'paper', '--connect', 'tcp/127.0.0.1:7446'])\n"
        "assert a.connect == ['tcp/127.0.0.1:7446'] and a.zenoh.name == 'loopback.json5'\n"
        "names = ('textual', 'zenoh', 'coordinator.dashboard')\n"
        "print(sorted(m for m in names if m in sys.modules))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=30, cwd=ROOT
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_the_dash_command_needs_a_swarm_unless_replaying() -> None:
    import argparse

    from coordinator.commands import dash
    from coordinator.errors import ConfigError

    p = argparse.ArgumentParser()
    dash.add_arguments(p)
    with pytest.raises(ConfigError, match="--swarm"):
        dash.run(p.parse_args([]))
    with pytest.raises(ConfigError, match="--refresh-hz"):
        dash.run(p.parse_args(["--replay", "--refresh-hz", "100"]))
