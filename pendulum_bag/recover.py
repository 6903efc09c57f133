"""`recover BROKEN.mcap FIXED.mcap`: rewrite a bag cut short (e.g. a SIGKILLed recorder) into a
finished one.

Every complete message is kept, in file order, with its channel (topic, type, offered QoS, type
hash) and schema copied; the caller's metadata records are kept; the `rosbag2` record and the
summary are written anew from what was read. What was in the last, unfinished chunk is lost
(at most about one chunk interval, 1 s by default). A damaged chunk (a torn record reads as a
message on a channel no record defines) is read on past that record, which is skipped and
counted.

The finished bag is written to a temporary file beside FIXED and renamed to FIXED only once it
is whole: a failure (nothing to recover, a full disk) leaves no FIXED that pretends to be a bag.

Exit status: 0 FIXED written; 1 nothing to recover (the input holds no whole message, e.g. a
file cut inside its first chunk) or FIXED could not be written (a full disk): no FIXED is
left; 2 bad arguments or an input that is missing, empty, not MCAP or not a ROS 2 bag. Each
failure is one line on stderr.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import yaml

from .bag_reader import BagError, check_file, scan
from .mcap_writer import BagWriteError, Ros2McapWriter
from .ros2_format import QosProfile


def _offered_qos(text: str) -> list[QosProfile]:
    try:
        nodes = yaml.safe_load(text) or []
        return [QosProfile.from_rosbag2(node) for node in nodes]
    except (yaml.YAMLError, KeyError, TypeError, ValueError):
        return []


def _custom_data(records: list[dict[str, str]]) -> dict[str, str] | None:
    for record in records:
        try:
            custom = yaml.safe_load(record.get("serialized_metadata", "")) or {}
        except yaml.YAMLError:
            continue
        if isinstance(custom, dict) and isinstance(custom.get("custom_data"), dict):
            return {str(k): str(v) for k, v in custom["custom_data"].items()}
    return None


class NothingToRecover(Exception):
    """The input holds no whole message; the text says how far it reads."""


def recover(broken: str | Path, fixed: str | Path) -> dict:
    """Rewrite `broken` into the finished bag `fixed`; return a summary of what was kept.

    BagError for an input that cannot be read, NothingToRecover when it holds no whole
    message, BagWriteError / OSError when `fixed` cannot be written; in each case no `fixed`
    is written (see the module docstring)."""
    broken = check_file(broken)
    fixed = Path(fixed)
    if fixed.exists() and fixed.resolve() == broken.resolve():
        raise BagError(f"{fixed}: the output must be a new file, not the input")
    # schemas, channels and metadata (and the first error) before writing
    head = scan(broken, skip_unknown_channels=True)
    if head.message_count == 0:
        size = broken.stat().st_size
        how = "finished" if head.finished else f"cut short after {size} bytes, {head.stopped}"
        raise NothingToRecover(f"{broken} holds no whole message ({how}): nothing to recover, "
                               f"{fixed} not written")
    handle, partial = tempfile.mkstemp(prefix=f".{fixed.name}.", suffix=".partial",
                                       dir=fixed.parent if str(fixed.parent) else ".")
    os.close(handle)
    partial = Path(partial)
    kept = {"messages": 0, "topics": {}, "finished_input": head.finished, "stopped": head.stopped,
            "skipped": head.skipped_messages}
    try:
        writer = Ros2McapWriter(partial, custom_data=_custom_data(head.metadata_named("rosbag2")))
        try:
            for record in head.metadata:
                if record.name != "rosbag2":
                    writer.add_metadata(record.name, record.metadata)

            def copy(channel, message) -> None:
                if channel.topic not in writer.topics:
                    schema = head.schemas.get(channel.schema_id)
                    if schema is None:
                        raise BagError(f"{broken}: channel {channel.topic} has no schema")
                    writer.add_topic(channel.topic, schema.name,
                                     _offered_qos(channel.metadata.get("offered_qos_profiles", "")),
                                     definition=schema.data.decode(),
                                     type_hash=channel.metadata.get("topic_type_hash", ""))
                writer.write(channel.topic, message.data, message.log_time, message.publish_time)
                kept["messages"] += 1

            scan(broken, copy, skip_unknown_channels=True)
        finally:
            writer.close()
        os.replace(partial, fixed)
    finally:
        partial.unlink(missing_ok=True)
    kept["topics"] = {topic: record.message_count for topic, record in writer.topics.items()}
    return kept


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="recover", description="Rewrite a truncated MCAP bag into a finished one.")
    parser.add_argument("broken", type=Path, help="the bag cut short")
    parser.add_argument("fixed", type=Path, help="the finished bag to write")
    args = parser.parse_args(argv)
    try:
        kept = recover(args.broken, args.fixed)
    except BagError as error:
        print(f"recover: {error}", file=sys.stderr)
        return 2
    except NothingToRecover as error:
        print(f"recover: {error}", file=sys.stderr)
        return 1
    except BagWriteError as error:
        reason = "disk full" if error.disk_full else str(error)
        print(f"recover: {reason} writing {args.fixed}: not written", file=sys.stderr)
        return 1
    except OSError as error:
        print(f"recover: cannot write {args.fixed}: {error.strerror or error}; not written", file=sys.stderr)
        return 1
    state = "was finished" if kept["finished_input"] else f"was cut short ({kept['stopped']})"
    if kept["skipped"]:
        state += (f", with {kept['skipped']} damaged record(s) read as messages on unknown "
                  "channels (skipped; what they overlaid is lost)")
    print(f"recover: {args.broken} {state}; wrote {args.fixed} with {kept['messages']} messages on "
          f"{len(kept['topics'])} topics", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
