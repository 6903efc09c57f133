"""What stands between the pendulum and the controller on a rig: the sensor and the actuator.

Both default to ideal (the measurement is the state, the actuator follows the command), so a
plant without them is the plain Eq. (1). No ROS import.

Sensor (per control period k, in this order):
    delay      the sample handed out at k was taken at k - delay_periods (stamped with that time;
               nothing is handed out before the first delayed sample exists)
    noise      phi + N(0, angle_noise^2), phi_dot + N(0, rate_noise^2), from a seeded generator
    encoder    phi rounded to the nearest of counts_per_revolution counts per 2 pi
    angle_only the rate is not measured (None): the controller has to estimate it

Actuator (once per control period T, the position then held over the period):
    target = clip(command, -range_limit, range_limit)
    delta_l += clip((1 - exp(-T / time_constant)) (target - delta_l), -rate_limit T, rate_limit T)
i.e. a first-order lag of time constant `time_constant` whose speed saturates at `rate_limit`
(time_constant 0: no lag; limits 0: none).
"""

from __future__ import annotations

import math
import random
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any, NamedTuple

import numpy as np

from afsmc_common.parameters import parameter

#: the longest measurement delay [control periods] a sensor may have (10 s at 1 kHz)
DELAY_PERIODS_MAX = 10_000


def _number(owner: str, name: str, value: Any, minimum: float = 0.0) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{owner} {name} must be a finite number, got {value!r}")
    if value < minimum:
        raise ValueError(f"{owner} {name} must be >= {minimum}, got {value}")
    return float(value)


def _from_mapping(cls, values: Mapping[str, Any] | None, owner: str):
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(values or {}) - known)
    if unknown:
        raise ValueError(f"unknown {owner} setting(s) {unknown}; known: {sorted(known)}")
    return cls(**dict(values or {}))


@dataclass(frozen=True)
class SensorConfig:
    """Measurement chain of the rig; the defaults are an ideal sensor (runs with the same seed
    are reproducible)."""

    counts_per_revolution: int = parameter(
        0, "", "encoder resolution: counts per revolution (2 pi rad) the angle is rounded to "
        "(0: not quantised)", minimum=0)
    angle_noise: float = parameter(0.0, "rad", "standard deviation of the Gaussian noise on the "
                                   "measured angle", minimum=0.0)
    rate_noise: float = parameter(0.0, "rad/s", "standard deviation of the Gaussian noise on the "
                                  "measured rate", minimum=0.0)
    delay_periods: int = parameter(
        0, "", "measurement delay in whole control periods (the sample published at t_k was taken "
        "at t_k-d and is stamped t_k-d)", minimum=0, maximum=DELAY_PERIODS_MAX)
    angle_only: bool = parameter(False, "", "measure the angle only: joint_states carries an empty "
                                 "velocity array")
    seed: int = parameter(0, "", "seed of the measurement-noise generator", minimum=0)

    def __post_init__(self) -> None:
        for name in ("counts_per_revolution", "delay_periods", "seed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"sensor {name} must be an integer >= 0, got {value!r}")
        if self.delay_periods > DELAY_PERIODS_MAX:
            raise ValueError(f"sensor delay_periods must be <= {DELAY_PERIODS_MAX}, "
                             f"got {self.delay_periods}")
        for name in ("angle_noise", "rate_noise"):
            object.__setattr__(self, name, _number("sensor", name, getattr(self, name)))
        if not isinstance(self.angle_only, bool):
            raise ValueError(f"sensor angle_only must be true or false, got {self.angle_only!r}")

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any] | None) -> SensorConfig:
        return _from_mapping(cls, values, "sensor")

    @property
    def ideal(self) -> bool:
        return self == SensorConfig(seed=self.seed)

    @property
    def quantum(self) -> float:
        """One encoder count [rad] (0 when not quantised)."""
        return 2.0 * math.pi / self.counts_per_revolution if self.counts_per_revolution else 0.0

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class ActuatorConfig:
    """String actuator of the rig; the defaults are an ideal actuator."""

    range_limit: float = parameter(0.0, "m", "|delta_l| the string actuator reaches (0: unlimited)",
                                   minimum=0.0)
    rate_limit: float = parameter(0.0, "m/s", "|d delta_l / dt| the string actuator reaches "
                                  "(0: unlimited)", minimum=0.0)
    time_constant: float = parameter(0.0, "s", "first-order lag of the string actuator (0: none)",
                                     minimum=0.0)

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, _number("actuator", f.name, getattr(self, f.name)))

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any] | None) -> ActuatorConfig:
        return _from_mapping(cls, values, "actuator")

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


class Measurement(NamedTuple):
    """A sample as the rig reports it: the control step it was taken at, phi [rad] and
    phi_dot [rad/s] (None when the rig measures no rate)."""

    step: int
    phi: float
    phi_dot: float | None


class Sensor:
    """Turns the true state at each control step into what the rig reports."""

    def __init__(self, config: SensorConfig) -> None:
        self.config = config
        self.reset()

    def reset(self) -> None:
        self._random = random.Random(self.config.seed)
        self._line: deque[Measurement] = deque()

    def sample(self, step: int, phi: float, phi_dot: float) -> Measurement | None:
        """Take the true state at control step `step`; return the measurement handed out now."""
        c = self.config
        if c.angle_noise:
            phi += self._random.gauss(0.0, c.angle_noise)
        if c.rate_noise:
            phi_dot += self._random.gauss(0.0, c.rate_noise)
        if c.counts_per_revolution:
            quantum = c.quantum
            phi = quantum * round(phi / quantum)
        measured = Measurement(step, phi, None if c.angle_only else phi_dot)
        if not c.delay_periods:
            return measured
        self._line.append(measured)
        if len(self._line) > c.delay_periods:
            return self._line.popleft()
        return None


class Actuator:
    """First-order, rate- and range-limited string actuator; `position` is the delta_l applied."""

    def __init__(self, config: ActuatorConfig, period: float) -> None:
        self.config = config
        self.period = period
        self._gain = (1.0 - math.exp(-period / config.time_constant)) if config.time_constant else 1.0
        self._max_step = config.rate_limit * period if config.rate_limit else math.inf
        self.reset()

    def reset(self) -> None:
        self.position = 0.0

    def advance(self, command: float) -> float:
        """Move one control period towards `command` [m]; return the position held next [m]."""
        limit = self.config.range_limit
        target = min(max(command, -limit), limit) if limit else command
        if self._gain == 1.0 and self._max_step == math.inf:
            self.position = target  # no dynamics: exactly the (clipped) command
            return target
        move = self._gain * (target - self.position)
        self.position += min(max(move, -self._max_step), self._max_step)
        return self.position


class BatchActuator:
    """`Actuator` for N pendulums at once, each with its own ActuatorConfig (or one for all):
    the same steps in the same arithmetic, on arrays of shape (N,)."""

    def __init__(self, configs: ActuatorConfig | Sequence[ActuatorConfig], size: int,
                 period: float) -> None:
        configs = [configs] * size if isinstance(configs, ActuatorConfig) else list(configs)
        if len(configs) != size:
            raise ValueError(f"need {size} actuator configs, got {len(configs)}")
        self.size = size
        singles = [Actuator(config, period) for config in configs]
        limits = np.array([config.range_limit for config in configs])
        #: |delta_l| reachable per pendulum [m] (inf where unlimited)
        self.range_limit = np.where(limits > 0.0, limits, np.inf)
        self._gain = np.array([single._gain for single in singles])
        self._max_step = np.array([single._max_step for single in singles])
        #: pendulums whose actuator has no dynamics: the position is exactly the clipped command
        self._ideal = (self._gain == 1.0) & (self._max_step == math.inf)
        self._all_ideal = bool(self._ideal.all())
        self.reset()

    def reset(self) -> None:
        self.position = np.zeros(self.size)

    def advance(self, command: np.ndarray) -> np.ndarray:
        """Move one control period towards `command` [m]; return the positions held next [m]."""
        target = np.clip(command, -self.range_limit, self.range_limit)
        if self._all_ideal:
            self.position = target
            return target
        move = np.clip(self._gain * (target - self.position), -self._max_step, self._max_step)
        self.position = np.where(self._ideal, target, self.position + move)
        return self.position

    def saturated(self, command: np.ndarray) -> np.ndarray:
        """Return which pendulums' `command` [m] lies beyond their actuator's range."""
        return np.abs(command) > self.range_limit
