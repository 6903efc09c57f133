"""The command-line tools' progress bar: `stage [#####.....] done/total`, on stderr.

On a terminal the line is redrawn in place (at most every REDRAW_PERIOD s, and at each stage's
end). A log file gets nothing, or with `quarters=True` one line per quarter of each stage (a
long run piped to a file still says how far it got).

    bar = ProgressBar(enabled=not quiet)
    bar("search", done, total)                    # the bar
    bar("lockstep", k, steps, "t = 1.2 / 20 s")   # the bar and a note after it
    bar.close()
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

#: least wall time between two redraws on a terminal [s]
REDRAW_PERIOD = 0.1


class ProgressBar:
    """A one-line text progress bar (see the module docstring); callable as (stage, done, total)."""

    def __init__(self, stream: TextIO | None = None, width: int = 30, enabled: bool = True,
                 quarters: bool = False) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.width = width
        self.tty = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.quarters = enabled and quarters and not self.tty
        self._stage: str | None = None
        self._drawn: tuple | None = None
        self._last_draw = -float("inf")
        self._next_quarter = 1

    def __call__(self, stage: str, done: int, total: int, note: str = "") -> None:
        if not (self.tty or self.quarters):
            return
        if stage != self._stage:
            if self._stage is not None and self.tty:
                self.stream.write("\n")
            self._stage, self._drawn, self._next_quarter = stage, None, 1
        fraction = min(max(done / total, 0.0), 1.0) if total else 1.0
        filled = int(round(fraction * self.width))
        text = (f"{stage:<16} [{'#' * filled}{'.' * (self.width - filled)}] {done}/{total}"
                + (f"  {note}" if note else ""))
        if self.tty:
            self._redraw(text, (stage, filled, done >= total, note), done >= total)
        elif fraction >= self._next_quarter / 4:
            while fraction >= self._next_quarter / 4:
                self._next_quarter += 1
            self.stream.write(text + "\n")
            self.stream.flush()

    def _redraw(self, text: str, drawn: tuple, last: bool) -> None:
        now = time.monotonic()
        if drawn == self._drawn or (not last and now - self._last_draw < REDRAW_PERIOD):
            return
        self._drawn, self._last_draw = drawn, now
        self.stream.write("\r" + text + "  ")
        self.stream.flush()

    def close(self) -> None:
        if self.tty and self._stage is not None:
            self.stream.write("\n")
            self.stream.flush()
        self._stage = None
        self._drawn = None
