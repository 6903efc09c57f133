"""Closed-loop throughput of the numerical core, each path beside a bare loop of the same arithmetic.

    python bench/core.py [--repeats 5] [--steps 2000]

One closed-loop step = reference sample + AFSMC step (fuzzy term on) + one control period of the
plant (10 RK4 substeps). Printed: medians over `repeats` runs measured interleaved in one process,
and the ratios
  - scalar path / bare plain-Python loop (the cost of the structure; target >= 0.7),
  - batch path per trajectory-step at N / scalar path (target >= 25 at N = 4096),
  - batch path / bare numpy loop at the same N.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from bisect import bisect_right
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from afsmc_controller.law import AfsmcConfig, AfsmcController, BatchAfsmcController  # noqa: E402
from pendulum_sim.model import Disturbance, PendulumParameters  # noqa: E402
from pendulum_sim.plant import BatchPendulumPlant, PendulumPlant, PlantConfig, Timing  # noqa: E402
from upo_planner.reference import GenericOrbit  # noqa: E402

PLANT = PendulumParameters.from_mapping(scale={"zeta": 1.3, "mu": 1.3, "m": 1.02})
DISTURBANCE = Disturbance(2.0, 0.5, 0.5, 0.0)
NOMINAL = PendulumParameters()
CONFIG = AfsmcConfig()


def scalar_path(steps: int) -> float:
    """Return steps/s of the package's scalar closed loop."""
    plant = PendulumPlant(PlantConfig(PLANT, DISTURBANCE, (0.0, 0.0)))
    controller = AfsmcController(CONFIG, NOMINAL)
    reference = GenericOrbit()
    start = time.perf_counter()
    for _ in range(steps):
        t, phi, phi_dot = plant.state
        out = controller.step(t, phi, phi_dot, *reference.sample(t))
        plant.set_command(out.delta_l)
        plant.update()
    return steps / (time.perf_counter() - start)


def bare_scalar_loop(steps: int) -> float:
    """Return steps/s of the same arithmetic written as one plain-Python loop."""
    sin, cos, sqrt = math.sin, math.cos, math.sqrt

    def coefficients(p):
        return (p.k * p.d / (2 * p.I), p.zeta / p.I, p.k * p.d ** 2 / (2 * p.I), p.mu / p.I,
                p.m * p.g * p.D / (2 * p.I), p.a ** 2 + p.b ** 2, 2 * p.a * p.b, p.a - p.b, p.omega)

    h, cz, ck, cm, cg, ab2, ab, amb, w = coefficients(PLANT)
    nh, nz, nk, nm, ng, nab2, nab, namb, nw = coefficients(NOMINAL)
    bias, amp, freq, phase = DISTURBANCE.terms()
    lam, eta, gamma, layer = CONFIG.surface_slope, CONFIG.reaching_rate, CONFIG.adaptation_rate, \
        CONFIG.boundary_layer
    bound_sum = CONFIG.disturbance_bound + CONFIG.uncertainty_bound
    centres, projection = CONFIG.centres, CONFIG.projection_bound
    P = [0.0] * len(centres)
    last = len(centres) - 2
    dt, substeps, period = 1e-4, 10, 1e-3
    omega_ref, amplitude = 2 * math.pi, 2.3

    def accel(t, x, v, u):
        sign = 1.0 if v > 0 else (-1.0 if v < 0 else 0.0)
        return (h * (sqrt(ab2 - ab * cos(w * t)) - amb) - cz * v - ck * x - cm * sign - cg * sin(x)
                + h * u + bias + amp * sin(freq * t + phase))

    phi = phi_dot = 0.0
    start = time.perf_counter()
    for step in range(steps):
        t = step * 1000000 / 1e9
        s_ref = sin(omega_ref * t)
        phi_d, phi_dot_d = amplitude * s_ref, amplitude * omega_ref * cos(omega_ref * t)
        phi_ddot_d = -amplitude * omega_ref * omega_ref * s_ref
        e, e_dot = phi - phi_d, phi_dot - phi_dot_d
        s = e_dot + lam * e
        r = min(max(bisect_right(centres, s) - 1, 0), last)
        wgt = min(max((s - centres[r]) / (centres[r + 1] - centres[r]), 0.0), 1.0)
        p_hat = (1.0 - wgt) * P[r] + wgt * P[r + 1]
        sign = 1.0 if phi_dot > 0 else (-1.0 if phi_dot < 0 else 0.0)
        f_hat = (nh * (sqrt(nab2 - nab * cos(nw * t)) - namb) - nz * phi_dot - nk * phi - nm * sign
                 - ng * sin(phi))
        u_hat = (-f_hat - p_hat + phi_ddot_d - lam * e_dot) / nh
        gain = (eta + abs(p_hat) + bound_sum) / nh
        u = u_hat - gain * min(max(s / layer, -1.0), 1.0)
        rate = gamma * s * period
        P[r] = min(max(P[r] + rate * (1.0 - wgt), -projection), projection)
        P[r + 1] = min(max(P[r + 1] + rate * wgt, -projection), projection)
        for i in range(substeps):
            ts = t + i * dt
            k1x, k1v = phi_dot, accel(ts, phi, phi_dot, u)
            k2x = phi_dot + 0.5 * dt * k1v
            k2v = accel(ts + 0.5 * dt, phi + 0.5 * dt * k1x, k2x, u)
            k3x = phi_dot + 0.5 * dt * k2v
            k3v = accel(ts + 0.5 * dt, phi + 0.5 * dt * k2x, k3x, u)
            k4x = phi_dot + dt * k3v
            k4v = accel(ts + dt, phi + dt * k3x, k4x, u)
            phi += dt / 6 * (k1x + 2 * k2x + 2 * k3x + k4x)
            phi_dot += dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
    return steps / (time.perf_counter() - start)


def _ensemble(n: int) -> tuple[list[PendulumParameters], np.ndarray]:
    rng = np.random.default_rng(0)
    params = [PendulumParameters.from_mapping(scale={"zeta": z, "mu": m}, base=PLANT)
              for z, m in rng.uniform(0.9, 1.1, size=(n, 2))]
    return params, rng.uniform(-0.1, 0.1, size=(n, 2))


def batch_path(n: int, steps: int) -> float:
    """Return trajectory-steps/s of the package's batch closed loop with N trajectories."""
    params, states = _ensemble(n)
    plant = BatchPendulumPlant(params, states, [DISTURBANCE] * n, Timing())
    controller = BatchAfsmcController(n, CONFIG, NOMINAL)
    reference = GenericOrbit()
    start = time.perf_counter()
    for _ in range(steps):
        t = plant.time
        out = controller.step(t, plant.phi, plant.phi_dot, *reference.sample(t))
        plant.set_command(out["delta_l"])
        plant.update()
    return n * steps / (time.perf_counter() - start)


def bare_numpy_loop(n: int, steps: int) -> float:
    """Return trajectory-steps/s of the same arithmetic as one bare numpy loop."""
    params, states = _ensemble(n)

    def column(f):
        return np.array([f(p) for p in params])

    h = column(lambda p: p.k * p.d / (2 * p.I))
    cz, ck, cm = column(lambda p: p.zeta / p.I), column(lambda p: p.k * p.d ** 2 / (2 * p.I)), \
        column(lambda p: p.mu / p.I)
    cg = column(lambda p: p.m * p.g * p.D / (2 * p.I))
    ab2, ab, amb, w = column(lambda p: p.a ** 2 + p.b ** 2), column(lambda p: 2 * p.a * p.b), \
        column(lambda p: p.a - p.b), column(lambda p: p.omega)
    c = NOMINAL.coefficients()
    bias, amp, freq, phase = DISTURBANCE.terms()
    centres = np.array(CONFIG.centres)
    widths = np.diff(centres)
    P = np.zeros((n, centres.size))
    rows = np.arange(n)
    lam, layer = CONFIG.surface_slope, CONFIG.boundary_layer
    bound_sum = CONFIG.reaching_rate + CONFIG.disturbance_bound + CONFIG.uncertainty_bound
    dt, period = 1e-4, 1e-3

    def accel(t, x, v, u):
        return (h * (np.sqrt(ab2 - ab * np.cos(w * t)) - amb) - cz * v - ck * x - cm * np.sign(v)
                - cg * np.sin(x) + h * u + bias + amp * math.sin(freq * t + phase))

    phi, phi_dot = states[:, 0].copy(), states[:, 1].copy()
    omega_ref, amplitude = 2 * math.pi, 2.3
    start = time.perf_counter()
    for step in range(steps):
        t = step * 1000000 / 1e9
        s_ref = math.sin(omega_ref * t)
        phi_d, phi_dot_d = amplitude * s_ref, amplitude * omega_ref * math.cos(omega_ref * t)
        phi_ddot_d = -amplitude * omega_ref * omega_ref * s_ref
        e, e_dot = phi - phi_d, phi_dot - phi_dot_d
        s = e_dot + lam * e
        r = np.clip(np.searchsorted(centres, s, side="right") - 1, 0, centres.size - 2)
        wgt = np.clip((s - centres[r]) / widths[r], 0.0, 1.0)
        p_hat = (1.0 - wgt) * P[rows, r] + wgt * P[rows, r + 1]
        f_hat = (c.input_gain * (np.sqrt(c.a2_plus_b2 - c.two_ab * math.cos(c.omega * t)) - c.a_minus_b)
                 - c.damping * phi_dot - c.stiffness * phi - c.friction * np.sign(phi_dot)
                 - c.gravity * np.sin(phi))
        u_hat = (-f_hat - p_hat + phi_ddot_d - lam * e_dot) / c.input_gain
        u = u_hat - (bound_sum + np.abs(p_hat)) / c.input_gain * np.clip(s / layer, -1.0, 1.0)
        rate = CONFIG.adaptation_rate * s * period
        P[rows, r] = np.clip(P[rows, r] + rate * (1.0 - wgt), -20.0, 20.0)
        P[rows, r + 1] = np.clip(P[rows, r + 1] + rate * wgt, -20.0, 20.0)
        for i in range(10):
            ts = t + i * dt
            k1x, k1v = phi_dot, accel(ts, phi, phi_dot, u)
            k2x = phi_dot + 0.5 * dt * k1v
            k2v = accel(ts + 0.5 * dt, phi + 0.5 * dt * k1x, k2x, u)
            k3x = phi_dot + 0.5 * dt * k2v
            k3v = accel(ts + 0.5 * dt, phi + 0.5 * dt * k2x, k3x, u)
            k4x = phi_dot + dt * k3v
            k4v = accel(ts + dt, phi + dt * k3x, k4x, u)
            phi = phi + dt / 6 * (k1x + 2 * k2x + 2 * k3x + k4x)
            phi_dot = phi_dot + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
    return n * steps / (time.perf_counter() - start)


def median_of(repeats: int, *measurements):
    """Run the measurements interleaved `repeats` times; return the median of each."""
    samples = [[] for _ in measurements]
    for _ in range(repeats):
        for sample, measure in zip(samples, measurements):
            sample.append(measure())
    return [statistics.median(sample) for sample in samples]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--steps", type=int, default=2000, help="closed-loop steps per scalar run")
    args = parser.parse_args(argv)
    steps = args.steps

    print(f"closed-loop throughput, median of {args.repeats} interleaved runs")
    scalar, bare = median_of(args.repeats, lambda: scalar_path(steps), lambda: bare_scalar_loop(steps))
    print(f"  scalar path       {scalar:12,.0f} steps/s")
    print(f"  bare Python loop  {bare:12,.0f} steps/s")
    print(f"  ratio scalar / bare                    {scalar / bare:6.2f}   (target >= 0.7)")
    print()
    print(f"  {'N':>5}  {'batch path':>16}  {'bare numpy':>16}  {'batch/bare':>10}  {'batch/scalar':>12}")
    for n in (1, 64, 1024, 4096):
        batch_steps = max(50, min(steps, int(4e5 / n)))
        batch, bare_np = median_of(args.repeats, lambda n=n, k=batch_steps: batch_path(n, k),
                                   lambda n=n, k=batch_steps: bare_numpy_loop(n, k))
        print(f"  {n:>5}  {batch:>12,.0f} t-s/s  {bare_np:>12,.0f} t-s/s  {batch / bare_np:>10.2f}"
              f"  {batch / scalar:>12.1f}")
    print("  (t-s/s: trajectory-steps per second; target batch/scalar >= 25 at N = 4096)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
