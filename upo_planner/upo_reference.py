"""References from the UPO catalog, and smooth switching between references (no ROS import).

`UpoReference` streams one catalog orbit phase-locked to the forcing: the reference at time t is
the orbit's state at forcing phase omega t. The orbit is at its section point x* at the times
t_s + (m p + shift) T (m integer, t_s = theta0 / omega the section time, shift in 0..p-1 picks
which of its p section points the orbit passes at t_s).

Between the catalog's samples (every `sample_interval` s, phi, phi_dot and phi_ddot with
phi_ddot from Eq. (1) along the orbit, u = 0, p = 0) the reference is the quintic Hermite
interpolant of (phi, phi_dot, phi_ddot): phi_d is C^2 in time, phi_dot_d and phi_ddot_d are its
exact first and second derivatives, and at every sample they equal the orbit's state and Eq. (1).

`SwitchingReference` holds a schedule of references; at each switch time t_k it blends from the
reference in force to the next over a transition time tau with the quintic smoothstep
sigma(s) = 10 s^3 - 15 s^4 + 6 s^5, s = (t - t_k) / tau, sigma' = sigma'' = 0 at both ends:

    phi_d    = (1 - sigma) a + sigma b
    phi_dot_d  = (1 - sigma) a' + sigma b' + sigma_dot (b - a)
    phi_ddot_d = (1 - sigma) a'' + sigma b'' + 2 sigma_dot (b' - a') + sigma_ddot (b - a)

so phi_d, phi_dot_d and phi_ddot_d stay continuous through every switch.
"""

from __future__ import annotations

import bisect
import copy
import math
from collections.abc import Mapping, Sequence
from typing import Any

from afsmc_common.reference_window import ReferenceSample
from pendulum_sim.model import PendulumParameters

from .catalog import DEFAULT_CATALOG, UpoCatalog, load_catalog
from .orbit import PeriodicOrbit
from .reference import OrbitReference


class UpoReference:
    """One catalog orbit as a reference phase-locked to the forcing (see module docstring).

    Args:
        catalog: a catalog name (config/NAME.yaml), a file, or an `UpoCatalog`
        orbit: the orbit's id, e.g. 'P1a'
        model: parameters of Eq. (1) the reference is for, as overrides of the nominal table (the
            controller's model); a catalog computed for other parameters is refused
        shift: which section point of the orbit is passed at t_s: P^shift(x*), 0 <= shift < p
    """

    def __init__(self, catalog: str | UpoCatalog = DEFAULT_CATALOG, orbit: str = "P1a",
                 model: Mapping[str, float] | PendulumParameters | None = None, shift: int = 0) -> None:
        self.catalog = catalog if isinstance(catalog, UpoCatalog) else load_catalog(catalog)
        parameters = (model if isinstance(model, PendulumParameters)
                      else PendulumParameters.from_mapping(model))
        self.catalog.check_model(parameters)
        self.orbit: PeriodicOrbit = self.catalog.orbit(orbit)
        if isinstance(shift, bool) or not isinstance(shift, int) or not 0 <= shift < self.orbit.period:
            raise ValueError(f"shift must be an integer in [0, {self.orbit.period}) for {orbit}, "
                             f"got {shift!r}")
        self.shift = shift
        section = self.catalog.section
        self.origin = section.section_time - shift * section.forcing_period
        self.duration = self.orbit.duration
        self.interval = self.orbit.sample_interval
        samples = self.orbit.samples
        self._phi = [float(v) for v in samples[:, 0]]
        self._phi_dot = [float(v) for v in samples[:, 1]]
        self._phi_ddot = [float(v) for v in samples[:, 2]]
        self._last = len(self._phi) - 2

    def sample(self, t: float) -> ReferenceSample:
        """Return the orbit's (phi, phi_dot, phi_ddot) at time t [s] (quintic Hermite between
        the catalog's samples)."""
        tau = math.fmod(t - self.origin, self.duration)
        if tau < 0.0:
            tau += self.duration
        h = self.interval
        position = tau / h
        i = min(int(position), self._last)
        u = position - i
        y0, y1 = self._phi[i], self._phi[i + 1]
        v0, v1 = self._phi_dot[i] * h, self._phi_dot[i + 1] * h
        a0, a1 = self._phi_ddot[i] * h * h, self._phi_ddot[i + 1] * h * h
        u2 = u * u
        u3 = u2 * u
        u4 = u3 * u
        u5 = u4 * u
        value = (y0 * (1.0 - 10.0 * u3 + 15.0 * u4 - 6.0 * u5)
                 + v0 * (u - 6.0 * u3 + 8.0 * u4 - 3.0 * u5)
                 + a0 * 0.5 * (u2 - 3.0 * u3 + 3.0 * u4 - u5)
                 + a1 * 0.5 * (u3 - 2.0 * u4 + u5)
                 + v1 * (-4.0 * u3 + 7.0 * u4 - 3.0 * u5)
                 + y1 * (10.0 * u3 - 15.0 * u4 + 6.0 * u5))
        first = ((y1 - y0) * (30.0 * u2 - 60.0 * u3 + 30.0 * u4)
                 + v0 * (1.0 - 18.0 * u2 + 32.0 * u3 - 15.0 * u4)
                 + a0 * 0.5 * (2.0 * u - 9.0 * u2 + 12.0 * u3 - 5.0 * u4)
                 + a1 * 0.5 * (3.0 * u2 - 8.0 * u3 + 5.0 * u4)
                 + v1 * (-12.0 * u2 + 28.0 * u3 - 15.0 * u4))
        second = ((y1 - y0) * (60.0 * u - 180.0 * u2 + 120.0 * u3)
                  + v0 * (-36.0 * u + 96.0 * u2 - 60.0 * u3)
                  + a0 * 0.5 * (2.0 - 18.0 * u + 36.0 * u2 - 20.0 * u3)
                  + a1 * 0.5 * (6.0 * u - 24.0 * u2 + 20.0 * u3)
                  + v1 * (-24.0 * u + 84.0 * u2 - 60.0 * u3))
        return ReferenceSample(value, first / h, second / (h * h))

    def section_state(self, k: int = 0) -> tuple[float, float]:
        """Return (phi, phi_dot) of the orbit at the section time t_s + k T."""
        points = self.orbit.section_points
        return tuple(float(v) for v in points[(k + self.shift) % self.orbit.period])

    def __repr__(self) -> str:
        return f"UpoReference({self.orbit.id}, shift={self.shift}, catalog={self.catalog.source!r})"


def smoothstep(s: float) -> tuple[float, float, float]:
    """Return sigma(s) = 10 s^3 - 15 s^4 + 6 s^5 on [0, 1] (0 before, 1 after) and its first two
    derivatives with respect to s."""
    if s <= 0.0:
        return 0.0, 0.0, 0.0
    if s >= 1.0:
        return 1.0, 0.0, 0.0
    s2 = s * s
    return (s2 * s * (10.0 - 15.0 * s + 6.0 * s2),
            30.0 * s2 * (1.0 - 2.0 * s + s2),
            60.0 * s * (1.0 - 3.0 * s + 2.0 * s2))


def blend(a: ReferenceSample, b: ReferenceSample, s: float, transition: float) -> ReferenceSample:
    """Return the smoothstep blend of `a` into `b` at s = (t - t_k) / transition (module docstring)."""
    sigma, d_sigma, dd_sigma = smoothstep(s)
    sigma_dot = d_sigma / transition
    sigma_ddot = dd_sigma / (transition * transition)
    return ReferenceSample(
        (1.0 - sigma) * a.phi + sigma * b.phi,
        (1.0 - sigma) * a.phi_dot + sigma * b.phi_dot + sigma_dot * (b.phi - a.phi),
        ((1.0 - sigma) * a.phi_ddot + sigma * b.phi_ddot + 2.0 * sigma_dot * (b.phi_dot - a.phi_dot)
         + sigma_ddot * (b.phi - a.phi)))


class SwitchingReference:
    """A schedule of references with smooth transitions (see module docstring).

    Args:
        schedule: entries {at: t_k [s], reference: spec or OrbitReference, transition: tau [s]
            (optional)}; the first entry is in force before its time too; times increase
        transition: default transition time tau [s], > 0
    """

    def __init__(self, schedule: Sequence[Mapping[str, Any]], transition: float = 2.0) -> None:
        from .reference import reference_from_spec

        if not isinstance(transition, (int, float)) or not math.isfinite(transition) or transition <= 0.0:
            raise ValueError(f"transition must be > 0 s, got {transition!r}")
        if not schedule:
            raise ValueError("a switching reference needs at least one entry in its schedule")
        self.default_transition = float(transition)
        self._times: list[float] = []
        self._transitions: list[float] = []
        self._references: list[OrbitReference] = []
        for i, entry in enumerate(schedule):
            unknown = sorted(set(entry) - {"at", "reference", "transition"})
            if unknown:
                raise ValueError(f"schedule entry {i}: unknown key(s) {unknown}; "
                                 "known: at, reference, transition")
            reference = entry.get("reference")
            if not isinstance(reference, OrbitReference):
                reference = reference_from_spec(reference)
            if reference is None:
                raise ValueError(f"schedule entry {i} needs a reference")
            self.switch(float(entry.get("at", 0.0)), reference, entry.get("transition"))

    def switch(self, at: float, reference: OrbitReference, transition: float | None = None) -> None:
        """Schedule a switch to `reference` starting at time `at` [s], blended over `transition`
        s (default: the schedule's). A switch during another transition blends from the blend."""
        transition = self.default_transition if transition is None else float(transition)
        if not math.isfinite(at) or not math.isfinite(transition) or transition <= 0.0:
            raise ValueError(f"a switch needs a finite time and a transition > 0 s, "
                             f"got {at!r}, {transition!r}")
        if self._times and at < self._times[-1]:
            raise ValueError(f"switch times must not decrease: {at} s after {self._times[-1]} s")
        self._times.append(float(at))
        self._transitions.append(transition)
        self._references.append(reference)

    def switched(self, at: float, reference: OrbitReference,
                 transition: float | None = None) -> SwitchingReference:
        """Return a copy of this schedule with `switch(at, reference, transition)` applied; this
        one is left as it was (so a switch can be checked before it is taken, and undone)."""
        other = copy.copy(self)
        other._times, other._transitions = list(self._times), list(self._transitions)
        other._references = list(self._references)
        other.switch(at, reference, transition)
        return other

    @property
    def references(self) -> list[OrbitReference]:
        return list(self._references)

    @property
    def times(self) -> list[float]:
        """The time each reference of `references` takes over [s]."""
        return list(self._times)

    def sample(self, t: float) -> ReferenceSample:
        """Return the scheduled reference at time t [s], blended during transitions."""
        k = max(bisect.bisect_right(self._times, t) - 1, 0)
        j = k
        while j > 0 and t < self._times[j] + self._transitions[j]:
            j -= 1
        value = self._references[j].sample(t)
        for i in range(j + 1, k + 1):
            value = blend(value, self._references[i].sample(t), (t - self._times[i]) / self._transitions[i],
                          self._transitions[i])
        return value

    def __repr__(self) -> str:
        parts = ", ".join(f"{t:g} s: {r!r}" for t, r in zip(self._times, self._references))
        return f"SwitchingReference({parts})"
