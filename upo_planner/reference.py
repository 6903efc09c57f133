"""References the controller tracks: phi_d and its first two derivatives at time t (no ROS import).

Every reference implements `OrbitReference.sample(t) -> ReferenceSample`; the generic orbit of
the paper is one, the UPOs of the planner's catalog are others.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from afsmc_common.parameters import check_bounds, parameter
from afsmc_common.reference_window import ReferenceSample


class ReferenceOutOfBounds(ValueError):
    """A reference sample beyond the ReferenceBounds (or not finite); the text says which."""


@dataclass(frozen=True)
class ReferenceBounds:
    """What a streamed reference may reach: |phi_d| <= phi [rad], |phi_dot_d| <= phi_dot [rad/s],
    |phi_ddot_d| <= phi_ddot [rad/s^2].

    The defaults are 5 to 100 times what the shipped references reach (the generic orbit
    2.3 rad, 14.5 rad/s, 91 rad/s^2; the catalog's P1a 3.4 rad, 14.9 rad/s, 103 rad/s^2): far
    beyond any orbit of the pendulum, they stop a mistyped amplitude (1e308) or a runaway
    reference from reaching the controller.
    """

    phi: float = 20.0
    phi_dot: float = 200.0
    phi_ddot: float = 1.0e4

    def check(self, sample: ReferenceSample, t: float) -> None:
        """Raise ReferenceOutOfBounds naming the first value of `sample` (at time t [s]) that is
        beyond its bound or not finite."""
        for name, value, bound, unit in (("phi_d", sample[0], self.phi, "rad"),
                                         ("phi_dot_d", sample[1], self.phi_dot, "rad/s"),
                                         ("phi_ddot_d", sample[2], self.phi_ddot, "rad/s^2")):
            if not abs(value) <= bound:  # NaN too
                raise ReferenceOutOfBounds(f"{name} = {value:.6g} {unit} at t = {t:.9g} s, beyond "
                                           f"the bound {bound:g} {unit}")


@runtime_checkable
class OrbitReference(Protocol):
    """A desired trajectory phi_d(t), twice differentiable."""

    def sample(self, t: float) -> ReferenceSample:
        """Return (phi_d, phi_dot_d, phi_ddot_d) at time t [s]."""
        ...


@dataclass(frozen=True)
class GenericOrbit:
    """The paper's generic orbit phi_d = A sin(2 pi f t), with its exact derivatives.

    Defaults A = 2.3 rad and f = 1 Hz give [phi_dot_d, phi_d] = [4.6 pi cos 2 pi t, 2.3 sin 2 pi t].
    """

    amplitude: float = parameter(2.3, "rad", "amplitude A of the generic orbit phi_d = A sin(2 pi f t)",
                                 minimum=-ReferenceBounds.phi, maximum=ReferenceBounds.phi,
                                 read_only=False)
    frequency: float = parameter(1.0, "Hz", "frequency f of the generic orbit", minimum=0.0,
                                 above=True, maximum=20.0, read_only=False)

    def __post_init__(self) -> None:
        for name in ("amplitude", "frequency"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"generic orbit {name} must be a finite number, got {value!r}")
        # the declared ranges (the node's parameter ranges) hold however the orbit is made: a
        # scenario, the `options` parameter, a switching schedule
        check_bounds(self, "generic orbit")
        object.__setattr__(self, "_angular", 2.0 * math.pi * self.frequency)

    def sample(self, t: float) -> ReferenceSample:
        """Return A sin(wt), A w cos(wt), -A w^2 sin(wt) with w = 2 pi f."""
        w = self._angular
        amplitude = self.amplitude
        sin_wt = math.sin(w * t)
        # the NamedTuple made by tuple.__new__, without its Python-level __new__ (a loop samples
        # the reference once per control period)
        return tuple.__new__(ReferenceSample, (amplitude * sin_wt, amplitude * w * math.cos(w * t),
                                               -amplitude * w * w * sin_wt))

    def __repr__(self) -> str:
        return f"GenericOrbit(amplitude={self.amplitude}, frequency={self.frequency})"


def upo_reference(**options) -> OrbitReference:
    """A catalog UPO phase-locked to the forcing, e.g. {type: upo, catalog: upo_catalog, orbit: P1a}
    (see upo_planner.upo_reference.UpoReference; imported on use, it reads the catalog)."""
    from .upo_reference import UpoReference

    return UpoReference(**options)


@dataclass(frozen=True)
class UpoOptions:
    """The options of a catalog UPO that a node takes as parameters (`upo_reference` takes more:
    the model, the shift)."""

    catalog: str = parameter("upo_catalog", "", "UPO catalog (a shipped name or a file) of "
                             "reference_type upo", read_only=False)
    orbit: str = parameter("P1a", "", "orbit of the catalog of reference_type upo", read_only=False)


def switching_reference(**options) -> OrbitReference:
    """A schedule of references with smooth transitions, e.g. {type: switching, transition: 2.0,
    schedule: [{at: 0, reference: {...}}, ...]} (see upo_planner.upo_reference.SwitchingReference)."""
    from .upo_reference import SwitchingReference

    return SwitchingReference(**options)


#: reference type name (as written in a scenario's `reference.type`) -> factory(**options)
REFERENCE_TYPES: dict[str, Callable[..., OrbitReference]] = {
    "generic_orbit": GenericOrbit, "upo": upo_reference, "switching": switching_reference}


def reference_from_spec(spec: dict | None) -> OrbitReference | None:
    """Build the reference a scenario names, e.g. {type: generic_orbit, amplitude: 2.3}.

    None or {type: none} means no reference (the uncontrolled pendulum). Unknown types or
    options raise ValueError naming what is known.
    """
    if spec is None:
        return None
    options = dict(spec)
    kind = options.pop("type", None)
    if kind in (None, "none"):
        if options:
            raise ValueError(f"reference of type none takes no options, got {sorted(options)}")
        return None
    factory = REFERENCE_TYPES.get(kind)
    if factory is None:
        raise ValueError(f"unknown reference type {kind!r}; known: {sorted(REFERENCE_TYPES)}")
    try:
        return factory(**options)
    except TypeError as error:
        raise ValueError(f"bad options {sorted(options)} for reference {kind!r}: {error}") from None
