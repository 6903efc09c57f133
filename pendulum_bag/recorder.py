"""`recorder`: record a run's topics, as published (raw CDR), to a rosbag2-compatible MCAP file.

    recorder [--out run.mcap] [--namespace /pendulum] [--topics T ...] [--metadata FILE]
             [--foxglove PORT [--foxglove-host HOST]] [--ros-args ...]

`--foxglove PORT` also serves what is recorded live to Foxglove (pendulum_bag.live_view).

Topics: by default every topic under the namespace (/pendulum) plus /clock, discovered from the
ROS graph every `--discovery-period` s, so that topics appearing later are picked up; with
`--topics`, exactly those; with `--contract` the stack's own topics are subscribed at once, with
their contract types and QoS, before anything publishes them. The loop's streams (joint_states,
command) are the exception either way: a writer hands each message to its readers one after the
other, in the order it met them, about 10 us apart on a small machine, so the recorder
subscribes to them only once their reader in the loop (the controller, the plant: any other
node's reader) is on the graph, or LOOP_READER_WAIT s after it saw their first publisher if no
such reader comes, and the loop's reader is served first. Each topic is subscribed with
raw=True and a QoS compatible with all the publishers it has when discovered (reliable if they
all are, transient_local if they all are: rosbag2's adapt_request_to_offers), and its channel
carries their offered profiles.

The subscriptions' queues are emptied every 10 ms, each batch written in order of receive time:
log_time = the message's receive time (the rmw's reception timestamp, system clock),
publish_time = its source timestamp [ns]. Chunks (zstd) are closed once they span
`--chunk-interval` s of log time (0.9 s), and by a timer when the topics fall silent, so after a
SIGKILL the streaming MCAP reader reads the file up to less than 1 s before the kill.
SIGINT / SIGTERM finish the file (last chunk, rosbag2 metadata, summary) and exit 0: they only
ask to stop, so no write is cut off halfway (a record torn by an exception would leave the last
chunk unreadable).

A full disk (or any other write error) stops the recording: the chunk being written when the
filesystem ran out goes into the space the writer holds in reserve, the file gets its end and
the metadata record `incomplete` (see mcap_writer), and the recorder says "disk full" and what
the file holds in one line on stderr and exits 1. Where even the reserve did not suffice, the
file ends at its last whole chunk without summary (`recover` finishes it), and the line says so.

Exit status: 0 stopped by SIGINT / SIGTERM with the file finished; 1 the file could not be
written (a full disk: the line says what it holds); 2 bad arguments (a --metadata file that
cannot be read, a --ros-args rcl refuses).

Every second the recorder publishes its status on /diagnostics: messages recorded per topic,
messages lost on the way (numbers skipped in a topic's lone publisher's sequence: WARN) and
not recorded (taken after the bag stopped taking them: ERROR, with why).

Metadata records: `afsmc_pendulum` (package version, the recorder's settings), whatever the
`--metadata` JSON / YAML file holds (see run_info.load_metadata_file), e.g. the scenario as the
launcher knows it, and `parameters <node>` for every node of the namespace, asked once through
its parameter services when it is discovered.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.srv import GetParameters, ListParameters
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args

from afsmc_common import contract, status
from afsmc_common.health import Health, Level
from afsmc_common.managed import DIAGNOSTICS_PERIOD, DIAGNOSTICS_QOS, diagnostic_array
from afsmc_common.ros_arguments import ArgumentError
from afsmc_common.runtime import (
    StopSignals,
    init_rclpy,
    make_executor,
    qos_profile,
    shut_down,
    spin_until_stopped,
)

from . import live_view
from .mcap_writer import BagWriteError, Ros2McapWriter
from .ros2_format import DefinitionNotFoundError, QosProfile
from .run_info import RUN_RECORD, MetadataFileError, as_record, load_metadata_file, run_record

NODE_NAME = "pendulum_recorder"
DEFAULT_NAMESPACE = "/pendulum"
#: depth of the recorder's best-effort subscriptions (reliable ones keep all): history does not
#: affect compatibility, and a deep queue rides out a slow disk write at 1 kHz
SUBSCRIPTION_DEPTH = 1000
#: at most this many messages of one topic are taken in one go (so no topic starves the others)
TAKE_LIMIT = 100_000
#: how often the subscriptions' queues are emptied into the bag [s]
DEFAULT_TAKE_PERIOD = 0.01
#: a chunk is closed once it spans this much log time [s]: with the take period, the time a
#: batch waits to be written and the idle check, a SIGKILL then loses less than 1 s of data
DEFAULT_CHUNK_INTERVAL = 0.9
#: how often an open chunk is checked for being older than the chunk interval [s]
IDLE_CHECK_PERIOD = 0.05


def offered_profile(qos: QoSProfile) -> QosProfile:
    """Return a discovered endpoint's QoS as rosbag2 stores it (policy names, durations in ns)."""
    return QosProfile(
        history=qos.history.name.lower(),
        depth=int(qos.depth),
        reliability=qos.reliability.name.lower(),
        durability=qos.durability.name.lower(),
        deadline_ns=int(qos.deadline.nanoseconds),
        lifespan_ns=int(qos.lifespan.nanoseconds),
        liveliness=qos.liveliness.name.lower(),
        liveliness_lease_duration_ns=int(qos.liveliness_lease_duration.nanoseconds),
        avoid_ros_namespace_conventions=bool(qos.avoid_ros_namespace_conventions))


def subscription_qos(offers: Sequence[QoSProfile]) -> QoSProfile:
    """Return a QoS that connects to every offer: reliable / transient_local only if all are.

    A reliable subscription keeps all: if the recorder falls behind, the publishers wait for it
    (a lockstep loop slows down) instead of its queue dropping the oldest samples."""
    reliable = bool(offers) and all(q.reliability == ReliabilityPolicy.RELIABLE for q in offers)
    latched = bool(offers) and all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offers)
    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL if reliable else HistoryPolicy.KEEP_LAST, depth=SUBSCRIPTION_DEPTH,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def message_class(type_name: str) -> type:
    """Return the Python message class of `pkg/msg/Type`."""
    package, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), name)


#: the log line that says a subscription has met its publisher (see RecorderNode._report_matches)
MATCHED = "matched"
MATCH_CHECK_PERIOD = 0.02


#: the contract's topics of `--contract`, subscribed up front but for the loop's streams; true_state
#: is found by discovery (subscribed up front it would add an empty channel to the bag of every
#: run with an ideal sensor)
_CONTRACT_TOPICS = (contract.JOINT_STATES, contract.COMMAND, contract.CONTROLLER_STATE,
                    contract.REFERENCE_WINDOWS, contract.CLOCK_TOPIC)


#: the loop's streams: the recorder subscribes to them after their reader in the loop (module
#: docstring), waiting at most LOOP_READER_WAIT s after their first publisher was seen
_LOOP_STREAMS = (contract.JOINT_STATES, contract.COMMAND)
LOOP_READER_WAIT = 1.0


def contract_topics(namespace: str) -> list[tuple[str, str, QoSProfile]]:
    """The stack's topics (afsmc_common.contract): (topic, type, the QoS its publisher offers)."""
    return [(topic.resolved(namespace), topic.type, qos_profile(topic.qos)) for topic in _CONTRACT_TOPICS]


def subscribed_up_front(namespace: str) -> list[str]:
    """The topics `recorder --contract` subscribes to at its start, before any publisher (its
    `subscribed` status events): the contract's but for the loop's streams."""
    return [topic.resolved(namespace) for topic in _CONTRACT_TOPICS if topic not in _LOOP_STREAMS]


def _qualified(namespace: str, name: str) -> str:
    """A node's fully qualified name from the graph's (namespace, name)."""
    return f"{namespace.rstrip('/')}/{name}"


def in_namespace(topic: str, namespace: str) -> bool:
    namespace = "/" + namespace.strip("/")
    return namespace == "/" or topic == namespace or topic.startswith(namespace + "/")


class RecorderNode(Node):
    """Subscribes raw to the selected topics and forwards every message to a Ros2McapWriter."""

    def __init__(self, writer: Ros2McapWriter, *, namespace: str = DEFAULT_NAMESPACE,
                 topics: Sequence[str] | None = None, discovery_period: float = 0.2,
                 chunk_interval: float = DEFAULT_CHUNK_INTERVAL,
                 take_period: float = DEFAULT_TAKE_PERIOD, contract: bool = False) -> None:
        super().__init__(NODE_NAME)
        self.writer = writer
        self.namespace = namespace
        self.explicit_topics = set(topics) if topics else None
        self.chunk_interval = chunk_interval
        # the subscriptions live on a node that no executor spins: a timer takes what they hold
        # every take_period, so the executor wakes 100 times a second instead of once per message
        self._subscriber = rclpy.create_node(f"{NODE_NAME}_subscriptions", context=self.context)
        #: the recorder's own nodes, by fully qualified name: not the loop's, not asked for parameters
        self._own_nodes = {self.get_fully_qualified_name(), self._subscriber.get_fully_qualified_name()}
        self._recorded: dict[str, object] = {}
        self._skipped: set[str] = set()
        self.received: dict[str, int] = {}
        self._parameter_queries: dict[str, tuple] = {}  # node -> (list client, get client)
        self.parameters_recorded: list[str] = []
        self._matched: set[str] = set()
        #: why the bag takes no more messages (a full disk); the recorder then stops
        self.write_failure: BagWriteError | None = None
        self.not_recorded = 0  # messages taken after the bag stopped taking them
        self.lost: dict[str, int] = {}  # topic -> messages its lone publisher sent that never came
        self._last_sequence: dict[str, int] = {}
        self._loop_streams = {stream.resolved(namespace) for stream in _LOOP_STREAMS}
        self._first_publisher: dict[str, float] = {}  # loop stream -> when its first publisher was seen
        self._deferred: dict[str, tuple[str, QoSProfile]] = {}  # contract loop streams not subscribed yet
        if contract:
            for topic, type_name, qos in contract_topics(namespace):
                if topic in self._loop_streams and self.wants(topic):
                    self._deferred[topic] = (type_name, qos)
                elif self.wants(topic):
                    self._subscribe(topic, type_name, [qos])
        self._discover()
        if self._deferred:  # looked for as often as the matches, until they are subscribed
            self._deferred_check = self.create_timer(MATCH_CHECK_PERIOD, self._subscribe_deferred)
        self.create_timer(discovery_period, self._discover)
        self.create_timer(MATCH_CHECK_PERIOD, self._report_matches)
        self.create_timer(take_period, self.take_all)
        self.create_timer(min(IDLE_CHECK_PERIOD, chunk_interval / 4.0), self._flush_idle_chunk)
        self._diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", DIAGNOSTICS_QOS)
        self.create_timer(DIAGNOSTICS_PERIOD, self._publish_diagnostics)

    def health(self) -> Health:
        """What was recorded per topic and what was not (ERROR once the bag takes no more)."""
        values = {"topics": len(self._recorded), "messages": sum(self.received.values()),
                  "lost": sum(self.lost.values()), "not_recorded": self.not_recorded,
                  **{f"messages {topic}": count for topic, count in self.received.items()},
                  **{f"lost {topic}": count for topic, count in self.lost.items()}}
        if self.write_failure is not None:
            return Health(Level.ERROR, f"recording stopped: {self.write_failure}", values)
        if self.lost:
            return Health(Level.WARN, f"recording {len(self._recorded)} topics; "
                                      f"{sum(self.lost.values())} messages lost on the way", values)
        return Health(Level.OK, f"recording {len(self._recorded)} topics", values)

    def _publish_diagnostics(self) -> None:
        self._diagnostics.publish(diagnostic_array(self, self.health()))

    def wants(self, topic: str) -> bool:
        if self.explicit_topics is not None:
            return topic in self.explicit_topics
        return topic == "/clock" or in_namespace(topic, self.namespace)

    def _report_matches(self) -> None:
        """Log `matched <topic>` and emit a `matched` status event once a subscription is matched to
        a publisher: a launcher (bringup) waits for these events before letting a run begin."""
        for topic, subscription in self._recorded.items():
            if topic not in self._matched and subscription.get_publisher_count() > 0:
                self._matched.add(topic)
                self.get_logger().info(f"{MATCHED} {topic}")
                status.emit("matched", topic=topic)

    def _discover(self) -> None:
        self._report_matches()
        self._query_parameters()
        for topic, types in self.get_topic_names_and_types():
            if (topic in self._recorded or topic in self._skipped or topic in self._deferred
                    or not self.wants(topic)):
                continue
            endpoints = self.get_publishers_info_by_topic(topic)
            if not endpoints:
                continue  # only subscribers so far: wait for a publisher to learn its QoS
            if topic in self._loop_streams and not self._after_loop_reader(topic):
                continue
            if len(types) != 1:
                self.get_logger().warning(f"not recording {topic}: several types {types}")
                self._skipped.add(topic)
                continue
            self._subscribe(topic, types[0], [e.qos_profile for e in endpoints])

    def _subscribe_deferred(self) -> None:
        """Subscribe to each contract loop stream whose publisher is there, once its loop
        reader is too (or LOOP_READER_WAIT s after the publisher was first seen)."""
        for topic, (type_name, qos) in list(self._deferred.items()):
            if self.get_publishers_info_by_topic(topic) and self._after_loop_reader(topic):
                del self._deferred[topic]
                self._subscribe(topic, type_name, [qos])
        if not self._deferred:
            self._deferred_check.cancel()

    def _after_loop_reader(self, topic: str) -> bool:
        """True once `topic`, which has a publisher, has a reader of another node than the
        recorder's, or its first publisher was seen LOOP_READER_WAIT s ago."""
        first = self._first_publisher.setdefault(topic, time.monotonic())
        if any(_qualified(reader.node_namespace, reader.node_name) not in self._own_nodes
               for reader in self.get_subscriptions_info_by_topic(topic)):
            return True
        return time.monotonic() - first >= LOOP_READER_WAIT

    def _subscribe(self, topic: str, type_name: str, offers: list[QoSProfile]) -> None:
        if self.write_failure is not None:
            return
        try:
            msg_type = message_class(type_name)
            self.writer.add_topic(topic, type_name, [offered_profile(q) for q in offers])
        except BagWriteError as error:
            self.write_failure = error
            return
        except (ImportError, AttributeError, ValueError, DefinitionNotFoundError) as error:
            self.get_logger().warning(f"not recording {topic} ({type_name}): {error}")
            self._skipped.add(topic)
            return
        self.received[topic] = 0
        self._recorded[topic] = self._subscriber.create_subscription(
            msg_type, topic, lambda data, info: None, subscription_qos(offers), raw=True)
        self.get_logger().info(f"recording {topic} ({type_name})")
        status.emit("subscribed", topic=topic, type=type_name)

    def _query_parameters(self) -> None:
        """Ask each node of the namespace, once, for all its parameters; each answer becomes a
        metadata record `parameters <node>` (name -> value, JSON for non-strings)."""
        for name, namespace in self.get_node_names_and_namespaces():
            node = _qualified(namespace, name)
            if (node in self._parameter_queries or node in self._own_nodes
                    or not in_namespace(node, self.namespace)):
                continue
            list_client = self.create_client(ListParameters, f"{node}/list_parameters")
            get_client = self.create_client(GetParameters, f"{node}/get_parameters")
            self._parameter_queries[node] = (list_client, get_client)
        for node, (list_client, get_client) in list(self._parameter_queries.items()):
            if list_client is None or not (list_client.service_is_ready() and get_client.service_is_ready()):
                continue
            self._parameter_queries[node] = (None, get_client)  # asked once
            future = list_client.call_async(ListParameters.Request())
            future.add_done_callback(
                lambda f, node=node, client=get_client: self._get_parameters(node, client, f))

    def _get_parameters(self, node: str, client, listed) -> None:
        names = list(listed.result().result.names) if listed.result() is not None else []
        future = client.call_async(GetParameters.Request(names=names))
        future.add_done_callback(lambda f: self._record_parameters(node, names, f))

    def _record_parameters(self, node: str, names: list[str], answered) -> None:
        if answered.result() is None:
            return
        values = {name: parameter_value_to_python(value)
                  for name, value in zip(names, answered.result().values)}
        if self.write_failure is not None:
            return
        try:
            self.writer.add_metadata(f"parameters {node}", as_record(values))
        except BagWriteError as error:
            self.write_failure = error
            return
        self.parameters_recorded.append(node)
        self.get_logger().info(f"recorded the {len(values)} parameters of {node}")

    def take_all(self) -> int:
        """Write every message the subscriptions hold, in order of receive time; return how many."""
        batch = []
        for topic, subscription in self._recorded.items():
            single = None  # one publisher: its sequence numbers tell the messages lost on the way
            for _ in range(TAKE_LIMIT):
                with subscription.handle:
                    taken = subscription.handle.take_message(subscription.msg_type, True)
                if taken is None:
                    break
                data, info = taken
                if single is None:
                    single = subscription.get_publisher_count() == 1
                self._count_lost(topic, info.get("publication_sequence_number"), single)
                received = info.get("received_timestamp") or time.time_ns()
                batch.append((topic, data, received, info.get("source_timestamp") or received))
        batch.sort(key=lambda item: item[2])
        written = len(batch)
        if self.write_failure is not None:
            written = 0
        elif batch:
            before = self.writer.messages_written
            try:
                self.writer.write_messages(batch)
            except BagWriteError as error:
                self.write_failure = error
                written = self.writer.messages_written - before  # the first ones are in the file
        self.not_recorded += len(batch) - written
        received = self.received
        for topic, _, _, _ in batch[:written]:
            received[topic] += 1
            if received[topic] == 1:  # the stream is in the bag from here on
                status.emit("received", topic=topic)
        return len(batch)

    def _count_lost(self, topic: str, seq: object, single: bool) -> None:
        """Count the numbers skipped in a lone publisher's sequence as lost (a reader fallen
        behind a keep-last writer); another publisher's or a restarted one's are not."""
        if not isinstance(seq, int) or not 0 < seq < 2 ** 63:
            return
        last = self._last_sequence.get(topic)
        if single and last is not None and seq > last + 1:
            self.lost[topic] = self.lost.get(topic, 0) + seq - last - 1
        self._last_sequence[topic] = seq

    def destroy_node(self) -> None:
        self._subscriber.destroy_node()
        super().destroy_node()

    def _flush_idle_chunk(self) -> None:
        if self.write_failure is None:
            try:
                self.writer.flush_if_older_than(self.chunk_interval)
            except BagWriteError as error:
                self.write_failure = error


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="recorder", description="Record a run's topics (raw CDR) to a rosbag2-compatible MCAP file.")
    parser.add_argument("--out", type=Path, default=Path("run.mcap"), help="bag file (default run.mcap)")
    parser.add_argument("--namespace", default=DEFAULT_NAMESPACE,
                        help="record every topic under this namespace, plus /clock (default /pendulum)")
    parser.add_argument("--topics", nargs="+", default=None, metavar="TOPIC",
                        help="record exactly these topics instead")
    parser.add_argument("--metadata", type=Path, default=None,
                        help="JSON or YAML file of run information to store as metadata records")
    parser.add_argument("--chunk-interval", type=float, default=DEFAULT_CHUNK_INTERVAL,
                        help="close a chunk at least this often [s] (bounds the loss on a crash; "
                             f"default {DEFAULT_CHUNK_INTERVAL})")
    parser.add_argument("--discovery-period", type=float, default=0.2,
                        help="how often to look for new topics [s]")
    parser.add_argument("--contract", action="store_true",
                        help="subscribe at once to the stack's topics (joint_states, command, "
                             "controller_state, reference under the namespace, and /clock) with "
                             "their contract types and QoS, before any publisher exists, so that "
                             "a run started after the recorder whose nodes wait for their "
                             "subscribers (as bringup's do) loses not even its first messages; "
                             "joint_states and command once their loop reader is there too")
    live_view.add_arguments(parser)  # --foxglove PORT, --foxglove-host HOST: the live view
    return parser


def main(args: list[str] | None = None) -> int:
    argv = sys.argv if args is None else ["recorder", *args]
    options = build_parser().parse_args(remove_ros_args(argv)[1:])
    # SIGINT / SIGTERM from here on only ask to stop: never an exception inside a write
    with StopSignals() as stop:
        return _record(options, argv, stop)


def _open_bag(options: argparse.Namespace) -> tuple[Ros2McapWriter | live_view.ServedBag, dict] | int:
    """Check the options, start the live view if asked, open the bag: (writer, the metadata
    file's records), or the exit status after a one-line error (2 bad input, 1 write error)."""
    try:
        if not options.chunk_interval > 0.0 or not options.discovery_period > 0.0:
            raise ValueError("--chunk-interval and --discovery-period must be > 0 s")
        records = load_metadata_file(options.metadata) if options.metadata else {}
        if options.out.parent != Path("."):
            options.out.parent.mkdir(parents=True, exist_ok=True)
        live = live_view.start_from_options(options)  # before the bag: a busy port leaves no file
    except (MetadataFileError, ValueError, OSError, live_view.LiveViewError) as error:
        print(f"recorder: {error}", file=sys.stderr)
        return 2
    try:
        writer = Ros2McapWriter(options.out, chunk_interval_ns=round(options.chunk_interval * 1e9),
                                custom_data=records.get("run"))
    except (OSError, BagWriteError) as error:
        if live is not None:  # no bag, no live view
            live.close()
        if isinstance(error, BagWriteError):
            print(f"recorder: {error}", file=sys.stderr)
            return 1
        print(f"recorder: cannot write {options.out}: {error.strerror or error}", file=sys.stderr)
        return 2
    if live is not None:  # the bag's topics and messages also go to the live view
        writer = live_view.ServedBag(writer, live)
        print(f"recorder: serving the live view on {live.url}", file=sys.stderr, flush=True)
        status.emit("serving", url=live.url)
    return writer, records


def _record(options: argparse.Namespace, argv: list[str], stop: StopSignals) -> int:
    opened = _open_bag(options)
    if isinstance(opened, int):
        return opened
    writer, records = opened
    counts: dict[str, int] = {}
    node = None
    try:
        writer.add_metadata(RUN_RECORD, run_record(
            "recorder", namespace=options.namespace, topics=options.topics or "",
            chunk_interval=options.chunk_interval, out=str(options.out)))
        for name, values in records.items():
            writer.add_metadata(name, values)
        writer.flush()
        init_rclpy(argv, signal_handler_options=SignalHandlerOptions.NO)
        node = RecorderNode(writer, namespace=options.namespace, topics=options.topics,
                            discovery_period=options.discovery_period,
                            chunk_interval=options.chunk_interval, contract=options.contract)
        spinner = make_executor()  # the nodes' EventsExecutor: less CPU per timer wake-up
        try:
            spinner.add_node(node)
            spin_until_stopped(spinner, node, stop, until=lambda: node.write_failure is not None)
        except ExternalShutdownException:
            pass
        finally:
            stop.ignore()  # the bag's end is written whatever comes now
            try:
                node.take_all()  # what arrived since the last take
            except Exception as error:  # noqa: BLE001 - a late take must not lose the file
                print(f"recorder: could not take the last messages: {error}", file=sys.stderr)
            counts = dict(node.received)
            try:
                writer.close()  # the file is whole before a teardown that might hang
            except BagWriteError as error:
                node.write_failure = error
            shut_down(spinner, node)
    except ArgumentError as error:
        writer.close()
        options.out.unlink(missing_ok=True)  # nothing was recorded
        print(f"recorder: {error}", file=sys.stderr)
        return 2
    except BagWriteError as error:  # while writing the start records
        _close_quietly(writer)
        print(f"recorder: {writer.failure or error}", file=sys.stderr)
        return 1
    finally:
        _close_quietly(writer)  # (again: a no-op once closed)
    failure = node.write_failure if node is not None else None
    if failure is not None:
        lost = f"; {node.not_recorded} messages taken after it were not recorded" if node.not_recorded else ""
        print(f"recorder: {writer.failure or failure}{lost}", file=sys.stderr)
        return 1
    status.emit("wrote", path=str(options.out), messages=counts,
                dropped=sum(node.lost.values()) if node is not None else 0)
    print(f"recorder: wrote {options.out}: "
          + ", ".join(f"{topic} {count}" for topic, count in sorted(counts.items())), file=sys.stderr)
    return 0


def _close_quietly(writer: Ros2McapWriter) -> None:
    """Close `writer`; a failure to write the end is in writer.failure (reported by the caller)."""
    try:
        writer.close()
    except BagWriteError:
        pass


if __name__ == "__main__":
    sys.exit(main())
