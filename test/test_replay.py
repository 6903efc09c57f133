"""Replay regression: a fresh controller fed a bag's measurements reproduces its commands."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from afsmc_common import codec
from pendulum_experiment.replay import replay
from pendulum_experiment.simulate_cli import main as simulate_main

ROOT = Path(__file__).resolve().parent.parent


def _bag(tmp_path: Path, scenario: str, duration: float = 3.0) -> Path:
    out = tmp_path / scenario
    assert simulate_main(["--scenario", scenario, "--duration", str(duration), "--out", str(out),
                          "--quiet"]) == 0
    return out / "run.mcap"


@pytest.mark.parametrize("scenario", ["generic_orbit", "rig_rehearsal"])
def test_replayed_commands_equal_the_recorded_ones(tmp_path, scenario):
    result = replay(_bag(tmp_path, scenario))
    # every measurement is answered (rig_rehearsal: the 1 ms delay leaves the first sample out)
    assert result.recorded.size >= 2999 and result.unanswered == 0
    assert result.max_difference <= 1e-9


def test_the_rig_bag_carries_what_the_sensor_hands_out(tmp_path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    bag = _bag(tmp_path, "rig_rehearsal", 1.0)
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        connection = next(c for c in reader.connections if c.topic == "/pendulum/joint_states")
        messages = [reader.deserialize(raw, connection.msgtype)
                    for _, _, raw in reader.messages(connections=[connection])]
    quantum = 2 * 3.141592653589793 / 1440
    assert all(len(m.velocity) == 0 for m in messages)  # angle only
    assert all(abs(m.position[0] / quantum - round(m.position[0] / quantum)) < 1e-6 for m in messages)
    assert messages[0].header.stamp.nanosec == 0 and len(messages) == 1000  # 1 ms delay


def test_a_changed_command_is_caught_and_bad_files_are_refused(tmp_path):
    from mcap.reader import make_reader
    from mcap.writer import Writer

    bag = _bag(tmp_path, "generic_orbit", 1.0)
    tampered = tmp_path / "tampered.mcap"
    with bag.open("rb") as source, tampered.open("wb") as sink:
        reader = make_reader(source)
        writer = Writer(sink)
        writer.start(profile="ros2", library="test")
        schema_ids, channel_ids = {}, {}
        for record in reader.iter_metadata():
            writer.add_metadata(record.name, record.metadata)
        changed = False
        for schema, channel, message in reader.iter_messages():
            if schema.id not in schema_ids:
                schema_ids[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channel_ids:
                channel_ids[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schema_ids[schema.id], channel.metadata)
            data = message.data
            if channel.topic == "/pendulum/command" and not changed and message.log_time > 5e8:
                data = codec.joint_state(message.publish_time, ["string_actuator"], [0.0])
                changed = True
            writer.add_message(channel_ids[channel.id], message.log_time, data, message.publish_time)
        writer.finish()
    assert replay(tampered).max_difference > 1e-3
    for args, status in (([str(tampered)], 1), ([str(tmp_path / "missing.mcap")], 2)):
        proc = subprocess.run([sys.executable, "-m", "pendulum_experiment.replay", *args], cwd=ROOT,
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == status, proc.stderr
        assert "Traceback" not in proc.stderr
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"not a bag at all" * 10)
    proc = subprocess.run([sys.executable, "-m", "pendulum_experiment.replay", str(garbage)], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and proc.stderr.startswith("replay: ")
    assert len(proc.stderr.strip().splitlines()) == 1
