"""The stroboscopic Poincare section of the uncontrolled pendulum and its variational equations.

The forced pendulum of Eq. (1) with u = 0, p = 0 is T-periodic in time, T = 2 pi / omega. Its
section at forcing phase theta0 samples the state at t_k = t_s + k T, t_s = theta0 / omega, and
defines the section map P: x = (phi, phi_dot) at t_s -> the state one forcing period later.
Because the forcing is T-periodic, every period is integrated from t = t_s: P is autonomous.

The map is evaluated with the plant's RK4 (`pendulum_sim.integrator`), `steps_per_period` steps
of dt = T / steps_per_period per forcing period (a whole number of steps, so that the section
falls on a step boundary).

Dry friction mu sgn(phi_dot) / I makes the vector field jump on phi_dot = 0. The Jacobian of the
flow is then the product of the smooth variational flows between crossings and, at each
transversal crossing, the saltation matrix (Mueller 1995; Leine & Nijmeijer 2004)

    S = I + (f+ - f-) n^T / (n^T f-),   n = (0, 1)   =>   S = diag(1, a+ / a-),

where a-, a+ are phi_ddot just before and after the crossing (they differ by 2 mu / I). The
RK4 map itself, by contrast, sees the jump only through the sign of its stage values: it is a
fine staircase (steps of about dt mu / I in phi_dot), whose derivative on each stair is the
derivative with sgn frozen. `integrate_tangent` returns either: with `saltation=False` the
exact derivative of the RK4 map on its stair (what Newton's method needs near convergence),
with `saltation=True` the derivative of the flow, which is what the map does on every scale
above the stairs (what stability and Lyapunov exponents are about).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from pendulum_sim.integrator import integrate_batch, integrate_scalar, rk4_step
from pendulum_sim.model import ARRAY_MATH, ModelCoefficients, PendulumParameters, drift_function

#: RK4 steps per forcing period by default: dt = T / 1120 = 1.0001e-3 s at omega = 5.61 rad/s
DEFAULT_STEPS_PER_PERIOD = 1120

_NO_DISTURBANCE = (0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class StroboscopicSection:
    """The section t = t_s + k T of Eq. (1) without control, and its map P (see module docstring).

    Attributes:
        parameters: the model the orbits belong to (omega sets T = 2 pi / omega)
        section_phase: forcing phase theta0 = omega t_s of the section [rad], in [0, 2 pi)
        steps_per_period: RK4 steps per forcing period (integration step dt = T / steps_per_period)
    """

    parameters: PendulumParameters = field(default_factory=PendulumParameters)
    section_phase: float = 0.0
    steps_per_period: int = DEFAULT_STEPS_PER_PERIOD

    def __post_init__(self) -> None:
        if self.parameters.omega <= 0.0:
            raise ValueError("a stroboscopic section needs a forcing frequency omega > 0")
        phase = float(self.section_phase)
        if not math.isfinite(phase) or not 0.0 <= phase < 2.0 * math.pi:
            raise ValueError(f"section_phase must be in [0, 2 pi) rad, got {self.section_phase!r}")
        steps = self.steps_per_period
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 8:
            raise ValueError(f"steps_per_period must be an integer >= 8, got {steps!r}")
        object.__setattr__(self, "section_phase", phase)

    @property
    def coefficients(self) -> ModelCoefficients:
        return self.parameters.coefficients()

    @property
    def forcing_period(self) -> float:
        """T = 2 pi / omega [s]."""
        return 2.0 * math.pi / self.parameters.omega

    @property
    def section_time(self) -> float:
        """t_s = theta0 / omega [s]: the first section time at or after t = 0."""
        return self.section_phase / self.parameters.omega

    @property
    def step(self) -> float:
        """The RK4 step dt = T / steps_per_period [s]."""
        return self.forcing_period / self.steps_per_period

    def apply(self, phi: Any, phi_dot: Any, periods: int = 1) -> tuple[Any, Any]:
        """Return P^periods(phi, phi_dot): floats on the scalar path, arrays of shape (N,) on the
        batch path (the same RK4 arithmetic as the plant's)."""
        integrate = integrate_batch if isinstance(phi, np.ndarray) else integrate_scalar
        c = self.coefficients
        for _ in range(periods):
            phi, phi_dot = integrate(phi, phi_dot, self.section_time, self.step,
                                     self.steps_per_period, 0.0, c, _NO_DISTURBANCE)
        return phi, phi_dot

    def iterate(self, states: np.ndarray, periods: int) -> np.ndarray:
        """Return the section points x_0..x_periods of N trajectories, shape (periods + 1, N, 2),
        from `states` of shape (N, 2) at the section (batch path)."""
        states = np.asarray(states, dtype=float).reshape(-1, 2)
        out = np.empty((periods + 1, states.shape[0], 2))
        out[0] = states
        phi, phi_dot = states[:, 0].copy(), states[:, 1].copy()
        for k in range(1, periods + 1):
            phi, phi_dot = self.apply(phi, phi_dot, 1)
            out[k, :, 0], out[k, :, 1] = phi, phi_dot
        return out

    def flow_samples(self, state: tuple[float, float], periods: int, stride: int = 1) -> np.ndarray:
        """Return the trajectory from `state` at t_s over `periods` forcing periods, every
        `stride` steps, as rows (phi, phi_dot); row j is at t_s + j stride dt (mod T for the
        forcing), the last row is P^periods(state). `stride` must divide steps_per_period."""
        if self.steps_per_period % stride:
            raise ValueError(f"stride {stride} does not divide steps_per_period {self.steps_per_period}")
        c = self.coefficients
        per_period = self.steps_per_period // stride
        rows = [state]
        phi, phi_dot = float(state[0]), float(state[1])
        for _ in range(periods):
            t = self.section_time
            for j in range(per_period):
                phi, phi_dot = integrate_scalar(phi, phi_dot, t + j * stride * self.step, self.step,
                                                stride, 0.0, c, _NO_DISTURBANCE)
                rows.append((phi, phi_dot))
        return np.array(rows, dtype=float)


class TangentResult(NamedTuple):
    """End state (phi, phi_dot: shape (N,)), the tangent map M (shape (N, 2, 2)) and the number of
    phi_dot = 0 crossings and of grazing crossings (a- and a+ of opposite signs) per trajectory."""

    phi: np.ndarray
    phi_dot: np.ndarray
    jacobian: np.ndarray
    crossings: np.ndarray
    grazing: np.ndarray


def integrate_tangent(phi: np.ndarray, phi_dot: np.ndarray, jacobian: np.ndarray, t0: float, dt: float,
                      steps: int, c: ModelCoefficients, saltation: bool = True) -> TangentResult:
    """Advance N states and their tangent maps by `steps` RK4 steps of dt from t0 (u = p = 0).

    The state follows the plant's RK4 stage by stage (same expression, same values). The tangent
    map M follows the derivative of each RK4 step with sgn frozen: with a_x = -(kd^2/2I) -
    (mgD/2I) cos(phi) and a_v = -zeta/I the Jacobian of phi_ddot at a stage,
        dk1 = (dv, a_x(x1) dx + a_v dv), ..., M <- M + dt/6 (dk1 + 2 dk2 + 2 dk3 + dk4).
    With `saltation`, a step over which phi_dot changes sign (crossing at theta dt, located by
    linear interpolation) also applies S = diag(1, a+/a-) corrected to first order for where in
    the step it acts: M <- [S + (1 - theta) dt (A S - S A)] M, A the Jacobian at the crossing.
    """
    phi = np.array(phi, dtype=float)
    phi_dot = np.array(phi_dot, dtype=float)
    m = np.array(jacobian, dtype=float)
    dx, dv = m[:, 0, :].copy(), m[:, 1, :].copy()  # rows of M: d phi / d x0, d phi_dot / d x0
    crossings = np.zeros(phi.shape, dtype=int)
    grazing = np.zeros(phi.shape, dtype=int)
    f = drift_function(c, ARRAY_MATH)
    for i in range(steps):
        t = t0 + i * dt
        new_phi, new_phi_dot, x2, x3, x4 = rk4_step(phi, phi_dot, t, dt, f)
        dx, dv = _tangent_step(dx, dv, (phi, x2, x3, x4), dt, c)
        crossed = np.sign(phi_dot) * np.sign(new_phi_dot) < 0.0
        if saltation and np.any(crossed):
            j = np.nonzero(crossed)[0]
            grazed = _saltation(dx, dv, j, phi, phi_dot, new_phi, new_phi_dot, t, dt, c, f)
            grazing[j[grazed]] += 1
            crossings[j] += 1
        elif np.any(crossed):
            crossings[crossed] += 1
        phi, phi_dot = new_phi, new_phi_dot
    m = np.stack([dx, dv], axis=1)
    return TangentResult(phi, phi_dot, m, crossings, grazing)


def _tangent_step(dx: np.ndarray, dv: np.ndarray, stages: tuple[np.ndarray, ...], dt: float,
                  c: ModelCoefficients) -> tuple[np.ndarray, np.ndarray]:
    """The rows (d phi, d phi_dot) of the tangent map after one RK4 step whose stage positions
    are `stages` = (x1, x2, x3, x4), sgn frozen (see integrate_tangent)."""
    half, sixth = 0.5 * dt, dt / 6.0
    damping, stiffness, gravity, cos = c.damping, c.stiffness, c.gravity, np.cos
    x1, x2, x3, x4 = stages
    d1x = dv
    d1v = (-stiffness - gravity * cos(x1))[:, None] * dx - damping * dv
    d2x = dv + half * d1v
    d2v = (-stiffness - gravity * cos(x2))[:, None] * (dx + half * d1x) - damping * d2x
    d3x = dv + half * d2v
    d3v = (-stiffness - gravity * cos(x3))[:, None] * (dx + half * d2x) - damping * d3x
    d4x = dv + dt * d3v
    d4v = (-stiffness - gravity * cos(x4))[:, None] * (dx + dt * d3x) - damping * d4x
    return (dx + sixth * (d1x + 2.0 * d2x + 2.0 * d3x + d4x),
            dv + sixth * (d1v + 2.0 * d2v + 2.0 * d3v + d4v))


def _saltation(dx: np.ndarray, dv: np.ndarray, j: np.ndarray, phi: np.ndarray, phi_dot: np.ndarray,
               new_phi: np.ndarray, new_phi_dot: np.ndarray, t: float, dt: float,
               c: ModelCoefficients, f) -> np.ndarray:
    """Apply the saltation of the friction switch to the rows j of the tangent map (in place),
    for states whose phi_dot changed sign over the step; return which of them grazed (phi_ddot
    of one sign on both sides: no jump applied)."""
    sign = np.sign
    theta = phi_dot[j] / (phi_dot[j] - new_phi_dot[j])
    t_c = t + theta * dt
    x_c = phi[j] + theta * (new_phi[j] - phi[j])
    smooth = f(x_c, np.zeros_like(x_c), t_c)  # f at phi_dot = 0: no damping, no friction
    before = smooth - c.friction * sign(phi_dot[j])
    after = smooth - c.friction * sign(new_phi_dot[j])
    transversal = before * after > 0.0
    ratio = np.where(transversal, after / np.where(before == 0.0, 1.0, before), 1.0)
    a_x = -c.stiffness - c.gravity * np.cos(x_c)
    lag = ((1.0 - theta) * dt)[:, None]
    sx, sv = dx[j], dv[j]
    dx[j] = sx + lag * (ratio - 1.0)[:, None] * sv
    dv[j] = ratio[:, None] * sv + lag * (a_x * (1.0 - ratio))[:, None] * sx
    return ~transversal


def section_jacobian(section: StroboscopicSection, states: np.ndarray, periods: np.ndarray | int,
                     saltation: bool = True) -> TangentResult:
    """Return the Jacobian of P^p at each of N section points (shape (N, 2)), p = `periods`
    (one int or one per point); the end state of each row is P^p of its point."""
    states = np.asarray(states, dtype=float).reshape(-1, 2)
    n = states.shape[0]
    periods = np.broadcast_to(np.asarray(periods, dtype=int), (n,))
    phi, phi_dot = states[:, 0].copy(), states[:, 1].copy()
    m = np.broadcast_to(np.eye(2), (n, 2, 2)).copy()
    out_phi, out_dot = phi.copy(), phi_dot.copy()
    out_m = m.copy()
    crossings = np.zeros(n, dtype=int)
    grazing = np.zeros(n, dtype=int)
    active = np.arange(n)
    for k in range(1, int(periods.max(initial=0)) + 1):
        step = integrate_tangent(phi, phi_dot, m, section.section_time, section.step,
                                 section.steps_per_period, section.coefficients, saltation)
        phi, phi_dot, m = step.phi, step.phi_dot, step.jacobian
        crossings[active] += step.crossings
        grazing[active] += step.grazing
        done = periods[active] == k
        idx = active[done]
        out_phi[idx], out_dot[idx], out_m[idx] = phi[done], phi_dot[done], m[done]
        keep = ~done
        active, phi, phi_dot, m = active[keep], phi[keep], phi_dot[keep], m[keep]
        if active.size == 0:
            break
    return TangentResult(out_phi, out_dot, out_m, crossings, grazing)
