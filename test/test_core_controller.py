"""The AFSMC core: the fuzzy partition, the law's algebra, the sliding condition, validation."""

from __future__ import annotations

import math
import struct
from bisect import bisect_right

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from afsmc_controller.fuzzy import FuzzyPartition, clip_scalar
from afsmc_controller.law import (
    AfsmcConfig,
    AfsmcController,
    BatchAfsmcController,
    ControlOutput,
    sliding_surface,
)
from pendulum_sim.model import Disturbance, PendulumParameters, drift
from pendulum_sim.plant import BatchPendulumPlant, PendulumPlant, PlantConfig
from upo_planner.reference import GenericOrbit

CENTRES = AfsmcConfig().centres


@given(st.floats(allow_nan=False, allow_infinity=False, min_value=-1e300, max_value=1e300))
def test_memberships_are_a_partition_of_unity_for_any_s(s):
    psi = FuzzyPartition(CENTRES).memberships(s)
    assert len(psi) == len(CENTRES)
    assert all(0.0 <= value <= 1.0 for value in psi)
    assert sum(psi) == pytest.approx(1.0, abs=1e-12)
    assert sum(value > 0.0 for value in psi) <= 2  # neighbouring sets only



_SPECIAL = [math.nan, math.inf, -math.inf, 0.0, -0.0, 1.0, -1.0, 2.5, -2.5, 1e-300, -1e300]


@given(st.floats(allow_nan=True), st.sampled_from(_SPECIAL + [0.5]), st.sampled_from(_SPECIAL + [3.0]))
def test_scalar_projection_is_min_of_max_bit_for_bit(x, low, high):
    """clip_scalar gives min(max(x, low), high) for every float, NaN and signed zeros included,
    so that the law's projections and limits give the values (and bags) they gave before."""
    for value in (x, *_SPECIAL):
        expected = min(max(value, low), high)
        assert struct.pack("<d", clip_scalar(value, low, high)) == struct.pack("<d", expected)


@given(st.floats(allow_nan=True))
def test_bracket_is_the_clipped_bisection(s):
    """FuzzyPartition.bracket is r = min(max(bisect_right(c, s) - 1, 0), N - 2) and the clipped
    weight of s between c_r and c_r+1, bit for bit, inside the centres and beyond them."""
    partition = FuzzyPartition(CENTRES)
    for value in (s, *_SPECIAL, *CENTRES):
        r = min(max(bisect_right(CENTRES, value) - 1, 0), len(CENTRES) - 2)
        w = min(max((value - CENTRES[r]) / (CENTRES[r + 1] - CENTRES[r]), 0.0), 1.0)
        got_r, got_w = partition.bracket(value)
        assert got_r == r and struct.pack("<d", got_w) == struct.pack("<d", w)

def test_memberships_shape_triangles_inside_trapezoids_at_the_shoulders():
    partition = FuzzyPartition(CENTRES)
    for r, centre in enumerate(CENTRES):
        assert partition.memberships(centre)[r] == 1.0
    assert partition.memberships(-1e6)[0] == 1.0 and partition.memberships(1e6)[-1] == 1.0
    # half-way between two centres both neighbours fire at 1/2
    middle = 0.5 * (CENTRES[2] + CENTRES[3])
    assert partition.memberships(middle)[2:4] == pytest.approx([0.5, 0.5])
    s = np.linspace(-50.0, 50.0, 2001)
    batch = partition.memberships_batch(s)
    np.testing.assert_allclose(batch.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_array_equal(batch, [partition.memberships(x) for x in s])


@pytest.mark.parametrize("centres, message", [
    ([0.0, 0.0, 1.0], "strictly increasing"),
    ([1.0, 0.0], "strictly increasing"),
    ([0.0], "at least 2"),
    ([0.0, math.nan], "finite"),
])
def test_bad_centres_are_refused(centres, message):
    with pytest.raises(ValueError, match=message):
        AfsmcConfig(centres=tuple(centres))


@pytest.mark.parametrize("name, value, message", [
    ("surface_slope", 0.0, "surface_slope must be > 0"),
    ("reaching_rate", -0.5, "reaching_rate must be > 0"),
    ("boundary_layer", 0.0, "boundary_layer must be > 0"),
    ("gain_margin", 0.9, "gain_margin must be >= 1"),
    ("adaptation_rate", math.nan, "adaptation_rate must be finite"),
    ("control_period", -1e-3, "control_period must be > 0"),
    ("projection_bound", 0.0, "projection_bound must be > 0"),
])
def test_invalid_controller_parameters_are_refused(name, value, message):
    with pytest.raises(ValueError, match=message):
        AfsmcConfig(**{name: value})
    with pytest.raises(ValueError, match="unknown controller parameter"):
        AfsmcConfig.from_mapping({"lambda": 10.0})


def test_non_finite_measurement_is_rejected_and_the_last_command_held():
    controller = AfsmcController()
    first = controller.step(0.0, 0.1, 0.0, 0.0, 0.0, 0.0)
    before = list(controller.adaptive_vector)
    for bad in (math.nan, math.inf, -math.inf):
        out = controller.step(0.001, 0.1, bad, 0.0, 0.0, 0.0)
        assert not out.accepted and out.delta_l == first.delta_l
    assert controller.adaptive_vector == before and controller.rejected == 3
    assert controller.step(0.002, 0.1, 0.0, 0.0, 0.0, 0.0).accepted


finite = st.floats(allow_nan=False, allow_infinity=False)
anything = st.one_of(st.floats(), st.just(None), st.integers(-10**30, 10**30))


@given(st.lists(st.tuples(finite, anything, anything, anything, anything, anything), min_size=1,
                max_size=20))
def test_no_input_escapes_as_an_exception_or_an_output_out_of_limits(steps):
    config = AfsmcConfig(output_limit=0.05, output_rate_limit=2.0)
    controller = AfsmcController(config)
    previous = 0.0
    for t, phi, phi_dot, *ref in steps:
        out = controller.step(t, phi, phi_dot, *ref)
        assert math.isfinite(out.delta_l) and abs(out.delta_l) <= config.output_limit
        assert abs(out.delta_l - previous) <= config.output_rate_limit * config.control_period + 1e-15
        assert all(abs(p) <= config.projection_bound for p in controller.adaptive_vector)
        previous = out.delta_l


def test_output_limits_freeze_the_adaptation():
    config = AfsmcConfig(output_limit=0.01, output_rate_limit=1.0)
    controller = AfsmcController(config)
    outputs = [controller.step(k * 1e-3, 1.0, 0.0, 0.0, 0.0, 0.0) for k in range(100)]
    # the law asks for -0.13 m; the rate limit ramps the command by 1 mm per step, then the
    # range limit holds it
    assert outputs[0].delta_l_raw < -0.1
    assert outputs[0].delta_l == pytest.approx(-1e-3) and outputs[5].delta_l == pytest.approx(-6e-3)
    assert all(out.delta_l == -0.01 for out in outputs[10:]) and all(out.limited for out in outputs)
    assert all(p == 0.0 for p in controller.adaptive_vector)  # anti-windup: nothing integrated


def test_law_matches_equations_3_and_4():
    config = AfsmcConfig(gain_margin=1.5)
    controller = AfsmcController(config)
    t, phi, phi_dot, ref = 0.3, 0.4, -1.2, (0.35, -1.0, 2.0)
    out = controller.step(t, phi, phi_dot, *ref)
    h = PendulumParameters().input_gain
    e, e_dot = phi - ref[0], phi_dot - ref[1]
    s = sliding_surface(e, e_dot, config.surface_slope)
    assert s == pytest.approx(e_dot + 10.0 * e)
    u_hat = (-out.f_hat - out.p_hat + ref[2] - 10.0 * e_dot) / h
    gain = 1.5 / h * (0.5 + abs(out.p_hat) + config.disturbance_bound + config.uncertainty_bound) \
        + 0.5 * abs(u_hat)
    sat = max(-1.0, min(1.0, s / config.boundary_layer))
    assert out.u_hat == pytest.approx(u_hat, rel=1e-12)
    assert out.gain == pytest.approx(gain, rel=1e-12)
    assert out.u == pytest.approx(u_hat - gain * sat, rel=1e-12)
    assert out.delta_l == -out.u
    # adaptation: dP/dt = gamma s Psi(s), one explicit step of one control period
    psi = controller.partition.memberships(s)
    assert out.adaptive_vector == pytest.approx([1.0 * s * 1e-3 * w for w in psi])
    # every field filled (the output is built from all of them in order), the nominal drift is f
    assert type(out) is ControlOutput and out == ControlOutput(*out)
    assert out.f_hat == drift(phi, phi_dot, t, PendulumParameters().coefficients())
    assert (out.phi_dot, out.limited, out.accepted) == (phi_dot, False, True)


def test_projection_bounds_the_adaptive_vector():
    controller = AfsmcController(AfsmcConfig(projection_bound=0.5, adaptation_rate=100.0))
    for k in range(2000):
        controller.step(k * 1e-3, 0.5, 0.0, 0.0, 0.0, 0.0)  # a constant error: s = 5 forever
    assert max(abs(p) for p in controller.adaptive_vector) == 0.5


def test_fuzzy_off_is_plain_smc():
    controller = AfsmcController(AfsmcConfig(fuzzy_enabled=False))
    for k in range(100):
        out = controller.step(k * 1e-3, 0.5, 0.0, 0.0, 0.0, 0.0)
    assert out.p_hat == 0.0 and all(p == 0.0 for p in out.adaptive_vector)


def test_sliding_condition_holds_outside_the_boundary_layer():
    """Exact model, no disturbance: 1/2 d(s^2)/dt <= -eta |s| wherever |s| > boundary layer.

    d(s^2)/dt is measured from the sampled closed loop, over each control period, so the test
    checks the law together with the zero-order hold and the integrator.
    """
    config = AfsmcConfig()
    nominal = PendulumParameters()
    plant = PendulumPlant(PlantConfig(nominal, Disturbance(), (1.5, -6.0)))
    controller = AfsmcController(config, nominal)
    reference = GenericOrbit()
    period = config.control_period
    s_values = []
    for _ in range(1500):
        t, phi, phi_dot = plant.state
        out = controller.step(t, phi, phi_dot, *reference.sample(t))
        plant.set_command(out.delta_l)
        plant.update()
        s_values.append(out.s)
    s = np.array(s_values)
    outside = np.abs(s[:-1]) > config.boundary_layer
    assert outside.sum() > 100  # the run starts far from the surface
    half_ds2 = 0.5 * (s[1:] ** 2 - s[:-1] ** 2) / period
    assert np.all(half_ds2[outside] <= -config.reaching_rate * np.abs(s[:-1][outside]))
    assert np.max(np.abs(s[-500:])) < config.boundary_layer  # reached the layer, stays in


def test_batch_controller_agrees_with_scalar_controller():
    rng = np.random.default_rng(3)
    n = 8
    params = [PendulumParameters.from_mapping(scale={"zeta": z, "m": m})
              for z, m in rng.uniform(0.8, 1.3, size=(n, 2))]
    states = rng.uniform(-1.0, 1.0, size=(n, 2))
    reference = GenericOrbit()
    batch_plant = BatchPendulumPlant(params, states)
    batch_controller = BatchAfsmcController(n)
    plants = [PendulumPlant(PlantConfig(p, Disturbance(), tuple(x))) for p, x in zip(params, states)]
    controllers = [AfsmcController() for _ in range(n)]
    for _ in range(2000):
        t = batch_plant.time
        ref = reference.sample(t)
        out = batch_controller.step(t, batch_plant.phi, batch_plant.phi_dot, *ref)
        batch_plant.set_command(out["delta_l"])
        batch_plant.update()
        for plant, controller in zip(plants, controllers):
            plant.set_command(controller.step(t, plant.phi, plant.phi_dot, *ref).delta_l)
            plant.update()
    assert np.max(np.abs(batch_plant.phi - [p.phi for p in plants])) <= 1e-12
    np.testing.assert_allclose(batch_controller.adaptive_vector,
                               [c.adaptive_vector for c in controllers], rtol=0, atol=1e-12)
