"""Analyses of the uncontrolled pendulum's attractor: the largest Lyapunov exponent, a bifurcation
diagram of the stroboscopic section over omega, and the section with the catalog's orbits.

No ROS import. Figures use matplotlib's Agg backend (files only, no display).

Largest Lyapunov exponent (Benettin et al. 1980, with the saltation matrices of Mueller 1995 for
the dry-friction discontinuity): a tangent vector w is carried along each trajectory by the
variational equations (`section.integrate_tangent` with saltation) and renormalised once per
forcing period T; with g_k = |w_k| / |w_{k-1}|,

    lambda_1 = lim (1 / (n T)) sum_k ln g_k   [1/s].

Each trajectory is cut into segments of equal length after its transient; the spread of the
estimate is the standard deviation of the segment means (and the range of the trajectory means).
"""

from __future__ import annotations

import csv
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from pendulum_sim.integrator import integrate_batch
from pendulum_sim.model import ModelCoefficients, PendulumParameters

from .catalog import UpoCatalog
from .section import StroboscopicSection, integrate_tangent

LOG = logging.getLogger(__name__)

Progress = Callable[[str, int, int], None]


@dataclass(frozen=True)
class LyapunovEstimate:
    """Segment estimates of lambda_1 [1/s], shape (trajectories, segments), and how they were made."""

    omega: float
    estimates: np.ndarray
    periods_per_segment: int
    transient: int
    steps_per_period: int

    @property
    def mean(self) -> float:
        return float(np.mean(self.estimates))

    @property
    def std(self) -> float:
        """Standard deviation of the segment estimates [1/s]."""
        return float(np.std(self.estimates, ddof=1)) if self.estimates.size > 1 else 0.0

    @property
    def standard_error(self) -> float:
        return self.std / math.sqrt(self.estimates.size)

    @property
    def trajectory_means(self) -> np.ndarray:
        return self.estimates.mean(axis=1)

    @property
    def min_trajectory(self) -> float:
        return float(self.trajectory_means.min())

    @property
    def max_trajectory(self) -> float:
        return float(self.trajectory_means.max())

    def as_dict(self) -> dict:
        period = 2.0 * math.pi / self.omega
        return {
            "omega": self.omega,
            "largest_lyapunov_exponent": self.mean,
            "unit": "1/s",
            "per_forcing_period": self.mean * period,
            "std_of_segments": self.std,
            "standard_error": self.standard_error,
            "trajectory_means": [float(v) for v in self.trajectory_means],
            "trajectories": int(self.estimates.shape[0]),
            "segments_per_trajectory": int(self.estimates.shape[1]),
            "periods_per_segment": self.periods_per_segment,
            "transient_periods": self.transient,
            "steps_per_period": self.steps_per_period,
            "method": "tangent vector of the variational equations with saltation matrices at "
                      "phi_dot = 0, renormalised every forcing period (Benettin / Mueller)",
        }


def lyapunov_growth(section: StroboscopicSection, states: np.ndarray, periods: int,
                    seed: int = 0, progress: Progress | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Return ln g_k, shape (periods, N): the log growth of a unit tangent vector over each forcing
    period along N trajectories from `states` (N, 2), and the end states (N, 2)."""
    states = np.asarray(states, dtype=float).reshape(-1, 2)
    n = states.shape[0]
    rng = np.random.default_rng(seed)
    w = rng.normal(size=(n, 2, 1))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    phi, phi_dot = states[:, 0].copy(), states[:, 1].copy()
    growth = np.empty((periods, n))
    for k in range(periods):
        step = integrate_tangent(phi, phi_dot, w, section.section_time, section.step,
                                 section.steps_per_period, section.coefficients, saltation=True)
        phi, phi_dot = step.phi, step.phi_dot
        norm = np.linalg.norm(step.jacobian, axis=1)[:, 0]
        growth[k] = np.log(norm)
        w = step.jacobian / norm[:, None, None]
        if progress is not None:
            progress("lyapunov", k + 1, periods)
    return growth, np.column_stack([phi, phi_dot])


def largest_lyapunov_exponent(parameters: PendulumParameters | None = None, trajectories: int = 8,
                              periods: int = 300, segments: int = 5, transient: int = 20,
                              steps_per_period: int = 280, seed: int = 2,
                              progress: Progress | None = None) -> LyapunovEstimate:
    """Estimate lambda_1 [1/s] from `trajectories` random initial states (see module docstring).

    The first `transient` forcing periods of each trajectory are discarded (state only); the
    remaining `periods` are cut into `segments` estimates each.
    """
    if periods < segments or segments < 1 or trajectories < 1:
        raise ValueError("need trajectories >= 1 and periods >= segments >= 1")
    section = StroboscopicSection(parameters or PendulumParameters(), 0.0, steps_per_period)
    rng = np.random.default_rng(seed)
    states = np.column_stack([rng.uniform(-1.5, 6.0, trajectories), rng.uniform(-10.0, 10.0, trajectories)])
    if transient:
        states = section.iterate(states, transient)[-1]
    growth, _ = lyapunov_growth(section, states, periods, seed, progress)
    per_segment = periods // segments
    used = growth[: per_segment * segments]
    estimates = used.reshape(segments, per_segment, -1).mean(axis=1).T / section.forcing_period
    return LyapunovEstimate(section.parameters.omega, estimates, per_segment, transient, steps_per_period)


def plot_lyapunov(result: LyapunovEstimate, path: Path) -> None:
    """Write a figure of the segment estimates of lambda_1 per trajectory."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=120)
    for i, row in enumerate(result.estimates):
        ax.plot(np.full(row.shape, i), row, "o", color="tab:blue", alpha=0.6, ms=4)
    ax.axhline(result.mean, color="tab:red", label=f"mean {result.mean:.3f} 1/s (std {result.std:.3f})")
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("trajectory")
    ax.set_ylabel(r"$\lambda_1$ [1/s] per segment")
    ax.set_title(f"Largest Lyapunov exponent, $\\omega$ = {result.omega:g} rad/s")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


@dataclass(frozen=True)
class BifurcationSweep:
    """Section points phi, phi_dot of shape (record, count) at each forcing frequency omega (count,)."""

    omega: np.ndarray
    phi: np.ndarray
    phi_dot: np.ndarray


def bifurcation_sweep(parameters: PendulumParameters | None = None, omega_min: float = 4.0,
                      omega_max: float = 7.0, count: int = 300, transient: int = 60, record: int = 40,
                      steps_per_period: int = 200, initial_state: tuple[float, float] = (0.0, 0.0),
                      progress: Progress | None = None) -> BifurcationSweep:
    """Return the stroboscopic section (phase 0) after a transient for `count` values of omega.

    All frequencies run at once on the batch path, each with its own coefficients and its own
    step dt_i = (2 pi / omega_i) / steps_per_period, from the same initial state.
    """
    if not 0.0 < omega_min < omega_max or count < 2:
        raise ValueError("need 0 < omega_min < omega_max and count >= 2")
    base = parameters or PendulumParameters()
    omega = np.linspace(omega_min, omega_max, count)
    c = ModelCoefficients.stack([base.with_values(omega=float(w)) for w in omega])
    dt = 2.0 * math.pi / omega / steps_per_period
    phi = np.full(count, float(initial_state[0]))
    phi_dot = np.full(count, float(initial_state[1]))
    zero = np.zeros(count)
    phis = np.empty((record, count))
    dots = np.empty((record, count))
    total = transient + record
    for k in range(total):
        phi, phi_dot = integrate_batch(phi, phi_dot, zero, dt, steps_per_period, zero, c, (zero,) * 4)
        if k >= transient:
            phis[k - transient], dots[k - transient] = phi, phi_dot
        if progress is not None:
            progress("bifurcation", k + 1, total)
    return BifurcationSweep(omega, phis, dots)


def write_bifurcation(sweep: BifurcationSweep, path: Path) -> None:
    """Write rows omega, phi, phi_dot (one per section point) as CSV."""
    with open(path, "w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(["omega", "phi", "phi_dot"])
        for j, w in enumerate(sweep.omega):
            for i in range(sweep.phi.shape[0]):
                writer.writerow([f"{w:.6g}", f"{sweep.phi[i, j]:.9g}", f"{sweep.phi_dot[i, j]:.9g}"])


def plot_bifurcation(sweep: BifurcationSweep, path: Path, mark: float | None = 5.61) -> None:
    """Write the bifurcation diagram: section phi against omega."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.0), dpi=130)
    omega = np.broadcast_to(sweep.omega, sweep.phi.shape)
    ax.plot(omega.ravel(), sweep.phi.ravel(), ",", color="k", alpha=0.6)
    if mark is not None and sweep.omega[0] <= mark <= sweep.omega[-1]:
        ax.axvline(mark, color="tab:red", lw=0.8, label=f"$\\omega$ = {mark:g} rad/s")
        ax.legend(loc="best", fontsize=8)
    ax.set_xlabel(r"forcing frequency $\omega$ [rad/s]")
    ax.set_ylabel(r"$\phi$ on the section $\omega t = 0$ mod $2\pi$ [rad]")
    ax.set_title("Bifurcation diagram of the uncontrolled pendulum")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def attractor_section(section: StroboscopicSection, points: int = 20000, trajectories: int = 200,
                      transient: int = 20, steps_per_period: int = 280, seed: int = 3,
                      progress: Progress | None = None) -> np.ndarray:
    """Return about `points` section points of the chaotic attractor, shape (M, 2), from an
    ensemble on the batch path (at `steps_per_period`; the attractor, not its orbits, is drawn)."""
    coarse = replace(section, steps_per_period=steps_per_period)
    rng = np.random.default_rng(seed)
    phi = rng.uniform(-1.5, 6.0, trajectories)
    phi_dot = rng.uniform(-10.0, 10.0, trajectories)
    record = max(1, math.ceil(points / trajectories))
    out = []
    total = transient + record
    for k in range(total):
        phi, phi_dot = coarse.apply(phi, phi_dot)
        if k >= transient:
            out.append(np.column_stack([phi, phi_dot]))
        if progress is not None:
            progress("section", k + 1, total)
    return np.concatenate(out)[:points]


def plot_section(points: np.ndarray, catalog: UpoCatalog, path: Path) -> None:
    """Write the Poincare section of the attractor with the catalog's orbits marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 5.0), dpi=130)
    ax.plot(points[:, 0], points[:, 1], ",", color="0.45")
    markers = {1: "o", 2: "s", 3: "^", 4: "D"}
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, orbit in enumerate(catalog.orbits):
        x = orbit.section_points
        ax.plot(x[:, 0], x[:, 1], markers.get(orbit.period, "*"), ms=6, mfc="none", mew=1.4,
                color=colours[i % len(colours)], label=f"{orbit.id} (max|m| {orbit.instability:.3g})")
    ax.set_xlabel(r"$\phi$ [rad]")
    ax.set_ylabel(r"$\dot\phi$ [rad/s]")
    section = catalog.section
    ax.set_title(f"Poincare section $\\omega t$ = {section.section_phase:g} mod $2\\pi$, "
                 f"$\\omega$ = {section.parameters.omega:g} rad/s, with the catalog's UPOs")
    ax.legend(loc="best", fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_tracking(runs: dict[str, dict[str, np.ndarray]], path: Path) -> None:
    """Write phase portraits (plant against reference) and the command of simulated runs
    ({label: trajectory.csv columns}), steady half of each run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(runs), figsize=(4.2 * len(runs), 6.4), dpi=120, squeeze=False)
    for ax in axes[1, 1:]:
        ax.sharey(axes[1, 0])  # one command scale: the effort of each reference side by side
    for j, (label, data) in enumerate(runs.items()):
        t = data["t"]
        steady = t >= t[-1] / 2
        top, bottom = axes[0, j], axes[1, j]
        top.plot(data["phi_ref"][steady], data["phi_dot_ref"][steady], color="tab:red", lw=2.5,
                 alpha=0.5, label="reference")
        top.plot(data["phi"][steady], data["phi_dot"][steady], color="k", lw=0.7, label="pendulum")
        top.set_xlabel(r"$\phi$ [rad]")
        top.set_ylabel(r"$\dot\phi$ [rad/s]")
        top.set_title(label)
        top.legend(loc="best", fontsize=7)
        bottom.plot(t, 1e3 * data["delta_l"], color="tab:blue", lw=0.6)
        bottom.set_xlabel("t [s]")
        bottom.set_ylabel(r"command $\Delta l$ [mm]")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
