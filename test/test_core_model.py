"""The plant core: Eq. (1), its validation, RK4 convergence and the scalar/batch agreement."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pendulum_sim.integrator import integrate_batch, integrate_scalar, rk4_step
from pendulum_sim.model import (
    ARRAY_MATH,
    SCALAR_MATH,
    Disturbance,
    ModelCoefficients,
    PendulumParameters,
    drift,
    drift_function,
    sgn,
)
from pendulum_sim.plant import BatchPendulumPlant, PendulumPlant, PlantConfig, Timing


def test_sgn_of_zero_is_zero_on_both_paths():
    assert sgn(0.0) == 0.0 and sgn(-0.0) == 0.0
    assert sgn(3.0) == 1.0 and sgn(-1e-300) == -1.0
    assert math.isnan(sgn(math.nan))
    np.testing.assert_array_equal(ARRAY_MATH.sign(np.array([0.0, -0.0, 2.0, -2.0])), [0, 0, 1, -1])


def test_drift_at_rest_is_the_forcing_alone():
    p = PendulumParameters()
    c = p.coefficients()
    # at phi = phi_dot = 0 only the motor term acts, and it vanishes at t = 0 (sqrt((a-b)^2) = a-b)
    assert drift(0.0, 0.0, 0.0, c) == pytest.approx(0.0, abs=1e-12)
    t = math.pi / p.omega  # motor half a turn on: elongation 2b
    assert drift(0.0, 0.0, t, c) / c.input_gain == pytest.approx(2 * p.b, rel=1e-12)
    assert drift(0.0, 0.0, t, c) == pytest.approx(p.input_gain * 2 * p.b, rel=1e-12)
    assert p.input_gain == pytest.approx(341.08, rel=1e-4)


@pytest.mark.parametrize("name", ["m", "I", "k", "a", "b", "d", "D", "g"])
def test_non_positive_physical_parameters_are_refused(name):
    for bad in (0.0, -1.0):
        with pytest.raises(ValueError, match=f"{name} must be > 0"):
            PendulumParameters(**{name: bad})


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_parameters_are_refused(bad):
    with pytest.raises(ValueError, match="zeta must be finite"):
        PendulumParameters(zeta=bad)
    with pytest.raises(ValueError, match="bias must be finite"):
        Disturbance(bias=bad)


def test_unknown_parameter_names_and_bad_timing_are_refused():
    with pytest.raises(ValueError, match="unknown pendulum parameter"):
        PendulumParameters.from_mapping({"mass": 1.0})
    with pytest.raises(ValueError, match="mu must be >= 0"):
        PendulumParameters.from_mapping(scale={"mu": -1.0})
    with pytest.raises(ValueError, match="control_period must be > 0"):
        Timing(control_period=-1e-3)
    with pytest.raises(ValueError, match="substeps"):
        Timing(substeps=0)
    with pytest.raises(ValueError, match="initial phi"):
        PlantConfig(initial_state=(math.nan, 0.0))
    with pytest.raises(ValueError, match="delta_l"):
        PendulumPlant().set_command(math.inf)


def _smooth_coefficients():
    # dry friction off: the right-hand side is smooth, so RK4 must show its order 4
    return PendulumParameters(mu=0.0).coefficients(), Disturbance(0.3, 0.8, 2.0, 0.1).terms()


def _endpoint(dt: float, duration: float = 1.0) -> tuple[float, float]:
    c, p = _smooth_coefficients()
    steps = int(round(duration / dt))
    return integrate_scalar(0.3, -1.0, 0.0, dt, steps, 0.01, c, p)


def test_rk4_converges_with_order_four_on_a_smooth_case():
    exact = np.array(_endpoint(1e-5))
    errors = [np.max(np.abs(np.array(_endpoint(dt)) - exact)) for dt in (4e-3, 2e-3, 1e-3)]
    orders = [math.log2(errors[i] / errors[i + 1]) for i in range(2)]
    assert all(3.7 < order < 4.3 for order in orders), (errors, orders)


def test_step_index_sets_time_without_drift():
    timing = Timing(control_period=1e-3)
    assert timing.time(123_456_789) == 123_456.789
    assert timing.stamp_ns(3) == 3_000_000


def test_batch_path_agrees_with_scalar_path():
    rng = np.random.default_rng(7)
    n = 16
    params = [PendulumParameters.from_mapping(scale={"zeta": s1, "mu": s2, "m": s3, "omega": s4})
              for s1, s2, s3, s4 in rng.uniform(0.8, 1.2, size=(n, 4))]
    disturbances = [Disturbance(*row) for row in rng.uniform(0.0, 2.0, size=(n, 4))]
    states = rng.uniform(-3.0, 3.0, size=(n, 2))
    commands = rng.uniform(-0.05, 0.05, size=n)
    timing = Timing(control_period=1e-3, substeps=10)
    batch = BatchPendulumPlant(params, states, disturbances, timing)
    scalars = [PendulumPlant(PlantConfig(p, d, tuple(s), timing))
               for p, d, s in zip(params, disturbances, states)]
    for step in range(1000):
        batch.set_command(commands * math.cos(step * 1e-2))
        for i, plant in enumerate(scalars):
            plant.set_command(float(batch.delta_l[i]))
            plant.update()
        batch.update()
    phi = np.array([p.phi for p in scalars])
    phi_dot = np.array([p.phi_dot for p in scalars])
    assert np.max(np.abs(batch.phi - phi)) <= 1e-12
    assert np.max(np.abs(batch.phi_dot - phi_dot)) <= 1e-12
    assert batch.time == scalars[0].time == 1.0


def test_batch_coefficients_stack_per_trajectory():
    stacked = ModelCoefficients.stack([PendulumParameters(), PendulumParameters(k=4.94)])
    assert stacked.input_gain.shape == (2,)
    assert stacked.input_gain[1] == pytest.approx(2 * stacked.input_gain[0])
    c = stacked
    out = integrate_batch(np.zeros(2), np.zeros(2), 0.0, 1e-4, 10, np.zeros(2), c,
                          Disturbance.stack([Disturbance(), Disturbance()]))
    assert out[0].shape == (2,)


def test_integrator_evaluates_drift_plus_input_plus_disturbance():
    """One RK4 step built by hand from model.drift and disturbance_value equals the integrator's."""
    from pendulum_sim.model import disturbance_value

    c = PendulumParameters().coefficients()
    p = Disturbance(0.7, 0.4, 3.0, 0.2).terms()
    u, dt, t = 0.02, 1e-4, 0.37

    def rhs(t, x, v):
        return v, drift(x, v, t, c) + c.input_gain * u + disturbance_value(t, p)

    x, v = 0.4, 1.3
    k1 = rhs(t, x, v)
    k2 = rhs(t + dt / 2, x + dt / 2 * k1[0], v + dt / 2 * k1[1])
    k3 = rhs(t + dt / 2, x + dt / 2 * k2[0], v + dt / 2 * k2[1])
    k4 = rhs(t + dt, x + dt * k3[0], v + dt * k3[1])
    expected = (x + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]),
                v + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1]))
    assert integrate_scalar(x, v, t, dt, 1, u, c, p) == pytest.approx(expected, rel=1e-14, abs=1e-14)


def _written_out_rk4(phi, phi_dot, t0, dt, substeps, u, c, p_terms):
    """RK4 of Eq. (1) with u and p(t), every stage written out for floats (the arithmetic the
    plant ran when its scalar path was written out this way): the reference the integrator must
    give bit for bit."""
    h, damping, stiffness, friction, gravity, a2_plus_b2, two_ab, a_minus_b, omega = c
    bias, amplitude, frequency, phase = p_terms
    sin, cos, sqrt = math.sin, math.cos, math.sqrt
    held = h * u + bias
    half = 0.5 * dt
    sixth = dt / 6.0
    for i in range(substeps):
        t = t0 + i * dt
        tm = t + half
        te = t + dt
        # the terms of Eq. (1) that depend on time alone: forcing and disturbance at t, tm, te
        forcing_t = h * (sqrt(a2_plus_b2 - two_ab * cos(omega * t)) - a_minus_b)
        forcing_m = h * (sqrt(a2_plus_b2 - two_ab * cos(omega * tm)) - a_minus_b)
        forcing_e = h * (sqrt(a2_plus_b2 - two_ab * cos(omega * te)) - a_minus_b)
        push_t = amplitude * sin(frequency * t + phase)
        push_m = amplitude * sin(frequency * tm + phase)
        push_e = amplitude * sin(frequency * te + phase)
        v = phi_dot
        k1x = v
        k1v = (forcing_t - damping * v - stiffness * phi
               - friction * (1.0 if v > 0.0 else (-1.0 if v < 0.0 else v * 0.0))
               - gravity * sin(phi) + held + push_t)
        x = phi + half * k1x
        v = k2x = phi_dot + half * k1v
        k2v = (forcing_m - damping * v - stiffness * x
               - friction * (1.0 if v > 0.0 else (-1.0 if v < 0.0 else v * 0.0))
               - gravity * sin(x) + held + push_m)
        x = phi + half * k2x
        v = k3x = phi_dot + half * k2v
        k3v = (forcing_m - damping * v - stiffness * x
               - friction * (1.0 if v > 0.0 else (-1.0 if v < 0.0 else v * 0.0))
               - gravity * sin(x) + held + push_m)
        x = phi + dt * k3x
        v = k4x = phi_dot + dt * k3v
        k4v = (forcing_e - damping * v - stiffness * x
               - friction * (1.0 if v > 0.0 else (-1.0 if v < 0.0 else v * 0.0))
               - gravity * sin(x) + held + push_e)
        phi = phi + sixth * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
        phi_dot = phi_dot + sixth * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
    return phi, phi_dot


def test_scalar_integrator_gives_the_written_out_rk4_bit_for_bit():
    """integrate_scalar (rk4_step over model.drift_function) gives the floats of RK4 written out
    stage by stage, on states of either sign of phi_dot, zero and beyond the orbit: runs, bags
    and figures made before stay what they were."""
    rng = np.random.default_rng(3)
    c = PendulumParameters.from_mapping(scale={"zeta": 1.3, "mu": 1.3}).coefficients()
    terms = (2.0, 0.5, 0.5, 0.1)
    for phi, phi_dot, t0, u in [(0.0, 0.0, 0.0, 0.0), (0.1, -0.0, 1.0, 0.01),
                                *rng.normal(scale=(3.0, 15.0, 50.0, 0.02), size=(200, 4)).tolist()]:
        t0 = abs(t0)
        shared = integrate_scalar(phi, phi_dot, t0, 1e-4, 10, u, c, terms)
        written_out = _written_out_rk4(phi, phi_dot, t0, 1e-4, 10, u, c, terms)
        assert np.array(shared).tobytes() == np.array(written_out).tobytes()



def test_rk4_loop_and_plant_give_the_floats_of_rk4_step_bit_for_bit():
    """integrate_scalar, integrate_batch (rk4_steps) and PendulumPlant.update (rk4_steps over
    drift_with_held_input) give the floats of rk4_step iterated over drift_function, the stage
    function the UPO section's tangent map uses: one arithmetic on every path."""
    rng = np.random.default_rng(5)
    parameters = PendulumParameters.from_mapping(scale={"zeta": 1.3, "mu": 1.3, "m": 1.02})
    c = parameters.coefficients()
    terms = (2.0, 0.5, 0.5, 0.1)
    states = [(0.0, 0.0, 0.0, 0.0), (0.1, -0.0, 1.0, 0.01),
              *rng.normal(scale=(3.0, 15.0, 50.0, 0.02), size=(100, 4)).tolist()]
    dt, substeps = 1e-4, 10
    for phi, phi_dot, t0, u in states:
        t0 = abs(t0)
        acceleration = drift_function(c, SCALAR_MATH, c.input_gain * u, terms)
        x, v = phi, phi_dot
        for i in range(substeps):
            x, v, _, _, _ = rk4_step(x, v, t0 + i * dt, dt, acceleration)
        assert np.array(integrate_scalar(phi, phi_dot, t0, dt, substeps, u, c, terms)).tobytes() \
            == np.array((x, v)).tobytes()
    phi, phi_dot, t0, u = (np.array(column) for column in zip(*states))
    acceleration = drift_function(c, ARRAY_MATH, c.input_gain * u, terms)
    x, v = phi, phi_dot
    for i in range(substeps):
        x, v, _, _, _ = rk4_step(x, v, 2.5 + i * dt, dt, acceleration)
    batch = integrate_batch(phi, phi_dot, 2.5, dt, substeps, u, c, terms)
    assert batch[0].tobytes() == x.tobytes() and batch[1].tobytes() == v.tobytes()

    plant = PendulumPlant(PlantConfig(parameters, Disturbance(*terms), (0.3, -1.0)))
    phi, phi_dot = 0.3, -1.0
    for step, delta_l in enumerate(rng.normal(scale=0.02, size=50)):
        plant.set_command(float(delta_l))
        t, plant_phi, plant_phi_dot = plant.update()
        phi, phi_dot = integrate_scalar(phi, phi_dot, plant.config.timing.time(step),
                                        plant.config.timing.integration_step, substeps,
                                        -float(delta_l), c, terms)
        assert (t, plant_phi, plant_phi_dot) == plant.state
        assert np.array((plant_phi, plant_phi_dot)).tobytes() == np.array((phi, phi_dot)).tobytes()

# --- parameters declared once --------------------------------------------------------------------

def _declared_configs():
    from afsmc_controller.law import AfsmcConfig
    from pendulum_sim.instruments import ActuatorConfig, SensorConfig
    return (PendulumParameters, Disturbance, Timing, SensorConfig, ActuatorConfig, AfsmcConfig)


def test_declared_bounds_are_the_ones_the_core_refuses():
    """Every number a config declares is refused just beyond its declared bound (the bound itself
    too when it is strict) and taken at the bound otherwise, so that the node's ranges, the params
    files and docs/nodes.md, all made from the declarations, say what the core checks."""
    from afsmc_common.parameters import declared_fields
    checked = 0
    for cls in _declared_configs():
        for name, default, declared in declared_fields(cls):
            if isinstance(default, (bool, tuple, str)):
                continue
            step = 1 if isinstance(default, int) else 1e-9
            if declared.minimum is not None:
                refused = declared.minimum if declared.above else declared.minimum - step
                with pytest.raises(ValueError, match=name):
                    cls(**{name: type(default)(refused)})
                if not declared.above:
                    assert getattr(cls(**{name: type(default)(declared.minimum)}), name) == declared.minimum
                checked += 1
            if declared.maximum is not None:
                with pytest.raises(ValueError, match=name):
                    cls(**{name: type(default)(declared.maximum * (1 + step) + step)})
                checked += 1
    assert checked >= 40


def test_strict_bounds_are_stated_in_the_table_and_checked_with_the_texts_users_see():
    from afsmc_common.parameters import specs_of
    from afsmc_controller.law import AfsmcConfig
    specs = {spec.name: spec for spec in specs_of(AfsmcConfig)}
    assert specs["surface_slope"].description.endswith("(> 0)")
    assert specs["surface_slope"].constraints == "> 0"
    assert specs["gain_margin"].minimum == 1.0 and "(>" not in specs["gain_margin"].description
    assert "1000 rad/s" in specs["centres"].description  # validate_centres' bound
    with pytest.raises(ValueError,
                       match="^controller parameter surface_slope must be <= 10000.0, got 20000.0$"):
        AfsmcConfig(surface_slope=2e4)
    with pytest.raises(TypeError, match="pendulum parameter m must be a number"):
        PendulumParameters(m="heavy")


@pytest.mark.parametrize("name", ["generic_orbit", "rig_rehearsal", "upo_period1", "free"])
def test_parameter_values_of_a_scenario_give_its_configs_back(name):
    """plant_parameters, controller_parameters and reference_parameters are the inverses of the
    nodes' readers, and every value they give is one the node's table declares."""
    from afsmc_controller import node_parameters as controller
    from pendulum_experiment.scenario import load_scenario
    from pendulum_sim import node_parameters as plant
    from upo_planner import node_parameters as reference

    scenario = load_scenario(name)
    plant_values = plant.plant_parameters(scenario.plant)
    assert plant.plant_config_from(plant_values) == scenario.plant
    assert set(plant_values) <= {spec.name for spec in plant.PARAMETERS}
    gains = controller.controller_parameters(scenario.controller, scenario.nominal)
    assert controller.config_from(gains) == scenario.controller
    assert PendulumParameters.from_mapping({k[len("nominal."):]: v for k, v in gains.items()
                                            if k.startswith("nominal.")}) == scenario.nominal
    assert set(gains) <= {spec.name for spec in controller.PARAMETERS}
    if scenario.reference is not None:
        values = reference.reference_parameters(scenario.spec["reference"])
        defaults = {spec.name: spec.default for spec in reference.PARAMETERS}
        kind = values["reference_type"]
        options = reference.reference_options(kind, {**defaults, **values})
        assert {"type": kind, **options} == scenario.spec["reference"]
