"""`afsmc_controller`: the AFSMC law of `afsmc_controller.law` as an event-driven ROS 2 node.

One command per measurement. The node is glue: its callbacks decode a message and hand it to
the ROS-free supervisors, `afsmc_controller.timebase.TimeBase` (which measurements are
answered, from which publisher, the watchdog) and
`afsmc_controller.reference_supervisor.ReferenceSupervisor` (which reference windows are
taken, from which publisher, which one covers a stamp), then step the law and publish.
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
  phi_ddot_d are linear. A window that does not cover t_k is never sampled for it.
* publishes ``command`` (sensor_msgs/JointState): name [actuator_name], position [delta_l] m
  (delta_l = -u), header.stamp = the stamp of the measurement it answers (while stale: the
  last answered one).
* publishes ``controller_state`` (sensor_msgs/JointState): header.stamp = the measurement's
  stamp, name = the signal names below, position = their values (SI units):

  ==========================  =========  ================================================
  phi_ref                     rad        phi_d at t_k
  phi_dot_ref                 rad/s      phi_dot_d
  phi_ddot_ref                rad/s^2    phi_ddot_d
  error                       rad        e = phi - phi_d
  error_rate                  rad/s      e_dot = phi_dot - phi_dot_d
  s                           rad/s      sliding variable s = e_dot + lambda e
  p_hat                       rad/s^2    TSK output P_hat^T Psi(s) (Eq. 6)
  gain                        m          switching gain K (Eq. 4)
  u_hat                       m          equivalent control
  u                           m          u = u_hat - K sat(s / boundary_layer)
  delta_l_raw                 m          -u before the output limits
  delta_l                     m          the command sent: after output_limit and
                                         output_rate_limit (0 while the output is disabled
                                         or the state stale)
  f_hat                       rad/s^2    nominal drift f_hat(phi, phi_dot, t)
  rejected_measurements       count      measurements rejected so far, every kind below
  rejected_nonfinite          count      ... with a NaN or infinite phi or phi_dot
  rejected_joint              count      ... naming other joints only
  rejected_layout             count      ... with empty or mismatched arrays, or undecodable
  rejected_backwards          count      ... stamped before the last accepted one
  stale                       0/1        1 while the watchdog commands delta_l = 0
  watchdog_trips              count      times the watchdog went stale
  output_enabled              0/1        the ~/enable_output state
  rejected_ahead              count      measurements held as too far ahead of the time base
                                         and rejected when the stream went on on it
  rejected_foreign            count      ... from another publisher while the controller's
                                         is alive
  rejected_lone               count      ... held before any time base (or from another
                                         publisher) and followed by none of their publisher
  rejected_law                count      ... the law could not use (its command held)
  rejected_windows            count      reference windows rejected so far, every kind below
  rejected_window_malformed   count      ... undecodable, < 2 points, times not increasing
  rejected_window_joint       count      ... without the joint joint_name
  rejected_window_bounds      count      ... with a value NaN, infinite or beyond its
                                         reference_*_bound
  rejected_window_foreign     count      ... from another publisher than the reference's
  uncovered_measurements      count      measurements no window covered when they came (they
                                         waited for one)
  window_fallbacks            count      measurements answered from an older window because
                                         the newest one did not cover them
  P_hat_0 .. P_hat_{N-1}      rad/s^2    adaptive vector after this step's update
  ==========================  =========  ================================================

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

At shutdown (SIGINT / SIGTERM) the node sends one last delta_l = 0, stamped with its clock,
and logs one summary line: the rejected measurements and windows by kind, the waiting ones, the
watchdog trips and what it published.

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

import inspect
import math
import time
from collections.abc import Callable

from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger
from trajectory_msgs.msg import JointTrajectory

from afsmc_common import contract, status
from afsmc_common.codec import JointStateLayout
from afsmc_common.health import Health, Level
from afsmc_common.managed import DIAGNOSTICS_PERIOD, DeadlineCounter, ManagedNode, with_deadline
from afsmc_common.parameters import (
    check_finite,
    group,
)
from afsmc_common.reference_window import ReferenceWindow
from afsmc_common.runtime import (
    MEASUREMENT_QOS,
    REFERENCE_QOS,
    STREAM_QOS,
    apply_cpu_pinning,
    apply_realtime_priority,
    changed_values,
    declare_parameters,
    run_node,
    stamp_to_ns,
    use_sim_time_by_default,
)
from afsmc_common.signals import MEASUREMENT_KINDS, REJECTION_KINDS, SIGNALS, WINDOW_KINDS
from afsmc_common.stamps import time_from_nanoseconds
from pendulum_sim.model import PendulumParameters

from .law import AfsmcConfig, AfsmcController
from .node_parameters import GAIN_NAMES, PARAMETERS, RELIABILITIES, check_watchdog, config_from
from .reference_supervisor import ReferenceBounds, ReferenceSupervisor
from .rejections import Rejections
from .timebase import WATCHDOG_CHECKS, TimeBase, Verdict, read_joint, sequence_number

NODE_NAME = "afsmc_controller"


class WithMessageInfo:
    """A subscription callback given (message, publication sequence number) under either rclpy
    executor: its signature takes (message, info), so rclpy hands it the message info; rclpy
    7's EventsExecutor passes the pair as one tuple, the SingleThreadedExecutor as two."""

    __signature__ = inspect.Signature([
        inspect.Parameter("message", inspect.Parameter.POSITIONAL_ONLY),
        inspect.Parameter("info", inspect.Parameter.POSITIONAL_ONLY)])

    def __init__(self, callback: Callable[[bytes, int | None], None]) -> None:
        self._callback = callback

    def __call__(self, *args) -> None:
        message, info = args if len(args) == 2 else args[0]
        self._callback(message, sequence_number(info))


class AfsmcControllerNode(ManagedNode):
    """Answers each joint_states measurement with one command (see the module docstring).

    A lifecycle node (afsmc_common.managed): configure builds the law and its supervisors from
    the parameters, activate arms the command publisher, deactivate sends delta_l = 0 and stops
    answering, cleanup drops the law (P_hat with it)."""

    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        use_sim_time_by_default(self)
        values = self._values = declare_parameters(self, PARAMETERS)
        if values["joint_states_reliability"] not in RELIABILITIES:
            raise ValueError(f"joint_states_reliability must be one of {list(RELIABILITIES)}, "
                             f"got {values['joint_states_reliability']!r}")
        self.joint_name = values["joint_name"]
        self.actuator_name = values["actuator_name"]
        self.watchdog_timeout = values["watchdog_timeout"]
        self._gains = {name: values[name] for name in GAIN_NAMES}
        self._pending_config: AfsmcConfig | None = None
        self.add_on_set_parameters_callback(self._on_set_parameters)
        apply_realtime_priority(self, values["realtime_priority"])
        apply_cpu_pinning(self, values["pin_cpu"])
        self.controller: AfsmcController | None = None  # built by configure
        self.answering = False                           # active: measurements are answered
        self.commands_published = 0  # command messages sent (re-sent, stale and last ones too)
        self.states_published = 0    # controller_state messages sent
        self.output_enabled = True
        self._waiting: tuple[int, float, float | None] | None = None  # accepted, no window yet
        self._last_window: tuple[bytes, int | None] | None = None  # kept for configure
        self._reported_rejections = 0  # measurements rejected up to the last /diagnostics

        # made now, whatever the state (entities made in a callback may not be served)
        self.deadlines = DeadlineCounter()
        self._command_layout = JointStateLayout([self.actuator_name], positions=1)
        self._command_bytes = b""
        self._command_publisher = self.create_lifecycle_publisher(
            JointState, contract.COMMAND.name, with_deadline(STREAM_QOS, self.watchdog_timeout),
            event_callbacks=self.deadlines.publisher(contract.COMMAND.name))
        self._state_publisher = self.create_lifecycle_publisher(JointState, contract.CONTROLLER_STATE.name,
                                                                STREAM_QOS)
        self.create_subscription(JointTrajectory, contract.REFERENCE_WINDOWS.name,
                                 WithMessageInfo(self._on_reference),
                                 REFERENCE_QOS, raw=True)
        self.create_subscription(JointState, contract.JOINT_STATES.name,
                                 WithMessageInfo(self._on_measurement_bytes),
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

    # lifecycle ----------------------------------------------------------------------------
    def configure_core(self) -> None:
        """Build the law, the time base and the reference supervisor from the parameters."""
        values = {**self._values, **self._gains}
        nominal_values = group(values, "nominal")
        check_finite(nominal_values)
        controller = AfsmcController(config_from(values),
                                     PendulumParameters.from_mapping(nominal_values))
        check_watchdog(self.watchdog_timeout, controller.config.control_period)
        bounds = ReferenceBounds(values["reference_phi_bound"], values["reference_phi_dot_bound"],
                                 values["reference_phi_ddot_bound"])
        logger = self.get_logger()
        self.controller = controller
        self._pending_config = None
        self.measurement_rejections = Rejections(MEASUREMENT_KINDS, "measurement", warn=logger.warn)
        self.window_rejections = Rejections(WINDOW_KINDS, "reference window", warn=logger.warn)
        self.timebase = TimeBase(self.watchdog_timeout, self.measurement_rejections)
        self.reference = ReferenceSupervisor(self.joint_name, bounds, self.window_rejections,
                                             inform=logger.info)
        self.uncovered_measurements = 0
        self._reported_rejections = 0
        self._waiting = None
        # the hot loop's messages as CDR bytes of a fixed layout (see afsmc_common.codec)
        self._measurement_layout = JointStateLayout([self.joint_name], positions=1, velocities=1)
        self._angle_layout = JointStateLayout([self.joint_name], positions=1)  # angle-only rigs
        self._set_signal_names()
        if self._last_window is not None:  # a window that came before: transient_local sends once
            self.reference.offer(*self._last_window)
        logger.info(
            f"AFSMC on {self.get_namespace()}: lambda={controller.config.surface_slope}, "
            f"{controller.partition.size} rules, fuzzy "
            f"{'on' if controller.config.fuzzy_enabled else 'off'}")

    def activate_core(self) -> None:
        """Answer measurements from now on; the output starts from 0 under its rate limit."""
        self.controller.last_command = 0.0
        self.answering = True
        self._watchdog_timer.reset()

    def deactivate_core(self) -> None:
        """Send delta_l = 0 and stop answering (the watchdog stops with it)."""
        self.answering = False
        self._watchdog_timer.cancel()
        self._stale_timer.cancel()
        self._send_zero()
        self.controller.last_command = 0.0
        self.get_logger().info("deactivated: sent delta_l = 0, answering no measurement")

    def release_core(self) -> None:
        self.answering = False
        self.controller = None

    def _send_zero(self) -> None:
        """Publish delta_l = 0 stamped with the last answered measurement's stamp (the node's
        clock before any)."""
        answered = self.timebase.answered_ns if self.controller is not None else -1
        stamp_ns = answered if answered >= 0 else self.get_clock().now().nanoseconds
        self._command_publisher.publish(self._command_layout.encode(stamp_ns, (0.0,)))
        self.commands_published += 1

    def health(self) -> Health:
        """The watchdog (ERROR while stale), rejections by kind, the adaptation state."""
        if self.controller is None:
            if self.configure_error:
                return Health(Level.ERROR, f"configure failed: {self.configure_error}")
            return Health(Level.OK, "unconfigured: no law built", dict(self.deadlines.counts))
        measured, windows = self.measurement_rejections, self.window_rejections
        p_hat = self.controller.adaptive_vector
        values: dict[str, float | int | str] = {
            "commands_published": self.commands_published, "stale": int(self.timebase.stale),
            "watchdog_trips": self.timebase.trips, "output_enabled": int(self.output_enabled),
            "rejected_measurements": measured.total,
            **{f"rejected_{kind}": measured.counts[kind] for kind in MEASUREMENT_KINDS},
            "rejected_windows": windows.total,
            **{f"rejected_{kind}": windows.counts[kind] for kind in WINDOW_KINDS},
            "uncovered_measurements": self.uncovered_measurements,
            "P_hat_max_abs": max((abs(v) for v in p_hat), default=0.0),
            **{f"P_hat_{r}": v for r, v in enumerate(p_hat)},
            **self.deadlines.counts}
        new_rejections = measured.total - self._reported_rejections
        self._reported_rejections = measured.total
        if not self.answering:
            return Health(Level.OK, "inactive: answering no measurement", values)
        if self.timebase.stale:
            silence = self.timebase.silence(time.monotonic())
            return Health(Level.ERROR, f"stale: no measurement answered for {silence * 1e3:.0f} ms; "
                                       "commanding delta_l = 0", values)
        if new_rejections:
            return Health(Level.WARN, f"{new_rejections} measurements rejected in the last "
                                      f"{DIAGNOSTICS_PERIOD:g} s ({measured.summary()})", values)
        if not self.timebase.armed:
            return Health(Level.OK, "active: waiting for measurements", values)
        return Health(Level.OK, "answering measurements", values)

    # parameters ---------------------------------------------------------------------------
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
        self._pending_config = config
        return SetParametersResult(successful=True)

    def _set_signal_names(self) -> None:
        size = self.controller.partition.size
        names = [*SIGNALS, *(f"P_hat_{r}" for r in range(size))]
        self._state_layout = JointStateLayout(names, positions=len(names))

    # reference ----------------------------------------------------------------------------
    def _on_reference(self, data: bytes, seq: int | None = None) -> None:
        """A reference window from the publisher numbering it `seq`; a measurement waiting for
        one is answered if it now has a covering window. Unconfigured, the newest window is
        kept for configure (a transient_local window is delivered once, when the topic
        matches)."""
        if self.controller is None:
            self._last_window = (data, seq)
            return
        self._last_window = None
        self.reference.offer(data, seq)
        if self._waiting is not None:
            stamp_ns, phi, phi_dot = self._waiting
            window = self.reference.window_for(stamp_ns)
            if window is not None:
                self._waiting = None
                self._answer(stamp_ns, phi, phi_dot, window)

    # measurements -------------------------------------------------------------------------
    def _on_measurement_bytes(self, data: bytes, seq: int | None = None) -> None:
        """Decode a measurement: the fixed layouts at known offsets, any other through rclpy.
        Not active: ignored (nothing is answered)."""
        if not self.answering:
            return
        decoded = self._measurement_layout.decode(data)
        if decoded is not None:
            stamp_ns, (phi,), (phi_dot,) = decoded
            self._on_sample(stamp_ns, phi, phi_dot, seq)
            return
        decoded = self._angle_layout.decode(data)
        if decoded is not None:
            stamp_ns, (phi,), _ = decoded
            self._on_sample(stamp_ns, phi, None, seq)
            return
        try:
            msg = deserialize_message(data, JointState)
        except Exception as error:  # noqa: BLE001 - a malformed message must not stop the loop
            self.measurement_rejections.reject("layout", f"undecodable message ({error})")
            return
        self._on_measurement(msg, seq)

    def _on_measurement(self, msg: JointState, seq: int | None = None) -> None:
        """A measurement of any layout (`read_joint` finds the joint and checks the arrays).
        Not active: ignored."""
        if not self.answering:
            return
        stamp_ns = stamp_to_ns(msg.header.stamp)
        values = read_joint(msg.name, msg.position, msg.velocity, self.joint_name)
        if isinstance(values[0], str):
            kind, why = values
            self.measurement_rejections.reject(kind, f"t = {time_from_nanoseconds(stamp_ns)} s: {why}")
            return
        self._on_sample(stamp_ns, *values, seq)

    def _on_sample(self, stamp_ns: int, phi: float, phi_dot: float | None, seq: int | None) -> None:
        """A decoded sample: finite, then admitted by the time base, then answered once a
        reference window covers its stamp."""
        if not (math.isfinite(phi) and (phi_dot is None or math.isfinite(phi_dot))):
            self.measurement_rejections.reject("nonfinite", lambda: (
                f"t = {time_from_nanoseconds(stamp_ns)} s: non-finite state phi={phi}, "
                f"phi_dot={phi_dot}"))
            return
        timebase = self.timebase
        admission = timebase.admit(stamp_ns, seq, time.monotonic())
        if admission.verdict is Verdict.REPEAT:
            if stamp_ns == timebase.answered_ns:  # a re-send: no second adaptation step
                if timebase.stale:
                    self._on_stale_tick()  # stale, the answer to it is delta_l = 0
                else:
                    self._command_publisher.publish(self._command_bytes)
                    self.commands_published += 1
            return
        if admission.verdict is not Verdict.ANSWER:
            return
        if admission.new_base:
            self._start_time_base(stamp_ns)
        window = self.reference.window_for(stamp_ns)
        if window is None:
            self.uncovered_measurements += 1
            self._waiting = (stamp_ns, phi, phi_dot)
            self.get_logger().warn(f"{self.reference.why_uncovered(stamp_ns)}; delta_l = 0 once "
                                   "the watchdog trips", throttle_duration_sec=2.0)
            return
        self._waiting = None
        self._answer(stamp_ns, phi, phi_dot, window)

    def _start_time_base(self, stamp_ns: int) -> None:
        """A time base opens at `stamp_ns` (the first, a restarted plant counting from t0
        again, or a rig back after a gap): the rate observer restarts, and after a stale
        period the output too, from the delta_l = 0 the watchdog commanded."""
        self._waiting = None
        self.controller.observer.reset()
        if self.timebase.stale:
            self.controller.last_command = 0.0
        self.get_logger().info(f"measurements at t = {time_from_nanoseconds(stamp_ns)} s: "
                               f"answering them on their time base ({self.timebase.time_bases} so far)")

    # watchdog and services ----------------------------------------------------------------
    def _on_watchdog(self) -> None:
        now = time.monotonic()
        if self.timebase.check(now):
            self._stale_timer.reset()
            self.get_logger().warn(
                f"no measurement answered for {self.timebase.silence(now) * 1e3:.1f} ms "
                f"(watchdog_timeout {self.watchdog_timeout * 1e3:.1f} ms): commanding delta_l = 0 "
                f"until measurements return ({self.timebase.trips} trips)", throttle_duration_sec=2.0)
            status.emit("watchdog_trip", silence=self.timebase.silence(now), trips=self.timebase.trips)
            self._on_stale_tick()

    def _on_stale_tick(self) -> None:
        """Stale: command delta_l = 0 once per control period, stamped with the last answered
        measurement's stamp (the node's clock before any): a driver applies the newest command
        whatever its stamp, while a lockstep plant, waiting for the answer to a newer sample,
        can never take a stale zero for that answer."""
        if not self.timebase.stale:
            self._stale_timer.cancel()
            return
        stamp_ns = (self.timebase.answered_ns if self.timebase.answered_ns >= 0
                    else self.get_clock().now().nanoseconds)
        self._command_publisher.publish(self._command_layout.encode(stamp_ns, (0.0,)))
        self.commands_published += 1
        nan = math.nan
        self._publish_signals(stamp_ns, (nan,) * 10 + (nan, 0.0, nan),
                              tuple(self.controller.adaptive_vector))

    def _on_enable_output(self, request: SetBool.Request, response: SetBool.Response):
        self.output_enabled = bool(request.data)
        if not self.output_enabled and self.controller is not None:
            self.controller.last_command = 0.0
        response.success = True
        response.message = ("output enabled: the law's command is sent" if self.output_enabled else
                            "output disabled: delta_l = 0 is sent, the adaptation is frozen")
        self.get_logger().info(response.message)
        return response

    def _on_reset_adaptation(self, request: Trigger.Request, response: Trigger.Response):
        if self.controller is None:
            response.success = False
            response.message = "unconfigured: no adaptive vector (configure the node first)"
            return response
        self.controller.adaptive_vector = [0.0] * self.controller.partition.size
        response.success = True
        response.message = f"adaptive vector P_hat reset to 0 ({self.controller.partition.size} rules)"
        self.get_logger().info(response.message)
        return response

    def _answer(self, stamp_ns: int, phi: float, phi_dot: float | None,
                window: ReferenceWindow) -> None:
        """Run one step of the law against `window` (which covers `stamp_ns`) and publish the
        command and the internal signals.

        With the output disabled the law still runs (its observer follows the rig) but its
        adaptation is undone, and delta_l = 0 is sent."""
        if self._pending_config is not None:
            self.controller.configure(self._pending_config)
            self._pending_config = None
            if len(self._state_layout.names) != len(SIGNALS) + self.controller.partition.size:
                self._set_signal_names()
        phi_d, phi_dot_d, phi_ddot_d = window.sample(stamp_ns)
        controller = self.controller
        frozen = None if self.output_enabled else list(controller.adaptive_vector)
        out = controller.step(time_from_nanoseconds(stamp_ns), phi, phi_dot,
                              phi_d, phi_dot_d, phi_ddot_d)
        delta_l = out.delta_l
        if frozen is not None:
            controller.adaptive_vector[:] = frozen
            controller.last_command = delta_l = 0.0
        was_stale = self.timebase.stale
        self.timebase.answered(stamp_ns, time.monotonic())
        if was_stale:
            self._stale_timer.cancel()
        if not out.accepted:  # the law held its last command (e.g. an overflow on the way)
            self.measurement_rejections.reject("law", lambda: (
                f"t = {time_from_nanoseconds(stamp_ns)} s: the control law could not use it; "
                "holding the last command"))
        self._command_bytes = self._command_layout.encode(stamp_ns, (delta_l,))
        self._command_publisher.publish(self._command_bytes)
        self.commands_published += 1
        raw = getattr(out, "delta_l_raw", -out.u)
        if not math.isfinite(raw):
            raw = -out.u
        self._publish_signals(stamp_ns, (
            phi_d, phi_dot_d, phi_ddot_d, out.error, out.error_rate, out.s, out.p_hat, out.gain,
            out.u_hat, out.u, raw, delta_l, out.f_hat), controller.adaptive_vector)

    def counters(self) -> tuple[float, ...]:
        """controller_state's values between f_hat and P_hat_0, in SIGNALS order."""
        measured, windows = self.measurement_rejections, self.window_rejections
        kinds = measured.counts
        return (float(measured.total), *(float(kinds[k]) for k in REJECTION_KINDS),
                float(self.timebase.stale), float(self.timebase.trips), float(self.output_enabled),
                *(float(kinds[k]) for k in MEASUREMENT_KINDS if k not in REJECTION_KINDS),
                float(windows.total), *windows.values(),
                float(self.uncovered_measurements), float(self.reference.fallbacks))

    def _publish_signals(self, stamp_ns: int, law: tuple[float, ...], adaptive_vector) -> None:
        """Publish controller_state: the law's 13 signals, the counters, then P_hat."""
        self._state_publisher.publish(self._state_layout.encode(
            stamp_ns, (*law, *self.counters(), *adaptive_vector)))
        self.states_published += 1

    def summary(self) -> str:
        """The exit line: rejected inputs by kind, waits, watchdog trips, messages sent."""
        return (f"{self.measurement_rejections.summary()}, {self.window_rejections.summary()}, "
                f"{self.uncovered_measurements} measurements waited for a reference window, "
                f"{self.reference.fallbacks} answered from an older window, "
                f"{self.timebase.trips} watchdog trips; published {self.commands_published} "
                f"commands and {self.states_published} controller_state")

    def close(self) -> None:
        """At shutdown (SIGINT / SIGTERM): the last command this node sends is delta_l = 0."""
        if self.controller is None:
            self.get_logger().info(f"{self.lifecycle_state}: published {self.commands_published} "
                                   "commands")
            return
        if self.answering and self.timebase.armed:
            stamp_ns = self.get_clock().now().nanoseconds
            self._command_publisher.publish(self._command_layout.encode(stamp_ns, (0.0,)))
            self.commands_published += 1
        self.get_logger().info(f"{self.summary()}; sent delta_l = 0 last")
        status.emit("exit", commands=self.commands_published, controller_states=self.states_published,
                    watchdog_trips=self.timebase.trips)


def main(args: list[str] | None = None) -> int:
    return run_node(AfsmcControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
