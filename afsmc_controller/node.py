"""`afsmc_controller`: the AFSMC law of `afsmc_controller.law` as an event-driven ROS 2 node.

One command per measurement. The node is glue: its callbacks hand each message to the ROS-free
`afsmc_controller.supervisor.ControllerSupervisor` (the law, `TimeBase`: which measurements are
answered, from which publisher, the watchdog; `ReferenceSupervisor`: which reference windows
are taken, which one covers a stamp) and publish what it returns.
Topics (relative, in the node's namespace, /pendulum by default):

* subscribes ``joint_states`` (sensor_msgs/JointState): position [phi] rad, velocity [phi_dot]
  rad/s of the joint `joint_name` (first entry when the message names no joint); with no
  velocity at all (an angle-only sensor) the law's observer estimates phi_dot;
  header.stamp = the sample time t_k (acquisition time on a rig).
* subscribes ``reference`` (trajectory_msgs/JointTrajectory windows, transient_local): the
  reference at t_k is taken from the newest accepted window of the reference's publisher that
  covers t_k (a delayed sample may be older than the newest window: an older one covering it
  is used). On a window sample (t_k is exactly a point's time in ns) the sample's values are
  used unchanged, so a lockstep run over ROS sees the offline loop's numbers bit for bit;
  between samples phi_d is the cubic Hermite interpolant of (phi_d, phi_dot_d) and phi_dot_d,
  phi_ddot_d are linear. A window that does not cover t_k is never sampled for it. While
  the loop runs, a window is taken once the command of the next measurement is out (at once
  when that measurement needs it): its 0.4 ms of decoding and checks then fall in the period's
  slack instead of before a command.
* publishes ``command`` (sensor_msgs/JointState): name [actuator_name], position [delta_l] m
  (delta_l = -u), header.stamp = the stamp of the measurement it answers (while stale: the
  last answered one).
* publishes ``controller_state`` (sensor_msgs/JointState): header.stamp = the measurement's
  stamp, name = afsmc_common.signals.SIGNALS then P_hat_0 .. P_hat_{N-1}, position = their
  values in SI units (the law's signals phi_ref .. f_hat, the rejection counters by kind, stale,
  watchdog_trips, output_enabled, then the adaptive vector after this step's update;
  docs/bags.md gives every signal's unit and meaning).

Validation (a rejected input is counted by kind, warned about at most once per kind every
2 s, never raises; the last command stays with the plant): a measurement's content first
(`timebase.read_joint`: joint, array layout; finite phi and phi_dot), then its publisher and
stamp (`TimeBase.admit`; its module docstring has the rules: one latched publisher, the
two-agreeing-samples rule for any new time base, from the first sample on). The stamp answered
last, again, gets no second adaptation step: its cached command is re-sent (while stale:
delta_l = 0), so a plant that missed it can go on (counted apart, not a fault). A reference
window: its publisher first, then its content (`ReferenceSupervisor`). Until a window covers
an accepted measurement's stamp the node publishes nothing for it and warns (throttled, one
line saying why); it answers the newest waiting measurement as soon as such a window arrives,
and the watchdog commands delta_l = 0 meanwhile.

Time: the node needs no clock for its answers (each command is stamped with the measurement it
answers, the law runs at that stamp, the watchdog on steady time), so it runs on the system
clock and subscribes no /clock (use_sim_time false unless given): a lockstep plant's 1 kHz
/clock would wake it once more per step for nothing. Its ROS clock only stamps /diagnostics and
a delta_l = 0 sent before any measurement was answered.

Watchdog: delta_l = 0 is commanded before `watchdog_timeout` seconds of steady (wall) time have
passed without an answered measurement (checked every watchdog_timeout / 10, stale from 0.7 of
it; armed once two samples of a time base are answered). Stale, it warns, commands delta_l = 0
once per control_period stamped with the last answered measurement's stamp (so a lockstep plant
never takes one for the answer to a newer sample), and publishes controller_state with
stale = 1 beside them. Steady time, not ROS time: with sim time a dead plant also stops /clock,
and a rig's driver that hangs must still be caught. A sample answered ends the stale period.
A new time base restarts the rate observer (and after a stale period the output, from the
delta_l = 0 the watchdog commanded, under output_rate_limit); the adaptive vector P_hat is kept
either way (it learnt the same rig; ~/reset_adaptation clears it).

At shutdown (SIGINT / SIGTERM) the node sends one last delta_l = 0, stamped as the watchdog's,
emits the `exit` status event with its counters (docs/architecture.md; a watchdog trip emits
`watchdog_trip`) and logs one summary line from them: the rejected measurements and windows by
kind, the waiting ones, the watchdog trips and what it published.

Lifecycle (afsmc_common.managed): configure builds the law, the time base and the reference
supervisor from the parameters (the gains as last set); activate answers measurements from
then on, the output from 0 under output_rate_limit; deactivate sends delta_l = 0 (stamped with
the last answered measurement's stamp) and answers nothing more, the watchdog stopped with it;
cleanup drops the law and P_hat. `autostart` (default true) runs configure and activate at
start. Unconfigured, the newest reference window is kept for configure (a transient_local
window comes once, when the topic matches). /diagnostics: `health()`.

``joint_states`` is subscribed best effort (matches a sensor-data driver) unless
joint_states_reliability is reliable (lockstep simulation: no sample lost); ``command``
offers a deadline of watchdog_timeout, its missed deadlines counted on /diagnostics.

Services: ``~/enable_output`` (std_srvs/SetBool), kept beside the lifecycle as a mute inside
the active state: false sends delta_l = 0 for every measurement with the adaptation frozen
(the law and its observer still run, delta_l_raw shows what it would send), true resumes
from 0 under the rate limit; ``~/reset_adaptation`` (std_srvs/Trigger): P_hat = 0.

The gains (AfsmcConfig fields) change live: a change is validated by
building a new AfsmcConfig (refused with its ValueError text) and applied with
`AfsmcController.configure` before the next step. The nominal model is fixed at start.
"""

from __future__ import annotations

from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger
from trajectory_msgs.msg import JointTrajectory

from afsmc_common import contract, status
from afsmc_common.health import Health
from afsmc_common.managed import DIAGNOSTICS_PERIOD, DeadlineCounter, ManagedNode, with_deadline
from afsmc_common.runtime import (
    MEASUREMENT_QOS,
    REFERENCE_QOS,
    STREAM_QOS,
    WithMessageInfo,
    apply_cpu_pinning,
    apply_realtime_priority,
    changed_values,
    declare_parameters,
    hold_cpu_latency_limit,
    run_node,
    stamp_to_ns,
)

from .node_parameters import GAIN_NAMES, PARAMETERS, RELIABILITIES, check_watchdog, config_from
from .supervisor import COMMAND, CONTROLLER_STATE, ControllerSupervisor, Outgoing, output_text
from .timebase import WATCHDOG_CHECKS, sequence_number

NODE_NAME = "afsmc_controller"


def decode_measurement(data: bytes) -> tuple[int, list[str], list[float], list[float]]:
    """A measurement of any layout, through rclpy: (stamp_ns, names, positions, velocities)."""
    msg = deserialize_message(data, JointState)
    return stamp_to_ns(msg.header.stamp), list(msg.name), list(msg.position), list(msg.velocity)


class AfsmcControllerNode(ManagedNode):
    """Answers each joint_states measurement with one command (see the module docstring).

    A lifecycle node (afsmc_common.managed): configure builds the supervisor (the law and its
    input supervisors) from the parameters, activate arms the command publisher, deactivate
    sends delta_l = 0 and stops answering, cleanup drops the law (P_hat with it)."""

    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        values = self._values = declare_parameters(self, PARAMETERS)
        if values["joint_states_reliability"] not in RELIABILITIES:
            raise ValueError(f"joint_states_reliability must be one of {list(RELIABILITIES)}, "
                             f"got {values['joint_states_reliability']!r}")
        self.watchdog_timeout = values["watchdog_timeout"]
        self._gains = {name: values[name] for name in GAIN_NAMES}
        self.add_on_set_parameters_callback(self._on_set_parameters)
        apply_realtime_priority(self, values["realtime_priority"])
        apply_cpu_pinning(self, values["pin_cpu"])
        hold_cpu_latency_limit(self, values["cpu_latency"])
        self.supervisor: ControllerSupervisor | None = None  # built by configure
        self.answering = False                               # active: measurements are answered
        # command and controller_state have met their wait_for_* subscriptions (none asked: at once)
        self._listened = not (values["wait_for_command_subscribers"] or values["wait_for_state_subscribers"])
        self.output_enabled = True                           # the ~/enable_output state
        self._last_window: tuple[bytes, int | None] | None = None  # kept for configure
        self._make_interfaces(values)

    def _make_interfaces(self, values: dict) -> None:
        """Publishers, subscriptions, services and timers, made now whatever the state
        (entities made in a callback may not be served)."""
        self.deadlines = DeadlineCounter()
        command = self.create_lifecycle_publisher(
            JointState, contract.COMMAND.name, with_deadline(STREAM_QOS, self.watchdog_timeout),
            event_callbacks=self.deadlines.publisher(contract.COMMAND.name))
        state = self.create_lifecycle_publisher(JointState, contract.CONTROLLER_STATE.name, STREAM_QOS)
        self.outlets = {COMMAND: command, CONTROLLER_STATE: state}  # by the supervisor's keys
        self.create_subscription(JointTrajectory, contract.REFERENCE_WINDOWS.name,
                                 WithMessageInfo(self._on_reference), REFERENCE_QOS, raw=True)
        self.create_subscription(JointState, contract.JOINT_STATES.name,
                                 WithMessageInfo(self._on_measurement),
                                 MEASUREMENT_QOS if values["joint_states_reliability"] == "best_effort"
                                 else STREAM_QOS, raw=True)
        self.create_service(SetBool, "~/enable_output", self._on_enable_output)
        self.create_service(Trigger, "~/reset_adaptation", self._on_reset_adaptation)
        # the watchdog runs on the steady clock: with sim time a dead plant also stops /clock
        steady = RosClock(clock_type=ClockType.STEADY_TIME)
        self._watchdog_timer = self.create_timer(self.watchdog_timeout / WATCHDOG_CHECKS,
                                                 self._on_watchdog, clock=steady)
        self._watchdog_timer.cancel()
        self._stale_timer = self.create_timer(values["control_period"], self._on_stale_tick,
                                              clock=steady)
        self._stale_timer.cancel()

    @property
    def controller(self):
        """The law (afsmc_controller.law.AfsmcController), None unconfigured."""
        return self.supervisor.law if self.supervisor is not None else None

    # lifecycle ----------------------------------------------------------------------------
    def configure_core(self) -> None:
        """Build the supervisor (the law, the time base, the reference supervisor)."""
        values = {**self._values, **self._gains}
        logger = self.get_logger()
        supervisor = ControllerSupervisor(
            values, values["joint_name"], values["actuator_name"], self.watchdog_timeout,
            ros_now=lambda: self.get_clock().now().nanoseconds, info=logger.info, warn=logger.warn)
        self.supervisor = supervisor
        supervisor.set_output(self.output_enabled)
        if self._last_window is not None:  # a window that came before: transient_local sends once
            supervisor.window(*self._last_window)
        law = supervisor.law
        logger.info(f"AFSMC on {self.get_namespace()}: lambda={law.config.surface_slope}, "
                    f"{law.partition.size} rules, fuzzy {'on' if law.config.fuzzy_enabled else 'off'}")

    def activate_core(self) -> None:
        """Answer measurements from now on; the output starts from 0 under its rate limit."""
        self.supervisor.law.last_command = 0.0
        self.answering = True
        self._watchdog_timer.reset()

    def deactivate_core(self) -> None:
        """Send delta_l = 0 and stop answering (the watchdog stops with it)."""
        self.answering = False
        self._watchdog_timer.cancel()
        self._stale_timer.cancel()
        self._send(self.supervisor.take_queued_window())
        self._send(self.supervisor.zero())
        self.supervisor.law.last_command = 0.0
        self.get_logger().info("deactivated: sent delta_l = 0, answering no measurement")

    def release_core(self) -> None:
        self.answering = False
        self.supervisor = None

    def health(self) -> Health:
        """The supervisor's figures (ControllerSupervisor.health)."""
        if self.supervisor is None:
            return self.unconfigured_health("law", self.deadlines.counts)
        return self.supervisor.health(self.answering, DIAGNOSTICS_PERIOD, self.deadlines.counts)

    def _on_set_parameters(self, parameters) -> SetParametersResult:
        changes = {k: v for k, v in changed_values(parameters).items() if k in self._gains}
        if not changes:
            return SetParametersResult(successful=True)
        try:
            config = config_from({**self._gains, **changes})
            check_watchdog(self.watchdog_timeout, config.control_period)
        except (TypeError, ValueError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        self._gains.update(changes)
        if self.supervisor is not None:
            self.supervisor.reconfigure(config)
        return SetParametersResult(successful=True)

    # topics, timers and services ----------------------------------------------------------
    def _send(self, out: Outgoing) -> None:
        outlets = self.outlets
        for topic, data in out:
            outlets[topic].publish(data)

    def _on_reference(self, data: bytes, info: dict | None = None) -> None:
        """A reference window. Unconfigured, the newest is kept for configure (a
        transient_local window is delivered once, when the topic matches)."""
        seq = sequence_number(info)
        if self.supervisor is None:
            self._last_window = (data, seq)
            return
        self._last_window = None
        self._send(self.supervisor.window(data, seq, defer=self.answering))

    def _everyone_listens(self) -> bool:
        """True once command and controller_state have met wait_for_command_subscribers and
        wait_for_state_subscribers subscriptions (then for good): before, a measurement is not
        answered, as its command and signals could go unheard (a reliable writer sends only to
        the readers it has matched; a recorder's subscription may see the writer first)."""
        values, outlets = self._values, self.outlets
        self._listened = (
            outlets[COMMAND].get_subscription_count() >= values["wait_for_command_subscribers"]
            and outlets[CONTROLLER_STATE].get_subscription_count() >= values["wait_for_state_subscribers"])
        return self._listened

    def _on_measurement(self, data: bytes, info: dict | None = None) -> None:
        """A measurement, to the supervisor. Not active, or before everyone listens: ignored
        (nothing is answered)."""
        if self.answering and (self._listened or self._everyone_listens()):
            supervisor = self.supervisor
            self._send(supervisor.measurement(data, sequence_number(info), decode_measurement))
            if supervisor.queued_window:  # a window that came meanwhile, now the command is out
                self._send(supervisor.take_queued_window())
            else:  # one piece of slack work a period: /diagnostics wait for the next one
                self.publish_due_diagnostics()

    def in_loop(self) -> bool:
        """Answering an armed time base: /diagnostics wait for the slack after a command."""
        supervisor = self.supervisor
        return self.answering and supervisor.timebase.armed and not supervisor.timebase.stale

    def _on_watchdog(self) -> None:
        out = self.supervisor.watchdog()
        if out:
            self._stale_timer.reset()
            self._send(out)

    def _on_stale_tick(self) -> None:
        out = self.supervisor.stale_tick()
        if not out:
            self._stale_timer.cancel()
        self._send(out)

    def _on_enable_output(self, request: SetBool.Request, response: SetBool.Response):
        self.output_enabled = bool(request.data)  # kept for a later configure too
        response.message = output_text(self.output_enabled)
        if self.supervisor is not None:
            self.supervisor.set_output(self.output_enabled)
        response.success = True
        self.get_logger().info(response.message)
        return response

    def _on_reset_adaptation(self, request: Trigger.Request, response: Trigger.Response):
        if self.supervisor is None:
            response.success = False
            response.message = "unconfigured: no adaptive vector (configure the node first)"
            return response
        response.message = self.supervisor.reset_adaptation()
        response.success = True
        self.get_logger().info(response.message)
        return response

    def close(self) -> None:
        """At shutdown (SIGINT / SIGTERM): the last command this node sends is delta_l = 0."""
        supervisor = self.supervisor
        if supervisor is None:
            status.emit("exit", state=self.lifecycle_state)
            self.get_logger().info(f"{self.lifecycle_state}: no law built")
            return
        if self.answering and supervisor.timebase.armed:
            self._send(supervisor.zero())  # a sample time of the run, not the system clock's
        status.emit("exit", **supervisor.counters())
        self.get_logger().info(f"{supervisor.summary()}; sent delta_l = 0 last")


def main(args: list[str] | None = None) -> int:
    return run_node(AfsmcControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
