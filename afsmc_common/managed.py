"""The lifecycle and /diagnostics glue the three nodes share (rclpy.lifecycle).

Each node is a `ManagedNode` (an rclpy LifecycleNode) with the standard states:

* unconfigured: parameters declared (a value of the wrong type or out of range ended the
  process already, status 2), nothing built; subscriptions and timers exist but do nothing;
* configure: `configure_core()` builds the ROS-free core from the current parameter values;
  a value the core refuses fails the transition with its one-line reason (logged; the node
  stays unconfigured);
* activate: the lifecycle publishers are enabled, then `activate_core()` arms the node;
* deactivate: `deactivate_core()` (the controller sends delta_l = 0 there, while its command
  publisher is still enabled), then the publishers are disabled: the node stops answering;
* cleanup / shutdown: `release_core()` drops the core (shutdown from active deactivates first);
  after shutdown (finalized) the process ends with status 0, as after SIGINT.

`autostart` (default true) configures and activates the node as it starts (`start()`, called
by run_node), so one command still starts a working node; a configure that fails then ends the
process with status 2 and the reason, as an invalid parameter always did. With autostart false
the node waits, unconfigured, for `ros2 lifecycle set <node> configure` and `activate`.

Every node publishes its `Health` (afsmc_common.health) on /diagnostics
(diagnostic_msgs/DiagnosticArray) every DIAGNOSTICS_PERIOD s of steady time, in every state,
with the lifecycle state among its values; while the node's control loop runs (`in_loop`) the
message waits for the loop's slack (`publish_due_diagnostics`, afsmc_common.slack), at most one
period. `DeadlineCounter` counts the missed-deadline events of the loop topics' publishers and
subscriptions for that status.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.qos import QoSProfile

from . import contract, status
from .health import Health, Level, value_text
from .runtime import DEFAULT_NAMESPACE, one_line, qos_profile
from .slack import SlackJob

#: steady time between two /diagnostics messages of one node [s]
DIAGNOSTICS_PERIOD = 1.0
#: /diagnostics as diagnostic_updater publishes it
DIAGNOSTICS_QOS = qos_profile(contract.DIAGNOSTICS)

SUCCESS = TransitionCallbackReturn.SUCCESS
FAILURE = TransitionCallbackReturn.FAILURE


class ManagedNode(LifecycleNode):
    """A LifecycleNode whose subclass supplies configure_core / activate_core /
    deactivate_core / release_core and health (see the module docstring)."""

    def __init__(self, name: str, **kwargs) -> None:
        super().__init__(name, namespace=DEFAULT_NAMESPACE, **kwargs)
        self._lifecycle_state = "unconfigured"
        self.configure_error: str | None = None  # why the last configure failed
        self._autostarting = False  # start() reports a failed configure itself
        self._diagnostics_publisher = self.create_publisher(DiagnosticArray, contract.DIAGNOSTICS_TOPIC.name,
                                                            DIAGNOSTICS_QOS)
        self._diagnostic_pairs: dict[str, KeyValue] = {}  # diagnostic_array's, kept
        steady = RosClock(clock_type=ClockType.STEADY_TIME)
        self._diagnostics_job = SlackJob()  # while in_loop(), published in the loop's slack
        self._diagnostics_timer = self.create_timer(DIAGNOSTICS_PERIOD, self._on_diagnostics_timer,
                                                    clock=steady)

    @property
    def lifecycle_state(self) -> str:
        """The state's label: unconfigured, inactive, active or finalized."""
        return self._lifecycle_state

    @lifecycle_state.setter
    def lifecycle_state(self, label: str) -> None:
        if label != self._lifecycle_state:
            status.emit("state", node=self.get_name(), state=label)
        self._lifecycle_state = label

    # what a node supplies -----------------------------------------------------------------
    def configure_core(self) -> None:
        """Build the core from the parameters (ValueError / TypeError: refused, with why)."""

    def activate_core(self) -> None:
        """Arm the node (its lifecycle publishers are enabled already)."""

    def deactivate_core(self) -> None:
        """Disarm the node (its lifecycle publishers are still enabled)."""

    def release_core(self) -> None:
        """Drop what configure_core built."""

    def health(self) -> Health:
        return Health(Level.OK, self.lifecycle_state)

    def unconfigured_health(self, what: str, counts: dict | None = None) -> Health:
        """The health of a node whose core is not built: ERROR naming why the last configure
        failed, else OK "unconfigured: no <what> built" (with `counts`, e.g. missed deadlines)."""
        if self.configure_error:
            return Health(Level.ERROR, f"configure failed: {self.configure_error}")
        return Health(Level.OK, f"unconfigured: no {what} built", dict(counts or {}))

    # the transitions ----------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self.configure_core()
        except (ValueError, TypeError) as error:
            self.configure_error = one_line(error)
            if not self._autostarting:  # (autostart: run_node says it, as for any bad parameter)
                self.get_logger().error(f"configure failed: {self.configure_error}")
            self.release_core()
            return FAILURE
        self.configure_error = None
        self.lifecycle_state = "inactive"
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        result = super().on_activate(state)  # lifecycle publishers enabled
        self.lifecycle_state = "active"
        self.activate_core()
        return result

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.deactivate_core()
        self.lifecycle_state = "inactive"
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.release_core()
        self.lifecycle_state = "unconfigured"
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.lifecycle_state == "active":
            self.deactivate_core()
        self.release_core()
        self.lifecycle_state = "finalized"
        return super().on_shutdown(state)

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.release_core()
        self.lifecycle_state = "unconfigured"
        return SUCCESS

    def start(self) -> None:
        """With autostart: configure and activate now (ValueError with the reason if configure
        fails); else log that the node waits for its transitions."""
        if not self.get_parameter("autostart").value:
            self.get_logger().info(f"unconfigured: waiting for ros2 lifecycle set "
                                   f"{self.get_fully_qualified_name()} configure")
            return
        self._autostarting = True
        try:
            configured = self.trigger_configure() == SUCCESS
        finally:
            self._autostarting = False
        if not configured:
            raise ValueError(self.configure_error or "configure failed")
        self.trigger_activate()

    def destroy_node(self) -> None:
        """Destroy the node and its lifecycle state machine: rclpy's LifecycleNode leaves the
        machine holding the rcl node, which then stays in the ROS graph after destroy_node."""
        super().destroy_node()
        self._state_machine.destroy_when_not_in_use()

    # /diagnostics -------------------------------------------------------------------------
    def in_loop(self) -> bool:
        """Whether the node's control loop runs (subclasses say): its /diagnostics then wait
        for `publish_due_diagnostics`, which the loop calls in its slack (afsmc_common.slack)."""
        return False

    def _on_diagnostics_timer(self) -> None:
        if self._diagnostics_job.due(self.in_loop()):
            self.publish_diagnostics()

    def publish_due_diagnostics(self) -> bool:
        """In the loop's slack (once the period's output is out): publish /diagnostics if due;
        return whether it did."""
        if not self._diagnostics_job.take():
            return False
        self.publish_diagnostics()
        return True

    def publish_diagnostics(self) -> None:
        health = self.health()
        values = {"lifecycle_state": self.lifecycle_state, **health.values}
        self._diagnostics_publisher.publish(diagnostic_array(
            self, Health(health.level, health.message, values), self._diagnostic_pairs))


def diagnostic_array(node, health: Health, pairs: dict[str, KeyValue] | None = None) -> DiagnosticArray:
    """Return `health` of `node` as a DiagnosticArray of one status named by the node's fully
    qualified name (its hardware_id: the node's name), stamped with the node's clock.

    `pairs` keeps the KeyValue of each key from one call to the next (only its value is set
    again): building some 30 of them anew each second was most of the message's cost, and the
    diagnostics run in the 1 kHz loop's thread. The next call with the same `pairs` changes
    the values of the array returned before: publish it first."""
    pairs = {} if pairs is None else pairs
    values = []
    for key, value in health.values.items():
        pair = pairs.get(key)
        if pair is None:
            pair = pairs[key] = KeyValue(key=key)
        pair.value = value_text(value)
        values.append(pair)
    status = DiagnosticStatus(
        level=bytes([int(health.level)]), name=node.get_fully_qualified_name(),
        message=health.message, hardware_id=node.get_name(), values=values)
    array = DiagnosticArray(status=[status])
    array.header.stamp = node.get_clock().now().to_msg()
    return array


class DeadlineCounter:
    """Missed-deadline events of a node's endpoints, counted by topic: pass
    `publisher(topic)` / `subscription(topic)` as event_callbacks, read `counts`."""

    def __init__(self) -> None:
        self.counts: dict[str, int] = {}

    def _counter(self, key: str) -> Callable[[object], None]:
        self.counts[key] = 0

        def count(info) -> None:
            self.counts[key] = int(info.total_count)
        return count

    def publisher(self, topic: str) -> PublisherEventCallbacks:
        return PublisherEventCallbacks(deadline=self._counter(f"deadline_missed_{topic}_offered"))

    def subscription(self, topic: str) -> SubscriptionEventCallbacks:
        return SubscriptionEventCallbacks(deadline=self._counter(f"deadline_missed_{topic}_requested"))


def with_deadline(qos: QoSProfile, seconds: float) -> QoSProfile:
    """Return `qos` with a deadline of `seconds` (a publisher offers it: every subscription
    that requests none or a longer one still matches)."""
    return QoSProfile(history=qos.history, depth=qos.depth, reliability=qos.reliability,
                      durability=qos.durability, deadline=Duration(nanoseconds=round(seconds * 1e9)))


class LifecycleWatch:
    """Another process's view of managed nodes' states, through their ~/get_state services:
    `state(name)` returns the label last answered ('active', 'unconfigured', ...; None before
    any answer) and asks again, without blocking, whenever no request is pending."""

    def __init__(self, node, namespace: str, names: Sequence[str]) -> None:
        from lifecycle_msgs.srv import GetState
        self._request = GetState.Request
        prefix = namespace.rstrip("/")
        self._clients = {name: node.create_client(GetState, f"{prefix}/{name}/get_state")
                         for name in names}
        self._pending: dict[str, object] = {}
        self.labels: dict[str, str | None] = dict.fromkeys(names)

    #: a request unanswered this long [s] is dropped and asked again: one sent while the
    #: service's reply path was still being matched (a loaded host) is never answered
    RETRY_AFTER = 1.0

    def state(self, name: str) -> str | None:
        client = self._clients[name]
        pending, sent = self._pending.get(name) or (None, 0.0)
        if pending is not None and pending.done():
            result = pending.result()
            if result is not None:
                self.labels[name] = result.current_state.label
            pending = None
        elif pending is not None and time.monotonic() - sent > self.RETRY_AFTER:
            client.remove_pending_request(pending)
            pending = None
        if pending is None:
            self._pending[name] = None
            if client.service_is_ready():
                self._pending[name] = (client.call_async(self._request()), time.monotonic())
        return self.labels[name]
