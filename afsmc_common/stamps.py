"""Time as the stack counts it (no ROS import): sample times are whole nanoseconds, since they
travel as ROS stamps (builtin_interfaces/Time: int32 sec, uint32 nanosec)."""

from __future__ import annotations

import math

NANOSECONDS_PER_SECOND = 1_000_000_000
#: the latest time a ROS stamp holds [ns]: builtin_interfaces/Time has int32 seconds (2038-01-19
#: as a Unix time); every sample of a run must be stamped no later
LATEST_STAMP_NS = (2**31 - 1) * NANOSECONDS_PER_SECOND + 999_999_999


def time_from_nanoseconds(nanoseconds: int) -> float:
    """Return the time [s] of an integer count of nanoseconds, as every part of the stack does.

    Sample times are whole nanoseconds (they travel as ROS stamps); converting them with this
    one function makes the offline loop and the ROS graph see bit-identical times.
    """
    return nanoseconds / 1e9


def whole_nanoseconds(name: str, seconds: float) -> int:
    """Return `seconds` as whole nanoseconds; ValueError naming `name` if it is not finite or
    not a whole number of nanoseconds."""
    if not math.isfinite(seconds):
        raise ValueError(f"{name} must be finite, got {seconds}")
    nanoseconds = round(seconds * 1e9)
    if abs(seconds * 1e9 - nanoseconds) > 1e-3:
        raise ValueError(f"{name} must be a whole number of nanoseconds, got {seconds!r} s")
    return nanoseconds
