"""The live view (pendulum_bag.live_view): the run served over the Foxglove WebSocket protocol.

An independent client (test/foxglove_client.py, on the `websockets` package) checks that:
- each channel is advertised as the bag's channel (schema name, ros2msg schema text, cdr,
  metadata) and carries the very bytes, with the very log times, that the bag gets;
- during a bringup, at least 100 messages each of joint_states and controller_state come,
  rosbags decodes them, and they equal what the bag holds for the same stamps;
- a client that stops reading does not stop the recorder; a busy port is one clear line
  (exit 2, no bag file); the layout in docs/ is the one live_view makes, on the controller's
  signal indices.
"""

from __future__ import annotations

import json
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from foxglove_client import FoxgloveClient  # noqa: E402
from test_graph import Bringup, assert_no_process_left, package_prefix  # noqa: E402

pytest.importorskip("foxglove")
pytest.importorskip("websockets")

ROOT = Path(__file__).resolve().parent.parent
JOINT_STATE = "sensor_msgs/msg/JointState"
STREAMS = ("/pendulum/joint_states", "/pendulum/controller_state")


def _typestore():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def _stamp(message) -> int:
    return message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec


def _joint_state_cdr(stamp_ns: int, name: str, position: float) -> bytes:
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    msg.name = [name]
    msg.position = [position]
    return serialize_message(msg)


def bag_channels(path: Path) -> dict[str, tuple]:
    """topic -> (schema name, schema encoding, schema text, message encoding, metadata)."""
    from mcap.reader import make_reader

    with open(path, "rb") as handle:
        summary = make_reader(handle).get_summary()
    return {c.topic: (summary.schemas[c.schema_id].name, summary.schemas[c.schema_id].encoding,
                      summary.schemas[c.schema_id].data.decode(), c.message_encoding, dict(c.metadata))
            for c in summary.channels.values()}


def advertised(channel: dict) -> tuple:
    return (channel["schemaName"], channel["schemaEncoding"], channel["schema"], channel["encoding"],
            dict(channel.get("metadata") or {}))


@pytest.mark.ros
def test_served_bag_gives_the_client_the_bags_channels_bytes_and_log_times(tmp_path):
    from pendulum_bag.live_view import LiveView, ServedBag
    from pendulum_bag.mcap_writer import Ros2McapWriter
    from pendulum_bag.ros2_format import QosProfile

    topic = "/pendulum/joint_states"
    sent = [(1_700_000_000_000_000_000 + 1_000_000 * k, _joint_state_cdr(k * 1_000_000, "pendulum", 0.1 * k))
            for k in range(300)]
    live = LiveView(0)
    assert live.host == "127.0.0.1" and live.port > 0
    bag = ServedBag(Ros2McapWriter(tmp_path / "run.mcap"), live)
    try:
        bag.add_topic(topic, JOINT_STATE, [QosProfile(depth=5000)])
        bag.add_topic("/pendulum/other", JOINT_STATE)  # advertised, not subscribed
        with FoxgloveClient(live.url, [topic]) as client:
            client.wait_subscribed(30.0)
            deadline = time.monotonic() + 5.0
            while not live.has_clients(topic) and time.monotonic() < deadline:
                time.sleep(0.01)
            for log_time, data in sent[:100]:
                bag.write(topic, data, log_time, log_time - 5)
            messages = [(topic, data, log_time, log_time - 5) for log_time, data in sent[100:]]
            bounds = (0, 5, 10, 60, 110, 160, 200)  # takes of 5 (one by one) and 40-50 (in bulk)
            for start, stop in zip(bounds, bounds[1:]):
                bag.write_messages(messages[start:stop])
            deadline = time.monotonic() + 30.0
            while len(client.received.messages[topic]) < len(sent) and time.monotonic() < deadline:
                time.sleep(0.05)
    finally:
        bag.close()
    assert client.error is None, client.error
    assert client.subprotocol in ("foxglove.sdk.v1", "foxglove.websocket.v1")
    assert client.received.messages[topic] == sent  # the same bytes, in order, with the bag's log time
    assert "/pendulum/other" not in client.received.messages
    channels = bag_channels(tmp_path / "run.mcap")
    for name in (topic, "/pendulum/other"):
        assert advertised(client.received.channels[name]) == channels[name], name
    assert channels[topic][:2] == (JOINT_STATE, "ros2msg") and channels[topic][3] == "cdr"
    assert live.published == len(sent) and live.errors == 0
    bag.close()  # closing twice is a no-op


@pytest.mark.ros
def test_a_client_that_stops_reading_does_not_hold_the_recorder(tmp_path):
    """Its queue overflows (the SDK drops its oldest messages): every write still returns."""
    from pendulum_bag.live_view import LiveView, ServedBag
    from pendulum_bag.mcap_writer import Ros2McapWriter

    topic = "/pendulum/joint_states"
    live = LiveView(0, message_backlog=64)
    bag = ServedBag(Ros2McapWriter(tmp_path / "run.mcap"), live)
    data = _joint_state_cdr(0, "pendulum", 0.0) + bytes(4000)
    try:
        bag.add_topic(topic, JOINT_STATE)
        with FoxgloveClient(live.url, [topic], read=False) as client:
            client.wait_subscribed(30.0)
            for k in range(20_000):  # 80 MB for a client that reads nothing
                bag.write(topic, data, k, k)
    finally:
        bag.close()
    assert bag.topics[topic].message_count == 20_000
    from mcap.reader import make_reader
    with open(tmp_path / "run.mcap", "rb") as handle:
        assert make_reader(handle).get_summary().statistics.message_count == 20_000


@pytest.mark.ros
def test_a_busy_port_is_one_line_and_leaves_no_bag(tmp_path):
    from pendulum_bag.live_view import LiveView, LiveViewError
    from pendulum_bag.recorder import main as recorder_main

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        with pytest.raises(LiveViewError, match=f"cannot serve the live view on 127.0.0.1:{port}"):
            LiveView(port)
        out = subprocess.run([sys.executable, "-m", "pendulum_bag.recorder", "--out",
                              str(tmp_path / "x.mcap"), "--foxglove", str(port)],
                             capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "cannot serve the live view" in lines[0] and "Traceback" not in out.stderr
    assert not (tmp_path / "x.mcap").exists()
    with pytest.raises(LiveViewError, match="0..65535"):
        LiveView(70000)
    assert recorder_main  # the console script's module imports


def test_bringup_refuses_live_view_options_it_cannot_serve(tmp_path):
    from pendulum_experiment.bringup import main

    for argv in (["--foxglove", "8765", "--no-bag"], ["--foxglove", "-1"], ["--foxglove-host", "0.0.0.0"]):
        assert main([*argv, "--duration", "1", "--quiet", "--out", str(tmp_path / "x")]) == 2, argv
    assert not (tmp_path / "x").exists()


def test_the_layout_in_docs_is_live_views_on_the_controllers_signals():
    from afsmc_common.signals import SIGNALS
    from pendulum_bag.live_view import foxglove_layout

    shipped = json.loads((ROOT / "docs" / "foxglove_layout.json").read_text())
    assert shipped == foxglove_layout(), \
        "regenerate it: python -m pendulum_bag.live_view --layout docs/foxglove_layout.json"
    config = shipped["configById"]
    phase = config["Plot!phase_portrait"]
    assert phase["xAxisVal"] == "custom"
    assert phase["xAxisPath"]["value"] == "/pendulum/joint_states.position[0]"
    assert phase["paths"][0]["value"] == "/pendulum/joint_states.velocity[0]"
    for panel in ("Plot!tracking_error", "Plot!delta_l", "Plot!sliding_variable", "Plot!counters"):
        for path in config[panel]["paths"]:
            found = re.fullmatch(r"/pendulum/controller_state\.position\[(\d+)\]", path["value"])
            index = int(found.group(1))
            assert SIGNALS[index] == {"e": "error"}.get(path["label"], path["label"]), path
    labels = {path["label"] for path in config["Plot!counters"]["paths"]}
    assert {"rejected_measurements", "stale", "watchdog_trips"} <= labels

    def panels(node):
        return [node] if isinstance(node, str) else panels(node["first"]) + panels(node["second"])
    assert sorted(panels(shipped["layout"])) == sorted(config)


def test_a_client_watching_a_bringup_decodes_what_the_bag_holds(ros_env, tmp_path):
    """bringup --foxglove 0: the client reads the recorder's address from its log, subscribes to
    joint_states and controller_state, and decodes (rosbags) at least 100 of each; every one
    equals, bytes and log time, a message the bag holds with its stamp."""
    from afsmc_common import status
    from afsmc_common.codec import header_stamp_ns

    package_prefix(ros_env)
    duration = 3.0
    out = tmp_path / "run"
    with Bringup(ros_env, out, "--duration", str(duration), "--mode", "lockstep",
                 "--real-time-factor", "1.0", "--foxglove", "0") as run:
        log = out / "logs" / "recorder.log"
        deadline = time.monotonic() + 120.0
        url = None
        while url is None and time.monotonic() < deadline and run.process.poll() is None:
            text = log.read_text() if log.is_file() else ""
            found = re.search(r"serving the live view on (ws://\S+)", text)
            url = found.group(1) if found else None
            time.sleep(0.1)
        assert url is not None and url.startswith("ws://127.0.0.1:"), \
            f"no live view address (bringup status {run.process.poll()})"
        serving = status.last_event(out / "status" / "recorder.jsonl", "serving")
        assert serving is not None and serving["url"] == url, serving  # what the benches read
        with FoxgloveClient(url, STREAMS) as client:
            client.wait_subscribed(60.0)
            code = run.wait()
        assert code == 0, f"bringup failed ({code}): {run.stderr[-2000:]}"
        assert_no_process_left(run)
    assert client.error is None, client.error
    store = _typestore()
    # the bag by topic and stamp: {log time: CDR bytes} (a stale controller re-sends one stamp)
    bag_messages: dict[str, dict[int, dict[int, bytes]]] = {topic: {} for topic in STREAMS}
    from mcap.reader import make_reader
    with open(out / "run.mcap", "rb") as handle:
        for _, channel, message in make_reader(handle).iter_messages():
            if channel.topic in bag_messages:
                stamp = header_stamp_ns(message.data)
                bag_messages[channel.topic].setdefault(stamp, {})[message.log_time] = message.data
    channels = bag_channels(out / "run.mcap")
    for topic in STREAMS:
        live = client.received.messages[topic]
        decoded = [store.deserialize_cdr(data, JOINT_STATE) for _, data in live]
        stamps = {_stamp(message) for message in decoded}
        print(f"{topic}: {len(decoded)} messages decoded live ({len(stamps)} stamps), the bag holds "
              f"{sum(map(len, bag_messages[topic].values()))} ({len(bag_messages[topic])} stamps)")
        assert len(decoded) >= 100, (topic, len(decoded))
        assert advertised(client.received.channels[topic]) == channels[topic]
        for (log_time, data), message in zip(live, decoded):
            held = bag_messages[topic].get(_stamp(message), {})
            assert held.get(log_time) == data, f"{topic} at stamp {_stamp(message)}: not as the bag holds it"
            in_bag = store.deserialize_cdr(held[log_time], JOINT_STATE)
            assert list(in_bag.name) == list(message.name)
            assert np.array_equal(in_bag.position, message.position, equal_nan=True)
            assert np.array_equal(in_bag.velocity, message.velocity, equal_nan=True)
    # the live view's messages are the run's: joint_states of the plant, the controller's signals
    first = store.deserialize_cdr(client.received.messages["/pendulum/controller_state"][-1][1], JOINT_STATE)
    from afsmc_common.signals import SIGNALS
    assert list(first.name[:len(SIGNALS)]) == list(SIGNALS)
