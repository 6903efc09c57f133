"""Rate-limited warnings: a warning of one kind at most once every `period` seconds.

    throttle = Throttle(2.0, time.monotonic)
    if throttle.ready("stale"):
        warn("...")
"""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable


class Throttle:
    """Says whether a warning of `kind` may go out now: the first at once, then at most one
    every `period` s of `clock` (a per-call `period` overrides it)."""

    def __init__(self, period: float, clock: Callable[[], float]) -> None:
        self.period, self._clock = period, clock
        self._last: dict[Hashable, float] = {}  # kind -> clock time of its last warning

    def ready(self, kind: Hashable = None, period: float | None = None) -> bool:
        now = self._clock()
        if now - self._last.get(kind, -math.inf) >= (self.period if period is None else period):
            self._last[kind] = now
            return True
        return False
