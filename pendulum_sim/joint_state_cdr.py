"""CDR bytes of the fixed-shape sensor_msgs/JointState and rosgraph_msgs/Clock of the hot loop.

The lockstep loop is one round trip plant -> controller -> plant per control step, and the
Python (de)serialisation of rclpy messages is a large part of its cost. The messages of that
loop always have the same shape (one joint, one position, one velocity; or the controller's
fixed list of signals), so a `JointStateLayout` precomputes their bytes once and only writes
the stamp and the values per message (`encode`), or reads them at known offsets (`decode`,
which returns None for any other shape so that the node falls back to rclpy's deserialiser).

Layout: classic CDR (XCDR1, little endian), as Fast DDS writes ROS 2 messages: a 4-byte
encapsulation header, then each primitive aligned to its size counted from its end.

    JointState: Header header (Time stamp {int32 sec, uint32 nanosec}, string frame_id),
                string[] name, float64[] position, float64[] velocity, float64[] effort

Padding bytes are not compared on decoding (other writers may leave them uninitialised).
No ROS import.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR, little endian
NANOSECONDS_PER_SECOND = 1_000_000_000
_STAMP = struct.Struct("<iI")


class _Writer:
    def __init__(self) -> None:
        self.data = bytearray(ENCAPSULATION)
        self.checked: list[tuple[int, int]] = []  # byte ranges that must match on decoding

    def align(self, size: int) -> None:
        self.data += b"\x00" * ((-(len(self.data) - 4)) % size)

    def uint32(self, value: int, checked: bool = True) -> None:
        self.align(4)
        start = len(self.data)
        self.data += struct.pack("<I", value)
        if checked:
            self.checked.append((start, len(self.data)))

    def string(self, text: str) -> None:
        encoded = text.encode() + b"\x00"
        self.uint32(len(encoded), checked=False)
        start = len(self.data) - 4
        self.data += encoded
        self.checked.append((start, len(self.data)))

    def doubles(self, count: int) -> int:
        """Reserve a float64[] of `count` values; return the offset of the first one."""
        self.uint32(count)
        if count:
            self.align(8)
        offset = len(self.data)
        self.data += b"\x00" * (8 * count)
        return offset


class JointStateLayout:
    """A sensor_msgs/JointState of fixed names and array sizes, as CDR bytes.

    `encode(stamp_ns, position, velocity)` returns the serialized message (what
    Publisher.publish accepts as bytes); `decode(data)` returns (stamp_ns, position, velocity)
    of bytes with exactly this layout, else None.
    """

    def __init__(self, names: Sequence[str], positions: int, velocities: int = 0,
                 efforts: int = 0, frame_id: str = "") -> None:
        self.names = tuple(names)
        self.sizes = (positions, velocities, efforts)
        writer = _Writer()
        writer.data += b"\x00" * 8  # stamp
        writer.string(frame_id)
        writer.uint32(len(self.names))
        for name in self.names:
            writer.string(name)
        self.position_offset = writer.doubles(positions)
        self.velocity_offset = writer.doubles(velocities)
        self.effort_offset = writer.doubles(efforts)
        self.template = bytes(writer.data)
        self.size = len(self.template)
        self._checked = [(start, end, self.template[start:end]) for start, end in writer.checked]
        self._position = struct.Struct(f"<{positions}d")
        self._velocity = struct.Struct(f"<{velocities}d")
        self._buffer = bytearray(self.template)

    def encode(self, stamp_ns: int, position: Sequence[float],
               velocity: Sequence[float] = ()) -> bytes:
        """Return the message stamped `stamp_ns` [ns] with these values (sizes as declared)."""
        buffer = self._buffer
        _STAMP.pack_into(buffer, 4, *divmod(stamp_ns, NANOSECONDS_PER_SECOND))
        self._position.pack_into(buffer, self.position_offset, *position)
        if self.sizes[1]:
            self._velocity.pack_into(buffer, self.velocity_offset, *velocity)
        return bytes(buffer)

    def decode(self, data: bytes) -> tuple[int, tuple[float, ...], tuple[float, ...]] | None:
        """Return (stamp_ns, position, velocity) if `data` has this layout, else None."""
        if len(data) < self.size or data[:2] != ENCAPSULATION[:2]:
            return None
        for start, end, expected in self._checked:
            if data[start:end] != expected:
                return None
        sec, nanosec = _STAMP.unpack_from(data, 4)
        return (sec * NANOSECONDS_PER_SECOND + nanosec,
                self._position.unpack_from(data, self.position_offset),
                self._velocity.unpack_from(data, self.velocity_offset))


class ClockLayout:
    """rosgraph_msgs/Clock {builtin_interfaces/Time clock} as CDR bytes."""

    size = 12

    @staticmethod
    def encode(stamp_ns: int) -> bytes:
        return ENCAPSULATION + _STAMP.pack(*divmod(stamp_ns, NANOSECONDS_PER_SECOND))

    @staticmethod
    def decode(data: bytes) -> int | None:
        """Return the clock [ns], or None if `data` is not a little-endian Clock."""
        if len(data) < 12 or data[:2] != ENCAPSULATION[:2]:
            return None
        sec, nanosec = _STAMP.unpack_from(data, 4)
        return sec * NANOSECONDS_PER_SECOND + nanosec
