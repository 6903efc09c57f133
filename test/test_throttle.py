"""The rate limit every core object's warnings share (afsmc_common.throttle), and the periodic work
a running loop takes in its slack (afsmc_common.slack)."""

from __future__ import annotations

from afsmc_common.throttle import Throttle


def test_each_kind_warns_at_once_then_at_most_once_per_period():
    now = [0.0]
    throttle = Throttle(2.0, lambda: now[0])
    assert throttle.ready("stale") and throttle.ready("uncovered")
    assert not throttle.ready("stale")
    now[0] = 1.999
    assert not throttle.ready("stale")
    now[0] = 2.0
    assert throttle.ready("stale") and not throttle.ready("stale")
    assert throttle.ready("uncovered")  # its own period, from its own last warning
    assert throttle.ready("timeout", period=5.0)  # the first of a kind goes out at once
    now[0] = 4.0
    assert not throttle.ready("timeout", period=5.0)
    now[0] = 7.0
    assert throttle.ready("timeout", period=5.0)


def test_a_slack_job_waits_for_the_running_loop_at_most_one_timer_period():
    from afsmc_common.slack import SlackJob
    job = SlackJob()
    assert job.due(running=False) and not job.take(), "no loop: done at the timer, nothing waits"
    assert not job.due(running=True) and job.waiting, "a running loop: it waits"
    assert job.take() and not job.take(), "the loop's slack takes it once"
    assert not job.due(running=True)
    assert job.due(running=True) and not job.waiting, \
        "still waiting at the next timer (the loop took no slack): done then"
    assert not job.take()
    assert not job.due(running=True)
    assert job.due(running=False) and not job.take(), "the loop stopped: done at the timer"
