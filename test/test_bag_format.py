"""The bag format, without a ROS graph: schemas, QoS and rosbag2 metadata, the offline
run's bag, truncation and `recover` (all checked with independent readers: rosbags, mcap)."""

from __future__ import annotations

import math
import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from afsmc_common import codec
from pendulum_bag import ros2_format
from pendulum_bag.bag_reader import BagError, scan
from pendulum_bag.mcap_writer import MessageBatch, Ros2McapWriter
from pendulum_bag.recover import recover
from pendulum_bag.ros2_format import QosProfile
from pendulum_experiment.closed_loop import simulate
from pendulum_experiment.offline_bag import CONTROLLER_SIGNALS, STREAM_QOS, write_offline_run
from pendulum_experiment.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
DELIMITER = "=" * 80


@pytest.fixture(scope="module")
def offline_run(tmp_path_factory):
    """A 1.2 s generic-orbit run and its bag."""
    result = simulate(load_scenario("generic_orbit"), 1.2)
    path = tmp_path_factory.mktemp("offline") / "run.mcap"
    counts = write_offline_run(result, path, {"bench": {"host": "ci", "runs": 3}})
    return result, path, counts


# --- schemas, hashes, QoS, rosbag2 metadata --------------------------------------------------

@pytest.mark.parametrize("type_name, dependencies", [
    ("sensor_msgs/msg/JointState", ["std_msgs/Header", "builtin_interfaces/Time"]),
    ("trajectory_msgs/msg/JointTrajectory", ["std_msgs/Header", "builtin_interfaces/Time",
                                             "trajectory_msgs/JointTrajectoryPoint",
                                             "builtin_interfaces/Duration"]),
    ("rosgraph_msgs/msg/Clock", ["builtin_interfaces/Time"]),
])
def test_message_definition_as_rosbag2_writes_it(type_name, dependencies):
    # the .msg files as the ROS wheels install them (an ament prefix's share/<package>/msg)
    def get_package_share_directory(package: str) -> Path:
        return Path(sys.prefix) / "share" / package

    text = ros2_format.message_definition(type_name)
    package, name = type_name.split("/msg/")
    own = (Path(get_package_share_directory(package)) / "msg" / f"{name}.msg").read_text()
    assert text.startswith(own)
    # each dependency once, depth first in sorted order, behind a line of 80 '=' and 'MSG: pkg/Type'
    assert re.findall(r"\n={80}\nMSG: (\S+)\n", text) == dependencies
    for block, dependency in zip(text.split("\n" + DELIMITER + "\n")[1:], dependencies):
        package, name = dependency.split("/")
        body = (Path(get_package_share_directory(package)) / "msg" / f"{name}.msg").read_text()
        assert block.startswith(f"MSG: {dependency}\n{body}")
    types = get_types_from_msg(text, type_name)  # an independent parser reads it
    assert set(types) == {type_name, *(d.replace("/", "/msg/") for d in dependencies)}


@pytest.mark.parametrize("type_name", ["sensor_msgs/msg/JointState", "trajectory_msgs/msg/JointTrajectory",
                                       "rosgraph_msgs/msg/Clock"])
def test_type_hash_is_rihs01_of_the_type(type_name):
    value = ros2_format.type_description_hash(type_name)
    assert re.fullmatch(r"RIHS01_[0-9a-f]{64}", value)
    assert value == TYPESTORE.hash_rihs01(type_name)


def test_qos_yaml_is_rosbag2_version_9():
    text = ros2_format.dump_qos_profiles([STREAM_QOS])
    assert text == "\n".join([
        "- history: keep_last", "  depth: 5000", "  reliability: reliable", "  durability: volatile",
        "  deadline:", "    sec: 9223372036", "    nsec: 854775807",
        "  lifespan:", "    sec: 9223372036", "    nsec: 854775807",
        "  liveliness: automatic",
        "  liveliness_lease_duration:", "    sec: 9223372036", "    nsec: 854775807",
        "  avoid_ros_namespace_conventions: false"])
    profiles = [QosProfile(history="unknown", depth=0, reliability="best_effort",
                           durability="transient_local", deadline_ns=1_500_000_000),
                STREAM_QOS]
    text = ros2_format.dump_qos_profiles(profiles)
    parsed = parse_qos(text)
    assert [q.depth for q in parsed] == [0, 5000]
    assert parsed[0].reliability.name == "BEST_EFFORT"
    assert parsed[0].durability.name == "TRANSIENT_LOCAL"
    assert (parsed[0].deadline.sec, parsed[0].deadline.nsec) == (1, 500_000_000)
    assert [QosProfile.from_rosbag2(node) for node in yaml.safe_load(text)] == profiles
    assert ros2_format.dump_qos_profiles([]) == "[]"


def test_serialized_metadata_is_rosbag2_bag_metadata():
    topic = ros2_format.TopicRecord("/pendulum/joint_states", "sensor_msgs/msg/JointState", (STREAM_QOS,),
                                    "RIHS01_" + "0" * 64, message_count=7)
    text = ros2_format.bag_metadata_yaml([topic], "run.mcap", 1_000, 2_000, {"scenario": "x"})
    node = yaml.safe_load(text)
    assert list(node) == ["version", "storage_identifier", "duration", "starting_time", "message_count",
                          "topics_with_message_count", "compression_format", "compression_mode",
                          "relative_file_paths", "files", "custom_data", "ros_distro"]
    assert node["version"] == 9 and node["storage_identifier"] == "mcap"
    assert node["duration"] == {"nanoseconds": 2_000}
    assert node["starting_time"] == {"nanoseconds_since_epoch": 1_000}
    info = node["topics_with_message_count"][0]
    assert info["message_count"] == 7
    assert info["topic_metadata"]["offered_qos_profiles"][0]["history"] == "keep_last"
    assert node["files"][0]["path"] == "run.mcap" and node["relative_file_paths"] == ["run.mcap"]
    assert node["custom_data"] == {"scenario": "x"}
    assert 'compression_format: ""' in text  # yaml-cpp's style for empty strings
    assert "\n  - topic_metadata:\n      name: /pendulum/joint_states\n" in text
    empty = yaml.safe_load(ros2_format.bag_metadata_yaml([], "run.mcap", 2**63 - 1, 0))
    assert empty["topics_with_message_count"] == [] and empty["custom_data"] is None


# --- the offline run's bag -------------------------------------------------------------------

@pytest.mark.ros
def test_offline_bag_decodes_with_rosbags(offline_run):
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    result, path, counts = offline_run
    rows = len(result.data)
    assert rows == 1201
    expected = {"/clock": rows, "/pendulum/joint_states": rows, "/pendulum/command": rows,
                "/pendulum/controller_state": rows, "/pendulum/reference": 13}
    assert counts == expected
    decoded = Counter()
    joint_states, commands, states, windows = [], [], [], []
    with Reader(path) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == expected
        assert {c.topic: c.msgtype for c in reader.connections}["/pendulum/reference"] == \
            "trajectory_msgs/msg/JointTrajectory"
        for connection in reader.connections:
            assert connection.ext.serialization_format == "cdr"
            assert len(connection.ext.offered_qos_profiles) == 1
        for connection, timestamp, raw in reader.messages():
            message = TYPESTORE.deserialize_cdr(raw, connection.msgtype)
            decoded[connection.topic] += 1
            if connection.topic == "/pendulum/joint_states":
                joint_states.append((timestamp, message))
                assert deserialize_message(raw, JointState).position[0] == message.position[0]
            elif connection.topic == "/pendulum/command":
                commands.append(message)
            elif connection.topic == "/pendulum/controller_state":
                states.append(message)
            elif connection.topic == "/pendulum/reference":
                windows.append(message)
    assert dict(decoded) == expected
    timing = result.scenario.timing
    for k, (timestamp, message) in enumerate(joint_states):
        assert timestamp == timing.stamp_ns(k)
        assert (message.header.stamp.sec * 10**9 + message.header.stamp.nanosec) == timing.stamp_ns(k)
        assert list(message.name) == ["pendulum"]
    assert np.array_equal([m.position[0] for _, m in joint_states], result.column("phi"))
    assert np.array_equal([m.velocity[0] for _, m in joint_states], result.column("phi_dot"))
    assert np.array_equal([m.position[0] for m in commands], result.column("delta_l"))
    assert all(list(m.name) == ["string_actuator"] for m in commands)
    names = list(states[0].name)
    assert names[:len(CONTROLLER_SIGNALS)] == list(CONTROLLER_SIGNALS)
    rules = len(names) - len(CONTROLLER_SIGNALS)
    assert names[len(CONTROLLER_SIGNALS):] == [f"P_hat_{r}" for r in range(rules)]
    s = np.array([m.position[names.index("s")] for m in states])
    assert np.array_equal(s, result.column("s"))
    assert all(math.isfinite(v) for v in states[-1].position)
    # windows: 1 s of points every control period, stamped at their start, every 0.1 s
    assert [w.header.stamp.sec * 10**9 + w.header.stamp.nanosec for w in windows] == \
        [timing.stamp_ns(k) for k in range(0, rows, 100)]
    assert len(windows[0].points) == 1001
    reference = result.scenario.reference
    assert windows[3].points[17].positions[0] == reference.sample(timing.time(300 + 17)).phi
    assert result.column("phi_ref")[317] == windows[3].points[17].positions[0]


def test_offline_bag_is_written_like_rosbag2(offline_run):
    result, path, _ = offline_run
    with path.open("rb") as stream:
        reader = make_reader(stream)
        header = reader.get_header()
        summary = reader.get_summary()
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert header.profile == "ros2"
    assert {s.name: s.encoding for s in summary.schemas.values()} == {
        "rosgraph_msgs/msg/Clock": "ros2msg", "sensor_msgs/msg/JointState": "ros2msg",
        "trajectory_msgs/msg/JointTrajectory": "ros2msg"}
    for schema in summary.schemas.values():
        assert schema.data.decode() == ros2_format.message_definition(schema.name)
    for channel in summary.channels.values():
        assert channel.message_encoding == "cdr"
        assert set(channel.metadata) == {"offered_qos_profiles", "topic_type_hash"}
        type_name = summary.schemas[channel.schema_id].name
        assert channel.metadata["topic_type_hash"] == TYPESTORE.hash_rihs01(type_name)
    qos = {c.topic: parse_qos(c.metadata["offered_qos_profiles"])[0] for c in summary.channels.values()}
    assert qos["/pendulum/reference"].durability.name == "TRANSIENT_LOCAL"
    assert qos["/pendulum/reference"].depth == 1
    assert qos["/pendulum/joint_states"].depth == 5000  # the nodes' STREAM_QOS
    assert qos["/pendulum/joint_states"].reliability.name == "RELIABLE"
    # zstd chunks, none spanning a second of log time or more
    assert summary.chunk_indexes and all(c.compression == "zstd" for c in summary.chunk_indexes)
    assert all(c.message_end_time - c.message_start_time < 1_000_000_000 for c in summary.chunk_indexes)
    assert len(summary.chunk_indexes) == 2
    assert summary.statistics.message_count == 4 * 1201 + 13
    # the rosbag2 record says what the bag holds; run information beside it
    bag = yaml.safe_load(metadata["rosbag2"]["serialized_metadata"])
    assert bag["message_count"] == 4 * 1201 + 13
    assert bag["duration"]["nanoseconds"] == 1_200_000_000
    assert {t["topic_metadata"]["name"]: t["message_count"] for t in bag["topics_with_message_count"]}[
        "/pendulum/reference"] == 13
    assert bag["relative_file_paths"] == ["run.mcap"]
    assert metadata["afsmc_pendulum"]["package_version"] == "0.1.0"
    assert metadata["afsmc_pendulum"]["scenario"] == "generic_orbit"
    assert yaml.safe_load(metadata["scenario"]["yaml"])["name"] == "generic_orbit"
    assert metadata["afsmc_controller"]["surface_slope"] == "10.0"
    assert metadata["bench"] == {"host": "ci", "runs": "3"}


def test_offline_bag_messages_are_reproducible(offline_run, tmp_path):
    result, path, _ = offline_run
    again = tmp_path / "again.mcap"
    write_offline_run(result, again)

    def messages(p):
        with p.open("rb") as stream:
            return [(c.topic, m.log_time, m.publish_time, m.data)
                    for _, c, m in make_reader(stream).iter_messages(log_time_order=False)]

    assert messages(path) == messages(again)


def test_simulate_writes_run_mcap(tmp_path):
    from pendulum_experiment.simulate_cli import main

    assert main(["--scenario", "generic_orbit", "--duration", "0.3", "--out", str(tmp_path), "--quiet"]) == 0
    with Reader(tmp_path / "run.mcap") as reader:
        assert {c.topic: c.msgcount for c in reader.connections}["/pendulum/joint_states"] == 301


# --- truncation, recover and bad files -------------------------------------------------------

def _stream_messages(path: Path) -> list[Message]:
    """Every message the mcap StreamReader yields before the file ends (complete or not)."""
    found = []
    try:
        for record in StreamReader(path.open("rb"), validate_crcs=True).records:
            if isinstance(record, Message):
                found.append(record)
    except Exception:  # noqa: BLE001 - the end of a truncated file
        pass
    return found


def test_truncated_bag_reads_to_its_last_chunk_and_recovers(offline_run, tmp_path):
    _, path, counts = offline_run
    data = path.read_bytes()
    with path.open("rb") as stream:
        chunks = make_reader(stream).get_summary().chunk_indexes
    total = sum(counts.values())
    first_chunk_end = chunks[0].chunk_start_offset + chunks[0].chunk_length
    # cut inside the second chunk: everything of the first is readable and recovered
    for cut in (first_chunk_end + 10, chunks[1].chunk_start_offset + chunks[1].chunk_length - 1):
        broken = tmp_path / f"broken_{cut}.mcap"
        broken.write_bytes(data[:cut])
        streamed = _stream_messages(broken)
        assert streamed and max(m.log_time for m in streamed) == chunks[0].message_end_time
        fixed = tmp_path / f"fixed_{cut}.mcap"
        kept = recover(broken, fixed)
        assert kept["messages"] == len(streamed) and not kept["finished_input"]
        with Reader(fixed) as reader:
            assert reader.message_count == len(streamed)
            for connection, _, raw in reader.messages():
                TYPESTORE.deserialize_cdr(raw, connection.msgtype)
        with fixed.open("rb") as stream:
            metadata = {m.name: m.metadata for m in make_reader(stream).iter_metadata()}
        assert metadata["afsmc_pendulum"]["scenario"] == "generic_orbit"
        assert yaml.safe_load(metadata["rosbag2"]["serialized_metadata"])["message_count"] == len(streamed)
    # a finished file recovers to the same messages
    kept = recover(path, tmp_path / "copy.mcap")
    assert kept["messages"] == total and kept["finished_input"]


def test_recover_reads_past_a_damaged_record(tmp_path):
    """A torn record inside a chunk reads as a message on a channel no record defines (once on
    CI, a recorder cut off mid-write by an exception): mcap's indexed reader fails on the whole
    bag, report says why, recover keeps every other message and counts the damaged one."""
    path = tmp_path / "torn.mcap"
    with Ros2McapWriter(path) as writer:
        writer.add_topic("/clock", "rosgraph_msgs/msg/Clock", [STREAM_QOS])
        for k in range(100):
            writer.write("/clock", codec.clock(k * 1_000_000), k * 1_000_000, k * 1_000_000)
            if k == 50:  # what the torn record reads as
                writer._writer.add_message(channel_id=20997, log_time=k * 1_000_000 + 1,
                                           data=b"\x00" * 64, publish_time=0)
    with path.open("rb") as stream, pytest.raises(KeyError):
        list(make_reader(stream).iter_messages())
    with pytest.raises(BagError, match="unknown channel 20997.*recover"):
        scan(path)
    fixed = tmp_path / "fixed.mcap"
    kept = recover(path, fixed)
    assert kept["messages"] == 100 and kept["skipped"] == 1 and kept["finished_input"]
    with Reader(fixed) as reader:
        assert reader.message_count == 100
        times = [TYPESTORE.deserialize_cdr(raw, c.msgtype).clock.nanosec for c, _, raw in reader.messages()]
    assert times == [k * 1_000_000 for k in range(100)]
    command = [sys.executable, "-m", "pendulum_bag.recover", str(path), str(tmp_path / "cli.mcap")]
    run = subprocess.run(command, capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert run.returncode == 0 and "1 damaged record" in run.stderr and "100 messages" in run.stderr


def test_writer_file_is_streamable_while_open(tmp_path):
    """Before close, the closed chunks are already in the file (what survives a SIGKILL)."""
    path = tmp_path / "open.mcap"
    writer = Ros2McapWriter(path)
    writer.add_topic("/clock", "rosgraph_msgs/msg/Clock", [STREAM_QOS])
    for k in range(2500):  # 2.5 s at 1 kHz
        writer.write("/clock", codec.clock(k * 1_000_000), k * 1_000_000, k * 1_000_000)
    streamed = _stream_messages(path)
    assert len(streamed) == 2000  # the chunks [0, 1) s and [1, 2) s; [2, 2.5) s still open
    writer.close()
    assert len(_stream_messages(path)) == 2500


@pytest.mark.parametrize("content, message", [
    (None, "no such file"),
    (b"", "empty file"),
    (b"\x89MCA", "truncated before the MCAP header"),
    (b"%PDF-1.5 definitely not a bag", "not an MCAP file"),
    (b"\x89MCAP0\r\n\x01\x05\x00", "unreadable MCAP header"),
])
def test_recover_rejects_bad_files_in_one_line(tmp_path, content, message):
    broken = tmp_path / "bad.mcap"
    if content is not None:
        broken.write_bytes(content)
    with pytest.raises(BagError, match=message):
        recover(broken, tmp_path / "out.mcap")
    command = [sys.executable, "-m", "pendulum_bag.recover", str(broken), str(tmp_path / "o.mcap")]
    run = subprocess.run(command, capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert run.returncode == 2
    assert run.stdout == ""
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("recover: ") and message in lines[0]


def test_recover_rejects_a_foreign_mcap_profile(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "foreign.mcap"
    with path.open("wb") as stream:
        writer = Writer(stream)
        writer.start(profile="ros1", library="test")
        writer.finish()
    with pytest.raises(BagError, match="not a ROS 2 bag"):
        recover(path, tmp_path / "out.mcap")


def test_idle_chunk_is_flushed_by_wall_time(tmp_path):
    """A recorder whose topics fall silent still hands its last messages to the file."""
    import time

    path = tmp_path / "idle.mcap"
    with Ros2McapWriter(path) as writer:
        writer.add_topic("/clock", "rosgraph_msgs/msg/Clock", [STREAM_QOS])
        for k in range(10):
            writer.write("/clock", codec.clock(k), k, k)
        writer.flush_if_older_than(5.0)
        assert _stream_messages(path) == []
        time.sleep(0.3)
        writer.flush_if_older_than(0.2)
        assert len(_stream_messages(path)) == 10


def test_anyreader_decodes_with_the_types_of_the_bag_itself(offline_run):
    """rosbags' AnyReader builds its types from the bag's ros2msg schemas alone."""
    from rosbags.highlevel import AnyReader

    _, path, counts = offline_run
    decoded = Counter()
    with AnyReader([path]) as reader:
        assert set(reader.typestore.fielddefs) == {
            "rosgraph_msgs/msg/Clock", "sensor_msgs/msg/JointState", "trajectory_msgs/msg/JointTrajectory",
            "trajectory_msgs/msg/JointTrajectoryPoint", "std_msgs/msg/Header", "builtin_interfaces/msg/Time",
            "builtin_interfaces/msg/Duration"}
        for connection, _, raw in reader.messages():
            reader.deserialize(raw, connection.msgtype)
            decoded[connection.topic] += 1
    assert dict(decoded) == counts


# --- messages written in bulk ------------------------------------------------------------------

def _batch_inputs(rng, count):
    """Three topics' messages of random sizes and times, some sharing log times."""
    batches = []
    for topic, size in (("/pendulum/joint_states", 72), ("/clock", 12), ("/pendulum/reference", 3000)):
        log = np.sort(rng.integers(0, 3_000_000_000, count)) // 1_000_000 * 1_000_000
        data = rng.integers(0, 256, (count, size), dtype=np.uint8)
        batches.append(MessageBatch(topic, log, log + 1000, data))
    return batches


def _write_mixed(path, batches, *, bulk, chunk_size, takes=None):
    """A message by `write`, then the batches (by write_batch, or message by message in the
    order write_batch promises: one by one with `write`, or with `takes`, in takes of those
    sizes by `write_messages`), then a message by `write` again."""
    with Ros2McapWriter(path, chunk_interval_ns=400_000_000, chunk_size=chunk_size) as bag:
        for topic, type_name in (("/pendulum/joint_states", "sensor_msgs/msg/JointState"),
                                 ("/clock", "rosgraph_msgs/msg/Clock"),
                                 ("/pendulum/reference", "trajectory_msgs/msg/JointTrajectory")):
            bag.add_topic(topic, type_name, [STREAM_QOS])
        bag.write("/clock", codec.clock(0), 0, 0)
        if bulk:
            bag.write_batch(batches)
        else:
            entries = sorted((int(b.log_times_ns[i]), g, i) for g, b in enumerate(batches)
                             for i in range(len(b.log_times_ns)))
            messages = [(batches[g].topic, batches[g].messages[i].tobytes(), log,
                         int(batches[g].publish_times_ns[i])) for log, g, i in entries]
            if takes is None:
                for message in messages:
                    bag.write(*message)
            else:
                for start, stop in zip(takes, takes[1:]):
                    bag.write_messages(messages[start:stop])
        bag.write("/clock", codec.clock(3_000_000_000), 3_000_000_000, 3_000_000_000)
    return path.read_bytes()


@pytest.mark.parametrize("chunk_size", [4 * 2**20, 50_000])
def test_write_batch_gives_the_file_of_message_by_message_writes(tmp_path, chunk_size, monkeypatch):
    """The same bytes, chunks closed at the same messages by log time and by size, and with an
    mcap Writer that write_batch cannot append to in bulk (it then writes one by one)."""
    import pendulum_bag.mcap_writer as mcap_writer

    batches = _batch_inputs(np.random.default_rng(5), 300)
    (tmp_path / "one").mkdir()
    (tmp_path / "bulk").mkdir()
    (tmp_path / "fallback").mkdir()
    one_by_one = _write_mixed(tmp_path / "one" / "b.mcap", batches, bulk=False, chunk_size=chunk_size)
    bulk = _write_mixed(tmp_path / "bulk" / "b.mcap", batches, bulk=True, chunk_size=chunk_size)
    assert bulk == one_by_one
    with (tmp_path / "bulk" / "b.mcap").open("rb") as stream:
        reader = make_reader(stream)
        chunks = reader.get_summary().chunk_indexes
        assert sum(1 for _ in reader.iter_messages()) == 3 * 300 + 2
    assert len(chunks) >= (14 if chunk_size < 2**20 else 8)  # by size (~1 MB of records), by time
    monkeypatch.setattr(mcap_writer, "_open_chunk", lambda writer: None)
    fallback = _write_mixed(tmp_path / "fallback" / "b.mcap", batches, bulk=True, chunk_size=chunk_size)
    assert fallback == one_by_one


@pytest.mark.parametrize("chunk_size", [4 * 2**20, 50_000])
def test_write_messages_gives_the_file_of_message_by_message_writes(tmp_path, chunk_size, monkeypatch):
    """A recorder's takes (messages of any size, in log-time order, a few to a few hundred at
    once) by write_messages: the bytes of `write` one by one, in bulk and with an mcap Writer
    it cannot append to in bulk; a take out of log-time order is refused, the file unharmed."""
    import pendulum_bag.mcap_writer as mcap_writer

    rng = np.random.default_rng(11)
    batches = _batch_inputs(rng, 300)
    takes = [0, *np.sort(rng.choice(np.arange(1, 900), 40, replace=False)).tolist(), 900]
    for name in ("one", "takes", "fallback"):
        (tmp_path / name).mkdir()
    one_by_one = _write_mixed(tmp_path / "one" / "b.mcap", batches, bulk=False, chunk_size=chunk_size)
    assert _write_mixed(tmp_path / "takes" / "b.mcap", batches, bulk=False, chunk_size=chunk_size,
                        takes=takes) == one_by_one
    monkeypatch.setattr(mcap_writer, "_open_chunk", lambda writer: None)
    assert _write_mixed(tmp_path / "fallback" / "b.mcap", batches, bulk=False, chunk_size=chunk_size,
                        takes=takes) == one_by_one
    monkeypatch.undo()
    with Ros2McapWriter(tmp_path / "order.mcap") as bag:
        bag.add_topic("/clock", "rosgraph_msgs/msg/Clock", [STREAM_QOS])
        with pytest.raises(ValueError, match="log-time order"):
            bag.write_messages([("/clock", codec.clock(2), 2, 2), ("/clock", codec.clock(1), 1, 1)])
        bag.write_messages([("/clock", codec.clock(1), 1, 1)])
    with (tmp_path / "order.mcap").open("rb") as stream:
        assert [m.log_time for _, _, m in make_reader(stream).iter_messages()] == [1]


def _rosbags_window(stamp_ns: int, period_ns: int, samples) -> bytes:
    """rosbags' CDR of a reference window: a JointTrajectory of joint "pendulum" starting at
    stamp_ns with one point every period_ns, one (phi, phi_dot, phi_ddot) sample each."""
    types = TYPESTORE.types
    time, duration = types["builtin_interfaces/msg/Time"], types["builtin_interfaces/msg/Duration"]
    point = types["trajectory_msgs/msg/JointTrajectoryPoint"]
    points = [point(positions=np.array([s.phi]), velocities=np.array([s.phi_dot]),
                    accelerations=np.array([s.phi_ddot]), effort=np.array([], dtype=float),
                    time_from_start=duration(*divmod(j * period_ns, 10**9)))
              for j, s in enumerate(samples)]
    message = types["trajectory_msgs/msg/JointTrajectory"](
        header=types["std_msgs/msg/Header"](stamp=time(*divmod(stamp_ns, 10**9)), frame_id=""),
        joint_names=["pendulum"], points=points)
    return bytes(TYPESTORE.serialize_cdr(message, "trajectory_msgs/msg/JointTrajectory"))


def _offline_one_by_one(result, path, reference_window=1.0, reference_publish_period=0.1):
    """The offline bag message by message (what write_offline_run wrote before it encoded in
    bulk), its reference windows from rosbags' encoder and sampled anew: the reference the
    bulk path must equal byte for byte."""
    import math as m

    from pendulum_bag.run_info import RUN_RECORD, as_record, run_record
    from pendulum_experiment.offline_bag import QOS, TYPES, controller_state_rows
    from pendulum_sim.plant import time_from_nanoseconds

    scenario, timing = result.scenario, result.scenario.timing
    period_ns = timing.period_ns
    controlled = scenario.controller_enabled and scenario.reference is not None
    window_points = round(reference_window * 1e9 / period_ns) + 1
    publish_every = max(1, round(reference_publish_period * 1e9 / period_ns))
    true_state = not scenario.plant.sensor.ideal
    topics = ["/clock", "/pendulum/joint_states"] + (["/pendulum/true_state"] if true_state else [])
    topics += ["/pendulum/reference", "/pendulum/command", "/pendulum/controller_state"] if controlled else []
    phi, phi_dot, delta_l = (result.column(n).tolist() for n in ("phi", "phi_dot", "delta_l"))
    if controlled:
        names, state_rows = controller_state_rows(result)
        state_rows = state_rows.tolist()
    with Ros2McapWriter(path, custom_data={"scenario": scenario.name}) as bag:
        bag.add_metadata(RUN_RECORD, run_record("simulate", scenario=scenario.name, duration=result.duration))
        bag.add_metadata("scenario", {"name": scenario.name,
                                      "yaml": yaml.safe_dump(scenario.spec, sort_keys=False)})
        if controlled:
            bag.add_metadata("afsmc_controller", as_record(scenario.controller.as_dict()))
        for topic in topics:
            bag.add_topic(topic, TYPES[topic], [QOS[topic]])
        given = result.measured
        for k in range(len(result.data)):
            stamp = timing.stamp_ns(k)
            bag.write("/clock", codec.clock(stamp), stamp, stamp)
            state = codec.joint_state(stamp, ["pendulum"], [phi[k]], [phi_dot[k]])
            if true_state:
                bag.write("/pendulum/true_state", state, stamp, stamp)
            if given is None:
                bag.write("/pendulum/joint_states", state, stamp, stamp)
                measured_stamp = stamp
            elif given[k, 0] >= 0:
                measured_stamp = timing.stamp_ns(int(given[k, 0]))
                rate = given[k, 2]
                bag.write("/pendulum/joint_states", codec.joint_state(
                    measured_stamp, ["pendulum"], [given[k, 1]], [] if m.isnan(rate) else [rate]),
                    stamp, measured_stamp)
            else:
                measured_stamp = None
            if not controlled:
                continue
            if k % publish_every == 0:
                samples = [scenario.reference.sample(time_from_nanoseconds(stamp + j * period_ns))
                           for j in range(window_points)]
                bag.write("/pendulum/reference", _rosbags_window(stamp, period_ns, samples), stamp, stamp)
            if measured_stamp is None:
                continue
            bag.write("/pendulum/command",
                      codec.joint_state(measured_stamp, ["string_actuator"], [delta_l[k]]),
                      stamp, measured_stamp)
            bag.write("/pendulum/controller_state", codec.joint_state(measured_stamp, names, state_rows[k]),
                      stamp, measured_stamp)


@pytest.mark.parametrize("name", ["free", "generic_orbit", "rig_rehearsal"])
def test_offline_bag_in_bulk_is_the_bag_written_message_by_message(tmp_path, name, monkeypatch):
    """write_offline_run's bulk encoding gives the file of the message-by-message loop, byte for
    byte (ideal sensing; an angle-only delayed sensor with its true_state; no controller)."""
    import datetime as dt

    import pendulum_bag.run_info as run_info
    import pendulum_experiment.offline_bag as offline

    class Fixed(dt.datetime):
        @classmethod
        def now(cls, tz=None):
            return dt.datetime(2026, 1, 1, tzinfo=tz)

    monkeypatch.setattr(run_info, "datetime", Fixed)
    monkeypatch.setattr(offline, "BLOCK_STEPS", 700)  # blocks that split chunks and windows
    result = simulate(load_scenario(name), 2.5)
    (tmp_path / "bulk").mkdir()
    (tmp_path / "one").mkdir()
    write_offline_run(result, tmp_path / "bulk" / "run.mcap")
    _offline_one_by_one(result, tmp_path / "one" / "run.mcap")
    assert (tmp_path / "bulk" / "run.mcap").read_bytes() == (tmp_path / "one" / "run.mcap").read_bytes()
