"""Fixed-step classical RK4 of Eq. (1) with a zero-order hold on the input.

Over one control period the input u = -delta_l and the disturbance terms are held by the caller
(u is constant, p(t) is evaluated at each stage time); the period is split into `substeps` RK4
steps of `dt`. Stage times are t0 + i dt + {0, dt/2, dt}: the step index, not a running sum, sets
time, so long runs do not drift.

One function body serves both paths: `integrate_scalar` (plain floats, one trajectory) and
`integrate_batch` (numpy arrays of shape (N,), N trajectories with their own parameters), which
is what makes them agree to rounding. The scalar path runs that body written out for floats
(`_integrate_floats`: the same operations in the same order, with the four accelerations of a
step inline rather than as calls, about a third less time per step); a test holds the two
bit-identical.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from .model import ARRAY_MATH, SCALAR_MATH, MathBackend, ModelCoefficients, drift_function

Integrator = Callable[..., tuple[Any, Any]]


def rk4_step(phi: Any, phi_dot: Any, t: Any, dt: float,
             acceleration: Callable[[Any, Any, Any], Any]) -> tuple[Any, Any, Any, Any, Any]:
    """One classical RK4 step of dt [s] of phi_ddot = acceleration(t, phi, phi_dot) from t:
    return (phi, phi_dot) at t + dt and the stage positions x2, x3, x4 (for a tangent map).

    k1 = (v, a(t, x, v)), k2 = k(t + dt/2, x + dt/2 k1x, v + dt/2 k1v), k3 likewise from k2,
    k4 = k(t + dt, x + dt k3x, v + dt k3v); x <- x + dt/6 (k1 + 2 k2 + 2 k3 + k4).
    """
    half = 0.5 * dt
    tm = t + half
    k1v = acceleration(t, phi, phi_dot)
    x2 = phi + half * phi_dot
    k2x = phi_dot + half * k1v
    k2v = acceleration(tm, x2, k2x)
    x3 = phi + half * k2x
    k3x = phi_dot + half * k2v
    k3v = acceleration(tm, x3, k3x)
    x4 = phi + dt * k3x
    k4x = phi_dot + dt * k3v
    k4v = acceleration(t + dt, x4, k4x)
    sixth = dt / 6.0
    return (phi + sixth * (phi_dot + 2.0 * k2x + 2.0 * k3x + k4x),
            phi_dot + sixth * (k1v + 2.0 * k2v + 2.0 * k3v + k4v), x2, x3, x4)


def _make_rk4(xp: MathBackend) -> Integrator:
    sin, cos, sqrt, sign = xp

    def integrate(phi, phi_dot, t0, dt, substeps, u, c, p_terms):
        """Advance (phi, phi_dot) from t0 by `substeps` RK4 steps of dt [s] with u [m] held."""
        f = drift_function(c, xp)
        bias, amplitude, frequency, phase = p_terms
        held = c.input_gain * u + bias

        def acceleration(t, x, v):
            # Eq. (2): f(x, v, t) + h u + p(t), p as in model.disturbance_value
            return f(x, v, t) + held + amplitude * sin(frequency * t + phase)

        for i in range(substeps):
            phi, phi_dot, _, _, _ = rk4_step(phi, phi_dot, t0 + i * dt, dt, acceleration)
        return phi, phi_dot

    return integrate


def _integrate_floats(phi, phi_dot, t0, dt, substeps, u, c, p_terms):
    """`_make_rk4(SCALAR_MATH)` with `acceleration` inline: the same floats, fewer calls."""
    h, damping, stiffness, friction, gravity, a2_plus_b2, two_ab, a_minus_b, omega = c
    bias, amplitude, frequency, phase = p_terms
    sin, cos, sqrt = math.sin, math.cos, math.sqrt
    held = h * u + bias
    half = 0.5 * dt
    sixth = dt / 6.0
    for i in range(substeps):
        t = t0 + i * dt
        tm = t + half
        te = t + dt
        # the terms of Eq. (1) that depend on time alone: forcing and disturbance at t, tm, te
        forcing_t = h * (sqrt(a2_plus_b2 - two_ab * cos(omega * t)) - a_minus_b)
        forcing_m = h * (sqrt(a2_plus_b2 - two_ab * cos(omega * tm)) - a_minus_b)
        forcing_e = h * (sqrt(a2_plus_b2 - two_ab * cos(omega * te)) - a_minus_b)
        push_t = amplitude * sin(frequency * t + phase)
        push_m = amplitude * sin(frequency * tm + phase)
        push_e = amplitude * sin(frequency * te + phase)
        v = phi_dot
        k1x = v
        k1v = (forcing_t - damping * v - stiffness * phi
               - friction * (1.0 if v > 0.0 else (-1.0 if v < 0.0 else v * 0.0))
               - gravity * sin(phi) + held + push_t)
        x = phi + half * k1x
        v = k2x = phi_dot + half * k1v
        k2v = (forcing_m - damping * v - stiffness * x
               - friction * (1.0 if v > 0.0 else (-1.0 if v < 0.0 else v * 0.0))
               - gravity * sin(x) + held + push_m)
        x = phi + half * k2x
        v = k3x = phi_dot + half * k2v
        k3v = (forcing_m - damping * v - stiffness * x
               - friction * (1.0 if v > 0.0 else (-1.0 if v < 0.0 else v * 0.0))
               - gravity * sin(x) + held + push_m)
        x = phi + dt * k3x
        v = k4x = phi_dot + dt * k3v
        k4v = (forcing_e - damping * v - stiffness * x
               - friction * (1.0 if v > 0.0 else (-1.0 if v < 0.0 else v * 0.0))
               - gravity * sin(x) + held + push_e)
        phi = phi + sixth * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
        phi_dot = phi_dot + sixth * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
    return phi, phi_dot


integrate_scalar: Integrator = _integrate_floats
#: the shared body on floats, which integrate_scalar must equal bit for bit (the tests' reference)
integrate_scalar_shared: Integrator = _make_rk4(SCALAR_MATH)
"""integrate_scalar(phi, phi_dot, t0, dt, substeps, u, coefficients, disturbance_terms) on floats."""

integrate_batch: Integrator = _make_rk4(ARRAY_MATH)
"""The same on arrays of shape (N,) (coefficients from ModelCoefficients.stack)."""

__all__ = ["integrate_scalar", "integrate_batch", "ModelCoefficients"]
