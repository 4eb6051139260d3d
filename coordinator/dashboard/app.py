"""``DashApp``: the operator's terminal dashboard (a thin Textual App).

It owns a :class:`~coordinator.dashboard.model.SwarmModel` fed by a data source
(:mod:`coordinator.dashboard.source`), redraws every screen on the stack from one
``model.snapshot()`` on a timer (``refresh_hz``, 5-10 Hz; never per message), and turns key
presses and command-palette entries into :class:`~coordinator.bus.codec.CommandMsg`:

=====  ==========  ===========================================================
key    command     args
=====  ==========  ===========================================================
t      takeoff     ``{altitude_m}`` (prompted)
f      form        ``{shape, size_m, rotation_deg}`` (prompted)
g      topology    ``{kind}`` (prompted)
r      track       ``{reference: {kind, ...}, duration_s}`` (prompted)
h      hold        ``{}``
l      land        ``{}`` after a yes/no confirmation
d      disarm      ``{}`` after a yes/no confirmation
enter  -           detail view of the vehicle under the cursor
q      -           quit
=====  ==========  ===========================================================
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from textual.app import App
from textual.binding import Binding, BindingType
from textual.command import DiscoveryHit, Hit, Hits, Provider
from textual.screen import ModalScreen

from coordinator.bus.codec import CommandMsg, EventMsg
from coordinator.dashboard.model import SwarmModel
from coordinator.dashboard.screens import (
    ConfirmScreen,
    DashboardScreen,
    DashHost,
    DetailScreen,
    PromptScreen,
)
from coordinator.dashboard.snapshot import SwarmView
from coordinator.dashboard.source import DashSource
from coordinator.mission.steps import SHAPES, TOPOLOGY_KINDS, StepError, from_command

#: the graph kinds the topology prompt offers (those without an edge list)
PROMPT_GRAPH_KINDS = tuple(k for k in TOPOLOGY_KINDS if k != "edges")

#: reference kinds the track prompt knows, and the argument its "point" field fills
REFERENCE_POINT = {
    "ramp": "end_m",
    "constant": "point_m",
    "circle": "centre_m",
    "sinusoid": "centre_m",
}

#: (action, title, help) of the command palette's mission commands
MISSION_COMMANDS = (
    ("takeoff", "Take off", "arm and climb every vehicle to an altitude (prompt)"),
    ("form", "Form", "change the formation: shape, size, rotation (prompt)"),
    ("topology", "Topology", "change the communication graph (prompt)"),
    ("track", "Track reference", "drive the centroid along a reference (prompt)"),
    ("hold", "Hold", "hold the formation where it is"),
    ("land", "Land all", "land every vehicle (asks for confirmation)"),
    ("disarm", "Disarm all", "disarm every vehicle (asks for confirmation)"),
    ("detail", "Vehicle detail", "open the selected vehicle's detail view"),
)


class MissionCommands(Provider):
    """The mission commands in the command palette (the same actions as the keys)."""

    def _entries(self) -> Iterable[tuple[str, str, Callable[[], Any]]]:
        app = self.app
        for action, title, help_text in MISSION_COMMANDS:
            yield title, help_text, getattr(app, f"action_{action}")

    async def discover(self) -> Hits:
        for title, help_text, cb in self._entries():
            yield DiscoveryHit(title, cb, help=help_text)

    async def search(self, query: str) -> Hits:
        matcher = self.matcher(query)
        for title, help_text, cb in self._entries():
            score = matcher.match(title)
            if score > 0:
                yield Hit(score, matcher.highlight(title), cb, help=help_text)


class CommandInputError(ValueError):
    """A prompt's field cannot become a command argument (``field`` names it)."""

    def __init__(self, field: str, reason: str) -> None:
        self.field = field
        super().__init__(f"{field}: {reason}")


def _float(values: dict[str, str], name: str) -> float:
    """A prompt field as a number (its range is the step registry's to check)."""
    try:
        x = float(values[name])
    except (KeyError, ValueError):
        raise CommandInputError(name, f"{values.get(name)!r} is not a number") from None
    if not math.isfinite(x):
        raise CommandInputError(name, f"{x} must be finite")
    return x


def _point(text: str, name: str) -> list[float]:
    try:
        parts = [float(p) for p in text.replace(",", " ").split()]
    except ValueError:
        raise CommandInputError(name, f"{text!r} is not 'x, y'") from None
    if len(parts) != 2 or not all(math.isfinite(p) for p in parts):
        raise CommandInputError(name, f"{text!r} is not 'x, y'")
    return parts


def takeoff_args(values: dict[str, str]) -> dict[str, Any]:
    """``{altitude_m}`` from the takeoff prompt."""
    return {"altitude_m": _float(values, "altitude_m")}


def form_args(values: dict[str, str]) -> dict[str, Any]:
    """``{shape, size_m, rotation_deg}`` from the form prompt."""
    return {
        "shape": values.get("shape", ""),
        "size_m": _float(values, "size_m"),
        "rotation_deg": _float(values, "rotation_deg"),
    }


def topology_args(values: dict[str, str]) -> dict[str, Any]:
    """``{kind}`` from the topology prompt (:data:`PROMPT_GRAPH_KINDS`)."""
    kind = values.get("kind", "")
    if kind not in PROMPT_GRAPH_KINDS:
        raise CommandInputError("kind", f"{kind!r} is not one of {', '.join(PROMPT_GRAPH_KINDS)}")
    return {"kind": kind}


def track_args(values: dict[str, str]) -> dict[str, Any]:
    """``{reference: {kind, <point>, ...extra}, duration_s}`` from the track prompt."""
    kind = values.get("kind", "")
    if kind not in REFERENCE_POINT:
        raise CommandInputError("kind", f"{kind!r} is not one of {', '.join(REFERENCE_POINT)}")
    ref: dict[str, Any] = {"kind": kind, REFERENCE_POINT[kind]: _point(values["point"], "point")}
    if kind == "ramp":
        ref["smooth"] = True
    extra = values.get("extra", "")
    if extra:
        try:
            more = json.loads(extra)
        except ValueError:
            raise CommandInputError("extra", f"{extra!r} is not a JSON object") from None
        if not isinstance(more, dict):
            raise CommandInputError("extra", f"{extra!r} is not a JSON object")
        ref.update(more)
    return {"reference": ref, "duration_s": _float(values, "duration_s")}


def checked_args(command: str, args: dict[str, Any]) -> dict[str, Any]:
    """``args`` once the step registry accepts them (:func:`~coordinator.mission.steps.
    from_command`: every field's type, range and choices, as the coordinator checks them)."""
    try:
        from_command(command, args)
    except StepError as exc:
        raise CommandInputError(exc.field or command, exc.reason) from None
    return args


class DashApp(App[int]):
    """The dashboard. ``source`` feeds the model and carries commands; ``refresh_hz`` the
    redraw rate; ``id_prefix`` starts every command id (``"<prefix>-<n>"``)."""

    CSS_PATH = Path(__file__).with_name("app.tcss")
    TITLE = "formup dash"
    COMMANDS = App.COMMANDS | {MissionCommands}

    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("t", "takeoff", "takeoff"),
        Binding("f", "form", "form"),
        Binding("g", "topology", "topology"),
        Binding("r", "track", "track"),
        Binding("h", "hold", "hold"),
        Binding("l", "land", "land all"),
        Binding("d", "disarm", "disarm"),
        Binding("enter", "detail", "detail", show=False),
        Binding("q", "quit", "quit"),
    ]

    def __init__(
        self,
        source: DashSource,
        *,
        refresh_hz: float = 8.0,
        id_prefix: str = "dash",
        model: SwarmModel | None = None,
    ) -> None:
        super().__init__()
        if not 0.5 <= refresh_hz <= 30.0:
            raise ValueError(f"refresh_hz={refresh_hz} outside 0.5..30")
        self.source = source
        self.model = model or SwarmModel(source.swarm, clock=source.clock)
        self.refresh_hz = refresh_hz
        self.id_prefix = id_prefix
        self.sent: list[CommandMsg] = []
        self.redraws = 0
        self._n = 0
        self._drawn_version = -1
        self._drawn_s = -math.inf
        self.view: SwarmView | None = None

    # ------------------------------------------------------------------ life cycle

    def on_mount(self) -> None:
        self.sub_title = f"swarm {self.source.swarm}"
        self.push_screen(DashboardScreen())
        self.source.start(self.model)
        self.redraw(force=True)
        self.set_interval(1.0 / self.refresh_hz, self.redraw)

    def on_unmount(self) -> None:
        self.source.close()

    def redraw(self, force: bool = False) -> None:
        """One snapshot of the model to every screen on the stack. Skipped when nothing arrived
        and the last redraw is under a second old (ages still tick once a second)."""
        now = self.model.clock()
        if not force and self.model.version == self._drawn_version and now - self._drawn_s < 1.0:
            return
        self._drawn_version, self._drawn_s = self.model.version, now
        view = self.model.snapshot()
        self.view = view
        for screen in self.screen_stack:
            show = getattr(screen, "show", None)
            if show is not None:
                show(view)
        self.redraws += 1

    # ------------------------------------------------------------------ commands

    def send_command(self, command: str, args: dict[str, Any] | None = None) -> CommandMsg:
        """Publish ``command`` with ``args`` through the source; returns the message sent."""
        self._n += 1
        cmd = CommandMsg(
            command=command,
            command_id=f"{self.id_prefix}-{self._n}",
            args=dict(args or {}),
            source=self.id_prefix,
            stamp_s=self.model.clock(),
        )
        self.model.on_command_sent(cmd)  # first: a source may answer synchronously
        try:
            self.source.send(cmd)
        except Exception as exc:  # the bus closed under us: say so, never crash the UI
            self.model.on_event(EventMsg("failed", cmd.command_id, f"not sent: {exc}"))
            self.notify(f"{command}: not sent ({exc})", severity="error")
        else:
            self.sent.append(cmd)
        self.redraw(force=True)
        return cmd

    def _prompted(
        self,
        command: str,
        title: str,
        fields: list[tuple[str, str, str]],
        build: Callable[[dict[str, str]], dict[str, Any]],
    ) -> None:
        if self._modal_open():
            return

        def done(values: dict[str, str] | None) -> None:
            if values is None:
                return
            try:
                args = checked_args(command, build(values))
            except CommandInputError as exc:
                self.notify(f"{command} not sent: {exc}", severity="error")
                return
            self.send_command(command, args)

        self.push_screen(PromptScreen(title, fields), done)

    def _modal_open(self) -> bool:
        return isinstance(self.screen, ModalScreen)

    def _confirmed(self, command: str, question: str) -> None:
        if self._modal_open():
            return

        def done(yes: bool | None) -> None:
            if yes:
                self.send_command(command, {})

        self.push_screen(ConfirmScreen(question), done)

    def action_takeoff(self) -> None:
        """Prompt for the altitude, send ``takeoff``."""
        self._prompted("takeoff", "Take off", [("altitude_m", "altitude (m)", "2.0")], takeoff_args)

    def action_form(self) -> None:
        """Prompt for shape, size and rotation, send ``form``."""
        self._prompted(
            "form",
            "Formation",
            [
                ("shape", f"shape ({', '.join(SHAPES)})", "triangle"),
                ("size_m", "size (m)", "2.0"),
                ("rotation_deg", "rotation (deg)", "0"),
            ],
            form_args,
        )

    def action_topology(self) -> None:
        """Prompt for the graph kind, send ``topology``."""
        kinds = ", ".join(PROMPT_GRAPH_KINDS)
        self._prompted(
            "topology",
            "Communication graph",
            [("kind", f"kind ({kinds})", "cycle")],
            topology_args,
        )

    def action_track(self) -> None:
        """Prompt for a reference, send ``track``."""
        self._prompted(
            "track",
            "Track a reference",
            [
                ("kind", f"reference ({', '.join(REFERENCE_POINT)})", "ramp"),
                ("point", "end / point / centre: x north, y east (m)", "2, 0"),
                ("extra", 'more fields as JSON, e.g. {"radius_m": 1, "period_s": 20}', ""),
                ("duration_s", "duration (s)", "20"),
            ],
            track_args,
        )

    def action_hold(self) -> None:
        """Send ``hold`` at once."""
        if self._modal_open():
            return
        self.send_command("hold", {})

    def action_land(self) -> None:
        """Ask, then send ``land``."""
        self._confirmed("land", "Land ALL vehicles?")

    def action_disarm(self) -> None:
        """Ask, then send ``disarm`` (motors stop: in the air the vehicles fall)."""
        self._confirmed("disarm", "Disarm ALL vehicles? In flight they will fall.")

    def action_detail(self, vehicle_id: str | None = None) -> None:
        """Open the detail view of ``vehicle_id`` or of the selected vehicle."""
        if self._modal_open():
            return
        if vehicle_id is None:
            screen = self.screen
            vehicle_id = getattr(screen, "selected_vehicle", None)
        if vehicle_id is None:
            self.notify("no vehicle selected", severity="warning")
            return
        self.push_screen(DetailScreen(vehicle_id))


if TYPE_CHECKING:  # DashApp is what the screens expect of their app
    _HOST: type[DashHost] = DashApp
