"""The dashboard's widgets. Each draws one :class:`~coordinator.dashboard.model.SwarmView` when
``show(view)`` is called (by the app's redraw timer), never per message.

* :class:`FleetTable`: one row per vehicle, coloured by health; only changed cells are updated.
* :class:`FormationView`: top-down map in the paper's axes (x north up, y east right, square
  pixels): tracks, graph edges, desired slots, vehicles, centroid and reference, in braille.
* :class:`ErrorPlot`: a time plot of one or more series with the mission phases marked.
* :class:`GraphPanel`: topology, lambda2, leader, the oldest neighbour links and worst edges.
* :class:`EventLog`: command replies and mission events, appended incrementally.
* :class:`VehicleCard`: every field of one vehicle (the detail screen).

Drawing is plain Python on a :class:`BrailleCanvas` (2 x 4 dots per cell, one colour per cell).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

from rich.text import Text
from textual.widget import Widget
from textual.widgets import DataTable, RichLog, Static

from coordinator.dashboard.model import SwarmView, VehicleRow, describe_topology

HEALTH_STYLE = {"ok": "green", "warn": "yellow", "bad": "bold red", "lost": "dim red"}
EVENT_STYLE = {
    "sent": "cyan",
    "accepted": "green",
    "running": "blue",
    "done": "bold green",
    "rejected": "bold red",
    "failed": "bold red",
    "info": "white",
}
#: colours of vehicles' tracks, cycled
TRACK_STYLES = ("cyan", "magenta", "green", "yellow", "blue", "bright_red", "bright_cyan")

_BRAILLE_BITS = ((0x01, 0x08), (0x02, 0x10), (0x04, 0x20), (0x40, 0x80))  # [row][col]


def _fmt(value: float, spec: str = ".2f", unit: str = "") -> str:
    if value is None or not math.isfinite(value):
        return "-"
    return f"{value:{spec}}{unit}"


class BrailleCanvas:
    """A ``cols`` x ``rows`` character grid drawn in braille dots (``2 cols`` x ``4 rows`` px).

    ``dot(px, py)`` sets one pixel (px right, py down); ``line`` joins two pixels (Bresenham);
    ``put(col, row, text)`` writes characters over the dots. Each cell keeps the style of its
    last drawing; :meth:`to_text` returns the rich Text.
    """

    def __init__(self, cols: int, rows: int) -> None:
        self.cols = max(1, cols)
        self.rows = max(1, rows)
        self.width_px = 2 * self.cols
        self.height_px = 4 * self.rows
        n = self.cols * self.rows
        self._bits = [0] * n
        self._style: list[str] = [""] * n
        self._chars: dict[int, tuple[str, str]] = {}

    def dot(self, px: int, py: int, style: str = "") -> None:
        """Set the pixel ``(px, py)`` (ignored outside the canvas)."""
        if 0 <= px < self.width_px and 0 <= py < self.height_px:
            k = (py >> 2) * self.cols + (px >> 1)
            self._bits[k] |= _BRAILLE_BITS[py & 3][px & 1]
            if style:
                self._style[k] = style

    def line(self, x0: int, y0: int, x1: int, y1: int, style: str = "", step: int = 1) -> None:
        """Draw the segment between two pixels; ``step > 1`` dots every ``step`` pixels."""
        dx, dy = abs(x1 - x0), -abs(y1 - y0)
        sx, sy = (1 if x0 < x1 else -1), (1 if y0 < y1 else -1)
        err = dx + dy
        n = 0
        limit = 4 * (self.width_px + self.height_px)
        while True:
            if n % step == 0:
                self.dot(x0, y0, style)
            if (x0 == x1 and y0 == y1) or n > limit:
                return
            n += 1
            e2 = 2 * err
            if e2 >= dy:
                err += dy
                x0 += sx
            if e2 <= dx:
                err += dx
                y0 += sy

    def put(self, col: int, row: int, text: str, style: str = "") -> None:
        """Write ``text`` from cell ``(col, row)`` rightwards, over any dots."""
        if not 0 <= row < self.rows:
            return
        for k, ch in enumerate(text):
            c = col + k
            if 0 <= c < self.cols:
                self._chars[row * self.cols + c] = (ch, style)

    def to_text(self) -> Text:
        """The grid as rich Text, one line per row, runs of one style as one span."""
        out = Text(no_wrap=True, overflow="crop")
        for r in range(self.rows):
            base = r * self.cols
            run: list[str] = []
            run_style = None
            for c in range(self.cols):
                k = base + c
                hit = self._chars.get(k)
                if hit is not None:
                    ch, st = hit
                else:
                    b = self._bits[k]
                    ch, st = (chr(0x2800 + b), self._style[k]) if b else (" ", "")
                if st != run_style and run:
                    out.append("".join(run), run_style or None)
                    run = []
                run_style = st
                run.append(ch)
            if run:
                out.append("".join(run), run_style or None)
            if r < self.rows - 1:
                out.append("\n")
        return out


class _Mapper:
    """World (x north, y east; m) -> canvas pixel, equal scale on both axes, north up."""

    def __init__(self, pts: Iterable[tuple[float, float]], w_px: int, h_px: int) -> None:
        xs: list[float] = []
        ys: list[float] = []
        for x, y in pts:
            if math.isfinite(x) and math.isfinite(y):
                xs.append(x)
                ys.append(y)
        if not xs:
            xs, ys = [-5.0, 5.0], [-5.0, 5.0]
        x_lo, x_hi, y_lo, y_hi = min(xs), max(xs), min(ys), max(ys)
        span = max(x_hi - x_lo, y_hi - y_lo, 2.0) * 1.15
        # square pixels: a braille pixel is half a cell wide and a quarter of a cell tall
        self.m_per_px = max(span / max(w_px - 2, 1), span / max(h_px - 2, 1))
        self.xc = 0.5 * (x_lo + x_hi)
        self.yc = 0.5 * (y_lo + y_hi)
        self.w_px, self.h_px = w_px, h_px

    def __call__(self, x: float, y: float) -> tuple[int, int]:
        px = round(self.w_px / 2 + (y - self.yc) / self.m_per_px)
        py = round(self.h_px / 2 - (x - self.xc) / self.m_per_px)
        return px, py


class FormationView(Widget):
    """Top-down formation map (paper axes: x north up, y east right, metres).

    Dots: recent tracks (one colour per vehicle), graph edges (dim blue); glyphs: ``o`` desired
    slot, the vehicle's id at its position (coloured by health, ``*`` when there are too many to
    label), ``+`` centroid, ``@`` reference. The bottom line gives the scale.
    """

    DEFAULT_CSS = """
    FormationView { height: 1fr; min-height: 8; text-wrap: nowrap; text-overflow: clip; }
    """

    def __init__(self, *, track_points: int = 80, **kw: Any) -> None:
        super().__init__(**kw)
        self.view: SwarmView | None = None
        self.track_points = track_points

    def show(self, view: SwarmView) -> None:
        """Redraw from ``view``."""
        self.view = view
        self.refresh()

    def render(self) -> Text:
        cols, rows = self.size.width, self.size.height
        if self.view is None or cols < 4 or rows < 3:
            return Text("waiting for data...")
        return self.draw(self.view, cols, rows)

    def draw(self, v: SwarmView, cols: int, rows: int) -> Text:
        """The map of ``v`` on ``cols`` x ``rows`` cells (the last row is the legend)."""
        canvas = BrailleCanvas(cols, rows - 1)
        pos = {r.vehicle_id: r.pos_m for r in v.rows}
        tracks = {vid: t[-self.track_points :] for vid, t in v.tracks.items()}
        pts: list[tuple[float, float]] = list(pos.values()) + list(v.desired_m.values())
        for t in tracks.values():
            pts.extend(t)
        if v.centroid_m:
            pts.append(v.centroid_m)
        if v.reference_m:
            pts.append(v.reference_m)
        mp = _Mapper(pts, canvas.width_px, canvas.height_px)
        for k, (_vid, t) in enumerate(tracks.items()):
            style = TRACK_STYLES[k % len(TRACK_STYLES)]
            for x, y in t:
                canvas.dot(*mp(x, y), style=f"dim {style}")
        for i, j in v.edges:
            if i in pos and j in pos and math.isfinite(pos[i][0]) and math.isfinite(pos[j][0]):
                a, b = mp(*pos[i]), mp(*pos[j])
                canvas.line(a[0], a[1], b[0], b[1], "blue", step=2)
        for px, py in (mp(*p) for p in v.desired_m.values()):
            canvas.put(px >> 1, py >> 2, "o", "bright_black")
        label = len(v.rows) <= 30
        for r in v.rows:
            if not math.isfinite(r.pos_m[0]):
                continue
            px, py = mp(*r.pos_m)
            style = HEALTH_STYLE[r.health] + (" reverse" if r.is_leader else "")
            canvas.put(px >> 1, py >> 2, r.vehicle_id if label else "*", style)
        if v.reference_m:
            px, py = mp(*v.reference_m)
            canvas.put(px >> 1, py >> 2, "@", "bold magenta")
        if v.centroid_m:
            px, py = mp(*v.centroid_m)
            canvas.put(px >> 1, py >> 2, "+", "bold yellow")
        text = canvas.to_text()
        legend = Text(no_wrap=True, overflow="crop")
        legend.append("\n")
        legend.append(f"N^ E> 1 cell = {2 * mp.m_per_px:.2f} m  ", "bright_black")
        legend.append("+", "bold yellow")
        legend.append(" centroid ", "bright_black")
        legend.append("@", "bold magenta")
        legend.append(" reference ", "bright_black")
        legend.append("o", "bright_black")
        legend.append(" slot", "bright_black")
        text.append_text(legend)
        return text


class ErrorPlot(Widget):
    """A time plot of ``series(view)`` over the last ``window_s`` seconds (metres, from 0).

    Phase changes are vertical dotted lines labelled with the phase's name at the top.
    """

    DEFAULT_CSS = """
    ErrorPlot { height: 1fr; min-height: 5; text-wrap: nowrap; text-overflow: clip; }
    """

    def __init__(self, title: str, *, window_s: float = 60.0, **kw: Any) -> None:
        super().__init__(**kw)
        self.title = title
        self.window_s = window_s
        self.view: SwarmView | None = None
        self.series: list[tuple[str, str, Sequence[tuple[float, float]]]] = []

    def set_series(
        self, view: SwarmView, series: list[tuple[str, str, Sequence[tuple[float, float]]]]
    ) -> None:
        """Redraw with ``series`` = [(label, style, [(t_s, value)])] at ``view.now_s``."""
        self.view = view
        self.series = series
        self.refresh()

    def render(self) -> Text:
        cols, rows = self.size.width, self.size.height
        if self.view is None or cols < 12 or rows < 3:
            return Text(self.title)
        return self.draw(self.view.now_s, self.view.phase_marks, cols, rows)

    def draw(
        self,
        now_s: float,
        phase_marks: Sequence[tuple[float, str]],
        cols: int,
        rows: int,
    ) -> Text:
        """Title line, plot area with a y axis, and the time axis line."""
        axis_w = 7
        pw, ph = cols - axis_w, rows - 2
        first = min((d[0][0] for _l, _s, d in self.series if d), default=now_s)
        span = min(self.window_s, max(now_s - first, 10.0))
        t_lo = now_s - span
        y_hi = 0.0
        for _l, _s, data in self.series:
            for t, y in data:
                if t >= t_lo and math.isfinite(y):
                    y_hi = max(y_hi, y)
        y_hi = _nice_ceiling(y_hi if y_hi > 0 else 1.0)
        canvas = BrailleCanvas(pw, ph)
        W, H = canvas.width_px, canvas.height_px

        def to_px(t: float, y: float) -> tuple[int, int]:
            return (
                round((t - t_lo) / span * (W - 1)),
                round((1.0 - y / y_hi) * (H - 1)),
            )

        marks = [(to_px(t, 0.0)[0], name) for t, name in phase_marks if t >= t_lo]
        for px, _name in marks:
            canvas.line(px, 0, px, H - 1, "bright_black", step=2)
        for _label, style, data in self.series:
            prev = None
            for t, y in data:
                if t < t_lo or not math.isfinite(y):
                    prev = None
                    continue
                p = to_px(t, y)
                if prev is not None:
                    canvas.line(prev[0], prev[1], p[0], p[1], style)
                else:
                    canvas.dot(p[0], p[1], style)
                prev = p
        for k, (px, name) in enumerate(marks):
            col = (px >> 1) + 1
            room = ((marks[k + 1][0] >> 1) - col) if k + 1 < len(marks) else pw - col
            canvas.put(col, 0, name[: max(room, 0)], "italic bright_black")
        out = Text(no_wrap=True, overflow="crop")
        out.append(self.title + " m", "bold")
        for label, style, data in self.series:
            last = next((y for t, y in reversed(data) if math.isfinite(y)), math.nan)
            out.append(" ")
            out.append("━", style)
            out.append(f"{label} {_fmt(last, '.2f')}")
        out.append("\n")
        plot = canvas.to_text().split("\n")
        for r, line in enumerate(plot):
            if r == 0:
                lab = f"{y_hi:>6.2g}"
            elif r == len(plot) - 1:
                lab = f"{0:>6}"
            else:
                lab = ""
            out.append(f"{lab:>6}┤", "bright_black")
            out.append_text(line)
            out.append("\n")
        foot = f"{-span:.0f} s".ljust(pw - 3) + "now"
        out.append(" " * axis_w + foot, "bright_black")
        return out


def _nice_ceiling(y: float) -> float:
    """Smallest of 1, 2, 2.5, 5 x 10^k at or above ``y`` (y > 0)."""
    k = math.floor(math.log10(y))
    for m in (1.0, 2.0, 2.5, 5.0, 10.0):
        if m * 10**k >= y * (1 - 1e-9):
            return m * 10**k
    return 10.0 ** (k + 1)


def formation_series(view: SwarmView) -> list[tuple[str, str, Sequence[tuple[float, float]]]]:
    """Max and rms of |p_i - p_c - d_i| over the vehicles."""
    h = view.formation_err_hist
    return [
        ("max", "red", [(t, mx) for t, mx, _ in h]),
        ("rms", "cyan", [(t, rms) for t, _, rms in h]),
    ]


def centroid_series(view: SwarmView) -> list[tuple[str, str, Sequence[tuple[float, float]]]]:
    """|p_c - p_ref|."""
    return [("|pc-r|", "yellow", view.centroid_err_hist)]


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
            _fmt(r.pos_m[0], ".2f"),
            _fmt(r.pos_m[1], ".2f"),
            _fmt(r.alt_m, ".2f"),
            _fmt(r.speed_mps, ".2f"),
            _fmt(r.err_m, ".2f"),
            _fmt(r.heartbeat_age_s, ".1f"),
            _fmt(r.battery_frac * 100 if math.isfinite(r.battery_frac) else math.nan, ".0f", "%"),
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
        out.append(_fmt(l2, ".3f"), "green" if math.isfinite(l2) and l2 > 1e-6 else "bold red")
        out.append(f"  leader {v.leader or '-'}\n")
        links = [(age, i, j) for i, d in v.neighbour_age_s.items() for j, age in d.items()]
        links.sort(key=lambda x: (-x[0] if math.isfinite(x[0]) else -math.inf, x[1], x[2]))
        out.append("oldest links  ", "bold")
        if not links:
            out.append("-")
        for age, i, j in links[: self.max_links]:
            style = "green" if age < 0.2 else "yellow" if age < 1.0 else "bold red"
            out.append(f"{i}←{j} ")
            out.append(f"{_fmt(age, '.2f')}s", style)
            out.append("  ")
        out.append("\n")
        errs = sorted(v.edge_err_m.items(), key=lambda kv: (-kv[1], kv[0]))
        out.append("worst edges   ", "bold")
        if not errs:
            out.append("-")
        for (i, j), e in errs[: self.max_links]:
            out.append(f"{i}←{j} {_fmt(e, '.2f')}m  ")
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
                f"x {_fmt(r.pos_m[0])} m N  y {_fmt(r.pos_m[1])} m E  alt {_fmt(r.alt_m)} m",
            ),
            ("desired", f"x {_fmt(desired[0])} m  y {_fmt(desired[1])} m" if desired else "-"),
            ("speed", f"{_fmt(r.speed_mps)} m/s  yaw {_fmt(math.degrees(r.yaw_rad), '.1f')} deg"),
            ("xi", f"({_fmt(r.xi[0])}, {_fmt(r.xi[1])})"),
            ("formation err", f"{_fmt(r.err_m, '.3f')} m"),
            (
                "consensus err",
                f"({_fmt(r.consensus_err_m[0], '.3f')}, {_fmt(r.consensus_err_m[1], '.3f')}) m",
            ),
            ("thrust", f"{_fmt(r.thrust_norm, '.3f')} (1 = hover)"),
            (
                "link",
                f"heartbeat {_fmt(r.heartbeat_age_s, '.2f')} s  {_fmt(r.msg_rate_hz, '.0f')}"
                f" msg/s  dropped {r.dropped}  state age {_fmt(r.state_age_s, '.2f')} s",
            ),
            ("battery", f"{_fmt(r.battery_frac * 100, '.0f')} %  {_fmt(r.battery_v, '.2f')} V"),
            (
                "loop",
                f"latency {_fmt(r.loop_latency_s * 1e3, '.1f')} ms  "
                f"jitter {_fmt(r.loop_jitter_s * 1e3, '.1f')} ms",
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
