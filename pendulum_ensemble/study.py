"""What an ensemble varies, and its members (no ROS import).

An ensemble runs one or more scenarios over a grid of settings and/or random draws of them.
Each varied quantity has a name:

    <parameter>_scale      factor of a true plant parameter (zeta_scale, mu_scale, m_scale, I_scale,
                           ...): it replaces the scenario's plant.parameter_scale entry, so the true
                           value is the scenario's value x factor (the controller's model is unchanged)
    p_bias, p_amplitude,   the disturbance p(t) = bias + amplitude sin(frequency t + phase)
    p_frequency, p_phase   [rad/s^2, rad/s^2, rad/s, rad]: replace the scenario's
    <controller setting>   any per-loop AfsmcConfig field: boundary_layer (Phi) [rad/s],
                           uncertainty_bound (F) and disturbance_bound (P) [rad/s^2],
                           surface_slope (lambda) [1/s], adaptation_rate (gamma) [1/s],
                           reaching_rate (eta) [rad/s^2], gain_margin (H), projection_bound
                           [rad/s^2], output_limit [m], output_rate_limit [m/s], fuzzy_enabled
                           (true: AFSMC, false: the same law without its fuzzy term, SMC)
    actuator_range_limit,  the rig's actuator [m, m/s, s] (0: none)
    actuator_rate_limit, actuator_time_constant

A grid axis lists its values (`boundary_layer=0.1,0.3,1`, `fuzzy_enabled=true,false`) or spans a
range (`zeta_scale=0.5:2:64` linear, `zeta_scale=0.5:2:64:log` geometric). A random quantity has
a distribution (`uniform:LOW:HIGH`, `loguniform:LOW:HIGH`, `normal:MEAN:STD`) and `draws` values
of it are drawn from numpy's default generator seeded with `seed`, in the order the quantities
are given. Draw j has the same values in every grid cell and scenario (common random numbers:
an AFSMC member and its SMC twin see the same plant).

Members are numbered scenario first, then the grid axes in the order given (the last varying
fastest), then the draws.
"""

from __future__ import annotations

import copy
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from afsmc_controller.law import AfsmcConfig, BatchAfsmcController
from pendulum_experiment.scenario import Scenario
from pendulum_sim.instruments import ActuatorConfig
from pendulum_sim.model import Disturbance, PendulumParameters


class EnsembleError(ValueError):
    """An ensemble that cannot be built: the message says which setting and why."""


@dataclass(frozen=True)
class Quantity:
    """A setting an ensemble may vary: where it goes, its unit and what it is."""

    name: str
    kind: str  # "scale", "disturbance", "controller" or "actuator"
    target: str  # the field it sets
    unit: str
    description: str

    @property
    def is_bool(self) -> bool:
        return self.name == "fuzzy_enabled"


_CONTROLLER_UNITS = {
    "surface_slope": ("1/s", "lambda of s = e_dot + lambda e"),
    "reaching_rate": ("rad/s^2", "eta of the sliding condition"),
    "adaptation_rate": ("1/s", "gamma of dP_hat/dt = gamma s Psi(s)"),
    "gain_margin": ("-", "H, bound of h_hat/h"),
    "boundary_layer": ("rad/s", "Phi of sat(s / Phi)"),
    "uncertainty_bound": ("rad/s^2", "F of |f_hat - f| <= F"),
    "disturbance_bound": ("rad/s^2", "P of |p| <= P"),
    "projection_bound": ("rad/s^2", "bound of each |P_hat_r|"),
    "fuzzy_enabled": ("-", "true: AFSMC, false: SMC (no fuzzy term)"),
    "output_limit": ("m", "range of the command"),
    "output_rate_limit": ("m/s", "rate limit of the command (0: none)"),
}
_DISTURBANCE_UNITS = {"bias": "rad/s^2", "amplitude": "rad/s^2", "frequency": "rad/s", "phase": "rad"}
_ACTUATOR_UNITS = {"range_limit": "m", "rate_limit": "m/s", "time_constant": "s"}


def _quantities() -> dict[str, Quantity]:
    table = {}
    for f in fields(PendulumParameters):
        table[f"{f.name}_scale"] = Quantity(f"{f.name}_scale", "scale", f.name, "-",
                                            f"true {f.name} = scenario's x factor")
    for name, unit in _DISTURBANCE_UNITS.items():
        table[f"p_{name}"] = Quantity(f"p_{name}", "disturbance", name, unit, f"disturbance {name}")
    for name in BatchAfsmcController.PER_LOOP:
        unit, description = _CONTROLLER_UNITS[name]
        table[name] = Quantity(name, "controller", name, unit, description)
    for name, unit in _ACTUATOR_UNITS.items():
        table[f"actuator_{name}"] = Quantity(f"actuator_{name}", "actuator", name, unit,
                                             f"actuator {name} (0: none)")
    return table


#: every quantity an ensemble can vary, by name
QUANTITIES: dict[str, Quantity] = _quantities()


def quantity(name: str) -> Quantity:
    """Return the quantity called `name`; raise EnsembleError listing the known ones."""
    try:
        return QUANTITIES[name]
    except KeyError:
        raise EnsembleError(f"unknown quantity {name!r}; known: {', '.join(QUANTITIES)}") from None


def _number(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise EnsembleError(f"{what}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise EnsembleError(f"{what}: {text!r} is not finite")
    return value


def _boolean(text: str, what: str) -> bool:
    lowered = str(text).strip().lower()
    if lowered in ("true", "1", "yes", "on"):
        return True
    if lowered in ("false", "0", "no", "off"):
        return False
    raise EnsembleError(f"{what}: {text!r} is not true or false")


@dataclass(frozen=True)
class GridAxis:
    """One grid axis: a quantity and its values; `spacing` "log" marks a geometric range."""

    name: str
    values: tuple
    spacing: str = "list"  # "list", "linear" or "log"

    @classmethod
    def parse(cls, name: str, text: Any) -> GridAxis:
        """Build the axis `name` from `START:STOP:COUNT[:log]`, a comma list, or a YAML list."""
        q = quantity(name)
        what = f"grid {name}"
        if isinstance(text, (list, tuple)):
            items, spacing = [str(item) for item in text], "list"
        elif isinstance(text, bool) or isinstance(text, (int, float)):
            items, spacing = [str(text)], "list"
        elif ":" in str(text):
            if q.is_bool:
                raise EnsembleError(f"{what}: a range makes no sense for true/false, list the values")
            parts = str(text).split(":")
            if len(parts) not in (3, 4) or (len(parts) == 4 and parts[3] not in ("log", "linear")):
                raise EnsembleError(f"{what}: {text!r} is not START:STOP:COUNT or START:STOP:COUNT:log")
            start, stop = _number(parts[0], what), _number(parts[1], what)
            try:
                count = int(parts[2])
            except ValueError:
                raise EnsembleError(f"{what}: the count {parts[2]!r} is not a whole number") from None
            if count < 1:
                raise EnsembleError(f"{what}: the count must be >= 1, got {count}")
            spacing = parts[3] if len(parts) == 4 else "linear"
            if spacing == "log":
                if start <= 0.0 or stop <= 0.0:
                    raise EnsembleError(f"{what}: a log range needs START and STOP > 0")
                values = np.geomspace(start, stop, count) if count > 1 else np.array([start])
            else:
                values = np.linspace(start, stop, count)
            return cls(name, tuple(float(v) for v in values), spacing)
        else:
            items, spacing = [item for item in str(text).split(",")], "list"
        if not items or any(not item.strip() for item in items):
            raise EnsembleError(f"{what}: empty value in {text!r}")
        convert = _boolean if q.is_bool else _number
        values = tuple(convert(item.strip(), what) for item in items)
        if len(set(values)) != len(values):
            raise EnsembleError(f"{what}: repeated value in {text!r}")
        return cls(name, values, spacing)

    def describe(self) -> Any:
        return list(self.values)


_DISTRIBUTIONS = {"uniform": ("LOW", "HIGH"), "loguniform": ("LOW", "HIGH"), "normal": ("MEAN", "STD")}


@dataclass(frozen=True)
class RandomAxis:
    """A quantity drawn at random: `uniform`, `loguniform` (LOW, HIGH) or `normal` (MEAN, STD)."""

    name: str
    distribution: str
    parameters: tuple[float, float]

    @classmethod
    def parse(cls, name: str, text: str) -> RandomAxis:
        q = quantity(name)
        what = f"random {name}"
        if q.is_bool:
            raise EnsembleError(f"{what}: draw true/false on a grid instead (fuzzy_enabled=true,false)")
        parts = str(text).split(":")
        if len(parts) != 3 or parts[0] not in _DISTRIBUTIONS:
            raise EnsembleError(f"{what}: {text!r} is not one of "
                                + ", ".join(f"{d}:{':'.join(p)}" for d, p in _DISTRIBUTIONS.items()))
        first, second = _number(parts[1], what), _number(parts[2], what)
        if parts[0] in ("uniform", "loguniform") and not first < second:
            raise EnsembleError(f"{what}: need LOW < HIGH, got {first} and {second}")
        if parts[0] == "loguniform" and first <= 0.0:
            raise EnsembleError(f"{what}: loguniform needs LOW > 0, got {first}")
        if parts[0] == "normal" and second < 0.0:
            raise EnsembleError(f"{what}: the standard deviation must be >= 0, got {second}")
        return cls(name, parts[0], (first, second))

    def draw(self, rng: np.random.Generator, count: int) -> np.ndarray:
        a, b = self.parameters
        if self.distribution == "uniform":
            return rng.uniform(a, b, count)
        if self.distribution == "loguniform":
            return np.exp(rng.uniform(math.log(a), math.log(b), count))
        return rng.normal(a, b, count)

    def describe(self) -> str:
        return f"{self.distribution}:{self.parameters[0]:g}:{self.parameters[1]:g}"


@dataclass(frozen=True)
class Member:
    """One run of an ensemble: its number, scenario, draw (-1: none) and varied settings."""

    index: int
    scenario: str
    draw: int
    settings: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class EnsembleSpec:
    """The whole study: scenarios, grid axes, random quantities, draws, seed and duration [s]."""

    scenarios: tuple[str, ...]
    grid: tuple[GridAxis, ...] = ()
    random: tuple[RandomAxis, ...] = ()
    draws: int = 0
    seed: int = 0
    duration: float | None = None

    def __post_init__(self) -> None:
        if not self.scenarios:
            raise EnsembleError("name at least one scenario")
        if len(set(self.scenarios)) != len(self.scenarios):
            raise EnsembleError(f"a scenario is named twice in {list(self.scenarios)}")
        names = [axis.name for axis in self.grid] + [axis.name for axis in self.random]
        repeated = sorted({n for n in names if names.count(n) > 1})
        if repeated:
            raise EnsembleError(f"quantity varied twice: {', '.join(repeated)}")
        if isinstance(self.draws, bool) or not isinstance(self.draws, int) or self.draws < 0:
            raise EnsembleError(f"draws must be a whole number >= 0, got {self.draws!r}")
        if self.random and self.draws == 0:
            raise EnsembleError("random quantities need draws >= 1")
        if self.draws and not self.random:
            raise EnsembleError("draws need at least one random quantity")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise EnsembleError(f"seed must be a whole number >= 0, got {self.seed!r}")
        if self.duration is not None and not (math.isfinite(self.duration) and self.duration > 0.0):
            raise EnsembleError(f"duration must be > 0 s, got {self.duration}")

    @property
    def varied(self) -> list[str]:
        """The names of the varied quantities: the grid's, then the random ones."""
        return [axis.name for axis in self.grid] + [axis.name for axis in self.random]

    @property
    def size(self) -> int:
        cells = math.prod(len(axis.values) for axis in self.grid)
        return len(self.scenarios) * cells * max(self.draws, 1)

    def members(self) -> list[Member]:
        """Return every member, numbered in order (see the module docstring)."""
        rng = np.random.default_rng(self.seed)
        drawn = {axis.name: axis.draw(rng, self.draws) for axis in self.random}
        draws = range(self.draws) if self.draws else [-1]
        members = []
        for scenario in self.scenarios:
            for cell in itertools.product(*(axis.values for axis in self.grid)):
                settings = dict(zip((axis.name for axis in self.grid), cell))
                for j in draws:
                    values = dict(settings)
                    values.update({name: float(column[j]) for name, column in drawn.items()})
                    members.append(Member(len(members), scenario, j, values))
        return members

    def describe(self) -> dict:
        return {"scenarios": list(self.scenarios),
                "grid": {axis.name: axis.describe() for axis in self.grid},
                "grid_spacing": {axis.name: axis.spacing for axis in self.grid},
                "random": {axis.name: axis.describe() for axis in self.random},
                "draws": self.draws, "seed": self.seed, "duration": self.duration}

    @classmethod
    def from_mapping(cls, spec: Mapping[str, Any], where: str = "ensemble") -> EnsembleSpec:
        """Build from a mapping {scenarios: [...], grid: {name: values}, random: {name: dist},
        draws, seed, duration} (an ensemble file's contents)."""
        if not isinstance(spec, Mapping):
            raise EnsembleError(f"{where} must be a mapping at the top level")
        known = {"scenarios", "grid", "random", "draws", "seed", "duration", "description",
                 "map", "metric", "threshold", "divergence_bound"}
        unknown = sorted(set(spec) - known)
        if unknown:
            raise EnsembleError(f"unknown key(s) {unknown} in {where}; known: {sorted(known)}")
        scenarios = spec.get("scenarios")
        if isinstance(scenarios, str):
            scenarios = [scenarios]
        if not isinstance(scenarios, list) or not all(isinstance(s, str) for s in scenarios):
            raise EnsembleError(f"{where}: scenarios must be a list of scenario names or files")
        for key in ("grid", "random"):
            if not isinstance(spec.get(key) or {}, Mapping):
                raise EnsembleError(f"{where}: {key} must be a mapping of quantity: values")
        grid = tuple(GridAxis.parse(str(name), values) for name, values in (spec.get("grid") or {}).items())
        random = tuple(RandomAxis.parse(str(name), values)
                       for name, values in (spec.get("random") or {}).items())
        duration = spec.get("duration")
        return cls(tuple(scenarios), grid, random, spec.get("draws", 0), spec.get("seed", 0),
                   None if duration is None else _number(str(duration), f"{where} duration"))


def member_parts(scenario: Scenario, settings: Mapping[str, Any]
                 ) -> tuple[PendulumParameters, Disturbance, AfsmcConfig, ActuatorConfig]:
    """Return the true plant parameters, disturbance, controller settings and actuator of the
    member of `scenario` with the varied `settings`, built the way the scenario file builds
    them (so that `member_spec` run by `simulate` gives the same member)."""
    groups: dict[str, dict[str, Any]] = {"scale": {}, "disturbance": {}, "controller": {}, "actuator": {}}
    for name, value in settings.items():
        q = quantity(name)
        groups[q.kind][q.target] = value
    try:
        if groups["scale"]:
            # PendulumParameters.from_mapping(values, scale): each value set, then x its factor
            plant_spec = scenario.spec.get("plant") or {}
            values = _unscaled_parameters(scenario)
            scale = {**(plant_spec.get("parameter_scale") or {}), **groups["scale"]}
            parameters = PendulumParameters(**{**values, **{name: values[name] * float(factor)
                                                            for name, factor in scale.items()}})
        else:
            parameters = scenario.plant.parameters
        disturbance = replace(scenario.plant.disturbance, **groups["disturbance"])
        controller = (AfsmcConfig.from_mapping(groups["controller"], base=scenario.controller)
                      if groups["controller"] else scenario.controller)
        actuator = replace(scenario.plant.actuator, **groups["actuator"])
    except (TypeError, ValueError) as error:
        raise EnsembleError(f"scenario {scenario.name} with {dict(settings)}: {error}") from None
    return parameters, disturbance, controller, actuator


_UNSCALED: dict[int, tuple[Scenario, dict[str, float]]] = {}


def _unscaled_parameters(scenario: Scenario) -> dict[str, float]:
    """The scenario's plant parameters before its parameter_scale (kept per scenario object)."""
    cached = _UNSCALED.get(id(scenario))
    if cached is None or cached[0] is not scenario:
        plant_spec = scenario.spec.get("plant") or {}
        values = PendulumParameters.from_mapping(plant_spec.get("parameters") or {}).as_dict()
        cached = _UNSCALED[id(scenario)] = (scenario, values)
    return cached[1]


def member_spec(scenario: Scenario, settings: Mapping[str, Any], duration: float | None = None,
                name: str | None = None) -> dict:
    """Return the scenario mapping of one member: the scenario's own, with the varied settings
    written into plant.parameter_scale, plant.disturbance, controller.settings and
    plant.actuator (and the duration). `simulate` of it runs the same member."""
    spec = copy.deepcopy(dict(scenario.spec))
    spec["name"] = name or f"{scenario.name}_member"
    plant = dict(spec.get("plant") or {})
    controller = dict(spec.get("controller") or {})
    sections = {"scale": ("parameter_scale", plant), "disturbance": ("disturbance", plant),
                "controller": ("settings", controller), "actuator": ("actuator", plant)}
    for name_, value in settings.items():
        q = quantity(name_)
        key, owner = sections[q.kind]
        section = dict(owner.get(key) or {})
        section[q.target] = bool(value) if q.is_bool else float(value)
        owner[key] = section
    spec["plant"], spec["controller"] = plant, controller
    if duration is not None:
        spec["duration"] = float(duration)
    return spec


def scale_factor(settings: Mapping[str, Any], names: Sequence[str]) -> float:
    """Return how far a member's plant is off the scenario's nominal one in the `names` scale
    quantities: the largest max(s, 1/s) over them (1: none off; 2: a parameter halved or doubled)."""
    factors = [max(settings[n], 1.0 / settings[n]) for n in names if settings[n] > 0.0]
    return max(factors, default=1.0)
