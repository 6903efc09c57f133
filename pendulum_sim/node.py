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
  counted late. The latency from publishing t_k to receiving its command is recorded and
  summarised at exit.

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

At exit (and on reaching the duration) the node logs one summary line that tools parse:
"<steps> steps to t = <t> s; <n> lockstep timeouts, <n> ignored and <n> rejected commands;
<rate> steps/s of wall time" (realtime adds "; command latency median <ms> ms, p99 <ms> ms,
<n> late periods (<share> %)"), then "; published <n> joint_states and <n> /clock, received
<n> commands".

`realtime_priority` > 0 puts every thread of the process under SCHED_FIFO (as a rig's driver
runs; it needs CAP_SYS_NICE), which is what keeps a 1 kHz realtime loop on time on a busy
machine.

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

import math
import statistics
import time
from dataclasses import replace

from rcl_interfaces.msg import SetParametersResult
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from afsmc_common import contract, status
from afsmc_common.codec import ClockLayout, JointStateLayout
from afsmc_common.health import Health, LatencyFigures, Level, late_share
from afsmc_common.managed import DeadlineCounter, ManagedNode, with_deadline
from afsmc_common.parameters import (
    check_finite,
    group,
)
from afsmc_common.runtime import (
    CLOCK_QOS,
    STREAM_QOS,
    apply_cpu_pinning,
    apply_realtime_priority,
    changed_values,
    declare_parameters,
    run_node,
    stamp_to_ns,
)

from .model import Disturbance
from .node_parameters import MODES, PARAMETERS, check_live, plant_config_from
from .plant import PendulumPlant

NODE_NAME = "pendulum_sim"
#: wall period of re-publishing t0 before the first command, and of the lockstep timeout check [s]
WAIT_PERIOD = 0.1
#: exit status of a plant that found another node of its name on the domain before it started
EXIT_ANOTHER_PLANT = 3
#: share of the periods [%] without their command in time above which the plant's
#: /diagnostics status is WARN (realtime)
LATE_SHARE_WARN = 1.0


class PendulumSimNode(ManagedNode):
    """Publishes the simulated pendulum's state and applies its commands (module docstring).

    A lifecycle node (afsmc_common.managed): configure builds the plant from the parameters,
    activate publishes its first sample and waits for the first command, deactivate stops
    stepping and ignores commands, cleanup drops the plant."""

    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        values = self._values = declare_parameters(self, PARAMETERS)
        if values["mode"] not in MODES:
            raise ValueError(f"mode must be one of {list(MODES)}, got {values['mode']!r}")
        self.mode = values["mode"]
        self.actuator_name = values["actuator_name"]
        self.add_on_set_parameters_callback(self._on_set_parameters)
        apply_realtime_priority(self, values["realtime_priority"])
        apply_cpu_pinning(self, values["pin_cpu"])
        self.plant: PendulumPlant | None = None  # built by configure
        self.stepping = False                    # active: the plant steps and takes commands
        self.refusal: str | None = None  # why the plant ended before its start, if it did
        self._reset_counters()

        # made now, whatever the state (entities made in a callback may not be served)
        self.deadlines = DeadlineCounter()
        period = values["control_period"] if values["control_period"] > 0.0 else WAIT_PERIOD
        self._state_publisher = self.create_lifecycle_publisher(
            JointState, contract.JOINT_STATES.name,
            with_deadline(STREAM_QOS, max(2.0 * period, 2.0 * WAIT_PERIOD)),
            event_callbacks=self.deadlines.publisher(contract.JOINT_STATES.name))
        self._true_publisher = (self.create_lifecycle_publisher(JointState, contract.TRUE_STATE.name,
                                                                STREAM_QOS)
                                if values["publish_true_state"] else None)
        self._clock_publisher = self.create_lifecycle_publisher(Clock, contract.CLOCK_TOPIC.name, CLOCK_QOS)
        self._on_command = (self._on_command_lockstep if self.mode == "lockstep"
                            else self._on_command_realtime)
        self.create_subscription(JointState, contract.COMMAND.name, self._on_command_bytes, STREAM_QOS,
                                 raw=True)
        self._wait_timer = self.create_timer(WAIT_PERIOD, self._on_wait_timer)
        self._wait_timer.cancel()
        self._tick_timer = None
        if self.mode == "realtime":  # made now (timers made in a callback may not fire), started later
            self._tick_timer = self.create_timer(period, self._on_tick)
            self._tick_timer.cancel()

    def _reset_counters(self) -> None:
        self.timeouts = 0            # lockstep: samples stepped on with the held command
        self.ignored_commands = 0    # commands for another stamp (or another actuator)
        self.rejected_commands = 0   # malformed or non-finite commands
        self.late_periods = 0        # realtime: ticks whose command had not come
        self.latencies: list[float] = []  # realtime: wall s from publishing t_k to its command
        self.states_published = 0    # joint_states messages sent (re-sent t0 samples too)
        self.clocks_published = 0    # /clock messages sent
        self.commands_received = 0   # command messages received, whatever became of them
        self.started = False
        self.finished = False
        self._reported = (0, 0, 0)   # steps, late periods, latencies up to the last /diagnostics

    # lifecycle ----------------------------------------------------------------------------
    def configure_core(self) -> None:
        """Build the plant from the parameters."""
        values = self._values
        check_live(values)
        self.plant = PendulumPlant(plant_config_from(values))
        self._timing = self.plant.config.timing
        self._period_ns = self._timing.period_ns
        self._apply_live(values)
        self._reset_counters()
        self._start_wall = 0.0
        self._finish_wall = 0.0
        self._stamp_ns = self._timing.stamp_ns(0)  # the sample published last
        self._answered = False                       # its command has come
        self._applied_ns = -1                        # realtime: stamp of the command applied
        self._published_wall = 0.0
        self._pace_origin: tuple[float, int] | None = None
        # the hot loop's messages as CDR bytes of a fixed layout (see afsmc_common.codec)
        self._state_layout = JointStateLayout([values["joint_name"]], positions=1,
                                              velocities=0 if values["sensor.angle_only"] else 1)
        self._state_bytes = b""  # the measurement published last (re-sent before the start)
        self._command_layout = JointStateLayout([self.actuator_name], positions=1)
        self._true_layout = JointStateLayout([values["joint_name"]], positions=1, velocities=1)
        self._true_before_start: list[bytes] = []  # re-sent with the first measurement

    def activate_core(self) -> None:
        """Publish the first sample and wait for its command (re-sent every WAIT_PERIOD)."""
        if not self.started:
            while not self._publish_state():  # a delayed sensor: step on (delta_l = 0) until it
                self.plant.update()             # hands out its first sample, as the offline loop does
        self.stepping = True
        self._wait_timer.reset()
        if self.started and self._tick_timer is not None:
            self._tick_timer.reset()
        self.get_logger().info(
            f"{self.mode} plant on {self.get_namespace()}: period {self._period_ns} ns, "
            f"{self._timing.substeps} RK4 substeps, t0 = {self._timing.t0} s; "
            + ("waiting for the first command" if not self.started else
               f"stepping on from t = {self.plant.time} s"))

    def deactivate_core(self) -> None:
        """Stop stepping and taking commands (the state is kept for a later activate)."""
        self.stepping = False
        self._wait_timer.cancel()
        if self._tick_timer is not None:
            self._tick_timer.cancel()
        self.get_logger().info(f"deactivated at t = {self.plant.time} s: not stepping")

    def release_core(self) -> None:
        self.stepping = False
        self.plant = None

    def health(self) -> Health:
        """Steps, the late share and command latency of the last period, lockstep timeouts."""
        if self.plant is None:
            if self.configure_error:
                return Health(Level.ERROR, f"configure failed: {self.configure_error}")
            return Health(Level.OK, "unconfigured: no plant built", dict(self.deadlines.counts))
        steps, late, heard = self._reported
        self._reported = (self.plant.step_index, self.late_periods, len(self.latencies))
        period_steps = self.plant.step_index - steps
        period_late = self.late_periods - late
        latency = LatencyFigures.of(self.latencies[heard:])
        values: dict[str, float | int | str] = {
            "mode": self.mode, "t": self.plant.time, "steps": self.plant.step_index,
            "steps_last_period": period_steps, "lockstep_timeouts": self.timeouts,
            "ignored_commands": self.ignored_commands, "rejected_commands": self.rejected_commands,
            "late_periods": self.late_periods,
            "late_share_percent": late_share(self.late_periods, self.plant.step_index),
            "late_share_last_period_percent": late_share(period_late, period_steps),
            "latency_median_ms": latency.median * 1e3, "latency_p99_ms": latency.p99 * 1e3,
            "joint_states_published": self.states_published,
            "commands_received": self.commands_received, **self.deadlines.counts}
        if not self.stepping:
            return Health(Level.OK, f"inactive at t = {self.plant.time} s: not stepping", values)
        if not self.started:
            return Health(Level.OK, "waiting for the first command", values)
        if self.finished:
            return Health(Level.OK, f"reached the duration at t = {self.plant.time} s: idling", values)
        if late_share(period_late, period_steps) > LATE_SHARE_WARN:
            return Health(Level.WARN, f"{late_share(period_late, period_steps):.1f} % of the last "
                                      f"{period_steps} periods had no command in time", values)
        return Health(Level.OK, f"running at t = {self.plant.time} s", values)

    # parameters ---------------------------------------------------------------------------
    def _apply_live(self, values: dict) -> None:
        self._timeout = values["lockstep_timeout"]
        self.wait_for_subscribers = values["wait_for_subscribers"]
        self.wait_for_true_state_subscribers = values["wait_for_true_state_subscribers"]
        self._real_time_factor = values["real_time_factor"]
        duration = values["duration"]
        self._last_step = self._timing.steps_for(duration) if duration > 0.0 else None
        self._clock_period_ns = round(values["clock_period"] * 1e9)
        self._next_clock_ns = 0
        self._pace_origin = None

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
        if self.plant is None:  # unconfigured: configure takes the new values
            return SetParametersResult(successful=True)
        if any(name.startswith("disturbance.") for name in changes):
            self._set_disturbance(disturbance)
        self._apply_live(candidate)
        return SetParametersResult(successful=True)

    def _set_disturbance(self, disturbance: Disturbance) -> None:
        """Swap the plant for one with the new p(t), carrying its state over."""
        old = self.plant
        plant = PendulumPlant(replace(old.config, disturbance=disturbance))
        plant.step_index, plant.phi, plant.phi_dot, plant.delta_l, plant.applied = (
            old.step_index, old.phi, old.phi_dot, old.delta_l, old.applied)
        plant.sensor, plant.actuator = old.sensor, old.actuator  # delay line, noise, lag go on
        self.plant = plant

    # publishing and stepping --------------------------------------------------------------
    def _publish_state(self) -> bool:
        """Publish joint_states with what the sensor hands out at the plant's current sample
        (stamped with its own sample time) and /clock = the current sample time; return False
        when the sensor's delay line is still filling (then no joint_states is published)."""
        plant = self.plant
        now_ns = self._timing.t0_ns + plant.step_index * self._period_ns
        measured = plant.measure()
        if measured is not None:
            stamp_ns = self._timing.t0_ns + measured.step * self._period_ns
            self._stamp_ns = stamp_ns
            self._published_wall = time.monotonic()
            velocity = () if measured.phi_dot is None else (measured.phi_dot,)
            # the measurement first: it is what the controller waits for
            self._state_bytes = self._state_layout.encode(stamp_ns, (measured.phi,), velocity)
            self._state_publisher.publish(self._state_bytes)
            self.states_published += 1
        if self._true_publisher is not None:
            true_bytes = self._true_layout.encode(now_ns, (plant.phi,), (plant.phi_dot,))
            self._true_publisher.publish(true_bytes)
            if not self.started:
                self._true_before_start.append(true_bytes)
        if not self.started:
            if measured is not None:  # the run's time starts with its first sample
                self._clock_publisher.publish(ClockLayout.encode(self._stamp_ns))
                self.clocks_published += 1
        elif now_ns >= self._next_clock_ns or self.finished:
            self._clock_publisher.publish(ClockLayout.encode(now_ns))
            self.clocks_published += 1
            self._next_clock_ns = now_ns + self._clock_period_ns
        return measured is not None

    def _republish(self) -> None:
        """Send the first measurement and /clock = its stamp again (before the first command)."""
        self._published_wall = time.monotonic()
        self._state_publisher.publish(self._state_bytes)
        for true_bytes in self._true_before_start:
            self._true_publisher.publish(true_bytes)
        self._clock_publisher.publish(ClockLayout.encode(self._stamp_ns))
        self.states_published += 1
        self.clocks_published += 1

    def _step(self) -> None:
        """Integrate one control period with the held command, then publish the new sample."""
        if self.finished:
            return
        self.plant.update()
        self._answered = False
        if self._last_step is not None and self.plant.step_index >= self._last_step:
            self.finished = True
            self._finish_wall = time.monotonic()
            self.get_logger().info(f"reached the duration: idling; {self.summary()}")
            status.emit("finished", **self.counters())
        if self._real_time_factor > 0.0 and self.mode == "lockstep":
            self._pace()
        self._publish_state()

    def _pace(self) -> None:
        if self._pace_origin is None:
            self._pace_origin = (time.monotonic(), self.plant.step_index)
            return
        wall0, step0 = self._pace_origin
        due = wall0 + (self.plant.step_index - step0) * self._timing.control_period / self._real_time_factor
        delay = due - time.monotonic()
        if delay > 0.0:
            time.sleep(delay)

    def _on_command_bytes(self, data: bytes) -> None:
        """Decode a command: the fixed layout at known offsets, any other through rclpy.
        Not active: ignored."""
        if not self.stepping:
            return
        self.commands_received += 1
        decoded = self._command_layout.decode(data)
        if decoded is not None:
            stamp_ns, (value,), _ = decoded
        else:
            try:
                msg = deserialize_message(data, JointState)
            except Exception as error:  # noqa: BLE001 - a malformed message must not stop the plant
                self.rejected_commands += 1
                self.get_logger().warn(f"rejecting an undecodable command: {error}",
                                       throttle_duration_sec=2.0)
                return
            stamp_ns = stamp_to_ns(msg.header.stamp)
            value = self._command_value(msg)
            if value is None:
                return
        if not math.isfinite(value):
            self.rejected_commands += 1
            self.get_logger().warn(f"rejecting a non-finite command ({self.rejected_commands} so far): "
                                   "holding the last one", throttle_duration_sec=2.0)
            return
        self._on_command(stamp_ns, value)

    def _command_value(self, msg: JointState) -> float | None:
        names = msg.name
        if len(names) and names[0] != self.actuator_name:
            if self.actuator_name not in names:
                self.ignored_commands += 1
                return None
            index = names.index(self.actuator_name)
        else:
            index = 0
        position = msg.position
        if len(position) <= index or not math.isfinite(position[index]):
            self.rejected_commands += 1
            self.get_logger().warn(f"rejecting a malformed or non-finite command ({self.rejected_commands} "
                                   "so far): holding the last one", throttle_duration_sec=2.0)
            return None
        return position[index]

    def _everyone_listens(self) -> bool:
        """True once wait_for_subscribers subscriptions have met joint_states (and
        wait_for_true_state_subscribers true_state): the run may start."""
        return self._state_publisher.get_subscription_count() >= self.wait_for_subscribers and (
            self._true_publisher is None
            or self._true_publisher.get_subscription_count() >= self.wait_for_true_state_subscribers)

    def _on_command_lockstep(self, stamp_ns: int, value: float) -> None:
        if stamp_ns != self._stamp_ns or self._answered or (
                not self.started and not self._everyone_listens()):
            self.ignored_commands += 1  # (before the start: answered again on the next re-send)
            return
        self.plant.set_command(value)
        self._answered = True
        if not self.started:
            self._start()
        self._step()

    def _on_command_realtime(self, stamp_ns: int, value: float) -> None:
        # the latest command wins, also one that answers an earlier sample and comes late;
        # commands older than the one applied, or for samples not yet published, are ignored
        if stamp_ns <= self._applied_ns or stamp_ns > self._stamp_ns or (
                not self.started and not self._everyone_listens()):
            self.ignored_commands += 1
            return
        self._applied_ns = stamp_ns
        self.plant.set_command(value)
        if stamp_ns != self._stamp_ns:
            return  # late: counted by the tick that went without it
        self.latencies.append(time.monotonic() - self._published_wall)
        self._answered = True
        if not self.started:
            self._start()
            self._tick_timer.reset()

    def _start(self) -> None:
        self.started = True
        for true_bytes in self._true_before_start:  # once more: every listener is matched now
            self._true_publisher.publish(true_bytes)
        self._true_before_start.clear()
        self._start_wall = time.monotonic()
        self.get_logger().info(f"first command came: running from t = {self.plant.time} s")
        status.emit("started", t=self.plant.time)

    def _on_tick(self) -> None:
        if not self._answered:
            self.late_periods += 1
        self._step()

    def _on_wait_timer(self) -> None:
        if self.finished:
            return
        if not self.started:
            if self._another_plant():
                return
            self._republish()  # the first sample again, until controller and reference are up
            return
        if self.mode == "lockstep" and not self._answered \
                and time.monotonic() - self._published_wall > self._timeout:
            self.timeouts += 1
            self.get_logger().warn(
                f"no command for t = {self.plant.time} s within {self._timeout} s: holding "
                f"delta_l = {self.plant.delta_l} m ({self.timeouts} timeouts)",
                throttle_duration_sec=5.0)
            self._step()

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

    def counters(self) -> dict:
        """The run's counters (docs/architecture.md, "Status events"); times in s."""
        wall = ((self._finish_wall if self.finished else time.monotonic()) - self._start_wall
                if self.started else math.nan)
        ordered = sorted(self.latencies)
        p99 = ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))] if ordered else math.nan
        return {"steps": self.plant.step_index, "t": self.plant.time, "lockstep_timeouts": self.timeouts,
                "ignored_commands": self.ignored_commands, "rejected_commands": self.rejected_commands,
                "commands_received": self.commands_received, "published_joint_states": self.states_published,
                "published_clock": self.clocks_published,
                "steps_per_second": self.plant.step_index / max(wall, 1e-9) if self.started else math.nan,
                "latency_median": statistics.median(ordered) if ordered else math.nan, "latency_p99": p99,
                "late_periods": self.late_periods}

    def summary(self) -> str:
        """Return the run's counters (and realtime latency figures) as one line."""
        text = (f"{self.plant.step_index} steps to t = {self.plant.time} s; {self.timeouts} lockstep "
                f"timeouts, {self.ignored_commands} ignored and {self.rejected_commands} rejected "
                "commands")
        if self.started:
            wall = (self._finish_wall if self.finished else time.monotonic()) - self._start_wall
            text += f"; {self.plant.step_index / max(wall, 1e-9):.0f} steps/s of wall time"
        if self.mode == "realtime" and self.latencies:
            ordered = sorted(self.latencies)
            p99 = ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))]
            text += (f"; command latency median {statistics.median(ordered) * 1e3:.3f} ms, "
                     f"p99 {p99 * 1e3:.3f} ms, {self.late_periods} late periods "
                     f"({100.0 * self.late_periods / max(self.plant.step_index, 1):.3f} %)")
        text += (f"; published {self.states_published} joint_states and {self.clocks_published} "
                 f"/clock, received {self.commands_received} commands")
        return text

    def close(self) -> None:
        if self.plant is None:
            self.get_logger().info(f"{self.lifecycle_state}: no plant built")
            return
        self.get_logger().info(self.summary())
        status.emit("exit", **self.counters())


def main(args: list[str] | None = None) -> int:
    made: list[PendulumSimNode] = []

    def make() -> PendulumSimNode:
        made.append(PendulumSimNode())
        return made[-1]

    status = run_node(make, args)
    return EXIT_ANOTHER_PLANT if made and made[0].refusal else status


if __name__ == "__main__":
    raise SystemExit(main())
