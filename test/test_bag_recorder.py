"""The recorder on a live graph (own ROS domain, localhost discovery): every published message is
in the bag and decodes with rosbags; SIGINT/SIGTERM finish the file; after SIGKILL the streaming
reader still reads all but the last second and `recover` finishes the file."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from pendulum_bag.recover import recover

ROOT = Path(__file__).resolve().parent.parent
PUBLISHER = Path(__file__).resolve().parent / "bag_publisher.py"
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


@pytest.fixture
def processes():
    """Popen objects started by a test; whatever still runs at the end is killed."""
    started: list[subprocess.Popen] = []
    yield started
    for process in started:
        if process.poll() is None:
            process.kill()
        try:
            process.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            pass


def _start(processes, command, env, **kwargs) -> subprocess.Popen:
    environment = dict(env)
    environment["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    process = subprocess.Popen(command, env=environment, cwd=ROOT, text=True,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kwargs)
    processes.append(process)
    return process


def _recorder(processes, env, bag: Path, *extra: str) -> subprocess.Popen:
    return _start(processes, [sys.executable, "-m", "pendulum_bag.recorder", "--out", str(bag), *extra], env)


def _read_line(process: subprocess.Popen, timeout: float) -> str:
    ready, _, _ = select.select([process.stdout], [], [], timeout)
    assert ready, "no output from the test publisher in time"
    return process.stdout.readline().strip()


@pytest.mark.parametrize("stop_signal", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_recorder_keeps_every_message_and_finishes_on_signal(ros_env, tmp_path, processes, stop_signal):
    bag = tmp_path / "run.mcap"
    info = tmp_path / "run_info.yaml"
    info.write_text(yaml.safe_dump({"scenario": "generic_orbit",
                                    "afsmc_controller": {"surface_slope": 10.0, "fuzzy_enabled": True}}))
    recorder = _recorder(processes, ros_env, bag, "--metadata", str(info))
    publisher = _start(processes, [sys.executable, str(PUBLISHER), "--rate", "500", "--duration", "2.5",
                                   "--late-topic-after", "1.0"], ros_env)
    out, err = publisher.communicate(timeout=90)
    assert publisher.returncode == 0, err
    published = json.loads(out.strip().splitlines()[-1])
    assert published["/pendulum/joint_states"] > 500 and published["/pendulum/late"] > 0
    time.sleep(0.5)
    recorder.send_signal(stop_signal)
    _, recorder_err = recorder.communicate(timeout=30)
    assert recorder.returncode == 0, recorder_err

    decoded = Counter()
    with Reader(bag) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == published
        connections = {c.topic: c for c in reader.connections}
        for connection, _, raw in reader.messages():
            message = TYPESTORE.deserialize_cdr(raw, connection.msgtype)
            decoded[connection.topic] += 1
            if connection.topic == "/pendulum/joint_states":
                last_state = (raw, message)
    assert dict(decoded) == published
    assert connections["/pendulum/reference"].ext.offered_qos_profiles[0].durability.name == "TRANSIENT_LOCAL"
    assert connections["/pendulum/joint_states"].ext.offered_qos_profiles[0].reliability.name == "RELIABLE"
    assert connections["/pendulum/late"].msgtype == "std_msgs/msg/String"

    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    raw, message = last_state
    assert len(raw) == 72  # the exact CDR of a one-joint state (no rclpy padding)
    assert list(deserialize_message(raw, JointState).position) == list(message.position)
    assert message.position[0] == pytest.approx(0.001 * (published["/pendulum/joint_states"] - 1))

    with bag.open("rb") as stream:
        reader = make_reader(stream)
        profile = reader.get_header().profile
        summary = reader.get_summary()
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        times = [(m.log_time, m.publish_time) for _, _, m in reader.iter_messages()]
    assert profile == "ros2"
    assert summary.statistics.message_count == sum(published.values())
    assert all(c.compression == "zstd" for c in summary.chunk_indexes)
    assert all(log >= publish for log, publish in times)  # receive time after source time
    assert metadata["afsmc_pendulum"]["package_version"] == "0.1.0"
    assert metadata["afsmc_pendulum"]["created_by"] == "recorder"
    assert metadata["run"] == {"scenario": "generic_orbit"}
    assert metadata["afsmc_controller"] == {"surface_slope": "10.0", "fuzzy_enabled": "true"}
    parameters = metadata["parameters /pendulum/bag_test_publisher"]  # asked from the node itself
    assert parameters["rate"] == "500.0" and parameters["joint_name"] == "pendulum"
    rosbag2 = yaml.safe_load(metadata["rosbag2"]["serialized_metadata"])
    assert rosbag2["message_count"] == sum(published.values())
    assert rosbag2["custom_data"] == {"scenario": "generic_orbit"}


def test_recorder_killed_loses_at_most_the_last_second(ros_env, tmp_path, processes):
    bag = tmp_path / "killed.mcap"
    recorder = _recorder(processes, ros_env, bag)
    publisher = _start(processes, [sys.executable, str(PUBLISHER), "--rate", "500", "--forever"], ros_env)
    line = _read_line(publisher, 60.0)
    assert line.startswith("publishing"), line
    time.sleep(5.0)
    killed_at = time.time_ns()
    recorder.send_signal(signal.SIGKILL)
    recorder.wait(timeout=10)
    publisher.send_signal(signal.SIGINT)

    streamed: list[Message] = []
    try:
        for record in StreamReader(bag.open("rb"), validate_crcs=True).records:
            if isinstance(record, Message):
                streamed.append(record)
    except Exception:  # noqa: BLE001 - the end of the cut-short file
        pass
    first = min(m.log_time for m in streamed)
    last = max(m.log_time for m in streamed)
    before_kill = killed_at - first
    assert before_kill > 4.5e9
    assert last - first >= before_kill - 1.0e9, (last - first, before_kill)

    fixed = tmp_path / "fixed.mcap"
    kept = recover(bag, fixed)
    assert not kept["finished_input"] and kept["messages"] == len(streamed)
    with Reader(fixed) as reader:
        assert reader.message_count == len(streamed)
        topics = {c.topic for c in reader.connections}
        for connection, _, raw in reader.messages():
            TYPESTORE.deserialize_cdr(raw, connection.msgtype)
    assert {"/clock", "/pendulum/joint_states", "/pendulum/command", "/pendulum/reference"} <= topics
    with fixed.open("rb") as stream:
        assert make_reader(stream).get_summary().statistics.message_count == len(streamed)


def test_recorder_subscribes_to_the_loop_streams_after_their_loop_reader(ros_env, tmp_path, processes):
    """recorder --contract subscribes to controller_state at once, but to joint_states only once
    another node's reader of it is on the graph (a writer serves its readers in the order it met
    them), and to command, which no other node reads here, LOOP_READER_WAIT s after its publisher
    came; both are recorded from then on."""
    from node_harness import Probe
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from pendulum_bag.recorder import LOOP_READER_WAIT, NODE_NAME

    bag = tmp_path / "loop.mcap"
    _recorder(processes, ros_env, bag, "--contract")
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    names = ("/pendulum/joint_states", "/pendulum/command", "/pendulum/controller_state")

    def recorder_reads(probe, topic: str) -> bool:
        return any(info.node_name.startswith(NODE_NAME)
                   for info in probe.node.get_subscriptions_info_by_topic(topic))

    with Probe(ros_env, "loop_test_publisher") as probe:
        probe.spin_until(lambda: recorder_reads(probe, "/pendulum/controller_state"), 60.0,
                         "the recorder's up-front controller_state subscription")
        came = time.monotonic()  # the recorder cannot have seen the publishers before this
        publishers = {topic: probe.node.create_publisher(JointState, topic, qos) for topic in names}
        probe.spin_for(0.5)
        assert not recorder_reads(probe, "/pendulum/joint_states")  # no loop reader yet
        with Probe(ros_env, "loop_test_controller") as reader:
            received = reader.listen(JointState, "/pendulum/joint_states", qos, raw=True)
            probe.spin_until(lambda: recorder_reads(probe, "/pendulum/joint_states"), 20.0,
                             "the recorder's joint_states subscription after the loop reader")
            probe.spin_until(lambda: recorder_reads(probe, "/pendulum/command"), 20.0,
                             "the recorder's command subscription without a loop reader")
            assert time.monotonic() - came >= LOOP_READER_WAIT
            readers = {"/pendulum/joint_states": 2, "/pendulum/command": 1, "/pendulum/controller_state": 1}
            probe.spin_until(lambda: all(publishers[topic].get_subscription_count() == count
                                         for topic, count in readers.items()), 20.0, "every reader matched")
            for k in range(20):
                for publisher in publishers.values():
                    publisher.publish(JointState(position=[float(k)]))
            reader.spin_until(lambda: len(received) == 20, 20.0, "the loop reader's 20 messages")
            for publisher in publishers.values():
                assert publisher.wait_for_all_acked(Duration(seconds=10))
    recorder = processes[0]
    recorder.send_signal(signal.SIGINT)
    _, err = recorder.communicate(timeout=30)
    assert recorder.returncode == 0, err
    with Reader(bag) as rosbag:
        counts = {c.topic: c.msgcount for c in rosbag.connections}
    assert all(counts[topic] == 20 for topic in names), counts


def test_recorder_rejects_a_bad_metadata_file(ros_env, tmp_path, processes):
    info = tmp_path / "info.yaml"
    info.write_text("- just\n- a list\n")
    recorder = _recorder(processes, ros_env, tmp_path / "x.mcap", "--metadata", str(info))
    _, err = recorder.communicate(timeout=60)
    assert recorder.returncode == 2
    assert err.strip().splitlines() == [f"recorder: metadata file {info} must hold a mapping, got list"]


@pytest.mark.ros
def test_a_stop_signal_is_a_request_not_an_exception():
    """The recorder's (and the nodes') SIGINT / SIGTERM only set a flag: a KeyboardInterrupt
    raised inside a bag writer's record once tore a chunk (a record of channel 20997 amid the
    last chunk's messages); then both are ignored while the file's end is written."""
    from afsmc_common.runtime import StopSignals

    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        with StopSignals() as stop:
            assert not stop
            written = []
            for k in range(2000):  # a write loop the signals arrive in the middle of
                if k in (500, 1500):
                    os.kill(os.getpid(), signal.SIGINT if k == 500 else signal.SIGTERM)
                written.append(k)
            assert written == list(range(2000)) and stop.signals == [signal.SIGINT, signal.SIGTERM]
            stop.ignore()
            os.kill(os.getpid(), signal.SIGINT)  # teardown: ignored, no exception, not counted
            time.sleep(0.01)
            assert stop.signals == [signal.SIGINT, signal.SIGTERM]
        assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
