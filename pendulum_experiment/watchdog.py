"""How a recorded loop reacted when its measurements stopped: the controller's watchdog in a bag.

`watchdog_reaction(samples, commands)` takes the send times (the bag's publish_time, the sender's
clock) of the measurements and of the commands with their delta_l, and looks at what the
controller sent after the last measurement: the answers still in flight, then the watchdog's
delta_l = 0. It gives the delay from the last measurement sent to the first zero sent (to be
held against watchdog_timeout), whether only zeros followed, and the zeros' median interval
(the watchdog sends one per control period). The median, not the mean, so that a host that
stalls the controller for a while does not hide that it keeps the control rate otherwise.

bench/faults.py and the fault tests read their bags through it.
"""

from __future__ import annotations

import statistics
from collections.abc import Iterable
from dataclasses import dataclass


@dataclass(frozen=True)
class WatchdogReaction:
    """What followed the last measurement; times in ns of the sender's clock, delay in s."""
    last_sample_ns: int
    first_zero_ns: int | None   # None: no delta_l = 0 was sent after the last measurement
    zeros: int                  # delta_l = 0 commands sent after the last measurement
    zeros_only: bool            # every command from the first zero on is a zero
    ends_on_zero: bool          # the last command of all is a zero
    median_zero_interval: float  # [s]; nan with fewer than two zeros

    @property
    def delay(self) -> float | None:
        """Last measurement sent -> first delta_l = 0 sent [s]."""
        if self.first_zero_ns is None:
            return None
        return (self.first_zero_ns - self.last_sample_ns) * 1e-9


def watchdog_reaction(samples: Iterable[int], commands: Iterable[tuple[int, float]],
                      until_ns: int | None = None) -> WatchdogReaction:
    """The reaction to the measurements' end: `samples` are the measurements' send times [ns],
    `commands` (send time [ns], delta_l [m]) pairs, any order. With `until_ns`, only what was
    sent before it counts (e.g. before a restarted plant's first sample); the last measurement
    is then the last one before it. Raises ValueError without a measurement or a command."""
    limit = until_ns if until_ns is not None else float("inf")
    sent = [t for t in samples if t < limit]
    ordered = sorted((t, v) for t, v in commands if t < limit)
    if not sent or not ordered:
        raise ValueError(f"nothing to judge: {len(sent)} measurements and {len(ordered)} commands")
    last_sample = max(sent)
    after = [(t, v) for t, v in ordered if t > last_sample]
    zeros = [t for t, v in after if v == 0.0]
    first_zero = zeros[0] if zeros else None
    zeros_only = first_zero is not None and all(v == 0.0 for t, v in after if t >= first_zero)
    intervals = [(b - a) * 1e-9 for a, b in zip(zeros, zeros[1:])]
    return WatchdogReaction(
        last_sample_ns=last_sample, first_zero_ns=first_zero, zeros=len(zeros),
        zeros_only=zeros_only, ends_on_zero=ordered[-1][1] == 0.0,
        median_zero_interval=statistics.median(intervals) if intervals else float("nan"))
