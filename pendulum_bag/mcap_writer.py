"""`Ros2McapWriter`: MCAP written the way rosbag2's MCAP storage plugin (Jazzy) writes it.

The `mcap` library knows nothing of ROS; this adapter adds the ROS part:

* header profile `ros2`;
* one schema per type: name `pkg/msg/Type`, encoding `ros2msg`, data the full message
  definition (`ros2_format.message_definition`);
* one channel per topic: message encoding `cdr`, metadata `offered_qos_profiles` (rosbag2's
  version-9 YAML) and `topic_type_hash` (RIHS01);
* messages with log_time = receive time and publish_time = source time [ns], one by one
  (`write`) or many at once, the same bytes without mcap's per-message Python work:
  `write_batch` for messages known in advance such as an offline run's (rows of equal size
  per topic), `write_messages` for a recorder's take (any sizes, in log-time order);
* zstd chunks, each closed once it holds `chunk_interval_ns` of log time (default 1 s) or
  `chunk_size` bytes, and on `flush()`; every closed chunk is in the OS's hands at once, so the
  file is readable by a streaming MCAP reader up to its last closed chunk at every moment (a
  SIGKILL loses at most the open chunk);
* a metadata record `rosbag2` with `serialized_metadata` (rosbag2's BagMetadata YAML) when
  opened and again, with the final counts, on close, as rosbag2's SequentialWriter does;
* any other metadata records the caller adds (run information);
* on close, the summary (schemas, channels, statistics, chunk and metadata indexes).

A full disk: the file is written unbuffered (the mcap Writer buffers whole records itself),
beside space held in reserve in an unnamed file on the same filesystem (O_TMPFILE: it never has
a name and the kernel frees it however the process ends), enough for one more chunk and the
file's end. When a write finds the filesystem full (ENOSPC, EDQUOT), the reserve is released and
the write goes on into it; from then on `write`, `add_topic` and `add_metadata` raise
BagWriteError (`disk_full`), and `close` writes the end as usual, with a metadata record
`incomplete` (reason, messages written, messages refused) and the same in the rosbag2
custom_data: a finished file that says it is not the whole run. Where there is no reserve (a
filesystem without O_TMPFILE) or it did not suffice, the file is cut back to its last whole
record and left without its summary: the streaming reader reads it to there, `recover`
finishes it on a disk with room, and BagWriteError says so.
"""

from __future__ import annotations

import errno
import os
import struct
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import NamedTuple

import numpy as np
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import CompressionType, Writer

from . import ros2_format
from .ros2_format import QosProfile, TopicRecord

#: a chunk is closed once its messages span this much log time [ns]
DEFAULT_CHUNK_INTERVAL_NS = 1_000_000_000
#: ... or once it holds this many uncompressed bytes
DEFAULT_CHUNK_SIZE = 4 * 1024 * 1024
_INT64_MAX = 2**63 - 1
#: the errors that mean the filesystem has no room (no space, over the quota)
SPACE_ERRNOS = (errno.ENOSPC, errno.EDQUOT)
#: metadata record of a file that holds less than was written to it (see the module docstring)
INCOMPLETE_RECORD = "incomplete"


#: an MCAP Message record before its data: opcode, record length, channel id, sequence,
#: log_time, publish_time (little endian, unaligned)
_MESSAGE_HEAD = np.dtype({"names": ["opcode", "length", "channel", "sequence", "log_time", "publish_time"],
                          "formats": ["u1", "<u8", "<u2", "<u4", "<u8", "<u8"],
                          "offsets": [0, 1, 9, 11, 15, 23], "itemsize": 31})


#: `write_messages` hands fewer messages than this to `write` one by one: below it the bulk
#: path's fixed numpy cost (about 50 us a call) is more than mcap's per-message Python (about
#: 5 us a message; bulk: 2.4 us a message in takes of 30, 4.9 in takes of 12, 8.8 in takes of 6)
_FEWEST_IN_BULK = 12
#: the same head packed from Python values (`write_messages`)
_MESSAGE_HEAD_STRUCT = struct.Struct("<BQHIQQ")
assert _MESSAGE_HEAD_STRUCT.size == _MESSAGE_HEAD.itemsize


class MessageBatch(NamedTuple):
    """n messages of one topic: row i of `messages` (uint8, shape (n, size)) is the CDR bytes
    of message i, logged at log_times_ns[i] and published at publish_times_ns[i] [ns]."""

    topic: str
    log_times_ns: np.ndarray
    publish_times_ns: np.ndarray
    messages: np.ndarray


class _Records(NamedTuple):
    """Whole MCAP Message records in file order: their bytes one after the other, and each
    one's log time [ns], channel id, and start and end offset in `data`."""

    data: memoryview
    log: np.ndarray
    channels: np.ndarray
    starts: np.ndarray
    ends: np.ndarray


def _file_order_bytes(heads: Sequence[np.ndarray], messages: Sequence[np.ndarray], group: np.ndarray,
                      row: np.ndarray, log: np.ndarray, starts: np.ndarray, size: int) -> np.ndarray:
    """The `size` bytes of the records in file order, one after the other: record k of the
    file, at offset starts[k], is row row[k] of batch group[k] (its 31-byte record head in
    heads[g], its message in messages[g], one per row), logged at log[k] (non-decreasing).

    Where consecutive log times hold the same batches once each (a run: /clock, joint_states,
    command, controller_state at every sample of an offline run, the reference at some), the
    run's rows are put side by side with one numpy copy per batch, a row per log time; any
    other record is copied on its own. Every byte is copied once."""
    out = np.empty(size, dtype=np.uint8)
    total = len(log)
    time_start = np.flatnonzero(np.r_[True, log[1:] != log[:-1]])
    if len(heads) < 63:  # a bit per batch: which batches a log time holds
        bits = np.left_shift(np.int64(1), group.astype(np.int64))
        masks = np.bitwise_or.reduceat(bits, time_start)
        once = np.add.reduceat(bits, time_start) == masks  # no batch twice at that log time
        run_first = np.flatnonzero(np.r_[True, (masks[1:] != masks[:-1]) | ~once[1:] | ~once[:-1]])
    else:  # every log time on its own
        once = np.zeros(len(time_start), dtype=bool)
        run_first = np.arange(len(time_start))
    run_times = np.diff(np.r_[run_first, len(time_start)]).tolist()
    run_bounds = np.r_[time_start, total][np.r_[run_first, len(time_start)]].tolist()
    for times, simple, first, stop in zip(run_times, once[run_first].tolist(), run_bounds, run_bounds[1:]):
        width = (stop - first) // times
        rows = row[first:stop].reshape(times, width)
        if simple and np.array_equal(rows, rows[0] + np.arange(times)[:, None]):
            slots = group[first:first + width].tolist()
            stride = sum(31 + messages[g].shape[1] for g in slots)  # bytes per log time
            target = out[starts[first]:starts[first] + times * stride].reshape(times, stride)
            column = 0
            for g, r in zip(slots, rows[0].tolist()):
                length = messages[g].shape[1]
                target[:, column:column + 31] = heads[g][r:r + times]
                target[:, column + 31:column + 31 + length] = messages[g][r:r + times]
                column += 31 + length
        else:
            for k, g, r in zip(range(first, stop), group[first:stop].tolist(), row[first:stop].tolist()):
                offset = int(starts[k])
                out[offset:offset + 31] = heads[g][r]
                out[offset + 31:offset + 31 + messages[g].shape[1]] = messages[g][r]
    return out


class _PackedMessageIndex(MessageIndex):
    """mcap's MessageIndex with entries (log_time, offset) held as packed bytes as well."""

    def __init__(self, channel_id: int, packed: list[bytes]) -> None:
        super().__init__(channel_id=channel_id, records=[])
        self.packed = packed

    def write(self, stream) -> None:
        entries = b"".join(self.packed)
        if self.records:  # entries mcap's own add_message appended since
            entries += np.array(self.records, dtype="<u8").tobytes()
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write2(self.channel_id)
        stream.write4(len(entries))
        stream.write(entries)
        stream.finish_record()


def _open_chunk(writer: Writer):
    """(chunk builder, statistics, chunk size) of mcap-python's Writer, whose open chunk
    `write_batch` appends to. They are the Writer's private attributes (mcap-python 1.x has no
    call that adds many messages at once); None for a Writer that does not have them (another
    mcap version: `write_batch` then writes message by message, the same file, slower). The
    tests hold both ways to the bytes of `write`."""
    builder = getattr(writer, "_Writer__chunk_builder", None)
    statistics = getattr(writer, "_Writer__statistics", None)
    chunk_size = getattr(writer, "_Writer__chunk_size", None)
    needed = ("record_writer", "message_indices", "num_messages", "message_start_time",
              "message_end_time")
    if (builder is None or statistics is None or not isinstance(chunk_size, int)
            or not all(hasattr(builder, name) for name in needed)
            or not hasattr(writer, "_Writer__maybe_finalize_chunk")):
        return None
    return builder, statistics, chunk_size


class BagWriteError(Exception):
    """The bag could not be written as asked (a full disk, an I/O error); the text is the
    one-line reason, with what the file holds. `disk_full`: the filesystem ran out of room;
    `finished`: the file still got its end (else it stops at its last whole record)."""

    def __init__(self, message: str, *, disk_full: bool, finished: bool) -> None:
        super().__init__(message)
        self.disk_full = disk_full
        self.finished = finished


def disk_full(error: BaseException) -> bool:
    """True for an error that says the filesystem has no room (OSError or BagWriteError)."""
    if isinstance(error, BagWriteError):
        return error.disk_full
    return isinstance(error, OSError) and error.errno in SPACE_ERRNOS


class ReservedFile:
    """The bag's file as the mcap Writer writes it (write, tell, flush), with space in reserve.

    Each write goes straight to the file descriptor (`write_some`, one os.write), so
    `record_end` (the length after the last write that completed) is always the end of a
    whole record. `hold(n)` keeps n bytes of the filesystem in an unnamed file beside it; a
    write that finds the filesystem full releases them and carries on (`full` keeps that
    first error).
    """

    def __init__(self, path: Path) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o644)
        self.position = 0
        self.record_end = 0
        self.full: OSError | None = None
        self.reserved = 0
        try:
            self._reserve_fd: int | None = os.open(
                path.parent, os.O_TMPFILE | os.O_WRONLY | os.O_CLOEXEC, 0o600)
        except (OSError, AttributeError):  # no O_TMPFILE here: no reserve (see the module docstring)
            self._reserve_fd = None

    @property
    def has_reserve(self) -> bool:
        return self._reserve_fd is not None

    def hold(self, size: int) -> bool:
        """Grow the reserve to `size` bytes; False when the filesystem has no room for it."""
        if self._reserve_fd is None or size <= self.reserved:
            return True
        try:
            os.posix_fallocate(self._reserve_fd, 0, size)
        except OSError as error:
            if error.errno in SPACE_ERRNOS:
                return False
            self.release()  # a filesystem that cannot allocate ahead: no reserve
            return True
        self.reserved = size
        return True

    def release(self) -> bool:
        """Give the reserve's space back to the filesystem; False if there was none."""
        if self._reserve_fd is None:
            return False
        os.close(self._reserve_fd)
        self._reserve_fd = None
        self.reserved = 0
        return True

    def write(self, data: bytes) -> int:
        view = memoryview(data).cast("B")
        done = 0
        while done < len(view):
            try:
                written = self.write_some(view[done:])
            except InterruptedError:
                continue
            except OSError as error:
                if error.errno in SPACE_ERRNOS and self.release():
                    self.full = self.full or error
                    continue
                raise
            done += written
            self.position += written
        self.record_end = self.position
        return done

    def write_some(self, data: memoryview) -> int:
        """Write what the file takes of `data` now; return how many bytes (os.write)."""
        return os.write(self._fd, data)

    def tell(self) -> int:
        return self.position

    def flush(self) -> None:
        """Nothing is buffered here."""

    def cut_to(self, length: int) -> None:
        """Cut the file back to `length` bytes (the end of a whole record)."""
        os.ftruncate(self._fd, length)
        os.lseek(self._fd, length, os.SEEK_SET)
        self.position = self.record_end = length

    def close(self) -> None:
        self.release()
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


class Ros2McapWriter:
    """Write one rosbag2-compatible MCAP file; use as a context manager.

        with Ros2McapWriter("run.mcap", custom_data={"scenario": "generic_orbit"}) as bag:
            bag.add_topic("/pendulum/joint_states", "sensor_msgs/msg/JointState", [qos])
            bag.write("/pendulum/joint_states", cdr_bytes, log_time_ns, publish_time_ns)
            bag.add_metadata("run", {"scenario": "generic_orbit"})
    """

    def __init__(self, path: str | os.PathLike, *,
                 chunk_interval_ns: int = DEFAULT_CHUNK_INTERVAL_NS,
                 chunk_size: int = DEFAULT_CHUNK_SIZE,
                 custom_data: Mapping[str, str] | None = None,
                 ros_distro: str | None = None, file: ReservedFile | None = None) -> None:
        """`file`: the file to write into (default: a ReservedFile at `path`)."""
        self.path = Path(path)
        self.chunk_interval_ns = int(chunk_interval_ns)
        self.chunk_size = int(chunk_size)
        self.custom_data = dict(custom_data or {})
        self.ros_distro = ros_distro if ros_distro is not None else os.environ.get("ROS_DISTRO", "jazzy")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._topics: dict[str, TopicRecord] = {}
        self._chunk_start_ns: int | None = None
        self._chunk_opened_wall: float | None = None
        self._first_log_ns: int | None = None
        self._last_log_ns: int | None = None
        self._closed = False
        self._failure: BagWriteError | None = None
        self._summary_bytes = 0      # schemas and channels, repeated in the summary
        self._metadata_records = 0
        self._chunks = 0
        self._largest_message = 0
        self.messages_written = 0
        self.messages_refused = 0    # write() calls refused after a failure
        self._file = file if file is not None else ReservedFile(self.path)  # closed in close()
        if not self._file.hold(self.reserve_needed()):
            self._file.close()
            self.path.unlink(missing_ok=True)
            raise BagWriteError(f"disk full: {self.path.parent} has no room for the "
                                f"{self.reserve_needed() / 2**20:.1f} MiB a bag keeps in reserve "
                                "for its end", disk_full=True, finished=False)
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        try:
            self._guarded(lambda: self._writer.start(
                profile="ros2", library=f"afsmc_pendulum pendulum_bag / {_mcap_library()}"))
            self._guarded(self._write_bag_metadata)
        except BagWriteError:
            self._file.close()  # a file that holds not even its header is no bag
            self.path.unlink(missing_ok=True)
            raise

    # -- context manager ------------------------------------------------------------------------
    def __enter__(self) -> Ros2McapWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()

    # -- topics and messages --------------------------------------------------------------------
    @property
    def topics(self) -> dict[str, TopicRecord]:
        """Topic name -> its record (type, offered QoS, hash, messages written so far)."""
        return self._topics

    def add_topic(self, topic: str, type_name: str, offered_qos: Sequence[QosProfile] = (), *,
                  definition: str | None = None, type_hash: str | None = None) -> None:
        """Create the channel of `topic` (and the schema of its type, once per type).

        `definition` and `type_hash` default to the installed .msg and .json of `type_name`.
        Adding a topic twice keeps the first.
        """
        if topic in self._channels:
            return
        self._check_writable()
        type_name = ros2_format.canonical_type_name(type_name)
        if type_name not in self._schemas:
            text = definition if definition is not None else ros2_format.message_definition(type_name)
            self._schemas[type_name] = self._guarded(lambda: self._writer.register_schema(
                name=type_name, encoding="ros2msg", data=text.encode()))
            self._summary_bytes += 64 + len(type_name) + len(text.encode())
        type_hash = type_hash if type_hash is not None else ros2_format.type_description_hash(type_name)
        offered = tuple(offered_qos)
        metadata = {"offered_qos_profiles": ros2_format.dump_qos_profiles(offered),
                    "topic_type_hash": type_hash}
        self._channels[topic] = self._guarded(lambda: self._writer.register_channel(
            topic=topic, message_encoding="cdr", schema_id=self._schemas[type_name], metadata=metadata))
        self._summary_bytes += 64 + len(topic) + sum(len(k) + len(v) + 8 for k, v in metadata.items())
        self._topics[topic] = TopicRecord(topic, type_name, offered, type_hash)

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        """Append one CDR message of `topic` (added before) received at log_time_ns [ns].

        BagWriteError once the file cannot take more (this message is then not in it)."""
        if self._failure is not None:
            self.messages_refused += 1
            raise self._failure
        if (self._chunk_start_ns is not None
                and log_time_ns - self._chunk_start_ns >= self.chunk_interval_ns):
            try:
                self.flush()
            except BagWriteError:
                self.messages_refused += 1
                raise
        channel = self._channels[topic]
        try:
            self._writer.add_message(channel_id=channel, log_time=int(log_time_ns), data=data,
                                     publish_time=int(publish_time_ns))
        except OSError as error:
            self._fail(error, finished=False)
            raise self._failure from None
        self.messages_written += 1
        self._stop_if_full()
        self._largest_message = max(self._largest_message, len(data))
        if self._chunk_start_ns is None:
            self._chunk_start_ns = int(log_time_ns)
            self._chunk_opened_wall = time.monotonic()
        self._topics[topic].message_count += 1
        if self._first_log_ns is None or log_time_ns < self._first_log_ns:
            self._first_log_ns = int(log_time_ns)
        if self._last_log_ns is None or log_time_ns > self._last_log_ns:
            self._last_log_ns = int(log_time_ns)

    def write_batch(self, batches: Sequence[MessageBatch]) -> None:
        """Append the messages of `batches` in log-time order, those of equal log time in the
        order of the batches (each batch's in its own order): the file `write` would give
        called message by message in that order, chunks closed at the same messages.

        BagWriteError as from `write`; the messages not in the file are counted as refused."""
        batches = [batch for batch in batches if len(batch.log_times_ns)]
        total = sum(len(batch.log_times_ns) for batch in batches)
        if not total:
            return
        if self._failure is not None:
            self.messages_refused += total
            raise self._failure
        log = np.concatenate([np.asarray(b.log_times_ns, dtype=np.int64) for b in batches])
        group = np.concatenate([np.full(len(b.log_times_ns), g) for g, b in enumerate(batches)])
        order = np.lexsort((group, log))
        internals = _open_chunk(self._writer)
        if internals is None:
            for g, i in zip(group[order].tolist(), (order - np.searchsorted(group, group[order])).tolist()):
                batch = batches[g]
                self.write(batch.topic, batch.messages[i].tobytes(), int(batch.log_times_ns[i]),
                           int(batch.publish_times_ns[i]))
            return
        self._write_records(internals, self._records(batches, order, log[order]))

    def write_messages(self, messages: Sequence[tuple[str, bytes, int, int]]) -> None:
        """Append `messages`, each (topic, CDR bytes, log_time_ns, publish_time_ns) of a topic
        added before, in non-decreasing log time: the file `write` would give called for each
        in turn (a recorder's take, sorted by receive time).

        BagWriteError as from `write`; `messages_written` then tells how many of them (the
        first ones) are in the file, the others are counted as refused."""
        if not messages:
            return
        if any(later[2] < earlier[2] for earlier, later in zip(messages, messages[1:])):
            raise ValueError("write_messages: the messages are not in log-time order")
        if self._failure is not None:
            self.messages_refused += len(messages)
            raise self._failure
        internals = _open_chunk(self._writer) if len(messages) >= _FEWEST_IN_BULK else None
        if internals is None:
            for index, (topic, data, log_time_ns, publish_time_ns) in enumerate(messages):
                try:
                    self.write(topic, data, log_time_ns, publish_time_ns)
                except BagWriteError:
                    self.messages_refused += len(messages) - index - 1
                    raise
            return
        channel_of, pack, opcode = self._channels, _MESSAGE_HEAD_STRUCT.pack, int(Opcode.MESSAGE)
        parts, sizes, channels, log = [], [], [], []
        for topic, data, log_time_ns, publish_time_ns in messages:
            channel = channel_of[topic]
            parts.append(pack(opcode, 22 + len(data), channel, 0, log_time_ns, publish_time_ns))
            parts.append(data)
            sizes.append(31 + len(data))
            channels.append(channel)
            log.append(log_time_ns)
        ends = np.cumsum(np.array(sizes, dtype=np.int64))
        self._largest_message = max(self._largest_message, max(sizes) - 31)
        self._write_records(internals, _Records(memoryview(b"".join(parts)), np.array(log, dtype=np.int64),
                                                np.array(channels, dtype=np.int64),
                                                ends - np.array(sizes, dtype=np.int64), ends))

    def _records(self, batches: Sequence[MessageBatch], order: np.ndarray, log: np.ndarray
                 ) -> _Records:
        """Every message of `batches` as its whole MCAP Message record, in the file order
        `order` (indexes into the batches' messages one after the other)."""
        heads, sizes, channels, groups, rows = [], [], [], [], []
        for g, batch in enumerate(batches):
            count, size = batch.messages.shape
            channel = self._channels[batch.topic]
            head = np.zeros(count, dtype=_MESSAGE_HEAD)
            head["opcode"] = int(Opcode.MESSAGE)
            head["length"] = 22 + size
            head["channel"] = channel
            head["log_time"] = batch.log_times_ns
            head["publish_time"] = batch.publish_times_ns
            heads.append(head.view(np.uint8).reshape(count, 31))
            sizes.append(np.full(count, 31 + size, dtype=np.int64))
            channels.append(np.full(count, channel, dtype=np.int64))
            groups.append(np.full(count, g, dtype=np.int64))
            rows.append(np.arange(count, dtype=np.int64))
            self._largest_message = max(self._largest_message, size)
        size_of = np.concatenate(sizes)[order]
        ends = np.cumsum(size_of)
        starts = ends - size_of
        data = _file_order_bytes(heads, [batch.messages for batch in batches], np.concatenate(groups)[order],
                                 np.concatenate(rows)[order], log, starts, int(ends[-1]))
        return _Records(memoryview(data), log, np.concatenate(channels)[order], starts, ends)

    def _write_records(self, internals: tuple, records: _Records) -> None:
        """Append `records` to mcap's open chunk, closing chunks where `write` would: once the
        open chunk spans chunk_interval_ns of log time, or after the record that takes it
        beyond chunk_size bytes."""
        builder, statistics, chunk_size = internals
        log, starts, ends, total = records.log, records.starts, records.ends, len(records.log)
        i = 0
        while i < total:
            if self._failure is not None:  # the last chunk went into the reserve: no more
                self.messages_refused += total - i
                raise self._failure
            if self._chunk_start_ns is not None:
                stop = int(np.searchsorted(log, self._chunk_start_ns + self.chunk_interval_ns, "left"))
                if stop <= i:  # the open chunk spans chunk_interval_ns: close it (as `write` does)
                    try:
                        self.flush()
                    except BagWriteError:
                        self.messages_refused += total - i
                        raise
                    continue
            else:
                stop = int(np.searchsorted(log, int(log[i]) + self.chunk_interval_ns, "left"))
            full = int(np.searchsorted(ends, chunk_size - builder.count + starts[i], "right")) + 1
            end = min(stop, full, total)
            self._append(builder, statistics, records.data[starts[i]:ends[end - 1]], log[i:end],
                         records.channels[i:end], starts[i:end] - starts[i])
            if end == full:
                try:
                    self._guarded(self._writer._Writer__maybe_finalize_chunk)
                except BagWriteError:
                    self.messages_refused += total - end
                    raise
            i = end

    def _append(self, builder, statistics, data: memoryview, log: np.ndarray, channel_of: np.ndarray,
                offsets: np.ndarray) -> None:
        """Append whole Message records (`data`; each one's log time, channel and offset in
        it) to mcap's open chunk and count them as `write` does."""
        count = len(log)
        base = builder.count
        builder.record_writer.write(data)
        first, last = int(log.min()), int(log.max())
        if builder.num_messages == 0:
            builder.message_start_time = first
        else:
            builder.message_start_time = min(builder.message_start_time, first)
        builder.message_end_time = max(builder.message_end_time, last)
        builder.num_messages += count
        if statistics.message_count == 0:
            statistics.message_start_time = first
        else:
            statistics.message_start_time = min(statistics.message_start_time, first)
        statistics.message_end_time = max(statistics.message_end_time, last)
        statistics.message_count += count
        entries = np.empty((count, 2), dtype="<u8")
        entries[:, 0] = log
        entries[:, 1] = offsets + base
        ids, firsts, counts = np.unique(channel_of, return_index=True, return_counts=True)
        topic_of = {channel: topic for topic, channel in self._channels.items()}
        for k in np.argsort(firsts, kind="stable"):
            channel = int(ids[k])
            index = builder.message_indices.get(channel)
            if not isinstance(index, _PackedMessageIndex):
                earlier = index.records if index is not None else []
                index = _PackedMessageIndex(channel, [np.array(earlier, dtype="<u8").tobytes()])
                builder.message_indices[channel] = index
            if index.records:  # entries `write` added since: keep them before these
                index.packed.append(np.array(index.records, dtype="<u8").tobytes())
                index.records.clear()
            index.packed.append(entries[channel_of == channel].tobytes())
            statistics.channel_message_counts[channel] += int(counts[k])
            self._topics[topic_of[channel]].message_count += int(counts[k])
        self.messages_written += count
        if self._chunk_start_ns is None:
            self._chunk_start_ns = first
            self._chunk_opened_wall = time.monotonic()
        if self._first_log_ns is None or first < self._first_log_ns:
            self._first_log_ns = first
        if self._last_log_ns is None or last > self._last_log_ns:
            self._last_log_ns = last

    def flush(self) -> None:
        """Close the open chunk (if it has messages) and hand everything to the OS; then grow
        the reserve to what the file's end needs now (a filesystem with no room for that is
        full: BagWriteError from the next write)."""
        self._check_writable()
        had_chunk = self._chunk_start_ns is not None
        self._guarded(self._writer.flush)
        self._chunk_start_ns = None
        self._chunk_opened_wall = None
        if had_chunk:
            self._chunks += 1
            if not self._file.hold(self.reserve_needed() * 3 // 2) \
                    and not self._file.hold(self.reserve_needed()):
                self._fail(OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)), finished=True)

    def flush_if_older_than(self, seconds: float) -> None:
        """`flush` if the open chunk was opened more than `seconds` of wall time ago.

        For a recorder whose topics may fall silent: call it from a timer, so that the last
        messages before a crash are never held back longer than that.
        """
        if self._chunk_opened_wall is not None and time.monotonic() - self._chunk_opened_wall >= seconds:
            self.flush()

    def add_metadata(self, name: str, values: Mapping[str, str]) -> None:
        """Write a metadata record `name` of string keys and values (e.g. run information)."""
        self._check_writable()
        record = {str(k): str(v) for k, v in values.items()}
        self._guarded(lambda: self._writer.add_metadata(name, record))
        self._metadata_records += 1
        self._summary_bytes += 32 + len(name)

    # -- failures -------------------------------------------------------------------------------
    @property
    def failure(self) -> BagWriteError | None:
        """Why the file takes no more (None while it does)."""
        return self._failure

    @property
    def disk_full(self) -> bool:
        return self._failure is not None and self._failure.disk_full

    def reserve_needed(self) -> int:
        """Bytes the file still needs at most: one chunk (chunk_size, its compression's
        overhead and message indexes of 16 bytes a message, at most half a chunk of records
        that hold 31 bytes or more each, one message beyond it) and the end (the summary
        repeats schemas and channels, one index per chunk and metadata record, the final
        rosbag2 metadata)."""
        chunk = self.chunk_size * 8 // 5 + self._largest_message * 2 + 65536
        end = (65536 + self._summary_bytes + self._chunks * (128 + 16 * len(self._channels))
               + self._metadata_records * 64 + 2 * len(self.bag_metadata_yaml()))
        return chunk + end

    def _check_writable(self) -> None:
        if self._closed:
            raise ValueError(f"{self.path}: the bag is closed")
        if self._failure is not None:
            raise self._failure

    def _guarded(self, operation):
        """Run a write of the mcap Writer; a write error ends the file's data (see `_fail`)."""
        try:
            result = operation()
        except OSError as error:
            self._fail(error, finished=False)
            raise self._failure from None
        self._stop_if_full()
        return result

    def _stop_if_full(self) -> None:
        if self._file.full is not None and self._failure is None:
            self._fail(self._file.full, finished=True)  # it went into the reserve: stop here

    def _fail(self, error: OSError, *, finished: bool) -> None:
        """Take no more writes. `finished`: the mcap Writer is whole (its last write went into
        the reserve), so `close` can still write the end; else the file is cut back to its
        last whole record at once and stays without an end."""
        full = error.errno in SPACE_ERRNOS
        what = "disk full" if full else f"cannot write: {error.strerror or error}"
        if finished:
            text = (f"{what} writing {self.path}: it holds the {self.messages_written} messages "
                    "written so far and is finished, marked incomplete")
        else:
            self._file.cut_to(self._file.record_end)
            text = (f"{what} writing {self.path}: it holds {self.messages_written} messages up to "
                    "its last whole chunk, without its summary: run `recover` on it (on a disk "
                    "with room) for a finished copy")
        self._failure = BagWriteError(text, disk_full=full, finished=finished)

    # -- end ------------------------------------------------------------------------------------
    def bag_metadata_yaml(self) -> str:
        """rosbag2's serialized_metadata of what has been written so far."""
        start = self._first_log_ns if self._first_log_ns is not None else _INT64_MAX
        duration = (self._last_log_ns - self._first_log_ns) if self._first_log_ns is not None else 0
        return ros2_format.bag_metadata_yaml(
            list(self._topics.values()), self.path.name, start, duration,
            custom_data=self.custom_data, ros_distro=self.ros_distro)

    def _write_bag_metadata(self) -> None:
        self._writer.add_metadata("rosbag2", {"serialized_metadata": self.bag_metadata_yaml()})

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Close the last chunk, write the final `rosbag2` metadata and the summary.

        After a full disk the reserve is released first, and a file that refused writes gets
        the record `incomplete`. BagWriteError when the end could not be written: the file is
        then cut back to its last whole record, without summary (see the module docstring)."""
        if self._closed:
            return
        self._closed = True
        if self._failure is not None and not self._failure.finished:
            self._file.close()
            raise self._failure
        try:
            self._file.release()  # the end may use what was kept for it
            self._writer.flush()
            if self._failure is not None:
                reason = "disk full" if self._failure.disk_full else str(self._failure)
                self.custom_data[INCOMPLETE_RECORD] = reason
                self._writer.add_metadata(INCOMPLETE_RECORD, {
                    "reason": reason, "messages_written": str(self.messages_written),
                    "messages_refused": str(self.messages_refused)})
            self._write_bag_metadata()
            data_end = self._file.record_end
            try:
                self._writer.finish()
            except OSError:
                self._file.cut_to(data_end)
                raise
        except OSError as error:
            self._file.cut_to(self._file.record_end)
            full = error.errno in SPACE_ERRNOS
            self._failure = BagWriteError(
                f"{'disk full' if full else f'cannot write: {error.strerror or error}'} writing the end "
                f"of {self.path}: it holds {self.messages_written} messages without its summary: run "
                "`recover` on it (on a disk with room) for a finished copy", disk_full=full, finished=False)
            raise self._failure from None
        finally:
            self._file.close()


def _mcap_library() -> str:
    from mcap.writer import LIBRARY_IDENTIFIER

    return LIBRARY_IDENTIFIER
