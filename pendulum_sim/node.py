"""`pendulum_sim`: the simulated pendulum (`PendulumPlant`) as a ROS 2 node, like a rig's driver.

Topics (relative names land in the node's namespace, /pendulum by default):

* publishes ``joint_states`` (sensor_msgs/JointState): what the rig's sensor hands out
  (`PendulumPlant.measure`, pendulum_sim.instruments): name [joint_name], position [phi] rad,
  velocity [phi_dot] rad/s (an EMPTY array when sensor.angle_only), header.stamp = the
  measurement's own sample time Timing.stamp_ns(step), i.e. t_k-d with a delay of d =
  sensor.delay_periods periods. While the delay line fills (the first d periods) nothing is
  published and the plant steps on with the held command (delta_l = 0), as the offline loop;
* publishes ``/clock`` (rosgraph_msgs/Clock) = t_k at every sample (or every `clock_period` of
  sim time, and always at t0 and at the last sample), so that the controller and the reference
  run on the plant's time (this node itself runs on system time); before the first command it
  holds /clock at the first measurement's stamp (t0), so that the first reference window covers
  it also when a delayed sensor made the plant step on already;
* with `publish_true_state` (simulation only: a rig has no such topic) publishes
  ``true_state`` (sensor_msgs/JointState): the true phi, phi_dot at every sample t_k, stamped
  t_k, also while the delay line fills, so that a launcher can record the trajectory of a run
  whose joint_states carries a sensor model's measurement. No node of the stack subscribes to it;
* subscribes ``command`` (sensor_msgs/JointState): name [actuator_name], position [delta_l] m,
  header.stamp = the stamp of the measurement it answers.

Modes:

* ``lockstep``: publish /clock and joint_states at t_k, wait for the command stamped with the
  stamp just published (t_k, or t_k-d with a delay),
  apply it, integrate one control period (`substeps` RK4 steps), publish t_k+1, and so on, as
  fast as the graph answers (or paced at `real_time_factor`). Commands with other stamps are
  ignored and counted. If the command for t_k has not come within `lockstep_timeout` wall
  seconds, the last command is held, the miss is counted with a throttled warning and the plant
  steps on: it never deadlocks.
* ``realtime``: a wall-clock timer at control_period; each tick integrates one period with the
  latest command held (zero-order hold: the newest stamp applied so far wins, also when it
  answers an earlier sample) and publishes; a tick whose sample's command has not come is
  counted late. The period after a sample answered on time is integrated as soon as that
  command comes (no newer one can come before the tick), so that the tick only publishes. The
  latency from publishing t_k to receiving its command is recorded and summarised at exit.

In both modes the plant starts integrating only once the controller has answered (but for the
periods a delayed sensor needs to hand out its first sample, stepped at start-up): until the
first command for t0 arrives it re-publishes the t0 state and /clock every 0.1 s (and the true
states of the periods the delay line took), so that the nodes can come up in any order. After
`duration` s of sim time (0: never) it publishes the last state, applies no more steps and
idles.

Until its first command the plant also looks for another node of its own fully qualified name
on the domain (a second plant: the controller would answer both); if it finds one it logs why
and exits with status 3 (EXIT_ANOTHER_PLANT) before it took a command, so that a plant started
by hand next to a running graph goes away rather than re-publish t0 into it. This adds no wait
to the start-up: the check runs on the re-publishing timer, and DDS discovery may take up to
3 s to show a node that was there first. A plant that runs already keeps running.

The protocol itself is `pendulum_sim.stepper.PlantStepper` (ROS-free); this node declares the
parameters, builds the plant and its stepper, and wires topics and timers to it. With
AFSMC_STATUS_FILE set it emits the status events `started` (the first command came), `finished`
(the duration reached) and `exit`, with the stepper's counters (docs/architecture.md). At exit
(and on reaching the duration) it logs one summary line formatted from the same counters:
"<steps> steps to t = <t> s; <n> lockstep timeouts, <n> ignored and <n> rejected commands;
<rate> steps/s of wall time" (realtime adds "; command latency median <ms> ms, p99 <ms> ms,
<n> late periods (<share> %)"), then "; published <n> joint_states and <n> /clock, received
<n> commands".

`realtime_priority` > 0 puts every thread of the process under SCHED_FIFO (as a rig's driver
runs; it needs CAP_SYS_NICE), which is what keeps a 1 kHz realtime loop on time on a busy
machine; `pin_cpu` keeps every thread on one CPU, and `cpu_latency` >= 0 holds the kernel's CPU
wake-up latency limit while the node runs (afsmc_common.cpu_latency; 0: idle CPUs poll, so that
a period's timer does not wait for a halted CPU to wake).

The command reaches the pendulum through the actuator model (actuator.range_limit,
rate_limit, time_constant: `Actuator.advance` once per period); sensor.* and actuator.* default
to ideal. With these models a lockstep run equals `simulate` of the same scenario bit for bit.

Lifecycle (afsmc_common.managed): configure builds the plant from the parameters, activate
publishes its first sample (then re-sends it until the first command), deactivate stops
stepping and ignores commands (activate again steps on from there), cleanup drops the plant;
`autostart` (default true) runs configure and activate at start. Its /diagnostics status gives
the steps, the late share and command latency of the last second (WARN above
LATE_SHARE_WARN %), lockstep timeouts and missed deadlines of joint_states (offered: 0.2 s or
two control periods).

Model, timing, sensor and actuator parameters are read-only after start; the disturbance p(t),
lockstep_timeout, real_time_factor, duration and clock_period may change live.
"""

from __future__ import annotations

from rcl_interfaces.msg import SetParametersResult
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from afsmc_common import contract, status
from afsmc_common.health import Health
from afsmc_common.managed import DeadlineCounter, ManagedNode, with_deadline
from afsmc_common.parameters import check_finite, group
from afsmc_common.runtime import (
    CLOCK_QOS,
    STREAM_QOS,
    apply_cpu_pinning,
    apply_realtime_priority,
    changed_values,
    declare_parameters,
    hold_cpu_latency_limit,
    run_node,
    stamp_to_ns,
)

from .model import Disturbance
from .node_parameters import MODES, PARAMETERS, check_live, plant_config_from
from .plant import PendulumPlant
from .stepper import CLOCK, STATE, TRUE_STATE, Outgoing, PlantStepper

NODE_NAME = "pendulum_sim"
#: wall period of re-publishing t0 before the first command, and of the lockstep timeout check [s]
WAIT_PERIOD = 0.1
#: exit status of a plant that found another node of its name on the domain before it started
EXIT_ANOTHER_PLANT = 3


def decode_command(data: bytes) -> tuple[int, list[str], list[float]]:
    """A command of any layout, through rclpy: (stamp_ns, names, positions)."""
    msg = deserialize_message(data, JointState)
    return stamp_to_ns(msg.header.stamp), list(msg.name), list(msg.position)


class PendulumSimNode(ManagedNode):
    """Publishes the simulated pendulum's state and applies its commands (module docstring).

    A lifecycle node (afsmc_common.managed): configure builds the plant and its stepper from
    the parameters, activate publishes its first sample and waits for the first command,
    deactivate stops stepping and ignores commands, cleanup drops the plant."""

    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        values = self._values = declare_parameters(self, PARAMETERS)
        if values["mode"] not in MODES:
            raise ValueError(f"mode must be one of {list(MODES)}, got {values['mode']!r}")
        self.mode = values["mode"]
        self.add_on_set_parameters_callback(self._on_set_parameters)
        apply_realtime_priority(self, values["realtime_priority"])
        apply_cpu_pinning(self, values["pin_cpu"])
        hold_cpu_latency_limit(self, values["cpu_latency"])
        self.stepper: PlantStepper | None = None  # built by configure
        self.stepping = False                      # active: the plant steps and takes commands
        self.refusal: str | None = None  # why the plant ended before its start, if it did
        self._make_interfaces(values)

    def _make_interfaces(self, values: dict) -> None:
        """Publishers, the command subscription and the timers, made now whatever the state
        (entities made in a callback may not be served; timers made there may not fire)."""
        self.deadlines = DeadlineCounter()
        period = values["control_period"] if values["control_period"] > 0.0 else WAIT_PERIOD
        state = self.create_lifecycle_publisher(
            JointState, contract.JOINT_STATES.name,
            with_deadline(STREAM_QOS, max(2.0 * period, 2.0 * WAIT_PERIOD)),
            event_callbacks=self.deadlines.publisher(contract.JOINT_STATES.name))
        true_state = (self.create_lifecycle_publisher(JointState, contract.TRUE_STATE.name, STREAM_QOS)
                      if values["publish_true_state"] else None)
        clock = self.create_lifecycle_publisher(Clock, contract.CLOCK_TOPIC.name, CLOCK_QOS)
        self.outlets = {STATE: state, TRUE_STATE: true_state, CLOCK: clock}  # by the stepper's keys
        self.create_subscription(JointState, contract.COMMAND.name, self._on_command, STREAM_QOS,
                                 raw=True)
        self._wait_timer = self.create_timer(WAIT_PERIOD, self._on_wait_timer)
        self._wait_timer.cancel()
        self._tick_timer = None
        if self.mode == "realtime":
            self._tick_timer = self.create_timer(period, self._on_tick)
            self._tick_timer.cancel()

    @property
    def plant(self) -> PendulumPlant | None:
        return self.stepper.plant if self.stepper is not None else None

    # lifecycle ----------------------------------------------------------------------------
    def configure_core(self) -> None:
        """Build the plant and its stepper from the parameters."""
        values = self._values
        check_live(values)
        logger = self.get_logger()
        self.stepper = PlantStepper(
            PendulumPlant(plant_config_from(values)), self.mode, values["joint_name"],
            values["actuator_name"], values, angle_only=values["sensor.angle_only"],
            true_state=values["publish_true_state"], info=logger.info, warn=logger.warn)

    def activate_core(self) -> None:
        """Publish the first sample and wait for its command (re-sent every WAIT_PERIOD)."""
        stepper = self.stepper
        self._send(stepper.first_sample())
        self.stepping = True
        self._wait_timer.reset()
        if stepper.started and self._tick_timer is not None:
            self._tick_timer.reset()
        timing = stepper.timing
        self.get_logger().info(
            f"{self.mode} plant on {self.get_namespace()}: period {timing.period_ns} ns, "
            f"{timing.substeps} RK4 substeps, t0 = {timing.t0} s; "
            + ("waiting for the first command" if not stepper.started else
               f"stepping on from t = {stepper.published_time} s"))

    def deactivate_core(self) -> None:
        """Stop stepping and taking commands (the state is kept for a later activate)."""
        self.stepping = False
        self._wait_timer.cancel()
        if self._tick_timer is not None:
            self._tick_timer.cancel()
        self.get_logger().info(f"deactivated at t = {self.stepper.published_time} s: not stepping")

    def release_core(self) -> None:
        self.stepping = False
        self.stepper = None

    def health(self) -> Health:
        """The stepper's figures of the last period (see PlantStepper.health)."""
        if self.stepper is None:
            return self.unconfigured_health("plant", self.deadlines.counts)
        return self.stepper.health(self.stepping, self.deadlines.counts)

    # parameters ---------------------------------------------------------------------------
    def _on_set_parameters(self, parameters) -> SetParametersResult:
        changes = changed_values(parameters)
        candidate = {**self._values, **changes}
        try:
            check_finite(changes)
            check_live(candidate)
            disturbance = Disturbance(**group(candidate, "disturbance"))
        except (TypeError, ValueError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        self._values = candidate
        if self.stepper is None:  # unconfigured: configure takes the new values
            return SetParametersResult(successful=True)
        if any(name.startswith("disturbance.") for name in changes):
            self.stepper.set_disturbance(disturbance)
        self.stepper.set_live(candidate)
        return SetParametersResult(successful=True)

    # topics and timers --------------------------------------------------------------------
    def _send(self, out: Outgoing) -> None:
        outlets = self.outlets
        for topic, data in out:
            if topic == STATE:
                self.stepper.state_sent()  # the command latency counts from this publish
            outlets[topic].publish(data)

    def _everyone_listens(self) -> bool:
        """True once wait_for_subscribers subscriptions have met joint_states (and
        wait_for_true_state_subscribers true_state): the run may start."""
        values, true_state = self._values, self.outlets[TRUE_STATE]
        return self.outlets[STATE].get_subscription_count() >= values["wait_for_subscribers"] and (
            true_state is None
            or true_state.get_subscription_count() >= values["wait_for_true_state_subscribers"])

    def _on_command(self, data: bytes) -> None:
        """A command message, to the stepper. Not active: ignored."""
        if not self.stepping:
            return
        stepper = self.stepper
        started = stepper.started
        self._send(stepper.command(data, decode_command, self._everyone_listens))
        if not started and stepper.started and self._tick_timer is not None:
            self._tick_timer.reset()
        self.publish_due_diagnostics()  # the command is applied: the period's slack

    def in_loop(self) -> bool:
        """Stepping a started run: /diagnostics wait for the slack after a command."""
        stepper = self.stepper
        return self.stepping and stepper.started and not stepper.finished

    def _on_tick(self) -> None:
        self._send(self.stepper.tick())

    def _on_wait_timer(self) -> None:
        if not self.stepper.started and not self.stepper.finished and self._another_plant():
            return
        self._send(self.stepper.wait())

    def _another_plant(self) -> bool:
        """Before the start: if the graph lists this node's fully qualified name twice, log why
        and end the node (status EXIT_ANOTHER_PLANT); return True then."""
        me = (self.get_name(), self.get_namespace())
        if sum(1 for node in self.get_node_names_and_namespaces() if node == me) < 2:
            return False
        name = f"{me[1].rstrip('/')}/{me[0]}"
        self.refusal = (f"another node {name} is on ROS_DOMAIN_ID {self.context.get_domain_id()}: "
                        "not starting (the controller would answer both plants); stop it, or run "
                        "this one on a domain of its own (ROS_DOMAIN_ID)")
        self.get_logger().fatal(self.refusal)
        self.context.try_shutdown()  # run_node's spin loop ends; the node is torn down as on SIGINT
        return True

    def close(self) -> None:
        """At exit: the counters as the `exit` status event and the summary line."""
        if self.stepper is None:
            status.emit("exit", state=self.lifecycle_state)
            self.get_logger().info(f"{self.lifecycle_state}: no plant built")
            return
        status.emit("exit", **self.stepper.counters())
        self.get_logger().info(self.stepper.summary())


def main(args: list[str] | None = None) -> int:
    made: list[PendulumSimNode] = []

    def make() -> PendulumSimNode:
        made.append(PendulumSimNode())
        return made[-1]

    status_code = run_node(make, args)
    return EXIT_ANOTHER_PLANT if made and made[0].refusal else status_code


if __name__ == "__main__":
    raise SystemExit(main())
