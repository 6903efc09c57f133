"""The controller node's logic without ROS: one answer per measurement, the watchdog's zeros, the
output switch and the counters (ROS-free: plain calls, messages as the CDR bytes of
afsmc_common.codec's fixed layouts, "now" in steady seconds).

`ControllerSupervisor` holds the law (`afsmc_controller.law.AfsmcController`) and its input
supervisors, `TimeBase` (which measurements are answered, the watchdog) and
`ReferenceSupervisor` (which reference window covers a stamp). Its methods are what the node's
callbacks forward to; each returns the messages to publish, in order, as (topic, bytes) pairs
(`COMMAND`, `CONTROLLER_STATE`):

* `measurement(data, seq, decode_other)`: a joint_states message from the publisher numbering
  it `seq`; the fixed layouts are read at known offsets, any other through `decode_other` (the
  node's rclpy decoder: data -> (stamp_ns, names, positions, velocities)). Content first, then
  publisher and stamp (`TimeBase.admit`), then the law against the window that covers the
  stamp; a measurement no window covers waits for one (`window`).
* `window(data, seq, defer)`: a reference window; a waiting measurement it covers is answered.
  While the loop runs (`defer`, the time base armed and not stale, no measurement waiting) the
  window is queued instead and taken by `take_queued_window()`, which the node calls once the
  next command is out, or at once by a measurement no taken window covers: decoding and
  checking a 2001-point window takes about 0.4 ms, and taken as it came it delayed the command
  of the sample beside it. Overlapping windows hold the same samples (the reference samples
  its grid once), so a covered measurement gets the same reference either way.
* `watchdog()`, `stale_tick()`: stale, delta_l = 0 once per control period, stamped with the
  last answered measurement's stamp.
* `set_output(enabled)`, `reset_adaptation()`, `zero()`, `reconfigure(config)`.

The `watchdog_trip` status event is emitted here; `counters()` is what the node's `exit` event
carries and its summary line is formatted from.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from afsmc_common import status
from afsmc_common.codec import JointStateLayout
from afsmc_common.health import Health, Level
from afsmc_common.parameters import check_finite, group
from afsmc_common.reference_window import ReferenceWindow
from afsmc_common.signals import MEASUREMENT_KINDS, REJECTION_KINDS, SIGNALS, WINDOW_KINDS
from afsmc_common.stamps import time_from_nanoseconds
from afsmc_common.throttle import Throttle
from pendulum_sim.model import PendulumParameters

from .law import AfsmcConfig, AfsmcController
from .node_parameters import check_watchdog, config_from
from .reference_supervisor import ReferenceBounds, ReferenceSupervisor
from .rejections import Rejections
from .timebase import TimeBase, Verdict, read_joint

#: the topics an answer publishes on (keys of the returned pairs)
COMMAND, CONTROLLER_STATE = "command", "controller_state"
Outgoing = list[tuple[str, bytes]]
#: the node's decoder of a measurement of any other layout:
#: data -> (stamp_ns, names, positions, velocities)
Decoder = Callable[[bytes], tuple[int, Sequence[str], Sequence[float], Sequence[float]]]


class ControllerSupervisor:
    """Answers measurements with the AFSMC law (see the module docstring).

    `values` are the node's parameters (the gains as last set, the nominal model, the reference
    bounds); `watchdog_timeout` [s]; `clock` steady time [s]; `ros_now` the node's clock [ns]
    (the stamp of a zero before any answer); `info` and `warn` get the lines a person reads,
    `emit(event, **fields)` the status events."""

    def __init__(self, values: Mapping[str, Any], joint_name: str, actuator_name: str,
                 watchdog_timeout: float, *, ros_now: Callable[[], int],
                 clock: Callable[[], float] = time.monotonic,
                 info: Callable[[str], None] = lambda text: None,
                 warn: Callable[[str], None] = lambda text: None,
                 emit: Callable[..., None] = status.emit) -> None:
        nominal_values = group(values, "nominal")
        check_finite(nominal_values)
        self.law = AfsmcController(config_from(values), PendulumParameters.from_mapping(nominal_values))
        check_watchdog(watchdog_timeout, self.law.config.control_period)
        bounds = ReferenceBounds(values["reference_phi_bound"], values["reference_phi_dot_bound"],
                                 values["reference_phi_ddot_bound"])
        self.watchdog_timeout = watchdog_timeout
        self._clock, self._ros_now, self._info, self._emit = clock, ros_now, info, emit
        self.measurement_rejections = Rejections(MEASUREMENT_KINDS, "measurement", warn=warn)
        self.window_rejections = Rejections(WINDOW_KINDS, "reference window", warn=warn)
        self.timebase = TimeBase(watchdog_timeout, self.measurement_rejections)
        self.reference = ReferenceSupervisor(joint_name, bounds, self.window_rejections, inform=info)
        self._warn, self._throttle = warn, Throttle(2.0, clock)
        self.output_enabled = True
        self.uncovered_measurements = 0
        self.commands_published = 0  # command messages sent (re-sent, stale and last ones too)
        self.states_published = 0    # controller_state messages sent
        self._pending: AfsmcConfig | None = None
        self._waiting: tuple[int, float, float | None] | None = None  # accepted, no window yet
        self._queued: tuple[bytes, int | None] | None = None  # a window for take_queued_window
        self._reported_rejections = 0  # measurements rejected up to the last health()
        self._counters_key: tuple | None = None  # what signal_counters() was built from
        self._counters: tuple[float, ...] = ()
        # the hot loop's messages as CDR bytes of a fixed layout (see afsmc_common.codec)
        self.measurement_layout = JointStateLayout([joint_name], positions=1, velocities=1)
        self.angle_layout = JointStateLayout([joint_name], positions=1)  # angle-only rigs
        self.command_layout = JointStateLayout([actuator_name], positions=1)
        self._command_bytes = b""
        self._set_signal_names()

    def _set_signal_names(self) -> None:
        names = [*SIGNALS, *(f"P_hat_{r}" for r in range(self.law.partition.size))]
        self._state_layout = JointStateLayout(names, positions=len(names))

    # inputs -------------------------------------------------------------------------------
    def window(self, data: bytes, seq: int | None, defer: bool = False) -> Outgoing:
        """A reference window from the publisher numbering it `seq`; a measurement waiting for
        one is answered if it now has a covering window. With `defer`, while the loop runs (the
        time base armed, not stale, no measurement waiting) it is queued for
        `take_queued_window` instead; one is queued at most (an older one is taken first)."""
        out = self.take_queued_window()
        timebase = self.timebase
        if defer and self._waiting is None and timebase.armed and not timebase.stale:
            self._queued = (data, seq)
            return out
        return out + self._take_window(data, seq)

    def take_queued_window(self) -> Outgoing:
        """Take the window `window` queued, if any (the node calls this once the command of a
        measurement is out); what to publish after it (a waiting measurement's answer)."""
        if self._queued is None:
            return []
        data, seq = self._queued
        self._queued = None
        return self._take_window(data, seq)

    @property
    def queued_window(self) -> bool:
        """A window waits for `take_queued_window`."""
        return self._queued is not None

    def _take_window(self, data: bytes, seq: int | None) -> Outgoing:
        self.reference.offer(data, seq)
        if self._waiting is None:
            return []
        stamp_ns, phi, phi_dot = self._waiting
        window = self.reference.window_for(stamp_ns)
        if window is None:
            return []
        self._waiting = None
        return self._answer(stamp_ns, phi, phi_dot, window)

    def measurement(self, data: bytes, seq: int | None, decode_other: Decoder) -> Outgoing:
        """A joint_states message (see the module docstring)."""
        decoded = self.measurement_layout.decode(data)
        if decoded is not None:
            stamp_ns, (phi,), (phi_dot,) = decoded
            return self.sample(stamp_ns, phi, phi_dot, seq)
        decoded = self.angle_layout.decode(data)
        if decoded is not None:
            stamp_ns, (phi,), _ = decoded
            return self.sample(stamp_ns, phi, None, seq)
        try:
            decoded = decode_other(data)
        except Exception as error:  # noqa: BLE001 - a malformed message must not stop the loop
            self.measurement_rejections.reject("layout", f"undecodable message ({error})")
            return []
        return self.joint_state(*decoded, seq)

    def joint_state(self, stamp_ns: int, names: Sequence[str], position: Sequence[float],
                    velocity: Sequence[float], seq: int | None) -> Outgoing:
        """A measurement of any layout: `read_joint` finds the joint and checks the arrays."""
        values = read_joint(names, position, velocity, self.reference.joint_name)
        if isinstance(values[0], str):
            kind, why = values
            self.measurement_rejections.reject(kind, f"t = {time_from_nanoseconds(stamp_ns)} s: {why}")
            return []
        return self.sample(stamp_ns, *values, seq)

    def sample(self, stamp_ns: int, phi: float, phi_dot: float | None, seq: int | None) -> Outgoing:
        """A decoded sample: finite, then admitted by the time base, then answered once a
        reference window covers its stamp."""
        if not (math.isfinite(phi) and (phi_dot is None or math.isfinite(phi_dot))):
            self.measurement_rejections.reject("nonfinite", lambda: (
                f"t = {time_from_nanoseconds(stamp_ns)} s: non-finite state phi={phi}, "
                f"phi_dot={phi_dot}"))
            return []
        timebase = self.timebase
        admission = timebase.admit(stamp_ns, seq, self._clock())
        if admission.verdict is Verdict.REPEAT:
            if stamp_ns != timebase.answered_ns:
                return []
            if timebase.stale:  # a re-send: no second adaptation step; stale, its answer is 0
                return self.stale_tick()
            self.commands_published += 1
            return [(COMMAND, self._command_bytes)]
        if admission.verdict is not Verdict.ANSWER:
            return []
        if admission.new_base:
            self._start_time_base(stamp_ns)
        window = self.reference.window_for(stamp_ns)
        if window is None and self._queued is not None:  # (no measurement waits meanwhile)
            self.take_queued_window()
            window = self.reference.window_for(stamp_ns)
        if window is None:
            self.uncovered_measurements += 1
            self._waiting = (stamp_ns, phi, phi_dot)
            if self._throttle.ready("uncovered"):
                self._warn(f"{self.reference.why_uncovered(stamp_ns)}; delta_l = 0 once the watchdog trips")
            return []
        self._waiting = None
        return self._answer(stamp_ns, phi, phi_dot, window)

    def _start_time_base(self, stamp_ns: int) -> None:
        """A time base opens at `stamp_ns` (the first, a restarted plant counting from t0
        again, or a rig back after a gap): the rate observer restarts, and after a stale
        period the output too, from the delta_l = 0 the watchdog commanded."""
        self._waiting = None
        self.law.observer.reset()
        if self.timebase.stale:
            self.law.last_command = 0.0
        self._info(f"measurements at t = {time_from_nanoseconds(stamp_ns)} s: answering them on "
                   f"their time base ({self.timebase.time_bases} so far)")

    def _answer(self, stamp_ns: int, phi: float, phi_dot: float | None,
                window: ReferenceWindow) -> Outgoing:
        """One step of the law against `window` (which covers `stamp_ns`): the command and the
        internal signals. With the output disabled the law still runs (its observer follows
        the rig) but its adaptation is undone, and delta_l = 0 is sent."""
        law = self.law
        if self._pending is not None:
            law.configure(self._pending)
            self._pending = None
            if len(self._state_layout.names) != len(SIGNALS) + law.partition.size:
                self._set_signal_names()
        phi_d, phi_dot_d, phi_ddot_d = window.sample(stamp_ns)
        frozen = None if self.output_enabled else list(law.adaptive_vector)
        out = law.step(time_from_nanoseconds(stamp_ns), phi, phi_dot, phi_d, phi_dot_d, phi_ddot_d)
        delta_l = out.delta_l
        if frozen is not None:
            law.adaptive_vector[:] = frozen
            law.last_command = delta_l = 0.0
        self.timebase.answered(stamp_ns, self._clock())
        if not out.accepted:  # the law held its last command (e.g. an overflow on the way)
            self.measurement_rejections.reject("law", lambda: (
                f"t = {time_from_nanoseconds(stamp_ns)} s: the control law could not use it; "
                "holding the last command"))
        self._command_bytes = self.command_layout.encode(stamp_ns, (delta_l,))
        self.commands_published += 1
        raw = getattr(out, "delta_l_raw", -out.u)
        if not math.isfinite(raw):
            raw = -out.u
        return [(COMMAND, self._command_bytes), self._signals(stamp_ns, (
            phi_d, phi_dot_d, phi_ddot_d, out.error, out.error_rate, out.s, out.p_hat, out.gain,
            out.u_hat, out.u, raw, delta_l, out.f_hat), law.adaptive_vector)]

    # the watchdog and the switches --------------------------------------------------------
    def watchdog(self) -> Outgoing:
        """The watchdog's check (every watchdog_timeout / WATCHDOG_CHECKS): on a trip, a warning,
        the `watchdog_trip` event and the first stale zero; else nothing."""
        now = self._clock()
        timebase = self.timebase
        if not timebase.check(now):
            return []
        silence = timebase.silence(now)
        self.take_queued_window()  # stale: windows are taken as they come (no one waits here)
        self._emit("watchdog_trip", silence=silence, trips=timebase.trips)
        if self._throttle.ready("stale"):
            self._warn(f"no measurement answered for {silence * 1e3:.1f} ms (watchdog_timeout "
                       f"{self.watchdog_timeout * 1e3:.1f} ms): commanding delta_l = 0 until "
                       f"measurements return ({timebase.trips} trips)")
        return self.stale_tick()

    def stale_tick(self) -> Outgoing:
        """Stale: delta_l = 0, stamped with the last answered measurement's stamp (the node's
        clock before any): a driver applies the newest command whatever its stamp, while a
        lockstep plant, waiting for the answer to a newer sample, can never take a stale zero
        for that answer. Not stale: nothing (the node stops its stale timer)."""
        if not self.timebase.stale:
            return []
        stamp_ns = self.timebase.answered_ns if self.timebase.answered_ns >= 0 else self._ros_now()
        self.commands_published += 1
        nan = math.nan
        return [(COMMAND, self.command_layout.encode(stamp_ns, (0.0,))),
                self._signals(stamp_ns, (nan,) * 10 + (nan, 0.0, nan), tuple(self.law.adaptive_vector))]

    def zero(self, stamp_ns: int | None = None) -> Outgoing:
        """delta_l = 0, stamped `stamp_ns` (None: the last answered measurement's stamp, the
        node's clock before any)."""
        if stamp_ns is None:
            answered = self.timebase.answered_ns
            stamp_ns = answered if answered >= 0 else self._ros_now()
        self.commands_published += 1
        return [(COMMAND, self.command_layout.encode(stamp_ns, (0.0,)))]

    def set_output(self, enabled: bool) -> str:
        """~/enable_output: false sends delta_l = 0 with the adaptation frozen; true resumes
        from 0 under the rate limit. Returns what a person reads."""
        self.output_enabled = enabled
        if not enabled:
            self.law.last_command = 0.0
        return output_text(enabled)

    def reset_adaptation(self) -> str:
        """~/reset_adaptation: P_hat = 0. Returns what a person reads."""
        self.law.adaptive_vector = [0.0] * self.law.partition.size
        return f"adaptive vector P_hat reset to 0 ({self.law.partition.size} rules)"

    def reconfigure(self, config: AfsmcConfig) -> None:
        """New gains, applied with AfsmcController.configure before the next step."""
        self._pending = config

    # figures ------------------------------------------------------------------------------
    def _signals(self, stamp_ns: int, law: tuple[float, ...], adaptive_vector) -> tuple[str, bytes]:
        """controller_state: the law's 13 signals, the counters, then P_hat."""
        self.states_published += 1
        return (CONTROLLER_STATE, self._state_layout.encode(
            stamp_ns, (*law, *self.signal_counters(), *adaptive_vector)))

    def signal_counters(self) -> tuple[float, ...]:
        """controller_state's values between f_hat and P_hat_0, in SIGNALS order (rebuilt only
        when one of them changed: each sample's controller_state carries them)."""
        measured, windows, timebase = self.measurement_rejections, self.window_rejections, self.timebase
        key = (measured.total, windows.total, timebase.stale, timebase.trips, self.output_enabled,
               self.uncovered_measurements, self.reference.fallbacks)
        if key != self._counters_key:
            self._counters_key, self._counters = key, self._build_signal_counters()
        return self._counters

    def _build_signal_counters(self) -> tuple[float, ...]:
        measured, windows = self.measurement_rejections, self.window_rejections
        kinds = measured.counts
        return (float(measured.total), *(float(kinds[k]) for k in REJECTION_KINDS),
                float(self.timebase.stale), float(self.timebase.trips), float(self.output_enabled),
                *(float(kinds[k]) for k in MEASUREMENT_KINDS if k not in REJECTION_KINDS),
                float(windows.total), *windows.values(),
                float(self.uncovered_measurements), float(self.reference.fallbacks))

    def counters(self) -> dict[str, Any]:
        """What the `exit` status event carries: commands, controller_states, watchdog_trips,
        rejected_measurements, rejected_windows, the rejections by kind (rejected_<kind>),
        uncovered_measurements, window_fallbacks."""
        measured, windows = self.measurement_rejections, self.window_rejections
        return {"commands": self.commands_published, "controller_states": self.states_published,
                "watchdog_trips": self.timebase.trips, "rejected_measurements": measured.total,
                **{f"rejected_{kind}": measured.counts[kind] for kind in MEASUREMENT_KINDS},
                "rejected_windows": windows.total,
                **{f"rejected_{kind}": windows.counts[kind] for kind in WINDOW_KINDS},
                "uncovered_measurements": self.uncovered_measurements,
                "window_fallbacks": self.reference.fallbacks}

    def summary(self) -> str:
        """The exit line: rejected inputs by kind, waits, watchdog trips, messages sent."""
        c = self.counters()
        return (f"{self.measurement_rejections.summary()}, {self.window_rejections.summary()}, "
                f"{c['uncovered_measurements']} measurements waited for a reference window, "
                f"{c['window_fallbacks']} answered from an older window, "
                f"{c['watchdog_trips']} watchdog trips; published {c['commands']} "
                f"commands and {c['controller_states']} controller_state")

    def health(self, answering: bool, period: float,
               extra: Mapping[str, int] = {}) -> Health:  # noqa: B006
        """The watchdog (ERROR while stale), rejections by kind since the last call (`period`
        s ago), the adaptation state. `extra`: more figures."""
        measured, windows, timebase = self.measurement_rejections, self.window_rejections, self.timebase
        p_hat = self.law.adaptive_vector
        values: dict[str, float | int | str] = {
            "commands_published": self.commands_published, "stale": int(timebase.stale),
            "watchdog_trips": timebase.trips, "output_enabled": int(self.output_enabled),
            "rejected_measurements": measured.total,
            **{f"rejected_{kind}": measured.counts[kind] for kind in MEASUREMENT_KINDS},
            "rejected_windows": windows.total,
            **{f"rejected_{kind}": windows.counts[kind] for kind in WINDOW_KINDS},
            "uncovered_measurements": self.uncovered_measurements,
            "P_hat_max_abs": max((abs(v) for v in p_hat), default=0.0),
            **{f"P_hat_{r}": v for r, v in enumerate(p_hat)}, **extra}
        new_rejections = measured.total - self._reported_rejections
        self._reported_rejections = measured.total
        if not answering:
            return Health(Level.OK, "inactive: answering no measurement", values)
        if timebase.stale:
            silence = timebase.silence(self._clock())
            return Health(Level.ERROR, f"stale: no measurement answered for {silence * 1e3:.0f} ms; "
                                       "commanding delta_l = 0", values)
        if new_rejections:
            return Health(Level.WARN, f"{new_rejections} measurements rejected in the last "
                                      f"{period:g} s ({measured.summary()})", values)
        if not timebase.armed:
            return Health(Level.OK, "active: waiting for measurements", values)
        return Health(Level.OK, "answering measurements", values)


def output_text(enabled: bool) -> str:
    """What ~/enable_output answers."""
    return ("output enabled: the law's command is sent" if enabled else
            "output disabled: delta_l = 0 is sent, the adaptation is frozen")
