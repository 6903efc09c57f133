"""The rig's sensor and actuator models, and the rate observer on encoder data."""

from __future__ import annotations

import math

import numpy as np
import pytest

from afsmc_controller.estimation import VelocityObserver
from pendulum_sim.instruments import Actuator, ActuatorConfig, Sensor, SensorConfig
from pendulum_sim.model import PendulumParameters
from pendulum_sim.plant import PendulumPlant, PlantConfig


def test_ideal_sensor_and_actuator_are_transparent():
    sensor = Sensor(SensorConfig())
    assert sensor.sample(3, 0.123456789, -4.5) == (3, 0.123456789, -4.5)
    actuator = Actuator(ActuatorConfig(), 1e-3)
    assert [actuator.advance(c) for c in (0.1, -0.3, 0.3)] == [0.1, -0.3, 0.3]


def test_encoder_quantises_to_whole_counts_and_delay_shifts_whole_periods():
    sensor = Sensor(SensorConfig(counts_per_revolution=1440, delay_periods=2, angle_only=True))
    quantum = 2 * math.pi / 1440
    out = [sensor.sample(k, 0.01 * k, 1.0) for k in range(5)]
    assert out[:2] == [None, None]
    for k, measured in enumerate(out[2:], start=2):
        assert measured.step == k - 2 and measured.phi_dot is None
        counts = measured.phi / quantum
        assert counts == pytest.approx(round(counts), abs=1e-9)
        assert abs(measured.phi - 0.01 * (k - 2)) <= quantum / 2 + 1e-15


def test_noise_is_seeded():
    config = SensorConfig(angle_noise=1e-3, rate_noise=1e-2, seed=42)
    a = [Sensor(config).sample(k, 0.0, 0.0) for k in range(3)]
    b = [Sensor(config).sample(k, 0.0, 0.0) for k in range(3)]
    assert a == b and a[0].phi != 0.0


def test_actuator_saturates_in_range_and_rate_and_lags():
    actuator = Actuator(ActuatorConfig(range_limit=0.02, rate_limit=1.0, time_constant=0.01), 1e-3)
    positions = [actuator.advance(0.5) for _ in range(200)]
    steps = np.diff([0.0] + positions)
    assert np.all(steps <= 1e-3 + 1e-15)  # 1 m/s for 1 ms
    assert max(positions) <= 0.02 and positions[-1] == pytest.approx(0.02, abs=1e-6)
    lagging = Actuator(ActuatorConfig(time_constant=0.01), 1e-3)
    assert lagging.advance(1.0) == pytest.approx(1 - math.exp(-0.1))


@pytest.mark.parametrize("bad", [{"counts_per_revolution": -1}, {"angle_noise": math.nan},
                                 {"delay_periods": 0.5}, {"angle_only": "yes"}])
def test_bad_sensor_settings_are_refused(bad):
    with pytest.raises(ValueError, match="sensor"):
        SensorConfig(**bad)
    with pytest.raises(ValueError, match="unknown sensor setting"):
        SensorConfig.from_mapping({"resolution": 1})


def test_observer_recovers_the_rate_from_a_1440_count_encoder():
    """Free pendulum, angle quantised to 1440 counts per revolution, rate from the observer."""
    nominal = PendulumParameters()
    plant = PendulumPlant(PlantConfig(nominal, initial_state=(0.5, 0.0),
                                      sensor=SensorConfig(counts_per_revolution=1440, angle_only=True)))
    observer = VelocityObserver(100.0, 1e-3, nominal.coefficients())
    kinematic = VelocityObserver(100.0, 1e-3, None)
    errors, kinematic_errors, naive_errors, rates = [], [], [], []
    previous = None
    for k in range(5000):
        measured = plant.measure()
        t = plant.time
        rate = observer.update(t, measured.phi, 0.0)[1]
        kinematic_rate = kinematic.update(t, measured.phi, 0.0)[1]
        if k > 500:
            errors.append(rate - plant.phi_dot)
            rates.append(plant.phi_dot)
            kinematic_errors.append(kinematic_rate - plant.phi_dot)
            naive_errors.append((measured.phi - previous) / 1e-3 - plant.phi_dot)
        previous = measured.phi
        plant.update()
    rms = float(np.sqrt(np.mean(np.square(errors))))
    assert np.ptp(rates) > 5.0  # the pendulum really swings
    assert rms < 0.1, rms  # rad/s
    assert rms < 0.1 * float(np.sqrt(np.mean(np.square(naive_errors))))  # beats a difference
    assert rms < float(np.sqrt(np.mean(np.square(kinematic_errors))))  # the model helps
