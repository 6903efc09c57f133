"""Reference windows of the generic orbit as orbit_reference sends them (CDR bytes), for the
tests with ROS and without (this module imports no ROS package)."""

from __future__ import annotations

from collections.abc import Callable

from afsmc_common.codec import encode_window
from upo_planner.reference import GenericOrbit

MS = 1_000_000
JOINT = "pendulum"


def window(start_ns: int, points: int = 1001, sample_ns: int = MS, amplitude: float = 2.3,
           frequency: float = 1.0, joint: str = JOINT,
           value: Callable[[int, float], float] | None = None) -> bytes:
    """A reference window of the generic orbit phi_d = A sin(2 pi f t) from `start_ns`, points
    j * sample_ns apart (what orbit_reference sends; `value(j, phi_d)` replaces phi_d)."""
    orbit = GenericOrbit(amplitude=amplitude, frequency=frequency)
    offsets = [j * sample_ns for j in range(points)]
    samples = [orbit.sample((start_ns + offset) / 1e9) for offset in offsets]
    phi = [s.phi if value is None else value(j, s.phi) for j, s in enumerate(samples)]
    return encode_window(start_ns, joint, offsets, phi, [s.phi_dot for s in samples],
                         [s.phi_ddot for s in samples])
