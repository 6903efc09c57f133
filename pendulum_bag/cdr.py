"""Exact CDR bytes for the few message types the offline run writes (no ROS import).

Why not `rclpy.serialization.serialize_message`: its buffer is sized by the Fast-DDS type
support's `get_serialized_size`, which adds the alignment of a sequence's element type after the
sequence length even when the sequence is empty. The stream it then writes is correct, but the
buffer is longer than the stream and the extra tail is uninitialised memory. For a JointState
with one joint and an empty `effort` (float64[] starting at an offset of 4 mod 8) that is 4 bytes:
76 instead of 72; an empty JointState is 44 instead of 36. Strict readers (rosbags) reject such
a buffer ("CDR message size mismatch"), and the padding inside it is not zeroed either, so two
runs of the same scenario would not give the same bag bytes.

This module writes plain little-endian CDR (XCDR1, the encapsulation rmw_fastrtps uses,
0x00 0x01 0x00 0x00), aligning each primitive to its size relative to the start of the body,
with zeroed padding and nothing after the last field. The field layouts are those of the .msg
files of sensor_msgs/JointState, trajectory_msgs/JointTrajectory(Point), rosgraph_msgs/Clock,
std_msgs/Header and builtin_interfaces/Time, Duration.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Sequence
from typing import NamedTuple

#: CDR little-endian encapsulation header
ENCAPSULATION = b"\x00\x01\x00\x00"

_NS_PER_S = 1_000_000_000


def split_nanoseconds(nanoseconds: int) -> tuple[int, int]:
    """Return (sec, nanosec) of a time in integer nanoseconds, 0 <= nanosec < 1e9."""
    return divmod(int(nanoseconds), _NS_PER_S)


class CdrWriter:
    """An append-only CDR body; `bytes()` gives the encapsulated message."""

    def __init__(self) -> None:
        self._body = bytearray()

    def _align(self, size: int) -> None:
        padding = -len(self._body) % size
        if padding:
            self._body += bytes(padding)

    def int32(self, value: int) -> None:
        self._align(4)
        self._body += struct.pack("<i", value)

    def uint32(self, value: int) -> None:
        self._align(4)
        self._body += struct.pack("<I", value)

    def string(self, value: str) -> None:
        """A string: uint32 length including the terminating NUL, the UTF-8 bytes, NUL."""
        data = value.encode()
        self.uint32(len(data) + 1)
        self._body += data
        self._body += b"\x00"

    def string_sequence(self, values: Sequence[str]) -> None:
        self.uint32(len(values))
        for value in values:
            self.string(value)

    def float64_sequence(self, values: Sequence[float]) -> None:
        """A float64[]: uint32 count, then (8-aligned, only if there are any) the values."""
        count = len(values)
        self.uint32(count)
        if count:
            self._align(8)
            self._body += struct.pack(f"<{count}d", *values)

    def time(self, nanoseconds: int) -> None:
        """builtin_interfaces/Time or Duration: int32 sec, uint32 nanosec."""
        sec, nanosec = split_nanoseconds(nanoseconds)
        self.int32(sec)
        self.uint32(nanosec)

    def header(self, stamp_ns: int, frame_id: str = "") -> None:
        """std_msgs/Header: builtin_interfaces/Time stamp, string frame_id."""
        self.time(stamp_ns)
        self.string(frame_id)

    def __bytes__(self) -> bytes:
        return ENCAPSULATION + bytes(self._body)


class _Layout:
    """The struct format of a CDR body whose sequence lengths are known: the same alignment
    rules as CdrWriter, so that a message packs in one `struct` call (constants as `s` fields)."""

    def __init__(self) -> None:
        self.offset = 0
        self.fmt = ["<"]

    def align(self, size: int) -> None:
        padding = -self.offset % size
        if padding:
            self.fmt.append(f"{padding}x")
            self.offset += padding

    def primitive(self, code: str, size: int, count: int = 1) -> None:
        self.align(size)
        self.fmt.append(f"{count}{code}" if count != 1 else code)
        self.offset += size * count

    def constant(self, data: bytes) -> None:
        self.fmt.append(f"{len(data)}s")
        self.offset += len(data)

    def float64_sequence(self, count: int) -> None:
        self.primitive("I", 4)
        if count:
            self.primitive("d", 8, count)

    def struct(self) -> struct.Struct:
        return struct.Struct("".join(self.fmt))


def _header_layout(frame_id: str, names: Sequence[str]) -> tuple[_Layout, bytes]:
    """Layout of Header (stamp packed, frame_id constant) followed by a constant string[]."""
    layout = _Layout()
    layout.primitive("i", 4)
    layout.primitive("I", 4)
    writer = CdrWriter()
    writer._body += bytes(8)
    writer.string(frame_id)
    writer.string_sequence(names)
    constant = bytes(writer._body[8:])
    layout.constant(constant)
    return layout, constant


@functools.lru_cache(maxsize=256)
def _joint_state_layout(frame_id: str, names: tuple[str, ...], counts: tuple[int, int, int]
                        ) -> tuple[struct.Struct, bytes]:
    layout, constant = _header_layout(frame_id, names)
    for count in counts:
        layout.float64_sequence(count)
    return layout.struct(), constant


def joint_state(stamp_ns: int, names: Sequence[str], position: Sequence[float],
                velocity: Sequence[float] = (), effort: Sequence[float] = (),
                frame_id: str = "") -> bytes:
    """Return the CDR of a sensor_msgs/msg/JointState stamped `stamp_ns` [ns]."""
    packer, constant = _joint_state_layout(frame_id, tuple(names),
                                           (len(position), len(velocity), len(effort)))
    sec, nanosec = split_nanoseconds(stamp_ns)
    return ENCAPSULATION + packer.pack(sec, nanosec, constant, len(position), *position,
                                       len(velocity), *velocity, len(effort), *effort)


def joint_state_generic(stamp_ns: int, names: Sequence[str], position: Sequence[float],
                        velocity: Sequence[float] = (), effort: Sequence[float] = (),
                        frame_id: str = "") -> bytes:
    """`joint_state` field by field with CdrWriter (the reference the packed layout must match)."""
    writer = CdrWriter()
    writer.header(stamp_ns, frame_id)
    writer.string_sequence(names)
    writer.float64_sequence(position)
    writer.float64_sequence(velocity)
    writer.float64_sequence(effort)
    return bytes(writer)


class TrajectoryPoint(NamedTuple):
    """One trajectory_msgs/JointTrajectoryPoint; time_from_start in integer nanoseconds."""

    positions: Sequence[float]
    velocities: Sequence[float]
    accelerations: Sequence[float]
    time_from_start_ns: int
    effort: Sequence[float] = ()


@functools.lru_cache(maxsize=64)
def _trajectory_layout(frame_id: str, names: tuple[str, ...], points: int, dims: tuple[int, ...]
                       ) -> tuple[struct.Struct, bytes]:
    layout, constant = _header_layout(frame_id, names)
    layout.primitive("I", 4)
    for _ in range(points):
        for count in dims:
            layout.float64_sequence(count)
        layout.primitive("i", 4)
        layout.primitive("I", 4)
    return layout.struct(), constant


def joint_trajectory(stamp_ns: int, joint_names: Sequence[str],
                     points: Sequence[TrajectoryPoint], frame_id: str = "") -> bytes:
    """Return the CDR of a trajectory_msgs/msg/JointTrajectory stamped `stamp_ns` [ns]."""
    dims = {(len(p.positions), len(p.velocities), len(p.accelerations), len(p.effort))
            for p in points}
    if len(dims) != 1:
        return joint_trajectory_generic(stamp_ns, joint_names, points, frame_id)
    packer, constant = _trajectory_layout(frame_id, tuple(joint_names), len(points), dims.pop())
    sec, nanosec = split_nanoseconds(stamp_ns)
    values: list = [sec, nanosec, constant, len(points)]
    for point in points:
        for sequence in (point.positions, point.velocities, point.accelerations, point.effort):
            values.append(len(sequence))
            values.extend(sequence)
        values.extend(split_nanoseconds(point.time_from_start_ns))
    return ENCAPSULATION + packer.pack(*values)


def joint_trajectory_generic(stamp_ns: int, joint_names: Sequence[str],
                             points: Sequence[TrajectoryPoint], frame_id: str = "") -> bytes:
    """`joint_trajectory` field by field with CdrWriter."""
    writer = CdrWriter()
    writer.header(stamp_ns, frame_id)
    writer.string_sequence(joint_names)
    writer.uint32(len(points))
    for point in points:
        writer.float64_sequence(point.positions)
        writer.float64_sequence(point.velocities)
        writer.float64_sequence(point.accelerations)
        writer.float64_sequence(point.effort)
        writer.time(point.time_from_start_ns)
    return bytes(writer)


def clock(time_ns: int) -> bytes:
    """Return the CDR of a rosgraph_msgs/msg/Clock at `time_ns` [ns]."""
    writer = CdrWriter()
    writer.time(time_ns)
    return bytes(writer)
