"""Child processes of a supervisor (bringup, the benches, the test harness), and stop requests.

A child runs as its own process group (so a terminal's Ctrl-C reaches the supervisor alone, and
the supervisor stops the child and whatever the child started); its output goes to a log file
and its status events (afsmc_common.status) to a file of its own. `stop_processes` and
`stop_group` are the one way to stop children: SIGINT, then SIGTERM, then SIGKILL, each after
a timeout, to the whole group. `StopRequest` turns SIGINT / SIGTERM (/ SIGHUP) into a flag that a
loop checks, so that no callback or file write is cut off halfway.

No ROS import: the ROS-free benches and tests use it too.
"""

from __future__ import annotations

import logging
import os
import shutil
import signal
import subprocess
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from . import status

LOG = logging.getLogger(__name__)

#: the signals of a stop request: a terminal's Ctrl-C, `kill`, a closed terminal
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


@dataclass
class ChildProcess:
    """One child as its own process group, its output in `log_path`, its status events in
    `status_path` (AFSMC_STATUS_FILE; None: the child writes none). Where util-linux `setpriv`
    exists the child also gets SIGTERM from the kernel if the supervisor dies without stopping
    it (SIGKILL)."""

    name: str
    command: list[str]
    log_path: Path
    status_path: Path | None = None
    process: subprocess.Popen | None = field(default=None, repr=False)

    def start(self, env: dict[str, str]) -> None:
        setpriv = shutil.which("setpriv")
        command = list(self.command)
        if setpriv is not None:  # it sets the parent-death signal, then execs the child (same pid)
            command = [setpriv, "--pdeathsig", "TERM", "--", *command]
        env = dict(env)
        if self.status_path is not None:
            self.status_path.parent.mkdir(parents=True, exist_ok=True)
            self.status_path.unlink(missing_ok=True)  # this run's events only
            env[status.ENVIRONMENT] = str(self.status_path)
        with open(self.log_path, "wb") as log:
            self.process = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=log,
                                            stderr=subprocess.STDOUT, env=env, start_new_session=True)

    @property
    def pid(self) -> int | None:
        return self.process.pid if self.process is not None else None

    def returncode(self) -> int | None:
        return None if self.process is None else self.process.poll()

    def events(self, event: str) -> list[status.Event]:
        """This child's status events named `event` ([] without a status file)."""
        return [] if self.status_path is None else status.find_events(self.status_path, event)

    def last_event(self, event: str) -> status.Event | None:
        found = self.events(event)
        return found[-1] if found else None

    def reason(self) -> str:
        """The one line that says why the process ended, from its log (shown to a person): the
        last line it wrote under its own name ("recorder: disk full ..."), else the last ERROR
        or FATAL log line, else the exception of the last traceback, else the last line."""
        raw = _log_lines(self.log_path)
        command = self.command[self.command.index("--") + 1:] if "--" in self.command else self.command
        executable = Path(command[0]).name if command else self.name
        for prefixes in ((f"{executable}: ", f"{self.name}: "), ("[FATAL]", "[ERROR]")):
            own = [ln for ln in raw if ln.startswith(prefixes)]
            if own:
                return own[-1]
        tracebacks = [i for i, ln in enumerate(raw) if ln.startswith("Traceback (most recent call last)")]
        if tracebacks:
            after = [ln for ln in raw[tracebacks[-1] + 1:] if not ln[:1].isspace()]
            if after:
                return after[0] + " (traceback in the log)"
        return raw[-1].strip() if raw else ""

    def last_log_line(self) -> str:
        lines = _log_lines(self.log_path)
        return lines[-1].strip() if lines else ""


def _log_lines(path: Path) -> list[str]:
    try:
        return [ln.rstrip() for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return []


def _signal_group(pgid: int, signum: int) -> None:
    try:
        os.killpg(pgid, signum)
    except (ProcessLookupError, PermissionError):
        pass


def _escalate(popens: Sequence[tuple[str, subprocess.Popen]], timeout: float) -> None:
    """SIGINT, SIGTERM, SIGKILL to each live group, waiting up to `timeout` s after each."""
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        alive = [(name, p) for name, p in popens if p.poll() is None]
        if not alive:
            return
        if signum != signal.SIGINT:
            LOG.warning("%s did not stop after %s; sending %s", ", ".join(name for name, _ in alive),
                        "SIGINT" if signum == signal.SIGTERM else "SIGTERM", signum.name)
        for _, p in alive:
            _signal_group(p.pid, signum)
        deadline = time.monotonic() + timeout
        for _, p in alive:
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass


def stop_group(process: subprocess.Popen, timeout: float = 5.0, name: str = "") -> int | None:
    """Stop the process group led by `process` (started with start_new_session=True): SIGINT,
    then SIGTERM, then SIGKILL, each after `timeout` s; then SIGKILL whatever is left of the
    group (children of the child). Returns its exit status (negative: killed by that signal)."""
    _escalate([(name or str(process.pid), process)], timeout)
    _signal_group(process.pid, signal.SIGKILL)
    return process.poll()


def stop_processes(processes: Sequence[ChildProcess], timeout: float = 5.0) -> dict[str, int | None]:
    """Stop every started process together (see `stop_group`); return {name: exit status}."""
    running = [p for p in processes if p.process is not None]
    _escalate([(p.name, p.process) for p in running], timeout)
    for p in running:  # the group may hold children of the child; make sure none outlives it
        _signal_group(p.process.pid, signal.SIGKILL)
    return {p.name: p.process.poll() for p in running}


class StopRequest:
    """SIGINT / SIGTERM (and SIGHUP with `hangup`) as a request to stop, not an exception.

    While active (a context manager) each signal only records its number in `signals`, so no
    callback is cut off halfway (a KeyboardInterrupt raised inside a bag writer's record would
    leave a chunk no reader can parse). Truthy once a stop was requested; `received` is the
    first signal. On leaving, `restore=True` puts the previous handlers back (a supervisor that
    goes on, like bringup returning to its caller); otherwise the signals are ignored from then
    on, for good (`ignore()`: the process is ending, and a teardown that writes a file's end
    runs to completion; children started later inherit it).
    """

    def __init__(self, hangup: bool = False, restore: bool = False) -> None:
        self.handled = STOP_SIGNALS if hangup else STOP_SIGNALS[:2]
        self.restore = restore
        self.signals: list[int] = []
        self._previous: dict[int, object] = {}

    def __enter__(self) -> StopRequest:
        for signum in self.handled:
            self._previous[signum] = signal.signal(signum, self._request)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.restore:
            for signum, handler in self._previous.items():
                signal.signal(signum, handler)
        else:
            self.ignore()

    def __bool__(self) -> bool:
        return bool(self.signals)

    @property
    def received(self) -> int | None:
        return self.signals[0] if self.signals else None

    def _request(self, signum: int, _frame: object) -> None:
        self.signals.append(signum)

    def ignore(self) -> None:
        for signum in self.handled:
            signal.signal(signum, signal.SIG_IGN)


# --- the start gate ---------------------------------------------------------------------------

#: the environment variable naming a supervisor's start gate: a file that does not exist until
#: the supervisor lets its children join the domain (bringup, once it watched the domain)
START_GATE = "AFSMC_START_GATE"
#: wall time [s] a child waits at its start gate before it gives up (its supervisor is stuck)
START_GATE_TIMEOUT = 120.0
#: wall time [s] between two looks at the start gate
START_GATE_POLL = 0.005


def open_start_gate(path: Path) -> None:
    """Let the children waiting at gate `path` go on (the file appears whole: it is empty)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.touch()


def wait_at_start_gate(stop: StopRequest | None = None, timeout: float = START_GATE_TIMEOUT,
                       environ: dict[str, str] | None = None) -> str | None:
    """Wait until the file START_GATE names exists (at once without the variable); return None
    then, or why this process should end instead: a stop signal came, the supervisor that
    started it is gone (this process was handed to another parent), or `timeout` s passed.
    Called before the process joins the ROS domain, after its imports (the slow part of a
    start, which so overlaps the supervisor's own wait)."""
    gate = (os.environ if environ is None else environ).get(START_GATE)
    if not gate:
        return None
    parent, deadline = os.getppid(), time.monotonic() + timeout
    while not os.path.exists(gate):
        if stop is not None and stop.received is not None:
            return f"stopped by {signal.Signals(stop.received).name} before its start"
        if os.getppid() != parent:
            return "the process that started it ended before it let it start"
        if time.monotonic() > deadline:
            return f"not let start within {timeout:g} s ({START_GATE}={gate} did not appear)"
        time.sleep(START_GATE_POLL)
    return None
