"""The whole graph: `bringup` starts the three nodes, runs a scenario and stops them.

- the scenario reaches the nodes unchanged (their own parameter readers rebuild its configs);
- a lockstep run of generic_orbit over ROS tracks the orbit and equals `simulate` sample for
  sample (|phi_ROS - phi_offline| <= 1e-9 rad, the same metrics);
- a realtime run reports the plant's command latency;
- bringup leaves no process behind, after a run and when SIGINT / SIGTERM stops it mid-run;
- a node that cannot start, or is not installed, ends bringup with one clear line.

Every run has its own ROS_DOMAIN_ID and LOCALHOST discovery (the ros_env fixture).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from pendulum_experiment.closed_loop import COLUMNS, read_trajectory, run_metrics, simulate
from pendulum_experiment.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
NODES = ("pendulum_sim", "afsmc_controller", "orbit_reference")
PROCESSES = (*NODES, "recorder")  # bringup also starts the recorder (DIR/run.mcap)
RUN_TIMEOUT = 150.0  # wall s for one bringup run on a loaded 2-core machine


def package_prefix(env: dict[str, str]) -> Path:
    """The install prefix of afsmc_pendulum that `ros2 run` (and bringup) would use."""
    for entry in env["AMENT_PREFIX_PATH"].split(os.pathsep):
        index = Path(entry) / "share" / "ament_index" / "resource_index" / "packages"
        if (index / "afsmc_pendulum").is_file():
            return Path(entry)
    pytest.skip("afsmc_pendulum is not installed on AMENT_PREFIX_PATH (colcon build first)")


def alive(pid: int) -> bool:
    """True while `pid` exists and is not a zombie."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False
    return state != "Z"


def group_members(pgid: int) -> list[int]:
    """Pids of the live processes in process group `pgid`."""
    members = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":
            members.append(int(stat.parent.name))
    return members


class Bringup:
    """`python -m pendulum_experiment.bringup ...` as a child; on exit it and every node it started die.

    Its stdout and stderr are read by threads while it runs, so a test can wait for one of bringup's
    own lines (`wait_until_running`) instead of guessing from the nodes' logs."""

    def __init__(self, env: dict[str, str], out: Path, *args: str) -> None:
        self.out = out
        env = dict(env)
        env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
        self.process = subprocess.Popen(
            [sys.executable, "-m", "pendulum_experiment.bringup", "--out", str(out), *args], env=env,
            cwd=out.parent, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            start_new_session=True)
        self._lines: dict[str, list[str]] = {"stdout": [], "stderr": []}
        self._readers = [threading.Thread(target=self._read, args=(stream, name), daemon=True)
                         for name, stream in (("stdout", self.process.stdout),
                                              ("stderr", self.process.stderr))]
        for reader in self._readers:
            reader.start()

    def _read(self, stream, name: str) -> None:
        for line in stream:
            self._lines[name].append(line)

    @property
    def stdout(self) -> str:
        return "".join(self._lines["stdout"])

    @property
    def stderr(self) -> str:
        return "".join(self._lines["stderr"])

    def __enter__(self) -> Bringup:
        return self

    def wait(self, timeout: float = RUN_TIMEOUT) -> int:
        self.process.wait(timeout=timeout)
        for reader in self._readers:
            reader.join(timeout=10)
        return self.process.returncode

    def wait_until_running(self, timeout: float = RUN_TIMEOUT) -> None:
        """Return once bringup's `running` status event says its loop runs (every node up, the
        graph adopted as the run's); fail with bringup's output if it ended first."""
        from afsmc_common.status import last_event

        deadline = time.monotonic() + timeout
        while last_event(self.out / "status" / "bringup.jsonl", "running") is None:
            if self.process.poll() is not None:
                self.wait()
                raise AssertionError(f"bringup ended early (status {self.process.returncode}): "
                                     f"{self.stderr[-2000:]}")
            assert time.monotonic() < deadline, f"bringup's loop did not start: {self.stderr[-2000:]}"
            time.sleep(0.1)

    def node_pids(self) -> dict[str, int]:
        path = self.out / "nodes.json"
        if not path.is_file():
            return {}
        manifest = json.loads(path.read_text())
        return {name: manifest[name]["pid"] for name in PROCESSES if manifest.get(name, {}).get("pid")}

    def __exit__(self, *exc: object) -> None:
        if self.process.poll() is None:
            os.killpg(self.process.pid, signal.SIGKILL)
            self.wait()
        for pid in self.node_pids().values():  # a test that failed must not leave nodes behind
            for member in group_members(pid):
                os.kill(member, signal.SIGKILL)


def assert_no_process_left(run: Bringup) -> None:
    pids = run.node_pids()
    assert pids, "bringup wrote no nodes.json with the nodes' pids"
    left = {name: pid for name, pid in pids.items() if alive(pid) or group_members(pid)}
    assert not left, f"processes left behind: {left}"


def test_scenario_reaches_the_nodes_unchanged(tmp_path):
    """The params files bringup writes, read back by the nodes' own readers, give the scenario."""
    from afsmc_controller.node_parameters import config_from
    from pendulum_experiment.launch_plan import RunOptions, node_parameters, write_params_file
    from pendulum_sim.node_parameters import plant_config_from

    scenario = load_scenario("generic_orbit")
    params = node_parameters(scenario, 10.0, RunOptions())
    assert set(params) == set(NODES)
    read = {}
    for name, values in params.items():
        path = write_params_file(tmp_path / f"{name}.yaml", name, "/pendulum", values)
        read[name] = yaml.safe_load(path.read_text())[f"/pendulum/{name}"]["ros__parameters"]
    plant = {k: tuple(v) if isinstance(v, list) else v for k, v in read["pendulum_sim"].items()}
    assert plant_config_from(plant) == scenario.plant
    assert read["pendulum_sim"]["duration"] == 10.0 and read["pendulum_sim"]["mode"] == "lockstep"
    controller = {k: tuple(v) if isinstance(v, list) else v for k, v in read["afsmc_controller"].items()}
    assert config_from(controller) == scenario.controller
    assert {k: controller[f"nominal.{k}"] for k in scenario.nominal.as_dict()} == scenario.nominal.as_dict()
    assert read["orbit_reference"]["sample_period"] == scenario.timing.control_period
    assert read["orbit_reference"]["use_sim_time"]
    assert not read["afsmc_controller"].get("use_sim_time", False), "the controller needs no /clock"
    assert read["afsmc_controller"]["joint_states_reliability"] == "reliable"
    # /clock every 10 ms of sim time (the reference's only use of it), at every sample if asked
    assert read["pendulum_sim"]["clock_period"] == 0.01
    every = node_parameters(scenario, 10.0, RunOptions(clock_period=0.0))
    assert every["pendulum_sim"]["clock_period"] == 0.0
    from pendulum_experiment.bringup import main
    for bad in ("-0.01", "0.2", "nan"):
        assert main(["--clock-period", bad, "--duration", "1", "--quiet", "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()
    free = node_parameters(load_scenario("free"), 5.0, RunOptions())
    assert set(free) == {"pendulum_sim"}  # no controller, no reference: no such nodes


def test_lockstep_graph_equals_simulate_and_tracks_the_orbit(ros_env, tmp_path):
    duration = 5.0
    package_prefix(ros_env)
    assert (package_prefix(ros_env) / "lib" / "afsmc_pendulum" / "bringup").is_file()
    with Bringup(ros_env, tmp_path / "run", "--scenario", "generic_orbit",
                 "--duration", str(duration), "--mode", "lockstep") as run:
        code = run.wait()
        assert_no_process_left(run)
    assert code == 0, f"bringup failed ({code}): {run.stderr[-2000:]}"
    offline = simulate(load_scenario("generic_orbit"), duration)
    ros = read_trajectory(run.out / "trajectory.csv")
    assert list(ros) == list(COLUMNS)
    assert ros["t"].shape == offline.column("t").shape == (int(round(duration / 1e-3)) + 1,)
    assert np.array_equal(ros["t"], offline.column("t"))
    assert np.max(np.abs(ros["phi"] - offline.column("phi"))) <= 1e-9
    for name in COLUMNS:  # on one machine the graph reproduces the offline loop bit for bit
        np.testing.assert_allclose(ros[name], offline.column(name), rtol=0, atol=1e-9, err_msg=name)
    metrics = json.loads((run.out / "metrics.json").read_text())
    expected = run_metrics(offline)
    assert metrics.keys() == expected.keys()
    for key, value in expected.items():
        assert metrics[key] == pytest.approx(value, rel=1e-9, abs=1e-15), key
    # the orbit is tracked: large initial error, small in the second half
    error = ros["phi"] - ros["phi_ref"]
    second_half = ros["t"] >= duration / 2
    assert np.max(np.abs(error[ros["t"] <= 1.0])) > 0.5
    assert np.max(np.abs(error[second_half])) < 0.1
    assert math.sqrt(np.mean(error[second_half] ** 2)) < 0.05
    graph = json.loads((run.out / "graph.json").read_text())
    assert graph["plant"]["lockstep_timeouts"] == 0
    # a clean run: nothing kept out of the rows (the controller's last zero too is a run stamp)
    assert graph["foreign"]["publishers"] == [] and graph["foreign"]["messages"] == {}, graph["foreign"]
    assert "kept" not in run.stderr
    assert "rms tracking error" in run.stdout and "steps/s" in run.stdout
    check_the_status_events(run.out, duration, graph)
    check_the_run_bag(run.out, duration, metrics)


@pytest.mark.parametrize("scenario, args", [("free", ()), ("generic_orbit", ("--no-bag",))])
def test_an_uncontrolled_plant_and_a_run_without_a_bag_equal_simulate(ros_env, tmp_path, scenario, args):
    """The plant without a controller (bringup answers each sample with delta_l = 0) and a run
    without a bag (bringup's own node then records the streams and takes the rows from them)
    equal `simulate` bit for bit too."""
    duration = 2.0
    package_prefix(ros_env)
    with Bringup(ros_env, tmp_path / "run", "--scenario", scenario, "--duration", str(duration),
                 "--mode", "lockstep", *args) as run:
        code = run.wait()
        assert_no_process_left(run)
    assert code == 0, f"bringup failed ({code}): {run.stderr[-2000:]}"
    offline = simulate(load_scenario(scenario), duration)
    ros = read_trajectory(run.out / "trajectory.csv")
    assert ros["t"].shape == (int(round(duration / 1e-3)) + 1,)
    for i, name in enumerate(COLUMNS):
        np.testing.assert_array_equal(ros[name], offline.data[:, i], err_msg=name)
    assert (run.out / "run.mcap").is_file() == (not args)


def check_the_status_events(out: Path, duration: float, graph: dict) -> None:
    """What the processes said through their status files: the recorder met every stream before
    the run was let begin, the plant's first command came after that and its counters are the
    run's, bringup's result is 0 after its running event."""
    from afsmc_common.status import find_events, last_event

    status = out / "status"
    running = last_event(status / "bringup.jsonl", "running")
    result = last_event(status / "bringup.jsonl", "result")
    assert running is not None and result is not None and result["status"] == 0
    assert running["wall"] < result["wall"] and running["graph_up"] == pytest.approx(graph["graph_up"])
    matched = {e["topic"]: e["wall"] for e in find_events(status / "recorder.jsonl", "matched")}
    streams = ("/pendulum/joint_states", "/clock", "/pendulum/command", "/pendulum/controller_state")
    assert all(matched.get(topic, math.inf) <= running["wall"] for topic in streams), matched
    started = last_event(status / "pendulum_sim.jsonl", "started")
    assert started is not None and started["t"] == 0.0 and started["wall"] >= running["wall"]
    assert graph["first_command"] == pytest.approx(running["graph_up"] + started["wall"] - running["wall"],
                                                   abs=0.05)
    finished = last_event(status / "pendulum_sim.jsonl", "finished")
    assert finished["steps"] == round(duration / 1e-3) and finished["lockstep_timeouts"] == 0
    exit_ = last_event(status / "afsmc_controller.jsonl", "exit")
    assert exit_["commands"] >= finished["steps"] and graph["commands"]["published"] == exit_["commands"]
    wrote = last_event(status / "recorder.jsonl", "wrote")
    # (a recorder starved of CPU may drop /clock messages, a keep-last stream: `dropped`)
    assert wrote["path"] == str(out / "run.mcap")
    for topic in ("/pendulum/joint_states", "/pendulum/command", "/pendulum/controller_state"):
        assert wrote["messages"][topic] >= finished["steps"] + 1, topic


def check_the_run_bag(out: Path, duration: float, metrics: dict) -> None:
    """The run's bag: read by rosbags, every sample there, the report's metrics equal bringup's,
    and a fresh controller fed its measurements reproduces its commands."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    from pendulum_bag.bag_data import load_run
    from pendulum_experiment.replay import replay
    from pendulum_experiment.report import run_metrics as bag_metrics

    samples = int(round(duration / 1e-3)) + 1
    with AnyReader([out / "run.mcap"], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        counts = {c.topic: 0 for c in reader.connections}
        stamps = {c.topic: set() for c in reader.connections}
        for connection, _, raw in reader.messages():
            message = reader.deserialize(raw, connection.msgtype)
            counts[connection.topic] += 1
            if connection.msgtype == "sensor_msgs/msg/JointState":
                stamps[connection.topic].add(message.header.stamp.sec * 10**9 + message.header.stamp.nanosec)
    for topic in ("/pendulum/joint_states", "/pendulum/command", "/pendulum/controller_state"):
        assert len(stamps[topic]) >= samples, (topic, len(stamps[topic]))  # every sample answered
    assert counts["/pendulum/reference"] >= 1 and counts["/clock"] >= 1
    run = load_run(out / "run.mcap")
    from_bag = bag_metrics(run)
    assert from_bag["window"] == metrics["window"]
    for key in ("rms_tracking_error", "max_tracking_error", "rms_command", "control_energy"):
        assert from_bag[key] == pytest.approx(metrics[key], rel=1e-12), key
    replayed = replay(out / "run.mcap")
    assert replayed.recorded.size == samples and replayed.max_difference <= 1e-9
    # every sample's reference is in the bag's windows (the first window waited for the recorder)
    assert replayed.reference_from_controller_state == 0 and replayed.unanswered == 0


def test_realtime_run_reports_the_plant_latency(ros_env, tmp_path):
    package_prefix(ros_env)
    duration = 3.0
    with Bringup(ros_env, tmp_path / "run", "--duration", str(duration), "--mode", "realtime") as run:
        code = run.wait()
        assert code == 0, f"bringup failed ({code}): {run.stderr[-2000:]}"
        assert_no_process_left(run)
    latency = json.loads((run.out / "latency.json").read_text())
    plant = latency["plant"]
    assert plant["periods"] == int(round(duration / 1e-3))
    assert 0.0 < plant["median"] <= plant["p99"] < 1.0
    assert 0.0 <= plant["late_share"] <= 1.0
    rows = read_trajectory(run.out / "trajectory.csv")
    assert rows["t"][-1] == pytest.approx(duration)
    assert np.all(np.diff(rows["t"]) > 0)
    assert "command latency" in run.stdout


def start_running(env: dict[str, str], out: Path) -> Bringup:
    """A long lockstep bringup, returned once its loop runs (all three nodes up)."""
    run = Bringup(env, out, "--duration", "600", "--mode", "lockstep")
    run.wait_until_running()
    time.sleep(1.5)
    return run


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_interrupted_bringup_stops_every_node(ros_env, tmp_path, signum):
    package_prefix(ros_env)
    with start_running(ros_env, tmp_path / "run") as run:
        run.process.send_signal(signum)
        code = run.wait(timeout=60)
        assert code == 128 + signum, run.stderr[-2000:]
        assert "interrupted" in run.stderr.splitlines()[-1]
        assert_no_process_left(run)
        assert not (run.out / "trajectory.csv").exists()


def test_nodes_die_with_a_killed_bringup(ros_env, tmp_path):
    """SIGKILL gives bringup no chance to stop the nodes: the kernel's parent-death signal does."""
    package_prefix(ros_env)
    if shutil.which("setpriv") is None:
        pytest.skip("util-linux setpriv is not installed")
    with start_running(ros_env, tmp_path / "run") as run:
        pids = run.node_pids()
        run.process.kill()
        run.wait(timeout=30)
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and any(alive(pid) for pid in pids.values()):
            time.sleep(0.2)
        assert_no_process_left(run)


def test_a_plant_killed_in_a_realtime_bringup_leaves_delta_l_zero_in_the_bag(ros_env, tmp_path):
    """SIGKILL the plant of a realtime bringup mid-run, as a rig's driver dies: bringup keeps the
    others up while the bag records their reaction, then ends with status 1 naming the plant;
    the bag (readable by rosbags) ends on delta_l = 0, only zeros once the first zero is sent
    (about the watchdog time after the last sample, both send times: the bag's publish_time),
    at the control rate, with stale = 1."""
    from mcap.reader import make_reader
    from rclpy.serialization import deserialize_message
    from rosbags.highlevel import AnyReader
    from sensor_msgs.msg import JointState

    from afsmc_common.codec import JointStateLayout, header_stamp_ns
    from afsmc_common.status import last_event
    from pendulum_experiment.run_rows import format_commands
    from pendulum_experiment.watchdog import watchdog_reaction

    package_prefix(ros_env)
    watchdog = 0.05  # the controller's default watchdog_timeout [s]
    # plant and controller under SCHED_FIFO where the machine allows it, as on a rig (else
    # they warn and run with normal scheduling; the bounds below hold either way)
    with Bringup(ros_env, tmp_path / "run", "--duration", "600", "--mode", "realtime",
                 "--realtime-priority", "50", "--cpu-latency", "0") as run:
        run.wait_until_running()
        time.sleep(2.0)  # two seconds of control
        os.kill(run.node_pids()["pendulum_sim"], signal.SIGKILL)
        code = run.wait()
        assert code == 1, run.stderr[-2000:]
        last = run.stderr.strip().splitlines()[-1]
        assert "node pendulum_sim exited with status -9" in last and "run.mcap" in last, last
        assert_no_process_left(run)
    for node in ("pendulum_sim", "afsmc_controller"):  # FIFO asked for, and said how it went
        text = (run.out / "logs" / f"{node}.log").read_text(errors="replace")
        assert ("running with SCHED_FIFO priority 50" in text
                or "cannot use SCHED_FIFO priority 50" in text), node
        assert ("holding every CPU's wake-up latency at most 0 us" in text
                or "cannot hold a CPU wake-up latency limit of 0 us" in text), node
    assert not (run.out / "trajectory.csv").exists()
    bag = run.out / "run.mcap"
    samples, stamps, commands, signals_sent = [], set(), [], []
    command_layout = JointStateLayout(["string_actuator"], positions=1)
    with open(bag, "rb") as handle:
        for _, channel, message in make_reader(handle).iter_messages(log_time_order=False):
            if channel.topic == "/pendulum/joint_states":
                samples.append(message.publish_time)
                stamps.add(header_stamp_ns(message.data))
            elif channel.topic == "/pendulum/command":
                commands.append((message.publish_time, command_layout.decode(message.data)[1][0]))
            elif channel.topic == "/pendulum/controller_state":
                signals_sent.append((message.publish_time, message.data))
    # bringup says how many of the commands the controller published (its own count, at its
    # clean stop) the bag holds; these are the controller's and the bag's own figures (the very
    # last, the delta_l = 0 it publishes inside its own teardown, may go with its writer)
    counted = json.loads((run.out / "graph.json").read_text())["commands"]
    assert format_commands(counted) in last
    controller_exit = last_event(run.out / "status" / "afsmc_controller.jsonl", "exit")
    assert counted["published"] == controller_exit["commands"]
    assert counted["in_bag"] == len(commands) and counted["missing"] == max(
        0, counted["published"] - len(commands)), counted
    with AnyReader([bag]) as reader:  # an independent reader decodes the whole bag
        decoded = sum(1 for c, _, raw in reader.messages() if reader.deserialize(raw, c.msgtype))
    assert decoded >= len(samples) + len(commands) + len(signals_sent)
    # the loop ran before the kill: distinct sample stamps (the re-sends before the start share
    # one); a host starved of CPU runs fewer of the 2000 periods the two seconds hold
    assert len(stamps) > 200, f"the loop ran only {len(stamps)} samples before the kill"
    reaction = watchdog_reaction(samples, commands)
    assert reaction.ends_on_zero, "the bag ends on delta_l = 0"
    assert reaction.zeros_only, "only zeros once the watchdog acts"
    delay = reaction.delay
    print(f"{len(stamps)} samples; last sample sent -> first delta_l = 0 sent: {delay * 1e3:.1f} ms "
          f"(watchdog_timeout {watchdog * 1e3:.0f} ms); {reaction.zeros} zeros, median interval "
          f"{reaction.median_zero_interval * 1e3:.3f} ms")
    # the zero leaves at the last watchdog check before the timeout; a host that stalls the
    # controller's process delays that check, so the bound here has slack (bench/faults.py
    # measures the delays of repeated kills against the watchdog time)
    assert 0.0 < delay <= watchdog + 0.05
    # at the control rate (1 ms), stalls of a busy host aside
    assert 0.5e-3 <= reaction.median_zero_interval <= 2e-3
    final = deserialize_message(max(signals_sent)[1], JointState)
    signals = dict(zip(final.name, final.position))
    assert signals["stale"] == 1.0 and signals["watchdog_trips"] >= 1.0


def fake_prefix(tmp_path: Path, real: Path, replace: dict[str, str | None]) -> Path:
    """An ament prefix with afsmc_pendulum whose executables are the real ones, except that each
    name in `replace` is the given shell script (or absent for None)."""
    prefix = tmp_path / "prefix"
    index = prefix / "share" / "ament_index" / "resource_index" / "packages"
    index.mkdir(parents=True)
    (index / "afsmc_pendulum").write_text("")
    lib = prefix / "lib" / "afsmc_pendulum"
    lib.mkdir(parents=True)
    version = f"python{sys.version_info.major}.{sys.version_info.minor}"
    (prefix / "lib" / version).mkdir()
    (prefix / "lib" / version / "site-packages").symlink_to(real / "lib" / version / "site-packages")
    for name in PROCESSES:
        if name in replace:
            if replace[name] is not None:
                (lib / name).write_text(replace[name])
                (lib / name).chmod(0o755)
        else:
            (lib / name).symlink_to(real / "lib" / "afsmc_pendulum" / name)
    return prefix


def test_a_node_that_cannot_start_ends_bringup_clearly(ros_env, tmp_path):
    real = package_prefix(ros_env)
    script = "#!/bin/sh\necho 'afsmc_controller: cannot open the rig' >&2\nexit 3\n"
    env = dict(ros_env, AMENT_PREFIX_PATH=f"{fake_prefix(tmp_path, real, {'afsmc_controller': script})}"
                                          f"{os.pathsep}{Path(sys.prefix)}")
    started = time.monotonic()
    with Bringup(env, tmp_path / "run", "--duration", "5") as run:
        code = run.wait()
        assert code == 1, run.stderr
        last = run.stderr.strip().splitlines()[-1]
        assert "node afsmc_controller exited with status 3" in last
        assert "cannot open the rig" in last
        assert_no_process_left(run)
    assert time.monotonic() - started < 60.0  # no waiting out the graph timeout


def test_a_missing_executable_is_named(ros_env, tmp_path):
    real = package_prefix(ros_env)
    env = dict(ros_env, AMENT_PREFIX_PATH=f"{fake_prefix(tmp_path, real, {'orbit_reference': None})}"
                                          f"{os.pathsep}{Path(sys.prefix)}")
    with Bringup(env, tmp_path / "run", "--duration", "5") as run:
        code = run.wait(timeout=60)
    assert code == 1
    assert "no executable orbit_reference" in run.stderr.strip().splitlines()[-1]
    assert not run.node_pids()  # it looked every executable up before starting any node


def test_cpu_pinning_reaches_every_thread_and_a_bad_cpu_is_refused(ros_env, tmp_path):
    """pin_cpu pins every thread of a node's process (the middleware's too); a CPU this machine
    lacks leaves the affinity alone with a warning; bringup refuses such a --loop-cpu (exit 2)."""
    from pendulum_experiment.bringup import main

    cpu = max(os.sched_getaffinity(0))
    script = (
        "import os, rclpy\n"
        "from afsmc_common.runtime import apply_cpu_pinning\n"
        "rclpy.init(); node = rclpy.create_node('pinned')\n"
        f"ok = apply_cpu_pinning(node, {cpu})\n"
        "masks = {tuple(sorted(os.sched_getaffinity(int(t)))) for t in os.listdir('/proc/self/task')}\n"
        "bad = apply_cpu_pinning(node, 4095)\n"
        "print(ok, bad, sorted(masks), len(os.listdir('/proc/self/task')))\n"
        "node.destroy_node(); rclpy.try_shutdown()\n")
    out = subprocess.run([sys.executable, "-c", script], env={**ros_env, "PYTHONPATH": str(ROOT)},
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    ok, bad, masks, threads = out.stdout.split(maxsplit=3)
    assert ok == "True" and bad == "False"
    assert masks == f"[({cpu},)]", f"every one of {threads.strip()} threads on CPU {cpu}: {masks}"
    assert "cannot pin to CPU 4095" in out.stderr
    assert main(["--loop-cpu", "4095", "--duration", "1", "--quiet", "--out", str(tmp_path / "x")]) == 2


def test_a_cpu_latency_limit_is_held_reported_and_its_failure_warned(ros_env, tmp_path):
    """cpu_latency >= 0 holds the CPU wake-up latency limit for the process's life and says so
    in its `scheduling` status event; a device it cannot write leaves a warning and no limit;
    bringup refuses a --cpu-latency out of range (exit 2)."""
    from afsmc_common.cpu_latency import DEVICE
    from afsmc_common.status import ENVIRONMENT, last_event
    from pendulum_experiment.bringup import main

    writable = os.access(DEVICE, os.W_OK)
    script = (
        "import rclpy\n"
        "from afsmc_common import runtime\n"
        "from afsmc_common.cpu_latency import limit_in_force\n"
        "rclpy.init(); node = rclpy.create_node('held')\n"
        "ok = runtime.hold_cpu_latency_limit(node, 0)\n"
        "print(ok, limit_in_force(), flush=True)\n"
        "runtime.CPU_LATENCY.release(); runtime.CPU_LATENCY.device = '/nonexistent/cpu_dma_latency'\n"
        "print(runtime.hold_cpu_latency_limit(node, 0), runtime.hold_cpu_latency_limit(node, -1))\n"
        "node.destroy_node(); rclpy.try_shutdown()\n")
    events = tmp_path / "held.jsonl"
    out = subprocess.run([sys.executable, "-c", script],
                         env={**ros_env, "PYTHONPATH": str(ROOT), ENVIRONMENT: str(events)},
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    (ok, in_force), (failed, not_asked) = (line.split() for line in out.stdout.splitlines())
    assert (failed, not_asked) == ("False", "False")
    assert "cannot hold a CPU wake-up latency limit of 0 us (/nonexistent/cpu_dma_latency)" in out.stderr
    last = last_event(events, "scheduling")
    assert last["cpu_latency"] == -1 and "cannot hold" in last["reason"]
    if writable:
        assert ok == "True" and in_force == "0", "the kernel had the limit while the node held it"
        assert "holding every CPU's wake-up latency at most 0 us" in out.stderr
        held = [json.loads(line) for line in events.read_text().splitlines()][0]
        assert held["event"] == "scheduling" and held["cpu_latency"] == 0 and held["reason"] == ""
    else:
        assert ok == "False" and f"cannot hold a CPU wake-up latency limit of 0 us ({DEVICE})" in out.stderr
    for bad in ("-2", "1000001"):
        assert main(["--cpu-latency", bad, "--duration", "1", "--quiet", "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize(("bag", "record", "command", "state"),
                         [(True, False, 2, 1), (False, True, 1, 1), (False, False, 1, 0)])
def test_the_controller_waits_for_every_listener_of_its_streams(bag, record, command, state):
    """bringup's controller answers once the plant and the bag's recorder have met command, and
    the recorder (or bringup's own recording) controller_state: a recorder whose subscription
    met the controller's writer before the writer met it would lose the first messages."""
    from pendulum_experiment.launch_plan import RunOptions, node_parameters

    params = node_parameters(load_scenario("generic_orbit"), 1.0, RunOptions(bag=bag, record=record))
    controller = params["afsmc_controller"]
    assert (controller["wait_for_command_subscribers"], controller["wait_for_state_subscribers"]) == (
        command, state)


def test_scenarios_the_graph_cannot_run_are_refused_by_name(tmp_path, monkeypatch):
    """A scenario setting that no node declares (here: a plant node without the sensor's delay
    line) is refused by name before anything starts, exit 2, rather than run differently."""
    from pendulum_experiment import launch_plan
    from pendulum_experiment.bringup import main
    from pendulum_experiment.launch_plan import RunOptions, UnsupportedScenario, node_parameters

    tables = launch_plan._node_tables()

    def without_delay_line():
        return {**tables, "pendulum_sim": {name: spec for name, spec in tables["pendulum_sim"].items()
                                           if name != "sensor.delay_periods"}}
    monkeypatch.setattr(launch_plan, "_node_tables", without_delay_line)
    with pytest.raises(UnsupportedScenario, match="sensor.delay_periods"):
        node_parameters(load_scenario("rig_rehearsal"), 5.0, RunOptions())
    assert main(["--scenario", "rig_rehearsal", "--duration", "1", "--quiet", "--out", str(tmp_path)]) == 2
    assert not any(tmp_path.iterdir())  # refused before anything was started or written


@pytest.mark.ros
@pytest.mark.parametrize("delay_periods", [0, 2])
def test_rows_of_a_delayed_sensor_are_simulates(delay_periods):
    """bringup's rows from what its recording holds (true_state(t_k), controller_state of the
    measurement stamps, the streamed windows) equal `simulate`'s rows for a sensor delay of d
    periods: rows k < d with the held zero, row k with the answer to t_k-d, the last rows."""
    from dataclasses import replace

    from afsmc_common.codec import JointStateLayout, encode_window
    from pendulum_experiment.run_rows import Recording, assemble_rows

    base = load_scenario("rig_rehearsal")
    scenario = replace(base, plant=replace(base.plant, sensor=replace(base.plant.sensor,
                                                                      delay_periods=delay_periods)))
    duration = 0.05
    result = simulate(scenario, duration)
    stamps = [scenario.timing.stamp_ns(k) for k in range(len(result.data))]
    true_layout = JointStateLayout(["pendulum"], positions=1, velocities=1)
    names = ["phi_ref", "phi_dot_ref", "phi_ddot_ref", "delta_l", "s", "p_hat"]
    state_layout = JointStateLayout(names, positions=len(names))
    recording = Recording()
    column = {name: result.column(name) for name in COLUMNS}
    for k, stamp in enumerate(stamps):
        recording.true_state[stamp] = true_layout.encode(stamp, (column["phi"][k],), (column["phi_dot"][k],))
        if k >= delay_periods:  # step k answered the measurement of t_k-d
            answered = stamps[k - delay_periods]
            recording.controller_state[answered] = state_layout.encode(answered, (
                math.nan, math.nan, math.nan, column["delta_l"][k], column["s"][k], column["p_hat"][k]))
    offsets = [stamp - stamps[0] for stamp in stamps]
    recording.references.append(encode_window(stamps[0], "pendulum", offsets, column["phi_ref"],
                                              column["phi_dot_ref"], column["phi_ddot_ref"]))
    rows = assemble_rows(recording, stamps, controller=True, reference=True,
                         delay_periods=delay_periods, true_state=True)
    assert not (rows.missing_states or rows.missing_controller or rows.missing_reference)
    if delay_periods == 0:  # the reference then comes from controller_state: here NaN
        np.testing.assert_array_equal(rows.data[:, [0, 1, 2, 6, 7, 8]], result.data[:, [0, 1, 2, 6, 7, 8]])
    else:
        np.testing.assert_array_equal(rows.data, result.data)
        assert np.all(rows.data[:delay_periods, 6] == 0.0) and np.all(np.isnan(rows.data[:delay_periods, 7]))
    # a window that does not cover a sample leaves that row out, named
    recording.references = [encode_window(stamps[0], "pendulum", offsets[:-1], column["phi_ref"][:-1],
                                          column["phi_dot_ref"][:-1], column["phi_ddot_ref"][:-1])]
    rows = assemble_rows(recording, stamps, controller=True, reference=True, delay_periods=2,
                         true_state=True)
    assert rows.missing_reference == [stamps[-1]]


def test_rig_rehearsal_bringup_equals_simulate(ros_env, tmp_path):
    """The rig's sensor (1440 counts, angle only, noise, 1 ms delay) and actuator through the
    nodes in lockstep: bringup's rows (the true state from the plant's true_state, the command
    that answers the delayed measurement) and metrics equal `simulate`'s, the bag holds the
    true state of every sample beside the measurements."""
    from mcap.reader import make_reader

    package_prefix(ros_env)
    duration = 3.0
    scenario = load_scenario("rig_rehearsal")
    assert scenario.plant.sensor.delay_periods == 1
    with Bringup(ros_env, tmp_path / "run", "--scenario", "rig_rehearsal", "--duration", str(duration),
                 "--mode", "lockstep") as run:
        code = run.wait()
        assert code == 0, f"bringup failed ({code}): {run.stderr[-2000:]}"
        assert_no_process_left(run)
    rows = read_trajectory(run.out / "trajectory.csv")
    offline = simulate(scenario, duration)
    assert len(rows["t"]) == offline.data.shape[0] == round(duration / 1e-3) + 1
    for i, name in enumerate(COLUMNS):
        np.testing.assert_array_equal(rows[name], offline.data[:, i], err_msg=name)
    expected = run_metrics(offline)
    assert json.loads((run.out / "metrics.json").read_text()) == json.loads(json.dumps(expected))
    from afsmc_common.codec import header_stamp_ns

    recorded: dict[str, set[int]] = {}
    with open(run.out / "run.mcap", "rb") as handle:
        for _, channel, message in make_reader(handle).iter_messages():
            recorded.setdefault(channel.topic, set()).add(header_stamp_ns(message.data))
    stamps = {scenario.timing.stamp_ns(k) for k in range(len(rows["t"]))}
    assert recorded["/pendulum/true_state"] == stamps, "the bag has the true state of every sample"
    assert recorded["/pendulum/joint_states"] == stamps - {max(stamps)}  # the delay line took one
    # the report from the bag draws the true state over the run's window: per measurement stamp
    # (the command that answers it there, not a period later), so close to bringup's figures
    from pendulum_bag.bag_data import load_run
    from pendulum_experiment.report import run_metrics as bag_metrics

    run_of_bag = load_run(run.out / "run.mcap")
    assert run_of_bag.state_source == "true_state"
    reported = bag_metrics(run_of_bag)
    assert reported["window"] == expected["window"]
    assert reported["rms_tracking_error"] == pytest.approx(expected["rms_tracking_error"], rel=1e-3)
