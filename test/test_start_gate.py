"""The start gate: a child waits, after its imports, until its supervisor lets it join the domain."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

from afsmc_common import processes


def test_no_gate_means_no_wait():
    began = time.monotonic()
    assert processes.wait_at_start_gate(environ={}) is None
    assert time.monotonic() - began < 0.5


def test_a_child_goes_on_once_the_gate_opens(tmp_path):
    gate = tmp_path / "status" / "start_gate"
    environ = {processes.START_GATE: str(gate)}
    threading.Timer(0.3, processes.open_start_gate, args=(gate,)).start()
    began = time.monotonic()
    assert processes.wait_at_start_gate(environ=environ, timeout=30.0) is None
    assert 0.25 <= time.monotonic() - began < 10.0


def test_a_gate_that_never_opens_or_a_stop_ends_the_wait_with_a_reason(tmp_path):
    environ = {processes.START_GATE: str(tmp_path / "never")}
    reason = processes.wait_at_start_gate(environ=environ, timeout=0.2)
    assert reason is not None and "within 0.2 s" in reason and "never" in reason
    with processes.StopRequest() as stop:
        threading.Timer(0.2, os.kill, args=(os.getpid(), signal.SIGTERM)).start()
        reason = processes.wait_at_start_gate(stop, environ=environ, timeout=30.0)
    assert reason == "stopped by SIGTERM before its start"


def test_a_child_whose_supervisor_died_ends_instead_of_waiting(tmp_path):
    """The supervisor (a shell here) dies without opening the gate: the child says so and ends,
    instead of lingering until the timeout."""
    code = ("import sys; from afsmc_common import processes; "
            "print(processes.wait_at_start_gate(timeout=60.0), flush=True)")
    env = {**os.environ, processes.START_GATE: str(tmp_path / "gate"),
           "PYTHONPATH": os.pathsep.join(sys.path)}
    # the shell starts the child in the background and exits 1 s later: the child is handed on
    shell = subprocess.Popen(["sh", "-c", f'"{sys.executable}" -c "{code}" > "{tmp_path}/out" & sleep 1'],
                             env=env)
    shell.wait(timeout=30)
    out = tmp_path / "out"
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline and not (out.exists() and out.read_text().strip()):
        time.sleep(0.1)
    assert "ended before it let it start" in out.read_text()
