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
"""

from __future__ import annotations

import math
import time

from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from afsmc_common import contract
from afsmc_common.codec import ClockLayout, encode_window, header_stamp_ns
from afsmc_common.health import Health, Level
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
from afsmc_common.stamps import LATEST_STAMP_NS, time_from_nanoseconds, whole_nanoseconds

from .clock_supervisor import ClockSupervisor, ClockVerdict
from .node_parameters import (
    BOUNDS,
    LIVE_PARAMETERS,
    MAX_WINDOW_POINTS,
    PARAMETERS,
    TIME_SOURCES,
    reference_options,
)
from .reference import (
    OrbitReference,
    ReferenceBounds,
    ReferenceOutOfBounds,
    reference_from_spec,
)
from .upo_reference import SwitchingReference

NODE_NAME = "orbit_reference"

#: how much of a switch's blend is checked before it is taken [s], beside the first window
SWITCH_CHECK_SPAN = 5.0
#: the most samples of a blend that are checked (beyond the first window, evenly spread)
SWITCH_CHECK_POINTS = 10_000
#: wall time between two warnings of one kind [s]
WARN_PERIOD = 5.0

def checked_samples(reference: OrbitReference, indices: range, sample_ns: int,
                    bounds: ReferenceBounds = BOUNDS) -> dict[int, tuple[float, float, float]]:
    """Return {i: (phi_d, phi_dot_d, phi_ddot_d) at t = i * sample_ns} for i in `indices`, each
    sampled as a window samples it; ReferenceOutOfBounds at the first beyond `bounds`."""
    samples = {}
    for index in indices:
        t = time_from_nanoseconds(index * sample_ns)
        values = tuple(reference.sample(t))
        bounds.check(values, t)
        samples[index] = values
    return samples


class WindowTiming:
    """The window grid: sample_period and window length in whole nanoseconds, validated."""

    def __init__(self, window: float, publish_period: float, sample_period: float) -> None:
        check_finite({"window": window, "publish_period": publish_period,
                      "sample_period": sample_period})
        for name, value in (("window", window), ("publish_period", publish_period),
                            ("sample_period", sample_period)):
            if value <= 0.0:
                raise ValueError(f"{name} must be > 0 s, got {value}")
        self.sample_ns = whole_nanoseconds("sample_period", sample_period)
        window_ns = whole_nanoseconds("window", window)
        if window_ns % self.sample_ns:
            raise ValueError(f"window ({window} s) must be a whole multiple of sample_period "
                             f"({sample_period} s)")
        self.samples = window_ns // self.sample_ns  # M: points j = 0..M
        if self.samples + 1 > MAX_WINDOW_POINTS:
            raise ValueError(f"a window of {window} s every {sample_period} s has {self.samples + 1} "
                             f"points; at most {MAX_WINDOW_POINTS}")
        self.window_ns = window_ns
        self.publish_ns = whole_nanoseconds("publish_period", publish_period)
        self.offsets_ns = [j * self.sample_ns for j in range(self.samples + 1)]


class OrbitReferenceNode(ManagedNode):
    """Streams reference windows ahead of the ROS clock (see the module docstring).

    A lifecycle node (afsmc_common.managed): configure builds and checks the reference from
    the parameters, activate starts the stream, deactivate stops it, cleanup drops it."""

    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        use_sim_time_by_default(self)
        values = self._values = declare_parameters(self, PARAMETERS)
        check_finite(values)
        self.reference: SwitchingReference | None = None  # built by configure
        self.streaming = False
        self.windows_published = 0
        self.windows_refused = 0    # windows not published: the reference left its bounds
        self.callback_errors = 0    # errors a callback met (counted, warned; the node goes on)
        self.malformed_clock = 0    # /clock messages that do not decode
        self._warned: dict[str, tuple[float, int]] = {}  # kind -> (steady time, count) of its warning
        self._publisher = self.create_lifecycle_publisher(JointTrajectory, contract.REFERENCE_WINDOWS.name,
                                                          REFERENCE_QOS)
        self._sim_time = self.get_parameter("use_sim_time").value
        self._now_ns: int | None = None  # the newest time taken ([ns], /clock or system)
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
            self.create_subscription(
                Clock, contract.CLOCK_TOPIC.name, self._on_clock, CLOCK_QOS, raw=True)
        else:
            timing = WindowTiming(values["window"], values["publish_period"], values["sample_period"])
            self.timing = timing
            self._timer = self.create_timer(time_from_nanoseconds(self._check_period_ns()),
                                            self._on_timer)
            self._timer.cancel()

    # lifecycle ----------------------------------------------------------------------------
    def configure_core(self) -> None:
        """Build the reference from the parameters and check it against the bounds."""
        values = {**self._values, **{name: self.get_parameter(name).value
                                     for name in LIVE_PARAMETERS}}
        self.joint_name = values["joint_name"]
        self.wait_for_subscribers = values["wait_for_subscribers"]
        self.timing = WindowTiming(values["window"], values["publish_period"], values["sample_period"])
        self._latest_ns = LATEST_STAMP_NS - self.timing.window_ns  # the latest window start
        kind = values["reference_type"]
        spec = {"type": kind, **reference_options(kind, values)}
        base = reference_from_spec(spec)
        if base is None:
            raise ValueError("reference_type none streams nothing; name a reference")
        if not values["transition"] > 0.0:
            raise ValueError(f"transition must be > 0 s, got {values['transition']}")
        # live switches are scheduled on this (one entry: exactly the base reference's samples)
        reference = SwitchingReference([{"at": 0.0, "reference": base}], values["transition"])
        self._cache: dict[int, tuple[float, float, float]] = self._check(reference, base, 0)
        self.clock_supervisor = ClockSupervisor(
            self._restart_after_ns(self.get_parameter("clock_restart_after").value),
            tolerance_ns=self.timing.sample_ns, latest_ns=self._latest_ns)
        self.reference = reference
        #: the reference and parameters before the last switch (what a failing window goes back to)
        self._previous: tuple[SwitchingReference, dict] | None = None
        self._reverting = False
        self._last_start_ns: int | None = None
        self._middle_ns = 0
        self.get_logger().info(
            f"streaming {self.reference!r} on {self._publisher.topic_name}: windows of "
            f"{self.timing.samples + 1} points every {self.timing.sample_ns} ns, "
            + ("the joint_states stamps' time" if self.time_source == "joint_states"
               else f"{'sim' if self._sim_time else 'system'} time"))

    def activate_core(self) -> None:
        self.streaming = True
        self._last_start_ns = None  # the first window goes out at the next time taken
        if self._timer is not None:
            self._timer.reset()
            self._on_timer()

    def deactivate_core(self) -> None:
        self.streaming = False
        if self._timer is not None:
            self._timer.cancel()

    def release_core(self) -> None:
        self.streaming = False
        self.reference = None

    def health(self) -> Health:
        """Windows published and refused, the clock's verdicts, callback errors."""
        if self.reference is None:
            if self.configure_error:
                return Health(Level.ERROR, f"configure failed: {self.configure_error}")
            return Health(Level.OK, "unconfigured: no reference built")
        counts = self.clock_supervisor.counts
        values: dict[str, float | int | str] = {
            "windows_published": self.windows_published, "windows_refused": self.windows_refused,
            "callback_errors": self.callback_errors, "malformed_clock": self.malformed_clock,
            **{f"clock_{verdict.name.lower()}": counts[verdict] for verdict in ClockVerdict}}
        if not self.streaming:
            return Health(Level.OK, "inactive: streaming no window", values)
        if self.windows_refused:
            return Health(Level.WARN, f"{self.windows_refused} windows refused (out of bounds)", values)
        return Health(Level.OK, f"streaming {self.reference!r}", values)

    @staticmethod
    def _restart_after_ns(seconds: float) -> int:
        if not (math.isfinite(seconds) and seconds > 0.0):
            raise ValueError(f"clock_restart_after must be > 0 s, got {seconds}")
        return max(round(seconds * 1e9), 1)

    def _check(self, streamed: OrbitReference, new: OrbitReference, at_ns: int,
               transition: float = 0.0) -> dict[int, tuple[float, float, float]]:
        """Check what `streamed` (the schedule with `new` taken at `at_ns`) streams against
        BOUNDS (ReferenceOutOfBounds else): from the switch on (see `_checked_from`), and from
        each later entry of a schedule `new` is (its first 20); return the first window's
        samples."""
        window = self._checked_from(streamed, at_ns, transition)
        if isinstance(new, SwitchingReference):
            later = [t for t in new.times if round(t * 1e9) > at_ns][:20]
            for entry_s in later:
                self._checked_from(streamed, self.window_start(min(round(entry_s * 1e9), self._latest_ns)),
                                   SWITCH_CHECK_SPAN)
        return window

    def _checked_from(self, reference: OrbitReference, at_ns: int,
                      transition: float = 0.0) -> dict[int, tuple[float, float, float]]:
        """Check `reference` from `at_ns` on against BOUNDS (ReferenceOutOfBounds else): the
        window that starts there, every sample, and the rest of a blend of `transition` s (up to
        SWITCH_CHECK_SPAN s, at most SWITCH_CHECK_POINTS samples of it); return the first
        window's samples (what the next window streams)."""
        sample_ns = self.timing.sample_ns
        first = at_ns // sample_ns
        window = checked_samples(reference, range(first, first + self.timing.samples + 1), sample_ns)
        span = round(min(transition, SWITCH_CHECK_SPAN) * 1e9) // sample_ns
        if span > 0:
            stride = max(span // SWITCH_CHECK_POINTS, 1)
            end = first + self.timing.samples + span
            checked_samples(reference, range(first + self.timing.samples, end + 1, stride), sample_ns)
        return window

    def _check_period_ns(self) -> int:
        """How often system time is checked: the publish period, or a quarter window when the
        middle of a window comes before the next periodic one (publish_period > window / 2)."""
        timing = self.timing
        if 2 * timing.publish_ns > timing.window_ns:
            return max(min(timing.publish_ns, timing.window_ns // 4), timing.sample_ns)
        return timing.publish_ns

    def due(self, now_ns: int) -> bool:
        """True when a new window is due at `now_ns`: none yet (once wait_for_subscribers
        subscriptions are there), the time went back (a restart the clock supervisor took),
        a publish period has passed, or the middle of the last window is reached."""
        last = self._last_start_ns
        if last is None:
            return self._publisher.get_subscription_count() >= self.wait_for_subscribers
        if now_ns < last:
            return True
        return now_ns - last >= self.timing.publish_ns or now_ns >= self._middle_ns

    def _on_set_parameters(self, parameters) -> SetParametersResult:
        """A change of the reference parameters switches live: the new reference takes over
        from the start of the current sample, blended over `transition` s (see
        SwitchingReference), and a window of it goes out at once. A reference that cannot be
        built or leaves BOUNDS over its blend and first window is refused with the reason."""
        if self._reverting or self.reference is None:  # unconfigured: configure takes them
            return SetParametersResult(successful=True)
        try:
            restart = next((p.value for p in parameters if p.name == "clock_restart_after"), None)
            restart_ns = self._restart_after_ns(restart) if restart is not None else None
        except (TypeError, ValueError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        current = {name: self.get_parameter(name).value for name in LIVE_PARAMETERS}
        changes = {p.name: p.value for p in parameters
                   if p.name in LIVE_PARAMETERS and p.value != current[p.name]}
        if not changes:
            if restart_ns is not None:
                self.clock_supervisor.restart_after_ns = restart_ns
            return SetParametersResult(successful=True)
        values = current | changes
        try:
            transition = float(values["transition"])
            if not (math.isfinite(transition) and transition > 0.0):
                raise ValueError(f"transition must be > 0 s, got {values['transition']}")
            if set(changes) == {"transition"}:
                self.reference.default_transition = transition
                if restart_ns is not None:
                    self.clock_supervisor.restart_after_ns = restart_ns
                return SetParametersResult(successful=True)
            kind = values["reference_type"]
            new = reference_from_spec({"type": kind, **reference_options(kind, values)})
            if new is None:
                raise ValueError("reference_type none streams nothing; name a reference")
            now_ns = self._now_ns if self._now_ns is not None else self.get_clock().now().nanoseconds
            at_ns = self.window_start(min(max(now_ns, 0), self._latest_ns))
            candidate = self.reference.switched(time_from_nanoseconds(at_ns), new, transition)
            window = self._check(candidate, new, at_ns, transition)
        except Exception as error:  # noqa: BLE001 - any failure to build or check it is a refusal
            return SetParametersResult(successful=False, reason=f"cannot switch to {changes}: "
                                                                f"{' '.join(str(error).split())}")
        if restart_ns is not None:
            self.clock_supervisor.restart_after_ns = restart_ns
        self._previous = (self.reference, current)
        self.reference = candidate
        first = at_ns // self.timing.sample_ns
        for index in [i for i in self._cache if i >= first]:
            del self._cache[index]  # samples from the switch on are the new reference's
        self._cache.update(window)
        self.get_logger().info(f"switching to {new!r} at t = {time_from_nanoseconds(at_ns)} s "
                               f"over {transition:g} s")
        if self._last_start_ns is not None:
            self._last_start_ns = None  # due at once: the next window carries the switch
            self._guarded(lambda: self.publish_window(now_ns))
        return SetParametersResult(successful=True)

    def _on_clock(self, data: bytes) -> None:
        if not self.streaming:
            return
        self._guarded(lambda: self._take_clock(data))

    def _on_measurement(self, data: bytes) -> None:
        """time_source joint_states: a measurement's header stamp is the time taken."""
        if not self.streaming:
            return
        try:
            now_ns = header_stamp_ns(data)
        except ValueError:
            self.malformed_clock += 1
            self._warn("malformed", f"ignoring a joint_states message of {len(data)} bytes "
                                    "without a stamp")
            return
        self._guarded(lambda: self._advance(now_ns))

    def _take_clock(self, data: bytes) -> None:
        now_ns = ClockLayout.decode(data)
        if now_ns is None:
            self.malformed_clock += 1
            self._warn("malformed", f"ignoring a /clock message of {len(data)} bytes that is no Clock")
            return
        self._advance(now_ns)

    def _on_timer(self) -> None:
        self._guarded(lambda: self._advance(self.get_clock().now().nanoseconds))

    def _advance(self, now_ns: int) -> None:
        """Take the time `now_ns` through the clock supervisor; publish a window when one is due."""
        verdict = self.clock_supervisor.take(now_ns, time.monotonic_ns())
        if verdict is ClockVerdict.RESTART:
            self.get_logger().info(
                f"the clock went back to t = {time_from_nanoseconds(now_ns)} s and nothing newer came "
                f"for {self.clock_supervisor.restart_after_ns / 1e9:g} s: a restart, streaming from there")
        elif verdict is ClockVerdict.BACKWARDS:
            newest = time_from_nanoseconds(self.clock_supervisor.newest_ns)
            self._warn("backwards", f"ignoring /clock t = {time_from_nanoseconds(now_ns)} s, behind "
                       f"the newest t = {newest} s (a foreign clock?): the windows do not go back")
        elif verdict is ClockVerdict.OUT_OF_RANGE:
            self._warn("out_of_range", f"ignoring /clock t = {time_from_nanoseconds(now_ns)} s: "
                       "no window from there can be stamped")
        if not verdict.taken:
            return
        self._now_ns = now_ns
        if self.due(now_ns):
            self.publish_window(now_ns)

    def _guarded(self, callback) -> None:
        """Run a callback's work; an error it meets is counted and warned, never the node's end."""
        try:
            callback()
        except Exception as error:  # noqa: BLE001 - the stream outlives any one bad message
            self.callback_errors += 1
            self._warn("error", f"{type(error).__name__}: {' '.join(str(error).split())}")

    def _warn(self, kind: str, text: str) -> None:
        """Warn of `kind` at once, then at most every WARN_PERIOD s, with the count so far."""
        now = time.monotonic()
        last, count = self._warned.get(kind, (-math.inf, 0))
        count += 1
        if now - last >= WARN_PERIOD:
            self.get_logger().warning(f"{text} ({count} so far)" if count > 1 else text)
            self._warned[kind] = (now, count)
        else:
            self._warned[kind] = (last, count)

    def window_start(self, now_ns: int) -> int:
        """Return t_s = now rounded down to a multiple of sample_period [ns]."""
        return now_ns - now_ns % self.timing.sample_ns

    def window_samples(self, start_ns: int) -> tuple[list[float], list[float], list[float]]:
        """Return phi_d, phi_dot_d, phi_ddot_d at t_s + j * sample_period, j = 0..M
        (ReferenceOutOfBounds if one leaves BOUNDS)."""
        sample_ns = self.timing.sample_ns
        first = start_ns // sample_ns
        cache = self._cache
        sample = self.reference.sample
        phi, phi_dot, phi_ddot = [], [], []
        for index in range(first, first + self.timing.samples + 1):
            values = cache.get(index)
            if values is None:
                t = time_from_nanoseconds(index * sample_ns)
                values = tuple(sample(t))
                BOUNDS.check(values, t)
                cache[index] = values
            phi.append(values[0])
            phi_dot.append(values[1])
            phi_ddot.append(values[2])
        for index in [i for i in cache if i < first]:
            del cache[index]
        return phi, phi_dot, phi_ddot

    def publish_window(self, now_ns: int) -> None:
        """Publish the window that starts at `now_ns` rounded down to the sample grid; one that
        leaves BOUNDS is not published (see `_fall_back`)."""
        start_ns = self.window_start(max(now_ns, 0))
        if start_ns == self._last_start_ns:
            return
        try:
            phi, phi_dot, phi_ddot = self.window_samples(start_ns)
        except ReferenceOutOfBounds as error:
            if not self._fall_back(start_ns, error):
                return
            phi, phi_dot, phi_ddot = self.window_samples(start_ns)
        self._publisher.publish(encode_window(start_ns, self.joint_name, self.timing.offsets_ns,
                                              phi, phi_dot, phi_ddot))
        self._last_start_ns = start_ns
        self._middle_ns = start_ns + self.timing.window_ns // 2
        self.windows_published += 1

    def _fall_back(self, start_ns: int, error: ReferenceOutOfBounds) -> bool:
        """The window from `start_ns` leaves BOUNDS: go back to the reference (and parameters)
        before the last switch and return True, or, with none, count it and return False."""
        if self._previous is None:
            self.windows_refused += 1
            self._warn("bounds", f"no window from t = {time_from_nanoseconds(start_ns)} s: {error}")
            return False
        reference, values = self._previous
        self._previous = None
        self.reference = reference
        self._cache.clear()
        self._reverting = True
        try:
            self.set_parameters([Parameter(name, value=value) for name, value in values.items()])
        finally:
            self._reverting = False
        self.get_logger().warning(f"the window from t = {time_from_nanoseconds(start_ns)} s left the "
                                  f"bounds ({error}): back to {reference!r}, parameters {values}")
        return True

    def close(self) -> None:
        if self.reference is None:
            self.get_logger().info(f"{self.lifecycle_state}: {self.windows_published} windows published")
            return
        counts = self.clock_supervisor.counts
        self.get_logger().info(
            f"{self.windows_published} windows published, {self.windows_refused} refused (out of "
            f"bounds); /clock: {counts[ClockVerdict.FORWARD]} taken, {counts[ClockVerdict.RESTART]} "
            f"restarts, {counts[ClockVerdict.BACKWARDS]} backwards, {counts[ClockVerdict.LATE]} late, "
            f"{counts[ClockVerdict.OUT_OF_RANGE]} out of range, {self.malformed_clock} malformed "
            f"ignored; {self.callback_errors} callback errors")


def main(args: list[str] | None = None) -> int:
    return run_node(OrbitReferenceNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
