"""`afsmc_controller`: the AFSMC law of `afsmc_controller.law` as an event-driven ROS 2 node.

One command per measurement. Topics (relative, in the node's namespace, /pendulum by default):

* subscribes ``joint_states`` (sensor_msgs/JointState): position [phi] rad, velocity [phi_dot]
  rad/s of the joint `joint_name` (first entry when the message names no joint); with no
  velocity at all (an angle-only sensor) the law's observer estimates phi_dot;
  header.stamp = the sample time t_k.
* subscribes ``reference`` (trajectory_msgs/JointTrajectory windows, transient_local): the
  reference at t_k is taken from the latest window that covers it. On a window sample
  (t_k is exactly a point's time in ns) the sample's values are used unchanged, so a lockstep
  run over ROS sees the offline loop's numbers bit for bit; between samples phi_d is the cubic
  Hermite interpolant of (phi_d, phi_dot_d) and phi_dot_d, phi_ddot_d are linear.
* publishes ``command`` (sensor_msgs/JointState): name [actuator_name], position [delta_l] m
  (delta_l = -u), header.stamp = the stamp of the measurement it answers.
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
  delta_l                 m          the command sent (no limits yet: equal to delta_l_raw)
  f_hat                   rad/s^2    nominal drift f_hat(phi, phi_dot, t)
  rejected_measurements   count      measurements skipped so far (NaN/inf, malformed)
  P_hat_0 .. P_hat_{N-1}  rad/s^2    adaptive vector after this step's update
  ======================  =========  ==================================================

Rules: a measurement whose stamp is not newer than the last one answered gets no second
adaptation step (the same stamp again: the cached command is re-sent, so a plant that missed
it can still go on; an older stamp: ignored). Until a window covers the stamp the node
publishes nothing and warns (throttled); it answers the newest waiting measurement as soon as
such a window arrives. A NaN/inf or malformed measurement is skipped and counted, with a
throttled warning. The gains (AfsmcConfig fields) change live: a change is validated by
building a new AfsmcConfig (refused with its ValueError text) and applied with
`AfsmcController.configure` before the next step. The nominal model is fixed at start.
"""

from __future__ import annotations

import math
from dataclasses import fields

from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from pendulum_sim.joint_state_cdr import JointStateLayout
from pendulum_sim.model import PendulumParameters
from pendulum_sim.plant import time_from_nanoseconds
from pendulum_sim.ros_interface import (
    DEFAULT_NAMESPACE,
    REFERENCE_QOS,
    STREAM_QOS,
    ParameterSpec,
    apply_realtime_priority,
    changed_values,
    check_finite,
    declare_parameters,
    group,
    realtime_priority_spec,
    run_node,
    stamp_to_ns,
    use_sim_time_by_default,
)
from upo_planner.trajectory_cdr import ReferenceWindow, WindowError, decode_window

from .law import AfsmcConfig, AfsmcController

NODE_NAME = "afsmc_controller"

SIGNALS = ("phi_ref", "phi_dot_ref", "phi_ddot_ref", "error", "error_rate", "s", "p_hat", "gain",
           "u_hat", "u", "delta_l_raw", "delta_l", "f_hat", "rejected_measurements")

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
    realtime_priority_spec(),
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
        self._pending_config: AfsmcConfig | None = None
        self.add_on_set_parameters_callback(self._on_set_parameters)
        apply_realtime_priority(self, values["realtime_priority"])

        self.rejected_measurements = 0
        self.stale_measurements = 0
        self.uncovered_measurements = 0
        self._last_answered_ns = -1
        self._waiting: tuple[int, float, float] | None = None
        self._window: ReferenceWindow | None = None
        self._window_bytes: bytes | None = None  # newest window, decoded when needed
        self._window_middle_ns = 0

        # the hot loop's messages as CDR bytes of a fixed layout (see joint_state_cdr)
        self._measurement_layout = JointStateLayout([self.joint_name], positions=1, velocities=1)
        self._command_layout = JointStateLayout([self.actuator_name], positions=1)
        self._command_bytes = b""
        self._set_signal_names()
        self._command_publisher = self.create_publisher(JointState, "command", STREAM_QOS)
        self._state_publisher = self.create_publisher(JointState, "controller_state", STREAM_QOS)
        self.create_subscription(JointTrajectory, "reference", self._on_reference, REFERENCE_QOS,
                                 raw=True)
        self.create_subscription(JointState, "joint_states", self._on_measurement_bytes, STREAM_QOS,
                                 raw=True)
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
        self._window = window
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
        return None

    # measurements -------------------------------------------------------------------------
    def _on_measurement_bytes(self, data: bytes) -> None:
        """Decode a measurement: the fixed layout at known offsets, any other through rclpy."""
        decoded = self._measurement_layout.decode(data)
        if decoded is None:
            try:
                msg = deserialize_message(data, JointState)
            except Exception as error:  # noqa: BLE001 - a malformed message must not stop the loop
                self._reject(-1, f"undecodable message ({error})")
                return
            self._on_measurement(msg)
            return
        stamp_ns, (phi,), (phi_dot,) = decoded
        if self._is_new(stamp_ns):
            self._on_state(stamp_ns, phi, phi_dot)

    def _is_new(self, stamp_ns: int) -> bool:
        """False for a stamp already answered (its command is re-sent) or older (ignored)."""
        if stamp_ns > self._last_answered_ns:
            return True
        if stamp_ns == self._last_answered_ns:
            self._command_publisher.publish(self._command_bytes)  # no second adaptation step
        else:
            self.stale_measurements += 1
        return False

    def _on_measurement(self, msg: JointState) -> None:
        """A measurement of any layout: find the joint by name (first entry if unnamed)."""
        stamp_ns = stamp_to_ns(msg.header.stamp)
        if not self._is_new(stamp_ns):
            return
        names = msg.name
        index = 0
        if len(names) and names[0] != self.joint_name:
            index = names.index(self.joint_name) if self.joint_name in names else -1
        position, velocity = msg.position, msg.velocity
        if index < 0 or len(position) <= index or 0 < len(velocity) <= index:
            self._reject(stamp_ns, f"no position (or a short velocity) of joint {self.joint_name!r} "
                                   f"(names {list(names)})")
            return
        # no velocity at all: an angle-only sensor, the law's observer estimates the rate
        self._on_state(stamp_ns, position[index], velocity[index] if len(velocity) else None)

    def _on_state(self, stamp_ns: int, phi: float, phi_dot: float | None) -> None:
        if not (math.isfinite(phi) and (phi_dot is None or math.isfinite(phi_dot))):
            self._reject(stamp_ns, f"non-finite state phi={phi}, phi_dot={phi_dot}")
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

    def _reject(self, stamp_ns: int, why: str) -> None:
        self.rejected_measurements += 1
        self.get_logger().warn(f"skipping the measurement at {stamp_ns} ns: {why} "
                               f"({self.rejected_measurements} skipped)", throttle_duration_sec=2.0)

    def _answer(self, stamp_ns: int, phi: float, phi_dot: float | None) -> None:
        """Run one step of the law and publish the command and the internal signals."""
        if self._pending_config is not None:
            self.controller.configure(self._pending_config)
            self._pending_config = None
            if len(self._state_layout.names) != len(SIGNALS) + self.controller.partition.size:
                self._set_signal_names()
        phi_d, phi_dot_d, phi_ddot_d = self._window.sample(stamp_ns)
        out = self.controller.step(time_from_nanoseconds(stamp_ns), phi, phi_dot,
                                   phi_d, phi_dot_d, phi_ddot_d)
        self._last_answered_ns = stamp_ns
        if not out.accepted:  # the law held its last command (e.g. an overflow on the way)
            self._reject(stamp_ns, "the control law could not use it; holding the last command")
        self._command_bytes = self._command_layout.encode(stamp_ns, (out.delta_l,))
        self._command_publisher.publish(self._command_bytes)
        raw = getattr(out, "delta_l_raw", -out.u)
        if not math.isfinite(raw):
            raw = -out.u
        self._state_publisher.publish(self._state_layout.encode(stamp_ns, (
            phi_d, phi_dot_d, phi_ddot_d, out.error, out.error_rate, out.s, out.p_hat, out.gain,
            out.u_hat, out.u, raw, out.delta_l, out.f_hat, float(self.rejected_measurements),
            *out.adaptive_vector)))


def main(args: list[str] | None = None) -> int:
    return run_node(AfsmcControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
