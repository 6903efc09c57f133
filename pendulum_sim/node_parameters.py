"""The parameter table of the pendulum_sim node (no ROS import): what the node declares, what
docs/nodes.md and config/pendulum_sim.yaml are generated from, and the PlantConfig it builds."""

from __future__ import annotations

from dataclasses import fields

from afsmc_common import contract
from afsmc_common.parameters import (
    AUTOSTART_SPEC,
    ParameterSpec,
    check_finite,
    group,
    pin_cpu_spec,
    realtime_priority_spec,
)

from .instruments import ActuatorConfig, SensorConfig
from .model import Disturbance, PendulumParameters
from .plant import PlantConfig, Timing

MODES = ("lockstep", "realtime")

_MODEL_UNITS = {"a": "m", "b": "m", "d": "m", "D": "m", "m": "kg", "I": "kg m^2", "k": "N/m",
                "zeta": "kg m^2/s", "mu": "N m", "g": "m/s^2", "omega": "rad/s"}
_MODEL_TEXT = {"a": "distance from the motor axis to the string attachment",
               "b": "length of the motor crank", "d": "diameter of the pulley",
               "D": "diameter of the disc", "m": "lumped mass on the disc",
               "I": "moment of inertia of the disc", "k": "stiffness of each spring",
               "zeta": "viscous damping coefficient", "mu": "dry-friction torque",
               "g": "gravitational acceleration", "omega": "forcing frequency of the motor"}
_DISTURBANCE = (("bias", "rad/s^2", "constant part of p(t) = bias + amplitude sin(frequency t + phase)"),
                ("amplitude", "rad/s^2", "amplitude of the sinusoidal part of p(t)"),
                ("frequency", "rad/s", "angular frequency of the sinusoidal part of p(t) (>= 0)"),
                ("phase", "rad", "phase of the sinusoidal part of p(t)"))

PARAMETERS: tuple[ParameterSpec, ...] = (
    ParameterSpec("mode", "string", "lockstep", "", "how the plant is stepped", read_only=True,
                  choices=MODES),
    ParameterSpec("control_period", "double", Timing.control_period, "s",
                  "time between two samples (> 0, whole nanoseconds)", minimum=0.0, read_only=True,
                  constraints="> 0, a whole number of nanoseconds"),
    ParameterSpec("substeps", "int", Timing.substeps, "", "RK4 steps per control period",
                  minimum=1, read_only=True),
    ParameterSpec("t0", "double", Timing.t0, "s", "time of the first sample", minimum=0.0,
                  read_only=True),
    ParameterSpec("initial_state", "double_array", (0.0, 0.0), "rad, rad/s",
                  "initial state [phi, phi_dot]", read_only=True),
    *(ParameterSpec(f"model.{f.name}", "double", float(f.default), _MODEL_UNITS[f.name],
                    f"true {_MODEL_TEXT[f.name]} (Eq. 1)", minimum=0.0, read_only=True)
      for f in fields(PendulumParameters)),
    *(ParameterSpec(f"disturbance.{name}", "double", 0.0, unit, text,
                    minimum=0.0 if name == "frequency" else None)
      for name, unit, text in _DISTURBANCE),
    ParameterSpec("sensor.counts_per_revolution", "int", SensorConfig.counts_per_revolution, "",
                  "encoder resolution: counts per revolution (2 pi rad) the angle is rounded to "
                  "(0: not quantised)", minimum=0, read_only=True),
    ParameterSpec("sensor.angle_noise", "double", SensorConfig.angle_noise, "rad",
                  "standard deviation of the Gaussian noise on the measured angle", minimum=0.0,
                  read_only=True),
    ParameterSpec("sensor.rate_noise", "double", SensorConfig.rate_noise, "rad/s",
                  "standard deviation of the Gaussian noise on the measured rate", minimum=0.0,
                  read_only=True),
    ParameterSpec("sensor.delay_periods", "int", SensorConfig.delay_periods, "",
                  "measurement delay in whole control periods (the sample published at t_k was "
                  "taken at t_k-d and is stamped t_k-d)", minimum=0, maximum=10000, read_only=True),
    ParameterSpec("sensor.angle_only", "bool", SensorConfig.angle_only, "",
                  "measure the angle only: joint_states carries an empty velocity array",
                  read_only=True),
    ParameterSpec("sensor.seed", "int", SensorConfig.seed, "",
                  "seed of the measurement-noise generator", minimum=0, read_only=True),
    ParameterSpec("actuator.range_limit", "double", ActuatorConfig.range_limit, "m",
                  "|delta_l| the string actuator reaches (0: unlimited)", minimum=0.0,
                  read_only=True),
    ParameterSpec("actuator.rate_limit", "double", ActuatorConfig.rate_limit, "m/s",
                  "|d delta_l / dt| the string actuator reaches (0: unlimited)", minimum=0.0,
                  read_only=True),
    ParameterSpec("actuator.time_constant", "double", ActuatorConfig.time_constant, "s",
                  "first-order lag of the string actuator (0: none)", minimum=0.0, read_only=True),
    ParameterSpec("wait_for_subscribers", "int", 0, "",
                  "the run starts (the first command is taken) only once this many subscriptions "
                  "have met joint_states (>= 0; a launcher that records the run counts its "
                  "recorders), so that no sample of the run goes unheard", minimum=0, read_only=True),
    ParameterSpec("publish_true_state", "bool", False, "",
                  "also publish the true state on true_state at every sample (simulation only)",
                  read_only=True),
    ParameterSpec("wait_for_true_state_subscribers", "int", 0, "",
                  "with publish_true_state, the run starts only once this many subscriptions have "
                  "also met true_state (>= 0)", minimum=0, read_only=True),
    ParameterSpec("lockstep_timeout", "double", 1.0, "s",
                  "wall time to wait for the command of a sample before holding the last one (> 0)",
                  minimum=0.0, maximum=3600.0, constraints="> 0"),
    ParameterSpec("real_time_factor", "double", 0.0, "",
                  "lockstep pacing: sim seconds per wall second (0: as fast as possible)",
                  minimum=0.0, maximum=1000.0),
    ParameterSpec("duration", "double", 0.0, "s",
                  "sim time after which the plant stops stepping and idles (0: forever)",
                  minimum=0.0),
    ParameterSpec("clock_period", "double", 0.0, "s",
                  "sim time between two /clock messages (0: at every sample; the samples' own "
                  "stamps never depend on it)", minimum=0.0, maximum=3600.0),
    ParameterSpec("joint_name", "string", contract.JOINT_NAME, "", "joint named in joint_states",
                  read_only=True),
    ParameterSpec("actuator_name", "string", contract.ACTUATOR_NAME, "",
                  "actuator whose command is applied", read_only=True),
    realtime_priority_spec(),
    pin_cpu_spec(),
    AUTOSTART_SPEC,
)

LIVE = ("lockstep_timeout", "real_time_factor", "duration", "clock_period")


def plant_config_from(values: dict) -> PlantConfig:
    """Return the PlantConfig of the parameter values (ValueError naming what is invalid)."""
    check_finite(values)
    return PlantConfig(
        parameters=PendulumParameters.from_mapping(group(values, "model")),
        disturbance=Disturbance(**group(values, "disturbance")),
        initial_state=tuple(values["initial_state"]),
        timing=Timing(control_period=values["control_period"], substeps=values["substeps"],
                      t0=values["t0"]),
        sensor=SensorConfig(**group(values, "sensor")),
        actuator=ActuatorConfig(**group(values, "actuator")))


#: live parameter -> its largest value: an hour of wall time to wait for a command, a
#: thousand sim seconds per wall second, an hour of sim time between two /clock messages
LIVE_MAXIMA = {"lockstep_timeout": 3600.0, "real_time_factor": 1000.0, "clock_period": 3600.0}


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
