"""Fixed-step classical RK4 of Eq. (1) with a zero-order hold on the input.

Over one control period the input u = -delta_l and the disturbance terms are held by the caller
(u is constant, p(t) is evaluated at each stage time); the period is split into `substeps` RK4
steps of `dt`. Stage times are t0 + i dt + {0, dt/2, dt}: the step index, not a running sum, sets
time, so long runs do not drift.

One body serves both paths: `integrate_scalar` (plain floats, one trajectory) and
`integrate_batch` (numpy arrays of shape (N,), N trajectories with their own parameters), which
is what makes them agree to rounding: `rk4_steps`, the stages of `rk4_step`, with the
acceleration of `model.drift_function`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from .model import ARRAY_MATH, SCALAR_MATH, MathBackend, ModelCoefficients, drift_function

Integrator = Callable[..., tuple[Any, Any]]


def rk4_step(phi: Any, phi_dot: Any, t: Any, dt: float,
             acceleration: Callable[[Any, Any, Any], Any]) -> tuple[Any, Any, Any, Any, Any]:
    """One classical RK4 step of dt [s] of phi_ddot = acceleration(phi, phi_dot, t) from t:
    return (phi, phi_dot) at t + dt and the stage positions x2, x3, x4 (for a tangent map).

    k1 = (v, a(x, v, t)), k2 = k(x + dt/2 k1x, v + dt/2 k1v, t + dt/2), k3 likewise from k2,
    k4 = k(x + dt k3x, v + dt k3v, t + dt); x <- x + dt/6 (k1 + 2 k2 + 2 k3 + k4).
    """
    half = 0.5 * dt
    tm = t + half
    k1v = acceleration(phi, phi_dot, t)
    x2 = phi + half * phi_dot
    k2x = phi_dot + half * k1v
    k2v = acceleration(x2, k2x, tm)
    x3 = phi + half * k2x
    k3x = phi_dot + half * k2v
    k3v = acceleration(x3, k3x, tm)
    x4 = phi + dt * k3x
    k4x = phi_dot + dt * k3v
    k4v = acceleration(x4, k4x, t + dt)
    sixth = dt / 6.0
    return (phi + sixth * (phi_dot + 2.0 * k2x + 2.0 * k3x + k4x),
            phi_dot + sixth * (k1v + 2.0 * k2v + 2.0 * k3v + k4v), x2, x3, x4)


def rk4_steps(phi: Any, phi_dot: Any, t0: Any, dt: float, substeps: int,
              acceleration: Callable[[Any, Any, Any], Any]) -> tuple[Any, Any]:
    """Advance (phi, phi_dot) from t0 by `substeps` RK4 steps of dt [s] of phi_ddot =
    acceleration(phi, phi_dot, t); step i starts at t0 + i dt.

    The stages of `rk4_step`, operation for operation (so the same floats), in one loop: the
    acceleration is called four times per step and nothing else is (no call and no tuple of
    stage positions per step: the tangent map needs those, the plant does not)."""
    half = 0.5 * dt
    sixth = dt / 6.0
    for i in range(substeps):
        t = t0 + i * dt
        tm = t + half
        k1v = acceleration(phi, phi_dot, t)
        k2x = phi_dot + half * k1v
        k2v = acceleration(phi + half * phi_dot, k2x, tm)
        k3x = phi_dot + half * k2v
        k3v = acceleration(phi + half * k2x, k3x, tm)
        k4x = phi_dot + dt * k3v
        k4v = acceleration(phi + dt * k3x, k4x, t + dt)
        phi, phi_dot = (phi + sixth * (phi_dot + 2.0 * k2x + 2.0 * k3x + k4x),
                        phi_dot + sixth * (k1v + 2.0 * k2v + 2.0 * k3v + k4v))
    return phi, phi_dot


def _make_rk4(xp: MathBackend) -> Integrator:
    def integrate(phi, phi_dot, t0, dt, substeps, u, c, p_terms):
        """Advance (phi, phi_dot) from t0 by `substeps` RK4 steps of dt [s] with u [m] held."""
        return rk4_steps(phi, phi_dot, t0, dt, substeps,
                         drift_function(c, xp, c.input_gain * u, p_terms))

    return integrate


integrate_scalar: Integrator = _make_rk4(SCALAR_MATH)
"""integrate_scalar(phi, phi_dot, t0, dt, substeps, u, coefficients, disturbance_terms) on floats."""

integrate_batch: Integrator = _make_rk4(ARRAY_MATH)
"""The same on arrays of shape (N,) (coefficients from ModelCoefficients.stack)."""

__all__ = ["integrate_scalar", "integrate_batch", "ModelCoefficients"]
