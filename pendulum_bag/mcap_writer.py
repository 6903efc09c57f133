"""`Ros2McapWriter`: MCAP written the way rosbag2's MCAP storage plugin (Jazzy) writes it.

The `mcap` library knows nothing of ROS; this adapter adds the ROS part:

* header profile `ros2`;
* one schema per type: name `pkg/msg/Type`, encoding `ros2msg`, data the full message
  definition (`ros2_format.message_definition`);
* one channel per topic: message encoding `cdr`, metadata `offered_qos_profiles` (rosbag2's
  version-9 YAML) and `topic_type_hash` (RIHS01);
* messages with log_time = receive time and publish_time = source time [ns];
* zstd chunks, each closed once it holds `chunk_interval_ns` of log time (default 1 s) or
  `chunk_size` bytes, and on `flush()`; every closed chunk is in the OS's hands at once, so the
  file is readable by a streaming MCAP reader up to its last closed chunk at every moment (a
  SIGKILL loses at most the open chunk);
* a metadata record `rosbag2` with `serialized_metadata` (rosbag2's BagMetadata YAML) when
  opened and again, with the final counts, on close, as rosbag2's SequentialWriter does;
* any other metadata records the caller adds (run information);
* on close, the summary (schemas, channels, statistics, chunk and metadata indexes).
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType

from mcap.writer import CompressionType, Writer

from . import ros2_format
from .ros2_format import QosProfile, TopicRecord

#: a chunk is closed once its messages span this much log time [ns]
DEFAULT_CHUNK_INTERVAL_NS = 1_000_000_000
#: ... or once it holds this many uncompressed bytes
DEFAULT_CHUNK_SIZE = 4 * 1024 * 1024
_INT64_MAX = 2**63 - 1


class Ros2McapWriter:
    """Write one rosbag2-compatible MCAP file; use as a context manager.

        with Ros2McapWriter("run.mcap", custom_data={"scenario": "generic_orbit"}) as bag:
            bag.add_topic("/pendulum/joint_states", "sensor_msgs/msg/JointState", [qos])
            bag.write("/pendulum/joint_states", cdr_bytes, log_time_ns, publish_time_ns)
            bag.add_metadata("run", {"scenario": "generic_orbit"})
    """

    def __init__(self, path: str | os.PathLike, *,
                 chunk_interval_ns: int = DEFAULT_CHUNK_INTERVAL_NS,
                 chunk_size: int = DEFAULT_CHUNK_SIZE,
                 custom_data: Mapping[str, str] | None = None,
                 ros_distro: str | None = None) -> None:
        self.path = Path(path)
        self.chunk_interval_ns = int(chunk_interval_ns)
        self.custom_data = dict(custom_data or {})
        self.ros_distro = ros_distro if ros_distro is not None else os.environ.get("ROS_DISTRO", "jazzy")
        self._stream = open(self.path, "wb")  # closed in close()
        self._writer = Writer(self._stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library=f"afsmc_pendulum pendulum_bag / {_mcap_library()}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._topics: dict[str, TopicRecord] = {}
        self._chunk_start_ns: int | None = None
        self._chunk_opened_wall: float | None = None
        self._first_log_ns: int | None = None
        self._last_log_ns: int | None = None
        self._closed = False
        self._write_bag_metadata()
        self._stream.flush()

    # -- context manager ------------------------------------------------------------------------
    def __enter__(self) -> Ros2McapWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()

    # -- topics and messages --------------------------------------------------------------------
    @property
    def topics(self) -> dict[str, TopicRecord]:
        """Topic name -> its record (type, offered QoS, hash, messages written so far)."""
        return self._topics

    def add_topic(self, topic: str, type_name: str, offered_qos: Sequence[QosProfile] = (), *,
                  definition: str | None = None, type_hash: str | None = None) -> None:
        """Create the channel of `topic` (and the schema of its type, once per type).

        `definition` and `type_hash` default to the installed .msg and .json of `type_name`.
        Adding a topic twice keeps the first.
        """
        if topic in self._channels:
            return
        type_name = ros2_format.canonical_type_name(type_name)
        if type_name not in self._schemas:
            text = definition if definition is not None else ros2_format.message_definition(type_name)
            self._schemas[type_name] = self._writer.register_schema(
                name=type_name, encoding="ros2msg", data=text.encode())
        type_hash = type_hash if type_hash is not None else ros2_format.type_description_hash(type_name)
        offered = tuple(offered_qos)
        self._channels[topic] = self._writer.register_channel(
            topic=topic, message_encoding="cdr", schema_id=self._schemas[type_name],
            metadata={"offered_qos_profiles": ros2_format.dump_qos_profiles(offered),
                      "topic_type_hash": type_hash})
        self._topics[topic] = TopicRecord(topic, type_name, offered, type_hash)

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        """Append one CDR message of `topic` (added before) received at log_time_ns [ns]."""
        if (self._chunk_start_ns is not None
                and log_time_ns - self._chunk_start_ns >= self.chunk_interval_ns):
            self.flush()
        channel = self._channels[topic]
        self._writer.add_message(channel_id=channel, log_time=int(log_time_ns), data=data,
                                 publish_time=int(publish_time_ns))
        if self._chunk_start_ns is None:
            self._chunk_start_ns = int(log_time_ns)
            self._chunk_opened_wall = time.monotonic()
        self._topics[topic].message_count += 1
        if self._first_log_ns is None or log_time_ns < self._first_log_ns:
            self._first_log_ns = int(log_time_ns)
        if self._last_log_ns is None or log_time_ns > self._last_log_ns:
            self._last_log_ns = int(log_time_ns)

    def flush(self) -> None:
        """Close the open chunk (if it has messages) and hand everything to the OS."""
        self._writer.flush()
        self._chunk_start_ns = None
        self._chunk_opened_wall = None

    def flush_if_older_than(self, seconds: float) -> None:
        """`flush` if the open chunk was opened more than `seconds` of wall time ago.

        For a recorder whose topics may fall silent: call it from a timer, so that the last
        messages before a crash are never held back longer than that.
        """
        if self._chunk_opened_wall is not None and time.monotonic() - self._chunk_opened_wall >= seconds:
            self.flush()

    def add_metadata(self, name: str, values: Mapping[str, str]) -> None:
        """Write a metadata record `name` of string keys and values (e.g. run information)."""
        self._writer.add_metadata(name, {str(k): str(v) for k, v in values.items()})

    # -- end ------------------------------------------------------------------------------------
    def bag_metadata_yaml(self) -> str:
        """rosbag2's serialized_metadata of what has been written so far."""
        start = self._first_log_ns if self._first_log_ns is not None else _INT64_MAX
        duration = (self._last_log_ns - self._first_log_ns) if self._first_log_ns is not None else 0
        return ros2_format.bag_metadata_yaml(
            list(self._topics.values()), self.path.name, start, duration,
            custom_data=self.custom_data, ros_distro=self.ros_distro)

    def _write_bag_metadata(self) -> None:
        self._writer.add_metadata("rosbag2", {"serialized_metadata": self.bag_metadata_yaml()})

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Close the last chunk, write the final `rosbag2` metadata and the summary."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.flush()
            self._write_bag_metadata()
            self._writer.finish()
        finally:
            self._stream.close()


def _mcap_library() -> str:
    from mcap.writer import LIBRARY_IDENTIFIER

    return LIBRARY_IDENTIFIER
