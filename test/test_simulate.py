"""The offline closed loop and the `simulate` command against the paper's claims."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from pendulum_experiment.closed_loop import COLUMNS, run_metrics, simulate
from pendulum_experiment.scenario import ScenarioError, load_scenario, scenario_from_mapping
from pendulum_experiment.simulate_cli import main as simulate_main

ROOT = Path(__file__).resolve().parent.parent
METRIC_KEYS = {"rms_tracking_error", "max_tracking_error", "rms_command", "control_energy", "window"}


def _run(tmp_path: Path, scenario: str, duration: float) -> tuple[list[dict], dict]:
    out = tmp_path / scenario
    assert simulate_main(["--scenario", scenario, "--duration", str(duration), "--out", str(out),
                          "--quiet"]) == 0
    with open(out / "trajectory.csv") as handle:
        reader = csv.DictReader(handle)
        assert tuple(reader.fieldnames) == COLUMNS
        rows = [{k: float(v) for k, v in row.items()} for row in reader]
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) == METRIC_KEYS
    return rows, metrics


def test_generic_orbit_is_tracked_and_the_adaptive_term_earns_its_place(tmp_path):
    rows, afsmc = _run(tmp_path, "generic_orbit", 20.0)
    _, smc = _run(tmp_path, "generic_orbit_smc", 20.0)
    assert len(rows) == 20001 and rows[-1]["t"] == 20.0
    assert afsmc["window"] == [10.0, 20.0]
    assert afsmc["rms_tracking_error"] <= 0.02
    assert afsmc["rms_tracking_error"] <= 0.5 * smc["rms_tracking_error"]
    # convergence: the error of the last second is well below that of the first
    first = max(abs(r["phi"] - r["phi_ref"]) for r in rows[:1000])
    last = max(abs(r["phi"] - r["phi_ref"]) for r in rows[-1000:])
    assert last < 0.05 * first
    # control energy is the integral of delta_l^2 over the window under the zero-order hold
    held = [r["delta_l"] for r in rows if 10.0 <= r["t"] < 20.0]
    assert afsmc["control_energy"] == pytest.approx(sum(x * x for x in held) * 1e-3, rel=1e-9)


# Eq. (1) with the parameter table of de Paula, Savi & Pereira-Pinto (2006), written out
# independently of the package.
A, B, d, D, m, I, k = 1.6e-1, 6.0e-2, 4.8e-2, 9.5e-2, 1.47e-2, 1.738e-4, 2.47
ZETA, MU, G, OMEGA = 2.368e-5, 1.272e-4, 9.81, 5.61


def _textbook_rhs(t, phi, phi_dot):
    sign = (phi_dot > 0) - (phi_dot < 0)
    rhs = k * d / (2 * I) * (math.sqrt(A ** 2 + B ** 2 - 2 * A * B * math.cos(OMEGA * t)) - (A - B))
    return phi_dot, (rhs - ZETA / I * phi_dot - k * d ** 2 / (2 * I) * phi - MU * sign / I
                     - m * G * D * math.sin(phi) / (2 * I))


def _textbook_rk4(duration: float, h: float) -> tuple[float, float]:
    x, v = 0.0, 0.0
    for n in range(int(round(duration / h))):
        t = n * h
        k1 = _textbook_rhs(t, x, v)
        k2 = _textbook_rhs(t + h / 2, x + h / 2 * k1[0], v + h / 2 * k1[1])
        k3 = _textbook_rhs(t + h / 2, x + h / 2 * k2[0], v + h / 2 * k2[1])
        k4 = _textbook_rhs(t + h, x + h * k3[0], v + h * k3[1])
        x += h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        v += h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    return x, v


def test_free_pendulum_matches_a_textbook_rk4(tmp_path):
    rows, metrics = _run(tmp_path, "free", 2.0)
    assert rows[-1]["t"] == 2.0
    phi, phi_dot = _textbook_rk4(2.0, 1e-4)
    assert abs(rows[-1]["phi"] - phi) <= 1e-9
    assert abs(rows[-1]["phi_dot"] - phi_dot) <= 1e-9
    assert metrics["rms_tracking_error"] is None and metrics["control_energy"] == 0.0
    assert all(math.isnan(r["phi_ref"]) and r["delta_l"] == 0.0 for r in rows)


def test_scenarios_state_the_mismatch_and_are_validated():
    scenario = load_scenario("generic_orbit")
    baseline = load_scenario("generic_orbit_smc")
    assert scenario.plant.parameters != scenario.nominal  # the plant is not the model
    assert scenario.plant.disturbance.bound > 0.0
    assert scenario.plant == baseline.plant and scenario.nominal == baseline.nominal
    assert scenario.controller.fuzzy_enabled and not baseline.controller.fuzzy_enabled
    with pytest.raises(ScenarioError, match="unknown key"):
        scenario_from_mapping({"plant": {"mass": 1}})
    with pytest.raises(ScenarioError, match="needs a reference"):
        scenario_from_mapping({"reference": None})
    with pytest.raises(ScenarioError, match="no scenario named 'nope'"):
        load_scenario("nope")
    with pytest.raises(ScenarioError, match="boundary_layer must be > 0"):
        scenario_from_mapping({"controller": {"settings": {"boundary_layer": -1}},
                               "reference": {"type": "generic_orbit"}})


def test_simulate_reports_bad_input_in_one_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("plant: {parameters: {m: -1}}\nreference: {type: generic_orbit}\n")
    for args in (["--scenario", str(bad)], ["--scenario", "missing"],
                 ["--scenario", str(tmp_path / "absent.yaml")], ["--duration", "-1"]):
        proc = subprocess.run([sys.executable, "-m", "pendulum_experiment.simulate_cli", *args,
                               "--out", str(tmp_path / "x")], capture_output=True, text=True,
                              cwd=ROOT, timeout=60)
        assert proc.returncode == 2, proc.stderr
        assert proc.stderr.startswith("simulate: ") and "Traceback" not in proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1


def test_run_metrics_of_the_default_window():
    result = simulate(load_scenario("generic_orbit"), 2.0)
    metrics = run_metrics(result)
    assert metrics["window"] == [1.0, 2.0]
    assert len(result.data) == 2001


def test_rig_rehearsal_stabilises_the_upo_within_the_actuator_limits(tmp_path):
    rows, metrics = _run(tmp_path, "rig_rehearsal", 30.0)
    scenario = load_scenario("rig_rehearsal")
    limit, rate = scenario.controller.output_limit, scenario.controller.output_rate_limit
    assert metrics["rms_tracking_error"] <= 0.05
    commands = [r["delta_l"] for r in rows]
    assert max(abs(c) for c in commands) <= limit
    assert max(abs(b - a) for a, b in zip(commands, commands[1:])) <= rate * 1e-3 + 1e-12
    assert scenario.plant.sensor.angle_only and scenario.plant.sensor.counts_per_revolution == 1440


def test_a_upo_catalog_of_another_model_is_refused():
    with pytest.raises(ScenarioError, match="computed for other model parameters"):
        scenario_from_mapping({"controller": {"nominal_parameters": {"omega": 5.0}},
                               "reference": {"type": "upo", "catalog": "upo_catalog", "orbit": "P1a"}})
