"""Which joint_states samples the controller answers: their content, their publisher, their time
base, and the watchdog over them (ROS-free: plain calls, stamps in integer ns, "now" in steady
seconds).

A sample passes three checks, in this order, and the first it fails names its rejection kind:

1. Content (`read_joint`, then the node's finiteness check): the joint `joint_name` is named
   (or no joint is, and the first entry is taken), the arrays are consistent, phi and phi_dot
   are finite.
2. Publisher (`TimeBase.admit`): the controller latches onto one publisher of joint_states. rclpy
   on Jazzy hands a subscription no publisher GID, but every message carries its publisher's
   DDS publication sequence number, which each publisher counts 1, 2, 3, ... on its own: a
   sample continues the latched publisher when its number is above the last one taken from it
   by at most `gap` (messages lost on the way), and no other publisher heard of late (the
   last `OTHER_PUBLISHERS` whose samples were rejected as foreign) has a last number it
   continues more closely (or as closely, and was heard since): a foreign publisher whose
   count sweeps past ours is known by its previous message. Any other is "foreign" while the
   latched publisher is alive, i.e. heard within the last `timeout` seconds. Once it has been silent
   that long it is gone (a killed driver), and any publisher may open a new time base (a
   restarted one). Without sequence numbers (an rmw that gives none: None) every sample counts
   as the latched publisher's, and only the stamps below decide.
3. Time base: the stamp answered last again is a re-send (`REPEAT`: no second adaptation step).
   A stamp newer than the last accepted by at most `timeout` continues the time base and is
   answered. Any other stamp of an alive publisher is held when it jumps ahead (more than
   `timeout` ahead of the last accepted: a publisher's own jump, or a stray whose sequence
   number happened to fit) and rejected at once as "backwards" when older. Once the publisher
   is gone, any other stamp, of any publisher, is held. A held sample (the "candidate") opens a
   new time base only when the next sample of the same publisher agrees: the same stamp again
   (as a plant re-sends its first sample until answered) or newer by at most `timeout`; that
   second sample is answered. A candidate that another sample overrides is rejected: "ahead"
   when newer than the time base allows, "backwards" when older than the last accepted, "lone"
   when there was no time base yet (or it fell within it, from another publisher). The rule
   holds from the very first sample: so one stray message never opens or takes over a time
   base, whenever it comes. A stream of them would (a bag played onto the live graph, once the
   plant is gone): by its stamps and numbers it is a restarted plant.

Watchdog (`TimeBase.check`, called every `check_period`): armed once two samples of a time base
have been answered; stale at the first check that finds `timeout - WATCHDOG_MARGIN *
check_period` (0.7 of the timeout) of steady time without an answered sample, so that the
node's first delta_l = 0 leaves within the timeout of the last sample, a fifth of it kept for
the sample's delivery and the check's own scheduling. A sample answered ends the stale period.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from enum import Enum
from typing import NamedTuple

from .rejections import Rejections

#: the watchdog checks the silence this many times per timeout
WATCHDOG_CHECKS = 10
#: stale from a silence of the timeout less this many check periods (see the module docstring)
WATCHDOG_MARGIN = 3
#: the most publication sequence numbers one publisher may skip between two of its samples
#: that the controller still takes for one stream (messages it rejected by content, or lost on
#: the way: a reliable stream loses none). Small, so that another publisher's count seldom
#: fits: two publishers at 1 kHz must have started within 10 ms of each other for that.
MEASUREMENT_GAP = 10
#: foreign publishers whose last number is remembered (see the module docstring)
OTHER_PUBLISHERS = 4
NS = 1_000_000_000


def continues(last_seq: int | None, seq: int | None, gap: int) -> bool:
    """True when publication sequence number `seq` may follow `last_seq` of one publisher:
    above it by 1 .. `gap` (either unknown: True)."""
    if last_seq is None or seq is None:
        return True
    return 0 < seq - last_seq <= gap


def nearest(seq: int | None, lasts: Sequence[int | None], gap: int) -> int | None:
    """The index of the number in `lasts` that `seq` continues by the smallest step (1 ..
    `gap`; the first of equals: list the most recently heard first), or None: which known
    publisher a message is most likely of (each publisher numbers its messages one by one, so
    the publisher that sent the one before is the closest)."""
    if seq is None:
        return None
    best, step = None, gap + 1
    for index, last in enumerate(lasts):
        if last is not None and 0 < seq - last < step:
            best, step = index, seq - last
    return best


def sequence_number(info: dict | None) -> int | None:
    """The publication sequence number of an rclpy message info dict (None where unknown)."""
    seq = (info or {}).get("publication_sequence_number")
    if not isinstance(seq, int) or seq <= 0 or seq >= 2 ** 64 - 1:
        return None
    return seq


def read_joint(names: Sequence[str], position: Sequence[float], velocity: Sequence[float],
               joint_name: str) -> tuple[float, float | None] | tuple[str, str]:
    """Return (phi, phi_dot or None) of `joint_name` in JointState arrays, else (kind, why).

    The joint is found by name (the first entry when the message names none); position and
    name must be of one length, velocity empty (an angle-only sensor: None) or of that length.
    """
    index = 0
    if len(names):
        if joint_name not in names:
            return "joint", f"no joint {joint_name!r} (names {list(names)})"
        index = list(names).index(joint_name)
    if (len(position) == 0 or (len(names) and len(position) != len(names))
            or (len(velocity) and len(velocity) != len(position)) or len(position) <= index):
        return "layout", (f"empty or mismatched arrays ({len(names)} names, {len(position)} "
                          f"positions, {len(velocity)} velocities)")
    return position[index], velocity[index] if len(velocity) else None


class Verdict(Enum):
    """What the node does with an admitted sample."""

    ANSWER = "answer"    # step the law (once a reference window covers the stamp)
    REPEAT = "repeat"    # the stamp accepted last, again: re-send its answer, no step
    HOLD = "hold"        # held as the first sample of a possible new time base: nothing yet
    REJECT = "reject"    # counted under its kind


class Admission(NamedTuple):
    verdict: Verdict
    #: ANSWER that opens a time base: the node restarts the rate observer (and, stale, the
    #: output from the delta_l = 0 it commanded)
    new_base: bool = False


class _Candidate(NamedTuple):
    stamp_ns: int
    seq: int | None


class TimeBase:
    """The measurement time base and the watchdog (see the module docstring).

    `timeout` [s] is the controller's watchdog_timeout: the steady time without an answered
    sample before stale, the silence after which the latched publisher is gone, and the most a
    stamp may be ahead of the last accepted one on one time base.
    """

    def __init__(self, timeout: float, rejections: Rejections, gap: int = MEASUREMENT_GAP) -> None:
        if not (math.isfinite(timeout) and timeout > 0.0):
            raise ValueError(f"watchdog_timeout must be > 0 s, got {timeout}")
        self.timeout = timeout
        self.timeout_ns = round(timeout * NS)
        self.check_period = timeout / WATCHDOG_CHECKS
        self.rejections = rejections
        self.gap = gap
        self.last_ns = -1          # the stamp accepted last on the time base (-1: no time base)
        self.answered_ns = -1      # the stamp answered last (-1: none on this time base)
        self.stale = False
        self.armed = False
        self.trips = 0
        self.repeated = 0          # re-sends of the stamp accepted last
        self.time_bases = 0        # time bases opened
        self._latched = False      # a publisher is latched (its sequence number below)
        self._seq: int | None = None
        self._heard = -math.inf    # steady time the latched publisher was last heard [s]
        self._answered_wall = 0.0  # steady time of the last answer [s]
        self._candidate: _Candidate | None = None
        #: (last number, steady time heard) of the foreign publishers heard of late
        self._others: list[tuple[int, float]] = []

    def alive(self, now: float) -> bool:
        """True while the latched publisher has been heard within the last `timeout` s."""
        return self._latched and now - self._heard < self.timeout

    def admit(self, stamp_ns: int, seq: int | None, now: float) -> Admission:
        """Decide on a sample of valid content stamped `stamp_ns` from the publisher numbering
        it `seq` (None: unknown), heard at steady time `now` [s]."""
        alive = self.alive(now)
        ours = self._latched and continues(self._seq, seq, self.gap) and self._closest_is_ours(seq)
        if not ours and alive:
            self._note_other(seq, now)
            self.rejections.reject("foreign", lambda: (
                f"t = {stamp_ns / NS} s from another publisher of joint_states (sequence number "
                f"{seq}, the controller's publisher is at {self._seq})"))
            return Admission(Verdict.REJECT)
        last = self.last_ns
        if ours:
            self._heard = now
            if stamp_ns == last:
                self._seq = seq if seq is not None else self._seq
                self.repeated += 1
                return Admission(Verdict.REPEAT)
            if last < stamp_ns <= last + self.timeout_ns:
                self._drop_candidate()
                self._seq = seq if seq is not None else self._seq
                self.last_ns = stamp_ns
                return Admission(Verdict.ANSWER)
            if stamp_ns < last and alive:
                self.rejections.reject("backwards", lambda: (
                    f"t = {stamp_ns / NS} s is older than the last accepted t = {last / NS} s"))
                return Admission(Verdict.REJECT)
        candidate = self._candidate
        if (candidate is not None and continues(candidate.seq, seq, self.gap)
                and candidate.stamp_ns <= stamp_ns <= candidate.stamp_ns + self.timeout_ns):
            self._candidate = None
            self._open(stamp_ns, seq, now)
            return Admission(Verdict.ANSWER, new_base=True)
        self._drop_candidate()
        self._candidate = _Candidate(stamp_ns, seq)
        return Admission(Verdict.HOLD)

    def _closest_is_ours(self, seq: int | None) -> bool:
        """No foreign publisher heard of late continues to `seq` more closely than ours (or as
        closely, heard since ours was)."""
        if not self._others:
            return True
        heard = sorted([(self._heard, self._seq, True), *((t, last, False) for last, t in self._others)],
                       key=lambda entry: -entry[0])
        index = nearest(seq, [last for _, last, _ in heard], self.gap)
        return index is None or heard[index][2]

    def _note_other(self, seq: int | None, now: float) -> None:
        """Remember the last number of a foreign publisher (the one it continues, else a new
        one in place of the least recent)."""
        if seq is None:
            return
        index = nearest(seq, [last for last, _ in self._others], self.gap)
        if index is not None:
            del self._others[index]
        self._others.append((seq, now))
        del self._others[:-OTHER_PUBLISHERS]

    def _open(self, stamp_ns: int, seq: int | None, now: float) -> None:
        """A new time base from `stamp_ns`, latched onto the publisher numbering it `seq` (the
        one latched before is remembered as another)."""
        if self._latched and self._seq is not None:
            self._note_other(self._seq, self._heard)
        self._others = [(last, t) for last, t in self._others if last != seq]
        self.last_ns = stamp_ns
        self.answered_ns = -1
        self.armed = False
        self._latched = True
        self._seq = seq
        self._heard = now
        self.time_bases += 1

    def _drop_candidate(self) -> None:
        candidate, self._candidate = self._candidate, None
        if candidate is None:
            return
        stamp_ns, last = candidate.stamp_ns, self.last_ns
        if last < 0:
            kind, where = "lone", "before any time base"
        elif stamp_ns < last:
            kind, where = "backwards", f"older than the last accepted t = {last / NS} s"
        elif stamp_ns > last + self.timeout_ns:
            kind, where = "ahead", (f"{(stamp_ns - last) / NS} s ahead of the last accepted "
                                    f"(at most {self.timeout} s)")
        else:
            kind, where = "lone", "from another publisher"
        self.rejections.reject(kind, f"a lone sample at t = {stamp_ns / NS} s, {where}, that "
                                     "no sample of its publisher followed")

    def answered(self, stamp_ns: int, now: float) -> None:
        """The sample stamped `stamp_ns` (admitted: ANSWER) was answered at steady time `now`:
        the watchdog is armed from the second answer of a time base, and a stale period ends."""
        self.armed = self.armed or self.answered_ns >= 0
        self.answered_ns = stamp_ns
        self._answered_wall = now
        self.stale = False

    def check(self, now: float) -> bool:
        """The watchdog's check at steady time `now`: True when it goes stale just now."""
        if not self.armed or self.stale:
            return False
        if now - self._answered_wall >= self.timeout - WATCHDOG_MARGIN * self.check_period:
            self.stale = True
            self.trips += 1
            return True
        return False

    def silence(self, now: float) -> float:
        """Steady time [s] since the last answer."""
        return now - self._answered_wall
