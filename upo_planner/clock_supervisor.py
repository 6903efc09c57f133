"""Which /clock times the reference stream follows: never backwards, unless the clock restarted
(no ROS import).

The reference node is driven by /clock, and anything on the domain may publish /clock: a
foreign clock (another graph, a bag played, 10 Hz of t = 0) interleaved with the plant's would
push the windows back and forth, and the controller would sample windows of the wrong time.
`ClockSupervisor.take(clock_ns, wall_ns)` decides for each message:

* FORWARD: at or after the newest time taken: taken (the same time again, e.g. a waiting plant
  re-sending t0, is taken too; it is no new time);
* LATE: behind the newest by no more than `tolerance_ns`: not taken, counted;
* BACKWARDS: further behind: not taken, counted (the forward stream goes on);
* RESTART: further behind while no message was taken for `restart_after_ns` of wall time (the
  forward stream has stopped: a plant restarted from t0, a run started again): taken as the
  new time base, counted;
* OUT_OF_RANGE: negative, or so late that a window from it would end past the latest time a
  ROS stamp holds: not taken, counted.

`wall_ns` is any monotonic wall clock [ns] (the node's steady clock); tests pass their own.
"""

from __future__ import annotations

from enum import Enum


class ClockVerdict(Enum):
    FORWARD = "forward"
    LATE = "late"
    BACKWARDS = "backwards"
    RESTART = "restart"
    OUT_OF_RANGE = "out_of_range"

    @property
    def taken(self) -> bool:
        return self in (ClockVerdict.FORWARD, ClockVerdict.RESTART)


class ClockSupervisor:
    """The newest /clock time taken, and a count of every message of each verdict (module
    docstring).

    Args:
        restart_after_ns: wall time without a taken message after which a clock that went back
            is a restart [ns], > 0; it must exceed the longest gap of the plant's own /clock
            (an attribute: it may change between messages)
        tolerance_ns: how far behind the newest a message is only late [ns], >= 0
        latest_ns: the latest clock time taken [ns] (a window from it must still be stampable)
    """

    def __init__(self, restart_after_ns: int, tolerance_ns: int, latest_ns: int) -> None:
        if restart_after_ns <= 0 or tolerance_ns < 0 or latest_ns < 0:
            raise ValueError(f"restart_after_ns must be > 0, tolerance_ns and latest_ns >= 0, got "
                             f"{restart_after_ns}, {tolerance_ns}, {latest_ns}")
        self.restart_after_ns = int(restart_after_ns)
        self.tolerance_ns = int(tolerance_ns)
        self.latest_ns = int(latest_ns)
        self.newest_ns: int | None = None
        self._taken_wall_ns: int | None = None
        self.counts = dict.fromkeys(ClockVerdict, 0)

    @property
    def rejected(self) -> int:
        """Messages not taken for being behind (beyond the tolerance) or out of range."""
        return self.counts[ClockVerdict.BACKWARDS] + self.counts[ClockVerdict.OUT_OF_RANGE]

    def take(self, clock_ns: int, wall_ns: int) -> ClockVerdict:
        """Judge one /clock message of time `clock_ns` received at `wall_ns` (module docstring)."""
        verdict = self._judge(clock_ns, wall_ns)
        self.counts[verdict] += 1
        if verdict.taken:
            self.newest_ns = clock_ns
            self._taken_wall_ns = wall_ns
        return verdict

    def _judge(self, clock_ns: int, wall_ns: int) -> ClockVerdict:
        if not 0 <= clock_ns <= self.latest_ns:
            return ClockVerdict.OUT_OF_RANGE
        if self.newest_ns is None or clock_ns >= self.newest_ns:
            return ClockVerdict.FORWARD
        if self.newest_ns - clock_ns <= self.tolerance_ns:
            return ClockVerdict.LATE
        if wall_ns - self._taken_wall_ns >= self.restart_after_ns:
            return ClockVerdict.RESTART
        return ClockVerdict.BACKWARDS

    def reset(self) -> None:
        """Forget the newest time: the next message is taken whatever it is (counts stay)."""
        self.newest_ns = None
        self._taken_wall_ns = None
