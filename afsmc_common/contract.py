"""The topic contract of the stack, written once (no ROS import).

Every node, the recorder, the offline bag writer, bringup and docs/nodes.md take the topic
names, message types, QoS and joint names from here; the signal names of controller_state are
those of afsmc_common.signals. afsmc_common.runtime turns a `Qos` into an rclpy QoSProfile.
"""

from __future__ import annotations

from dataclasses import dataclass

from .signals import SIGNALS

#: every node runs in this namespace unless remapped with --ros-args -r __ns:=/other
NAMESPACE = "pendulum"
#: the joint measured on joint_states (and streamed on reference), the actuator of command
JOINT_NAME = "pendulum"
ACTUATOR_NAME = "string_actuator"


@dataclass(frozen=True)
class Qos:
    """A QoS profile as data: keep_last `depth`, reliability and durability."""

    depth: int
    reliability: str = "reliable"
    durability: str = "volatile"

    def describe(self) -> str:
        depth = f"keep_last {self.depth}" if self.depth > 1 else f"depth {self.depth}"
        return f"{self.reliability}, {self.durability}, {depth}"


#: joint_states, command, controller_state, true_state: 5 s at 1 kHz. A reliable keep-last
#: writer drops what a reader has not acknowledged once its history is full, so the depth is
#: what a passive reader (a recorder on a loaded machine) may fall behind without losing a
#: sample; with 100 a reader stalled for 1 s lost 813 of 8000 samples, with 3000 none.
STREAM = Qos(depth=5000)
#: joint_states as the controller subscribes it by default: best effort, so that it matches a
#: driver's sensor-data publisher (best effort) as well as the plant's reliable one; a reliable
#: writer then sends to it without retransmissions, so a sample can be lost on a loaded machine
#: (docs/rig.md): a lockstep run subscribes with STREAM instead
MEASUREMENT = Qos(depth=5000, reliability="best_effort")
#: reference windows: the latest one is kept for a late-joining controller
REFERENCE = Qos(depth=1, durability="transient_local")
#: /clock: 1 s at 1 kHz, so that a recorder that stalls for a moment loses none
CLOCK = Qos(depth=1000)
#: /diagnostics as diagnostic_updater publishes it
DIAGNOSTICS = Qos(depth=10)

JOINT_STATE = "sensor_msgs/msg/JointState"
JOINT_TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"


@dataclass(frozen=True)
class Topic:
    """One topic of the contract; `name` is relative to the namespace unless it starts with /."""

    name: str
    type: str  # pkg/msg/Type
    qos: Qos
    publisher: str
    subscribers: str
    content: str
    #: what the QoS column adds to the profile (a deadline, how a subscriber differs)
    qos_note: str = ""

    def resolved(self, namespace: str = NAMESPACE) -> str:
        """The topic's absolute name in `namespace` (/clock stays /clock)."""
        if self.name.startswith("/"):
            return self.name
        prefix = namespace.strip("/")
        return f"/{prefix}/{self.name}" if prefix else f"/{self.name}"


JOINT_STATES = Topic(
    "joint_states", JOINT_STATE, STREAM, "pendulum_sim", "afsmc_controller",
    f"name [{JOINT_NAME}], position [phi] rad, velocity [phi_dot] rad/s (empty when the sensor "
    "measures the angle only), stamp = sample time t_k (acquisition time; t_k-d with a delay of "
    "d periods)",
    "the plant publishes so, deadline offered 0.2 s; the controller subscribes best effort (matches "
    "sensor-data drivers) or, with joint_states_reliability reliable (bringup's lockstep runs), "
    "reliable")
COMMAND = Topic(
    "command", JOINT_STATE, STREAM, "afsmc_controller", "pendulum_sim",
    f"name [{ACTUATOR_NAME}], position [delta_l] m, stamp = the stamp of the measurement it answers",
    "deadline offered watchdog_timeout")
REFERENCE_WINDOWS = Topic(
    "reference", JOINT_TRAJECTORY, REFERENCE, "orbit_reference", "afsmc_controller",
    f"joint [{JOINT_NAME}], stamp = window start t_s, points j = 0..M at j * sample_period with "
    "[phi_d], [phi_dot_d], [phi_ddot_d]")
CONTROLLER_STATE = Topic(
    "controller_state", JOINT_STATE, STREAM, "afsmc_controller", "recorder",
    "stamp = the measurement's, name = signal names, position = values ("
    + ", ".join(SIGNALS) + ", P_hat_0..P_hat_{N-1}; docs/bags.md says what each is)")
TRUE_STATE = Topic(
    "true_state", JOINT_STATE, STREAM, "pendulum_sim", "bringup, recorder",
    f"name [{JOINT_NAME}], position [phi] rad, velocity [phi_dot] rad/s, the true state at every "
    "sample, stamp = t_k; only with publish_true_state (simulation only, no rig has it)")
CLOCK_TOPIC = Topic(
    "/clock", CLOCK_TYPE, CLOCK, "pendulum_sim", "the nodes on sim time",
    "t_k, at every sample (or every `clock_period`; bringup's runs: every 10 ms of sim time, "
    "`--clock-period`)")
DIAGNOSTICS_TOPIC = Topic(
    "/diagnostics", DIAGNOSTIC_ARRAY, DIAGNOSTICS, "every node", "anyone",
    "one status per node, named by its fully qualified name, once a second")
#: every topic of the stack, in the order the docs list them
TOPICS = (JOINT_STATES, COMMAND, REFERENCE_WINDOWS, CONTROLLER_STATE, TRUE_STATE, CLOCK_TOPIC,
          DIAGNOSTICS_TOPIC)
