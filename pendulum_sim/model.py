"""Eq. (1) of Bessa, de Paula & Savi: the chaotic pendulum, in the form phi_ddot = f + h u + p.

    phi_ddot + (zeta/I) phi_dot + (k d^2 / 2I) phi + mu sgn(phi_dot) / I + (m g D / 2I) sin(phi)
        = (k d / 2I) (sqrt(a^2 + b^2 - 2 a b cos(omega t)) - (a - b) - delta_l)

with h = k d / 2I, u = -delta_l and p the unmodelled dynamics and disturbance. The angle is not
wrapped: the torsional spring makes phi and phi + 2 pi different states.

Every function here works on plain floats (with :data:`SCALAR_MATH`) and on numpy arrays (with
:data:`ARRAY_MATH`) through the same expression, so the scalar and batch paths share one arithmetic.
No ROS import: this module is numbers in, numbers out.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, NamedTuple

import numpy as np

from afsmc_common.parameters import check_bounds, parameter


def sgn(x: float) -> float:
    """Return the sign of x with sgn(0) = 0 (and NaN for NaN), as in Eq. (1)."""
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return x * 0.0  # 0.0 for 0.0, NaN for NaN


class MathBackend(NamedTuple):
    """The elementary functions one path of the arithmetic is evaluated with."""

    sin: Callable[[Any], Any]
    cos: Callable[[Any], Any]
    sqrt: Callable[[Any], Any]
    sign: Callable[[Any], Any]


SCALAR_MATH = MathBackend(math.sin, math.cos, math.sqrt, sgn)
"""Plain-float path: one trajectory."""

ARRAY_MATH = MathBackend(np.sin, np.cos, np.sqrt, np.sign)
"""numpy path: N trajectories at once (np.sign also has sign(0) = 0)."""


@dataclass(frozen=True)
class PendulumParameters:
    """Physical constants of Eq. (1), SI units; defaults of de Paula, Savi & Pereira-Pinto (2006).

    Each field declares its unit, meaning and bound (afsmc_common.parameters.parameter): lengths,
    mass, inertia, stiffness and gravity are > 0; dissipation and the forcing frequency >= 0
    (omega = 5.61 rad/s gives a chaotic response).
    """

    a: float = parameter(1.6e-1, "m", "distance from the motor axis to the string attachment",
                         minimum=0, above=True)
    b: float = parameter(6.0e-2, "m", "length of the motor crank", minimum=0, above=True)
    d: float = parameter(4.8e-2, "m", "diameter of the pulley", minimum=0, above=True)
    D: float = parameter(9.5e-2, "m", "diameter of the disc", minimum=0, above=True)
    m: float = parameter(1.47e-2, "kg", "lumped mass on the disc", minimum=0, above=True)
    I: float = parameter(1.738e-4, "kg m^2", "moment of inertia of the disc",  # noqa: E741 - the paper's symbol
                         minimum=0, above=True)
    k: float = parameter(2.47, "N/m", "stiffness of each spring", minimum=0, above=True)
    zeta: float = parameter(2.368e-5, "kg m^2/s", "viscous damping coefficient", minimum=0)
    mu: float = parameter(1.272e-4, "N m", "dry-friction torque", minimum=0)
    g: float = parameter(9.81, "m/s^2", "gravitational acceleration", minimum=0, above=True)
    omega: float = parameter(5.61, "rad/s", "forcing frequency of the motor", minimum=0)

    def __post_init__(self) -> None:
        check_bounds(self, "pendulum parameter")

    @classmethod
    def from_mapping(cls, values: Mapping[str, float] | None = None,
                     scale: Mapping[str, float] | None = None,
                     base: PendulumParameters | None = None) -> PendulumParameters:
        """Return parameters from `base` (default: the table) with `values` set, then `scale`d.

        `values` replaces parameters by name; `scale` multiplies them by a factor (the way a
        scenario states the mismatch of the true plant against the nominal model). Unknown names
        raise ValueError listing the known ones.
        """
        known = {f.name for f in fields(cls)}
        merged = asdict(base if base is not None else cls())
        for label, mapping in (("parameter", values), ("parameter scale", scale)):
            unknown = sorted(set(mapping or {}) - known)
            if unknown:
                raise ValueError(f"unknown pendulum {label} {unknown}; known: {sorted(known)}")
        merged.update(values or {})
        for name, factor in (scale or {}).items():
            merged[name] = merged[name] * float(factor)
        return cls(**merged)

    def with_values(self, **values: float) -> PendulumParameters:
        """Return a copy with some parameters replaced (validated again)."""
        return replace(self, **values)

    def as_dict(self) -> dict[str, float]:
        return asdict(self)

    @property
    def input_gain(self) -> float:
        """h = k d / 2I [rad/s^2 per m]: the gain of u = -delta_l in phi_ddot = f + h u + p."""
        return self.k * self.d / (2.0 * self.I)

    def coefficients(self) -> ModelCoefficients:
        """Return the grouped constants of Eq. (1) that the arithmetic uses."""
        return ModelCoefficients(
            input_gain=self.input_gain,
            damping=self.zeta / self.I,
            stiffness=self.k * self.d ** 2 / (2.0 * self.I),
            friction=self.mu / self.I,
            gravity=self.m * self.g * self.D / (2.0 * self.I),
            a2_plus_b2=self.a ** 2 + self.b ** 2,
            two_ab=2.0 * self.a * self.b,
            a_minus_b=self.a - self.b,
            omega=self.omega,
        )


class ModelCoefficients(NamedTuple):
    """Grouped constants of Eq. (1); floats for one pendulum or arrays of shape (N,) for N.

    input_gain h = kd/2I [1/(m s^2)], damping zeta/I [1/s], stiffness kd^2/2I [1/s^2],
    friction mu/I [1/s^2], gravity mgD/2I [1/s^2], a2_plus_b2 [m^2], two_ab [m^2],
    a_minus_b [m], omega [rad/s].
    """

    input_gain: Any
    damping: Any
    stiffness: Any
    friction: Any
    gravity: Any
    a2_plus_b2: Any
    two_ab: Any
    a_minus_b: Any
    omega: Any

    @classmethod
    def stack(cls, parameters: list[PendulumParameters]) -> ModelCoefficients:
        """Return the coefficients of N pendulums for the batch path: an array of shape (N,) for
        each coefficient that differs between them, a plain float for one they share (it
        broadcasts, and terms built only of shared coefficients cost one scalar operation)."""
        if not parameters:
            raise ValueError("need at least one set of pendulum parameters")
        return cls(*_stack_columns([p.coefficients() for p in parameters]))


#: p(t) = 0: the disturbance terms (bias, amplitude, frequency, phase) of no disturbance
NO_DISTURBANCE = (0.0, 0.0, 0.0, 0.0)


def drift_function(c: ModelCoefficients, xp: MathBackend = SCALAR_MATH, input_term: Any = 0.0,
                   disturbance: tuple[Any, Any, Any, Any] = NO_DISTURBANCE) -> Callable[[Any, Any, Any], Any]:
    """Return phi_ddot(phi, phi_dot, t) = f + h u + p of Eq. (2) [rad/s^2], the right-hand side
    of Eq. (1), for the coefficients `c` (floats, or arrays of the batch path), the held input
    term `input_term` = h u and the disturbance terms (bias, amplitude, frequency, phase) of
    p(t) = bias + amplitude sin(frequency t + phase); by default u = 0 and p = 0, i.e. the drift

    f = h (sqrt(a^2 + b^2 - 2ab cos wt) - (a - b)) - (zeta/I) phi_dot - (kd^2/2I) phi
        - (mu/I) sgn(phi_dot) - (mgD/2I) sin(phi)

    The integrator's RK4 stages, the UPO section's tangent integration, the controller's
    nominal model and `drift` call it; it is `drift_with_held_input(c, xp, disturbance)` for
    this input term, where Eq. (1) is written.
    """
    return drift_with_held_input(c, xp, disturbance)(input_term)


def drift_with_held_input(c: ModelCoefficients, xp: MathBackend = SCALAR_MATH,
                          disturbance: tuple[Any, Any, Any, Any] = NO_DISTURBANCE
                          ) -> Callable[[Any], Callable[[Any, Any, Any], Any]]:
    """Return `with_input(input_term)`, which returns `drift_function(c, xp, input_term,
    disturbance)`: the coefficients, the math backend and p(t) are bound once, the held input
    term h u [rad/s^2] at each call (a plant makes one acceleration per control period, for the
    input held over it).

    The one place Eq. (1) is written. A closure over the unpacked coefficients, since the RK4
    loops call it four times per step (as the acceleration of `integrator.rk4_step`, whose
    argument order it has).
    """
    h, damping, stiffness, friction, gravity, a2_plus_b2, two_ab, a_minus_b, omega = c
    sin, cos, sqrt, sign = xp
    bias, amplitude, frequency, phase = disturbance

    def with_input(input_term: Any) -> Callable[[Any, Any, Any], Any]:
        held = input_term + bias

        def f(phi: Any, phi_dot: Any, t: Any) -> Any:
            return (h * (sqrt(a2_plus_b2 - two_ab * cos(omega * t)) - a_minus_b)
                    - damping * phi_dot - stiffness * phi - friction * sign(phi_dot) - gravity * sin(phi)
                    + held + amplitude * sin(frequency * t + phase))

        return f

    return with_input


def drift(phi: Any, phi_dot: Any, t: Any, c: ModelCoefficients,
          xp: MathBackend = SCALAR_MATH) -> Any:
    """Return f(phi, phi_dot, t) of Eq. (2) [rad/s^2]: phi_ddot with u = 0 and p = 0 (see
    `drift_function`)."""
    return drift_function(c, xp)(phi, phi_dot, t)


#: the largest |bias| and |amplitude| of p(t) [rad/s^2]: about 100 times the pendulum's own
#: drift along its orbits (~1e2 rad/s^2); the bound only stops absurd values
DISTURBANCE_BOUND = 1.0e4
#: the largest disturbance frequency [rad/s]: above the 1 kHz loop's Nyquist frequency
#: (3142 rad/s), which no sampled loop can see anyway
DISTURBANCE_FREQUENCY_BOUND = 1.0e4


@dataclass(frozen=True)
class Disturbance:
    """The disturbance p(t) = bias + amplitude sin(frequency t + phase) [rad/s^2] of Eq. (2)."""

    bias: float = parameter(0.0, "rad/s^2", "constant part of p(t) = bias + amplitude "
                            "sin(frequency t + phase)", minimum=-DISTURBANCE_BOUND,
                            maximum=DISTURBANCE_BOUND, read_only=False)
    amplitude: float = parameter(0.0, "rad/s^2", "amplitude of the sinusoidal part of p(t)",
                                 minimum=-DISTURBANCE_BOUND, maximum=DISTURBANCE_BOUND,
                                 read_only=False)
    frequency: float = parameter(0.0, "rad/s", "angular frequency of the sinusoidal part of p(t)",
                                 minimum=0.0, maximum=DISTURBANCE_FREQUENCY_BOUND, read_only=False)
    phase: float = parameter(0.0, "rad", "phase of the sinusoidal part of p(t)", read_only=False)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise TypeError(f"disturbance {f.name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"disturbance {f.name} must be finite, got {value}")
            object.__setattr__(self, f.name, float(value))
        if self.frequency < 0.0:
            raise ValueError(f"disturbance frequency must be >= 0 rad/s, got {self.frequency}")
        for name, bound, unit in (("bias", DISTURBANCE_BOUND, "rad/s^2"),
                                  ("amplitude", DISTURBANCE_BOUND, "rad/s^2"),
                                  ("frequency", DISTURBANCE_FREQUENCY_BOUND, "rad/s")):
            if abs(getattr(self, name)) > bound:
                raise ValueError(f"disturbance {name} must be within +-{bound} {unit}, "
                                 f"got {getattr(self, name)}")

    @property
    def bound(self) -> float:
        """Return sup |p(t)| = |bias| + |amplitude| [rad/s^2] (the P of Assumption 3)."""
        return abs(self.bias) + abs(self.amplitude)

    def terms(self) -> tuple[float, float, float, float]:
        return (self.bias, self.amplitude, self.frequency, self.phase)

    @staticmethod
    def stack(disturbances: list[Disturbance]) -> tuple[Any, ...]:
        """Return (bias, amplitude, frequency, phase) for N disturbances, for the batch path:
        arrays of shape (N,) where they differ, plain floats where they are shared."""
        if not disturbances:
            raise ValueError("need at least one disturbance")
        return _stack_columns([d.terms() for d in disturbances])


def _stack_columns(rows: list[tuple[float, ...]]) -> tuple[Any, ...]:
    """Transpose N rows of numbers into columns: a float where all N agree, else an array (N,)."""
    columns = []
    for column in zip(*rows):
        first = column[0]
        columns.append(first if all(value == first for value in column)
                       else np.array(column, dtype=float))
    return tuple(columns)


def disturbance_value(t: Any, terms: tuple[Any, Any, Any, Any], xp: MathBackend = SCALAR_MATH) -> Any:
    """Return p(t) = bias + amplitude sin(frequency t + phase) [rad/s^2]."""
    bias, amplitude, frequency, phase = terms
    return bias + amplitude * xp.sin(frequency * t + phase)
