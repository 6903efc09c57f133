"""`report` from bags alone: simulate's metrics exactly, the figures, two runs side by side,
samples joined by stamp, and one-line errors for bad files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from afsmc_common import codec
from pendulum_bag.bag_data import load_run
from pendulum_bag.mcap_writer import Ros2McapWriter
from pendulum_experiment.offline_bag import STREAM_QOS
from pendulum_experiment.report import main as report_main
from pendulum_experiment.report import steady_window
from pendulum_experiment.simulate_cli import main as simulate_main

ROOT = Path(__file__).resolve().parent.parent
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two 1.5 s offline runs (AFSMC and SMC) with their bags and metrics."""
    base = tmp_path_factory.mktemp("report")
    for scenario in ("generic_orbit", "generic_orbit_smc"):
        assert simulate_main(["--scenario", scenario, "--duration", "1.5", "--out", str(base / scenario),
                              "--quiet"]) == 0
    return base


def test_report_gives_simulates_metrics_and_the_figures(runs, tmp_path):
    out = tmp_path / "report"
    assert report_main([str(runs / "generic_orbit" / "run.mcap"), "--out", str(out)]) == 0
    expected = json.loads((runs / "generic_orbit" / "metrics.json").read_text())
    assert json.loads((out / "metrics.json").read_text()) == expected
    for name in ("phase_portrait.png", "control_action.png", "tracking.png"):
        data = (out / name).read_bytes()
        assert data.startswith(PNG) and len(data) > 10_000


def test_report_of_two_runs_side_by_side(runs, tmp_path):
    out = tmp_path / "both"
    bags = [str(runs / name / "run.mcap") for name in ("generic_orbit", "generic_orbit_smc")]
    assert report_main([*bags, "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["A"] == json.loads((runs / "generic_orbit" / "metrics.json").read_text())
    assert metrics["B"] == json.loads((runs / "generic_orbit_smc" / "metrics.json").read_text())


def test_bag_data_joins_topics_by_stamp(tmp_path):
    """A recorder receives topics in any order; the arrays line up by header stamp."""
    path = tmp_path / "recorded.mcap"
    with Ros2McapWriter(path) as bag:
        for topic in ("/pendulum/joint_states", "/pendulum/command", "/pendulum/controller_state"):
            bag.add_topic(topic, "sensor_msgs/msg/JointState", [STREAM_QOS])
        for k in reversed(range(5)):
            stamp = 1_000_000 * k
            command = codec.joint_state(stamp, ["string_actuator"], [0.01 * k])
            bag.write("/pendulum/command", command, 10 + k, stamp)
        for k in range(5):
            stamp = 1_000_000 * k
            bag.write("/pendulum/joint_states", codec.joint_state(stamp, ["pendulum"], [0.1 * k], [1.0 * k]),
                      20 + k, stamp)
            if k % 2 == 0:
                bag.write("/pendulum/controller_state",
                          codec.joint_state(stamp, ["phi_ref", "s"], [0.5 * k, -1.0 * k]), 30 + k, stamp)
    run = load_run(path)
    assert list(run.stamps_ns) == [0, 1_000_000, 2_000_000, 3_000_000, 4_000_000]
    assert np.allclose(run.phi, [0.0, 0.1, 0.2, 0.3, 0.4])
    assert np.allclose(run.delta_l, [0.0, 0.01, 0.02, 0.03, 0.04])
    assert np.allclose(run.signal("s"), [0.0, np.nan, -2.0, np.nan, -4.0], equal_nan=True)
    assert run.control_period == pytest.approx(1e-3)
    assert steady_window(run) == pytest.approx((0.002, 0.004))


def test_a_sensor_model_bag_reports_the_true_state_and_an_angle_only_rig_the_estimated_rate(tmp_path):
    """simulate's rig_rehearsal bag (1440-count angle-only encoder, noise, 1 ms delay) holds
    true_state: the report's state is the true state at each measurement's stamp, not the
    quantised angle with no rate. The same bag without true_state (what a rig records) gives the
    measured angle with the controller's rate estimate, error_rate + phi_dot_ref."""
    from mcap.reader import make_reader

    from pendulum_experiment.closed_loop import simulate
    from pendulum_experiment.offline_bag import QOS, TYPES
    from pendulum_experiment.scenario import load_scenario

    out = tmp_path / "rig"
    assert simulate_main(["--scenario", "rig_rehearsal", "--duration", "2", "--out", str(out),
                          "--quiet"]) == 0
    run = load_run(out / "run.mcap")
    result = simulate(load_scenario("rig_rehearsal"), 2.0)
    assert run.state_source == "true_state"
    k = np.rint(run.t / 1e-3).astype(int)  # the measurements' own sample indices
    assert run.t[0] == 0.0 and len(run.t) == len(result.data) - 1  # the delay line took one
    np.testing.assert_array_equal(run.phi, result.column("phi")[k])
    np.testing.assert_array_equal(run.phi_dot, result.column("phi_dot")[k])
    assert np.all(np.isnan(run.measured_phi_dot)), "angle only"
    assert 0 < np.max(np.abs(run.measured_phi - run.phi)) < 0.01  # quantised and noisy
    assert report_main([str(out / "run.mcap"), "--out", str(tmp_path / "report")]) == 0

    rig_bag = tmp_path / "rig_only.mcap"  # the same bag as a rig records it: no true_state
    with open(out / "run.mcap", "rb") as handle, Ros2McapWriter(rig_bag) as bag:
        for topic in TYPES:
            if topic != "/pendulum/true_state":
                bag.add_topic(topic, TYPES[topic], [QOS[topic]])
        for _, channel, message in make_reader(handle).iter_messages():
            if channel.topic != "/pendulum/true_state":
                bag.write(channel.topic, message.data, message.log_time, message.publish_time)
    rig = load_run(rig_bag)
    assert rig.state_source.startswith("joint_states, rate estimated by the controller"), rig.state_source
    np.testing.assert_array_equal(rig.phi, run.measured_phi)
    settled = rig.t >= 0.5  # once the rate observer has converged
    error = rig.phi_dot[settled] - run.phi_dot[settled]
    print(f"rate estimate against the true rate: rms {np.sqrt(np.mean(error ** 2)):.3f} rad/s")
    assert np.all(np.isfinite(rig.phi_dot[1:])) and np.sqrt(np.mean(error ** 2)) < 0.2


def test_bag_data_takes_the_true_state_where_it_is_and_the_span_of_a_cut_run(tmp_path):
    """true_state for some stamps only: those take it, the others the measurement, and the run
    says so; a bringup record of 10 s over 4 ms of samples (a run cut short) gives the span."""
    path = tmp_path / "partial.mcap"
    with Ros2McapWriter(path) as bag:
        bag.add_metadata("bringup", {"mode": "realtime", "duration": "10.0"})
        for topic in ("/pendulum/joint_states", "/pendulum/true_state"):
            bag.add_topic(topic, "sensor_msgs/msg/JointState", [STREAM_QOS])
        for k in range(5):
            stamp = 1_000_000 * k
            bag.write("/pendulum/joint_states", codec.joint_state(stamp, ["pendulum"], [0.1 * k], [1.0]),
                      stamp, stamp)
            if k >= 2:
                bag.write("/pendulum/true_state", codec.joint_state(stamp, ["pendulum"], [-0.1 * k], [2.0]),
                          stamp, stamp)
    run = load_run(path)
    assert np.allclose(run.phi, [0.0, 0.1, -0.2, -0.3, -0.4])
    assert np.allclose(run.phi_dot, [1.0, 1.0, 2.0, 2.0, 2.0])
    assert run.state_source == "true_state at 3 of 5 stamps, joint_states elsewhere"
    assert run.duration == pytest.approx(0.004)


def test_report_rejects_bad_files_in_one_line(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"hello")
    command = [sys.executable, "-m", "pendulum_experiment.report", str(bad), "--out", str(tmp_path / "r")]
    run = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("report: ") and "not an MCAP file" in lines[0]
