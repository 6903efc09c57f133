"""Find the unstable periodic orbits of the uncontrolled pendulum (no ROS import).

Three steps, each a separate object with its own parameters:

1. `CloseReturnSearch`: an ensemble of trajectories on the batch path is run past its transient
   onto the chaotic attractor and sampled on the stroboscopic section; a close return
   |x_{k+p} - x_k| < tolerance (distance in units of the attractor's spread in phi and phi_dot)
   marks x_k as a candidate period-p point. The ensemble runs on a coarser RK4 step than the
   catalog: a candidate only has to fall in Newton's basin.
2. `NewtonShooting`: Newton's method on G(x) = P^p(x) - x, x_{n+1} = x_n - (DP^p - I)^-1 G(x_n),
   all candidates at once on the batch path, with DP^p by central finite differences of step
   `fd_step` (the differences are batch members too). With a step far below the RK4 map's
   friction stairs (see `upo_planner.section`) this is the derivative of the map on its stair,
   so the last iterations converge quadratically. Steps are capped at `max_step` (in units of
   the attractor's spread) to stay in the basin. It runs first on the coarse map, then on the
   catalog's map down to `tolerance`.
3. Classification: points whose orbit repeats after j < p periods are period j; the p section
   points of one orbit are one orbit (kept once, at the point of smallest phi); the Floquet
   multipliers are the eigenvalues of the flow's Jacobian of P^p (saltation included,
   `section.section_jacobian`); the orbit is sampled over one revolution.

`find_orbits` chains them and returns complete `PeriodicOrbit` values only.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace

import numpy as np

from pendulum_sim.model import PendulumParameters, drift

from .orbit import PeriodicOrbit
from .section import DEFAULT_STEPS_PER_PERIOD, StroboscopicSection, section_jacobian

LOG = logging.getLogger(__name__)

#: progress(stage, done, total): called as the search advances
Progress = Callable[[str, int, int], None]


class OrbitSearchError(RuntimeError):
    """A search that cannot deliver what was asked; the message says what failed."""


@dataclass(frozen=True)
class Candidate:
    """A point x of the section with |P^p(x) - x| small: the start of a Newton refinement."""

    period: int
    state: tuple[float, float]
    distance: float


@dataclass(frozen=True)
class CloseReturnSearch:
    """Close returns of an ensemble of chaotic trajectories on the section.

    Attributes:
        ensemble_size: number of trajectories (batch members)
        transient_periods: forcing periods discarded before sampling
        recorded_periods: forcing periods sampled after the transient
        tolerance: largest normalised return distance |(x_{k+p} - x_k) / sigma| of a candidate,
            sigma the standard deviation of the sampled attractor in phi and phi_dot
        separation: candidates of one period closer than this (normalised) are one candidate
        max_candidates: most candidates kept per period (the closest returns first)
        steps_per_period: RK4 steps per forcing period of the ensemble (coarser than the catalog)
        initial_box: ((phi_min, phi_max), (phi_dot_min, phi_dot_max)) of the uniform initial states
        seed: seed of the initial states (the search is deterministic)
    """

    ensemble_size: int = 160
    transient_periods: int = 4
    recorded_periods: int = 20
    tolerance: float = 0.15
    separation: float = 0.1
    max_candidates: int = 24
    steps_per_period: int = 280
    initial_box: tuple[tuple[float, float], tuple[float, float]] = ((-1.5, 6.0), (-15.0, 15.0))
    seed: int = 1

    def ensemble(self, section: StroboscopicSection, progress: Progress | None = None) -> np.ndarray:
        """Return the sampled section points, shape (recorded_periods + 1, ensemble_size, 2)."""
        coarse = replace(section, steps_per_period=self.steps_per_period)
        rng = np.random.default_rng(self.seed)
        (p0, p1), (v0, v1) = self.initial_box
        phi = rng.uniform(p0, p1, self.ensemble_size)
        phi_dot = rng.uniform(v0, v1, self.ensemble_size)
        total = self.transient_periods + self.recorded_periods
        points = np.empty((self.recorded_periods + 1, self.ensemble_size, 2))
        for k in range(total + 1):
            if k >= self.transient_periods:
                points[k - self.transient_periods, :, 0] = phi
                points[k - self.transient_periods, :, 1] = phi_dot
            if k < total:
                phi, phi_dot = coarse.apply(phi, phi_dot)
            if progress is not None:
                progress("ensemble", k, total)
        return points

    def close_returns(self, points: np.ndarray, periods: Iterable[int]) -> list[Candidate]:
        """Return the candidates of each period from section points of shape (K, N, 2) (K
        successive points of N trajectories; a single trajectory is N = 1)."""
        points = np.asarray(points, dtype=float)
        if points.ndim == 2:
            points = points[:, None, :]
        finite = points[np.all(np.isfinite(points), axis=2)]
        if finite.shape[0] < 2:
            return []
        scale = finite.std(axis=0)
        scale = np.where(scale > 0.0, scale, 1.0)
        found: list[Candidate] = []
        for p in periods:
            if p >= points.shape[0]:
                continue
            distance = np.linalg.norm((points[p:] - points[:-p]) / scale, axis=2)
            k, n = np.nonzero(distance < self.tolerance)
            chosen: list[np.ndarray] = []
            for i in np.argsort(distance[k, n], kind="stable"):
                x = points[k[i], n[i]]
                if all(np.linalg.norm((x - y) / scale) > self.separation for y in chosen):
                    chosen.append(x)
                    found.append(Candidate(p, (float(x[0]), float(x[1])), float(distance[k[i], n[i]])))
                    if len(chosen) >= self.max_candidates:
                        break
        return found

    def candidates(self, section: StroboscopicSection, periods: Iterable[int],
                   progress: Progress | None = None) -> list[Candidate]:
        """Run the ensemble and return its close returns of each period."""
        return self.close_returns(self.ensemble(section, progress), periods)


@dataclass(frozen=True)
class Refined:
    """A converged Newton refinement: P^period(state) = state to `residual`; `points` are the
    section points x, P(x), ..., P^period(x), shape (period + 1, 2)."""

    period: int
    state: tuple[float, float]
    residual: float
    points: np.ndarray = field(compare=False)


@dataclass(frozen=True)
class NewtonShooting:
    """Newton's method on G(x) = P^p(x) - x for many points at once (see module docstring).

    Attributes:
        tolerance: |G(x)| at which a point has converged (rad and rad/s, Euclidean)
        max_iterations: iterations before a point that has not converged is dropped
        fd_step: step of the central differences of DP^p [rad, rad/s]
        max_step: largest Newton step, in units of `scale` (the attractor's spread)
        scale: (phi, phi_dot) spread the step is measured in
    """

    tolerance: float = 1e-10
    max_iterations: int = 10
    fd_step: float = 1e-7
    max_step: float = 0.3
    scale: tuple[float, float] = (2.4, 7.8)

    def _images(self, section: StroboscopicSection, states: np.ndarray,
                periods: np.ndarray) -> np.ndarray:
        """Return x, P(x), ..., P^max(p)(x) for every row, shape (max(p) + 1, N, 2)."""
        return section.iterate(states, int(periods.max()))

    def refine(self, section: StroboscopicSection, periods: np.ndarray, states: np.ndarray,
               progress: Progress | None = None) -> list[Refined]:
        """Refine each (period, state) row; return the converged ones (the others are dropped)."""
        periods = np.asarray(periods, dtype=int)
        x = np.array(states, dtype=float).reshape(-1, 2)
        scale = np.asarray(self.scale, dtype=float)
        h = self.fd_step
        out: list[Refined] = []
        for iteration in range(self.max_iterations + 1):
            if progress is not None:
                progress("newton", iteration, self.max_iterations)
            if x.shape[0] == 0:
                break
            n = x.shape[0]
            shifts = np.array([[0.0, 0.0], [h, 0.0], [-h, 0.0], [0.0, h], [0.0, -h]])
            stacked = np.concatenate([x + shift for shift in shifts])
            images = self._images(section, stacked, np.tile(periods, 5))
            end = images[periods, np.arange(n)]
            residual_vector = end - x
            residual = np.linalg.norm(residual_vector, axis=1)
            converged = residual <= self.tolerance
            for i in np.nonzero(converged)[0]:
                out.append(Refined(int(periods[i]), (float(x[i, 0]), float(x[i, 1])), float(residual[i]),
                                   images[: periods[i] + 1, i].copy()))
            if iteration == self.max_iterations:
                break
            rows = np.arange(n)
            ends = [images[np.tile(periods, 5)[j * n + rows], j * n + rows] for j in range(1, 5)]
            jacobian = np.stack([(ends[0] - ends[1]) / (2.0 * h), (ends[2] - ends[3]) / (2.0 * h)], axis=2)
            matrix = jacobian - np.eye(2)
            ok = (~converged & np.all(np.isfinite(residual_vector), axis=1)
                  & np.all(np.isfinite(matrix), axis=(1, 2)))
            ok &= np.abs(np.linalg.det(np.where(ok[:, None, None], matrix, np.eye(2)))) > 1e-12
            if not np.any(ok):
                x = x[:0]
                break
            step = np.linalg.solve(matrix[ok], -residual_vector[ok][..., None])[..., 0]
            length = np.linalg.norm(step / scale, axis=1)
            factor = np.minimum(1.0, self.max_step / np.maximum(length, 1e-300))
            x, periods = x[ok] + factor[:, None] * step, periods[ok]
            keep = np.all(np.abs(x) < 1e3, axis=1)
            x, periods = x[keep], periods[keep]
        return out


def _minimal_period(points: np.ndarray, period: int, tolerance: float) -> int:
    """Return the least j >= 1 dividing `period` with |P^j(x) - x| <= tolerance."""
    for j in range(1, period):
        if period % j == 0 and np.linalg.norm(points[j] - points[0]) <= tolerance:
            return j
    return period


def distinct_orbits(refined: Iterable[Refined], tolerance: float = 1e-3) -> list[Refined]:
    """Reduce refinements to distinct orbits of minimal period, each at its canonical section
    point (the one of smallest phi): the p section points of one orbit are one orbit.

    Points closer than `tolerance` (rad, rad/s) are one point: the RK4 map's friction stairs can
    hold several fixed points within a few dt mu / I of one orbit of the flow (seen on the
    coarse map), while distinct orbits of the attractor lie far apart (> 0.1 here). The first
    refinement of an orbit is kept."""
    distinct: list[Refined] = []
    for item in refined:
        p = _minimal_period(item.points, item.period, tolerance)
        cycle = item.points[:p]
        if any(other.period == p
               and np.min(np.linalg.norm(cycle - np.asarray(other.state), axis=1)) <= tolerance
               for other in distinct):
            continue
        start = int(np.lexsort((cycle[:, 1], cycle[:, 0]))[0])
        rotated = np.concatenate([cycle[start:], cycle[:start], cycle[start:start + 1]])
        distinct.append(Refined(p, (float(rotated[0, 0]), float(rotated[0, 1])), item.residual, rotated))
    return distinct


@dataclass(frozen=True)
class OrbitFinder:
    """The whole search: close returns -> Newton (coarse, then catalog map) -> classification.

    Attributes:
        search: the close-return search
        shooting: the Newton refinement on the catalog's section map
        coarse_tolerance: Newton tolerance on the search's coarse map before the final refinement
        coarse_iterations: Newton iterations on the coarse map (candidates in a basin converge
            within about 8; the others are dropped)
        samples_per_period: rows of an orbit's samples per forcing period (divides the section's
            steps_per_period)
    """

    search: CloseReturnSearch = field(default_factory=CloseReturnSearch)
    shooting: NewtonShooting = field(default_factory=NewtonShooting)
    coarse_tolerance: float = 1e-8
    coarse_iterations: int = 10
    samples_per_period: int = 112

    def find(self, section: StroboscopicSection, periods: Iterable[int],
             progress: Progress | None = None, candidates: list[Candidate] | None = None
             ) -> list[PeriodicOrbit]:
        """Return the distinct orbits of the requested periods found, named P<p><letter> in
        order of increasing instability (max |multiplier|) within each period."""
        wanted = sorted({int(p) for p in periods})
        if not wanted or wanted[0] < 1:
            raise OrbitSearchError(f"periods must be integers >= 1, got {wanted}")
        if section.steps_per_period % self.samples_per_period:
            raise OrbitSearchError(f"samples_per_period {self.samples_per_period} must divide "
                                   f"steps_per_period {section.steps_per_period}")
        if candidates is None:
            candidates = self.search.candidates(section, wanted, progress)
        LOG.info("%d candidates: %s", len(candidates),
                 {p: sum(c.period == p for c in candidates) for p in wanted})
        if not candidates:
            return []
        coarse = replace(section, steps_per_period=self.search.steps_per_period)
        coarse_shooting = replace(self.shooting, tolerance=self.coarse_tolerance,
                                  max_iterations=self.coarse_iterations)
        coarse_progress = None if progress is None else (lambda s, d, t: progress(f"{s} (coarse)", d, t))
        first = distinct_orbits(coarse_shooting.refine(
            coarse, np.array([c.period for c in candidates]), np.array([c.state for c in candidates]),
            coarse_progress))
        first = [r for r in first if r.period in wanted]
        if section.steps_per_period != coarse.steps_per_period and first:
            final = distinct_orbits(self.shooting.refine(
                section, np.array([r.period for r in first]), np.array([r.state for r in first]),
                progress))
        else:
            final = first
        final = [r for r in final if r.period in wanted]
        return self.classify(section, final)

    def classify(self, section: StroboscopicSection, refined: list[Refined]) -> list[PeriodicOrbit]:
        """Turn converged, distinct refinements into named `PeriodicOrbit` values."""
        if not refined:
            return []
        tangent = section_jacobian(section, np.array([r.state for r in refined]),
                                   np.array([r.period for r in refined]), saltation=True)
        stride = section.steps_per_period // self.samples_per_period
        interval = stride * section.step
        c = section.coefficients
        built: list[PeriodicOrbit] = []
        for i, r in enumerate(refined):
            if tangent.grazing[i]:
                LOG.warning("orbit of period %d at %s grazes phi_dot = 0 (sticking): multipliers "
                            "without saltation there", r.period, r.state)
            multipliers = np.linalg.eigvals(tangent.jacobian[i])
            states = section.flow_samples(r.state, r.period, stride)
            times = section.section_time + (np.arange(states.shape[0]) * interval) % section.forcing_period
            accel = np.array([drift(float(s[0]), float(s[1]), float(t), c) for s, t in zip(states, times)])
            samples = np.column_stack([states, accel])
            built.append(PeriodicOrbit(
                id=f"P{r.period}?", period=r.period, forcing_period=section.forcing_period,
                section_point=r.state, multipliers=tuple(multipliers), residual=r.residual,
                samples=samples, sample_interval=interval, crossings=int(tangent.crossings[i])))
        return name_orbits(built)


def _letters(index: int) -> str:
    """a, b, ..., z, aa, ab, ...: the suffix of the index-th orbit of a period."""
    text = ""
    index += 1
    while index:
        index, rest = divmod(index - 1, 26)
        text = chr(ord("a") + rest) + text
    return text


def name_orbits(orbits: Iterable[PeriodicOrbit]) -> list[PeriodicOrbit]:
    """Name orbits P<p><letter>, least unstable first within a period (ties: smaller phi)."""
    ordered = sorted(orbits, key=lambda o: (o.period, round(o.instability, 9), o.section_point))
    named: list[PeriodicOrbit] = []
    for p in sorted({o.period for o in ordered}):
        same = [o for o in ordered if o.period == p]
        named.extend(o.renamed(f"P{p}{_letters(i)}") for i, o in enumerate(same))
    return named


def find_orbits(parameters: PendulumParameters | None = None, periods: Iterable[int] = (1, 2, 3, 4),
                section_phase: float = 0.0, steps_per_period: int = DEFAULT_STEPS_PER_PERIOD,
                finder: OrbitFinder | None = None, progress: Progress | None = None
                ) -> tuple[StroboscopicSection, list[PeriodicOrbit]]:
    """Return the section and the orbits found on it (see `OrbitFinder.find`)."""
    section = StroboscopicSection(parameters or PendulumParameters(), section_phase, steps_per_period)
    orbits = (finder or OrbitFinder()).find(section, periods, progress)
    return section, orbits


def parse_periods(text: str) -> list[int]:
    """Parse '1-4', '1,3', '2' into a sorted list of periods >= 1."""
    periods: set[int] = set()
    try:
        for part in text.split(","):
            part = part.strip()
            if "-" in part:
                low, high = (int(v) for v in part.split("-", 1))
                periods.update(range(low, high + 1))
            elif part:
                periods.add(int(part))
    except ValueError:
        raise ValueError(f"periods must look like '1-4' or '1,2,4', got {text!r}") from None
    if not periods or min(periods) < 1:
        raise ValueError(f"periods must be integers >= 1, got {text!r}")
    return sorted(periods)


__all__ = ["Candidate", "CloseReturnSearch", "NewtonShooting", "OrbitFinder", "OrbitSearchError",
           "Refined", "distinct_orbits", "find_orbits", "name_orbits", "parse_periods"]
