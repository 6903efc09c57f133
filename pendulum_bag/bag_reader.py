"""Reading our MCAP bags record by record, finished or cut short (no rclpy import).

`scan(path)` streams a file with the mcap library's StreamReader and returns what it holds up to
the first incomplete or damaged record: schemas, channels, messages in file order, metadata
records, and whether the file was finished (footer and magic read). Files that are missing,
empty, not MCAP or not of the `ros2` profile raise BagError with a one-line message.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import zstandard
from mcap.exceptions import McapError
from mcap.records import Channel, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

MAGIC = b"\x89MCAP0\r\n"


class BagError(Exception):
    """A bag that cannot be read; str() is a one-line reason a person can act on."""


@dataclass
class BagScan:
    """What a (possibly truncated) bag holds, in file order."""

    path: Path
    profile: str
    library: str
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: list[Metadata] = field(default_factory=list)
    message_count: int = 0
    finished: bool = False
    #: why reading stopped early (None for a finished file)
    stopped: str | None = None
    #: messages on a channel no record defines (a damaged chunk), skipped when asked to
    skipped_messages: int = 0

    def metadata_named(self, name: str) -> list[dict[str, str]]:
        return [dict(record.metadata) for record in self.metadata if record.name == name]


def check_file(path: str | os.PathLike) -> Path:
    """Return `path` if it looks like an MCAP file; raise BagError saying why not."""
    path = Path(path)
    if not path.exists():
        raise BagError(f"{path}: no such file")
    if path.is_dir():
        raise BagError(f"{path}: is a directory, not an MCAP file")
    try:
        with path.open("rb") as stream:
            magic = stream.read(len(MAGIC))
    except OSError as error:
        raise BagError(f"{path}: cannot read: {error.strerror}") from None
    if not magic:
        raise BagError(f"{path}: empty file (0 bytes), not an MCAP bag")
    if magic != MAGIC[:len(magic)] or len(magic) < len(MAGIC):
        if magic == MAGIC[:len(magic)]:
            raise BagError(f"{path}: truncated before the MCAP header ({len(magic)} bytes)")
        raise BagError(f"{path}: not an MCAP file (it does not start with the MCAP magic)")
    return path


def scan(path: str | os.PathLike,
         on_message: Callable[[Channel, Message], None] | None = None, *,
         skip_unknown_channels: bool = False) -> BagScan:
    """Stream `path`; call on_message(channel, message) for each complete message, in file order.

    A message on a channel that no record defines (what a torn record inside a chunk reads as)
    raises BagError, or with `skip_unknown_channels` is counted in `skipped_messages` and
    passed over, the records after it read on."""
    path = check_file(path)
    result: BagScan | None = None
    with path.open("rb") as stream:
        records = StreamReader(stream, validate_crcs=True).records
        try:
            for record in records:
                if isinstance(record, Header):
                    if record.profile != "ros2":
                        raise BagError(f"{path}: MCAP profile {record.profile!r}, not a ROS 2 bag "
                                       "(expected 'ros2')")
                    result = BagScan(path, record.profile, record.library)
                elif result is None:
                    raise BagError(f"{path}: MCAP file without a header record")
                elif isinstance(record, Schema):
                    result.schemas[record.id] = record
                elif isinstance(record, Channel):
                    result.channels[record.id] = record
                elif isinstance(record, Message):
                    channel = result.channels.get(record.channel_id)
                    if channel is None:
                        if skip_unknown_channels:
                            result.skipped_messages += 1
                            continue
                        raise BagError(f"{path}: message on unknown channel {record.channel_id} "
                                       "(a damaged chunk: `recover` keeps the other messages)")
                    result.message_count += 1
                    if on_message is not None:
                        on_message(channel, record)
                elif isinstance(record, Metadata):
                    result.metadata.append(record)
                elif isinstance(record, DataEnd):
                    pass
                elif isinstance(record, Footer):
                    result.finished = True
        except BagError:
            raise
        except (McapError, ValueError, EOFError, OSError, struct.error, zstandard.ZstdError) as error:
            # a record cut short or damaged: the bag ends here
            if result is None:
                raise BagError(f"{path}: unreadable MCAP header: {type(error).__name__} {error}") from None
            result.stopped = f"{type(error).__name__} {error}".strip()
            result.finished = False
    if result is None:
        raise BagError(f"{path}: MCAP file without a header record")
    return result
