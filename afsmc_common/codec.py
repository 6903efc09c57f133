"""Fixed-layout CDR of the project's ROS 2 messages: JointState, JointTrajectory windows, Clock.

What the hot paths exchange and the offline bag holds, packed without ROS: the nodes' loop
(`JointStateLayout`, `ClockLayout`, `encode_window` / `decode_window` of reference windows), the
offline bag's bulk encoders (`joint_state_rows`, `clock_rows`, `window_rows`) and `joint_state`
(any JointState, its layout cached per shape). Messages of other shapes are not written here;
`decode_joint_state`, the reader of bags, is rosbags' deserializer.

Why fixed layouts: a message of known shape is packed or unpacked in one precomputed
`struct.Struct` (a `_Layout`). bench/codec.py measures it in one run beside rclpy (a 2001-point
window: `encode_window` against building the JointTrajectory and `serialize_message`) and beside
rosbags' generic serializer.

Format: classic CDR (XCDR1, little endian), as Fast DDS writes ROS 2 messages. A 4-byte
encapsulation header 0x00 0x01 0x00 0x00, then every primitive aligned to its size counted from
the end of that header, with zeroed padding and nothing after the last field. A string is a
uint32 length including its NUL, the UTF-8 bytes and the NUL; a sequence is a uint32 count, then
its elements (a float64[] is 8-aligned only if it has any). Field layouts, from the .msg files:

    builtin_interfaces/Time, Duration: int32 sec, uint32 nanosec
    std_msgs/Header: Time stamp, string frame_id
    sensor_msgs/JointState: Header header, string[] name, float64[] position, velocity, effort
    trajectory_msgs/JointTrajectory: Header header, string[] joint_names,
                                     JointTrajectoryPoint[] points
    trajectory_msgs/JointTrajectoryPoint: float64[] positions, velocities, accelerations, effort,
                                          Duration time_from_start
    rosgraph_msgs/Clock: Time clock

Why not `rclpy.serialization.serialize_message` for the bytes of a bag: its buffer is sized by
the Fast-DDS type support's `get_serialized_size`, which adds the alignment of a sequence's
element type after the sequence length even when the sequence is empty. The stream it then
writes is correct, but the buffer is longer than the stream and the extra tail is uninitialised
memory. For a JointState with one joint and an empty `effort` (float64[] starting at an offset
of 4 mod 8) that is 4 bytes: 76 instead of 72; an empty JointState is 44 instead of 36. Strict
readers (rosbags) reject such a buffer ("CDR message size mismatch"), and the padding inside it
is not zeroed either, so two runs of the same scenario would not give the same bag bytes. The
layouts' decoders (what the nodes receive from any publisher) therefore accept a longer buffer
and never compare padding bytes.

The `*_rows` functions encode many messages of one shape at once (an offline run's, known in
advance): a numpy array of one row of bytes per message, the template's constant bytes with the
stamps and values put in place column by column, each row the bytes of the one-message encoder.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from functools import lru_cache
from typing import NamedTuple

import numpy as np

from .reference_window import ReferenceWindow
from .stamps import NANOSECONDS_PER_SECOND

#: CDR little-endian encapsulation header
ENCAPSULATION = b"\x00\x01\x00\x00"
_STAMP = struct.Struct("<iI")  # builtin_interfaces/Time or Duration
_UINT32 = struct.Struct("<I")
_CLOCK = struct.Struct("<4siI")


#: bytes a message needs for header.stamp: the 4-byte encapsulation header, int32 sec, uint32 nanosec
HEADER_STAMP_END = 4 + _STAMP.size


def header_stamp_ns(data: bytes | memoryview) -> int:
    """Return header.stamp [ns] of a serialized message that starts with std_msgs/Header
    (either byte order, as the encapsulation header says).

    Raises ValueError for data shorter than HEADER_STAMP_END (12) bytes: no stamp to read.
    """
    if len(data) < HEADER_STAMP_END:
        raise ValueError(f"a {len(data)}-byte message has no header stamp "
                         f"(it needs {HEADER_STAMP_END} bytes)")
    little = data[1] & 1
    sec, nanosec = struct.unpack_from("<iI" if little else ">iI", data, 4)
    return sec * NANOSECONDS_PER_SECOND + nanosec


def _padding(offset: int, size: int) -> int:
    """Bytes that align body offset `offset` to a primitive of `size` bytes."""
    return -offset % size


# --- fixed layouts ---------------------------------------------------------------------------

class _Layout:
    """The struct format of a CDR body part whose sequence lengths are known, so that it packs
    or unpacks in one `struct` call. `offset` is the body offset reached; `padding` lists the
    (start, end) body offsets of its alignment bytes; constant bytes (strings, say) are `s`
    fields."""

    def __init__(self, offset: int = 0) -> None:
        self.offset = offset
        self.fmt: list[str] = []
        self.padding: list[tuple[int, int]] = []

    def align(self, size: int) -> None:
        padding = _padding(self.offset, size)
        if padding:
            self.fmt.append(f"{padding}x")
            self.padding.append((self.offset, self.offset + padding))
            self.offset += padding

    def primitive(self, code: str, size: int, count: int = 1) -> None:
        self.align(size)
        self.fmt.append(f"{count}{code}" if count != 1 else code)
        self.offset += size * count

    def constant(self, data: bytes, padding: Sequence[tuple[int, int]] = ()) -> None:
        """Constant bytes here; `padding`: their alignment bytes (offsets within `data`)."""
        self.fmt.append(f"{len(data)}s")
        self.padding += [(self.offset + start, self.offset + end) for start, end in padding]
        self.offset += len(data)

    def float64_sequence(self, count: int) -> int:
        """A float64[] of `count` values (the count packed too); return their body offset."""
        self.primitive("I", 4)
        if count:
            self.align(8)
        offset = self.offset
        if count:
            self.primitive("d", 8, count)
        return offset

    def time(self) -> None:
        self.primitive("i", 4)
        self.primitive("I", 4)

    def body_struct(self) -> struct.Struct:
        """The format of this body part alone."""
        return struct.Struct("<" + "".join(self.fmt))

    def message_struct(self) -> struct.Struct:
        """The format of a whole message (its first field ENCAPSULATION) from body offset 0."""
        return struct.Struct("<4s" + "".join(self.fmt))


def _strings(offset: int, frame_id: str, names: Sequence[str]) -> tuple[bytes, list[tuple[int, int]]]:
    """The CDR of string frame_id, then string[] names, from body offset `offset`; and the
    (start, end) offsets within it of its alignment bytes. A string is a uint32 length
    including its NUL (4-aligned), the UTF-8 bytes and the NUL."""
    data = bytearray()
    padding = []

    def uint32(value: int) -> None:
        fill = _padding(offset + len(data), 4)
        if fill:
            padding.append((len(data), len(data) + fill))
            data.extend(bytes(fill))
        data.extend(_UINT32.pack(value))

    def string(text: str) -> None:
        encoded = text.encode()
        uint32(len(encoded) + 1)
        data.extend(encoded + b"\x00")

    string(frame_id)
    uint32(len(names))
    for name in names:
        string(name)
    return bytes(data), padding


def _header_layout(frame_id: str, names: Sequence[str]) -> tuple[_Layout, bytes]:
    """Layout of Header (stamp packed, frame_id constant) then a constant string[]; and the
    constant's bytes."""
    layout = _Layout()
    layout.time()
    constant, padding = _strings(layout.offset, frame_id, names)
    layout.constant(constant, padding)
    return layout, constant


# --- sensor_msgs/JointState ------------------------------------------------------------------

class JointStateLayout:
    """A sensor_msgs/JointState of fixed names and array sizes, as CDR bytes.

    `encode(stamp_ns, position, velocity, effort)` returns the serialized message (what
    Publisher.publish accepts as bytes); `decode(data)` returns (stamp_ns, position, velocity)
    of bytes with exactly this layout, else None. Padding bytes are not compared on decoding
    (other writers may leave them uninitialised), every other byte but the stamp and the
    values is.
    """

    def __init__(self, names: Sequence[str], positions: int, velocities: int = 0,
                 efforts: int = 0, frame_id: str = "") -> None:
        self.names = tuple(names)
        self.sizes = (positions, velocities, efforts)
        layout, self._constant = _header_layout(frame_id, self.names)
        self.position_offset, self.velocity_offset, self.effort_offset = (
            4 + layout.float64_sequence(count) for count in self.sizes)
        self._packer = layout.message_struct()
        self.size = 4 + layout.offset
        # the message with stamp and values 0, and the bytes a decoded message must repeat:
        # all but the stamp, the padding and the values
        self.template = self.encode(0, [0.0] * positions, [0.0] * velocities, [0.0] * efforts)
        skipped = sorted([(start + 4, end + 4) for start, end in layout.padding]
                         + [(offset, offset + 8 * count) for offset, count in zip(
                             (self.position_offset, self.velocity_offset, self.effort_offset),
                             self.sizes)])
        checked, start = [], HEADER_STAMP_END
        for skip_start, skip_end in skipped:
            if skip_start > start:
                checked.append((start, skip_start))
            start = max(start, skip_end)
        if self.size > start:
            checked.append((start, self.size))
        self._checked = [(start, end, self.template[start:end]) for start, end in checked]
        self._position = struct.Struct(f"<{positions}d")
        self._velocity = struct.Struct(f"<{velocities}d")

    def encode(self, stamp_ns: int, position: Sequence[float], velocity: Sequence[float] = (),
               effort: Sequence[float] = ()) -> bytes:
        """Return the message stamped `stamp_ns` [ns] with these values (sizes as declared)."""
        sec, nanosec = divmod(stamp_ns, NANOSECONDS_PER_SECOND)
        sizes = self.sizes
        return self._packer.pack(ENCAPSULATION, sec, nanosec, self._constant,
                                 sizes[0], *position, sizes[1], *velocity, sizes[2], *effort)

    def decode(self, data: bytes) -> tuple[int, tuple[float, ...], tuple[float, ...]] | None:
        """Return (stamp_ns, position, velocity) if `data` has this layout, else None."""
        if len(data) < self.size or data[:2] != b"\x00\x01":
            return None
        for start, end, expected in self._checked:
            if data[start:end] != expected:
                return None
        sec, nanosec = _STAMP.unpack_from(data, 4)
        return (sec * NANOSECONDS_PER_SECOND + nanosec,
                self._position.unpack_from(data, self.position_offset),
                self._velocity.unpack_from(data, self.velocity_offset))


@lru_cache(maxsize=256)
def _joint_state_layout(frame_id: str, names: tuple[str, ...], sizes: tuple[int, int, int]
                        ) -> JointStateLayout:
    return JointStateLayout(names, *sizes, frame_id=frame_id)


def joint_state(stamp_ns: int, names: Sequence[str], position: Sequence[float],
                velocity: Sequence[float] = (), effort: Sequence[float] = (),
                frame_id: str = "") -> bytes:
    """Return the CDR of a sensor_msgs/msg/JointState stamped `stamp_ns` [ns] (any shape)."""
    layout = _joint_state_layout(frame_id, tuple(names), (len(position), len(velocity), len(effort)))
    return layout.encode(int(stamp_ns), position, velocity, effort)


# --- rosgraph_msgs/Clock ---------------------------------------------------------------------

def clock(time_ns: int) -> bytes:
    """Return the CDR of a rosgraph_msgs/msg/Clock at `time_ns` [ns]."""
    sec, nanosec = divmod(time_ns, NANOSECONDS_PER_SECOND)
    return _CLOCK.pack(ENCAPSULATION, sec, nanosec)


def _template_rows(template: bytes, count: int) -> np.ndarray:
    """`count` rows of the bytes `template` (uint8, shape (count, len(template)))."""
    return np.tile(np.frombuffer(template, dtype=np.uint8), (count, 1))


def _put_stamps(rows: np.ndarray, offset: int, stamps_ns: np.ndarray) -> None:
    """Write builtin_interfaces/Time (int32 sec, uint32 nanosec) of each stamp [ns] at `offset`."""
    sec, nanosec = np.divmod(np.asarray(stamps_ns, dtype=np.int64), NANOSECONDS_PER_SECOND)
    if sec.size and (sec.min() < -2**31 or sec.max() >= 2**31):
        raise ValueError("a stamp beyond int32 seconds has no builtin_interfaces/Time")
    rows[:, offset:offset + 4] = sec.astype("<i4").view(np.uint8).reshape(-1, 4)
    rows[:, offset + 4:offset + 8] = nanosec.astype("<u4").view(np.uint8).reshape(-1, 4)


def _put_doubles(rows: np.ndarray, offset: int, values: np.ndarray) -> None:
    """Write the float64 values[i, :] of row i contiguously from `offset`."""
    width = 8 * values.shape[1]
    if width:
        rows[:, offset:offset + width] = np.ascontiguousarray(values, dtype="<f8").view(
            np.uint8).reshape(-1, width)


def joint_state_rows(stamps_ns: np.ndarray, names: Sequence[str], position: np.ndarray,
                     velocity: np.ndarray | None = None, effort: np.ndarray | None = None,
                     frame_id: str = "") -> np.ndarray:
    """Return the CDR of n JointStates of the same shape: row i (uint8) is the bytes of
    `joint_state(stamps_ns[i], names, position[i], velocity[i], effort[i])`; the value arrays
    have shape (n, their count), None for none."""
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    count = stamps.shape[0]
    arrays = [np.empty((count, 0)) if values is None else np.asarray(values, dtype=float).reshape(count, -1)
              for values in (position, velocity, effort)]
    layout = _joint_state_layout(frame_id, tuple(names), tuple(a.shape[1] for a in arrays))
    rows = _template_rows(layout.template, count)
    _put_stamps(rows, 4, stamps)
    for offset, values in zip((layout.position_offset, layout.velocity_offset, layout.effort_offset),
                              arrays):
        _put_doubles(rows, offset, values)
    return rows


def clock_rows(stamps_ns: np.ndarray) -> np.ndarray:
    """Return the CDR of n rosgraph_msgs/Clock: row i is the bytes of `clock(stamps_ns[i])`."""
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    rows = _template_rows(clock(0), stamps.shape[0])
    _put_stamps(rows, 4, stamps)
    return rows


class ClockLayout:
    """rosgraph_msgs/Clock {builtin_interfaces/Time clock} as CDR bytes."""

    size = 12
    encode = staticmethod(clock)

    @staticmethod
    def decode(data: bytes) -> int | None:
        """Return the clock [ns], or None if `data` is not a little-endian Clock."""
        if len(data) < 12 or data[:2] != b"\x00\x01":
            return None
        sec, nanosec = _STAMP.unpack_from(data, 4)
        return sec * NANOSECONDS_PER_SECOND + nanosec


# --- one-joint reference windows -------------------------------------------------------------
# A reference window is a JointTrajectory of M + 1 points of one joint, each with one position,
# velocity and acceleration and no effort. Building and (de)serialising that many point objects
# through rclpy costs tens of milliseconds per window, so the reference node publishes the bytes
# `encode_window` packs in one `struct` call and the controller unpacks them the same way.

_WINDOW_DIMS = (1, 1, 1, 0)


def _points(layout: _Layout, count: int, dims: tuple[int, ...]) -> None:
    """Append `count` JointTrajectoryPoints whose arrays have `dims` values to `layout`."""
    for _ in range(count):
        for size in dims:
            layout.float64_sequence(size)
        layout.time()


@lru_cache(maxsize=64)
def _window_layout(frame_id: str, joint_name: str, count: int) -> tuple[struct.Struct, bytes]:
    """The format of a window of `count` points (a trajectory_msgs/JointTrajectory: Header,
    joint_names [joint_name], JointTrajectoryPoint[] with one position, velocity and
    acceleration and no effort each), and its constant bytes (frame_id and joint_names)."""
    layout, constant = _header_layout(frame_id, (joint_name,))
    layout.primitive("I", 4)
    _points(layout, count, _WINDOW_DIMS)
    return layout.message_struct(), constant


class WindowError(ValueError):
    """Bytes that are not a usable reference window; the message says why, `kind` what is wrong:
    "malformed" (not a JointTrajectory of increasing times with a value at every point),
    "joint" (the joint is missing) or "nonfinite" (a value is NaN or infinite)."""

    def __init__(self, message: str, kind: str = "malformed") -> None:
        super().__init__(message)
        self.kind = kind


@lru_cache(maxsize=16)
def _window_values(count: int) -> tuple[float, ...]:
    """The packed values of `count` window points with every sample and time 0 (the lengths)."""
    return (1, 0.0, 1, 0.0, 1, 0.0, 0, 0, 0) * count


def encode_window(stamp_ns: int, joint_name: str, offsets_ns: Sequence[int],
                  phi: Sequence[float], phi_dot: Sequence[float], phi_ddot: Sequence[float],
                  frame_id: str = "") -> bytes:
    """Return the CDR bytes of a JointTrajectory: header.stamp = stamp_ns, joint_names
    [joint_name], point j with time_from_start = offsets_ns[j] and the three samples."""
    count = len(offsets_ns)
    if not (len(phi) == len(phi_dot) == len(phi_ddot) == count):
        raise ValueError("a window needs as many samples of each signal as time offsets")
    packer, constant = _window_layout(frame_id, joint_name, count)
    values = list(_window_values(count))
    values[1::9] = phi
    values[3::9] = phi_dot
    values[5::9] = phi_ddot
    values[7::9] = [offset // NANOSECONDS_PER_SECOND for offset in offsets_ns]
    values[8::9] = [offset % NANOSECONDS_PER_SECOND for offset in offsets_ns]
    sec, nanosec = divmod(stamp_ns, NANOSECONDS_PER_SECOND)
    return packer.pack(ENCAPSULATION, sec, nanosec, constant, count, *values)


@lru_cache(maxsize=16)
def _window_value_offsets(frame_id: str, joint_name: str, count: int) -> np.ndarray:
    """Message offsets of the phi, phi_dot, phi_ddot values of `count` window points (3, count)."""
    layout, _ = _header_layout(frame_id, (joint_name,))
    layout.primitive("I", 4)
    offsets = np.empty((3, count), dtype=np.int64)
    for j in range(count):
        for signal in range(3):
            offsets[signal, j] = 4 + layout.float64_sequence(1)
        layout.float64_sequence(0)
        layout.time()
    return offsets


def window_rows(stamps_ns: np.ndarray, joint_name: str, offsets_ns: Sequence[int],
                phi: np.ndarray, phi_dot: np.ndarray, phi_ddot: np.ndarray,
                frame_id: str = "") -> np.ndarray:
    """Return the CDR of n reference windows with the same time offsets: row i is the bytes of
    `encode_window(stamps_ns[i], joint_name, offsets_ns, phi[i], phi_dot[i], phi_ddot[i])`
    (sample arrays of shape (n, len(offsets_ns)))."""
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    points = len(offsets_ns)
    zeros = [0.0] * points
    rows = _template_rows(encode_window(0, joint_name, offsets_ns, zeros, zeros, zeros, frame_id),
                          stamps.shape[0])
    _put_stamps(rows, 4, stamps)
    value_offsets = _window_value_offsets(frame_id, joint_name, points)
    for offsets, values in zip(value_offsets, (phi, phi_dot, phi_ddot)):
        columns = (offsets[:, None] + np.arange(8)).ravel()
        rows[:, columns] = np.ascontiguousarray(values, dtype="<f8").view(np.uint8).reshape(
            stamps.shape[0], -1)
    return rows


class _Reader:
    """Walks a CDR message; `offset` is a message offset (the body starts at 4)."""

    def __init__(self, data: bytes | memoryview) -> None:
        self.data = data
        self.offset = 4

    def take(self, fmt: str, size: int, align: int) -> tuple:
        start = self.offset + _padding(self.offset - 4, align)
        values = struct.unpack_from("<" + fmt, self.data, start)
        self.offset = start + size
        return values

    def string(self) -> str:
        (length,) = self.take("I", 4, 4)
        if length < 1 or self.offset + length > len(self.data):
            raise WindowError(f"bad string length {length}")
        text = bytes(self.data[self.offset:self.offset + length - 1]).decode()
        self.offset += length
        return text

    def doubles(self) -> tuple[float, ...]:
        (count,) = self.take("I", 4, 4)
        if count == 0:
            return ()
        if count > len(self.data):
            raise WindowError(f"bad array length {count}")
        return self.take(f"{count}d", 8 * count, 8)


class CdrError(ValueError):
    """Bytes that are not the CDR message they are read as; the message says why."""


class JointStateFields(NamedTuple):
    """The fields of a sensor_msgs/JointState: header stamp [ns], frame_id and the arrays."""

    stamp_ns: int
    frame_id: str
    name: tuple[str, ...]
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]


@lru_cache(maxsize=1)
def _typestore():
    """rosbags' message types of ROS 2 Jazzy (built once, on first use: ~0.1 s)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def decode_joint_state(data: bytes | memoryview) -> JointStateFields:
    """Return the fields of any little-endian CDR sensor_msgs/JointState (what rclpy's
    deserialize_message gives, without ROS); CdrError when the bytes are not one.

    The reader of bags and replays, where messages of any shape come: rosbags' deserializer
    (as fast as a reader written here, bench/codec.py), which takes the stream with at most
    the 3 bytes of padding a DDS payload may add after it."""
    from rosbags.serde import SerdeError

    if bytes(data[:2]) != ENCAPSULATION[:2]:
        raise CdrError(f"not a JointState: not little-endian CDR (encapsulation {bytes(data[:4]).hex()})")
    try:
        message = _typestore().deserialize_cdr(bytes(data), "sensor_msgs/msg/JointState")
    except (SerdeError, IndexError, OverflowError, MemoryError) as error:
        raise CdrError(f"not a JointState: {error}") from None
    stamp = message.header.stamp
    return JointStateFields(stamp.sec * NANOSECONDS_PER_SECOND + stamp.nanosec, message.header.frame_id,
                            tuple(message.name), tuple(message.position.tolist()),
                            tuple(message.velocity.tolist()), tuple(message.effort.tolist()))


def decode_window(data: bytes | memoryview, joint_name: str | None = None) -> ReferenceWindow:
    """Return the samples of `joint_name` (default: the first joint) of a CDR JointTrajectory.

    Point times are header.stamp + time_from_start. Any JointTrajectory is read (a general
    walk when the one-joint layout does not fit). Raises WindowError (and nothing else, for
    any bytes) when the bytes are not a JointTrajectory (kind "malformed"), the joint is
    missing ("joint"), a point lacks a value or has fewer than 2 points ("malformed"), a value
    is not finite ("nonfinite"), or the times do not increase ("malformed").
    """
    try:
        if bytes(data[:2]) != ENCAPSULATION[:2]:
            raise WindowError("not little-endian CDR")
        reader = _Reader(data)
        sec, nanosec = reader.take("iI", 8, 4)
        start_ns = sec * NANOSECONDS_PER_SECOND + nanosec
        reader.string()  # frame_id
        (name_count,) = reader.take("I", 4, 4)
        if name_count > len(data):
            raise WindowError(f"bad joint count {name_count}")
        names = tuple(reader.string() for _ in range(name_count))
        if not names:
            raise WindowError("the window names no joint")
        if joint_name is None:
            index = 0
        elif joint_name in names:
            index = names.index(joint_name)
        else:
            raise WindowError(f"the window has no joint {joint_name!r} (joints {list(names)})", "joint")
        (count,) = reader.take("I", 4, 4)
        if count < 2 or count > len(data):
            raise WindowError(f"a window needs at least 2 points, got {count}")
        columns = _fast_points(reader, count) if (name_count == 1) else None
        if columns is None:
            columns = _walk_points(reader, count, index)
    except struct.error as error:
        raise WindowError(f"truncated window: {error}") from None
    except UnicodeDecodeError as error:
        raise WindowError(f"a name is not UTF-8: {error}") from None
    offsets, values = columns
    times = offsets + start_ns
    if not (np.diff(times) > 0).all():
        raise WindowError("window times must increase strictly")
    if not np.isfinite(values).all():
        raise WindowError("window values must be finite", "nonfinite")
    phi, phi_dot, phi_ddot = (tuple(column) for column in values.tolist())
    peaks = tuple(np.abs(values).max(axis=1).tolist())  # the bounds check's, in one pass
    return ReferenceWindow(start_ns, names, tuple(times.tolist()), phi, phi_dot, phi_ddot, peaks)


@lru_cache(maxsize=16)
def _window_point_fields(start: int, count: int) -> tuple[np.ndarray, int, int]:
    """Message offsets of the 9 fields of `count` one-joint window points from body offset
    `start` (count, 9): position count, phi, velocity count, phi_dot, acceleration count,
    phi_ddot, effort count, time_from_start sec and nanosec; the stride [bytes] of the points
    from the second on (their layout repeats: CDR aligns to at most 8 bytes), and the body
    offset after them."""
    layout = _Layout(start)
    fields = np.empty((count, 9), dtype=np.int64)
    for j in range(count):
        for k, size in enumerate(_WINDOW_DIMS):
            layout.align(4)
            fields[j, 2 * k] = layout.offset
            value = layout.float64_sequence(size)
            if size:
                fields[j, 2 * k + 1] = value
        layout.align(4)
        fields[j, 7], fields[j, 8] = layout.offset, layout.offset + 4
        layout.time()
    stride = int(fields[2, 0] - fields[1, 0]) if count > 2 else 0
    if count > 2 and not (np.diff(fields[1:], axis=0) == stride).all():
        raise AssertionError("window points from the second on repeat their layout")
    return fields + 4, stride, layout.offset


#: the numpy type of each point field (see _window_point_fields)
_POINT_FIELD_TYPES = ("<u4", "<f8", "<u4", "<f8", "<u4", "<f8", "<u4", "<i4", "<u4")


def _fast_points(reader: _Reader, count: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Read `count` one-joint points at once (numpy views of the bytes) when they have that
    layout: (time_from_start [ns] (count,), the values (3, count): phi, phi_dot, phi_ddot)."""
    fields, stride, end = _window_point_fields(reader.offset - 4, count)
    if 4 + end > len(reader.data):
        return None
    data = reader.data
    columns = []
    for k, kind in enumerate(_POINT_FIELD_TYPES):
        first = np.frombuffer(data, dtype=kind, count=1, offset=int(fields[0, k]))
        rest = np.ndarray((count - 1,), dtype=kind, buffer=data, offset=int(fields[1, k]),
                          strides=(stride,)) if count > 2 else np.frombuffer(
                              data, dtype=kind, count=1, offset=int(fields[1, k]))
        columns.append(np.concatenate((first, rest)))
    lengths = columns[0:7:2]
    if not ((lengths[0] == 1).all() and (lengths[1] == 1).all() and (lengths[2] == 1).all()
            and (lengths[3] == 0).all()):
        return None
    offsets = columns[7].astype(np.int64) * NANOSECONDS_PER_SECOND + columns[8]
    return offsets, np.array([columns[1], columns[3], columns[5]])


def _walk_points(reader: _Reader, count: int, index: int) -> tuple[np.ndarray, np.ndarray]:
    """Read `count` points of any layout; take column `index` of each array (as _fast_points
    returns them)."""
    offsets, phi, phi_dot, phi_ddot = [], [], [], []
    for j in range(count):
        arrays = [reader.doubles() for _ in range(4)]
        sec, nanosec = reader.take("iI", 8, 4)
        for name, array in zip(("positions", "velocities", "accelerations"), arrays[:3]):
            if len(array) <= index:
                raise WindowError(f"point {j} has no {name} for joint {index}")
        offsets.append(sec * NANOSECONDS_PER_SECOND + nanosec)
        phi.append(arrays[0][index])
        phi_dot.append(arrays[1][index])
        phi_ddot.append(arrays[2][index])
    return np.array(offsets, dtype=np.int64), np.array([phi, phi_dot, phi_ddot], dtype=np.float64)
