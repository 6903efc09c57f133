"""A reference window as a value (no ROS import): samples of the desired state at absolute
times, and the interpolation between them that the controller reads the reference with."""

from __future__ import annotations

from bisect import bisect_right
from dataclasses import dataclass, field
from typing import NamedTuple

from .stamps import NANOSECONDS_PER_SECOND


class ReferenceSample(NamedTuple):
    """The desired state at one time: phi_d [rad], phi_dot_d [rad/s], phi_ddot_d [rad/s^2]."""

    phi: float
    phi_dot: float
    phi_ddot: float


def cubic_hermite(y0: float, v0: float, y1: float, v1: float, h: float, x: float) -> float:
    """Return the cubic Hermite interpolant at x = (t - t_0) / h in [0, 1] of the values y0, y1
    and the slopes v0, v1 [per s] at t_0 and t_0 + h [s]."""
    x2, x3 = x * x, x * x * x
    return ((2.0 * x3 - 3.0 * x2 + 1.0) * y0 + (x3 - 2.0 * x2 + x) * h * v0
            + (-2.0 * x3 + 3.0 * x2) * y1 + (x3 - x2) * h * v1)


class OutsideWindow(ValueError):
    """A time the reference window does not cover: it has no reference there."""


@dataclass(frozen=True)
class ReferenceWindow:
    """Samples of phi_d [rad], phi_dot_d [rad/s], phi_ddot_d [rad/s^2] at absolute times [ns].

    `times_ns` is strictly increasing; `start_ns` is the header stamp (the window's t_s).
    `peaks`, if given, is (max |phi|, max |phi_dot|, max |phi_ddot|) of the samples, as the
    decoder finds them in one vectorised pass (see `largest`).
    """

    start_ns: int
    joint_names: tuple[str, ...]
    times_ns: tuple[int, ...]
    phi: tuple[float, ...]
    phi_dot: tuple[float, ...]
    phi_ddot: tuple[float, ...]
    peaks: tuple[float, float, float] | None = field(default=None, compare=False, repr=False)

    @property
    def end_ns(self) -> int:
        return self.times_ns[-1]

    def largest(self) -> tuple[float, float, float]:
        """(max |phi|, max |phi_dot|, max |phi_ddot|) of the samples: `peaks`, or computed."""
        if self.peaks is not None:
            return self.peaks
        return tuple(max(max(values), -min(values))  # type: ignore[return-value]
                     for values in (self.phi, self.phi_dot, self.phi_ddot))

    def covers(self, stamp_ns: int) -> bool:
        """True when t_0 <= `stamp_ns` <= t_M: the window has a reference there."""
        return self.times_ns[0] <= stamp_ns <= self.times_ns[-1]

    def sample(self, stamp_ns: int) -> ReferenceSample:
        """Return the reference at `stamp_ns`; OutsideWindow if the window does not cover it
        (never an extrapolation, nor another time's values).

        On a sample time (exact ns) the sample's values are returned unchanged. Between samples
        t_j < t < t_j+1 (h = t_j+1 - t_j [s], x = (t - t_j) / h): phi_d is the cubic Hermite
        interpolant of (phi_d, phi_dot_d) at both ends, phi_dot_d and phi_ddot_d are linear.
        """
        times = self.times_ns
        if not self.covers(stamp_ns):
            raise OutsideWindow(f"t = {stamp_ns / NANOSECONDS_PER_SECOND} s is outside the "
                                f"reference window [{times[0] / NANOSECONDS_PER_SECOND}, "
                                f"{times[-1] / NANOSECONDS_PER_SECOND}] s")
        j = bisect_right(times, stamp_ns) - 1
        if times[j] == stamp_ns:
            return ReferenceSample(self.phi[j], self.phi_dot[j], self.phi_ddot[j])
        span_ns = times[j + 1] - times[j]
        x = (stamp_ns - times[j]) / span_ns
        phi = cubic_hermite(self.phi[j], self.phi_dot[j], self.phi[j + 1], self.phi_dot[j + 1],
                            span_ns / 1e9, x)
        phi_dot = (1.0 - x) * self.phi_dot[j] + x * self.phi_dot[j + 1]
        phi_ddot = (1.0 - x) * self.phi_ddot[j] + x * self.phi_ddot[j + 1]
        return ReferenceSample(phi, phi_dot, phi_ddot)
