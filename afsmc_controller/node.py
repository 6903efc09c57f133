"""`afsmc_controller`: the AFSMC law of `afsmc_controller.law` as an event-driven ROS 2 node.

One command per measurement. Topics (relative, in the node's namespace, /pendulum by default):

* subscribes ``joint_states`` (sensor_msgs/JointState): position [phi] rad, velocity [phi_dot]
  rad/s of the joint `joint_name` (first entry when the message names no joint); with no
  velocity at all (an angle-only sensor) the law's observer estimates phi_dot;
  header.stamp = the sample time t_k (acquisition time on a rig). A delayed sample may be
  older than the newest reference window: the window before it is kept for it.
* subscribes ``reference`` (trajectory_msgs/JointTrajectory windows, transient_local): the
  reference at t_k is taken from the latest window that covers it. On a window sample
  (t_k is exactly a point's time in ns) the sample's values are used unchanged, so a lockstep
  run over ROS sees the offline loop's numbers bit for bit; between samples phi_d is the cubic
  Hermite interpolant of (phi_d, phi_dot_d) and phi_dot_d, phi_ddot_d are linear.
* publishes ``command`` (sensor_msgs/JointState): name [actuator_name], position [delta_l] m
  (delta_l = -u), header.stamp = the stamp of the measurement it answers (while stale: the
  last answered one).
* publishes ``controller_state`` (sensor_msgs/JointState): header.stamp = the measurement's
  stamp, name = the signal names below, position = their values (SI units):

  ======================  =========  ==================================================
  phi_ref                 rad        phi_d at t_k
  phi_dot_ref             rad/s      phi_dot_d
  phi_ddot_ref            rad/s^2    phi_ddot_d
  error                   rad        e = phi - phi_d
  error_rate              rad/s      e_dot = phi_dot - phi_dot_d
  s                       rad/s      sliding variable s = e_dot + lambda e
  p_hat                   rad/s^2    TSK compensator output P_hat^T Psi(s)
  gain                    m          switching gain K (Eq. 6)
  u_hat                   m          equivalent control
  u                       m          u = u_hat - K sat(s / boundary_layer)
  delta_l_raw             m          -u before the output limits
  delta_l                 m          the command sent: after output_limit and output_rate_limit
                                     (0 while the output is disabled or the state stale)
  f_hat                   rad/s^2    nominal drift f_hat(phi, phi_dot, t)
  rejected_measurements   count      measurements rejected so far, every kind (and the law's,
                                     and a lone newer sample after a stale period)
  rejected_nonfinite      count      ... with a NaN or infinite phi or phi_dot
  rejected_joint          count      ... naming other joints only
  rejected_layout         count      ... with empty or mismatched arrays (or undecodable)
  rejected_backwards      count      ... stamped before the last answered measurement
  stale                   0/1        1 while the watchdog commands delta_l = 0
  watchdog_trips          count      times the watchdog went stale
  output_enabled          0/1        the ~/enable_output state
  P_hat_0 .. P_hat_{N-1}  rad/s^2    adaptive vector after this step's update
  ======================  =========  ==================================================

Validation: a measurement is rejected (counted by kind, throttled warning, never an
exception; the last command stays with the plant) when phi or phi_dot is NaN or infinite,
when it names joints but not `joint_name`, when its arrays are empty or mismatched (position
not of the names' length, velocity neither empty nor of the position's length), or when its
stamp is older than the last one answered (backwards). The stamp answered last, again, gets
no second adaptation step: its cached command is re-sent (while stale: delta_l = 0), so a
plant that missed it can go on (counted apart, not a fault). Until a window covers the stamp
the node publishes nothing and warns (throttled); it answers the newest waiting measurement
as soon as such a window arrives.

Watchdog: delta_l = 0 is commanded before `watchdog_timeout` seconds of steady (wall) time
have passed without an answered measurement. The silence is checked every watchdog_timeout / 10,
and the node goes stale at the first check that finds 0.7 watchdog_timeout of it (so between
0.7 and 0.8 of the timeout): the first zero leaves within the timeout of the last sample sent,
the last fifth kept for the sample's delivery and the check's own scheduling. The watchdog is
armed once two samples of a time base have been answered (not while a plant re-sends its
first sample until it is heard). Stale, it warns, commands delta_l = 0 once per
control_period stamped with the last answered measurement's stamp (so a lockstep plant never
takes one for the answer to a newer sample), and publishes controller_state with stale = 1
beside them. Steady time, not ROS time: with sim time a dead plant also stops /clock, and a
rig's driver that hangs must still be caught.

The stale period lasts until a sample is answered. One on the old time base may be: newer than
the last answered by at most watchdog_timeout, the samples never stopped (only their delivery
stalled, e.g. a lockstep graph starved of CPU) and the law goes on as if nothing happened, so
lockstep stays deterministic. A new time base (older stamps: a restarted plant counting from
t0 again; or a longer gap: a rig that came back) takes two valid samples that agree: the first
is held, the second (the same stamp re-sent, as a plant waiting for its first answer does, or
newer by at most watchdog_timeout) is answered. So a single stray sample (one published by
hand, a late one of a publisher that died) never opens one; overridden, it is rejected (as
backwards when older than the last answered). A stream of them would (a bag played onto the
live graph): by stamps alone it is a restarted plant. A new time base restarts the last-stamp
tracking and the rate observer, and the output from 0 (under output_rate_limit). The adaptive
vector P_hat is kept either way (it learnt the same rig; ~/reset_adaptation clears it). A
missing reference trips the watchdog too (nothing is answered).

At shutdown (SIGINT / SIGTERM) the node sends one last delta_l = 0, stamped with its clock.

Services: ``~/enable_output`` (std_srvs/SetBool): false sends delta_l = 0 for every
measurement with the adaptation frozen (the law and its observer still run, delta_l_raw shows
what it would send), true resumes from 0 under the rate limit; ``~/reset_adaptation``
(std_srvs/Trigger): P_hat = 0.

The gains (AfsmcConfig fields) change live: a change is validated by
building a new AfsmcConfig (refused with its ValueError text) and applied with
`AfsmcController.configure` before the next step. The nominal model is fixed at start.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import fields

from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger
from trajectory_msgs.msg import JointTrajectory

from pendulum_sim.cdr import JointStateLayout, ReferenceWindow, WindowError, decode_window
from pendulum_sim.model import PendulumParameters
from pendulum_sim.plant import time_from_nanoseconds
from pendulum_sim.ros_interface import (
    DEFAULT_NAMESPACE,
    REFERENCE_QOS,
    STREAM_QOS,
    ParameterSpec,
    apply_cpu_pinning,
    apply_realtime_priority,
    changed_values,
    check_finite,
    declare_parameters,
    group,
    pin_cpu_spec,
    realtime_priority_spec,
    run_node,
    stamp_to_ns,
    use_sim_time_by_default,
)

from .law import AfsmcConfig, AfsmcController

NODE_NAME = "afsmc_controller"

#: why a measurement is rejected -> its counter in controller_state
REJECTION_KINDS = ("nonfinite", "joint", "layout", "backwards")
SIGNALS = ("phi_ref", "phi_dot_ref", "phi_ddot_ref", "error", "error_rate", "s", "p_hat", "gain",
           "u_hat", "u", "delta_l_raw", "delta_l", "f_hat", "rejected_measurements",
           *(f"rejected_{kind}" for kind in REJECTION_KINDS), "stale", "watchdog_trips",
           "output_enabled")
#: a trip is checked this many times per watchdog_timeout
WATCHDOG_CHECKS = 10
#: stale from a silence of watchdog_timeout less this many check periods: the first zero then
#: leaves 0.7 to 0.8 of the timeout after the last answered measurement, a fifth of it kept
#: for the measurement's delivery and the check's own scheduling
WATCHDOG_MARGIN = 3
#: at most one warning per rejection kind in this many seconds [s]
WARN_PERIOD = 2.0

_DEFAULTS = AfsmcConfig()
#: AfsmcConfig field -> (unit, description); every field is declared as a parameter
_GAIN_TEXT = {
    "surface_slope": ("1/s", "lambda of the sliding variable s = e_dot + lambda e (> 0)"),
    "reaching_rate": ("rad/s^2", "eta of the sliding condition 1/2 d(s^2)/dt <= -eta |s| (> 0)"),
    "adaptation_rate": ("1/s", "gamma of the adaptation law dP_hat/dt = gamma s Psi(s) (> 0)"),
    "gain_margin": ("", "H, bound of h_hat/h in [1/H, H] (>= 1)"),
    "boundary_layer": ("rad/s", "thickness of the saturation sat(s / boundary_layer) (> 0)"),
    "uncertainty_bound": ("rad/s^2", "F of |f_hat - f| <= F (>= 0)"),
    "disturbance_bound": ("rad/s^2", "P of |p| <= P (>= 0)"),
    "centres": ("rad/s", "centres of the fuzzy sets over s (at least 2, strictly increasing)"),
    "projection_bound": ("rad/s^2", "bound of each |P_hat_r| (> 0)"),
    "fuzzy_enabled": ("", "false gives the baseline SMC (p_hat = 0, no adaptation)"),
    "control_period": ("s", "step of the adaptation law's integration (> 0)"),
    "output_limit": ("m", "range of the command, |delta_l| <= output_limit (> 0)"),
    "output_rate_limit": ("m/s", "bound of |d delta_l / dt| (>= 0, 0: no rate limit)"),
    "observer_bandwidth": ("rad/s", "bandwidth of the rate observer used when a measurement has "
                                    "no velocity (> 0, times control_period < 1)"),
}
_NOMINAL_UNITS = {"a": "m", "b": "m", "d": "m", "D": "m", "m": "kg", "I": "kg m^2", "k": "N/m",
                  "zeta": "kg m^2/s", "mu": "N m", "g": "m/s^2", "omega": "rad/s"}


def _gain_spec(name: str) -> ParameterSpec:
    default = getattr(_DEFAULTS, name)
    unit, description = _GAIN_TEXT.get(name, ("", f"AFSMC setting {name} (see AfsmcConfig)"))
    if isinstance(default, tuple):
        return ParameterSpec(name, "double_array", tuple(float(v) for v in default), unit, description)
    if isinstance(default, bool):
        return ParameterSpec(name, "bool", default, unit, description)
    lower = AfsmcConfig.BOUNDS.get(name, (None, True))[0]
    return ParameterSpec(name, "double", float(default), unit, description, minimum=lower)


GAIN_NAMES = tuple(f.name for f in fields(AfsmcConfig))
PARAMETERS: tuple[ParameterSpec, ...] = (
    *(_gain_spec(name) for name in GAIN_NAMES),
    *(ParameterSpec(f"nominal.{f.name}", "double", float(f.default), _NOMINAL_UNITS[f.name],
                    f"nominal model {f.name} of Eq. 1 that f_hat and h_hat are built from",
                    minimum=0.0, read_only=True)
      for f in fields(PendulumParameters)),
    ParameterSpec("joint_name", "string", "pendulum", "", "joint measured in joint_states",
                  read_only=True),
    ParameterSpec("actuator_name", "string", "string_actuator", "", "actuator named in command",
                  read_only=True),
    ParameterSpec("watchdog_timeout", "double", 0.05, "s",
                  "longest wall (steady-clock) time without an answered measurement before "
                  "delta_l = 0 is commanded at the control rate and the state is stale (> 0; "
                  "checked every tenth of it)",
                  minimum=0.0, read_only=True),
    realtime_priority_spec(),
    pin_cpu_spec(),
)


def config_from(values: dict) -> AfsmcConfig:
    """Return the AfsmcConfig of the gain parameters in `values` (ValueError if invalid)."""
    check_finite({name: values[name] for name in GAIN_NAMES})
    return AfsmcConfig(**{name: values[name] for name in GAIN_NAMES})


class AfsmcControllerNode(Node):
    """Answers each joint_states measurement with one command (see the module docstring)."""

    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, namespace=DEFAULT_NAMESPACE, **kwargs)
        use_sim_time_by_default(self)
        values = declare_parameters(self, PARAMETERS)
        self._gains = {name: values[name] for name in GAIN_NAMES}
        nominal_values = group(values, "nominal")
        check_finite(nominal_values)
        self.controller = AfsmcController(config_from(values),
                                          PendulumParameters.from_mapping(nominal_values))
        self.joint_name = values["joint_name"]
        self.actuator_name = values["actuator_name"]
        if not (math.isfinite(values["watchdog_timeout"]) and values["watchdog_timeout"] > 0.0):
            raise ValueError(f"watchdog_timeout must be > 0 s, got {values['watchdog_timeout']}")
        self.watchdog_timeout = values["watchdog_timeout"]
        self._watchdog_ns = round(self.watchdog_timeout * 1e9)
        self._pending_config: AfsmcConfig | None = None
        self.add_on_set_parameters_callback(self._on_set_parameters)
        apply_realtime_priority(self, values["realtime_priority"])
        apply_cpu_pinning(self, values["pin_cpu"])

        self.rejected_measurements = 0  # every rejection, including the law's own
        self.rejected = dict.fromkeys(REJECTION_KINDS, 0)
        self._warned: dict[str, float] = {}  # kind -> steady time of its last warning
        self.uncovered_measurements = 0
        self.repeated_measurements = 0  # the stamp answered last again: its command re-sent
        self.commands_published = 0  # command messages sent (re-sent, stale and last ones too)
        self.states_published = 0    # controller_state messages sent
        self.stale = False
        self.watchdog_trips = 0
        self.output_enabled = True
        self._resync = False  # stale: the next valid measurements may start a new time base
        self._candidate_ns: int | None = None  # stale: a new time base's first sample, held
        self._armed = False   # the watchdog runs once two samples in a row have been answered
        self._last_answer_wall = 0.0
        self._last_answered_ns = -1
        self._waiting: tuple[int, float, float] | None = None
        self._window: ReferenceWindow | None = None
        self._previous_window: ReferenceWindow | None = None  # for delayed measurements
        self._window_bytes: bytes | None = None  # newest window, decoded when needed
        self._window_middle_ns = 0

        # the hot loop's messages as CDR bytes of a fixed layout (see pendulum_sim.cdr)
        self._measurement_layout = JointStateLayout([self.joint_name], positions=1, velocities=1)
        self._angle_layout = JointStateLayout([self.joint_name], positions=1)  # angle-only rigs
        self._command_layout = JointStateLayout([self.actuator_name], positions=1)
        self._command_bytes = b""
        self._set_signal_names()
        self._command_publisher = self.create_publisher(JointState, "command", STREAM_QOS)
        self._state_publisher = self.create_publisher(JointState, "controller_state", STREAM_QOS)
        self.create_subscription(JointTrajectory, "reference", self._on_reference, REFERENCE_QOS,
                                 raw=True)
        self.create_subscription(JointState, "joint_states", self._on_measurement_bytes, STREAM_QOS,
                                 raw=True)
        self.create_service(SetBool, "~/enable_output", self._on_enable_output)
        self.create_service(Trigger, "~/reset_adaptation", self._on_reset_adaptation)
        # the watchdog runs on the steady clock: with sim time a dead plant also stops /clock
        steady = RosClock(clock_type=ClockType.STEADY_TIME)
        self._watchdog_check_period = self.watchdog_timeout / WATCHDOG_CHECKS
        self._watchdog_timer = self.create_timer(self._watchdog_check_period,
                                                 self._on_watchdog, clock=steady)
        self._stale_timer = self.create_timer(self.controller.config.control_period,
                                              self._on_stale_tick, clock=steady)
        self._stale_timer.cancel()  # made now (timers made in a callback may not fire)
        self.get_logger().info(
            f"AFSMC on {self.get_namespace()}: lambda={self.controller.config.surface_slope}, "
            f"{self.controller.partition.size} rules, fuzzy "
            f"{'on' if self.controller.config.fuzzy_enabled else 'off'}")

    # parameters ---------------------------------------------------------------------------
    def _on_set_parameters(self, parameters) -> SetParametersResult:
        changes = {k: v for k, v in changed_values(parameters).items() if k in self._gains}
        if not changes:
            return SetParametersResult(successful=True)
        try:
            config = config_from({**self._gains, **changes})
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
    def _on_reference(self, data: bytes) -> None:
        self._window_bytes = data
        if self._window is None or self._waiting is not None:
            self._decode_newest()
            if self._waiting is not None:
                stamp_ns, phi, phi_dot = self._waiting
                if self._window is not None and self._window.covers(stamp_ns):
                    self._waiting = None
                    self._answer(stamp_ns, phi, phi_dot)

    def _decode_newest(self) -> None:
        data, self._window_bytes = self._window_bytes, None
        if data is None:
            return
        try:
            window = decode_window(data, self.joint_name)
        except (WindowError, UnicodeDecodeError) as error:
            self.get_logger().warn(f"ignoring a malformed reference window: {error}",
                                   throttle_duration_sec=5.0)
            return
        self._previous_window, self._window = self._window, window
        self._window_middle_ns = (window.times_ns[0] + window.times_ns[-1]) // 2

    def _reference_window(self, stamp_ns: int) -> ReferenceWindow | None:
        """Return a window covering `stamp_ns`, decoding the newest one once the one in use no
        longer covers it or is half consumed."""
        window = self._window
        if self._window_bytes is not None and (
                window is None or stamp_ns >= self._window_middle_ns or not window.covers(stamp_ns)):
            self._decode_newest()
            window = self._window
        if window is not None and window.covers(stamp_ns):
            return window
        previous = self._previous_window  # a delayed sample may precede the newest window
        if previous is not None and previous.covers(stamp_ns):
            return previous
        return None

    # measurements -------------------------------------------------------------------------
    def _on_measurement_bytes(self, data: bytes) -> None:
        """Decode a measurement: the fixed layouts at known offsets, any other through rclpy."""
        decoded = self._measurement_layout.decode(data)
        if decoded is not None:
            stamp_ns, (phi,), (phi_dot,) = decoded
            self._on_state(stamp_ns, phi, phi_dot)
            return
        decoded = self._angle_layout.decode(data)
        if decoded is not None:
            stamp_ns, (phi,), _ = decoded
            self._on_state(stamp_ns, phi, None)
            return
        try:
            msg = deserialize_message(data, JointState)
        except Exception as error:  # noqa: BLE001 - a malformed message must not stop the loop
            self._reject("layout", -1, f"undecodable message ({error})")
            return
        self._on_measurement(msg)

    def _on_measurement(self, msg: JointState) -> None:
        """A measurement of any layout: find the joint by name (first entry if unnamed), check
        the arrays (position and name of equal length, velocity empty or of that length)."""
        stamp_ns = stamp_to_ns(msg.header.stamp)
        names, position, velocity = msg.name, msg.position, msg.velocity
        index = 0
        if len(names):
            if self.joint_name not in names:
                self._reject("joint", stamp_ns, lambda: f"no joint {self.joint_name!r} (names {list(names)})")
                return
            index = list(names).index(self.joint_name)
        if (len(position) == 0 or (len(names) and len(position) != len(names))
                or (len(velocity) and len(velocity) != len(position)) or len(position) <= index):
            self._reject("layout", stamp_ns, lambda: (
                f"empty or mismatched arrays ({len(names)} names, {len(position)} positions, "
                f"{len(velocity)} velocities)"))
            return
        # no velocity at all: an angle-only sensor, the law's observer estimates the rate
        self._on_state(stamp_ns, position[index], velocity[index] if len(velocity) else None)

    def _on_state(self, stamp_ns: int, phi: float, phi_dot: float | None) -> None:
        """Validate one sample (finite, newer than the last answered) and answer it."""
        if not (math.isfinite(phi) and (phi_dot is None or math.isfinite(phi_dot))):
            self._reject("nonfinite", stamp_ns, lambda: f"non-finite state phi={phi}, phi_dot={phi_dot}")
            return
        if stamp_ns == self._last_answered_ns >= 0:  # a re-send: no second adaptation step
            self.repeated_measurements += 1
            if self.stale:
                self._on_stale_tick()  # stale, the answer to it is delta_l = 0
            else:
                self._command_publisher.publish(self._command_bytes)
                self.commands_published += 1
            return
        if self._resync and not self._resynced(stamp_ns):
            return
        if stamp_ns < self._last_answered_ns:
            self._reject("backwards", stamp_ns, lambda: "stamp older than the last answered "
                         f"({self._last_answered_ns} ns)")
            return
        if self._reference_window(stamp_ns) is None:
            self.uncovered_measurements += 1
            self._waiting = (stamp_ns, phi, phi_dot)
            self.get_logger().warn(
                f"no reference window covers t = {time_from_nanoseconds(stamp_ns)} s yet: "
                "waiting for orbit_reference", throttle_duration_sec=2.0)
            return
        self._waiting = None
        self._answer(stamp_ns, phi, phi_dot)

    def _reject(self, kind: str, stamp_ns: int, why: str | Callable[[], str]) -> None:
        """Count a rejected measurement; warn at most every WARN_PERIOD per kind (the text,
        maybe a callable, is only built then: a flood of bad messages costs little)."""
        self.rejected_measurements += 1
        if kind in self.rejected:
            self.rejected[kind] += 1
        now = time.monotonic()
        if now - self._warned.get(kind, -math.inf) >= WARN_PERIOD:
            self._warned[kind] = now
            text = why() if callable(why) else why
            of_kind = f", {self.rejected[kind]} of this kind" if kind in self.rejected else ""
            self.get_logger().warn(f"rejecting the measurement at {stamp_ns} ns: {text} "
                                   f"({self.rejected_measurements} rejected{of_kind})")

    def _resynced(self, stamp_ns: int) -> bool:
        """Stale: may this valid sample be answered (which ends the stale period)? On the old
        time base (newer than the last answered by at most watchdog_timeout) it may. Off it, a
        new time base takes two samples that agree (the second the same stamp re-sent, as a
        plant waiting for its first answer does, or newer by at most watchdog_timeout): the
        first is held as the candidate, so that a single stray sample (one published by hand,
        a late one of a publisher that died) never opens one. A candidate that another sample
        overrides is rejected (as backwards when older than the last answered). The stale
        period (and this check) lasts until a sample is answered, not merely accepted: one that
        waits for a reference window keeps it."""
        last, candidate = self._last_answered_ns, self._candidate_ns
        if last < stamp_ns <= last + self._watchdog_ns:
            self._drop_candidate()
        elif candidate is not None and candidate <= stamp_ns <= candidate + self._watchdog_ns:
            self._candidate_ns = None
            self._start_time_base(stamp_ns)
        else:
            self._drop_candidate()
            self._candidate_ns = stamp_ns
            return False
        return True

    def _drop_candidate(self) -> None:
        candidate, self._candidate_ns = self._candidate_ns, None
        if candidate is None:
            return
        if candidate < self._last_answered_ns:
            self._reject("backwards", candidate, "a lone old sample after a stale period, not "
                         "followed by its time base")
        else:
            self._reject("lone", candidate, "a lone sample after a stale period, not followed by "
                         "its time base")

    def _start_time_base(self, stamp_ns: int) -> None:
        """After a stale period whose samples stopped: take `stamp_ns` as the start of a new
        time base (a restarted plant counts from t0 again; a rig that came back has a gap).

        The last-stamp tracking and the observer restart; the adaptive vector P_hat is kept
        (it learnt the same rig; ~/reset_adaptation clears it) and the output restarts from the
        delta_l = 0 the watchdog commanded.
        """
        self._resync = False
        self._last_answered_ns = -1
        self._armed = False
        self._waiting = None
        self.controller.observer.reset()
        self.controller.last_command = 0.0
        self.get_logger().info(f"measurements back at t = {time_from_nanoseconds(stamp_ns)} s: "
                               "resuming on their time base")

    # watchdog and services ----------------------------------------------------------------
    def _on_watchdog(self) -> None:
        if not self._armed or self.stale:
            return
        silence = time.monotonic() - self._last_answer_wall
        if silence >= self.watchdog_timeout - WATCHDOG_MARGIN * self._watchdog_check_period:
            self.stale = True
            self._resync = True
            self._candidate_ns = None
            self.watchdog_trips += 1
            self._stale_timer.reset()
            self.get_logger().warn(
                f"no measurement answered for {silence * 1e3:.1f} ms (watchdog_timeout "
                f"{self.watchdog_timeout * 1e3:.1f} ms): commanding delta_l = 0 until measurements "
                f"return ({self.watchdog_trips} trips)", throttle_duration_sec=2.0)
            self._on_stale_tick()

    def _on_stale_tick(self) -> None:
        """Stale: command delta_l = 0 once per control period, stamped with the last answered
        measurement's stamp (the node's clock before any): a driver applies the newest command
        whatever its stamp, while a lockstep plant, waiting for the answer to a newer sample,
        can never take a stale zero for that answer."""
        if not self.stale:
            self._stale_timer.cancel()
            return
        stamp_ns = (self._last_answered_ns if self._last_answered_ns >= 0
                    else self.get_clock().now().nanoseconds)
        self._command_publisher.publish(self._command_layout.encode(stamp_ns, (0.0,)))
        self.commands_published += 1
        nan = math.nan
        self._publish_signals(stamp_ns, (nan,) * 10 + (nan, 0.0, nan),
                              tuple(self.controller.adaptive_vector))

    def _on_enable_output(self, request: SetBool.Request, response: SetBool.Response):
        self.output_enabled = bool(request.data)
        if not self.output_enabled:
            self.controller.last_command = 0.0
        response.success = True
        response.message = ("output enabled: the law's command is sent" if self.output_enabled else
                            "output disabled: delta_l = 0 is sent, the adaptation is frozen")
        self.get_logger().info(response.message)
        return response

    def _on_reset_adaptation(self, request: Trigger.Request, response: Trigger.Response):
        self.controller.adaptive_vector = [0.0] * self.controller.partition.size
        response.success = True
        response.message = f"adaptive vector P_hat reset to 0 ({self.controller.partition.size} rules)"
        self.get_logger().info(response.message)
        return response

    def _answer(self, stamp_ns: int, phi: float, phi_dot: float | None) -> None:
        """Run one step of the law and publish the command and the internal signals.

        With the output disabled the law still runs (its observer follows the rig) but its
        adaptation is undone, and delta_l = 0 is sent."""
        if self._pending_config is not None:
            self.controller.configure(self._pending_config)
            self._pending_config = None
            if len(self._state_layout.names) != len(SIGNALS) + self.controller.partition.size:
                self._set_signal_names()
        phi_d, phi_dot_d, phi_ddot_d = self._window.sample(stamp_ns)
        controller = self.controller
        frozen = None if self.output_enabled else list(controller.adaptive_vector)
        out = controller.step(time_from_nanoseconds(stamp_ns), phi, phi_dot,
                              phi_d, phi_dot_d, phi_ddot_d)
        delta_l = out.delta_l
        if frozen is not None:
            controller.adaptive_vector[:] = frozen
            controller.last_command = delta_l = 0.0
        # armed once the samples progress: not while a plant re-sends its first one to start
        self._armed = self._armed or self._last_answered_ns >= 0
        self._last_answered_ns = stamp_ns
        self._last_answer_wall = time.monotonic()
        if self.stale:
            self.stale = False
            self._resync = False
            self._stale_timer.cancel()
        if not out.accepted:  # the law held its last command (e.g. an overflow on the way)
            self._reject("law", stamp_ns, "the control law could not use it; holding the last command")
        self._command_bytes = self._command_layout.encode(stamp_ns, (delta_l,))
        self._command_publisher.publish(self._command_bytes)
        self.commands_published += 1
        raw = getattr(out, "delta_l_raw", -out.u)
        if not math.isfinite(raw):
            raw = -out.u
        self._publish_signals(stamp_ns, (
            phi_d, phi_dot_d, phi_ddot_d, out.error, out.error_rate, out.s, out.p_hat, out.gain,
            out.u_hat, out.u, raw, delta_l, out.f_hat), controller.adaptive_vector)

    def _publish_signals(self, stamp_ns: int, law: tuple[float, ...], adaptive_vector) -> None:
        """Publish controller_state: the law's 13 signals, the counters, then P_hat."""
        rejected = self.rejected
        self._state_publisher.publish(self._state_layout.encode(stamp_ns, (
            *law, float(self.rejected_measurements), *(float(rejected[k]) for k in REJECTION_KINDS),
            float(self.stale), float(self.watchdog_trips), float(self.output_enabled),
            *adaptive_vector)))
        self.states_published += 1


    def close(self) -> None:
        """At shutdown (SIGINT / SIGTERM): the last command this node sends is delta_l = 0."""
        if self._armed:
            stamp_ns = self.get_clock().now().nanoseconds
            self._command_publisher.publish(self._command_layout.encode(stamp_ns, (0.0,)))
            self.commands_published += 1
        self.get_logger().info(
            f"{self.rejected_measurements} measurements rejected ({self.rejected}), "
            f"{self.watchdog_trips} watchdog trips; published {self.commands_published} commands and "
            f"{self.states_published} controller_state; sent delta_l = 0 last")


def main(args: list[str] | None = None) -> int:
    return run_node(AfsmcControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
