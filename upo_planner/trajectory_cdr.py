"""CDR bytes of a one-joint trajectory_msgs/JointTrajectory reference window (no ROS import).

A reference window has M + 1 points of one joint, each with one position, velocity and
acceleration. Building and (de)serialising that many point objects through rclpy costs tens of
milliseconds per window, so the reference node publishes the bytes this module packs in one
`struct` call and the controller unpacks them the same way. The layout is classic CDR (XCDR1,
little endian, as Fast DDS writes ROS 2 messages): a 4-byte encapsulation header, then every
primitive aligned to its size counted from the end of that header.

    JointTrajectory: Header header (Time stamp {int32 sec, uint32 nanosec}, string frame_id),
                     string[] joint_names, JointTrajectoryPoint[] points
    JointTrajectoryPoint: float64[] positions, velocities, accelerations, effort,
                          Duration time_from_start {int32 sec, uint32 nanosec}

`decode_window` reads any JointTrajectory (a general walk when the fast layout does not fit) and
returns the first joint's samples as a `ReferenceWindow`.
"""

from __future__ import annotations

import math
import struct
from bisect import bisect_right
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

from .reference import ReferenceSample

ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR, little endian
NANOSECONDS_PER_SECOND = 1_000_000_000


class WindowError(ValueError):
    """Bytes that are not a usable reference window; the message says why."""


@dataclass(frozen=True)
class ReferenceWindow:
    """Samples of phi_d [rad], phi_dot_d [rad/s], phi_ddot_d [rad/s^2] at absolute times [ns].

    `times_ns` is strictly increasing; `start_ns` is the header stamp (the window's t_s).
    """

    start_ns: int
    joint_names: tuple[str, ...]
    times_ns: tuple[int, ...]
    phi: tuple[float, ...]
    phi_dot: tuple[float, ...]
    phi_ddot: tuple[float, ...]

    @property
    def end_ns(self) -> int:
        return self.times_ns[-1]

    def covers(self, stamp_ns: int) -> bool:
        return self.times_ns[0] <= stamp_ns <= self.times_ns[-1]

    def sample(self, stamp_ns: int) -> ReferenceSample:
        """Return the reference at `stamp_ns` (which the window must cover).

        On a sample time (exact ns) the sample's values are returned unchanged. Between samples
        t_j < t < t_j+1 (h = t_j+1 - t_j [s], x = (t - t_j) / h): phi_d is the cubic Hermite
        interpolant of (phi_d, phi_dot_d) at both ends, phi_dot_d and phi_ddot_d are linear.
        """
        times = self.times_ns
        j = bisect_right(times, stamp_ns) - 1
        if times[j] == stamp_ns:
            return ReferenceSample(self.phi[j], self.phi_dot[j], self.phi_ddot[j])
        span_ns = times[j + 1] - times[j]
        h = span_ns / 1e9
        x = (stamp_ns - times[j]) / span_ns
        x2, x3 = x * x, x * x * x
        phi = ((2.0 * x3 - 3.0 * x2 + 1.0) * self.phi[j] + (x3 - 2.0 * x2 + x) * h * self.phi_dot[j]
               + (-2.0 * x3 + 3.0 * x2) * self.phi[j + 1] + (x3 - x2) * h * self.phi_dot[j + 1])
        phi_dot = (1.0 - x) * self.phi_dot[j] + x * self.phi_dot[j + 1]
        phi_ddot = (1.0 - x) * self.phi_ddot[j] + x * self.phi_ddot[j + 1]
        return ReferenceSample(phi, phi_dot, phi_ddot)


def _align(offset: int, size: int) -> int:
    return (offset + size - 1) // size * size


def _string(text: str) -> bytes:
    return text.encode() + b"\x00"


@lru_cache(maxsize=16)
def _points_format(start: int, count: int) -> tuple[str, int]:
    """Return the struct format of `count` one-joint points starting at payload offset `start`
    (aligned to 4), and the offset after them. Each point: n=1 positions, velocities,
    accelerations, n=0 effort, Duration."""
    parts = []
    offset = start
    for _ in range(count):
        for _array in range(3):
            parts.append("I")  # length 1
            offset += 4
            pad = _align(offset, 8) - offset
            parts.append(f"{pad}xd" if pad else "d")
            offset += pad + 8
        parts.append("IiI")  # effort length 0, time_from_start sec, nanosec
        offset += 12
    return "".join(parts), offset


def _prefix(stamp_ns: int, frame_id: str, joint_names: Sequence[str]) -> bytes:
    """Return the payload before the points' count: header and joint names."""
    sec, nanosec = divmod(stamp_ns, NANOSECONDS_PER_SECOND)
    out = bytearray(struct.pack("<iI", sec, nanosec))
    for text in (frame_id,):
        data = _string(text)
        out += struct.pack("<I", len(data)) + data
    out += b"\x00" * (_align(len(out), 4) - len(out))
    out += struct.pack("<I", len(joint_names))
    for name in joint_names:
        data = _string(name)
        out += struct.pack("<I", len(data)) + data
        out += b"\x00" * (_align(len(out), 4) - len(out))
    return bytes(out)


def encode_window(stamp_ns: int, joint_name: str, offsets_ns: Sequence[int],
                  phi: Sequence[float], phi_dot: Sequence[float], phi_ddot: Sequence[float],
                  frame_id: str = "") -> bytes:
    """Return the CDR bytes of a JointTrajectory: header.stamp = stamp_ns, joint_names
    [joint_name], point j with time_from_start = offsets_ns[j] and the three samples."""
    count = len(offsets_ns)
    if not (len(phi) == len(phi_dot) == len(phi_ddot) == count):
        raise ValueError("a window needs as many samples of each signal as time offsets")
    prefix = _prefix(stamp_ns, frame_id, (joint_name,))
    start = len(prefix) + 4
    fmt, _end = _points_format(start, count)
    values: list = []
    append = values.append
    for j in range(count):
        sec, nanosec = divmod(offsets_ns[j], NANOSECONDS_PER_SECOND)
        append(1)
        append(phi[j])
        append(1)
        append(phi_dot[j])
        append(1)
        append(phi_ddot[j])
        append(0)
        append(sec)
        append(nanosec)
    return ENCAPSULATION + prefix + struct.pack("<I", count) + struct.pack("<" + fmt, *values)


class _Reader:
    def __init__(self, data: bytes | memoryview) -> None:
        self.data = data
        self.offset = 4  # payload offset, counted after the encapsulation header

    def take(self, fmt: str, size: int, align: int) -> tuple:
        start = 4 + _align(self.offset - 4, align)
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


def decode_window(data: bytes | memoryview, joint_name: str | None = None) -> ReferenceWindow:
    """Return the samples of `joint_name` (default: the first joint) of a CDR JointTrajectory.

    Point times are header.stamp + time_from_start. Raises WindowError when the bytes are not
    a JointTrajectory, the joint is missing, a point lacks a value, a value is not finite, or
    the times do not increase.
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
            raise WindowError(f"the window has no joint {joint_name!r} (joints {list(names)})")
        (count,) = reader.take("I", 4, 4)
        if count < 2 or count > len(data):
            raise WindowError(f"a window needs at least 2 points, got {count}")
        columns = _fast_points(reader, count) if (name_count == 1) else None
        if columns is None:
            columns = _walk_points(reader, count, index)
    except struct.error as error:
        raise WindowError(f"truncated window: {error}") from None
    offsets, phi, phi_dot, phi_ddot = columns
    times = tuple(start_ns + offset for offset in offsets)
    if any(b <= a for a, b in zip(times, times[1:])):
        raise WindowError("window times must increase strictly")
    if not all(math.isfinite(v) for column in (phi, phi_dot, phi_ddot) for v in column):
        raise WindowError("window values must be finite")
    return ReferenceWindow(start_ns, names, times, tuple(phi), tuple(phi_dot), tuple(phi_ddot))


def _fast_points(reader: _Reader, count: int) -> tuple | None:
    """Unpack `count` one-joint points in one call when the bytes have that layout."""
    start = reader.offset - 4
    fmt, end = _points_format(start, count)
    if end + 4 > len(reader.data):
        return None
    values = struct.unpack_from("<" + fmt, reader.data, reader.offset)
    lengths = values[0::9], values[2::9], values[4::9], values[6::9]
    if any(n != 1 for n in lengths[0]) or any(n != 1 for n in lengths[1]) \
            or any(n != 1 for n in lengths[2]) or any(n != 0 for n in lengths[3]):
        return None
    offsets = [s * NANOSECONDS_PER_SECOND + ns for s, ns in zip(values[7::9], values[8::9])]
    return offsets, values[1::9], values[3::9], values[5::9]


def _walk_points(reader: _Reader, count: int, index: int) -> tuple:
    """Read `count` points of any layout; take column `index` of each array."""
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
    return offsets, phi, phi_dot, phi_ddot
