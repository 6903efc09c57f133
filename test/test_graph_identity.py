"""One graph per ROS domain, and a run that says what it lost.

Plain calls first (no ROS): the domain lock, the census of the graph (what is another graph's),
the sample streams that keep foreign messages out of the rows, the reason a dead node gives,
the short-message stamp. Then whole bringups, each on the ros_env fixture's domain:

- two bringups 1 s apart on one domain: the second refuses at once (exit 3, a message that says
  what to do), the first equals `simulate` bit for bit;
- a plant and a reference started by hand before bringup: bringup refuses (exit 3), naming them;
- a publisher in another namespace sends controller_state samples ahead of and behind the run,
  and a 4-byte message on joint_states, into a lockstep run: it still equals `simulate` bit for
  bit and graph.json counts what was kept out;
- SIGINT during the drain after the run: status 130, every node stopped, the bag whole;
- a controller killed mid-run: bringup says how many of the commands the plant received are
  in the bag, and the figures are the bag's and the plant's own.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from test_graph import (
    RUN_TIMEOUT,
    Bringup,
    alive,
    assert_no_process_left,
    group_members,
    package_prefix,
)

from pendulum_experiment.closed_loop import COLUMNS, read_trajectory, simulate
from pendulum_experiment.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
MS = 1_000_000


# --- plain calls ----------------------------------------------------------------------------------

def test_a_domain_lock_is_held_once_and_names_its_holder(tmp_path):
    from pendulum_experiment.graph_identity import DomainBusy, claim_free_domain, lock_domain

    first = lock_domain(7, "bringup pid 1 (writing runs/a)", tmp_path)
    with pytest.raises(DomainBusy, match=r"bringup pid 1 \(writing runs/a\)"):
        lock_domain(7, "bringup pid 2", tmp_path)
    # another process sees it held too, and it is free again once released
    probe = ("import sys; from pathlib import Path; "
             "from pendulum_experiment.graph_identity import lock_domain, DomainBusy\n"
             "try:\n    lock_domain(7, 'child', Path(sys.argv[1]))\nexcept DomainBusy as e:\n"
             "    print('busy', e)\nelse:\n    print('free')\n")
    held = subprocess.run([sys.executable, "-c", probe, str(tmp_path)], capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=60)
    assert held.stdout.startswith("busy bringup pid 1"), held.stdout + held.stderr
    # auto: the next free one of the candidates, wrapping from the start index
    other = claim_free_domain([7, 8, 9], "auto", tmp_path)
    assert other.domain_id == 8
    assert claim_free_domain([7, 8, 9], "auto", tmp_path, start=2).domain_id == 9
    with pytest.raises(DomainBusy, match="every ROS domain in 7..8"):
        claim_free_domain([7, 8], "auto", tmp_path)
    first.release()
    again = lock_domain(7, "again", tmp_path)
    assert again.domain_id == 7
    freed = subprocess.run([sys.executable, "-c", probe, str(tmp_path)], capture_output=True, text=True,
                           env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=60)
    assert freed.stdout.startswith("busy again")  # the lock of the process that holds it now
    again.release()


def test_domain_ids_are_checked():
    from pendulum_experiment.graph_identity import parse_domain_id

    assert parse_domain_id(" 42 ") == 42 and parse_domain_id("0") == 0 and parse_domain_id("232") == 232
    for bad in ("233", "-1", "auto", "4.5", ""):
        with pytest.raises(ValueError, match="domain id"):
            parse_domain_id(bad)


def _census():
    from pendulum_experiment.graph_identity import GraphCensus

    own = ["/pendulum/pendulum_sim", "/pendulum/afsmc_controller", "/pendulum/bringup_recorder"]
    topics = ["/pendulum/joint_states", "/pendulum/command", "/clock"]
    census = GraphCensus("/pendulum", own, topics, exclusive=["/pendulum/command"])
    census.mark_started("/pendulum/bringup_recorder")
    return census


def test_the_census_tells_another_graph_from_the_run():
    from pendulum_experiment.graph_identity import Endpoint

    plant, controller = "/pendulum/pendulum_sim", "/pendulum/afsmc_controller"
    census = _census()
    # before anything started: a node in the namespace, or under one of the run's names, is another graph's
    found = census.review(["/pendulum/bringup_recorder", plant, "/pendulum/rqt"], [], running=False)
    assert found.intruders == [f"{plant} (not started by this run)",
                               "/pendulum/rqt (not started by this run)"]
    assert census.review(["/pendulum/bringup_recorder", "/other/pendulum_sim", "/rosout_node"], [],
                         running=False).intruders == []  # other namespaces are not the run's
    census.mark_started(plant)
    census.mark_started(controller)
    ours = [Endpoint("/pendulum/joint_states", plant, "aa"), Endpoint("/clock", plant, "ab"),
            Endpoint("/pendulum/command", controller, "ac")]
    nodes = ["/pendulum/bringup_recorder", plant, controller]
    census.adopt(nodes, ours)
    assert census.own_gids == {"aa", "ab", "ac"}
    assert census.review(nodes, ours, running=True).intruders == []
    # a publisher whose node the graph does not name yet is judged later
    unnamed = Endpoint("/pendulum/command", "", "ff")
    assert census.review(nodes, [*ours, unnamed], running=True).intruders == []
    # a harness in another namespace on joint_states and /clock: reported once, not fatal
    harness = [Endpoint("/pendulum/joint_states", "/intruder/harness", "b1"),
               Endpoint("/clock", "/intruder/harness", "b2")]
    found = census.review([*nodes, "/intruder/harness"], [*ours, *harness], running=True)
    assert found.intruders == [] and [e.gid for e in found.new_foreign] == ["b1", "b2"]
    assert census.review([*nodes, "/intruder/harness"], [*ours, *harness], running=True).new_foreign == []
    # ...but on command (the plant takes the first command for its stamp) it is
    found = census.review([*nodes, "/intruder/harness"],
                          [*ours, Endpoint("/pendulum/command", "/intruder/harness", "b3")], running=True)
    assert found.intruders == ["/intruder/harness (publishing /pendulum/command)"]
    # a second plant of the run's name: by the node count, and by a publisher the run did not adopt
    assert census.review([*nodes, plant], ours, running=True).intruders == [f"a second node named {plant}"]
    assert census.review(nodes, [*ours, Endpoint("/pendulum/joint_states", plant, "cc")],
                         running=True).intruders == [f"a second node named {plant}"]
    # a node of another name in the namespace that publishes nothing of the loop: a visitor
    found = census.review([*nodes, "/pendulum/echo"], ours, running=True)
    assert found.intruders == [] and found.visitors == ["/pendulum/echo"]


def test_adoption_waits_for_a_name_that_is_on_the_graph_once():
    from pendulum_experiment.graph_identity import Endpoint

    plant = "/pendulum/pendulum_sim"
    census = _census()
    census.mark_started(plant)
    two = [Endpoint("/pendulum/joint_states", plant, "aa"), Endpoint("/pendulum/joint_states", plant, "bb")]
    census.adopt(["/pendulum/bringup_recorder", plant, plant], two)
    assert census.own_gids == set()  # which of the two is the run's cannot be told
    found = census.review(["/pendulum/bringup_recorder", plant, plant], two, running=False)
    assert found.intruders == [f"a second node named {plant}"]


def test_the_enclave_tells_a_node_started_by_hand_from_the_runs_own():
    """Once the run started its nodes, a node of one of the run's names is the run's only in the
    run's enclave (a node started by hand has "/"), whether it is listed beside the run's own
    or in its place; an enclave the graph does not know yet ("") is judged once it does."""
    from pendulum_experiment.graph_identity import GraphCensus, run_enclave

    plant, reference = "/pendulum/pendulum_sim", "/pendulum/orbit_reference"
    ours = run_enclave("1f2e3d")
    assert ours == "/afsmc_pendulum/run_1f2e3d"
    for token in ("", "a/b", "run-1", "ä"):
        with pytest.raises(ValueError):
            run_enclave(token)
    census = GraphCensus("/pendulum", [plant, reference, "/pendulum/bringup_recorder"],
                         ["/pendulum/joint_states"], enclave=ours)
    for node in (plant, reference, "/pendulum/bringup_recorder"):
        census.mark_started(node)
    nodes = ["/pendulum/bringup_recorder", plant, reference]
    assert census.review(nodes, [], running=False, enclaves=[ours, ours, ours]).intruders == []
    assert census.review(nodes, [], running=False, enclaves=[ours, ours, ""]).intruders == []
    # a plant started by hand before bringup, seen only once the run started its own plant (not listed yet)
    found = census.review(nodes, [], running=False, enclaves=[ours, "/", ours])
    assert found.intruders == [f"{plant} (not started by this run)"]
    # both listed, the run's and the stray one: the stray one is named, not the run's
    found = census.review([*nodes, plant], [], running=False, enclaves=[ours, ours, ours, "/"])
    assert found.intruders == [f"{plant} (not started by this run)"]
    # another bringup's run (another token) is another graph too; while the loop runs, a second node
    other = run_enclave("aaaa")
    found = census.review([*nodes, reference], [], running=True, enclaves=[ours, ours, ours, other])
    assert found.intruders == [f"a second node named {reference}"]
    # without enclaves the census judges by names and start order alone: the stray plant listed
    # in the place of the run's own would be taken for it
    assert census.review(nodes, [], running=False).intruders == []
    assert census.review([*nodes, plant], [], running=False).intruders == [f"a second node named {plant}"]


def test_a_shared_stream_keeps_only_the_runs_samples():
    from pendulum_experiment.graph_identity import SampleStream

    grid = [k * MS for k in range(10)]
    stream = SampleStream(grid)
    assert stream.offer(0, b"s0", shared=True) == "sample"
    assert stream.offer(0, b"s0", shared=True) == "repeat"       # the plant re-sends t0
    assert stream.offer(5 * MS, b"x5", shared=True) == "foreign"   # ahead of the stream
    assert stream.offer(1 * MS, b"s1", shared=True) == "sample"
    assert stream.offer(0, b"x0", shared=True) == "foreign"        # behind, other values
    assert stream.offer(1500_000, b"xx", shared=True) == "foreign"  # off the grid
    assert stream.offer(99 * MS, b"xx", shared=True) == "foreign"   # after the run
    for k in range(2, 6):
        assert stream.offer(k * MS, f"s{k}".encode(), shared=True) == "sample"
    assert stream.samples[5 * MS] == b"s5" and stream.foreign == 4 and stream.ambiguous == []
    # a foreign copy of the newest sample time cannot be told from the run's
    assert stream.offer(5 * MS, b"x5", shared=True) == "foreign"
    assert stream.ambiguous == [5 * MS]
    # not shared: every sample time as it comes (a reader that fell behind may have lost some),
    # and its one publisher saying a sample time again (a controller's stale re-send) keeps the first
    alone = SampleStream(grid)
    assert [alone.offer(k * MS, b"a", shared=False) for k in (0, 1, 4, 3)] == ["sample"] * 4
    assert alone.offer(4 * MS, b"b", shared=False) == "restated" and alone.samples[4 * MS] == b"a"
    assert alone.newest == 4 * MS and alone.foreign == 0
    # shared again after a gap: the stream goes on from its newest sample
    assert alone.offer(5 * MS, b"a", shared=True) == "sample"
    assert alone.offer(7 * MS, b"a", shared=True) == "foreign"


def test_a_short_message_has_no_stamp():
    from afsmc_common.codec import header_stamp_ns, joint_state

    for data in (b"", b"\x00\x01\x00\x00", joint_state(5, ["p"], [1.0])[:11]):
        with pytest.raises(ValueError, match="no header stamp"):
            header_stamp_ns(data)
    assert header_stamp_ns(joint_state(5, ["p"], [1.0])[:12]) == 5


def test_a_dead_node_is_reported_by_its_reason_not_a_traceback(tmp_path):
    from afsmc_common.processes import ChildProcess

    def reason(text: str, name: str = "recorder") -> str:
        log = tmp_path / f"{name}.log"
        log.write_text(text)
        return ChildProcess(name, ["/usr/bin/setpriv", "--pdeathsig", "TERM", "--", f"/x/lib/{name}"],
                           log).reason()

    traceback = ('Traceback (most recent call last):\n  File "x.py", line 3, in <module>\n'
                 '    writer.close()\nOSError: [Errno 28] No space left on device\n')
    assert reason("recorder: disk full: /runs/x/run.mcap is readable up to t = 3.2 s\n" + traceback) \
        == "recorder: disk full: /runs/x/run.mcap is readable up to t = 3.2 s"
    assert reason(traceback + "[INFO] [1.0] [rclpy]: shutting down\n") == \
        "OSError: [Errno 28] No space left on device (traceback in the log)"
    assert reason("[INFO] [1.0] [pendulum.afsmc_controller]: up\n[FATAL] [1.1] [afsmc]: invalid "
                  "parameters: x\n[INFO] [1.2] [x]: bye\n", "afsmc_controller") \
        == "[FATAL] [1.1] [afsmc]: invalid parameters: x"
    assert reason("[INFO] last words\n") == "[INFO] last words"


def test_the_command_count_compares_the_controllers_with_the_bags(tmp_path):
    from afsmc_common.processes import ChildProcess
    from afsmc_common.status import StatusFile
    from pendulum_experiment.run_rows import command_accounting, format_commands

    logs = {}
    for name, counters in (("afsmc_controller", {"commands": 3251, "controller_states": 3250}),
                           ("pendulum_sim", {"steps": 10, "published_joint_states": 11,
                                             "commands_received": 3249})):
        StatusFile(tmp_path / f"{name}.jsonl").emit("exit", **counters)
        logs[name] = ChildProcess(name, [name], tmp_path / f"{name}.log", tmp_path / f"{name}.jsonl")
    counts = command_accounting(logs, None, "/pendulum")
    assert counts == {"published": 3251, "received_by_plant": 3249, "in_bag": None, "missing": None}
    assert "unknown" in format_commands(counts)
    assert format_commands({**counts, "in_bag": 3200, "missing": 51}) == \
        "the bag holds 3200 of the 3251 commands the controller published: 51 are not in it"
    # a killed controller leaves no count: the plant's is what was sent at least
    (tmp_path / "afsmc_controller.jsonl").unlink()
    StatusFile(tmp_path / "afsmc_controller.jsonl").emit("state", state="active")
    counts = command_accounting(logs, None, "/pendulum")
    assert counts["published"] is None and counts["received_by_plant"] == 3249
    assert format_commands({**counts, "in_bag": 3249, "missing": 0}) == \
        "the bag holds all the 3249 commands the plant received (the controller left no count)"


# --- whole graphs ---------------------------------------------------------------------------------

def _equals_simulate(out: Path, duration: float) -> None:
    offline = simulate(load_scenario("generic_orbit"), duration)
    ros = read_trajectory(out / "trajectory.csv")
    assert ros["t"].shape == (round(duration / 1e-3) + 1,)
    for i, name in enumerate(COLUMNS):  # bit for bit, on one machine
        np.testing.assert_array_equal(ros[name], offline.data[:, i], err_msg=name)


def test_two_bringups_on_one_domain_never_both_claim_a_mixed_run(ros_env, tmp_path):
    """A user who forgot ROS_DOMAIN_ID: the second bringup, 1 s after the first, refuses at once
    with status 3 and a message naming the domain, its holder and what to do; it started no node
    and wrote nothing. The first runs on alone and equals `simulate` bit for bit."""
    package_prefix(ros_env)
    duration = 3.0
    with Bringup(ros_env, tmp_path / "first", "--duration", str(duration)) as first:
        time.sleep(1.0)
        with Bringup(ros_env, tmp_path / "second", "--duration", str(duration)) as second:
            second_code = second.wait(timeout=60)
            still_running = first.process.poll() is None
        first_code = first.wait()
        assert_no_process_left(first)
    assert first_code == 0, first.stderr[-2000:]
    assert second_code == 3, second.stderr[-2000:]
    assert still_running, "the refusal came before the first run ended"
    line = second.stderr.strip().splitlines()[-1]
    domain = ros_env["ROS_DOMAIN_ID"]
    assert f"ROS_DOMAIN_ID {domain} is in use by bringup pid {first.process.pid}" in line, line
    assert "ROS_DOMAIN_ID=" in line and "--domain-id auto" in line
    assert not (tmp_path / "second").exists()  # refused before it wrote or started anything
    _equals_simulate(first.out, duration)
    graph = json.loads((first.out / "graph.json").read_text())
    assert graph["domain_id"] == int(domain) and graph["foreign"]["publishers"] == []


def test_a_stray_plant_and_reference_make_bringup_refuse(ros_env, tmp_path):
    """A plant and a reference started by hand (in bringup's namespace) before bringup: bringup
    refuses with status 3 and names them and the domain, writes no results and leaves no
    process behind (the stray nodes are the user's: bringup stops none of them, and its own
    nodes never met them)."""
    from node_harness import NodeProcess

    prefix = package_prefix(ros_env)
    exe = prefix / "lib" / "afsmc_pendulum"
    logs = tmp_path / "stray"
    logs.mkdir()
    with NodeProcess("pendulum_sim", ros_env, logs, executable=str(exe / "pendulum_sim")) as plant, \
            NodeProcess("orbit_reference", ros_env, logs, ["-p", "use_sim_time:=true"],
                        executable=str(exe / "orbit_reference")) as reference:
        deadline = time.monotonic() + 60
        while "waiting for the first command" not in plant.output() and time.monotonic() < deadline:
            time.sleep(0.2)
        assert "waiting for the first command" in plant.output(), plant.output()
        with Bringup(ros_env, tmp_path / "run", "--duration", "20") as run:
            code = run.wait()
            assert_no_process_left(run)
        # the stray nodes run on: the run's nodes waited at bringup's start gate and never
        # joined the domain (a plant waiting for its first command that saw a second plant of
        # its name would have ended itself)
        assert reference.process.poll() is None and plant.process.poll() is None, plant.output()
        joined = [name for name in ("pendulum_sim", "afsmc_controller", "orbit_reference")
                  if (run.out / "status" / f"{name}.jsonl").exists()
                  and (run.out / "status" / f"{name}.jsonl").read_text().strip()]
        assert joined == [], f"{joined} joined the domain before bringup refused it"
    assert code == 3, run.stderr[-3000:]
    line = run.stderr.strip().splitlines()[-1]
    domain = ros_env["ROS_DOMAIN_ID"]
    assert f"another graph is on ROS_DOMAIN_ID {domain}" in line, line
    assert "/pendulum/orbit_reference" in line or "/pendulum/pendulum_sim" in line
    assert "stopped before its loop ran" in line and "--domain-id auto" in line
    assert "determinis" not in run.stderr
    assert not (run.out / "trajectory.csv").exists() and not (run.out / "run.mcap").exists()


def test_foreign_samples_stay_out_of_the_rows_of_a_lockstep_run(ros_env, tmp_path):
    """A node in another namespace publishes, into a lockstep run, controller_state samples of
    the run's sample times 2 s ahead of it and 1 s behind it (other values), and a 4-byte raw
    message on joint_states. bringup neither dies nor takes them: the run equals `simulate` bit
    for bit, graph.json names the publisher and counts what was kept out and the malformed one."""
    from node_harness import Probe
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from afsmc_common.codec import JointStateLayout, header_stamp_ns

    package_prefix(ros_env)
    duration = 6.0
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    names = ["phi_ref", "phi_dot_ref", "phi_ddot_ref", "delta_l", "s", "p_hat"]
    layout = JointStateLayout(names, positions=len(names))
    with Probe(ros_env, "harness") as probe, \
            Bringup(ros_env, tmp_path / "run", "--duration", str(duration)) as run:
        probe.node.get_logger().info("harness up")
        assert probe.node.get_namespace() == "/"
        states = probe.node.create_publisher(JointState, "/pendulum/controller_state", qos)
        measurements = probe.node.create_publisher(JointState, "/pendulum/joint_states", qos)
        heard = probe.listen(JointState, "/pendulum/joint_states", qos, raw=True)
        sent, short_sent = 0, False
        deadline = time.monotonic() + RUN_TIMEOUT
        while run.process.poll() is None and time.monotonic() < deadline:
            probe.spin_for(0.2)
            stamps = [header_stamp_ns(d) for d in heard[-5:] if len(d) >= 12]
            if not stamps or max(stamps) < 0.5e9:
                continue
            now = max(stamps) - max(stamps) % MS
            for stamp in (now + 2000 * MS, now - 1000 * MS):
                if 0 <= stamp <= duration * 1e9:
                    states.publish(layout.encode(stamp, (9.0, 9.0, 9.0, 0.5, 9.0, 9.0), ()))
                    sent += 1
            # once every subscriber on the graph (the recorder's too) matched the harness: a
            # participant that was there before the run's may be discovered up to 3 s later
            matched = measurements.get_subscription_count()
            if not short_sent and matched >= max(3, probe.node.count_subscribers("/pendulum/joint_states")):
                measurements.publish(b"\x00\x01\x00\x00")
                short_sent = True
        code = run.wait()
        assert_no_process_left(run)
    assert code == 0, run.stderr[-3000:]
    assert sent >= 4 and short_sent, "the harness published during the run"
    _equals_simulate(run.out, duration)
    graph = json.loads((run.out / "graph.json").read_text())
    publishers = {(p["node"], p["topic"]) for p in graph["foreign"]["publishers"]}
    assert ("/harness", "/pendulum/controller_state") in publishers, graph["foreign"]
    assert graph["foreign"]["messages"].get("controller_state", 0) >= 1
    assert graph["malformed"] == {"joint_states": 1}
    assert "kept" in run.stderr and "/harness on /pendulum/controller_state" in run.stderr


def test_a_signal_during_the_drain_ends_bringup_with_128_plus_it(ros_env, tmp_path):
    """SIGINT after the last sample, while the recorders catch up: status 130, every node
    stopped, no results claimed, and the bag whole (its summary written; rosbags reads it)."""
    from rosbags.highlevel import AnyReader

    package_prefix(ros_env)
    err = tmp_path / "bringup.err"
    env = {**ros_env, "PYTHONPATH": os.pathsep.join([str(ROOT), *filter(None, [ros_env.get("PYTHONPATH")])])}
    with open(err, "w") as stderr:
        command = [sys.executable, "-m", "pendulum_experiment.bringup", "--out", str(tmp_path / "run"),
                   "--duration", "1"]
        process = subprocess.Popen(command, env=env, cwd=tmp_path, stdout=subprocess.DEVNULL,
                                   stderr=stderr, start_new_session=True)
        try:
            deadline = time.monotonic() + RUN_TIMEOUT
            while process.poll() is None and "samples in; the recorders catch up" not in err.read_text() \
                    and time.monotonic() < deadline:
                time.sleep(0.05)
            assert process.poll() is None, err.read_text()[-2000:]
            process.send_signal(signal.SIGINT)
            code = process.wait(timeout=60)
        finally:
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGKILL)
                process.wait()
    text = err.read_text()
    assert code == 128 + signal.SIGINT, text[-2000:]
    assert "interrupted by SIGINT while the recorders caught up" in text.strip().splitlines()[-1]
    manifest = json.loads((tmp_path / "run" / "nodes.json").read_text())
    pids = [entry["pid"] for name, entry in manifest.items() if name != "environment"]
    assert pids and not [pid for pid in pids if alive(pid) or group_members(pid)]
    assert not (tmp_path / "run" / "trajectory.csv").exists()
    with AnyReader([tmp_path / "run" / "run.mcap"]) as reader:
        decoded = sum(1 for c, _, raw in reader.messages() if reader.deserialize(raw, c.msgtype))
    assert decoded > 1000  # the whole 1 s run and more


def test_a_killed_controller_says_how_many_of_its_commands_the_bag_holds(ros_env, tmp_path):
    """SIGKILL the controller of a lockstep run: bringup ends with status 1 and one line that
    names it and says how many of the commands the plant received are in the bag; graph.json
    has the same figures, which are the plant's own count and the bag's."""
    from mcap.reader import make_reader

    from afsmc_common.status import last_event
    from pendulum_experiment.run_rows import format_commands

    package_prefix(ros_env)
    with Bringup(ros_env, tmp_path / "run", "--duration", "600") as run:
        run.wait_until_running()
        time.sleep(1.5)
        os.kill(run.node_pids()["afsmc_controller"], signal.SIGKILL)
        code = run.wait()
        assert_no_process_left(run)
    assert code == 1, run.stderr[-2000:]
    line = run.stderr.strip().splitlines()[-1]
    assert "node afsmc_controller exited with status -9" in line, line
    commands = json.loads((run.out / "graph.json").read_text())["commands"]
    assert format_commands(commands) in line
    received = last_event(run.out / "status" / "pendulum_sim.jsonl", "exit")["commands_received"]
    with open(run.out / "run.mcap", "rb") as handle:
        in_bag = sum(1 for _, channel, _ in make_reader(handle).iter_messages()
                     if channel.topic == "/pendulum/command")
    assert commands["published"] is None  # a killed controller leaves no count of its own
    assert commands["received_by_plant"] == received and commands["in_bag"] == in_bag
    assert commands["missing"] == max(0, received - in_bag)
    assert in_bag > 100  # 1.5 s of lockstep: 687 commands on a loaded CI host, ~3000 on a quiet one


def test_a_recorder_on_a_full_disk_is_reported_in_one_line(ros_env, tmp_path):
    """The run's directory on a small disk (an 8 MiB tmpfs; root only) that a 20 s run fills:
    the recorder stops on its own with the bag finished, and bringup ends with status 1 and one
    line that names it and says disk full, not a traceback fragment."""
    from test_bag_faults import _tmpfs

    package_prefix(ros_env)
    with _tmpfs(tmp_path / "disk", "8m") as disk:
        out = disk / "run"
        with Bringup(ros_env, out, "--duration", "20") as run:
            code = run.wait()
            assert_no_process_left(run)
        assert code == 1, run.stderr[-2000:]
        line = run.stderr.strip().splitlines()[-1]
        assert line.startswith("bringup: node recorder exited with status"), line
        assert "disk full" in line, line
        assert "Traceback" not in run.stderr and "File \"" not in line
        assert not (out / "trajectory.csv").exists()


def test_a_second_plant_of_one_name_refuses_to_start(ros_env, tmp_path):
    """Two plants /pendulum/pendulum_sim by hand, both waiting for a first command: one that
    finds the other exits with status 3 and one line that says why (which one finds the other
    first is up to discovery; a plant that runs already never checks)."""
    from node_harness import NodeProcess

    package_prefix(ros_env)
    with NodeProcess("pendulum_sim", ros_env, tmp_path) as first:
        deadline = time.monotonic() + 60
        while "waiting for the first command" not in first.output() and time.monotonic() < deadline:
            time.sleep(0.2)
        with NodeProcess("pendulum_sim", ros_env, tmp_path) as second:
            deadline = time.monotonic() + 60
            while first.process.poll() is None and second.process.poll() is None \
                    and time.monotonic() < deadline:
                time.sleep(0.1)
            time.sleep(0.5)
            ended = [p for p in (first, second) if p.process.poll() is not None]
            texts = {p.name + str(id(p)): p.output() for p in ended}
    assert ended, "neither plant refused within 60 s"
    for plant in ended:
        text = texts[plant.name + str(id(plant))]
        assert plant.process.returncode == 3, text[-2000:]
        fatal = [line for line in text.splitlines() if "[FATAL]" in line]
        assert len(fatal) == 1 and ("another node /pendulum/pendulum_sim is on ROS_DOMAIN_ID "
                                    f"{ros_env['ROS_DOMAIN_ID']}") in fatal[0], text[-2000:]
        assert "Traceback" not in text and "received 0 commands" in text


def test_a_reference_started_next_to_a_running_bringup_marks_the_run_corrupted(ros_env, tmp_path):
    """A second /pendulum/orbit_reference started by hand while the loop runs: bringup ends with
    status 3 saying what joined, writes no trajectory.csv or metrics.json, and closes the bag
    whole; graph.json says so."""
    from mcap.reader import make_reader
    from node_harness import NodeProcess

    package_prefix(ros_env)
    with Bringup(ros_env, tmp_path / "run", "--duration", "600") as run:
        run.wait_until_running()
        time.sleep(1.0)
        with NodeProcess("orbit_reference", ros_env, tmp_path, ["-p", "use_sim_time:=true"]):
            code = run.wait()
        assert_no_process_left(run)
    assert code == 3, run.stderr[-2000:]
    line = run.stderr.strip().splitlines()[-1]
    assert ("the run is corrupted: a second node named /pendulum/orbit_reference joined "
            f"ROS_DOMAIN_ID {ros_env['ROS_DOMAIN_ID']}") in line, line
    assert "run.mcap" in line
    assert not (run.out / "trajectory.csv").exists() and not (run.out / "metrics.json").exists()
    graph = json.loads((run.out / "graph.json").read_text())
    assert graph["status"] == "corrupted"
    assert graph["intruders"] == ["a second node named /pendulum/orbit_reference"]
    with open(run.out / "run.mcap", "rb") as handle:
        summary = make_reader(handle).get_summary()
    assert summary is not None and summary.statistics.message_count > 1000  # closed whole
