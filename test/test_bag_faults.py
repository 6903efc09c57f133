"""Bags and their commands under faults: a full disk while writing (simulated by a ReservedFile
of a given capacity, and a real small tmpfs where the tests run as root), a cut file with no
whole message, a bag of another graph, bad arguments. Each ends with one line and its exit
status, and never leaves a file that pretends to be whole; what another reader (mcap, rosbags)
makes of what is left is checked."""

from __future__ import annotations

import errno
import os
import shutil
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from mcap.exceptions import McapError
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from afsmc_common import codec
from pendulum_bag.bag_reader import scan
from pendulum_bag.mcap_writer import INCOMPLETE_RECORD, BagWriteError, ReservedFile, Ros2McapWriter
from pendulum_bag.recover import recover
from pendulum_experiment.closed_loop import simulate
from pendulum_experiment.offline_bag import STREAM_QOS, write_offline_run
from pendulum_experiment.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
TOPIC = "/pendulum/joint_states"
LAYOUT = codec.JointStateLayout(["pendulum"], positions=32, velocities=32)
MS = 1_000_000


class SmallDisk(ReservedFile):
    """The bag's file on a filesystem of `capacity` bytes that the file and its reserve share:
    a write that does not fit writes what does, then finds the filesystem full (ENOSPC), as a
    real one does; without `reserve` the filesystem has no O_TMPFILE."""

    def __init__(self, path: Path, capacity: int, reserve: bool = True) -> None:
        super().__init__(path)
        self.capacity = capacity
        if not reserve:
            self.release()

    def hold(self, size: int) -> bool:
        if self.has_reserve and self.position + size > self.capacity:
            return False
        return super().hold(size)

    def write_some(self, data: memoryview) -> int:
        room = self.capacity - self.position - self.reserved
        if room <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return super().write_some(data[:room])


def _messages(count: int, seed: int = 7) -> list[bytes]:
    """JointState messages of 64 random values each (they hardly compress), 1 ms apart."""
    rng = np.random.default_rng(seed)
    return [LAYOUT.encode(k * MS, list(rng.normal(size=32)), list(rng.normal(size=32)))
            for k in range(count)]


def _write_until_full(writer: Ros2McapWriter, messages: list[bytes], take: int = 1) -> BagWriteError | None:
    """`messages` 1 ms apart, one by one (`write`) or `take` at once (`write_messages`, as the
    recorder writes), until the writer refuses them."""
    writer.add_topic(TOPIC, "sensor_msgs/msg/JointState", [STREAM_QOS])
    for k in range(0, len(messages), take):
        try:
            if take == 1:
                writer.write(TOPIC, messages[k], k * MS, k * MS)
            else:
                writer.write_messages([(TOPIC, data, j * MS, j * MS)
                                       for j, data in enumerate(messages[k:k + take], start=k)])
        except BagWriteError as error:
            return error
    return None


def _rosbags_count(path: Path) -> int:
    with AnyReader([path]) as reader:
        count = 0
        for connection, _, raw in reader.messages():
            reader.deserialize(raw, connection.msgtype)
            count += 1
        return count


@pytest.mark.parametrize(("take", "interval"),
                         [(1, 100 * MS), (40, 100 * MS), (5000, 100 * MS), (5000, None)],
                         ids=["write", "takes", "chunks_at_once", "chunks_by_size_at_once"])
def test_a_full_disk_ends_the_bag_finished_and_marked_incomplete(tmp_path, take, interval):
    """The write that finds the disk full goes into the reserve; later writes are refused
    (BagWriteError, disk_full); close writes the end: mcap's indexed reader and rosbags read
    every message written, exactly the first ones in order, and the record `incomplete` says
    the file is not the whole run. The same when the messages come in takes (a recorder's),
    a take of many chunks (closed by time, or by size: `interval` None) stopping at the chunk
    that found the disk full."""
    path = tmp_path / "run.mcap"
    messages = _messages(20_000)
    disk = SmallDisk(path, capacity=1_200_000)
    writer = Ros2McapWriter(path, chunk_interval_ns=interval or 10**6 * MS, chunk_size=64 * 1024, file=disk)
    error = _write_until_full(writer, messages, take)
    assert error is not None and error.disk_full and error.finished
    assert str(error).startswith(f"disk full writing {path}") and "\n" not in str(error)
    written = writer.messages_written
    assert 0 < written < len(messages)
    with pytest.raises(BagWriteError):
        writer.write(TOPIC, messages[0], 0, 0)  # refused from now on
    offered = -(-(written + 1) // take) * take + 1  # every take up to the failing one, then one
    assert writer.messages_refused == offered - written
    writer.close()
    assert path.stat().st_size <= disk.capacity
    with path.open("rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary.statistics.message_count == written
        data = [message.data for _, _, message in reader.iter_messages(log_time_order=True)]
        metadata = {record.name: dict(record.metadata) for record in reader.iter_metadata()}
    assert data == messages[:written]
    assert metadata[INCOMPLETE_RECORD]["reason"] == "disk full"
    assert int(metadata[INCOMPLETE_RECORD]["messages_refused"]) == offered - written
    assert "incomplete: disk full" in metadata["rosbag2"]["serialized_metadata"]
    assert _rosbags_count(path) == written


def test_a_full_disk_without_reserve_leaves_the_last_whole_chunk_for_recover(tmp_path):
    """No reserve (a filesystem without O_TMPFILE): the torn chunk is cut off at once, the file
    ends at its last whole record without summary (not pretending to be whole), the streaming
    reader reads every message in it, and `recover` finishes it for mcap and rosbags."""
    path = tmp_path / "run.mcap"
    messages = _messages(20_000)
    writer = Ros2McapWriter(path, chunk_interval_ns=100 * MS, chunk_size=64 * 1024,
                            file=SmallDisk(path, capacity=600_000, reserve=False))
    error = _write_until_full(writer, messages)
    assert error is not None and error.disk_full and not error.finished
    assert "without its summary: run `recover`" in str(error)
    with pytest.raises(BagWriteError):
        writer.close()
    held = scan(path)
    assert not held.finished and held.stopped is not None
    assert 0 < held.message_count <= writer.messages_written
    with path.open("rb") as stream, pytest.raises(McapError):
        make_reader(stream).get_summary()  # no footer: no reader takes it for a finished bag
    fixed = tmp_path / "fixed.mcap"
    kept = recover(path, fixed)
    assert kept["messages"] == held.message_count and kept["skipped"] == 0
    with fixed.open("rb") as stream:
        data = [message.data for _, _, message in make_reader(stream).iter_messages(log_time_order=True)]
    assert data == messages[:held.message_count]
    assert _rosbags_count(fixed) == held.message_count


def test_no_room_for_the_reserve_is_disk_full_at_once(tmp_path):
    path = tmp_path / "run.mcap"
    with pytest.raises(BagWriteError) as caught:
        Ros2McapWriter(path, chunk_size=64 * 1024, file=SmallDisk(path, capacity=50_000))
    assert caught.value.disk_full and "no room for the" in str(caught.value)
    assert not path.exists()


def _run(*args: str, env: dict | None = None, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=timeout,
                          cwd=ROOT, env=env)


def _one_line(run: subprocess.CompletedProcess) -> str:
    lines = [line for line in run.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in run.stderr, run.stderr
    return lines[0]


@pytest.fixture(scope="module")
def offline_bag(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("faults") / "run.mcap"
    write_offline_run(simulate(load_scenario("generic_orbit"), 0.3), path)
    return path


def test_recover_of_a_prefix_with_no_whole_message_fails_and_writes_nothing(tmp_path, offline_bag):
    prefix = tmp_path / "prefix.mcap"
    prefix.write_bytes(offline_bag.read_bytes()[:100])
    fixed = tmp_path / "fixed.mcap"
    run = _run("pendulum_bag.recover", str(prefix), str(fixed))
    assert run.returncode == 1
    line = _one_line(run)
    assert "holds no whole message" in line and "cut short after 100 bytes" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["prefix.mcap"]


def _retyped(source: Path, target: Path, topic: str, type_name: str, data: bytes | None) -> None:
    """A copy of `source` whose `topic` holds `type_name` (its messages replaced by `data`)."""
    with source.open("rb") as stream:
        reader = make_reader(stream)
        metadata = [(m.name, dict(m.metadata)) for m in reader.iter_metadata() if m.name != "rosbag2"]
        messages = list(reader.iter_messages(log_time_order=True))
    with Ros2McapWriter(target) as writer:
        for name, values in metadata:
            writer.add_metadata(name, values)
        for schema, channel, message in messages:
            retyped = channel.topic == topic
            writer.add_topic(channel.topic, type_name if retyped else schema.name)
            writer.write(channel.topic, data if retyped and data is not None else message.data,
                         message.log_time, message.publish_time)


@pytest.mark.parametrize("type_name, data, words", [
    ("rosgraph_msgs/msg/Clock", codec.clock(5), "/pendulum/command holds rosgraph_msgs/msg/Clock, not "
                                             "sensor_msgs/msg/JointState"),
    ("sensor_msgs/msg/JointState", b"\x00\x01\x00\x00\x07", "/pendulum/command: the message at log time"),
])
def test_replay_of_a_topic_of_another_type_is_refused_in_one_line(tmp_path, offline_bag, type_name, data,
                                                                  words):
    bag = tmp_path / "retyped.mcap"
    _retyped(offline_bag, bag, "/pendulum/command", type_name, data)
    run = _run("pendulum_experiment.replay", str(bag))
    assert run.returncode == 2
    assert words in _one_line(run)


@pytest.mark.parametrize("remap, words", [
    ("/pendulum/command:=bad name!", "'bad name!' is no valid topic name: topic name must not contain"),
    ("/pendulum/command:=/a//b", "must not contain repeated '/'"),
    ("/pendulum/command", "--remap takes FROM:=TO"),
    ("/nope:=/x", "--remap /nope: no such topic in"),
])
def test_player_refuses_a_bad_remap_in_one_line(ros_env, offline_bag, remap, words):
    run = _run("pendulum_bag.player", str(offline_bag), "--remap", remap, env=ros_env)
    assert run.returncode == 2
    assert words in _one_line(run)


@pytest.mark.parametrize("args, words", [
    (["--duration", "inf"], "--duration must be a finite number of seconds > 0, got inf"),
    (["--duration", "nan"], "got nan"),
    (["--duration", "-1"], "got -1.0"),
    (["--duration", "3e9"], "ends after the latest time a ROS stamp holds (2147483647.999999999 s"),
    (["--scenario", "{tmp}/late.yaml"], "t0 must be at most 2147483647.999999999 s"),
])
def test_simulate_refuses_a_run_it_cannot_stamp_in_one_line(tmp_path, args, words):
    (tmp_path / "late.yaml").write_text("timing: {t0: 1.0e+12}\nreference: {type: generic_orbit}\n")
    run = _run("pendulum_experiment.simulate_cli", *[a.format(tmp=tmp_path) for a in args],
               "--out", str(tmp_path / "out"))
    assert run.returncode == 2
    assert words in _one_line(run)
    assert not (tmp_path / "out").exists()


# --- a real full filesystem (a small tmpfs; only as root) ----------------------------------------

@contextmanager
def _tmpfs(path: Path, size: str):
    """A tmpfs of `size` mounted at `path`; skips the test where that is not possible."""
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a small tmpfs needs root")
    path.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                             capture_output=True, text=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def _fill(directory: Path) -> int:
    """Write a filler file until the filesystem is full; return its size."""
    filler = directory / "filler"
    written = 0
    with open(filler, "wb", buffering=0) as handle:
        block = b"\x00" * 65536
        while True:
            try:
                written += handle.write(block)
            except OSError as error:
                assert error.errno == errno.ENOSPC
                return written


def test_a_real_full_filesystem_ends_the_bag_finished_and_marked_incomplete(tmp_path):
    """The same as the simulated one, on a 2 MiB tmpfs: ENOSPC from the kernel."""
    with _tmpfs(tmp_path / "disk", "2m") as disk:
        path = disk / "run.mcap"
        messages = _messages(40_000)
        writer = Ros2McapWriter(path, chunk_interval_ns=100 * MS, chunk_size=64 * 1024)
        error = _write_until_full(writer, messages)
        assert error is not None and error.disk_full and error.finished, error
        writer.close()
        written = writer.messages_written
        with path.open("rb") as stream:
            reader = make_reader(stream)
            assert reader.get_summary().statistics.message_count == written
            data = [message.data for _, _, message in reader.iter_messages(log_time_order=True)]
        assert data == messages[:written]
        assert _rosbags_count(path) == written
        # recover onto the full disk: no room, and no output left behind
        fixed = disk / "fixed.mcap"
        _fill(disk)
        run = _run("pendulum_bag.recover", str(path), str(fixed))
        assert run.returncode == 1 and "disk full" in _one_line(run)
        assert sorted(p.name for p in disk.iterdir()) == ["filler", "run.mcap"]


def test_simulate_on_a_full_disk_says_so_and_keeps_nothing(tmp_path):
    with _tmpfs(tmp_path / "disk", "1m") as disk:
        run = _run("pendulum_experiment.simulate_cli", "--duration", "0.2", "--out", str(disk / "run"))
        assert run.returncode == 1
        line = _one_line(run)
        assert "disk full" in line and "nothing of the run is kept" in line
        assert list((disk / "run").iterdir()) == []


def test_the_recorder_on_a_full_disk_says_so_and_keeps_the_bag_readable(ros_env, tmp_path, offline_bag):
    """The recorder records a bag played in a loop; the disk is filled by another writer. The
    recorder ends by itself with status 1 and one line on stderr that says disk full and what
    the file holds; the bag is finished (mcap's indexed reader, rosbags), marked incomplete, and
    the only other file on the disk is the filler."""
    from pendulum_bag.recorder import MATCHED

    with _tmpfs(tmp_path / "disk", "12m") as disk:
        path = disk / "run.mcap"
        env = {**ros_env, "PYTHONPATH": str(ROOT)}
        with open(tmp_path / "recorder.err", "w") as errors:
            recorder = subprocess.Popen([sys.executable, "-m", "pendulum_bag.recorder", "--out", str(path),
                                         "--contract"], env=env, cwd=ROOT, stderr=errors,
                                        stdout=subprocess.DEVNULL, start_new_session=True)
            player = None
            try:
                deadline = time.monotonic() + 60.0
                play = [sys.executable, "-m", "pendulum_bag.player", str(offline_bag), "--loop",
                        "--rate", "0.5"]
                while MATCHED not in (tmp_path / "recorder.err").read_text() and time.monotonic() < deadline:
                    player = player or subprocess.Popen(play, env=env, cwd=ROOT, stdout=subprocess.DEVNULL,
                                                        stderr=subprocess.DEVNULL, start_new_session=True)
                    time.sleep(0.2)
                time.sleep(2.0)  # a few chunks on the disk
                assert recorder.poll() is None
                _fill(disk)
                status = recorder.wait(timeout=60.0)
            finally:
                for process in (player, recorder):
                    if process is not None and process.poll() is None:
                        process.kill()
                        process.wait(timeout=10)
        assert status == 1
        lines = [line for line in (tmp_path / "recorder.err").read_text().splitlines()
                 if line.startswith("recorder:")]
        assert len(lines) == 1 and lines[0].startswith(f"recorder: disk full writing {path}"), lines
        assert "finished, marked incomplete" in lines[0]
        assert "Traceback" not in (tmp_path / "recorder.err").read_text()
        with path.open("rb") as stream:
            reader = make_reader(stream)
            count = reader.get_summary().statistics.message_count
            metadata = {record.name: dict(record.metadata) for record in reader.iter_metadata()}
        assert count > 0 and metadata[INCOMPLETE_RECORD]["reason"] == "disk full"
        assert _rosbags_count(path) == count
        assert sorted(p.name for p in disk.iterdir()) == ["filler", "run.mcap"]
