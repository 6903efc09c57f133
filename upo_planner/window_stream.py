"""The reference node's stream without ROS: which window is due at a time, where it starts, its
samples (cached by absolute sample index, checked against BOUNDS), live switches and the
fallback of a window that leaves the bounds (ROS-free: plain calls, times in integer ns, windows
as the CDR bytes of afsmc_common.codec.encode_window).

`WindowStream` is built from the node's parameters (`reference_type`, its options, `window`,
`publish_period`, `sample_period`, `transition`, `clock_restart_after`). Its methods are what the
node's callbacks forward to:

* `take(now_ns, listening)`: a time (/clock, a joint_states stamp or the system clock) through
  the clock supervisor (`upo_planner.clock_supervisor`); returns the window to publish when one
  is due (`due`), else None.
* `switch(current, changes, now_ns)`: a live change of the reference parameters, checked over
  its blend and first window (ValueError with the reason when refused); returns the window that
  carries the switch, when one is due at once.
* `reverted`: after a window left the bounds and the stream went back to the reference before
  the last switch, the parameters the node sets back (then None again).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from typing import Any

from afsmc_common.codec import encode_window
from afsmc_common.health import Health, Level
from afsmc_common.parameters import check_finite
from afsmc_common.stamps import LATEST_STAMP_NS, time_from_nanoseconds, whole_nanoseconds
from afsmc_common.throttle import Throttle

from .clock_supervisor import ClockSupervisor, ClockVerdict
from .node_parameters import BOUNDS, LIVE_PARAMETERS, MAX_WINDOW_POINTS, reference_options
from .reference import OrbitReference, ReferenceBounds, ReferenceOutOfBounds, reference_from_spec
from .upo_reference import SwitchingReference

#: how much of a switch's blend is checked before it is taken [s], beside the first window
SWITCH_CHECK_SPAN = 5.0
#: the most samples of a blend that are checked (beyond the first window, evenly spread)
SWITCH_CHECK_POINTS = 10_000
#: wall time between two warnings of one kind [s]
WARN_PERIOD = 5.0

Samples = dict[int, tuple[float, float, float]]


def checked_samples(reference: OrbitReference, indices: range, sample_ns: int,
                    bounds: ReferenceBounds = BOUNDS) -> Samples:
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

    def check_period_ns(self) -> int:
        """How often system time is checked: the publish period, or a quarter window when the
        middle of a window comes before the next periodic one (publish_period > window / 2)."""
        if 2 * self.publish_ns > self.window_ns:
            return max(min(self.publish_ns, self.window_ns // 4), self.sample_ns)
        return self.publish_ns


def restart_after_ns(seconds: float) -> int:
    """clock_restart_after [s] in whole ns (ValueError unless finite and > 0)."""
    if not (math.isfinite(seconds) and seconds > 0.0):
        raise ValueError(f"clock_restart_after must be > 0 s, got {seconds}")
    return max(round(seconds * 1e9), 1)


def build_reference(values: Mapping[str, Any]) -> OrbitReference:
    """The reference the parameters name (ValueError for reference_type none)."""
    kind = values["reference_type"]
    reference = reference_from_spec({"type": kind, **reference_options(kind, values)})
    if reference is None:
        raise ValueError("reference_type none streams nothing; name a reference")
    return reference


def checked_transition(value: Any) -> float:
    transition = float(value)
    if not (math.isfinite(transition) and transition > 0.0):
        raise ValueError(f"transition must be > 0 s, got {value}")
    return transition


class WindowStream:
    """Windows of one (switching) reference ahead of a clock (see the module docstring).

    `values` are the node's parameters; `clock_ns` steady wall time [ns] (the clock
    supervisor's restart rule); `info` and `warn` get the lines a person reads."""

    def __init__(self, values: Mapping[str, Any], *, clock_ns: Callable[[], int] = time.monotonic_ns,
                 wall: Callable[[], float] = time.monotonic,
                 info: Callable[[str], None] = lambda text: None,
                 warn: Callable[[str], None] = lambda text: None) -> None:
        self.joint_name = values["joint_name"]
        self.timing = WindowTiming(values["window"], values["publish_period"], values["sample_period"])
        self._latest_ns = LATEST_STAMP_NS - self.timing.window_ns  # the latest window start
        base = build_reference(values)
        transition = checked_transition(values["transition"])
        # live switches are scheduled on this (one entry: exactly the base reference's samples)
        self.reference = SwitchingReference([{"at": 0.0, "reference": base}], transition)
        self._cache: Samples = self._check(self.reference, base, 0)
        self.clock_supervisor = ClockSupervisor(
            restart_after_ns(values["clock_restart_after"]), tolerance_ns=self.timing.sample_ns,
            latest_ns=self._latest_ns)
        self._clock_ns, self._wall, self._info, self._warn_line = clock_ns, wall, info, warn
        #: the reference and parameters before the last switch (what a failing window goes back to)
        self._previous: tuple[SwitchingReference, dict] | None = None
        self.reverted: dict | None = None
        self.last_start_ns: int | None = None
        self._middle_ns = 0
        self.now_ns: int | None = None  # the newest time taken
        self.windows_published = 0
        self.windows_refused = 0    # windows not published: the reference left its bounds
        self.callback_errors = 0    # errors a callback met (counted, warned; the node goes on)
        self.malformed_clock = 0    # time messages that do not decode
        self._throttle = Throttle(WARN_PERIOD, wall)
        self._warn_counts: dict[str, int] = {}  # kind -> how many so far (warned or not)

    # checks -------------------------------------------------------------------------------
    def _check(self, streamed: OrbitReference, new: OrbitReference, at_ns: int,
               transition: float = 0.0) -> Samples:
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

    def _checked_from(self, reference: OrbitReference, at_ns: int, transition: float = 0.0) -> Samples:
        """Check `reference` from `at_ns` on against BOUNDS (ReferenceOutOfBounds else): the
        window that starts there, every sample, and the rest of a blend of `transition` s (up to
        SWITCH_CHECK_SPAN s, at most SWITCH_CHECK_POINTS samples of it); return the first
        window's samples (what the next window streams)."""
        sample_ns, samples = self.timing.sample_ns, self.timing.samples
        first = at_ns // sample_ns
        window = checked_samples(reference, range(first, first + samples + 1), sample_ns)
        span = round(min(transition, SWITCH_CHECK_SPAN) * 1e9) // sample_ns
        if span > 0:
            stride = max(span // SWITCH_CHECK_POINTS, 1)
            checked_samples(reference, range(first + samples, first + samples + span + 1, stride),
                            sample_ns)
        return window

    # the stream ---------------------------------------------------------------------------
    def restart(self) -> None:
        """The first window goes out at the next time taken (activate)."""
        self.last_start_ns = None

    def due(self, now_ns: int, listening: Callable[[], bool]) -> bool:
        """True when a new window is due at `now_ns`: none yet (once `listening()`: every
        subscriber the node waits for is there), the time went back (a restart the clock
        supervisor took), a publish period has passed, or the middle of the last window is
        reached."""
        last = self.last_start_ns
        if last is None:
            return listening()
        if now_ns < last:
            return True
        return now_ns - last >= self.timing.publish_ns or now_ns >= self._middle_ns

    def take(self, now_ns: int, listening: Callable[[], bool]) -> bytes | None:
        """Take the time `now_ns` through the clock supervisor; the window to publish when one
        is due, else None."""
        supervisor = self.clock_supervisor
        verdict = supervisor.take(now_ns, self._clock_ns())
        t = time_from_nanoseconds(now_ns)
        if verdict is ClockVerdict.RESTART:
            self._info(f"the clock went back to t = {t} s and nothing newer came for "
                       f"{supervisor.restart_after_ns / 1e9:g} s: a restart, streaming from there")
        elif verdict is ClockVerdict.BACKWARDS:
            self.warn("backwards", f"ignoring /clock t = {t} s, behind the newest t = "
                      f"{time_from_nanoseconds(supervisor.newest_ns)} s (a foreign clock?): the "
                      "windows do not go back")
        elif verdict is ClockVerdict.OUT_OF_RANGE:
            self.warn("out_of_range", f"ignoring /clock t = {t} s: no window from there can be stamped")
        if not verdict.taken:
            return None
        self.now_ns = now_ns
        return self.window(now_ns) if self.due(now_ns, listening) else None

    def window_start(self, now_ns: int) -> int:
        """Return t_s = now rounded down to a multiple of sample_period [ns]."""
        return now_ns - now_ns % self.timing.sample_ns

    def window_samples(self, start_ns: int) -> tuple[list[float], list[float], list[float]]:
        """Return phi_d, phi_dot_d, phi_ddot_d at t_s + j * sample_period, j = 0..M
        (ReferenceOutOfBounds if one leaves BOUNDS); samples before t_s leave the cache."""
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

    def window(self, now_ns: int) -> bytes | None:
        """The window that starts at `now_ns` rounded down to the sample grid, or None: the same
        as the last, or one that leaves BOUNDS with nothing to go back to (see `_fall_back`)."""
        start_ns = self.window_start(max(now_ns, 0))
        if start_ns == self.last_start_ns:
            return None
        try:
            phi, phi_dot, phi_ddot = self.window_samples(start_ns)
        except ReferenceOutOfBounds as error:
            if not self._fall_back(start_ns, error):
                return None
            phi, phi_dot, phi_ddot = self.window_samples(start_ns)
        self.last_start_ns = start_ns
        self._middle_ns = start_ns + self.timing.window_ns // 2
        self.windows_published += 1
        return encode_window(start_ns, self.joint_name, self.timing.offsets_ns, phi, phi_dot, phi_ddot)

    def _fall_back(self, start_ns: int, error: ReferenceOutOfBounds) -> bool:
        """The window from `start_ns` leaves BOUNDS: go back to the reference before the last
        switch (its parameters in `reverted`) and return True, or, with none, count it and
        return False."""
        t = time_from_nanoseconds(start_ns)
        if self._previous is None:
            self.windows_refused += 1
            self.warn("bounds", f"no window from t = {t} s: {error}")
            return False
        reference, values = self._previous
        self._previous = None
        self.reference = reference
        self._cache.clear()
        self.reverted = values
        self._warn_line(f"the window from t = {t} s left the bounds ({error}): back to "
                        f"{reference!r}, parameters {values}")
        return True

    # live changes -------------------------------------------------------------------------
    def switch(self, current: Mapping[str, Any], changes: Mapping[str, Any],
               now_ns: int) -> bytes | None:
        """Switch to the reference of `current | changes` (LIVE_PARAMETERS) from the start of the
        sample at `now_ns` (the newest time taken, if any), blended over `transition` s;
        ValueError with the reason when it cannot be built or leaves BOUNDS over its blend and
        first window. Returns the window that carries the switch when one went out before."""
        values = {**current, **changes}
        try:
            transition = checked_transition(values["transition"])
            if set(changes) == {"transition"}:
                self.reference.default_transition = transition
                return None
            new = build_reference(values)
            now_ns = self.now_ns if self.now_ns is not None else now_ns
            at_ns = self.window_start(min(max(now_ns, 0), self._latest_ns))
            candidate = self.reference.switched(time_from_nanoseconds(at_ns), new, transition)
            window = self._check(candidate, new, at_ns, transition)
        except Exception as error:  # noqa: BLE001 - any failure to build or check it is a refusal
            raise ValueError(f"cannot switch to {dict(changes)}: {' '.join(str(error).split())}") \
                from error
        self._previous = (self.reference, {name: current[name] for name in LIVE_PARAMETERS})
        self.reference = candidate
        first = at_ns // self.timing.sample_ns
        for index in [i for i in self._cache if i >= first]:
            del self._cache[index]  # samples from the switch on are the new reference's
        self._cache.update(window)
        self._info(f"switching to {new!r} at t = {time_from_nanoseconds(at_ns)} s over {transition:g} s")
        if self.last_start_ns is None:
            return None
        self.last_start_ns = None  # due at once: the next window carries the switch
        return self.guarded(lambda: self.window(now_ns))

    # errors, warnings, figures ------------------------------------------------------------
    def guarded(self, work: Callable[[], bytes | None]) -> bytes | None:
        """Run a callback's work; an error it meets is counted and warned, never the node's end."""
        try:
            return work()
        except Exception as error:  # noqa: BLE001 - the stream outlives any one bad message
            self.callback_errors += 1
            self.warn("error", f"{type(error).__name__}: {' '.join(str(error).split())}")
            return None

    def malformed(self, text: str) -> None:
        """A time message that does not decode: counted and warned."""
        self.malformed_clock += 1
        self.warn("malformed", text)

    def warn(self, kind: str, text: str) -> None:
        """Warn of `kind` at once, then at most every WARN_PERIOD s, with the count so far."""
        count = self._warn_counts[kind] = self._warn_counts.get(kind, 0) + 1
        if self._throttle.ready(kind):
            self._warn_line(f"{text} ({count} so far)" if count > 1 else text)

    def counters(self) -> dict[str, Any]:
        """What the `exit` status event carries: windows_published, windows_refused,
        callback_errors, malformed_clock and the clock supervisor's verdicts (clock_<verdict>)."""
        counts = self.clock_supervisor.counts
        return {"windows_published": self.windows_published, "windows_refused": self.windows_refused,
                "callback_errors": self.callback_errors, "malformed_clock": self.malformed_clock,
                **{f"clock_{verdict.name.lower()}": counts[verdict] for verdict in ClockVerdict}}

    def summary(self) -> str:
        """The exit line, from `counters()`."""
        c = self.counters()
        return (f"{c['windows_published']} windows published, {c['windows_refused']} refused (out "
                f"of bounds); /clock: {c['clock_forward']} taken, {c['clock_restart']} restarts, "
                f"{c['clock_backwards']} backwards, {c['clock_late']} late, {c['clock_out_of_range']} "
                f"out of range, {c['malformed_clock']} malformed ignored; {c['callback_errors']} "
                "callback errors")

    def health(self, streaming: bool) -> Health:
        """Windows published and refused, the clock's verdicts, callback errors."""
        values = self.counters()
        if not streaming:
            return Health(Level.OK, "inactive: streaming no window", values)
        if self.windows_refused:
            return Health(Level.WARN, f"{self.windows_refused} windows refused (out of bounds)", values)
        return Health(Level.OK, f"streaming {self.reference!r}", values)

