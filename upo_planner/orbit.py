"""A periodic orbit of the forced pendulum, as a value (no ROS import).

A period-p orbit of the stroboscopic section map P (see `upo_planner.section`) is a point x* with
P^p(x*) = x* and P^j(x*) != x* for 0 < j < p; its period in time is p T = 2 pi p / omega. Its
Floquet multipliers are the eigenvalues of the Jacobian D(P^p)(x*) of the flow (saltation
matrices included at the phi_dot = 0 crossings); it is stable when all lie inside the unit circle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PeriodicOrbit:
    """One periodic orbit of the section map, complete or not at all.

    Attributes:
        id: name in the catalog, 'P<period><letter>' (e.g. P1a)
        period: p, the number of forcing periods of one revolution (>= 1)
        forcing_period: T = 2 pi / omega [s]
        section_point: x* = (phi [rad], phi_dot [rad/s]) at the section phase
        multipliers: Floquet multipliers (eigenvalues of D(P^p)(x*)), complex
        residual: |P^p(x*) - x*| (Euclidean, rad and rad/s) of the RK4 map after refinement
        samples: the orbit over one revolution, rows (phi, phi_dot, phi_ddot) every
            `sample_interval` s from the section time; the last row closes the orbit
        sample_interval: time between two rows of `samples` [s]
        crossings: phi_dot = 0 crossings in one revolution
    """

    id: str
    period: int
    forcing_period: float
    section_point: tuple[float, float]
    multipliers: tuple[complex, ...]
    residual: float
    samples: np.ndarray
    sample_interval: float
    crossings: int = 0

    def __post_init__(self) -> None:
        if isinstance(self.period, bool) or not isinstance(self.period, int) or self.period < 1:
            raise ValueError(f"orbit period must be an integer >= 1, got {self.period!r}")
        if len(self.section_point) != 2 or not all(math.isfinite(v) for v in self.section_point):
            raise ValueError(f"orbit section point must be two finite numbers, got {self.section_point!r}")
        if len(self.multipliers) != 2:
            raise ValueError(f"a planar map has two multipliers, got {self.multipliers!r}")
        samples = np.asarray(self.samples, dtype=float)
        if samples.ndim != 2 or samples.shape[1] != 3 or samples.shape[0] < 3:
            raise ValueError("orbit samples must be rows (phi, phi_dot, phi_ddot), "
                             f"got shape {samples.shape}")
        if not np.all(np.isfinite(samples)):
            raise ValueError("orbit samples must be finite")
        expected = self.period * self.forcing_period
        if not math.isclose((samples.shape[0] - 1) * self.sample_interval, expected, rel_tol=1e-9):
            raise ValueError(f"orbit samples span {(samples.shape[0] - 1) * self.sample_interval} s, "
                             f"not one revolution p T = {expected} s")
        if not (math.isfinite(self.residual) and self.residual >= 0.0):
            raise ValueError(f"orbit residual must be a finite number >= 0, got {self.residual!r}")
        samples.setflags(write=False)
        object.__setattr__(self, "samples", samples)
        point = (float(self.section_point[0]), float(self.section_point[1]))
        object.__setattr__(self, "section_point", point)
        object.__setattr__(self, "multipliers", tuple(complex(z) for z in self.multipliers))

    @property
    def duration(self) -> float:
        """The orbit's period in time, p T = 2 pi p / omega [s]."""
        return self.period * self.forcing_period

    @property
    def stable(self) -> bool:
        """True when every Floquet multiplier lies inside the unit circle."""
        return all(abs(z) < 1.0 for z in self.multipliers)

    @property
    def instability(self) -> float:
        """max |multiplier|: the growth of a deviation over one revolution."""
        return max(abs(z) for z in self.multipliers)

    @property
    def section_points(self) -> np.ndarray:
        """The p section points x*, P(x*), ..., P^(p-1)(x*), shape (p, 2)."""
        per_period = (self.samples.shape[0] - 1) // self.period
        return self.samples[:-1:per_period, :2].copy()

    def renamed(self, new_id: str) -> PeriodicOrbit:
        return PeriodicOrbit(new_id, self.period, self.forcing_period, self.section_point,
                             self.multipliers, self.residual, self.samples, self.sample_interval,
                             self.crossings)

    def __repr__(self) -> str:
        mult = ", ".join(f"{z.real:.4g}{z.imag:+.4g}j" if z.imag else f"{z.real:.4g}"
                         for z in self.multipliers)
        return (f"PeriodicOrbit({self.id}, p={self.period}, x*=({self.section_point[0]:.6f}, "
                f"{self.section_point[1]:.6f}), multipliers=[{mult}], residual={self.residual:.2e})")
