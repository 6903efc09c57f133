"""bringup's own node on the run's graph: what the graph shows, and the run's gate (ROS).

`GraphRecorder` (the node `bringup_recorder` in the run's namespace) watches the graph for
readiness (`missing`: lifecycle states, topics, matches), hears the plant's /diagnostics (its
time and step count: the run's progress), answers a controller-less plant with delta_l = 0, and
opens the run (`open_gate`): its subscription to the reference, made once every process is up,
is the last one the reference waits for before its first window. Without a bag (--no-bag) it
also records the run's streams itself (`record`, run_rows.RunStreams). `GraphWatch` reviews
the graph for other graphs on the domain (graph_identity.GraphCensus).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence

from afsmc_common import contract
from afsmc_common.codec import joint_state

from .graph_identity import Endpoint, GraphCensus, fully_qualified
from .launch_plan import (
    ACTUATOR_NAME,
    BAG_RECORDER,
    BAG_RECORDER_SUBSCRIBER,
    CONFLICT_ADVICE,
    CONTROLLER,
    PLANT,
    REFERENCE,
    GraphConflict,
)
from .run_rows import Recording, RunStreams

#: the node name the graph gives an endpoint whose node it does not know yet (rmw's)
UNKNOWN_NODE_NAME = "_NODE_NAME_UNKNOWN_"
#: wall time [s] between two reviews of the graph (GraphWatch) while bringup waits or runs
CENSUS_PERIOD = 0.25


class GraphRecorder:
    """bringup's own node: checks the graph, follows the plant, opens the run (module docstring).

    With `record` each recorded topic goes through the run's SampleStreams (RunStreams), so
    that only the run's own stream enters the Recording: a topic counts as shared while it has
    more than one publisher, or while the census has not confirmed (`set_owned`) that its one
    publisher is a node of the run.
    """

    #: the name of bringup's own node, in the run's namespace
    NODE_NAME = "bringup_recorder"

    def __init__(self, namespace: str, nodes: Sequence[str], *, stamps: Sequence[int], record: bool,
                 drive_commands: bool, probe_commands: bool = False, true_state: bool = False) -> None:
        import rclpy

        self.namespace = namespace.rstrip("/") or ""
        self.nodes = list(nodes)
        self.record = record
        self.streams = RunStreams(stamps)
        self.recording = self.streams.recording
        #: topic key -> the census found only the run's own publishers on it
        self.owned: dict[str, bool] = {}
        #: the plant's last /diagnostics values (t, steps, lockstep_timeouts, ...) and when
        self.plant_values: dict[str, float] = {}
        self.plant_heard: float | None = None
        self.node = rclpy.create_node(self.NODE_NAME, namespace=namespace or "/")
        self.topic = {topic.name: topic.resolved(self.namespace)
                      for topic in (contract.JOINT_STATES, contract.TRUE_STATE, contract.COMMAND,
                                    contract.CONTROLLER_STATE, contract.REFERENCE_WINDOWS)}
        self.topic["clock"] = contract.CLOCK_TOPIC.name
        from afsmc_common.managed import LifecycleWatch  # rclpy's: bringup's core runs without ROS

        self.lifecycle = LifecycleWatch(self.node, self.namespace,
                                        [name for name in nodes if name in (PLANT, CONTROLLER, REFERENCE)])
        wanted = [key for key, on in (("joint_states", record or drive_commands),
                                      ("true_state", record and true_state),
                                      ("controller_state", record),
                                      ("command", record and probe_commands)) if on]
        self.subscriptions = {key: self._subscribe(key) for key in wanted}
        self._publisher_count = {key: sub.get_publisher_count for key, sub in self.subscriptions.items()}
        self._follow_the_plant()
        self.command_publisher = None
        if drive_commands:
            from sensor_msgs.msg import JointState
            self.command_publisher = self.node.create_publisher(
                JointState, self.topic["command"], _qos(contract.COMMAND.qos))
        self.driving = False

    def _subscribe(self, key: str):
        """A raw subscription to topic `key` (KEEP_ALL reliable: a keep-last reader, however
        deep, lost samples when it fell behind)."""
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import JointTrajectory

        if key == "reference":
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        else:
            qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
        kind = JointTrajectory if key == "reference" else JointState
        return self.node.create_subscription(kind, self.topic[key], lambda data: self._on_message(key, data),
                                             qos, raw=True)

    def _follow_the_plant(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray

        from afsmc_common.managed import DIAGNOSTICS_QOS

        plant = fully_qualified(self.namespace or "/", PLANT)

        def heard(array) -> None:
            for entry in array.status:
                if entry.name == plant:
                    self.plant_values = {kv.key: _number(kv.value) for kv in entry.values}
                    self.plant_heard = time.monotonic()
        self.node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS_TOPIC.name, heard,
                                      DIAGNOSTICS_QOS)

    def set_owned(self, key: str, owned: bool) -> None:
        """Record what the census found: only the run's own publishers are on topic `key`."""
        self.owned[key] = owned

    def shared(self, key: str) -> bool:
        """True while topic `key` may carry messages of a publisher that is not the run's."""
        if not self.owned.get(key, False):
            return True
        count = self._publisher_count.get(key)
        return count is not None and count() > 1

    # callbacks: keep them short; messages are decoded after the run
    def _on_message(self, key: str, data: bytes) -> None:
        outcome = self.streams.offer(key, data, self.shared, time.monotonic_ns()) if (
            self.record or key == "joint_states") else ""
        if key == "joint_states" and self.driving and outcome in ("sample", "repeat"):
            self.send_zero_command(self.streams.streams["joint_states"].newest)

    def send_zero_command(self, stamp_ns: int | None) -> None:
        """Answer sample `stamp_ns` with delta_l = 0 (the uncontrolled plant of `simulate`)."""
        if stamp_ns is not None:
            self.command_publisher.publish(joint_state(stamp_ns, [ACTUATOR_NAME], [0.0]))

    def open_gate(self) -> None:
        """Let the run begin: subscribe to the reference (the subscriber its first window waits
        for; with `record` the windows enter the Recording) and answer a controller-less plant."""
        if REFERENCE in self.nodes and "reference" not in self.subscriptions:
            self.subscriptions["reference"] = self._subscribe("reference")
            self._publisher_count["reference"] = self.subscriptions["reference"].get_publisher_count
        if self.command_publisher is not None:
            self.driving = True
            self.send_zero_command(self.streams.streams["joint_states"].newest)

    # graph checks
    def snapshot(self) -> tuple[list[str], list[Endpoint], list[str]]:
        """Return the graph as the census reads it: every node's fully qualified name (one entry
        per node, so a name used twice is listed twice), the publishers of the loop topics, and
        each listed node's enclave ("" while its participant is not known yet)."""
        listed = self.node.get_node_names_and_namespaces_with_enclaves()
        nodes = [fully_qualified(ns, name) for name, ns, _ in listed]
        enclaves = [enclave for _, _, enclave in listed]
        endpoints = []
        for topic in self.topic.values():
            for info in self.node.get_publishers_info_by_topic(topic):
                # DDS discovery knows an endpoint before the node that owns it is named
                named = info.node_name and info.node_name != UNKNOWN_NODE_NAME
                endpoints.append(Endpoint(topic, fully_qualified(info.node_namespace, info.node_name)
                                          if named else "", bytes(info.endpoint_gid).hex()))
        return nodes, endpoints, enclaves

    def _topics_of(self, node_name: str) -> tuple[set[str], set[str]] | None:
        ns = self.namespace or "/"
        try:
            pubs = self.node.get_publisher_names_and_types_by_node(node_name, ns)
            subs = self.node.get_subscriber_names_and_types_by_node(node_name, ns)
        except Exception:  # rclpy raises NodeNameNonExistentError until the node is discovered
            return None
        return {name for name, _ in pubs}, {name for name, _ in subs}

    def missing(self, nodes: Sequence[str], active: Callable[[str], bool] = lambda name: False) -> list[str]:
        """Return what the graph still lacks for `nodes` to run together, in words ([] = ready).
        `active(name)`: the node said it is active (its `state` status event), so its lifecycle
        service need not be asked."""
        t = self.topic
        needs = {
            PLANT: ({t["joint_states"], t["clock"]}, {t["command"]}),
            CONTROLLER: ({t["command"], t["controller_state"]}, {t["joint_states"], t["reference"]}),
            REFERENCE: ({t["reference"]}, {t["clock"]}),
        }
        missing = []
        for name in nodes:  # the managed nodes: ready once active (autostart configures them)
            if name in self.lifecycle.labels and not active(name):
                state = self.lifecycle.state(name)
                if state != "active":
                    missing.append(f"{name} is not active ({state or 'no lifecycle state yet'})")
        if BAG_RECORDER in nodes:
            missing += self._bag_recorder_missing()
            nodes = [name for name in nodes if name != BAG_RECORDER]
        for name in nodes:
            topics = self._topics_of(name)
            if topics is None:
                missing.append(f"node {name} not discovered")
                continue
            pubs, subs = topics
            wanted_pubs, wanted_subs = needs[name]
            missing += [f"{name} does not publish {x}" for x in sorted(wanted_pubs - pubs)]
            missing += [f"{name} does not subscribe to {x}" for x in sorted(wanted_subs - subs)]
        matched = {"joint_states": PLANT, "true_state": PLANT, "controller_state": CONTROLLER,
                   "command": CONTROLLER}
        for key, owner in matched.items():
            if owner in nodes and key in self.subscriptions \
                    and self.subscriptions[key].get_publisher_count() < 1:
                missing.append(f"recorder not yet matched to {t[key]}")
        if self.command_publisher is not None and PLANT in nodes \
                and self.command_publisher.get_subscription_count() < 1:
            missing.append(f"plant not yet matched to the recorder's {t['command']}")
        return missing

    def _bag_recorder_missing(self) -> list[str]:
        """What the `recorder --contract` process has not subscribed to yet."""
        try:
            subs = self.node.get_subscriber_names_and_types_by_node(BAG_RECORDER_SUBSCRIBER, "/")
        except Exception:  # rclpy raises NodeNameNonExistentError until the node is discovered
            return ["the recorder not discovered"]
        t = self.topic
        wanted = {t["joint_states"], t["command"], t["controller_state"], t["reference"], t["clock"]}
        return [f"the recorder does not subscribe to {x}" for x in sorted(wanted - {n for n, _ in subs})]

    def destroy(self) -> None:
        self.node.destroy_node()


def _qos(profile):
    from afsmc_common.runtime import qos_profile
    return qos_profile(profile)


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return math.nan


class GraphWatch:
    """bringup's view of who else is on its domain: a GraphCensus fed with snapshots of the
    graph from bringup's node, at most every CENSUS_PERIOD s (or at once with force=True).

    Intruders (GraphCensus) end the run with GraphConflict; foreign publishers of the loop
    topics and visitors in the namespace are logged once each and reported in graph.json. Each
    review also tells the GraphRecorder which topics hold only the run's own publishers.
    """

    def __init__(self, recorder: GraphRecorder, namespace: str, domain_id: int,
                 nodes: Sequence[str], log: Callable[[str], None], enclave: str | None = None) -> None:
        self.recorder, self.domain_id, self.log = recorder, domain_id, log
        ns = recorder.namespace or "/"
        own = [fully_qualified(ns, name) for name in nodes] + [fully_qualified(ns, GraphRecorder.NODE_NAME)]
        self.census = GraphCensus(ns, own, recorder.topic.values(), exclusive=[recorder.topic["command"]],
                                  enclave=enclave)
        self.census.mark_started(fully_qualified(ns, GraphRecorder.NODE_NAME))
        self.visitors: list[str] = []
        self.intruders: list[str] = []  # what ended the run, if anything did
        self._last = -math.inf

    def adopt(self) -> None:
        """Take the publishers of the nodes started so far as the run's own, then review."""
        nodes, endpoints, _ = self.recorder.snapshot()
        self.census.adopt(nodes, endpoints)
        self.review(running=False, force=True)

    def review(self, running: bool, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last < CENSUS_PERIOD:
            return
        self._last = now
        nodes, endpoints, enclaves = self.recorder.snapshot()
        found = self.census.review(nodes, endpoints, running, enclaves)
        for endpoint in found.new_foreign:
            self.log(f"a publisher that is not of this run is on {endpoint.topic}: node {endpoint.node}; "
                     "its messages are kept out of the run's rows")
        for node in found.visitors:
            if node not in self.visitors:
                self.visitors.append(node)
                self.log(f"node {node} joined the namespace (it publishes nothing on the loop's topics)")
        for key, topic in self.recorder.topic.items():
            gids = [e.gid for e in endpoints if e.topic == topic]
            self.recorder.set_owned(key, bool(gids) and all(g in self.census.own_gids for g in gids))
        if found.intruders:
            self.intruders = found.intruders
            raise GraphConflict(self.conflict_text(found.intruders, running), self.domain_id, running)

    def conflict_text(self, intruders: Sequence[str], running: bool) -> str:
        listed = "; ".join(intruders)
        if not running:
            return (f"another graph is on ROS_DOMAIN_ID {self.domain_id}: {listed}. This run would mix "
                    "with it, so it stopped before its loop ran and wrote no results. Stop those nodes, "
                    f"or {CONFLICT_ADVICE[0].lower()}{CONFLICT_ADVICE[1:]}")
        return (f"the run is corrupted: {listed} joined ROS_DOMAIN_ID {self.domain_id} while it ran, "
                "so its messages may have mixed with the run's; no results are written. "
                f"{CONFLICT_ADVICE}")

    def foreign_text(self) -> str:
        publishers = sorted({f"{e.node} on {e.topic}" for e in self.census.foreign.values()})
        return "foreign publishers: " + (", ".join(publishers) if publishers
                                         else "none seen (they left before bringup could name them)")

    def foreign_hint(self, recording: Recording) -> str:
        """A clause for an error message when messages of other publishers came ("" if none)."""
        if not recording.foreign:
            return ""
        counts = ", ".join(f"{self.recorder.topic[k]} {n}" for k, n in sorted(recording.foreign.items()))
        return (f" ({sum(recording.foreign.values())} messages of other publishers came meanwhile: {counts}; "
                f"{self.foreign_text()}; another graph may share ROS_DOMAIN_ID {self.domain_id})")

    def shared_keys(self) -> set[str]:
        """The recorded topics on which the census saw a publisher that is not of the run."""
        topics = {e.topic for e in self.census.foreign.values()}
        return {key for key, topic in self.recorder.topic.items() if topic in topics}

    def report(self, recording: Recording) -> dict:
        """The graph.json entries: the domain, foreign publishers and what was kept out."""
        return {"domain_id": self.domain_id,
                "intruders": list(self.intruders),
                "foreign": {"publishers": [dataclasses.asdict(e) for e in self.census.foreign.values()],
                            "visitors": list(self.visitors),
                            "messages": dict(recording.foreign)},
                "malformed": dict(recording.malformed)}

    def summary_lines(self, recording: Recording) -> list[str]:
        lines = []
        if recording.foreign or self.census.foreign:
            counts = ", ".join(f"{self.recorder.topic[k]} {n}" for k, n in sorted(recording.foreign.items()))
            lines.append(f"kept {sum(recording.foreign.values())} messages that are not the run's out of "
                         f"its rows ({counts or 'none'}; {self.foreign_text()})")
        if recording.malformed:
            counts = ", ".join(f"{self.recorder.topic[k]} {n}"
                               for k, n in sorted(recording.malformed.items()))
            lines.append(f"ignored {sum(recording.malformed.values())} malformed messages ({counts})")
        return lines


def spin_for(executor, seconds: float) -> None:
    """Process callbacks for `seconds` of wall time in one executor call (the per-message cost
    stays in the executor, not in a Python loop around spin_once)."""
    from rclpy.task import Future
    executor.spin_until_future_complete(Future(), timeout_sec=seconds)
