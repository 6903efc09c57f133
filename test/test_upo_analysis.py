"""Attractor analyses and the planner's command line (no ROS)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pendulum_experiment.analysis_cli import analysis_main
from pendulum_sim.model import PendulumParameters
from upo_planner.analysis import bifurcation_sweep, largest_lyapunov_exponent, lyapunov_growth
from upo_planner.catalog import UpoCatalog, load_catalog
from upo_planner.cli import search_main
from upo_planner.search import Candidate, OrbitFinder, OrbitSearchError, parse_periods
from upo_planner.section import StroboscopicSection


def test_tangent_growth_on_a_upo_is_its_unstable_multiplier():
    """On P1a a tangent vector aligns with the unstable direction within a few periods and then
    grows by |lambda_max| per period: ln g_k -> ln 3.16 (saltation included)."""
    catalog = load_catalog()
    orbit = catalog.orbit("P1a")
    growth, _ = lyapunov_growth(catalog.section, np.array([orbit.section_point]), 9)
    assert np.mean(growth[6:, 0]) == pytest.approx(math.log(orbit.instability), rel=2e-3)


def test_largest_lyapunov_exponent_is_positive_at_omega_5_61():
    result = largest_lyapunov_exponent(PendulumParameters(), trajectories=4, periods=40, segments=4,
                                       transient=10, steps_per_period=280)
    assert result.estimates.shape == (4, 4)
    assert 0.3 < result.mean < 0.75  # long runs: 0.51 1/s
    assert result.std > 0.0 and result.as_dict()["largest_lyapunov_exponent"] == result.mean


def test_periodic_response_has_a_negative_exponent_and_a_one_point_section():
    """At omega = 4.5 rad/s the response from rest is the stable period-1 orbit of the
    bifurcation diagram: one section point (to the RK4 map's friction stairs, about dt mu / I at
    the sweep's coarse step), and a negative exponent along it."""
    sweep = bifurcation_sweep(PendulumParameters(), 4.5, 5.61, 2, transient=60, record=10)
    assert np.ptp(sweep.phi[:, 0]) < 1e-3 and np.ptp(sweep.phi[:, 1]) > 0.5
    section = StroboscopicSection(PendulumParameters(omega=4.5), 0.0, 200)
    state = np.array([[sweep.phi[-1, 0], sweep.phi_dot[-1, 0]]])
    growth, _ = lyapunov_growth(section, state, 8)
    assert np.mean(growth[3:]) / section.forcing_period < -0.05


def test_failed_searches_return_nothing_or_raise():
    section = StroboscopicSection()
    finder = OrbitFinder()
    assert finder.find(section, [1], candidates=[]) == []
    assert finder.find(section, [3], candidates=[Candidate(3, (40.0, 90.0), 0.1)]) == []
    with pytest.raises(OrbitSearchError):
        finder.find(section, [0])
    assert parse_periods("1-4") == [1, 2, 3, 4] and parse_periods("2,1") == [1, 2]
    with pytest.raises(ValueError):
        parse_periods("one")


def test_upo_search_writes_a_catalog_and_prints_its_table(tmp_path, capsys):
    out = tmp_path / "catalog.yaml"
    assert search_main(["--periods", "1-2", "--out", str(out), "--quiet"]) == 0
    catalog = UpoCatalog.read(out)
    shipped = load_catalog()
    assert catalog.ids == ["P1a", "P2a"]
    for orbit in catalog.orbits:
        assert orbit.section_point == pytest.approx(shipped.orbit(orbit.id).section_point, abs=1e-9)
    assert search_main(["--periods", "1", "--out", str(out), "--parameter", "nonsense=1"]) == 2
    assert "unknown pendulum parameter" in capsys.readouterr().err


def test_upo_analysis_section_writes_figure_and_numbers(tmp_path):
    prefix = tmp_path / "section"
    assert analysis_main(["section", "--points", "400", "--out", str(prefix), "--quiet"]) == 0
    assert (tmp_path / "section.png").stat().st_size > 10_000
    summary = json.loads((tmp_path / "section.json").read_text())
    assert summary["points"] == 400 and set(summary["orbits"]) >= {"P1a", "P2a", "P3a", "P4a"}
