"""Status events: how a process tells its supervisor what happened, without log text.

A process appends one JSON object per line to the file named by the environment variable
`AFSMC_STATUS_FILE` (bringup sets it per child to `<out>/status/<name>.jsonl`; the test harness
and the benches set it too). A node run by hand has no such variable and writes nothing. Every
object has `event` (what happened), `wall` (time.time() of the writer, s) and `pid`; the other
fields are the event's own, in SI units (docs/architecture.md lists the events).

A file, not a topic: it is still there after its writer died (a killed plant's last counters),
ROS-free code reads it, and reading it cannot disturb the graph. The writer flushes every line;
a reader skips a line that is not whole yet (its writer is in the middle of it, or was killed
there).

    emit("matched", topic="/pendulum/joint_states")
    event = wait_for_event(path, "matched", lambda e: e["topic"] == topic, timeout=60.0)
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

#: the environment variable that names a process's status file
ENVIRONMENT = "AFSMC_STATUS_FILE"

Event = dict[str, Any]


def plain(value: Any) -> Any:
    """`value` as JSON can hold it: non-finite floats as None, numpy scalars and arrays as
    Python numbers and lists, tuples as lists, mappings with string keys."""
    if isinstance(value, bool) or value is None or isinstance(value, (int, str)):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): plain(v) for k, v in value.items()}
    if hasattr(value, "tolist"):  # numpy scalar or array
        return plain(value.tolist())
    if isinstance(value, Iterable):
        return [plain(v) for v in value]
    if hasattr(value, "__float__"):
        return plain(float(value))
    return str(value)


class StatusFile:
    """An append-only JSON-lines file of one process's events (thread-safe). Each event is one
    append of a whole line: no handle stays open between events, so nothing leaks however many
    runs one process makes."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()

    def emit(self, event: str, **fields: Any) -> None:
        """Append `event`; raises OSError when the file cannot be written (see `emit` below for
        the form that never raises)."""
        record = {"event": event, "wall": time.time(), "pid": os.getpid(), **plain(fields)}
        line = json.dumps(record, allow_nan=False, separators=(",", ":")) + "\n"
        with self._lock, open(self.path, "a", encoding="utf-8") as handle:
            handle.write(line)

    def close(self) -> None:
        """Nothing to release (kept so that a writer can be used like a file)."""


_process_file: StatusFile | None = None
_process_lock = threading.Lock()


def process_status() -> StatusFile | None:
    """This process's status file (from AFSMC_STATUS_FILE), opened once; None when unset or
    when it cannot be opened (a status file must never stop a node)."""
    global _process_file
    with _process_lock:
        if _process_file is None and os.environ.get(ENVIRONMENT):
            try:
                _process_file = StatusFile(os.environ[ENVIRONMENT])
            except OSError:
                return None
        return _process_file


def emit(event: str, **fields: Any) -> None:
    """Append `event` to this process's status file; nothing when there is none. Never raises
    for a full or vanished disk: the event is lost, the process goes on."""
    status = process_status()
    if status is not None:
        try:
            status.emit(event, **fields)
        except (OSError, ValueError):
            pass


def read_events(path: str | os.PathLike[str]) -> list[Event]:
    """Every whole event in `path`, in order ([] when the file does not exist yet)."""
    try:
        text = Path(path).read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        return []
    events = []
    for line in text.splitlines(keepends=True):
        if not line.endswith("\n"):
            break  # its writer is in the middle of it
        try:
            record = json.loads(line)
        except ValueError:
            continue
        if isinstance(record, dict) and isinstance(record.get("event"), str):
            events.append(record)
    return events


def find_events(path: str | os.PathLike[str], event: str,
                where: Callable[[Event], bool] | None = None) -> list[Event]:
    """The events named `event` in `path` (those for which `where` holds, if given)."""
    return [e for e in read_events(path) if e["event"] == event and (where is None or where(e))]


def last_event(path: str | os.PathLike[str], event: str,
               where: Callable[[Event], bool] | None = None) -> Event | None:
    """The last event named `event` in `path`, or None."""
    found = find_events(path, event, where)
    return found[-1] if found else None


class StatusTimeout(TimeoutError):
    """The awaited event did not come in time."""


def wait_for_event(path: str | os.PathLike[str], event: str,
                   where: Callable[[Event], bool] | None = None, *, timeout: float,
                   check: Callable[[], None] | None = None, poll: float = 0.05) -> Event:
    """Wait until `path` holds an `event` (for which `where` holds) and return it.

    `check` is called between polls; it raises to stop the wait (a process died, a signal came).
    Raises StatusTimeout after `timeout` seconds.
    """
    deadline = time.monotonic() + timeout
    while True:
        found = last_event(path, event, where)
        if found is not None:
            return found
        if check is not None:
            check()
        if time.monotonic() >= deadline:
            raise StatusTimeout(f"no {event!r} event in {path} within {timeout:g} s")
        time.sleep(poll)
