"""Angular rate from angle-only measurements (an encoder), for rigs that do not measure phi_dot.

A second-order observer on the sampled angle y_k with the nominal model as predictor:

    predict   phi_p     = phi_hat + T phi_dot_hat + T^2/2 a_k
              phi_dot_p = phi_dot_hat + T a_k,      a_k = f_hat(phi_hat, phi_dot_hat, t_k) + h_hat u_k
    correct   r = y_k - phi_p
              phi_hat = phi_p + alpha r,  phi_dot_hat = phi_dot_p + (beta / T) r

with alpha = 2 zeta_o w T and beta = (w T)^2 (w the bandwidth, zeta_o = 1: critically damped,
the alpha-beta tracker's gains for small w T). The model term removes the lag a purely
kinematic differentiator has on the 1 Hz orbits (90 rad/s^2 of acceleration); the bandwidth
sets how much of the encoder's quantisation noise reaches phi_dot_hat: for a quantum q, the
rate noise is about q / sqrt(12) * w^1.5 * sqrt(T). No ROS import.
"""

from __future__ import annotations

import math

from pendulum_sim.model import SCALAR_MATH, ModelCoefficients, drift


class VelocityObserver:
    """Model-aided alpha-beta observer of (phi, phi_dot) from the angle alone."""

    def __init__(self, bandwidth: float, period: float, model: ModelCoefficients | None = None) -> None:
        """bandwidth w [rad/s] > 0 with w * period < 1; period T [s] > 0; model: the nominal
        coefficients for the prediction, or None for a purely kinematic (constant-rate) model."""
        if not (math.isfinite(bandwidth) and bandwidth > 0.0):
            raise ValueError(f"observer bandwidth must be > 0 rad/s, got {bandwidth}")
        if not (math.isfinite(period) and period > 0.0):
            raise ValueError(f"observer period must be > 0 s, got {period}")
        if bandwidth * period >= 1.0:
            raise ValueError(f"observer bandwidth {bandwidth} rad/s is too high for a period of "
                             f"{period} s (need bandwidth * period < 1)")
        self.bandwidth = float(bandwidth)
        self.period = float(period)
        self.model = model
        self.alpha = 2.0 * self.bandwidth * self.period
        self.beta = (self.bandwidth * self.period) ** 2
        self.reset()

    def reset(self) -> None:
        self.initialised = False
        self.phi = 0.0
        self.phi_dot = 0.0

    def update(self, t: float, phi_measured: float, u_applied: float = 0.0) -> tuple[float, float]:
        """Take the angle [rad] sampled at t [s] (the input u = -delta_l [m] applied since the
        last sample) and return the estimate (phi_hat [rad], phi_dot_hat [rad/s]) at t."""
        if not self.initialised:
            self.phi, self.phi_dot, self.initialised = phi_measured, 0.0, True
            return self.phi, self.phi_dot
        T = self.period
        if self.model is not None:
            acceleration = (drift(self.phi, self.phi_dot, t - T, self.model, SCALAR_MATH)
                            + self.model.input_gain * u_applied)
        else:
            acceleration = 0.0
        phi_p = self.phi + T * self.phi_dot + 0.5 * T * T * acceleration
        phi_dot_p = self.phi_dot + T * acceleration
        residual = phi_measured - phi_p
        self.phi = phi_p + self.alpha * residual
        self.phi_dot = phi_dot_p + self.beta / T * residual
        return self.phi, self.phi_dot
