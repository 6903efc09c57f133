"""`orbit_reference`: streams any OrbitReference as trajectory_msgs/JointTrajectory windows.

Topic (relative, in the node's namespace, /pendulum by default):

* ``reference`` (trajectory_msgs/JointTrajectory; reliable, transient_local, depth 1 so that a
  late-joining controller gets the latest window): joint_names [joint_name], header.stamp =
  the window start t_s, the current ROS time rounded down to a multiple of sample_period;
  points j = 0..M (M = window / sample_period) with time_from_start = j * sample_period (exact
  nanoseconds) and positions [phi_d] rad, velocities [phi_dot_d] rad/s, accelerations
  [phi_ddot_d] rad/s^2 = reference.sample(time_from_nanoseconds(t_s + j * sample_period)),
  exactly the values the offline loop samples.

Lifecycle (afsmc_common.managed): configure builds and checks the reference, activate starts
the stream (the first window at the next time taken), deactivate stops it, cleanup drops it;
`autostart` (default true) runs configure and activate at start.

Timing: with time_source joint_states the node takes its time from the header stamps of the
measurements on ``joint_states`` (the rig's own time base: no /clock needed); otherwise it
runs on the ROS clock (use_sim_time is true unless given otherwise). With sim
time it is driven by /clock itself: on every /clock message (t = 0 is a valid sim time) it
publishes a window when one is due: the first one, one publish_period of ROS time after the
last, as soon as the clock passes the middle of the last window, or at once when the clock
restarted. No rcl timer runs on sim time, so the stream keeps up however fast the lockstep
clock runs. With system time a wall timer checks the same rule every publish_period (every
quarter window when publish_period > window / 2).

The windows never go back on a foreign clock (`upo_planner.clock_supervisor`): a /clock behind
the newest time taken is not taken, and counted (backwards by more than one sample period:
warned, at most every 5 s), while the forward stream goes on; negative times and times too
late for a window's stamps are counted and dropped the same way. A clock that went back is a
restart (a plant restarted from t0, a new run: taken, streaming from there) once no message was
taken for `clock_restart_after` s of wall time, i.e. once the old stream has stopped; that
setting must exceed the longest gap of the plant's /clock (its clock_period, its
lockstep_timeout). The counts are in the log line the node ends with.

Bounds: amplitude, frequency and the window settings have ranges (ROS refuses a value outside
them with the range), and every reference is checked before it streams, at start-up and on a
live switch, against ReferenceBounds (|phi_d| <= 20 rad, |phi_dot_d| <= 200 rad/s,
|phi_ddot_d| <= 1e4 rad/s^2; finite) over the switch's blend and the first window after it: a
reference that leaves them is refused with the value, time and bound. A window that still leaves
them (a schedule that goes wrong later) is not published: the node goes back to the reference
before the last switch (and its parameters), or, with none, publishes nothing until the clock
reaches a time it can stream; it warns. Nothing a callback meets ends the node: an error is
counted and warned, and the stream goes on with the last good settings.

The reference is built by `reference_from_spec({type: reference_type, ...})`, so any type in
REFERENCE_TYPES streams the same way: REFERENCE_OPTIONS names the parameters each type takes
(generic_orbit: amplitude, frequency; upo: catalog, orbit), and the string parameter `options`
(a YAML mapping) gives any type its options, e.g. a switching schedule.
Live switching: setting reference_type, amplitude, frequency, catalog, orbit or options while the
node runs (`ros2 param set /pendulum/orbit_reference orbit P2a`) switches to the new reference
from the current sample on, blended over `transition` s so that phi_d, phi_dot_d and phi_ddot_d
stay continuous (upo_reference.SwitchingReference); generic -> P1 -> P2 in one run is two sets.
Samples are cached by absolute sample index, so consecutive overlapping windows evaluate each
time once, and a window is packed into CDR bytes in one call (see afsmc_common.codec).

The stream itself (which window is due, its start, the sample cache, switches and the fallback)
is `upo_planner.window_stream.WindowStream` (ROS-free); this node declares the parameters,
builds the stream and wires the time source and the publisher to it. At exit it emits the
`exit` status event with the stream's counters (docs/architecture.md) and logs them.
"""

from __future__ import annotations

from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from afsmc_common import contract, status
from afsmc_common.codec import ClockLayout, header_stamp_ns
from afsmc_common.health import Health
from afsmc_common.managed import ManagedNode
from afsmc_common.parameters import check_finite
from afsmc_common.runtime import (
    CLOCK_QOS,
    MEASUREMENT_QOS,
    REFERENCE_QOS,
    declare_parameters,
    run_node,
    use_sim_time_by_default,
)
from afsmc_common.stamps import time_from_nanoseconds

from .node_parameters import LIVE_PARAMETERS, PARAMETERS, TIME_SOURCES
from .window_stream import WindowStream, WindowTiming, restart_after_ns

NODE_NAME = "orbit_reference"


class OrbitReferenceNode(ManagedNode):
    """Streams reference windows ahead of the ROS clock (see the module docstring).

    A lifecycle node (afsmc_common.managed): configure builds and checks the stream from the
    parameters, activate starts it, deactivate stops it, cleanup drops it."""

    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        use_sim_time_by_default(self)
        values = self._values = declare_parameters(self, PARAMETERS)
        check_finite(values)
        self.stream: WindowStream | None = None  # built by configure
        self.streaming = False
        self._reverting = False  # setting the parameters back after a fallback
        self._publisher = self.create_lifecycle_publisher(JointTrajectory, contract.REFERENCE_WINDOWS.name,
                                                          REFERENCE_QOS)
        self._sim_time = self.get_parameter("use_sim_time").value
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._timer = None
        self.time_source = values["time_source"]
        if self.time_source not in TIME_SOURCES:
            raise ValueError(f"time_source must be one of {list(TIME_SOURCES)}, "
                             f"got {self.time_source!r}")
        if self.time_source == "joint_states":
            # the rig's time from the measurements' stamps (no /clock on the domain): the same
            # stamps the controller runs its law at
            self.create_subscription(JointState, contract.JOINT_STATES.name, self._on_measurement,
                                     MEASUREMENT_QOS, raw=True)
        elif self._sim_time:
            # sim time: every /clock message is a chance to publish (no rcl timer on sim time,
            # which can stall when the clock runs many times faster than the wall)
            self.create_subscription(Clock, contract.CLOCK_TOPIC.name, self._on_clock, CLOCK_QOS,
                                     raw=True)
        else:
            timing = WindowTiming(values["window"], values["publish_period"], values["sample_period"])
            self._timer = self.create_timer(time_from_nanoseconds(timing.check_period_ns()),
                                            self._on_timer)
            self._timer.cancel()

    @property
    def reference(self):
        """The (switching) reference streamed, None unconfigured."""
        return self.stream.reference if self.stream is not None else None

    def _live_values(self) -> dict:
        return {name: self.get_parameter(name).value for name in LIVE_PARAMETERS}

    # lifecycle ----------------------------------------------------------------------------
    def configure_core(self) -> None:
        """Build the stream from the parameters and check its reference against the bounds."""
        values = {**self._values, **self._live_values()}
        self.wait_for_subscribers = values["wait_for_subscribers"]
        logger = self.get_logger()
        self.stream = stream = WindowStream(values, info=logger.info, warn=logger.warning)
        timing = stream.timing
        logger.info(
            f"streaming {stream.reference!r} on {self._publisher.topic_name}: windows of "
            f"{timing.samples + 1} points every {timing.sample_ns} ns, "
            + ("the joint_states stamps' time" if self.time_source == "joint_states"
               else f"{'sim' if self._sim_time else 'system'} time"))

    def activate_core(self) -> None:
        self.streaming = True
        self.stream.restart()  # the first window goes out at the next time taken
        if self._timer is not None:
            self._timer.reset()
            self._on_timer()

    def deactivate_core(self) -> None:
        self.streaming = False
        if self._timer is not None:
            self._timer.cancel()

    def release_core(self) -> None:
        self.streaming = False
        self.stream = None

    def health(self) -> Health:
        """The stream's figures (WindowStream.health)."""
        if self.stream is None:
            return self.unconfigured_health("reference")
        return self.stream.health(self.streaming)

    def _on_set_parameters(self, parameters) -> SetParametersResult:
        """A change of the reference parameters switches live (WindowStream.switch): from the
        start of the current sample, blended over `transition` s, a window of it out at once;
        refused with the reason when it cannot be built or leaves the bounds."""
        if self._reverting or self.stream is None:  # unconfigured: configure takes them
            return SetParametersResult(successful=True)
        current = self._live_values()
        changes = {p.name: p.value for p in parameters
                   if p.name in LIVE_PARAMETERS and p.value != current[p.name]}
        try:
            restart = next((p.value for p in parameters if p.name == "clock_restart_after"), None)
            restart_ns = restart_after_ns(restart) if restart is not None else None
            window = (self.stream.switch(current, changes, self.get_clock().now().nanoseconds)
                      if changes else None)
        except (TypeError, ValueError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        if restart_ns is not None:
            self.stream.clock_supervisor.restart_after_ns = restart_ns
        self._publish(window)
        return SetParametersResult(successful=True)

    # time sources -------------------------------------------------------------------------
    def _on_clock(self, data: bytes) -> None:
        if not self.streaming:
            return
        now_ns = ClockLayout.decode(data)
        if now_ns is None:
            self.stream.malformed(f"ignoring a /clock message of {len(data)} bytes that is no Clock")
            return
        self._take(now_ns)

    def _on_measurement(self, data: bytes) -> None:
        """time_source joint_states: a measurement's header stamp is the time taken."""
        if not self.streaming:
            return
        try:
            now_ns = header_stamp_ns(data)
        except ValueError:
            self.stream.malformed(f"ignoring a joint_states message of {len(data)} bytes without a stamp")
            return
        self._take(now_ns)

    def _on_timer(self) -> None:
        self._take(self.get_clock().now().nanoseconds)

    def _take(self, now_ns: int) -> None:
        self._publish(self.stream.guarded(lambda: self.stream.take(now_ns, self._listening)))

    def _listening(self) -> bool:
        return self._publisher.get_subscription_count() >= self.wait_for_subscribers

    def _publish(self, window: bytes | None) -> None:
        """Publish a window; after a fallback, set the parameters back to the reference's."""
        if window is not None:
            self._publisher.publish(window)
        reverted, self.stream.reverted = self.stream.reverted, None
        if reverted is not None:
            self._reverting = True
            try:
                self.set_parameters([Parameter(name, value=value) for name, value in reverted.items()])
            finally:
                self._reverting = False

    def close(self) -> None:
        """At exit: the stream's counters as the `exit` status event and one log line."""
        if self.stream is None:
            status.emit("exit", state=self.lifecycle_state, windows_published=0)
            self.get_logger().info(f"{self.lifecycle_state}: no reference built")
            return
        status.emit("exit", **self.stream.counters())
        self.get_logger().info(self.stream.summary())


def main(args: list[str] | None = None) -> int:
    return run_node(OrbitReferenceNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
