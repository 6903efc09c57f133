"""Scenarios: one YAML file states a whole experiment (no ROS import).

A scenario names the true plant (parameters, their mismatch against the nominal table, the
disturbance p(t), the initial state), the controller (on or off, the nominal model it knows, its
settings), the reference, the time base and the default duration. The same files drive the
offline `simulate` and the ROS graph. Shipped scenarios live in config/scenarios/<name>.yaml.

    name: generic_orbit
    plant:
      parameters: {}                 # true values replacing the table entries [SI]
      parameter_scale: {zeta: 1.3}   # true = value x factor: the plant-model mismatch
      disturbance: {bias: 2.0, amplitude: 0.5, frequency: 0.5, phase: 0.0}   # [rad/s^2, rad/s, rad]
      initial_state: [0.0, 0.0]      # [phi rad, phi_dot rad/s]
      sensor: {counts_per_revolution: 1440, angle_noise: 0.0, rate_noise: 0.0,
               delay_periods: 1, angle_only: true, seed: 0}     # default: ideal
      actuator: {range_limit: 0.05, rate_limit: 1.0, time_constant: 0.002}  # [m, m/s, s]; 0: none
    controller:
      enabled: true
      nominal_parameters: {}         # the model f_hat, h_hat is built from
      settings: {fuzzy_enabled: true}   # any AfsmcConfig field
    reference: {type: generic_orbit, amplitude: 2.3, frequency: 1.0}
    timing: {control_period: 0.001, substeps: 10, t0: 0.0}
    duration: 20.0
    steady_window: null              # [t0, t1] s; null: the second half of the run
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from afsmc_common.parameters import declared_fields
from afsmc_common.paths import resolve_config_file
from afsmc_controller.law import AfsmcConfig
from pendulum_sim.instruments import ActuatorConfig, SensorConfig
from pendulum_sim.model import Disturbance, PendulumParameters
from pendulum_sim.plant import PlantConfig, Timing
from upo_planner.reference import OrbitReference, reference_from_spec

SCENARIO_DIR = Path("config") / "scenarios"

_TOP_KEYS = {"name", "description", "plant", "controller", "reference", "timing", "duration",
             "steady_window"}
_PLANT_KEYS = {"parameters", "parameter_scale", "disturbance", "initial_state", "sensor", "actuator"}
_CONTROLLER_KEYS = {"enabled", "nominal_parameters", "settings"}


class ScenarioError(ValueError):
    """A scenario file that cannot be found, parsed or validated; the message says which and why."""


@dataclass(frozen=True)
class Scenario:
    """A validated experiment; `spec` keeps the mapping it was built from (for the records)."""

    name: str
    plant: PlantConfig
    controller_enabled: bool
    nominal: PendulumParameters
    controller: AfsmcConfig
    reference: OrbitReference | None
    duration: float
    steady_window: tuple[float, float] | None
    description: str = ""
    spec: dict = field(default_factory=dict, compare=False)

    @property
    def timing(self) -> Timing:
        return self.plant.timing

    def window(self, duration: float) -> tuple[float, float]:
        """Return the steady window [t0, t1] s for a run of `duration` s (default: second half)."""
        start = self.timing.t0
        if self.steady_window is not None:
            return self.steady_window
        return (start + 0.5 * duration, start + duration)


def _declared(cls: type) -> set[str]:
    """The names a scenario section of `cls` takes: the fields it declares as parameters."""
    return {name for name, _, _ in declared_fields(cls)}


def _section(spec: Mapping[str, Any], key: str, allowed: set[str], where: str) -> dict:
    value = spec.get(key) or {}
    if not isinstance(value, Mapping):
        raise ScenarioError(f"{where}{key} must be a mapping, got {type(value).__name__}")
    unknown = sorted(set(value) - allowed) if allowed else []
    if unknown:
        raise ScenarioError(f"unknown key(s) {unknown} in {where}{key}; known: {sorted(allowed)}")
    return dict(value)


def scenario_from_mapping(spec: Mapping[str, Any], name: str = "scenario") -> Scenario:
    """Validate a scenario mapping (see the module docstring) and build its parts."""
    if not isinstance(spec, Mapping):
        raise ScenarioError(f"scenario {name} must be a mapping at the top level")
    unknown = sorted(set(spec) - _TOP_KEYS)
    if unknown:
        raise ScenarioError(f"unknown key(s) {unknown} in scenario {name}; known: {sorted(_TOP_KEYS)}")
    name = str(spec.get("name", name))
    try:
        plant_spec = _section(spec, "plant", _PLANT_KEYS, "")
        controller_spec = _section(spec, "controller", _CONTROLLER_KEYS, "")
        timing = Timing(**_section(spec, "timing", _declared(Timing), ""))
        plant = PlantConfig(
            parameters=PendulumParameters.from_mapping(
                _section(plant_spec, "parameters", set(), "plant."),
                _section(plant_spec, "parameter_scale", set(), "plant.")),
            disturbance=Disturbance(**_section(plant_spec, "disturbance", _declared(Disturbance),
                                               "plant.")),
            initial_state=tuple(plant_spec.get("initial_state", (0.0, 0.0))),
            timing=timing,
            sensor=SensorConfig.from_mapping(_section(plant_spec, "sensor", set(), "plant.")),
            actuator=ActuatorConfig.from_mapping(_section(plant_spec, "actuator", set(), "plant.")))
        nominal = PendulumParameters.from_mapping(
            _section(controller_spec, "nominal_parameters", set(), "controller."))
        settings = _section(controller_spec, "settings", set(), "controller.")
        settings.setdefault("control_period", timing.control_period)
        controller = AfsmcConfig.from_mapping(settings)
        enabled = controller_spec.get("enabled", True)
        if not isinstance(enabled, bool):
            raise ScenarioError(f"controller.enabled must be true or false, got {enabled!r}")
        reference_spec = spec.get("reference")
        if isinstance(reference_spec, Mapping) and reference_spec.get("type") == "upo" \
                and "model" not in reference_spec:
            # a UPO is an orbit of one model: the catalog must be the controller's model's
            reference_spec = {**reference_spec, "model": nominal.as_dict()}
        reference = reference_from_spec(reference_spec)
        if enabled and reference is None:
            raise ScenarioError(f"scenario {name}: an enabled controller needs a reference")
        duration = float(spec.get("duration", 20.0))
        if not math.isfinite(duration) or duration <= 0.0:
            raise ScenarioError(f"duration must be > 0 s, got {duration}")
        timing.check_run(duration)
        window = spec.get("steady_window")
        if window is not None:
            if len(window) != 2 or not float(window[0]) < float(window[1]):
                raise ScenarioError(f"steady_window must be [t0, t1] with t0 < t1, got {window!r}")
            window = (float(window[0]), float(window[1]))
    except ScenarioError:
        raise
    except (TypeError, ValueError) as error:
        raise ScenarioError(f"scenario {name}: {error}") from None
    return Scenario(name=name, plant=plant, controller_enabled=enabled, nominal=nominal,
                    controller=controller, reference=reference, duration=duration,
                    steady_window=window, description=str(spec.get("description", "")).strip(),
                    spec=dict(spec))


def resolve_scenario_path(name_or_file: str | os.PathLike) -> Path:
    """Return the file of a scenario given as a path or as a shipped scenario's name."""
    return resolve_config_file(name_or_file, SCENARIO_DIR, "scenario", ScenarioError)


def load_scenario(name_or_file: str | os.PathLike) -> Scenario:
    """Load and validate a scenario by name (config/scenarios/NAME.yaml) or by file path."""
    path = resolve_scenario_path(name_or_file)
    try:
        spec = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as error:
        raise ScenarioError(f"cannot read scenario {path}: {error}") from None
    return scenario_from_mapping(spec, name=path.stem)
