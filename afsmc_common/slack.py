"""Periodic work that a running loop takes in its slack (ROS-free).

A node's 1 Hz work (its /diagnostics: the health figures, the message, the publish; about
0.15 ms hot, 0.5 ms as it runs once a second in a pinned node) that runs where its timer fires
often lands between a sample and its command, and the command then misses its period. A
`SlackJob` moves it to where the loop has time: the timer asks `due(running)`; while the loop
runs the job waits, and the loop calls `take()` once its period's output is out (the plant
after a command was applied, the controller after its command was sent) and does the work when
it says True. A job still waiting at the next timer is done then, so a loop that stopped, or a
node that is not in one, never holds it back by more than one timer period.

    job = SlackJob()
    def on_timer():              # every DIAGNOSTICS_PERIOD
        if job.due(loop_running()):
            publish_diagnostics()
    def after_command_sent():    # in the loop
        if job.take():
            publish_diagnostics()
"""

from __future__ import annotations


class SlackJob:
    """One piece of timer-driven work that a running loop may take in its slack (see the
    module docstring)."""

    def __init__(self) -> None:
        self.waiting = False  # due, left for the loop's take()

    def due(self, running: bool) -> bool:
        """At the timer: True when the work is to be done now (no loop runs, or it waited a
        whole timer period already); False when it waits for the loop's `take()`."""
        if running and not self.waiting:
            self.waiting = True
            return False
        self.waiting = False
        return True

    def take(self) -> bool:
        """In the loop's slack: True when the work waits (do it now); False otherwise."""
        if not self.waiting:
            return False
        self.waiting = False
        return True
