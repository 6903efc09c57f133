"""The simulated pendulum: the true plant that a controller acts on (no ROS import).

`PendulumPlant` is one trajectory on plain floats; `BatchPendulumPlant` is N trajectories on
numpy arrays, each with its own parameters, disturbance and initial state. Both hold the command
delta_l over one control period (zero-order hold) and integrate it with `substeps` RK4 steps.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from afsmc_common.parameters import parameter
from afsmc_common.stamps import LATEST_STAMP_NS, time_from_nanoseconds, whole_nanoseconds

from .instruments import Actuator, ActuatorConfig, BatchActuator, Measurement, Sensor, SensorConfig
from .integrator import integrate_batch, rk4_steps
from .model import SCALAR_MATH, Disturbance, ModelCoefficients, PendulumParameters, drift_with_held_input


def _check_finite(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return float(value)


_LATEST = f"{LATEST_STAMP_NS // 1_000_000_000}.999999999 s"


@dataclass(frozen=True)
class Timing:
    """Time base of a run: sample k is at t0 + k * control_period, in whole nanoseconds (the
    default 10 substeps of 1 ms give an integration step of 0.1 ms)."""

    control_period: float = parameter(1.0e-3, "s", "time between two samples, in whole "
                                      "nanoseconds", minimum=0.0, above=True,
                                      constraints="a whole number of nanoseconds")
    substeps: int = parameter(10, "", "RK4 steps per control period", minimum=1)
    t0: float = parameter(0.0, "s", "time of the first sample", minimum=0.0,
                          constraints=f"at most {_LATEST} (the latest time a ROS stamp holds)")

    def __post_init__(self) -> None:
        period = _check_finite("control_period", self.control_period)
        if period <= 0.0:
            raise ValueError(f"control_period must be > 0 s, got {period}")
        if isinstance(self.substeps, bool) or not isinstance(self.substeps, int) or self.substeps < 1:
            raise ValueError(f"substeps must be an integer >= 1, got {self.substeps!r}")
        t0 = _check_finite("t0", self.t0)
        if t0 < 0.0:
            raise ValueError(f"t0 must be >= 0 s (ROS time starts at 0), got {t0}")
        object.__setattr__(self, "control_period", period)
        object.__setattr__(self, "t0", t0)
        object.__setattr__(self, "period_ns", whole_nanoseconds("control_period", period))
        object.__setattr__(self, "t0_ns", whole_nanoseconds("t0", t0))
        if self.t0_ns > LATEST_STAMP_NS:
            raise ValueError(f"t0 must be at most {_LATEST} (the latest time a ROS stamp holds, "
                             f"int32 seconds), got {t0:g} s")
        if self.period_ns < 1:
            raise ValueError(f"control_period must be at least 1 ns, got {period}")

    @property
    def integration_step(self) -> float:
        """RK4 step dt = control_period / substeps [s]."""
        return self.control_period / self.substeps

    def stamp_ns(self, step: int) -> int:
        """Return the time of sample `step` in nanoseconds, t0_ns + step * period_ns."""
        return self.t0_ns + step * self.period_ns

    def time(self, step: int) -> float:
        """Return the time of sample `step` [s], time_from_nanoseconds(stamp_ns(step))."""
        return time_from_nanoseconds(self.t0_ns + step * self.period_ns)

    def steps_for(self, duration: float) -> int:
        """Return the number of control periods in `duration` seconds (rounded to the nearest)."""
        duration = _check_finite("duration", duration)
        if duration < 0.0:
            raise ValueError(f"duration must be >= 0 s, got {duration}")
        return int(round(duration / self.control_period))

    def check_run(self, duration: float) -> int:
        """Return steps_for(duration); ValueError if the run's last sample would be stamped
        later than a ROS stamp holds (LATEST_STAMP_NS), as its bag could not record it."""
        steps = self.steps_for(duration)
        if self.stamp_ns(steps) > LATEST_STAMP_NS:
            raise ValueError(f"t0 + duration = {self.t0:g} s + {duration:g} s ends after the latest "
                             f"time a ROS stamp holds ({_LATEST}, int32 seconds)")
        return steps


@dataclass(frozen=True)
class PlantConfig:
    """The true plant: its physical parameters, disturbance, initial state and time base."""

    parameters: PendulumParameters = field(default_factory=PendulumParameters)
    disturbance: Disturbance = field(default_factory=Disturbance)
    initial_state: tuple[float, float] = parameter((0.0, 0.0), "rad, rad/s",
                                                   "initial state [phi, phi_dot]",
                                                   constraints="2 finite values")
    timing: Timing = field(default_factory=Timing)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    actuator: ActuatorConfig = field(default_factory=ActuatorConfig)

    def __post_init__(self) -> None:
        if len(self.initial_state) != 2:
            raise ValueError(f"initial_state must be [phi, phi_dot], got {self.initial_state!r}")
        state = (_check_finite("initial phi", self.initial_state[0]),
                 _check_finite("initial phi_dot", self.initial_state[1]))
        object.__setattr__(self, "initial_state", state)


class PendulumPlant:
    """One simulated pendulum: `set_command`, `update`, `state`, `measure`, like a rig's driver.

    `state` is the true state; `measure()` is what the rig's sensor reports of it, and the
    command reaches the pendulum through the rig's actuator (both ideal by default).
    """

    def __init__(self, config: PlantConfig | None = None) -> None:
        self.config = config or PlantConfig()
        self._coefficients = self.config.parameters.coefficients()
        self._disturbance = self.config.disturbance.terms()
        #: input term h u [rad/s^2] -> the acceleration of Eq. (1) over one control period
        self._drift_with_input = drift_with_held_input(self._coefficients, SCALAR_MATH,
                                                       self._disturbance)
        self._input_gain = self._coefficients.input_gain
        self._integration_step = self.config.timing.integration_step
        self._substeps = self.config.timing.substeps
        self._time_of = self.config.timing.time
        self.sensor = Sensor(self.config.sensor)
        self.actuator = Actuator(self.config.actuator, self.config.timing.control_period)
        self.reset()

    def reset(self) -> None:
        """Return to the initial state at t0 with a zero command."""
        self.step_index = 0
        self.phi, self.phi_dot = self.config.initial_state
        self.delta_l = 0.0
        self.applied = 0.0
        self.sensor.reset()
        self.actuator.reset()

    def measure(self) -> Measurement | None:
        """Return what the sensor hands out at the current step (None while a delay fills)."""
        return self.sensor.sample(self.step_index, self.phi, self.phi_dot)

    @property
    def time(self) -> float:
        return self.config.timing.time(self.step_index)

    @property
    def state(self) -> tuple[float, float, float]:
        """Return (t [s], phi [rad], phi_dot [rad/s])."""
        return self.time, self.phi, self.phi_dot

    def set_command(self, delta_l: float) -> None:
        """Set the string-length command delta_l [m] (= -u), held until the next `set_command`."""
        self.delta_l = _check_finite("delta_l", delta_l)

    def update(self) -> tuple[float, float, float]:
        """Move the actuator towards the held command, integrate one control period with its
        position held, and return the new true state."""
        self.applied = self.actuator.advance(self.delta_l)
        step = self.step_index
        self.phi, self.phi_dot = rk4_steps(  # integrate_scalar with the constants bound once
            self.phi, self.phi_dot, self._time_of(step), self._integration_step, self._substeps,
            self._drift_with_input(self._input_gain * -self.applied))
        self.step_index = step = step + 1
        return self._time_of(step), self.phi, self.phi_dot


class BatchPendulumPlant:
    """N simulated pendulums on numpy arrays, each with its own parameters and initial state."""

    def __init__(self, parameters: Sequence[PendulumParameters], initial_states: np.ndarray,
                 disturbances: Sequence[Disturbance] | None = None,
                 timing: Timing | None = None,
                 actuators: ActuatorConfig | Sequence[ActuatorConfig] | None = None) -> None:
        """`actuators`: the rig's actuator of every pendulum (one for all, or one each); None or
        an ideal one: the command reaches the pendulum as it is."""
        states = np.asarray(initial_states, dtype=float)
        if states.ndim != 2 or states.shape[1] != 2 or states.shape[0] != len(parameters):
            raise ValueError(f"initial_states must have shape ({len(parameters)}, 2), got {states.shape}")
        if not np.all(np.isfinite(states)):
            raise ValueError("initial_states must be finite")
        disturbances = list(disturbances) if disturbances is not None else [Disturbance()] * len(parameters)
        if len(disturbances) != len(parameters):
            raise ValueError(f"need {len(parameters)} disturbances, got {len(disturbances)}")
        self.timing = timing or Timing()
        self.size = len(parameters)
        self._coefficients = ModelCoefficients.stack(list(parameters))
        self._disturbance = Disturbance.stack(disturbances)
        self._initial = states.copy()
        if isinstance(actuators, ActuatorConfig) and actuators == ActuatorConfig():
            actuators = None
        self.actuator = (BatchActuator(actuators, self.size, self.timing.control_period)
                         if actuators is not None else None)
        self.reset()

    def reset(self) -> None:
        self.step_index = 0
        self.phi = self._initial[:, 0].copy()
        self.phi_dot = self._initial[:, 1].copy()
        self.delta_l = np.zeros(self.size)
        self.applied = np.zeros(self.size)
        if self.actuator is not None:
            self.actuator.reset()

    @property
    def time(self) -> float:
        return self.timing.time(self.step_index)

    def set_command(self, delta_l: np.ndarray | float) -> None:
        """Set the commands delta_l [m], one per pendulum (or one for all)."""
        command = np.broadcast_to(np.asarray(delta_l, dtype=float), (self.size,))
        if not np.all(np.isfinite(command)):
            raise ValueError("delta_l must be finite")
        self.delta_l = command.copy()

    def update(self) -> tuple[float, np.ndarray, np.ndarray]:
        """Move the actuators towards the held commands, integrate one control period for every
        pendulum with their positions held; return (t, phi, phi_dot)."""
        self.applied = self.actuator.advance(self.delta_l) if self.actuator is not None else self.delta_l
        self.phi, self.phi_dot = integrate_batch(
            self.phi, self.phi_dot, self.time, self.timing.integration_step, self.timing.substeps,
            -self.applied, self._coefficients, self._disturbance)
        self.step_index += 1
        return self.time, self.phi, self.phi_dot
