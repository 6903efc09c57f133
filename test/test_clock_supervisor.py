"""The reference stream's clock supervisor (upo_planner.clock_supervisor), called directly with
the wall times a node would see: a foreign /clock never pushes the stream back, a restart does."""

from __future__ import annotations

import pytest

from upo_planner.clock_supervisor import ClockSupervisor, ClockVerdict

MS = 1_000_000  # ns
S = 1_000_000_000


def _supervisor(**kwargs) -> ClockSupervisor:
    return ClockSupervisor(**{"restart_after_ns": 2 * S, "tolerance_ns": MS, "latest_ns": 10**18, **kwargs})


def test_a_foreign_clock_at_zero_interleaved_with_the_forward_one_is_never_taken():
    """1 kHz forward (t = 5 s on) and 10 Hz of t = 0 for 10 s of wall time: the newest time never
    decreases, every t = 0 message is counted as backwards, every forward one taken."""
    clock = _supervisor()
    newest = []
    foreign = 0
    for k in range(10_000):  # wall time k ms
        wall = k * MS
        assert clock.take(5 * S + k * MS, wall) is ClockVerdict.FORWARD
        if k % 100 == 50:
            assert clock.take(0, wall + MS // 2) is ClockVerdict.BACKWARDS
            foreign += 1
        newest.append(clock.newest_ns)
    assert all(b >= a for a, b in zip(newest, newest[1:]))
    assert clock.counts[ClockVerdict.BACKWARDS] == foreign == 100
    assert clock.counts[ClockVerdict.FORWARD] == 10_000 and clock.rejected == foreign


def test_the_same_time_again_is_taken_and_a_slightly_late_one_is_only_counted():
    clock = _supervisor()
    assert clock.take(0, 0) is ClockVerdict.FORWARD  # t = 0 is a valid first time
    assert clock.take(0, 100 * MS) is ClockVerdict.FORWARD  # a waiting plant re-sends t0
    assert clock.take(10 * MS, 200 * MS) is ClockVerdict.FORWARD
    assert clock.take(9 * MS, 201 * MS) is ClockVerdict.LATE  # within the tolerance
    assert clock.newest_ns == 10 * MS and clock.rejected == 0


def test_a_clock_that_stays_back_once_the_old_stream_stopped_is_a_restart():
    """The plant dies at t = 3 s; a new one starts from t0 = 0. While the old stream was seen
    less than restart_after ago its t0 is refused; after that, taken as the new time base."""
    clock = _supervisor()
    for k in range(3000):
        clock.take(k * MS, k * MS)
    last_wall = 2999 * MS
    assert clock.take(0, last_wall + 1 * S) is ClockVerdict.BACKWARDS  # 1 s of silence: not yet
    assert clock.take(0, last_wall + 2 * S) is ClockVerdict.RESTART
    assert clock.newest_ns == 0
    assert clock.take(MS, last_wall + 2 * S + MS) is ClockVerdict.FORWARD
    assert clock.counts[ClockVerdict.RESTART] == 1


def test_a_forward_stream_with_gaps_shorter_than_restart_after_keeps_the_stream():
    """A plant publishing /clock once a second (clock_period) with a foreign t = 0 in between:
    the gaps (1 s) are shorter than restart_after (2 s), so t = 0 never restarts the stream."""
    clock = _supervisor()
    for second in range(1, 20):
        assert clock.take(second * S, second * S) is ClockVerdict.FORWARD
        assert clock.take(0, second * S + S // 2) is ClockVerdict.BACKWARDS
    assert clock.counts[ClockVerdict.RESTART] == 0 and clock.newest_ns == 19 * S


def test_times_no_window_can_be_stamped_for_are_out_of_range():
    clock = _supervisor(latest_ns=100 * S)
    assert clock.take(-1, 0) is ClockVerdict.OUT_OF_RANGE
    assert clock.take(100 * S + 1, 0) is ClockVerdict.OUT_OF_RANGE
    assert clock.newest_ns is None
    assert clock.take(100 * S, 0) is ClockVerdict.FORWARD
    assert clock.rejected == 2


def test_reset_takes_whatever_comes_next_and_bad_settings_are_refused():
    clock = _supervisor()
    clock.take(7 * S, 0)
    clock.reset()
    assert clock.take(1 * S, 1) is ClockVerdict.FORWARD
    with pytest.raises(ValueError):
        ClockSupervisor(restart_after_ns=0, tolerance_ns=0, latest_ns=1)
