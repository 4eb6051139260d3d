"""Snapshot tests (pytest-textual-snapshot): the dashboard on the deterministic RecordedSource
(frozen clock, fixed synthetic mission) at a fixed terminal size. Baselines live in
``tests/dashboard/__snapshots__/``; regenerate them with ``--snapshot-update`` after a
deliberate visual change."""

from __future__ import annotations

from textual.pilot import Pilot
from textual.widgets import Input

from coordinator.dashboard.app import DashApp
from coordinator.dashboard.source import RecordedSource, Scenario

SIZE = (140, 45)


def make_app(n: int = 5) -> DashApp:
    return DashApp(RecordedSource(Scenario(n_vehicles=n), swarm="paper"), id_prefix="snap")


def test_dashboard_overview(snap_compare) -> None:
    assert snap_compare(make_app(), terminal_size=SIZE)


def test_vehicle_detail_view(snap_compare) -> None:
    assert snap_compare(make_app(), press=["down", "down", "enter"], terminal_size=SIZE)


def test_land_all_confirmation(snap_compare) -> None:
    assert snap_compare(make_app(), press=["l"], terminal_size=SIZE)


async def _open_form_prompt_with_a_steady_cursor(pilot: Pilot) -> None:
    """Press ``f``, then stop each field's cursor blinking (visible). The blink is a 0.5 s
    wall-clock timer: on a loaded machine the screenshot may fall in its off half."""
    await pilot.press("f")
    await pilot.pause()
    for field in pilot.app.screen.query(Input):
        field.cursor_blink = False


def test_form_prompt(snap_compare) -> None:
    assert snap_compare(
        make_app(), run_before=_open_form_prompt_with_a_steady_cursor, terminal_size=SIZE
    )


def test_after_a_command_the_log_and_status_show_its_reply(snap_compare) -> None:
    assert snap_compare(make_app(3), press=["h"], terminal_size=SIZE)
