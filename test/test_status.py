"""The status channel: JSON lines a supervisor reads while (and after) their writer runs."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from afsmc_common import status


def test_events_round_trip_with_plain_values(tmp_path):
    path = tmp_path / "s" / "plant.jsonl"
    writer = status.StatusFile(path)
    writer.emit("started", t=0.0, counts=np.array([1, 2]), latency=np.float64(1.5e-4))
    writer.emit("exit", latency_p99=math.nan, steps=np.int64(20001), names=("a", "b"))
    writer.close()
    started, finished = status.read_events(path)
    assert started["event"] == "started" and started["counts"] == [1, 2]
    assert started["latency"] == pytest.approx(1.5e-4) and started["pid"] == os.getpid()
    assert finished["latency_p99"] is None and finished["steps"] == 20001
    assert finished["names"] == ["a", "b"]
    for line in path.read_text().splitlines():  # strict JSON: no NaN literal
        json.loads(line, parse_constant=lambda name: pytest.fail(f"non-JSON constant {name}"))


def test_a_torn_or_foreign_line_is_skipped(tmp_path):
    path = tmp_path / "plant.jsonl"
    path.write_text('{"event": "started", "wall": 1}\nnot json\n[1, 2]\n{"event": "exi')
    assert [e["event"] for e in status.read_events(path)] == ["started"]
    assert status.read_events(tmp_path / "missing.jsonl") == []
    assert status.last_event(path, "exit") is None


def test_wait_for_event_sees_an_event_written_by_another_thread(tmp_path):
    path = tmp_path / "recorder.jsonl"
    writer = status.StatusFile(path)

    def later() -> None:
        time.sleep(0.2)
        writer.emit("matched", topic="/pendulum/clock")
        writer.emit("matched", topic="/pendulum/joint_states")

    thread = threading.Thread(target=later)
    thread.start()
    found = status.wait_for_event(path, "matched", lambda e: e["topic"] == "/pendulum/joint_states",
                                  timeout=30.0)
    thread.join()
    assert found["topic"] == "/pendulum/joint_states"
    with pytest.raises(status.StatusTimeout, match="no 'wrote' event"):
        status.wait_for_event(path, "wrote", timeout=0.1)


def test_wait_for_event_stops_when_check_raises(tmp_path):
    def dead() -> None:
        raise RuntimeError("the plant died")

    with pytest.raises(RuntimeError, match="the plant died"):
        status.wait_for_event(tmp_path / "p.jsonl", "started", timeout=30.0, check=dead)


def test_emit_writes_to_the_file_the_environment_names_and_nothing_without_it(tmp_path):
    path = tmp_path / "child.jsonl"
    code = "from afsmc_common import status; status.emit('exit', steps=3)"
    root = str(Path(__file__).resolve().parent.parent)
    env = {**os.environ, status.ENVIRONMENT: str(path), "PYTHONPATH": root}
    subprocess.run([sys.executable, "-c", code], env=env, check=True, timeout=60)
    env.pop(status.ENVIRONMENT)
    subprocess.run([sys.executable, "-c", code], env=env, check=True, timeout=60, cwd=tmp_path)
    assert [(e["event"], e["steps"]) for e in status.read_events(path)] == [("exit", 3)]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["child.jsonl"]
