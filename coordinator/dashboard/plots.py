"""The dashboard's plots, drawn on a :class:`~coordinator.dashboard.canvas.BrailleCanvas` from one
:class:`~coordinator.dashboard.snapshot.SwarmView` per redraw.

* :class:`FormationView`: top-down map in the paper's axes (x north up, y east right, square
  pixels: a braille pixel is half a cell wide and a quarter of a cell tall, so one metre is as many
  pixels on both axes): tracks, graph edges, desired slots, vehicles, centroid and reference.
* :class:`ErrorPlot`: a time plot of one or more series (metres, from 0, over the last
  ``window_s`` seconds) with the mission phases marked; :func:`formation_series` (max and rms of
  ``|p_i - p_c - d_i|``) and :func:`centroid_series` (``|p_c - p_ref|``) are its usual series.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

from rich.text import Text
from textual.widget import Widget

from coordinator.dashboard.canvas import BrailleCanvas
from coordinator.dashboard.snapshot import SwarmView
from coordinator.dashboard.style import HEALTH_STYLE, TRACK_STYLES, fmt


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
            out.append(f"{label} {fmt(last, '.2f')}")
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
