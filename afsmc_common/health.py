"""A node's health as a plain value, for /diagnostics (afsmc_common.managed publishes it).

ROS-free: each node's `health()` returns a `Health` built from its counters; the node's
lifecycle glue turns it into a diagnostic_msgs/DiagnosticStatus once a second. Levels follow
diagnostic_msgs (OK 0, WARN 1, ERROR 2, STALE 3).
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import IntEnum


class Level(IntEnum):
    """diagnostic_msgs/DiagnosticStatus levels."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3


@dataclass(frozen=True)
class Health:
    """One node's status: level, a one-line message a person can act on, and its figures
    (name -> value, units in the name, e.g. latency_median_ms)."""

    level: Level
    message: str
    values: Mapping[str, float | int | str] = field(default_factory=dict)


def value_text(value: float | int | str) -> str:
    """A figure as DiagnosticStatus carries it (a string): integers plainly, floats to 6
    significant digits, NaN as 'nan'."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else f"{value:.6g}"
    return str(value)


@dataclass(frozen=True)
class LatencyFigures:
    """Median and 99th percentile [s] of the latencies of one period, and how many there were."""

    count: int
    median: float
    p99: float

    @classmethod
    def of(cls, latencies: Sequence[float]) -> LatencyFigures:
        if not latencies:
            return cls(0, math.nan, math.nan)
        ordered = sorted(latencies)
        return cls(len(ordered), statistics.median(ordered),
                   ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))])


def late_share(late: int, periods: int) -> float:
    """Share [%] of the periods whose command came late (0 when there were none)."""
    return 100.0 * late / periods if periods > 0 else 0.0
