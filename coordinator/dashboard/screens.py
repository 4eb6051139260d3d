"""Screens: the dashboard's layout, the vehicle detail view, and the modal prompts.

Every screen that shows data has ``show(view)``; the app calls it on its redraw timer for each
screen on the stack.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar, Protocol, cast

from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical
from textual.css.query import NoMatches
from textual.screen import ModalScreen, Screen
from textual.widgets import Button, DataTable, Footer, Header, Input, Label, Static

from coordinator.dashboard.model import HEALTH, SwarmModel
from coordinator.dashboard.plots import ErrorPlot, FormationView, centroid_series, formation_series
from coordinator.dashboard.snapshot import SwarmView
from coordinator.dashboard.style import HEALTH_STYLE
from coordinator.dashboard.widgets import EventLog, FleetTable, GraphPanel, VehicleCard


class DashHost(Protocol):
    """What the screens call on their app (:class:`coordinator.dashboard.app.DashApp`, which
    imports this module)."""

    model: SwarmModel

    def redraw(self, force: bool = False) -> None: ...

    def action_detail(self, vehicle_id: str | None = None) -> None: ...


def host(screen: Screen[Any]) -> DashHost:
    """The app of ``screen``, as the screens use it."""
    return cast(DashHost, screen.app)


def status_line(view: SwarmView) -> Text:
    """One line: swarm, vehicle counts by health, phase, metrics age, last command state."""
    counts = {h: 0 for h in HEALTH}
    for r in view.rows:
        counts[r.health] += 1
    out = Text(no_wrap=True, overflow="ellipsis")
    out.append(f" swarm {view.swarm} ", "bold reverse")
    out.append(f"  {len(view.rows)} vehicles ")
    for h in HEALTH:
        if counts[h]:
            out.append(f"{counts[h]} {h} ", HEALTH_STYLE[h])
    out.append(f"  phase {view.phase or '-'}  ")
    out.append(
        f"metrics {view.metrics_age_s:.1f} s ago  "
        if view.metrics_age_s == view.metrics_age_s
        else "no metrics yet  "
    )
    if view.commands:
        c = view.commands[-1]
        out.append(f"last command {c.command} [{c.command_id}] ")
        style = {"done": "bold green", "accepted": "green", "running": "blue"}.get(
            c.state, "bold red" if c.state in ("rejected", "failed") else "cyan"
        )
        out.append(c.state, style)
    return out


class DashboardScreen(Screen[None]):
    """Fleet table and graph panel (left), formation map and error plots (right), event log."""

    def compose(self) -> ComposeResult:
        yield Header()
        yield Static(id="status")
        with Horizontal(id="main"):
            with Vertical(id="left"):
                yield FleetTable(id="fleet")
                yield GraphPanel(id="graph")
            with Vertical(id="right"):
                yield FormationView(id="formation")
                with Horizontal(id="plots"):
                    yield ErrorPlot("formation", id="form-plot")
                    yield ErrorPlot("centroid", id="centroid-plot")
        yield EventLog(id="events")
        yield Footer()

    ready = False

    def on_mount(self) -> None:
        self.query_one(FleetTable).focus()
        self.ready = True
        host(self).redraw(force=True)

    def show(self, view: SwarmView) -> None:
        """Redraw every panel from ``view`` (once composed; not while the app tears the screen
        down: its panels are already gone then, seen as a NoMatches from a redraw at exit)."""
        if not self.ready:
            return
        try:
            self._show(view)
        except NoMatches:
            self.ready = False

    def _show(self, view: SwarmView) -> None:
        self.query_one("#status", Static).update(status_line(view), layout=False)
        self.query_one(FleetTable).show(view)
        self.query_one(GraphPanel).show(view)
        self.query_one(FormationView).show(view)
        self.query_one("#form-plot", ErrorPlot).set_series(view, formation_series(view))
        self.query_one("#centroid-plot", ErrorPlot).set_series(view, centroid_series(view))
        self.query_one(EventLog).show(view)

    @property
    def selected_vehicle(self) -> str | None:
        """The vehicle under the table's cursor."""
        return self.query_one(FleetTable).selected_vehicle

    def on_data_table_row_selected(self, event: DataTable.RowSelected) -> None:
        """Enter on a row opens the vehicle's detail view."""
        if event.row_key.value is not None:
            host(self).action_detail(str(event.row_key.value))


class DetailScreen(ModalScreen[None]):
    """One vehicle: every field, and its formation-error history."""

    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("escape", "app.pop_screen", "back"),
        Binding("enter", "app.pop_screen", "back", show=False),
    ]

    def __init__(self, vehicle_id: str) -> None:
        super().__init__()
        self.vehicle_id = vehicle_id

    def compose(self) -> ComposeResult:
        with Vertical(id="detail"):
            yield VehicleCard(self.vehicle_id, id="card")
            yield ErrorPlot(f"formation error of {self.vehicle_id}", id="vehicle-plot")

    ready = False

    def on_mount(self) -> None:
        self.ready = True
        host(self).redraw(force=True)

    def show(self, view: SwarmView) -> None:
        """Redraw from ``view`` (once composed)."""
        if not self.ready:
            return
        self.query_one(VehicleCard).show(view)
        hist = host(self).model.error_history(self.vehicle_id)
        self.query_one(ErrorPlot).set_series(view, [("|pi-pc-di|", "red", hist)])


class ConfirmScreen(ModalScreen[bool]):
    """Ask yes/no; ``y`` or the Yes button confirms, ``n``/Escape cancels."""

    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("y", "answer(True)", "yes"),
        Binding("n", "answer(False)", "no"),
        Binding("escape", "answer(False)", "cancel"),
    ]

    def __init__(self, question: str) -> None:
        super().__init__()
        self.question = question

    def compose(self) -> ComposeResult:
        with Vertical(id="dialog"):
            yield Label(self.question, id="question")
            with Horizontal(id="buttons"):
                yield Button("Yes (y)", variant="error", id="yes")
                yield Button("No (n)", variant="primary", id="no")

    def on_mount(self) -> None:
        self.query_one("#no", Button).focus()

    def action_answer(self, yes: bool) -> None:
        self.dismiss(yes)

    def on_button_pressed(self, event: Button.Pressed) -> None:
        self.dismiss(event.button.id == "yes")


class PromptScreen(ModalScreen[dict[str, str] | None]):
    """Fields to fill in: ``fields`` = [(name, label, default)]. Enter in any field submits
    every field's text; Escape cancels (``None``)."""

    BINDINGS: ClassVar[list[BindingType]] = [Binding("escape", "cancel", "cancel")]

    def __init__(self, title: str, fields: Sequence[tuple[str, str, str]]) -> None:
        super().__init__()
        self.title_text = title
        self.fields = list(fields)

    def compose(self) -> ComposeResult:
        with Vertical(id="dialog"):
            yield Label(self.title_text, id="question")
            for name, label, default in self.fields:
                yield Label(label, classes="field-label")
                yield Input(value=default, id=f"field-{name}")
            yield Label("Enter: send   Escape: cancel", classes="hint")

    def on_mount(self) -> None:
        if self.fields:
            self.query_one(f"#field-{self.fields[0][0]}", Input).focus()

    def values(self) -> dict[str, str]:
        """Each field's current text."""
        return {n: self.query_one(f"#field-{n}", Input).value.strip() for n, _, _ in self.fields}

    def on_input_submitted(self, event: Input.Submitted) -> None:
        event.stop()
        self.dismiss(self.values())

    def action_cancel(self) -> None:
        self.dismiss(None)
