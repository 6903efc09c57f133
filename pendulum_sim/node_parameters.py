"""The parameter table of the pendulum_sim node (no ROS import): what the node declares, what
docs/nodes.md and config/pendulum_sim.yaml are generated from, the PlantConfig it builds and,
the other way, the parameter values that give a PlantConfig.

The plant's own parameters are declared on the core's dataclasses (Timing, PlantConfig,
PendulumParameters, Disturbance, SensorConfig, ActuatorConfig); the node-only ones on
`PlantNodeSettings` below.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from afsmc_common import contract
from afsmc_common.parameters import (
    AUTOSTART_SPEC,
    ParameterSpec,
    check_finite,
    cpu_latency_spec,
    declared_fields,
    from_values,
    pin_cpu_spec,
    realtime_priority_spec,
    specs_of,
    values_of,
)
from afsmc_common.parameters import (
    parameter as declare,
)

from .instruments import ActuatorConfig, SensorConfig
from .model import Disturbance, PendulumParameters
from .plant import PlantConfig, Timing

MODES = ("lockstep", "realtime")


@dataclass(frozen=True)
class PlantNodeSettings:
    """How the node runs the plant: what a PlantConfig does not say (declarations only; the
    node reads them as plain values)."""

    wait_for_subscribers: int = declare(
        0, "", "the run starts (the first command is taken) only once this many subscriptions "
        "have met joint_states (>= 0; a launcher that records the run counts its recorders), so "
        "that no sample of the run goes unheard", minimum=0)
    publish_true_state: bool = declare(
        False, "", "also publish the true state on true_state at every sample (simulation only)")
    wait_for_true_state_subscribers: int = declare(
        0, "", "with publish_true_state, the run starts only once this many subscriptions have "
        "also met true_state (>= 0)", minimum=0)
    lockstep_timeout: float = declare(
        1.0, "s", "wall time to wait for the command of a sample before holding the last one",
        minimum=0.0, above=True, maximum=3600.0, read_only=False)
    real_time_factor: float = declare(
        0.0, "", "lockstep pacing: sim seconds per wall second (0: as fast as possible)",
        minimum=0.0, maximum=1000.0, read_only=False)
    duration: float = declare(
        0.0, "s", "sim time after which the plant stops stepping and idles (0: forever)",
        minimum=0.0, read_only=False)
    clock_period: float = declare(
        0.0, "s", "sim time between two /clock messages (0: at every sample; the samples' own "
        "stamps never depend on it)", minimum=0.0, maximum=3600.0, read_only=False)
    joint_name: str = declare(contract.JOINT_NAME, "", "joint named in joint_states")
    actuator_name: str = declare(contract.ACTUATOR_NAME, "", "actuator whose command is applied")


PARAMETERS: tuple[ParameterSpec, ...] = (
    ParameterSpec("mode", "string", "lockstep", "", "how the plant is stepped", read_only=True,
                  choices=MODES),
    *specs_of(Timing),
    *specs_of(PlantConfig),
    *specs_of(PendulumParameters, "model.", "true {}, Eq. 1"),
    *specs_of(Disturbance, "disturbance."),
    *specs_of(SensorConfig, "sensor."),
    *specs_of(ActuatorConfig, "actuator."),
    *specs_of(PlantNodeSettings),
    realtime_priority_spec(),
    pin_cpu_spec(),
    cpu_latency_spec(),
    AUTOSTART_SPEC,
)

#: the parameters that change while the node runs (besides the disturbance)
LIVE = tuple(name for name, _, declared in declared_fields(PlantNodeSettings)
             if not declared.read_only)
#: live parameter -> its largest value: an hour of wall time to wait for a command, a
#: thousand sim seconds per wall second, an hour of sim time between two /clock messages
LIVE_MAXIMA = {name: declared.maximum for name, _, declared in declared_fields(PlantNodeSettings)
               if name in LIVE and declared.maximum is not None}


def plant_config_from(values: dict) -> PlantConfig:
    """Return the PlantConfig of the parameter values (ValueError naming what is invalid)."""
    check_finite(values)
    return PlantConfig(
        parameters=from_values(PendulumParameters, values, "model."),
        disturbance=from_values(Disturbance, values, "disturbance."),
        initial_state=tuple(values["initial_state"]),
        timing=from_values(Timing, values),
        sensor=from_values(SensorConfig, values, "sensor."),
        actuator=from_values(ActuatorConfig, values, "actuator."))


def plant_parameters(plant: PlantConfig) -> dict[str, Any]:
    """Return the parameter values of `plant`, the inverse of `plant_config_from`:
    plant_config_from(plant_parameters(plant)) == plant."""
    return {**values_of(plant.timing), **values_of(plant),
            **values_of(plant.parameters, "model."), **values_of(plant.disturbance, "disturbance."),
            **values_of(plant.sensor, "sensor."), **values_of(plant.actuator, "actuator.")}


def rig_model_defaults(plant: PlantConfig) -> dict[str, Any]:
    """Return the parameters of the rig's model (sensor.*, actuator.*) at the values that leave
    it out (an ideal sensor with the plant's seed, an ideal actuator): a plant node that does
    not declare one of them still runs `plant` when it holds that value."""
    return {**values_of(SensorConfig(seed=plant.sensor.seed), "sensor."),
            **values_of(ActuatorConfig(), "actuator.")}


def check_live(values: dict) -> None:
    check_finite({name: values[name] for name in LIVE})
    if values["lockstep_timeout"] <= 0.0:
        raise ValueError(f"lockstep_timeout must be > 0 s, got {values['lockstep_timeout']}")
    for name in ("real_time_factor", "duration", "clock_period"):
        if values[name] < 0.0:
            raise ValueError(f"{name} must be >= 0, got {values[name]}")
    for name, maximum in LIVE_MAXIMA.items():
        if values[name] > maximum:
            raise ValueError(f"{name} must be <= {maximum}, got {values[name]}")
