"""The controller's input supervisors on plain calls (no ROS): the measurement time base and its
watchdog (afsmc_controller.timebase), the reference windows (afsmc_controller.reference_supervisor),
the rejection counts, and ReferenceWindow's bounds.

Stamps are integer ns, "now" steady seconds; a publisher is its publication sequence numbers.
"""

from __future__ import annotations

import math
import subprocess
import sys

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from orbit_windows import window as orbit_window

from afsmc_common.codec import WindowError, decode_window, encode_window
from afsmc_common.reference_window import OutsideWindow, ReferenceWindow
from afsmc_common.signals import MEASUREMENT_KINDS, WINDOW_KINDS
from afsmc_controller.reference_supervisor import (
    HISTORY,
    WINDOW_GAP,
    ReferenceBounds,
    ReferenceSupervisor,
)
from afsmc_controller.rejections import Rejections
from afsmc_controller.timebase import (
    MEASUREMENT_GAP,
    TimeBase,
    Verdict,
    continues,
    read_joint,
    sequence_number,
)

MS = 1_000_000
TIMEOUT = 0.05  # watchdog_timeout [s]
ANSWER, REPEAT, HOLD, REJECT = Verdict.ANSWER, Verdict.REPEAT, Verdict.HOLD, Verdict.REJECT


def test_the_supervisors_import_no_ros():
    code = ("import sys, afsmc_controller.timebase, afsmc_controller.reference_supervisor; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'rosidl_runtime_py')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


# ---------------------------------------------------------------------------------------------
# rejections


def test_rejections_count_by_kind_and_warn_at_most_once_per_period():
    now = [0.0]
    lines: list[str] = []
    built = []

    def why() -> str:
        built.append(1)
        return "bad"
    rejections = Rejections(("a", "b"), "thing", warn=lines.append, period=2.0, clock=lambda: now[0])
    for _ in range(5):
        rejections.reject("a", why)
    rejections.reject("b", "other")
    now[0] = 2.0
    rejections.reject("a", why)
    assert rejections.counts == {"a": 6, "b": 1} and rejections.total == 7
    assert rejections.values() == (6.0, 1.0)
    assert len(lines) == 3 and len(built) == 2, "the text is built only for a warning"
    assert lines[0] == "rejecting a thing: bad (1 rejected, 1 of them a)"
    assert lines[-1] == "rejecting a thing: bad (7 rejected, 6 of them a)"
    assert rejections.summary() == "7 things rejected (a 6, b 1)"
    with pytest.raises(KeyError):
        rejections.reject("c", "no such kind")


# ---------------------------------------------------------------------------------------------
# the measurement time base


def _timebase(timeout: float = TIMEOUT) -> tuple[TimeBase, Rejections]:
    rejections = Rejections(MEASUREMENT_KINDS, "measurement")
    return TimeBase(timeout, rejections), rejections


class Plant:
    """A publisher of joint_states: each sample takes the next sequence number."""

    def __init__(self, timebase: TimeBase, first_seq: int = 1) -> None:
        self.timebase = timebase
        self.seq = first_seq - 1

    def send(self, stamp_ns: int, now: float, answer: bool = True) -> Verdict:
        """One sample; an admitted one is answered (as a covering window would let it be)."""
        self.seq += 1
        admission = self.timebase.admit(stamp_ns, self.seq, now)
        if admission.verdict is ANSWER and answer:
            self.timebase.answered(stamp_ns, now)
        return admission.verdict


def test_sequence_numbers():
    assert continues(None, 5, 10) and continues(5, None, 10)
    assert continues(5, 6, 10) and continues(5, 15, 10)
    assert not continues(5, 5, 10) and not continues(5, 4, 10) and not continues(5, 16, 10)
    assert sequence_number({"publication_sequence_number": 7}) == 7
    assert sequence_number({"publication_sequence_number": None}) is None
    assert sequence_number({"publication_sequence_number": 0}) is None  # unsupported by the rmw
    assert sequence_number({}) is None and sequence_number(None) is None


def test_read_joint_finds_the_joint_and_checks_the_arrays():
    assert read_joint(["pendulum"], [0.1], [0.2], "pendulum") == (0.1, 0.2)
    assert read_joint([], [0.1], [], "pendulum") == (0.1, None)  # unnamed, angle only
    assert read_joint(["motor", "pendulum"], [1.0, 0.1], [2.0, 0.2], "pendulum") == (0.1, 0.2)
    assert read_joint(["motor"], [0.1], [], "pendulum")[0] == "joint"
    for names, position, velocity in ((["pendulum"], [], []), (["pendulum"], [0.1, 0.2], []),
                                      (["pendulum"], [0.1], [0.1, 0.2]), ([], [], [])):
        assert read_joint(names, position, velocity, "pendulum")[0] == "layout"


def test_a_time_base_opens_on_two_agreeing_samples_from_the_first_on():
    timebase, rejections = _timebase()
    stray = Plant(timebase, first_seq=1)
    plant = Plant(timebase, first_seq=1)
    assert stray.send(9000 * MS, 0.0) is HOLD, "before any time base, a lone sample is held"
    assert plant.send(0, 0.1) is HOLD, "the plant's first sample overrides it"
    assert rejections.counts["lone"] == 1
    assert plant.send(0, 0.2) is ANSWER, "the first sample re-sent: a time base"
    assert timebase.time_bases == 1 and not timebase.armed
    assert plant.send(MS, 0.201) is ANSWER and timebase.armed, "two answered: armed"
    assert rejections.total == 1


def test_a_streaming_driver_opens_the_time_base_on_its_second_sample():
    timebase, _ = _timebase()
    plant = Plant(timebase)
    verdicts = [plant.send(k * MS, k * 1e-3) for k in range(5)]
    assert verdicts == [HOLD, ANSWER, ANSWER, ANSWER, ANSWER]


def test_a_sample_far_ahead_is_held_and_rejected_when_the_stream_goes_on():
    """Lockstep: one sample 0.4 s ahead (the plant's own count, or a stray whose number fits)
    is held, never answered; the plant's next samples are answered as if it had not come."""
    timebase, rejections = _timebase()
    plant = Plant(timebase)
    for k in (0, 0, 1, 2):
        plant.send(k * MS, 0.0)
    stray = timebase.admit(402 * MS, plant.seq + 3, 0.001)
    assert stray.verdict is HOLD
    assert [plant.send(k * MS, 0.002) for k in (3, 4, 5)] == [ANSWER] * 3
    assert rejections.counts["ahead"] == 1 and rejections.total == 1
    assert timebase.time_bases == 1 and timebase.answered_ns == 5 * MS


def test_a_publisher_that_jumps_ahead_and_goes_on_there_opens_a_new_time_base():
    timebase, rejections = _timebase()
    plant = Plant(timebase)
    for k in (0, 0, 1, 2):
        plant.send(k * MS, 0.0)
    assert plant.send(900 * MS, 0.01) is HOLD
    verdict = timebase.admit(901 * MS, plant.seq + 1, 0.011)
    assert verdict == (ANSWER, True)
    assert rejections.total == 0 and timebase.time_bases == 2


def test_an_alive_publisher_going_back_is_rejected_at_once():
    timebase, rejections = _timebase()
    plant = Plant(timebase)
    for k in (0, 0, 1, 2, 3):
        plant.send(k * MS, 0.0)
    assert plant.send(MS, 0.001) is REJECT and plant.send(MS, 0.002) is REJECT
    assert rejections.counts["backwards"] == 2
    assert plant.send(4 * MS, 0.003) is ANSWER


def test_the_stamp_answered_last_again_is_a_repeat():
    timebase, rejections = _timebase()
    plant = Plant(timebase)
    for k in (0, 0, 1):
        plant.send(k * MS, 0.0)
    assert [plant.send(MS, 0.001) for _ in range(3)] == [REPEAT] * 3
    assert timebase.repeated == 3 and rejections.total == 0


def test_another_publisher_is_foreign_while_the_plant_is_alive():
    """A second plant (or a bag played onto the graph) while the first one runs: its samples
    are rejected, even two that agree, even stamped on the time base; once the first has been
    silent for the timeout, the second may open a time base (a restart), and then the first
    one's late sample is foreign."""
    timebase, rejections = _timebase()
    plant = Plant(timebase, first_seq=1000)  # running for a second already
    other = Plant(timebase, first_seq=1)     # started since
    for k in (0, 0, 1, 2, 3):
        plant.send(1000 * MS + k * MS, 0.0)
    assert [other.send(0, 0.01), other.send(0, 0.02), other.send(1004 * MS, 0.03)] == [REJECT] * 3
    assert rejections.counts["foreign"] == 3
    # far ahead by numbers too: foreign (more than MEASUREMENT_GAP above the plant's)
    assert timebase.admit(1004 * MS, plant.seq + MEASUREMENT_GAP + 1, 0.04).verdict is REJECT
    assert plant.send(1004 * MS, 0.04) is ANSWER, "the plant's stream is untouched"
    # the plant dies: 0.05 s later its latch is gone, a restarted plant is taken on two samples
    assert timebase.alive(0.089) and not timebase.alive(0.0901)
    restarted = Plant(timebase, first_seq=1)
    assert restarted.send(0, 0.1) is HOLD
    assert restarted.send(0, 0.2) is ANSWER and timebase.time_bases == 2
    assert plant.send(1005 * MS, 0.21) is REJECT and rejections.counts["foreign"] == 5
    assert rejections.counts["backwards"] == 0


def test_without_sequence_numbers_the_stamps_alone_decide():
    timebase, rejections = _timebase()
    for stamp in (0, 0, MS, 2 * MS):
        verdict = timebase.admit(stamp, None, 0.0)
        if verdict.verdict is ANSWER:
            timebase.answered(stamp, 0.0)
    assert timebase.admit(0, None, 0.01).verdict is REJECT, "alive: backwards at once"
    assert timebase.admit(0, None, 0.02).verdict is REJECT, "... however often"
    assert rejections.counts["backwards"] == 2
    assert timebase.admit(0, None, 0.1).verdict is HOLD, "silent for the timeout: held"
    assert timebase.admit(0, None, 0.2) == (ANSWER, True)


def test_watchdog_arms_trips_and_a_sample_on_the_time_base_ends_the_stale_period():
    timebase, rejections = _timebase()
    plant = Plant(timebase)
    plant.send(1000 * MS, 0.0)
    plant.send(1000 * MS, 0.1)  # the first answer
    assert not timebase.check(10.0), "one answer: not armed (a plant re-sending its first)"
    plant.send(1001 * MS, 1.0)
    assert timebase.check_period == pytest.approx(0.005)
    assert not timebase.check(1.0 + 0.030), "30 ms of silence: not yet"
    assert timebase.check(1.0 + 0.0355), "35.5 ms (0.7 of the timeout): stale"
    assert timebase.stale and timebase.trips == 1 and not timebase.check(1.1), "one trip"
    # the samples went on (a stalled graph): the same time base, nothing restarts
    assert timebase.admit(1002 * MS, plant.seq + 1, 1.2) == (ANSWER, False)
    plant.seq += 1
    timebase.answered(1002 * MS, 1.2)
    assert not timebase.stale and timebase.time_bases == 1
    # stale again: a lone old sample, then one far ahead, are held and never answered; the
    # plant going on rejects them
    assert timebase.check(1.3)
    assert plant.send(500 * MS, 1.31) is HOLD and plant.send(9000 * MS, 1.32) is HOLD
    assert rejections.counts["backwards"] == 1, "the first, overridden"
    assert plant.send(1003 * MS, 1.33) is ANSWER and not timebase.stale
    assert rejections.counts["ahead"] == 1 and rejections.total == 2
    # stale, a streaming driver back after a long gap: held, then its second sample answered
    assert timebase.check(1.5)
    assert plant.send(2500 * MS, 1.6) is HOLD
    assert timebase.admit(2501 * MS, plant.seq + 1, 1.601) == (ANSWER, True)
    # stale until a sample is answered: one accepted but waiting (no reference) keeps it
    timebase.answered(2501 * MS, 1.601)
    plant.seq += 1
    plant.send(2502 * MS, 1.602)
    assert timebase.check(1.7)
    assert plant.send(2503 * MS, 1.71, answer=False) is ANSWER and timebase.stale


def test_a_held_candidate_of_another_publisher_does_not_open_a_time_base_with_ours():
    """Gone, a restarted plant's first sample is held; a stray of a third publisher
    overrides it, then the restarted plant's re-send is held again and its next one opens."""
    timebase, rejections = _timebase()
    plant = Plant(timebase)
    for k in (0, 0, 1, 2):
        plant.send(k * MS, 0.0)
    restarted = Plant(timebase, first_seq=1)
    stray = Plant(timebase, first_seq=500)
    assert restarted.send(0, 1.0) is HOLD
    assert stray.send(0, 1.01) is HOLD, "same stamp, another publisher: no agreement"
    assert restarted.send(0, 1.1) is HOLD
    assert restarted.send(0, 1.2) is ANSWER and timebase.time_bases == 2
    assert rejections.counts["backwards"] == 2  # the two overridden candidates, older than 2 ms


@settings(max_examples=300, deadline=None)
@given(steps=st.integers(min_value=5, max_value=60), at=st.integers(min_value=0, max_value=60),
       stamp=st.integers(min_value=0, max_value=10_000).map(lambda k: k * MS // 4),
       seq=st.one_of(st.none(), st.integers(min_value=1, max_value=100)))
def test_one_stray_sample_anywhere_never_changes_what_a_lockstep_stream_gets(steps, at, stamp, seq):
    """A lockstep plant (each sample re-sent until it is answered, then the next, 1 ms on)
    with one stray sample of any stamp and any sequence number slipped in anywhere: the plant's
    samples are answered in the same order as without the stray, and the stray is never
    answered, unless it cannot be told from the plant's next sample (its number unknown or
    within MEASUREMENT_GAP above the plant's last, its stamp one the time base takes)."""
    def run(with_stray: bool) -> tuple[list[int], bool]:
        timebase, _ = _timebase()
        plant = Plant(timebase)
        answered, stray_answered, sent, now = [], False, 0, 0.0
        for k in range(steps):
            for _ in range(5):  # re-sent every 0.1 s until answered
                if with_stray and sent == at:
                    stray_answered = timebase.admit(stamp, seq, now).verdict is ANSWER
                    if stray_answered:
                        timebase.answered(stamp, now)
                sent += 1
                verdict = plant.send(k * MS, now)
                if verdict is ANSWER:
                    answered.append(k * MS)
                if verdict is ANSWER or timebase.answered_ns == k * MS:
                    now += 1e-3
                    break
                now += 0.1
        return answered, stray_answered
    (clean, _), (disturbed, stray_answered) = run(False), run(True)
    assert clean == [k * MS for k in range(steps)]
    # the plant has sent `at` samples (numbers 1..at): a number just above them may be its next
    plant_like = seq is None or 0 < seq - at <= MEASUREMENT_GAP
    if not plant_like:
        assert not stray_answered and disturbed == clean
    elif not stray_answered:
        assert disturbed == clean


# ---------------------------------------------------------------------------------------------
# reference windows

SAMPLE_NS = MS


def _window_bytes(start_ns: int, points: int = 101, joint: str = "pendulum",
                  scale: float = 1.0, phi: float | None = None) -> bytes:
    times = [j * SAMPLE_NS for j in range(points)]
    t = [(start_ns + offset) / 1e9 for offset in times]
    values = [scale * math.sin(x) if phi is None else phi for x in t]
    return encode_window(start_ns, joint, times, values, [scale * math.cos(x) for x in t],
                         [-scale * math.sin(x) for x in t])


def _supervisor(**bounds) -> tuple[ReferenceSupervisor, Rejections, list[str]]:
    rejections = Rejections(WINDOW_KINDS, "reference window")
    told: list[str] = []
    return (ReferenceSupervisor("pendulum", ReferenceBounds(**bounds), rejections, told.append),
            rejections, told)


class Reference:
    """A publisher of reference windows: each window takes the next sequence number."""

    def __init__(self, supervisor: ReferenceSupervisor, first_seq: int = 1) -> None:
        self.supervisor, self.seq = supervisor, first_seq - 1

    def send(self, data: bytes) -> None:
        self.seq += 1
        self.supervisor.offer(data, self.seq)


def test_window_sample_never_reads_outside_the_window():
    window = decode_window(_window_bytes(1000 * MS, 11))
    assert window.sample(1000 * MS).phi == math.sin(1.0)
    assert window.sample(1010 * MS).phi == math.sin(1.01)
    for stamp in (999 * MS, 1010 * MS + 1, 0):
        with pytest.raises(OutsideWindow, match="outside the reference window"):
            window.sample(stamp)
    single = ReferenceWindow(0, ("pendulum",), (5,), (1.0,), (0.0,), (0.0,))
    assert single.sample(5).phi == 1.0
    with pytest.raises(OutsideWindow):
        single.sample(6)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_decode_window_raises_only_window_errors(data):
    try:
        decode_window(data, "pendulum")
    except WindowError as error:
        assert error.kind in ("malformed", "joint", "nonfinite")


@settings(max_examples=100, deadline=None)
@given(st.integers(min_value=0, max_value=len(_window_bytes(0, 5)) - 1))
def test_a_truncated_window_is_malformed(cut):
    with pytest.raises(WindowError) as error:
        decode_window(_window_bytes(0, 5)[:cut], "pendulum")
    assert error.value.kind == "malformed"


def test_windows_are_checked_and_rejections_counted_by_kind():
    supervisor, rejections, _ = _supervisor(phi=10.0)
    reference = Reference(supervisor)
    reference.send(_window_bytes(0))  # latched once used
    assert supervisor.window_for(50 * MS) is not None
    bad_times = encode_window(0, "pendulum", [0, 2 * MS, MS], [0.0] * 3, [0.0] * 3, [0.0] * 3)
    for bad in (b"\x00\x01\x00\x00\x01",                           # truncated
                _window_bytes(0, points=1),                         # one point
                _window_bytes(0, joint="elbow"),                    # another joint
                _window_bytes(0, phi=math.nan),                     # NaN
                _window_bytes(0, phi=1e300),                        # beyond the bound
                _window_bytes(0, phi=10.5),                         # beyond the bound
                bad_times):                                         # times not increasing
        reference.send(bad)
        reference.send(_window_bytes(0))
    assert rejections.counts == {"window_malformed": 3, "window_joint": 1, "window_bounds": 3,
                                 "window_foreign": 0}
    window = supervisor.window_for(50 * MS)
    assert window is not None and window.sample(50 * MS).phi == math.sin(0.05)
    # a rejected window moves the publisher's number on no further: after more than WINDOW_GAP
    # bad ones in a row, the next count as another publisher's (a flood of junk whose numbers
    # sweep past ours takes no latch)
    for _ in range(WINDOW_GAP + 2):
        reference.send(b"")
    assert rejections.counts["window_malformed"] == 3 + WINDOW_GAP
    assert rejections.counts["window_foreign"] == 2


def test_only_a_covering_window_is_returned_and_the_newest_wins():
    supervisor, _, _ = _supervisor()
    reference = Reference(supervisor)
    reference.send(_window_bytes(1000 * MS))   # [1.0, 1.1] s
    assert supervisor.window_for(999 * MS) is None
    assert supervisor.window_for(1100 * MS).end_ns == 1100 * MS
    reference.send(_window_bytes(1050 * MS))   # [1.05, 1.15] s
    assert supervisor.window_for(1060 * MS).start_ns == 1050 * MS, "the newest covering"
    # pushed back (a foreign /clock sent the reference node to t = 0): the newest window does
    # not cover the stamp, an older one does and is used; none covers 1.2 s
    reference.send(_window_bytes(0))
    assert supervisor.window_for(1060 * MS).start_ns == 1050 * MS and supervisor.fallbacks == 1
    assert supervisor.window_for(1200 * MS) is None
    assert "no reference window covers t = 1.2 s" in supervisor.why_uncovered(1200 * MS)
    for k in range(HISTORY):
        reference.send(_window_bytes(2000 * MS + k * MS))
    assert supervisor.window_for(1060 * MS) is None, f"only the last {HISTORY} are kept"


def test_another_publisher_is_foreign_while_the_latched_one_covers():
    supervisor, rejections, told = _supervisor()
    ours = Reference(supervisor, first_seq=40)  # streaming for 4 s already
    other = Reference(supervisor, first_seq=1)  # started since
    ours.send(_window_bytes(0))
    assert supervisor.window_for(0).phi[1] == math.sin(0.001)
    for k in range(3):  # a second orbit_reference with other parameters, covering now
        other.send(_window_bytes(k * MS, scale=2.0))
    assert rejections.counts["window_foreign"] == 3
    assert supervisor.window_for(50 * MS).phi[1] == math.sin(0.001), "ours, not the other's"
    # far ahead by numbers: foreign too
    supervisor.offer(_window_bytes(0, scale=3.0), ours.seq + 4)
    assert rejections.counts["window_foreign"] == 4
    # ours stops (its node died): once its windows cover no more, the other stream is taken
    assert supervisor.window_for(102 * MS).start_ns == 2 * MS and supervisor.handovers == 1
    assert told and "taking another's" in told[0]
    ours.send(_window_bytes(0))  # the old one's late window: now foreign
    assert rejections.counts["window_foreign"] == 5


def test_a_single_stray_window_never_takes_over_and_never_latches_unless_it_covers():
    supervisor, rejections, _ = _supervisor()
    stray = Reference(supervisor, first_seq=7)
    ours = Reference(supervisor, first_seq=1)
    stray.send(_window_bytes(200 * MS))  # before the reference node: kept, not latched
    ours.send(_window_bytes(0))
    assert supervisor.window_for(0).start_ns == 0, "the window that covers t0 latches ours"
    assert supervisor.window_for(250 * MS) is None, "one stray window: no handover"
    Reference(supervisor, first_seq=90).send(_window_bytes(200 * MS))
    assert supervisor.window_for(250 * MS) is None and rejections.counts["window_foreign"] == 1
    assert supervisor.handovers == 0


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(*[st.floats(-1e6, 1e6, allow_nan=False)] * 3), min_size=2, max_size=40))
def test_decoded_peaks_are_the_samples_largest_magnitudes(points):
    """The bounds check reads the peaks the decoder found in one vectorised pass: they are
    max |value| of each column of the samples, as computed from the samples themselves."""
    phi, phi_dot, phi_ddot = (list(column) for column in zip(*points))
    window = decode_window(encode_window(0, "pendulum", [j * MS for j in range(len(points))],
                                         phi, phi_dot, phi_ddot))
    plain = ReferenceWindow(window.start_ns, window.joint_names, window.times_ns, window.phi,
                            window.phi_dot, window.phi_ddot)
    assert plain.peaks is None and plain == window  # peaks take no part in equality
    assert window.largest() == plain.largest() == tuple(max(abs(v) for v in column)
                                                        for column in (phi, phi_dot, phi_ddot))
    bound = max(plain.largest()[0], 1e-9)
    verdicts = [ReferenceBounds(phi=bound * factor, phi_dot=1e7, phi_ddot=1e7).violation(w)
                for w in (window, plain) for factor in (1.0, 0.5)]
    assert verdicts[0] is None and verdicts[2] is None
    assert (verdicts[1] is None) == (verdicts[3] is None) == (plain.largest()[0] <= bound * 0.5)


def test_window_bounds_must_be_positive_and_finite():
    for bad in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match="reference_phi_bound"):
            ReferenceBounds(phi=bad)


def test_a_foreign_publisher_whose_numbers_sweep_past_the_plants_is_known_by_its_last_one():
    """The plant (numbers from 1000) pauses; a stray publisher counts from 990 to 1010 with
    valid samples on the time base: every one is foreign, also where its number is the plant's
    next (it continues the stray's own last number, heard since), and the plant goes on."""
    timebase, rejections = _timebase()
    plant = Plant(timebase, first_seq=1000)
    for k in (0, 0, 1, 2):
        plant.send(k * MS, 0.0)
    verdicts = [timebase.admit(3 * MS, seq, 0.001) for seq in range(990, 1011)]
    assert all(v.verdict is REJECT for v in verdicts) and rejections.counts["foreign"] == 21
    assert plant.send(3 * MS, 0.002) is ANSWER


def test_junk_whose_numbers_sweep_past_the_references_takes_no_latch():
    supervisor, rejections, _ = _supervisor()
    ours = Reference(supervisor, first_seq=10)
    ours.send(_window_bytes(0))
    assert supervisor.window_for(0) is not None
    for seq in range(1, 31):  # faster than ours: junk, then valid windows of another orbit
        supervisor.offer(b"\x00\x01" if seq % 2 else _window_bytes(0, scale=2.0), seq)
    assert rejections.counts["window_foreign"] == 30 and rejections.total == 30
    ours.send(_window_bytes(50 * MS))
    assert supervisor.window_for(120 * MS).phi[0] == math.sin(0.05), "ours, still latched"


def test_a_second_reference_node_counting_like_ours_is_told_apart_by_its_values():
    """Two reference nodes numbering their windows alike (started together, one faster):
    windows of the other orbit that its numbers would pass for ours part from our newest
    window where both have samples, and are rejected; one with our orbit's values would give
    the same reference; a window that overlaps nothing (the clock went back) is ours by number."""
    supervisor, rejections, _ = _supervisor()
    ours, other = Reference(supervisor, first_seq=1), Reference(supervisor, first_seq=1)
    ours.send(_window_bytes(0))
    assert supervisor.window_for(0) is not None
    for k in range(1, 6):  # interleaved, same numbers: the other's land on ours' next
        other.send(_window_bytes(k * 10 * MS, scale=2.0))
        ours.send(_window_bytes(k * 10 * MS))
    assert rejections.counts["window_foreign"] == 5
    assert supervisor.window_for(60 * MS).sample(60 * MS).phi == math.sin(0.06), "ours throughout"
    same = Reference(supervisor, first_seq=ours.seq)  # our orbit from another node: harmless
    same.send(_window_bytes(55 * MS))
    assert supervisor.window_for(60 * MS).sample(60 * MS).phi == math.sin(0.06)
    ours.send(_window_bytes(3000 * MS))  # overlaps nothing: ours by its number
    assert supervisor.window_for(3050 * MS) is not None


# ---------------------------------------------------------------------------------------------
# the controller's supervisor: the law answering through the time base and the windows


def _controller_supervisor(events: list, now: list[float], **overrides):
    from afsmc_controller.node_parameters import PARAMETERS
    from afsmc_controller.supervisor import ControllerSupervisor
    values = {**{spec.name: spec.default for spec in PARAMETERS}, **overrides}
    return ControllerSupervisor(values, "pendulum", "string_actuator", values["watchdog_timeout"],
                                ros_now=lambda: 0, clock=lambda: now[0],
                                emit=lambda event, **fields: events.append((event, fields)))


def test_supervisor_answers_once_per_stamp_trips_the_watchdog_and_counts():
    from afsmc_common.codec import JointStateLayout
    from afsmc_controller.supervisor import COMMAND, CONTROLLER_STATE
    window = orbit_window(0, 2001)
    events: list = []
    now = [10.0]
    supervisor = _controller_supervisor(events, now, watchdog_timeout=0.05)
    measurement = JointStateLayout(["pendulum"], positions=1, velocities=1)
    command = JointStateLayout(["string_actuator"], positions=1)

    def measure(stamp_ns: int) -> list:
        return supervisor.measurement(measurement.encode(stamp_ns, (0.1,), (0.0,)), None,
                                      lambda data: (_ for _ in ()).throw(ValueError("no")))

    assert measure(0) == [], "one sample opens no time base"
    assert measure(0) == [], "the same stamp again opens it, but no window covers it: it waits"
    first = supervisor.window(window, None)
    assert [topic for topic, _ in first] == [COMMAND, CONTROLLER_STATE], "answered once covered"
    assert measure(0) == [(COMMAND, first[0][1])], "a re-send: the cached command again"
    for k in (1, 2):
        assert [topic for topic, _ in measure(k * MS)] == [COMMAND, CONTROLLER_STATE]
    assert supervisor.measurement(b"junk", None, lambda data: (_ for _ in ()).throw(
        ValueError("undecodable"))) == []
    now[0] += 0.036  # 0.72 of the timeout without an answer: stale
    zeros = supervisor.watchdog()
    assert command.decode(zeros[0][1])[:2] == (2 * MS, (0.0,)), "the last answered stamp, 0"
    assert events == [("watchdog_trip", {"silence": pytest.approx(0.036), "trips": 1})]
    assert supervisor.watchdog() == [], "one trip per stale period"
    counters = supervisor.counters()
    assert counters["watchdog_trips"] == 1 and counters["rejected_layout"] == 1
    assert counters["uncovered_measurements"] == 1 and counters["commands"] == 5
    assert counters["controller_states"] == 4
    assert "1 watchdog trips; published 5 commands and 4 controller_state" in supervisor.summary()


def _loop_with_windows(defer: bool) -> list[bytes]:
    """The windows sequence of the test below through one supervisor (`defer` as the node passes
    it while active); the commands it gave."""
    from afsmc_common.codec import JointStateLayout
    from afsmc_controller.supervisor import COMMAND, CONTROLLER_STATE
    short, second, third = orbit_window(0, 11), orbit_window(5 * MS, 2001), orbit_window(1950 * MS, 101)
    layout = JointStateLayout(["pendulum"], positions=1, velocities=1)
    events: list = []
    now = [10.0]
    supervisor = _controller_supervisor(events, now, watchdog_timeout=0.05)
    reference = supervisor.reference
    commands: list[bytes] = []

    def measure(stamp_ns: int) -> list[str]:
        out = supervisor.measurement(layout.encode(stamp_ns, (0.1 + stamp_ns / 1e9,), (0.0,)),
                                     None, lambda data: (_ for _ in ()).throw(ValueError("no")))
        commands.extend(data for topic, data in out if topic == COMMAND)
        return [topic for topic, _ in out]

    assert supervisor.window(short, 1, defer) == [] and not supervisor.queued_window, \
        "unarmed: taken as it comes"
    measure(0)
    measure(0)
    assert measure(MS) == [COMMAND, CONTROLLER_STATE] and supervisor.timebase.armed
    assert supervisor.window(second, 2, defer) == []
    assert supervisor.queued_window is defer
    assert (reference.window_for(1000 * MS) is None) is defer, "queued: not taken yet"
    for k in range(2, 11):  # covered by the short window: the queued one stays queued
        assert measure(k * MS) == [COMMAND, CONTROLLER_STATE]
    assert supervisor.queued_window is defer
    assert measure(11 * MS) == [COMMAND, CONTROLLER_STATE], "needed: taken at once"
    assert not supervisor.queued_window and supervisor.uncovered_measurements == 0
    assert supervisor.window(third, 3, defer) == [] and supervisor.queued_window is defer
    assert supervisor.take_queued_window() == [] and not supervisor.queued_window
    assert reference.window_for(2050 * MS) is not None
    assert measure(12 * MS) == [COMMAND, CONTROLLER_STATE]
    if defer:  # one waits at most: an older one is taken when the next comes
        supervisor.window(orbit_window(1960 * MS, 101), 4, True)
        supervisor.window(orbit_window(1970 * MS, 101), 5, True)
        assert reference.window_for(2060 * MS) is not None
        assert reference.window_for(2070 * MS) is None and supervisor.queued_window
        now[0] += 0.036  # stale: the watchdog takes it, and windows are taken as they come
        assert [topic for topic, _ in supervisor.watchdog()] == [COMMAND, CONTROLLER_STATE]
        assert not supervisor.queued_window and reference.window_for(2070 * MS) is not None
        supervisor.window(orbit_window(1980 * MS, 101), 6, True)
        assert not supervisor.queued_window and reference.window_for(2080 * MS) is not None
    assert supervisor.window_rejections.total == 0 and events[:-1] == []
    return commands


def test_a_window_that_comes_while_the_loop_runs_is_taken_after_the_next_command():
    """While the loop runs a window waits for take_queued_window (the node's call once the
    command is out); a measurement that needs it takes it at once; one waits at most; not
    running (defer false, unarmed, stale) it is taken as it comes. The commands are those of
    windows taken as they come."""
    deferred, as_they_come = _loop_with_windows(True), _loop_with_windows(False)
    assert len(deferred) == 13 and deferred == as_they_come, \
        "the same commands, bit for bit, as with every window taken as it came"
