"""The plant node's stepping protocol without ROS: which command steps the plant, when the plant
steps on without one, and what goes out after each step (ROS-free: plain calls, messages as the
CDR bytes of afsmc_common.codec's fixed layouts, wall time from an injected steady clock).

`PlantStepper` wraps one `PendulumPlant`. Its methods are what the node's callbacks forward to,
and each returns the messages to publish, in order, as (topic, bytes) pairs (`STATE`,
`TRUE_STATE`, `CLOCK`):

* `first_sample()` (activate): the first measurement and /clock = its stamp; a delayed sensor's
  delay line is stepped through first (delta_l = 0), as the offline loop does.
* `command(data, decode_other, listening)`: one command message. The fixed layout is read at
  known offsets, any other through `decode_other` (the node's rclpy decoder: data -> (stamp_ns,
  names, positions)). Lockstep: the command stamped with the stamp published last, once,
  steps the plant one period; others are ignored. Realtime: the newest stamp applied so far wins
  (zero-order hold), also one that answers an earlier sample; only the answer to the sample
  published last counts as on time, and its latency is recorded. Before the start a command
  counts only once `listening()` (every subscriber the run waits for is matched).
* `tick()` (realtime, every control period): one period with the held command; a tick whose
  sample's command has not come is counted late. The period after a sample answered on time
  is integrated as its command comes (no newer command can come before the next tick: only
  the answer to the sample published last is on time), so that the tick only publishes; a
  tick without its command integrates then, with the command held.
* `wait()` (every WAIT_PERIOD of wall time): before the start the first sample again; lockstep,
  after `lockstep_timeout` s without the command, the last one is held and the plant steps on.

Counters (`counters()`, in the units of the `exit` status event, docs/architecture.md) are the
stepper's; the plant's `started` and `finished` status events are emitted here, and the summary
line a person reads is formatted from the same counters.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from typing import Any

from afsmc_common import status
from afsmc_common.codec import ClockLayout, JointStateLayout
from afsmc_common.health import Health, LatencyFigures, Level, late_share
from afsmc_common.throttle import Throttle

from .model import Disturbance
from .plant import PendulumPlant

#: the topics a step publishes on (keys of the returned pairs)
STATE, TRUE_STATE, CLOCK = "joint_states", "true_state", "clock"
#: share of the periods [%] without their command in time above which health() is WARN
LATE_SHARE_WARN = 1.0
#: wall time between two warnings of one kind [s]
REJECT_WARN_PERIOD = 2.0
TIMEOUT_WARN_PERIOD = 5.0

Outgoing = list[tuple[str, bytes]]
#: the node's decoder of a command of any other layout: data -> (stamp_ns, names, positions)
Decoder = Callable[[bytes], tuple[int, Sequence[str], Sequence[float]]]

#: late periods whose step the counters list (a run with more lists only these)
LATE_STEPS_KEPT = 10_000


class PlantStepper:
    """Steps one plant by the lockstep or realtime protocol (see the module docstring).

    `values` holds the live parameters (lockstep_timeout [s], real_time_factor, duration [s],
    clock_period [s]); `clock` is steady wall time [s], `sleep` what pacing waits with; `info`
    and `warn` get the lines a person reads, `emit(event, **fields)` the status events."""

    def __init__(self, plant: PendulumPlant, mode: str, joint_name: str, actuator_name: str,
                 values: Mapping[str, Any], *, angle_only: bool = False, true_state: bool = False,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep,
                 info: Callable[[str], None] = lambda text: None,
                 warn: Callable[[str], None] = lambda text: None,
                 emit: Callable[..., None] = status.emit) -> None:
        self.plant = plant
        self.mode = mode
        self.timing = plant.config.timing
        self.actuator_name = actuator_name
        self._clock, self._sleep, self._info, self._warn, self._emit = clock, sleep, info, warn, emit
        self.state_layout = JointStateLayout([joint_name], positions=1,
                                             velocities=0 if angle_only else 1)
        self.command_layout = JointStateLayout([actuator_name], positions=1)
        self._true_layout = (JointStateLayout([joint_name], positions=1, velocities=1)
                             if true_state else None)
        self.lockstep_timeouts = 0   # lockstep: samples stepped on with the held command
        self.ignored_commands = 0    # commands for another stamp (or another actuator)
        self.rejected_commands = 0   # malformed or non-finite commands
        self.late_periods = 0        # realtime: ticks whose command had not come
        #: realtime: the step of each late tick's unanswered sample (the first LATE_STEPS_KEPT)
        self.late_steps: list[int] = []
        self.latencies: list[float] = []  # realtime: wall s from publishing t_k to its command
        self.states_published = 0    # joint_states messages sent (re-sent t0 samples too)
        self.clocks_published = 0    # /clock messages sent
        self.commands_received = 0   # command messages received, whatever became of them
        self.started = False
        self.finished = False
        self.stamp_ns = self.timing.stamp_ns(0)  # the sample published last
        self.answered = False                    # its command has come
        self._applied_ns = -1                    # realtime: stamp of the command applied
        self._ahead = False  # realtime: the plant holds the next sample already (not published)
        self._published_wall = self._start_wall = self._finish_wall = 0.0
        self._state_bytes = b""  # the measurement published last (re-sent before the start)
        self._true_before_start: list[bytes] = []  # re-sent with the first measurement
        self._throttle = Throttle(0.0, clock)  # each kind's period given where it warns
        self._reported = (0, 0, 0)  # steps, late periods, latencies up to the last health()
        self.set_live(values)

    # settings -----------------------------------------------------------------------------
    def set_live(self, values: Mapping[str, Any]) -> None:
        """Take the live parameters: lockstep_timeout, real_time_factor, duration, clock_period."""
        self.lockstep_timeout = values["lockstep_timeout"]
        self.real_time_factor = values["real_time_factor"]
        duration = values["duration"]
        self._last_step = self.timing.steps_for(duration) if duration > 0.0 else None
        self._clock_period_ns = round(values["clock_period"] * 1e9)
        self._next_clock_ns = 0
        self._pace_origin: tuple[float, int] | None = None

    def set_disturbance(self, disturbance: Disturbance) -> None:
        """Swap the plant for one with the new p(t), carrying its state over (the delay line,
        the noise and the actuator's lag go on; in realtime a period integrated already keeps
        the old p(t))."""
        old = self.plant
        plant = PendulumPlant(replace(old.config, disturbance=disturbance))
        plant.step_index, plant.phi, plant.phi_dot, plant.delta_l, plant.applied = (
            old.step_index, old.phi, old.phi_dot, old.delta_l, old.applied)
        plant.sensor, plant.actuator = old.sensor, old.actuator
        self.plant = plant

    # what the node forwards ---------------------------------------------------------------
    def first_sample(self) -> Outgoing:
        """The first measurement (activate); nothing once the run has started."""
        out: Outgoing = []
        if not self.started:
            while not self._publish_state(out):  # a delayed sensor: step on (delta_l = 0) until
                self.plant.update()               # it hands out its first sample
        return out

    def command(self, data: bytes, decode_other: Decoder, listening: Callable[[], bool]) -> Outgoing:
        """One command message (see the module docstring); what to publish after it."""
        self.commands_received += 1
        decoded = self.command_layout.decode(data)
        if decoded is not None:
            stamp_ns, (value,), _ = decoded
        else:
            try:
                stamp_ns, names, positions = decode_other(data)
            except Exception as error:  # noqa: BLE001 - a malformed message must not stop the plant
                self._reject("undecodable", f"rejecting an undecodable command: {error}")
                return []
            value = self.command_value(names, positions)
            if value is None:
                return []
        if not math.isfinite(value):
            self._reject("nonfinite", lambda: f"rejecting a non-finite command "
                         f"({self.rejected_commands} so far): holding the last one")
            return []
        if self.mode == "lockstep":
            return self._lockstep(stamp_ns, value, listening)
        return self._realtime(stamp_ns, value, listening)

    def command_value(self, names: Sequence[str], positions: Sequence[float]) -> float | None:
        """delta_l [m] of this plant's actuator in a command of any layout (the first entry when
        it names none), or None: counted ignored (other actuators only) or rejected."""
        if len(names) and names[0] != self.actuator_name:
            if self.actuator_name not in names:
                self.ignored_commands += 1
                return None
            index = list(names).index(self.actuator_name)
        else:
            index = 0
        if len(positions) <= index or not math.isfinite(positions[index]):
            self._reject("malformed", lambda: f"rejecting a malformed or non-finite command "
                         f"({self.rejected_commands} so far): holding the last one")
            return None
        return positions[index]

    def tick(self) -> Outgoing:
        """Realtime, once per control period: step with the held command. Once the run reached
        its duration, nothing: the last sample's command would hold for no period of the run,
        so a tick without it is not late (the graph may be stopping its controller then)."""
        if self.finished:
            return []
        if not self.answered:
            self.late_periods += 1
            if len(self.late_steps) < LATE_STEPS_KEPT:
                self.late_steps.append(self.published_step)
        out: Outgoing = []
        self._step(out)
        return out

    def wait(self) -> Outgoing:
        """Every WAIT_PERIOD: the first sample again before the start; lockstep, the held
        command after lockstep_timeout s without an answer."""
        out: Outgoing = []
        if self.finished:
            return out
        if not self.started:
            self._republish(out)
        elif self.mode == "lockstep" and not self.answered \
                and self._clock() - self._published_wall > self.lockstep_timeout:
            self.lockstep_timeouts += 1
            self._throttled("timeout", TIMEOUT_WARN_PERIOD, lambda: (
                f"no command for t = {self.plant.time} s within {self.lockstep_timeout} s: holding "
                f"delta_l = {self.plant.delta_l} m ({self.lockstep_timeouts} timeouts)"))
            self._step(out)
        return out

    # the protocol -------------------------------------------------------------------------
    def _lockstep(self, stamp_ns: int, value: float, listening: Callable[[], bool]) -> Outgoing:
        if stamp_ns != self.stamp_ns or self.answered or (not self.started and not listening()):
            self.ignored_commands += 1  # (before the start: answered again on the next re-send)
            return []
        self.plant.set_command(value)
        self.answered = True
        out: Outgoing = []
        if not self.started:
            self._start(out)
        self._step(out)
        return out

    def _realtime(self, stamp_ns: int, value: float, listening: Callable[[], bool]) -> Outgoing:
        # the latest command wins, also one that answers an earlier sample and comes late;
        # commands older than the one applied, or for samples not yet published, are ignored
        if stamp_ns <= self._applied_ns or stamp_ns > self.stamp_ns or (
                not self.started and not listening()):
            self.ignored_commands += 1
            return []
        self._applied_ns = stamp_ns
        self.plant.set_command(value)
        out: Outgoing = []
        if stamp_ns != self.stamp_ns:
            return out  # late: counted by the tick that went without it
        self.latencies.append(self._clock() - self._published_wall)
        self.answered = True
        if not self.started:
            self._start(out)
        if not self.finished:  # the next period now, with this command: the tick only publishes
            self.plant.update()
            self._ahead = True
        return out

    def _start(self, out: Outgoing) -> None:
        self.started = True
        for true_bytes in self._true_before_start:  # once more: every listener is matched now
            out.append((TRUE_STATE, true_bytes))
        self._true_before_start.clear()
        self._start_wall = self._clock()
        self._info(f"first command came: running from t = {self.plant.time} s")
        self._emit("started", t=self.plant.time)

    def _step(self, out: Outgoing) -> None:
        """Integrate one control period with the held command, then publish the new sample."""
        if self.finished:
            return
        if self._ahead:  # integrated when its command came
            self._ahead = False
        else:
            self.plant.update()
        self.answered = False
        if self._last_step is not None and self.plant.step_index >= self._last_step:
            self.finished = True
            self._finish_wall = self._clock()
        if self.real_time_factor > 0.0 and self.mode == "lockstep":
            self._pace()
        self._publish_state(out)
        if self.finished:  # the last sample is out
            self._info(f"reached the duration: idling; {self.summary()}")
            self._emit("finished", **self.counters())

    def _pace(self) -> None:
        if self._pace_origin is None:
            self._pace_origin = (self._clock(), self.plant.step_index)
            return
        wall0, step0 = self._pace_origin
        due = wall0 + (self.plant.step_index - step0) * self.timing.control_period / self.real_time_factor
        delay = due - self._clock()
        if delay > 0.0:
            self._sleep(delay)

    def _publish_state(self, out: Outgoing) -> bool:
        """/clock = the current sample time, true_state, then joint_states with what the sensor
        hands out at the plant's current sample (stamped with its own sample time); False when
        the sensor's delay line is still filling (then no joint_states goes out).

        The measurement goes last: what the controller waits for is then the plant's last work
        of the period, and its answer is never queued behind the other publishes (on one CPU a
        subscriber wakes only once the publisher's thread waits)."""
        plant, timing = self.plant, self.timing
        now_ns = timing.t0_ns + plant.step_index * timing.period_ns
        measured = plant.measure()
        stamp_ns = timing.t0_ns + measured.step * timing.period_ns if measured is not None else None
        if not self.started:
            if stamp_ns is not None:  # the run's time starts with its first sample
                out.append((CLOCK, ClockLayout.encode(stamp_ns)))
                self.clocks_published += 1
        elif now_ns >= self._next_clock_ns or self.finished:
            out.append((CLOCK, ClockLayout.encode(now_ns)))
            self.clocks_published += 1
            self._next_clock_ns = now_ns + self._clock_period_ns
        if self._true_layout is not None:
            true_bytes = self._true_layout.encode(now_ns, (plant.phi,), (plant.phi_dot,))
            out.append((TRUE_STATE, true_bytes))
            if not self.started:
                self._true_before_start.append(true_bytes)
        if measured is not None:
            self.stamp_ns = stamp_ns
            velocity = () if measured.phi_dot is None else (measured.phi_dot,)
            self._state_bytes = self.state_layout.encode(stamp_ns, (measured.phi,), velocity)
            out.append((STATE, self._state_bytes))
            self.states_published += 1
            self._published_wall = self._clock()  # (the node stamps it again as it publishes)
        return measured is not None

    def state_sent(self) -> None:
        """The node is publishing the joint_states just returned: its command's latency (and
        the lockstep timeout) counts from now, not from before the publishes ahead of it."""
        self._published_wall = self._clock()

    def _republish(self, out: Outgoing) -> None:
        """/clock = the first measurement's stamp and the measurement again (before the first
        command)."""
        out.append((CLOCK, ClockLayout.encode(self.stamp_ns)))
        out.extend((TRUE_STATE, true_bytes) for true_bytes in self._true_before_start)
        out.append((STATE, self._state_bytes))
        self.states_published += 1
        self.clocks_published += 1
        self._published_wall = self._clock()

    def _reject(self, kind: str, why: str | Callable[[], str]) -> None:
        self.rejected_commands += 1
        self._throttled(kind, REJECT_WARN_PERIOD, why)

    def _throttled(self, kind: str, period: float, why: str | Callable[[], str]) -> None:
        """Warn of `kind` at most once every `period` s (the text is built only then)."""
        if self._throttle.ready(kind, period):
            self._warn(why() if callable(why) else why)

    # figures ------------------------------------------------------------------------------
    @property
    def published_step(self) -> int:
        """The step index of the sample published last (the plant may hold the next already)."""
        return self.plant.step_index - self._ahead

    @property
    def published_time(self) -> float:
        """Its sample time [s]."""
        return self.timing.time(self.published_step)

    def counters(self) -> dict[str, Any]:
        """The run's counters, as the `finished` and `exit` status events carry them: steps,
        t [s], lockstep_timeouts, ignored/rejected/received commands, published joint_states
        and /clock, steps_per_second (None before the start), latency_median and latency_p99
        [s] (None without realtime latencies), late_periods and late_steps (the step of the
        sample whose command had not come, for the first LATE_STEPS_KEPT late periods)."""
        steps = self.published_step
        rate = None
        if self.started:
            wall = (self._finish_wall if self.finished else self._clock()) - self._start_wall
            rate = steps / max(wall, 1e-9)
        latency = LatencyFigures.of(self.latencies if self.mode == "realtime" else ())
        return {"steps": steps, "t": self.published_time, "lockstep_timeouts": self.lockstep_timeouts,
                "ignored_commands": self.ignored_commands,
                "rejected_commands": self.rejected_commands,
                "commands_received": self.commands_received,
                "published_joint_states": self.states_published,
                "published_clock": self.clocks_published, "steps_per_second": rate,
                "latency_median": latency.median if latency.count else None,
                "latency_p99": latency.p99 if latency.count else None,
                "late_periods": self.late_periods, "late_steps": list(self.late_steps)}

    def summary(self) -> str:
        """The counters as the one line a person reads."""
        return summary_line(self.counters())

    def health(self, stepping: bool, extra: Mapping[str, int] = {}) -> Health:  # noqa: B006
        """Steps, the late share and command latency since the last call, lockstep timeouts;
        WARN above LATE_SHARE_WARN % late periods since the last call. `extra`: more figures."""
        step, now = self.published_step, self.published_time
        steps, late, heard = self._reported
        self._reported = (step, self.late_periods, len(self.latencies))
        period_steps = step - steps
        period_late = self.late_periods - late
        latency = LatencyFigures.of(self.latencies[heard:])
        values: dict[str, float | int | str] = {
            "mode": self.mode, "t": now, "steps": step,
            "steps_last_period": period_steps, "lockstep_timeouts": self.lockstep_timeouts,
            "ignored_commands": self.ignored_commands, "rejected_commands": self.rejected_commands,
            "late_periods": self.late_periods,
            "late_share_percent": late_share(self.late_periods, step),
            "late_share_last_period_percent": late_share(period_late, period_steps),
            "latency_median_ms": latency.median * 1e3, "latency_p99_ms": latency.p99 * 1e3,
            "joint_states_published": self.states_published,
            "commands_received": self.commands_received, **extra}
        if not stepping:
            return Health(Level.OK, f"inactive at t = {now} s: not stepping", values)
        if not self.started:
            return Health(Level.OK, "waiting for the first command", values)
        if self.finished:
            return Health(Level.OK, f"reached the duration at t = {now} s: idling", values)
        share = late_share(period_late, period_steps)
        if share > LATE_SHARE_WARN:
            return Health(Level.WARN, f"{share:.1f} % of the last {period_steps} periods had no "
                                      "command in time", values)
        return Health(Level.OK, f"running at t = {now} s", values)


def summary_line(counters: Mapping[str, Any]) -> str:
    """"<steps> steps to t = <t> s; <n> lockstep timeouts, <n> ignored and <n> rejected
    commands[; <rate> steps/s of wall time][; command latency median <ms> ms, p99 <ms> ms, <n>
    late periods (<share> %)]; published <n> joint_states and <n> /clock, received <n>
    commands", from `PlantStepper.counters()`."""
    c = counters
    text = (f"{c['steps']} steps to t = {c['t']} s; {c['lockstep_timeouts']} lockstep timeouts, "
            f"{c['ignored_commands']} ignored and {c['rejected_commands']} rejected commands")
    if c["steps_per_second"] is not None:
        text += f"; {c['steps_per_second']:.0f} steps/s of wall time"
    if c["latency_median"] is not None:
        text += (f"; command latency median {c['latency_median'] * 1e3:.3f} ms, "
                 f"p99 {c['latency_p99'] * 1e3:.3f} ms, {c['late_periods']} late periods "
                 f"({100.0 * c['late_periods'] / max(c['steps'], 1):.3f} %)")
    return text + (f"; published {c['published_joint_states']} joint_states and "
                   f"{c['published_clock']} /clock, received {c['commands_received']} commands")
