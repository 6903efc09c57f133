"""The player on an isolated graph: what a subscriber (our recorder) receives equals the bag, at
the bag's pace, with topic selection, start offset and remapping; bad files get one-line errors."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import pytest
from mcap.reader import make_reader

from pendulum_experiment.closed_loop import simulate
from pendulum_experiment.offline_bag import write_offline_run
from pendulum_experiment.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def source_bag(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("player") / "source.mcap"
    write_offline_run(simulate(load_scenario("generic_orbit"), 1.0), path)
    return path


def _messages(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    found = defaultdict(list)
    with path.open("rb") as stream:
        for _, channel, message in make_reader(stream).iter_messages(log_time_order=False):
            found[channel.topic].append((message.log_time, message.data))
    return found


def _env(ros_env) -> dict[str, str]:
    env = dict(ros_env)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), ros_env.get("PYTHONPATH")]))
    return env


def _play_and_record(ros_env, tmp_path, source: Path, *player_args: str) -> Path:
    recorded = tmp_path / "recorded.mcap"
    env = _env(ros_env)
    recorder = subprocess.Popen([sys.executable, "-m", "pendulum_bag.recorder", "--out", str(recorded)],
                                env=env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        player = subprocess.run([sys.executable, "-m", "pendulum_bag.player", str(source),
                                 "--wait-for-subscribers", "30", *player_args],
                                env=env, cwd=ROOT, capture_output=True, text=True, timeout=90)
        assert player.returncode == 0, player.stderr
        recorder.send_signal(signal.SIGINT)
        _, err = recorder.communicate(timeout=30)
        assert recorder.returncode == 0, err
    finally:
        if recorder.poll() is None:
            recorder.kill()
            recorder.communicate(timeout=10)
    return recorded


def test_player_output_equals_the_bag(ros_env, tmp_path, source_bag):
    recorded = _play_and_record(ros_env, tmp_path, source_bag, "--rate", "2.0",
                                "--remap", "/pendulum/command:=/pendulum/command_replayed")
    original = _messages(source_bag)
    received = _messages(recorded)
    original["/pendulum/command_replayed"] = original.pop("/pendulum/command")
    assert set(received) == set(original)
    for topic, messages in original.items():
        assert [data for _, data in received[topic]] == [data for _, data in messages], topic
    # recorded pace at twice the speed: 1 s of bag in about 0.5 s of wall time
    stamps = [t for t, _ in received["/pendulum/joint_states"]]
    assert 0.45e9 <= stamps[-1] - stamps[0] <= 0.8e9


def test_player_selects_topics_and_start(ros_env, tmp_path, source_bag):
    recorded = _play_and_record(ros_env, tmp_path, source_bag, "--topics", "/pendulum/joint_states",
                                "--start", "0.5", "--rate", "4")
    received = _messages(recorded)
    assert set(received) == {"/pendulum/joint_states"}
    original = [d for t, d in _messages(source_bag)["/pendulum/joint_states"] if t >= 500_000_000]
    assert [d for _, d in received["/pendulum/joint_states"]] == original


@pytest.mark.parametrize("content, message", [
    (None, "no such file"),
    (b"", "empty file"),
    (b"not an mcap file at all", "not an MCAP file"),
    ("truncated", "run `recover`"),
])
def test_player_rejects_bad_files_in_one_line(tmp_path, source_bag, content, message):
    bag = tmp_path / "bad.mcap"
    if content == "truncated":
        bag.write_bytes(source_bag.read_bytes()[:5000])
    elif content is not None:
        bag.write_bytes(content)
    run = subprocess.run([sys.executable, "-m", "pendulum_bag.player", str(bag)], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("player: ") and message in lines[0], run.stderr
