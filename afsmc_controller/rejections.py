"""Counts of rejected controller inputs by kind, with a throttled one-line warning each (ROS-free).

The input supervisors (`afsmc_controller.timebase`, `afsmc_controller.reference_supervisor`)
count every input they refuse here; the node publishes the counts on controller_state and
names them in its exit summary.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

from afsmc_common.throttle import Throttle

#: at most one warning per kind in this many seconds [s]
WARN_PERIOD = 2.0

Why = str | Callable[[], str]


class Rejections:
    """Counts rejected inputs by kind and warns about them, at most once per kind every
    `period` seconds of `clock` (the text, maybe a callable, is only built then: a flood of
    bad messages costs little). `warn` gets the whole line; None: count only.

    `total` counts every rejection, `counts[kind]` those of one kind; `what` names the inputs
    in the warnings ("measurement", "reference window").
    """

    def __init__(self, kinds: Sequence[str], what: str, warn: Callable[[str], None] | None = None,
                 period: float = WARN_PERIOD, clock: Callable[[], float] = time.monotonic) -> None:
        self.kinds = tuple(kinds)
        self.what = what
        self.counts = dict.fromkeys(self.kinds, 0)
        self.total = 0
        self._warn = warn
        self._throttle = Throttle(period, clock)

    def reject(self, kind: str, why: Why) -> None:
        """Count one rejected input of `kind` (one of `kinds`); warn why unless throttled."""
        self.counts[kind] += 1
        self.total += 1
        if self._warn is None:
            return
        if self._throttle.ready(kind):
            text = why() if callable(why) else why
            self._warn(f"rejecting a {self.what}: {text} ({self.total} rejected, "
                       f"{self.counts[kind]} of them {kind})")

    def values(self) -> tuple[float, ...]:
        """The counts in `kinds` order, as controller_state carries them."""
        return tuple(float(self.counts[kind]) for kind in self.kinds)

    def summary(self) -> str:
        """One phrase for an exit line: '<total> <what>s rejected (kind n, ...)'."""
        parts = ", ".join(f"{kind} {self.counts[kind]}" for kind in self.kinds if self.counts[kind])
        return f"{self.total} {self.what}s rejected" + (f" ({parts})" if parts else "")
