"""UPO references: phase-locked to the forcing, derivatives consistent with each other and with
Eq. (1), and switching that keeps phi_d, phi_dot_d (and phi_ddot_d) continuous (no ROS)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pendulum_experiment.scenario import load_scenario
from pendulum_sim.model import drift
from upo_planner.catalog import load_catalog
from upo_planner.reference import GenericOrbit, OrbitReference, reference_from_spec
from upo_planner.upo_reference import SwitchingReference, UpoReference, smoothstep


@pytest.fixture(scope="module")
def catalog():
    return load_catalog("upo_catalog")


def test_reference_at_the_section_times_is_the_section_points(catalog):
    """At t_s + k T the streamed reference is the orbit's k-th section point (mod p), for every
    orbit and every shift, over many revolutions."""
    section = catalog.section
    for orbit in catalog.orbits:
        for shift in range(orbit.period):
            reference = UpoReference(catalog, orbit.id, shift=shift)
            assert isinstance(reference, OrbitReference)
            for k in (0, 1, 2, 3, 7, 40, 401):
                t = section.section_time + k * section.forcing_period
                expected = orbit.section_points[(k + shift) % orbit.period]
                sample = reference.sample(t)
                assert sample.phi == pytest.approx(expected[0], abs=1e-9), (orbit.id, shift, k)
                assert sample.phi_dot == pytest.approx(expected[1], abs=1e-9), (orbit.id, shift, k)


def test_phi_ddot_d_is_eq1_along_the_orbit_and_the_derivative_of_phi_dot_d(catalog):
    reference = UpoReference(catalog, "P2a")
    c = catalog.parameters.coefficients()
    h = 1e-6
    for t in np.linspace(0.0, 2 * reference.duration, 97)[1:]:
        here, before, after = reference.sample(t), reference.sample(t - h), reference.sample(t + h)
        assert (after.phi - before.phi) / (2 * h) == pytest.approx(here.phi_dot, abs=1e-5)
        assert (after.phi_dot - before.phi_dot) / (2 * h) == pytest.approx(here.phi_ddot, abs=1e-3)
        if abs(here.phi_dot) > 0.05:  # away from the friction jump at phi_dot = 0
            assert here.phi_ddot == pytest.approx(drift(here.phi, here.phi_dot, t, c), abs=2e-3)


def test_reference_between_samples_follows_the_dense_orbit(catalog):
    """The quintic Hermite interpolant of the catalog's samples against the orbit integrated at
    every RK4 step."""
    orbit = catalog.orbit("P1a")
    reference = UpoReference(catalog, "P1a")
    dense = catalog.section.flow_samples(orbit.section_point, 1, 1)
    times = catalog.section.section_time + np.arange(dense.shape[0]) * catalog.section.step
    streamed = np.array([reference.sample(t)[:2] for t in times])
    error = np.abs(streamed - dense).max(axis=0)
    assert error[0] < 1e-5 and error[1] < 1e-3


def test_switching_keeps_phi_d_and_phi_dot_d_continuous(catalog):
    schedule = [{"at": 0.0, "reference": GenericOrbit()},
                {"at": 3.0, "reference": UpoReference(catalog, "P1a")},
                {"at": 5.0, "reference": UpoReference(catalog, "P2a"), "transition": 1.5},
                {"at": 5.8, "reference": GenericOrbit(1.0, 0.5)}]  # a switch within a transition
    switching = SwitchingReference(schedule, transition=2.0)
    dt = 1e-5
    for edge in (3.0, 5.0, 5.8, 6.5, 7.8):  # switch times and ends of transitions
        t = edge + np.arange(-2000, 2001) * dt
        samples = np.array([switching.sample(v) for v in t])
        jumps = np.abs(np.diff(samples, axis=0)).max(axis=0)
        # bounded by the largest rate over one step: no jump, at the switch itself included
        rates = np.abs(samples[:, 1:]).max(axis=0)
        assert jumps[0] <= 1.01 * rates[0] * dt, edge
        assert jumps[1] <= 1.01 * rates[1] * dt, edge
    # the blend's derivatives are its exact derivatives
    h = 1e-6
    for v in (3.3, 4.0, 4.99, 5.2, 5.9, 6.5, 7.2):
        a, b, mid = switching.sample(v - h), switching.sample(v + h), switching.sample(v)
        assert (b.phi - a.phi) / (2 * h) == pytest.approx(mid.phi_dot, abs=1e-5)
        assert (b.phi_dot - a.phi_dot) / (2 * h) == pytest.approx(mid.phi_ddot, abs=1e-3)
    # before a switch and after its transition, the references themselves
    p1, generic = UpoReference(catalog, "P1a"), GenericOrbit()
    assert switching.sample(2.5) == generic.sample(2.5)
    assert switching.sample(5.0) == p1.sample(5.0)
    assert switching.sample(8.0) == GenericOrbit(1.0, 0.5).sample(8.0)


def test_smoothstep_is_c2_at_both_ends():
    assert smoothstep(0.0) == (0.0, 0.0, 0.0) and smoothstep(1.0) == (1.0, 0.0, 0.0)
    for s in (1e-7, 1.0 - 1e-7):
        value, first, second = smoothstep(s)
        assert min(value, 1.0 - value) < 1e-18 and abs(first) < 1e-11 and abs(second) < 1e-4
    assert smoothstep(0.5) == (0.5, 1.875, 0.0)


def test_references_are_built_from_scenario_specs(catalog):
    reference = reference_from_spec({"type": "upo", "catalog": "upo_catalog", "orbit": "P2a"})
    assert isinstance(reference, UpoReference) and reference.orbit.period == 2
    switching = reference_from_spec({"type": "switching", "transition": 1.0, "schedule": [
        {"at": 0.0, "reference": {"type": "generic_orbit"}},
        {"at": 2.0, "reference": {"type": "upo", "orbit": "P1a"}}]})
    assert isinstance(switching, SwitchingReference)
    with pytest.raises(ValueError, match="times must not decrease"):
        reference_from_spec({"type": "switching", "schedule": [
            {"at": 2.0, "reference": {"type": "generic_orbit"}},
            {"at": 1.0, "reference": {"type": "generic_orbit"}}]})
    with pytest.raises(ValueError, match="shift"):
        reference_from_spec({"type": "upo", "orbit": "P1a", "shift": 1})


@pytest.mark.parametrize("name, orbit", [("upo_period1", "P1a"), ("upo_period2", "P2a")])
def test_upo_scenarios_start_on_their_orbit(name, orbit, catalog):
    scenario = load_scenario(name)
    assert isinstance(scenario.reference, UpoReference) and scenario.reference.orbit.id == orbit
    start = scenario.reference.sample(scenario.timing.t0)
    assert scenario.plant.initial_state == pytest.approx((start.phi, start.phi_dot), abs=1e-12)
    assert scenario.plant.parameters.omega == catalog.parameters.omega
    generic = load_scenario("generic_orbit")
    assert scenario.plant == type(scenario.plant)(generic.plant.parameters, generic.plant.disturbance,
                                                  scenario.plant.initial_state, generic.plant.timing)
    assert scenario.controller == generic.controller and scenario.nominal == generic.nominal


def test_orbit_switching_scenario_goes_generic_p1_p2():
    scenario = load_scenario("orbit_switching")
    kinds = [type(r).__name__ for r in scenario.reference.references]
    assert kinds == ["GenericOrbit", "UpoReference", "UpoReference"]
    assert [r.orbit.id for r in scenario.reference.references[1:]] == ["P1a", "P2a"]
    assert math.isfinite(scenario.reference.sample(11.0).phi_ddot)


def test_generic_orbit_is_the_closed_form_sample():
    """GenericOrbit.sample(t) is the ReferenceSample (A sin wt, A w cos wt, -A w^2 sin wt) of the
    paper's generic orbit, w = 2 pi f, and its second derivative is that of the first."""
    from afsmc_common.reference_window import ReferenceSample
    orbit = GenericOrbit(2.3, 1.0)
    w = 2.0 * math.pi
    for t in (0.0, 0.125, 0.3, 7.77):
        sample = orbit.sample(t)
        assert type(sample) is ReferenceSample and len(sample) == 3
        assert sample == (2.3 * math.sin(w * t), 2.3 * w * math.cos(w * t), -2.3 * w * w * math.sin(w * t))
        h = 1e-5
        assert sample.phi_ddot == pytest.approx(
            (orbit.sample(t + h).phi_dot - orbit.sample(t - h).phi_dot) / (2 * h), rel=1e-6, abs=1e-6)


@pytest.mark.parametrize(("options", "message"), [
    ({"amplitude": 20.5}, "generic orbit amplitude must be <= 20.0, got 20.5"),
    ({"amplitude": -1e308}, "generic orbit amplitude must be >= -20.0"),
    ({"frequency": 0.0}, "generic orbit frequency must be > 0.0, got 0.0"),
    ({"frequency": 21.0}, "generic orbit frequency must be <= 20.0, got 21.0"),
    ({"amplitude": math.nan}, "generic orbit amplitude must be a finite number"),
    ({"frequency": "1"}, "generic orbit frequency must be a finite number"),
])
def test_a_generic_orbit_beyond_its_declared_ranges_is_refused_however_it_is_made(options, message):
    """The class holds the ranges the reference node's parameters declare, so a scenario, the
    node's `options` string or a switching schedule cannot make an orbit the parameters refuse."""
    with pytest.raises(ValueError, match=message):
        GenericOrbit(**options)
    with pytest.raises(ValueError, match=message):
        reference_from_spec({"type": "switching", "schedule": [
            {"at": 0.0, "reference": {"type": "generic_orbit", **options}}]})
    edge = GenericOrbit(amplitude=-20.0, frequency=20.0)  # the ranges are inclusive at the top
    assert edge.sample(0.0125) == pytest.approx((-20.0, 0.0, 20.0 * (40 * math.pi) ** 2), abs=1e-9)
