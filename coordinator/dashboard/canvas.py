"""Braille drawing into rich Text, with no Textual: a character grid of 2 x 4 dots per cell (one
colour per cell), pixels set one by one or along Bresenham segments, characters written over them.
"""

from __future__ import annotations

from rich.text import Text

_BRAILLE_BITS = ((0x01, 0x08), (0x02, 0x10), (0x04, 0x20), (0x40, 0x80))  # [row][col]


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
