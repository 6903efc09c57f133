"""Which reference windows the controller takes, from which publisher, and which one covers a
measurement's stamp (ROS-free: plain calls on the windows' CDR bytes, stamps in integer ns).

Accepted: a window (a trajectory_msgs/JointTrajectory, see `afsmc_common.codec.decode_window`)
that names the joint `joint_name`, has at least 2 points at strictly increasing times, and
whose values are finite and within `ReferenceBounds`: |phi_d| <= phi [rad], |phi_dot_d| <=
phi_dot [rad/s], |phi_ddot_d| <= phi_ddot [rad/s^2]. Anything else is rejected and counted:
"window_malformed", "window_joint", "window_bounds" (a value NaN, infinite or beyond its bound).

Publisher: rclpy on Jazzy hands a subscription no publisher GID; every message carries its
publisher's DDS publication sequence number instead, counted 1, 2, 3, ... by each publisher on
its own. A window continues the latched publisher when its number is above the last one taken
from it by at most `WINDOW_GAP` (windows the depth-1 subscription dropped) and no other
publisher's last window (of the last `OTHER_STREAMS` kept) has a number it continues more
closely; only an accepted window moves that number on. So a flood of junk whose numbers sweep
past ours takes no latch, and another reference node's windows are known by the one before.
And a window by those numbers must agree with the latched publisher's newest one where both
have a sample (phi_d and phi_dot_d to 1e-9 relative: consecutive windows of one orbit_reference
repeat their samples exactly, a live switch included, which starts at the new window's first
sample): another reference node whose count matches ours, with other parameters, is told
apart by its values (where they do not overlap, by which was heard last), and one with the
same parameters gives the same reference. The controller
latches onto the publisher of the first accepted window that covers a measurement: before any
measurement needs one, the newest valid window of every publisher is kept. Latched, a window of
another publisher is rejected as "window_foreign" (counted without being decoded: a flood of
them costs nothing), its bytes kept. The latched publisher is gone when none of its windows
covers a measurement's stamp; then the newest window of another publisher that has sent at
least 2 windows in a row (a stream, not one stray message) and covers the stamp is taken, and
that publisher latched (a restarted reference node); if none covers, nothing does.

Coverage: `window_for(stamp)` returns the newest of the latched publisher's last `HISTORY`
accepted windows that covers the stamp (an older one when the newest does not: a delayed
measurement, or a reference pushed back in time; counted in `fallbacks`), else None. A window
that does not cover a stamp is never used for it: with none the controller waits (and its
watchdog commands delta_l = 0).
"""

from __future__ import annotations

from bisect import bisect_left
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from afsmc_common.codec import WindowError, decode_window
from afsmc_common.reference_window import ReferenceWindow

from .rejections import Rejections
from .timebase import NS, continues, nearest

#: accepted windows of the latched publisher kept for delayed measurements
HISTORY = 8
#: the most sequence numbers the latched reference publisher may skip between two windows (the
#: depth-1 subscription keeps the newest; a stream that skipped more is taken as another
#: publisher's, and taken back once the windows in hand cover no more)
WINDOW_GAP = 3
#: other publishers' streams remembered (for a handover)
OTHER_STREAMS = 4
#: windows in a row another publisher must have sent before it may take over
STREAM_WINDOWS = 2
#: `ReferenceSupervisor._claim`'s answers
NOT_OURS, OURS, SAME_NUMBER, SAME_NUMBER_SINCE = 0, 1, 2, 3
#: a window of the latched publisher's numbers must agree with its newest one where both have
#: a sample: |phi_d|, |phi_dot_d| differences at most this times (1 + |value|)
AGREEMENT = 1e-9
#: sample times of a window tried for one that the newest window has too
COMMON_TRIES = 16


@dataclass(frozen=True)
class ReferenceBounds:
    """The largest reference values a window may carry: |phi_d| <= phi [rad], |phi_dot_d| <=
    phi_dot [rad/s], |phi_ddot_d| <= phi_ddot [rad/s^2] (each > 0)."""

    phi: float = 100.0
    phi_dot: float = 1000.0
    phi_ddot: float = 1.0e5

    def __post_init__(self) -> None:
        for name in ("phi", "phi_dot", "phi_ddot"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 < value < float("inf")):
                raise ValueError(f"reference_{name}_bound must be finite and > 0, got {value}")

    def violation(self, window: ReferenceWindow) -> str | None:
        """Why `window` is out of bounds (its values finite), else None."""
        for name, largest, bound, unit in zip(("phi_d", "phi_dot_d", "phi_ddot_d"), window.largest(),
                                              (self.phi, self.phi_dot, self.phi_ddot),
                                              ("rad", "rad/s", "rad/s^2")):
            if largest > bound:  # largest: max |value| (finite: checked on decoding)
                return f"|{name}| reaches {largest:.6g} {unit}, beyond its bound {bound:g} {unit}"
        return None


@dataclass
class _Stream:
    """Another publisher's windows: its last sequence number, how many in a row, the newest."""

    seq: int | None
    count: int
    data: bytes | None = None             # the newest window's bytes, not decoded yet
    window: ReferenceWindow | None = None  # ... or decoded and valid
    order: int = 0                         # when its newest came (larger: later)


class ReferenceSupervisor:
    """Accepts reference windows and answers which one covers a stamp (module docstring)."""

    def __init__(self, joint_name: str, bounds: ReferenceBounds, rejections: Rejections,
                 inform: Callable[[str], None] | None = None) -> None:
        self.joint_name = joint_name
        self.bounds = bounds
        self.rejections = rejections
        self._inform = inform or (lambda text: None)
        self._history: deque[ReferenceWindow] = deque(maxlen=HISTORY)
        self._latched = False
        self._seq: int | None = None
        self._others: list[_Stream] = []
        self._order = 0           # counts the windows heard (a stream's `order`: when)
        self._latched_order = 0   # ... when the latched publisher's last accepted came
        self.fallbacks = 0    # stamps answered from an older window: the newest did not cover
        self.handovers = 0    # another publisher taken once the latched one no longer covered

    # windows ------------------------------------------------------------------------------
    def offer(self, data: bytes, seq: int | None) -> None:
        """A window's CDR bytes from the publisher numbering it `seq` (None: unknown)."""
        claim = self._claim(seq) if self._latched and continues(self._seq, seq, WINDOW_GAP) else 0
        if claim:
            window = self._accept(data, count=claim != SAME_NUMBER_SINCE)
            if window is None:  # (a rejected one moves nothing: junk sweeping through the
                if claim == SAME_NUMBER_SINCE:  # numbers steals no latch)
                    self.rejections.reject("window_foreign", lambda: (
                        f"unusable, numbered {seq} like another publisher's next"))
                    self._remember(seq, data=data)
                return
            parted = self._parts_from_ours(window)
            if parted is False or (parted is None and claim != SAME_NUMBER_SINCE):
                self._seq = seq if seq is not None else self._seq
                self._order += 1
                self._latched_order = self._order
                self._history.append(window)
                return
            where = ("nowhere overlaps the reference's to tell" if parted is None else
                     f"its values part from the reference's at t = {parted / NS} s")
            self.rejections.reject("window_foreign", lambda: (
                f"another publisher's window with numbers like ours: {where} (sequence number "
                f"{seq}, the controller's publisher is at {self._seq})"))
            self._remember(seq, window=window)
            return
        if self._latched:
            self.rejections.reject("window_foreign", lambda: (
                f"from another publisher of the reference (sequence number {seq}, the "
                f"controller's publisher is at {self._seq})"))
            self._remember(seq, data=data)
        else:  # nothing latched yet: the newest valid window of each publisher waits for use
            window = self._accept(data)
            if window is not None:
                self._remember(seq, window=window)

    def _claim(self, seq: int | None) -> int:
        """Whether a window numbered `seq`, which continues ours, is ours: OURS when no other
        publisher's last window has a number it continues as closely; NOT_OURS when one's
        continues it more closely; SAME_NUMBER when one's does as closely but ours came since,
        SAME_NUMBER_SINCE when it came since ours (two nodes counting alike: the window is ours
        if it agrees with our newest where they overlap, and, when they do not overlap, in the
        first case only)."""
        if seq is None or self._seq is None:
            return OURS
        step = seq - self._seq
        alike = [stream for stream in self._others
                 if stream.seq is not None and 0 < seq - stream.seq <= step]
        if not alike:
            return OURS
        if any(seq - stream.seq < step for stream in alike):
            return NOT_OURS
        return SAME_NUMBER if all(s.order < self._latched_order for s in alike) else SAME_NUMBER_SINCE

    def _parts_from_ours(self, window: ReferenceWindow) -> int | bool | None:
        """The first time [ns] where `window` and the latched publisher's newest window both
        have a sample, if their phi_d or phi_dot_d differ there (by more than
        AGREEMENT * (1 + |value|)); False if they agree there; None if there is no such time
        (e.g. the reference's clock went back)."""
        if not self._history:
            return None
        ours = self._history[-1]
        start, end = max(window.times_ns[0], ours.times_ns[0]), min(window.end_ns, ours.end_ns)
        times, our_times = window.times_ns, ours.times_ns
        first = bisect_left(times, start)
        for i in range(first, min(first + COMMON_TRIES, len(times))):
            t = times[i]
            if t > end:
                break
            k = bisect_left(our_times, t)
            if k < len(our_times) and our_times[k] == t:
                for theirs, mine in ((window.phi[i], ours.phi[k]), (window.phi_dot[i], ours.phi_dot[k])):
                    if abs(theirs - mine) > AGREEMENT * (1.0 + abs(mine)):
                        return t
                return False
        return None

    def _accept(self, data: bytes, count: bool = True) -> ReferenceWindow | None:
        """Decode and check a window; return None (counted by kind if `count`) if it is not
        usable."""
        try:
            window = decode_window(data, self.joint_name)
        except WindowError as error:
            if count:
                kind = {"joint": "window_joint", "nonfinite": "window_bounds"}.get(
                    error.kind, "window_malformed")
                self.rejections.reject(kind, str(error))
            return None
        violation = self.bounds.violation(window)
        if violation is not None:
            if count:
                self.rejections.reject("window_bounds", violation)
            return None
        return window

    def _remember(self, seq: int | None, data: bytes | None = None,
                  window: ReferenceWindow | None = None) -> None:
        """Keep another publisher's newest window: the stream it continues, else a new one
        (the least recent forgotten)."""
        self._order += 1
        index = nearest(seq, [stream.seq for stream in self._others], WINDOW_GAP)
        if index is not None:
            stream = self._others[index]
            stream.seq, stream.count, stream.order = seq, stream.count + 1, self._order
            stream.data, stream.window = data, window
            return
        if len(self._others) >= OTHER_STREAMS:
            self._others.remove(min(self._others, key=lambda s: s.order))
        self._others.append(_Stream(seq, 1, data, window, self._order))

    # coverage -----------------------------------------------------------------------------
    def window_for(self, stamp_ns: int) -> ReferenceWindow | None:
        """The window to sample at `stamp_ns`: one that covers it (module docstring), or None."""
        newest = True
        for window in reversed(self._history):
            if window.covers(stamp_ns):
                self.fallbacks += not newest
                return window
            newest = False
        return self._take_over(stamp_ns)

    def _take_over(self, stamp_ns: int) -> ReferenceWindow | None:
        """The latched publisher (if any) covers nothing at `stamp_ns`: latch onto another whose
        newest window covers it (a stream of STREAM_WINDOWS, once a publisher was latched)."""
        needed = STREAM_WINDOWS if self._latched else 1
        for stream in sorted(self._others, key=lambda s: -s.order):
            if stream.count < needed:
                continue
            window = stream.window
            if window is None and stream.data is not None:
                try:  # counted as foreign when it came: not again
                    window = decode_window(stream.data, self.joint_name)
                except WindowError:
                    window = None
                if window is not None and self.bounds.violation(window) is not None:
                    window = None
                stream.data, stream.window = None, window
            if window is None or not window.covers(stamp_ns):
                continue
            was_latched = self._latched
            self._others.remove(stream)
            self._history.clear()
            self._history.append(window)
            self._latched, self._seq, self._latched_order = True, stream.seq, stream.order
            if was_latched:
                self.handovers += 1
                self._inform(f"the reference's publisher covers t = {stamp_ns / NS} s no more: "
                             f"taking another's ({stream.count} windows in a row, the newest "
                             f"[{window.times_ns[0] / NS}, {window.end_ns / NS}] s)")
            return window
        return None

    def why_uncovered(self, stamp_ns: int) -> str:
        """One line on why no window covers `stamp_ns`."""
        t = stamp_ns / NS
        if not self._latched:
            return f"no reference window covers t = {t} s yet: waiting for orbit_reference"
        if not self._history:
            return (f"no reference window covers t = {t} s: the reference's publisher sent none "
                    "usable")
        newest = self._history[-1]
        foreign = self.rejections.counts["window_foreign"]
        return (f"no reference window covers t = {t} s (the reference's newest spans "
                f"[{newest.times_ns[0] / NS}, {newest.end_ns / NS}] s"
                + (f"; {foreign} windows of other publishers rejected" if foreign else "") + ")")
