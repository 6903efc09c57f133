"""Ensembles on the batch engine: each member is `simulate` of its own scenario, the results do not
depend on where the members ran, and the command's files and errors keep their contract."""

from __future__ import annotations

import csv
import json
import math
import random

import numpy as np
import pytest

from afsmc_controller.law import AfsmcConfig, AfsmcController, BatchAfsmcController
from pendulum_ensemble.batch import METRICS, run_members
from pendulum_ensemble.cli import main as ensemble_main
from pendulum_ensemble.report import afsmc_against_smc, largest_scale_factor_kept
from pendulum_ensemble.study import EnsembleError, EnsembleSpec, GridAxis, Member, RandomAxis, member_spec
from pendulum_experiment.closed_loop import run_metrics, simulate
from pendulum_experiment.scenario import load_scenario, scenario_from_mapping
from pendulum_sim.instruments import Actuator, ActuatorConfig, BatchActuator
from pendulum_sim.model import PendulumParameters

# members that differ in every kind of quantity; the last three lose the orbit
MEMBERS = [
    {"zeta_scale": 0.5, "mu_scale": 2.0},
    {"zeta_scale": 1.9, "m_scale": 1.1, "fuzzy_enabled": False},
    {"boundary_layer": 0.3, "uncertainty_bound": 4.0, "disturbance_bound": 3.0},
    {"surface_slope": 20.0, "adaptation_rate": 50.0, "p_bias": -1.5, "p_amplitude": 1.0},
    {"reaching_rate": 2.0, "actuator_time_constant": 0.004, "actuator_rate_limit": 2.0},
    {"surface_slope": 3000.0, "output_limit": 1e9},                  # sampled loop unstable
    {"actuator_range_limit": 0.03, "output_limit": 0.03},            # +-30 mm: orbit out of reach
    {"boundary_layer": 0.1, "uncertainty_bound": 1.0, "disturbance_bound": 0.5,
     "zeta_scale": 1.8, "p_bias": -1.0, "fuzzy_enabled": False},      # bounds too small
]


def _simulate_member(scenario, settings, duration):
    return run_metrics(simulate(scenario_from_mapping(member_spec(scenario, settings, duration))))


def test_every_member_equals_simulate_of_its_own_scenario():
    scenario = load_scenario("generic_orbit")
    members = [Member(i, scenario.name, -1, s) for i, s in enumerate(MEMBERS)]
    results = run_members(scenario, members, 2.0)
    for member in members:
        expected = _simulate_member(scenario, member.settings, 2.0)
        for name in METRICS:
            got = results.columns[name][member.index]
            if expected[name] is None:
                assert math.isnan(got), (member.settings, name)
            else:
                assert abs(got - expected[name]) <= 1e-9 * max(1.0, abs(expected[name])), \
                    (member.settings, name, got, expected[name])
    diverged = results.columns["diverged"]
    assert not diverged[:5].any() and diverged[5:].all()
    assert results.columns["limited_steps"][5] > 0 and results.columns["limited_steps"][6] > 0
    assert results.columns["max_tracking_error"][6] > 1.0  # marked, with its figures kept


def test_upo_members_equal_simulate_and_a_blown_up_member_is_marked_not_raised():
    scenario = load_scenario("upo_period1")
    settings = [{"zeta_scale": 0.7, "mu_scale": 1.6}, {"boundary_layer": 3.0, "fuzzy_enabled": False}]
    members = [Member(i, scenario.name, -1, s) for i, s in enumerate(settings)]
    results = run_members(scenario, members, 1.5)
    for member in members:
        expected = _simulate_member(scenario, member.settings, 1.5)
        for name in METRICS:
            assert results.columns[name][member.index] == pytest.approx(expected[name], rel=1e-9, abs=1e-12)
    # a state that overflows: the batch goes on, the member is diverged with no tracking figures
    unstable = {"surface_slope": 3000.0, "output_limit": 1.7e308}
    blown = run_members(load_scenario("generic_orbit"), [Member(0, "generic_orbit", -1, unstable)], 3.0)
    assert blown.columns["diverged"][0]
    assert math.isnan(blown.columns["rms_tracking_error"][0])


def test_batch_controller_with_per_loop_settings_limits_and_rejections_equals_scalar_loops():
    rng = np.random.default_rng(7)
    configs = [AfsmcConfig(boundary_layer=b, surface_slope=lam, fuzzy_enabled=bool(f), output_limit=lim,
                           output_rate_limit=rate, adaptation_rate=gamma)
               for b, lam, f, lim, rate, gamma in zip(rng.uniform(0.1, 3, 12), rng.uniform(2, 30, 12),
                                                      rng.integers(0, 2, 12), rng.uniform(0.02, 0.5, 12),
                                                      [0.0, 0.5, 2.0] * 4, rng.uniform(0.5, 20, 12))]
    batch = BatchAfsmcController(12, configs)
    singles = [AfsmcController(c) for c in configs]
    for k in range(400):
        t = k * 1e-3
        phi = rng.normal(0.0, 1.0, 12)
        phi_dot = rng.normal(0.0, 5.0, 12)
        if k % 50 == 7:
            phi[k % 12] = math.nan  # a broken sample: rejected, the last command held
        ref = (math.sin(t), math.cos(t), -math.sin(t))
        out = batch.step(t, phi, phi_dot, *ref)
        for i, single in enumerate(singles):
            expected = single.step(t, phi[i], phi_dot[i], *ref)
            assert out["delta_l"][i] == expected.delta_l
            assert bool(out["limited"][i]) == expected.limited
            assert bool(out["accepted"][i]) == expected.accepted
    np.testing.assert_array_equal(batch.adaptive_vector, [s.adaptive_vector for s in singles])
    np.testing.assert_array_equal(batch.rejected, [s.rejected for s in singles])
    assert batch.rejected.sum() == 8


def test_batch_actuator_equals_the_scalar_actuator():
    configs = [ActuatorConfig(), ActuatorConfig(range_limit=0.03), ActuatorConfig(rate_limit=0.5),
               ActuatorConfig(range_limit=0.03, rate_limit=0.5, time_constant=0.002),
               ActuatorConfig(time_constant=0.01)]
    batch = BatchActuator(configs, len(configs), 1e-3)
    singles = [Actuator(c, 1e-3) for c in configs]
    generator = random.Random(3)
    for _ in range(300):
        command = np.array([generator.uniform(-0.1, 0.1) for _ in configs])
        positions = batch.advance(command)
        assert list(positions) == [s.advance(c) for s, c in zip(singles, command)]


def test_random_draws_are_seeded_and_shared_by_the_grid():
    def spec(seed):
        return EnsembleSpec(("generic_orbit",), (GridAxis.parse("fuzzy_enabled", "true,false"),),
                            (RandomAxis.parse("zeta_scale", "loguniform:0.5:2"),
                             RandomAxis.parse("p_bias", "normal:2:0.5")), draws=5, seed=seed)

    members = spec(4).members()
    assert [m.settings for m in members] == [m.settings for m in spec(4).members()]
    assert [m.settings for m in members] != [m.settings for m in spec(5).members()]
    afsmc = [m.settings["zeta_scale"] for m in members if m.settings["fuzzy_enabled"]]
    smc = [m.settings["zeta_scale"] for m in members if not m.settings["fuzzy_enabled"]]
    assert afsmc == smc and len(set(afsmc)) == 5 and all(0.5 <= z <= 2.0 for z in afsmc)
    assert [m.index for m in members] == list(range(10))


def test_grid_axes_parse_ranges_lists_and_refuse_nonsense():
    axis = GridAxis.parse("zeta_scale", "0.5:2:3:log")
    assert axis.values == pytest.approx((0.5, 1.0, 2.0)) and axis.spacing == "log"
    assert GridAxis.parse("boundary_layer", "0.1,0.3").values == (0.1, 0.3)
    assert GridAxis.parse("fuzzy_enabled", "true,false").values == (True, False)
    for name, text in (("zeta", "1,2"), ("zeta_scale", "0:2:3:log"), ("zeta_scale", "1:2:x"),
                       ("fuzzy_enabled", "maybe"), ("boundary_layer", "1,1")):
        with pytest.raises(EnsembleError):
            GridAxis.parse(name, text)


def test_largest_scale_factor_and_the_pairing_of_afsmc_with_smc():
    members = [Member(i, "s", -1, {"zeta_scale": z}) for i, z in enumerate((0.5, 0.8, 1.0, 1.25, 2.0))]
    good = np.array([False, True, True, True, True])
    assert largest_scale_factor_kept(members, good, ["zeta_scale"]) == 1.25  # 0.5 is a factor 2 off
    assert largest_scale_factor_kept(members, ~good | True, ["zeta_scale"]) == 2.0
    assert largest_scale_factor_kept(members, np.array([True, True, False, True, True]),
                                     ["zeta_scale"]) is None
    spec = EnsembleSpec(("generic_orbit",), (GridAxis.parse("zeta_scale", "1,2"),
                                             GridAxis.parse("fuzzy_enabled", "true,false")))
    scenario = load_scenario("generic_orbit")
    pairs = afsmc_against_smc(spec, {"generic_orbit": scenario}, spec.members(),
                              np.array([0.01, 0.02, np.inf, 0.5]))  # AFSMC diverged at zeta 2
    assert pairs == [{"scenario": "generic_orbit", "pairs": 2, "afsmc_lower": 1, "smc_lower": 1,
                      "equal": 0, "share_afsmc_lower": 0.5}]


ARGS = ["--scenario", "generic_orbit", "--grid", "zeta_scale=0.5,2", "--grid", "fuzzy_enabled=true,false",
        "--random", "mu_scale=loguniform:0.5:2", "--draws", "2", "--seed", "3", "--duration", "1.0",
        "--no-progress", "--quiet"]


def test_members_csv_is_the_same_in_process_in_chunks_in_processes_and_on_dask(tmp_path):
    distributed = pytest.importorskip("distributed")
    runs = {"in_process": [], "chunks_of_3": ["--chunk-size", "3"], "processes": ["--workers", "2"]}
    for name, extra in runs.items():
        assert ensemble_main(ARGS + ["--out", str(tmp_path / name), "--no-figures"] + extra) == 0
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster:
        assert ensemble_main(ARGS + ["--out", str(tmp_path / "dask"), "--no-figures",
                                     "--scheduler", cluster.scheduler_address]) == 0
    texts = {name: (tmp_path / name / "members.csv").read_bytes() for name in [*runs, "dask"]}
    assert len(set(texts.values())) == 1
    rows = list(csv.DictReader(texts["dask"].decode().splitlines()))
    assert len(rows) == 8 and [int(r["member"]) for r in rows] == list(range(8))
    summaries = {name: json.loads((tmp_path / name / "summary.json").read_text()) for name in texts}
    assert summaries["dask"]["run"]["how"].startswith("dask scheduler")
    assert summaries["processes"]["run"]["chunks"] == 2


def test_the_command_writes_rows_summary_and_figures_that_agree(tmp_path):
    out = tmp_path / "run"
    assert ensemble_main(["--scenario", "generic_orbit", "--grid", "zeta_scale=0.5:2:3:log",
                          "--grid", "boundary_layer=0.3,1", "--grid", "fuzzy_enabled=true,false",
                          "--grid", "actuator_range_limit=0,0.03", "--duration", "1.0",
                          "--no-progress", "--quiet", "--out", str(out)]) == 0
    rows = list(csv.DictReader((out / "members.csv").open()))
    summary = json.loads((out / "summary.json").read_text())
    assert len(rows) == summary["members"] == 24
    assert sum(r["status"] == "diverged" for r in rows) == summary["counts"]["diverged"] > 0
    # the rig's +-30 mm actuator (with the law's own 1 m limit) saturates on the generic orbit
    limited = [r for r in rows if r["actuator_range_limit"] == "0.03"]
    assert all(int(r["saturated_steps"]) > 0 for r in limited)
    assert all(r["status"] in ("diverged", "limited") for r in limited)
    for r in rows:  # each row's figures read back as the floats that were written
        assert r["rms_tracking_error"] == repr(float(r["rms_tracking_error"]))
    assert summary["figures"] == ["robustness_map.png", "distribution.png"]
    for name in summary["figures"]:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    groups = {(g["scenario"], g["controller"]): g for g in summary["groups"]}
    assert set(groups) == {("generic_orbit", "AFSMC"), ("generic_orbit", "SMC")}
    assert summary["afsmc_vs_smc"][0]["pairs"] == 12


def test_print_member_gives_a_scenario_that_simulate_runs_to_the_same_figures(tmp_path, capsys):
    args = ["--scenario", "upo_period1", "--grid", "boundary_layer=0.3,3", "--grid", "p_bias=0,2",
            "--duration", "1.0", "--no-progress", "--quiet"]
    assert ensemble_main(args + ["--print-member", "2"]) == 0
    member_file = tmp_path / "member.yaml"
    member_file.write_text(capsys.readouterr().out)
    assert ensemble_main(args + ["--out", str(tmp_path / "run"), "--no-figures"]) == 0
    row = list(csv.DictReader((tmp_path / "run" / "members.csv").open()))[2]
    assert (row["boundary_layer"], row["p_bias"]) == ("3.0", "0.0")
    expected = run_metrics(simulate(load_scenario(str(member_file))))
    for name in METRICS:
        assert float(row[name]) == pytest.approx(expected[name], rel=1e-9)


@pytest.mark.parametrize("args, message", [
    (["--grid", "zeta=1,2"], "unknown quantity 'zeta'"),
    (["--grid", "zeta_scale=2:1:x"], "is not a whole number"),
    (["--grid", "boundary_layer=0,1"], "boundary_layer must be > 0.0"),
    (["--random", "mu_scale=gauss:1:2", "--draws", "3"], "is not one of"),
    (["--random", "mu_scale=uniform:0.5:2"], "random quantities need draws >= 1"),
    (["--scenario", "rig_rehearsal"], "ideal sensing only"),
    (["--scenario", "free"], "needs a controller and a reference"),
    (["--scenario", "no_such"], "no scenario named 'no_such'"),
    (["--workers", "0"], "--workers must be >= 1"),
    (["--grid", "zeta_scale=1,2", "--map", "zeta_scale,mu_scale"], "--map needs two"),
    (["--spec", "no_such_study"], "no ensemble named 'no_such_study'"),
    (["--spec", "phi_study", "--grid", "zeta_scale=1,2"], "--spec states the study"),
])
def test_bad_arguments_get_one_line_and_status_2_and_write_nothing(tmp_path, capsys, args, message):
    out = tmp_path / "never"
    assert ensemble_main(args + ["--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("ensemble: ") and message in err and err.count("\n") == 1, err
    assert not out.exists()


def test_member_spec_changes_only_what_the_member_varies():
    scenario = load_scenario("generic_orbit")
    spec = member_spec(scenario, {"zeta_scale": 2.0, "p_bias": 0.0, "fuzzy_enabled": False}, 5.0)
    built = scenario_from_mapping(spec)
    assert built.plant.parameters == PendulumParameters.from_mapping(
        scale={"zeta": 2.0, "mu": 1.3, "m": 1.02})
    assert built.plant.disturbance.bias == 0.0 and built.plant.disturbance.amplitude == 0.5
    assert built.controller == AfsmcConfig(fuzzy_enabled=False) and built.duration == 5.0
    assert scenario.spec["plant"]["parameter_scale"]["zeta"] == 1.3  # the scenario is untouched
