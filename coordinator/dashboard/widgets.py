"""The dashboard's table and text widgets. Each draws one
:class:`~coordinator.dashboard.snapshot.SwarmView` when ``show(view)`` is called (by the app's
redraw timer), never per message; the plots are :mod:`coordinator.dashboard.plots`'.

* :class:`FleetTable`: one row per vehicle, coloured by health; only changed cells are updated.
* :class:`GraphPanel`: topology, lambda2, leader, the oldest neighbour links and worst edges.
* :class:`EventLog`: command replies and mission events, appended incrementally.
* :class:`VehicleCard`: every field of one vehicle (the detail screen).
"""

from __future__ import annotations

import math
from typing import Any

from rich.text import Text
from textual.widgets import DataTable, RichLog, Static

from coordinator.dashboard.snapshot import SwarmView, VehicleRow
from coordinator.dashboard.style import EVENT_STYLE, HEALTH_STYLE, fmt
from coordinator.dashboard.topology import describe_topology


class FleetTable(DataTable):
    """One row per vehicle; the id and health cells carry the health colour. A refresh
    updates only the cells whose text changed."""

    #: (key, label, width): every cell is right-aligned to its width after one space
    COLUMNS = (
        ("id", "ID", 4),
        ("health", "health", 6),
        ("mode", "mode", 8),
        ("armed", "arm", 3),
        ("x", "x N m", 6),
        ("y", "y E m", 6),
        ("alt", "alt m", 5),
        ("speed", "v m/s", 5),
        ("err", "err m", 5),
        ("hb", "hb s", 4),
        ("battery", "bat", 4),
    )

    def __init__(self, **kw: Any) -> None:
        super().__init__(cursor_type="row", zebra_stripes=True, cell_padding=0, **kw)
        self._cells: dict[str, tuple[str, ...]] = {}
        self.cell_updates = 0  #: cells rewritten so far (the bench reads it)

    def on_mount(self) -> None:
        for key, label, width in self.COLUMNS:
            self.add_column(
                " " + label.rjust(width) if key != "id" else " " + label.ljust(width), key=key
            )

    @classmethod
    def cells(cls, r: VehicleRow) -> tuple[str, ...]:
        """The text of each column of ``r`` (padded to the column's width)."""
        lead = "*" if r.is_leader else ""
        raw = (
            f"{r.vehicle_id}{lead}",
            r.health,
            (r.mode or "-")[:8],
            "yes" if r.armed else "no",
            fmt(r.pos_m[0], ".2f"),
            fmt(r.pos_m[1], ".2f"),
            fmt(r.alt_m, ".2f"),
            fmt(r.speed_mps, ".2f"),
            fmt(r.err_m, ".2f"),
            fmt(r.heartbeat_age_s, ".1f"),
            fmt(r.battery_frac * 100 if math.isfinite(r.battery_frac) else math.nan, ".0f", "%"),
        )
        return tuple(
            " " + (v.ljust(w) if k < 3 else v.rjust(w))
            for k, (v, (_key, _label, w)) in enumerate(zip(raw, cls.COLUMNS, strict=True))
        )

    def show(self, view: SwarmView) -> None:
        """Bring the table to ``view`` (new rows appended, changed cells rewritten)."""
        for r in view.rows:
            new = self.cells(r)
            style = HEALTH_STYLE[r.health]
            old = self._cells.get(r.vehicle_id)
            if old is None:
                self.add_row(
                    *(Text(c, style) if k < 2 else c for k, c in enumerate(new)),
                    key=r.vehicle_id,
                )
                self.cell_updates += len(new)
            elif old != new:
                for k, (a, b) in enumerate(zip(old, new, strict=True)):
                    if a != b or (k < 2 and old[1] != new[1]):
                        self.update_cell(
                            r.vehicle_id, self.COLUMNS[k][0], Text(b, style) if k < 2 else b
                        )
                        self.cell_updates += 1
            self._cells[r.vehicle_id] = new

    @property
    def selected_vehicle(self) -> str | None:
        """The vehicle id under the cursor."""
        if self.row_count == 0:
            return None
        try:
            key = self.coordinate_to_cell_key(self.cursor_coordinate).row_key
        except Exception:
            return None
        return None if key.value is None else str(key.value)


class GraphPanel(Static):
    """Topology, lambda2, leader, the oldest neighbour links (age of j's state at i) and the
    largest edge errors."""

    DEFAULT_CSS = """
    GraphPanel { height: 6; text-wrap: nowrap; text-overflow: ellipsis; }
    """

    def __init__(self, *, max_links: int = 6, **kw: Any) -> None:
        super().__init__("", **kw)
        self.max_links = max_links

    def show(self, view: SwarmView) -> None:
        """Redraw from ``view``."""
        self.update(self.text(view), layout=False)  # fixed height: no relayout

    def text(self, v: SwarmView) -> Text:
        """The panel's content."""
        ids = [r.vehicle_id for r in v.rows]
        out = Text(no_wrap=True, overflow="ellipsis")
        out.append("graph ", "bold")
        out.append(f"{describe_topology(ids, v.edges)}, {len(v.edges)} links  ")
        out.append("λ2 ")
        l2 = v.lambda2
        out.append(fmt(l2, ".3f"), "green" if math.isfinite(l2) and l2 > 1e-6 else "bold red")
        out.append(f"  leader {v.leader or '-'}\n")
        links = [(age, i, j) for i, d in v.neighbour_age_s.items() for j, age in d.items()]
        links.sort(key=lambda x: (-x[0] if math.isfinite(x[0]) else -math.inf, x[1], x[2]))
        out.append("oldest links  ", "bold")
        if not links:
            out.append("-")
        for age, i, j in links[: self.max_links]:
            style = "green" if age < 0.2 else "yellow" if age < 1.0 else "bold red"
            out.append(f"{i}←{j} ")
            out.append(f"{fmt(age, '.2f')}s", style)
            out.append("  ")
        out.append("\n")
        errs = sorted(v.edge_err_m.items(), key=lambda kv: (-kv[1], kv[0]))
        out.append("worst edges   ", "bold")
        if not errs:
            out.append("-")
        for (i, j), e in errs[: self.max_links]:
            out.append(f"{i}←{j} {fmt(e, '.2f')}m  ")
        return out


class EventLog(RichLog):
    """Mission events and command replies, newest at the bottom (appended incrementally)."""

    def __init__(self, **kw: Any) -> None:
        super().__init__(max_lines=500, wrap=False, markup=False, **kw)
        self._written = 0

    def show(self, view: SwarmView) -> None:
        """Append the lines that arrived since the last call."""
        new = view.events_total - self._written
        if new <= 0:
            return
        for ev in view.events[-min(new, len(view.events)) :]:
            line = Text(no_wrap=True)
            line.append(f"{ev.t_s:9.2f} ", "bright_black")
            line.append(f"{ev.state:<8} ", EVENT_STYLE.get(ev.state, "white"))
            line.append(ev.text)
            self.write(line)
        self._written = view.events_total


class VehicleCard(Static):
    """Every field of one vehicle."""

    def __init__(self, vehicle_id: str, **kw: Any) -> None:
        super().__init__("", **kw)
        self.vehicle_id = vehicle_id

    def show(self, view: SwarmView) -> None:
        """Redraw from ``view``."""
        self.update(self.text(view))

    def text(self, view: SwarmView) -> Text:
        """The card's content."""
        r = view.row(self.vehicle_id)
        out = Text()
        if r is None:
            out.append(f"vehicle {self.vehicle_id}: unknown", "bold red")
            return out
        out.append(f"vehicle {r.vehicle_id}", "bold")
        out.append(f"  {r.health}", HEALTH_STYLE[r.health])
        if r.reasons:
            out.append(f" ({'; '.join(r.reasons)})", HEALTH_STYLE[r.health])
        out.append("  leader" if r.is_leader else "")
        desired = view.desired_m.get(r.vehicle_id)
        lines = [
            ("autopilot", f"{r.autopilot or '-'}  mode {r.mode or '-'}  armed {r.armed}"),
            (
                "position",
                f"x {fmt(r.pos_m[0])} m N  y {fmt(r.pos_m[1])} m E  alt {fmt(r.alt_m)} m",
            ),
            ("desired", f"x {fmt(desired[0])} m  y {fmt(desired[1])} m" if desired else "-"),
            ("speed", f"{fmt(r.speed_mps)} m/s  yaw {fmt(math.degrees(r.yaw_rad), '.1f')} deg"),
            ("xi", f"({fmt(r.xi[0])}, {fmt(r.xi[1])})"),
            ("formation err", f"{fmt(r.err_m, '.3f')} m"),
            (
                "consensus err",
                f"({fmt(r.consensus_err_m[0], '.3f')}, {fmt(r.consensus_err_m[1], '.3f')}) m",
            ),
            ("thrust", f"{fmt(r.thrust_norm, '.3f')} (1 = hover)"),
            (
                "link",
                f"heartbeat {fmt(r.heartbeat_age_s, '.2f')} s  {fmt(r.msg_rate_hz, '.0f')}"
                f" msg/s  dropped {r.dropped}  state age {fmt(r.state_age_s, '.2f')} s",
            ),
            ("battery", f"{fmt(r.battery_frac * 100, '.0f')} %  {fmt(r.battery_v, '.2f')} V"),
            (
                "loop",
                f"latency {fmt(r.loop_latency_s * 1e3, '.1f')} ms  "
                f"jitter {fmt(r.loop_jitter_s * 1e3, '.1f')} ms",
            ),
            (
                "neighbours",
                "  ".join(
                    f"{j} {age:.2f}s"
                    for j, age in sorted(view.neighbour_age_s.get(r.vehicle_id, {}).items())
                )
                or "-",
            ),
            ("state seq", str(r.state_seq)),
        ]
        for name, value in lines:
            out.append(f"\n{name:>14}  ", "bright_black")
            out.append(value)
        return out
