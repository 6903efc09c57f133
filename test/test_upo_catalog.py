"""The shipped UPO catalog: periodic to the stated tolerance, multipliers that match a
finite-difference Jacobian, one orbit per cycle, and refused for another model (no ROS)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from pendulum_experiment.scenario import ScenarioError, scenario_from_mapping
from pendulum_sim.integrator import integrate_scalar
from pendulum_sim.model import PendulumParameters, drift
from upo_planner.catalog import CatalogError, CatalogModelMismatch, UpoCatalog, load_catalog
from upo_planner.orbit import PeriodicOrbit
from upo_planner.reference import reference_from_spec
from upo_planner.search import CloseReturnSearch, NewtonShooting, OrbitFinder, distinct_orbits
from upo_planner.section import section_jacobian
from upo_planner.upo_reference import UpoReference


@pytest.fixture(scope="module")
def catalog() -> UpoCatalog:
    return load_catalog("upo_catalog")


def test_catalog_states_its_model_and_has_periods_1_to_4(catalog):
    assert catalog.parameters == PendulumParameters()
    assert catalog.periods() == [1, 2, 3, 4]
    assert catalog.section.section_phase == 0.0
    assert catalog.section.step == pytest.approx(2 * math.pi / 5.61 / catalog.section.steps_per_period)
    for orbit in catalog.orbits:
        assert orbit.id.startswith(f"P{orbit.period}")
        assert orbit.duration == pytest.approx(2 * math.pi * orbit.period / 5.61, rel=1e-12)
        assert orbit.residual <= 1e-10
        assert not orbit.stable  # the chaotic attractor's orbits are all unstable


def test_every_orbit_returns_to_its_section_point_after_p_periods(catalog):
    """Integrate with the plant's scalar RK4 at the catalog's stated step, period by period from
    the section time: back to x* to 1e-9 after p periods, and not before (minimal period)."""
    section = catalog.section
    c = catalog.parameters.coefficients()
    for orbit in catalog.orbits:
        phi, phi_dot = orbit.section_point
        distances = []
        for _ in range(orbit.period):
            phi, phi_dot = integrate_scalar(phi, phi_dot, section.section_time, section.step,
                                            section.steps_per_period, 0.0, c, (0.0, 0.0, 0.0, 0.0))
            distances.append(math.hypot(phi - orbit.section_point[0], phi_dot - orbit.section_point[1]))
        assert distances[-1] <= 1e-9, (orbit.id, distances[-1])
        assert min(distances[:-1], default=1.0) > 1e-3, (orbit.id, distances)


def test_sampled_orbit_is_the_flow_from_the_section_point(catalog):
    orbit = catalog.orbit("P2a")
    stride = round(orbit.sample_interval / catalog.section.step)
    flow = catalog.section.flow_samples(orbit.section_point, orbit.period, stride)
    np.testing.assert_allclose(orbit.samples[:, :2], flow, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(orbit.samples[-1, :2], orbit.samples[0, :2], rtol=0.0, atol=1e-9)


def test_multipliers_agree_with_a_finite_difference_jacobian(catalog):
    """Least-squares Jacobian of P^p from a ring of 32 perturbations of radius 3e-4 (phi) and
    9e-4 (phi_dot) on the batch path, for every orbit. The RK4 map steps by about dt mu / I in
    phi_dot where a stage crosses phi_dot = 0, so the differences run at a 5 x finer step, where
    those stairs are small against the ring (and the ring small against the orbits'
    nonlinearity); the catalog's multipliers come from the variational equations with saltation
    matrices at the catalog's step."""
    fine = replace(catalog.section, steps_per_period=5 * catalog.section.steps_per_period)
    angles = 2 * math.pi * (np.arange(32) + 0.5) / 32
    ring = 3e-4 * np.column_stack([np.cos(angles), 3.0 * np.sin(angles)])
    orbits = catalog.orbits
    starts = np.concatenate([np.vstack([o.section_point, np.add(o.section_point, ring)]) for o in orbits])
    images = fine.iterate(starts, max(o.period for o in orbits))
    for i, orbit in enumerate(orbits):
        block = slice(i * 33, (i + 1) * 33)
        x, y = starts[block], images[orbit.period, block]
        transposed, *_ = np.linalg.lstsq(x[1:] - x[0], y[1:] - y[0], rcond=None)
        fd = sorted(np.linalg.eigvals(transposed.T), key=abs, reverse=True)
        cat = sorted(orbit.multipliers, key=abs, reverse=True)
        assert abs(fd[0] - cat[0]) <= 0.03 * abs(cat[0]), (orbit.id, fd, cat)
        assert abs(fd[1] - cat[1]) <= 0.005 * abs(cat[0]), (orbit.id, fd, cat)


def test_tangent_integration_follows_the_plants_rk4_exactly(catalog):
    section = catalog.section
    rng = np.random.default_rng(4)
    states = np.column_stack([rng.uniform(-1.5, 6.0, 12), rng.uniform(-15.0, 15.0, 12)])
    tangent = section_jacobian(section, states, 1, saltation=True)
    phi, phi_dot = section.apply(states[:, 0].copy(), states[:, 1].copy())
    np.testing.assert_array_equal(tangent.phi, phi)
    np.testing.assert_array_equal(tangent.phi_dot, phi_dot)
    assert np.all(tangent.crossings >= 1) and not np.any(tangent.grazing)


def test_piecewise_jacobian_is_the_rk4_maps_derivative_and_saltation_is_the_flows(catalog):
    """Without saltation the tangent map equals central differences of step 1e-6 (on one stair of
    the RK4 map); with saltation it differs from it by the friction jumps (several per cent), and
    the determinant obeys Liouville: det = exp(-zeta/I p T) prod(a+/a-) over the crossings."""
    section = catalog.section
    orbit = catalog.orbit("P1a")
    x = np.array([orbit.section_point])
    plain = section_jacobian(section, x, 1, saltation=False).jacobian[0]
    salted = section_jacobian(section, x, 1, saltation=True).jacobian[0]
    h = 1e-6
    columns = []
    for e in (np.array([h, 0.0]), np.array([0.0, h])):
        plus, minus = section.iterate(np.vstack([x + e, x - e]), 1)[1]
        columns.append((plus - minus) / (2 * h))
    np.testing.assert_allclose(plain, np.column_stack(columns), rtol=1e-6, atol=1e-6)
    assert np.max(np.abs(salted - plain)) > 0.01 * np.max(np.abs(plain))
    assert np.prod(orbit.multipliers).real == pytest.approx(np.linalg.det(salted), rel=1e-9)
    coefficients = catalog.parameters.coefficients()
    flow = section.flow_samples(orbit.section_point, 1, 1)
    factor = 1.0
    for j in np.nonzero(np.sign(flow[:-1, 1]) * np.sign(flow[1:, 1]) < 0)[0]:
        theta = flow[j, 1] / (flow[j, 1] - flow[j + 1, 1])
        t_c = section.section_time + (j + theta) * section.step
        phi_c = flow[j, 0] + theta * (flow[j + 1, 0] - flow[j, 0])
        smooth = drift(phi_c, 0.0, t_c, coefficients)  # phi_ddot at phi_dot = 0 without friction
        before = smooth - coefficients.friction * np.sign(flow[j, 1])
        after = smooth - coefficients.friction * np.sign(flow[j + 1, 1])
        factor *= after / before
    assert orbit.crossings == 2 and factor != pytest.approx(1.0, abs=1e-3)
    liouville = math.exp(-coefficients.damping * orbit.duration) * factor
    assert np.linalg.det(salted) == pytest.approx(liouville, rel=1e-4)


def test_one_orbit_found_from_two_trajectories_is_recognised_as_one(catalog):
    """Two trajectories released near different section points of P2a (and near P1a) shadow the
    orbits for a few periods; their close returns, refined, give P1a and P2a once each, at the
    catalog's canonical section points."""
    section = catalog.section
    p1, p2 = catalog.orbit("P1a"), catalog.orbit("P2a")
    a = np.add(p2.section_points[0], [2e-3, -3e-3])
    b = np.add(p2.section_points[1], [-1e-3, 4e-3])
    c = np.add(p1.section_point, [1e-3, 1e-3])
    trajectories = section.iterate(np.vstack([a, b, c]), 4)  # (5, 3, 2)
    search = CloseReturnSearch(tolerance=0.05, separation=0.0)
    candidates = search.close_returns(trajectories, [1, 2])
    assert len({(cand.period, cand.state) for cand in candidates}) >= 4
    finder = OrbitFinder(search=search)
    found = finder.find(section, [1, 2], candidates=candidates)
    assert [o.period for o in found] == [1, 2]
    for orbit, expected in zip(found, (p1, p2)):
        np.testing.assert_allclose(orbit.section_point, expected.section_point, rtol=0.0, atol=1e-9)
        np.testing.assert_allclose(orbit.multipliers, expected.multipliers, rtol=1e-6)


def test_a_period_p_orbit_found_as_period_2p_is_reduced_to_its_minimal_period(catalog):
    p1 = catalog.orbit("P1a")
    refined = NewtonShooting().refine(catalog.section, np.array([2, 1]),
                                      np.array([np.add(p1.section_point, 1e-4), p1.section_point]))
    distinct = distinct_orbits(refined)
    assert len(distinct) == 1 and distinct[0].period == 1


def test_catalog_round_trips_through_yaml(catalog, tmp_path):
    path = catalog.write(tmp_path / "copy.yaml")
    again = UpoCatalog.read(path)
    assert again.section == catalog.section
    assert again.ids == catalog.ids
    for a, b in zip(again.orbits, catalog.orbits):
        assert a.section_point == b.section_point and a.multipliers == b.multipliers
        np.testing.assert_array_equal(a.samples, b.samples)
    # complex multipliers travel as [re, im] pairs, and the stable flag follows them
    p1 = catalog.orbit("P1a")
    focus = PeriodicOrbit("P1z", 1, p1.forcing_period, p1.section_point, (0.5 + 0.25j, 0.5 - 0.25j),
                          p1.residual, p1.samples, p1.sample_interval, p1.crossings)
    path = UpoCatalog(catalog.section, (focus,)).write(tmp_path / "focus.yaml")
    assert "[0.5, 0.25]" in path.read_text()
    again = UpoCatalog.read(path).orbit("P1z")
    assert again.multipliers == focus.multipliers and again.stable


def test_catalog_for_other_model_parameters_is_refused_with_a_clear_message(catalog):
    with pytest.raises(CatalogModelMismatch, match=r"omega: 5.61 in the catalog vs 5.5.*upo_search"):
        UpoReference(catalog, "P1a", model={"omega": 5.5})
    with pytest.raises(CatalogModelMismatch, match="mu"):
        catalog.check_model(PendulumParameters().with_values(mu=2e-4))
    with pytest.raises(ValueError, match="other model parameters"):
        reference_from_spec({"type": "upo", "catalog": "upo_catalog", "orbit": "P1a",
                             "model": {"omega": 5.0}})
    spec = {"plant": {}, "controller": {"enabled": True},
            "reference": {"type": "upo", "orbit": "P1a", "model": {"zeta": 3e-5}}}
    with pytest.raises(ScenarioError, match="zeta"):
        scenario_from_mapping(spec, "mismatched")


def test_unknown_orbit_and_catalog_names_are_refused(catalog):
    with pytest.raises(CatalogError, match=r"no orbit 'P9z'.*P1a"):
        catalog.orbit("P9z")
    with pytest.raises(CatalogError, match="no catalog named 'nonexistent'"):
        load_catalog("nonexistent")
