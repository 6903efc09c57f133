"""`recover BROKEN.mcap FIXED.mcap`: rewrite a bag cut short (e.g. a SIGKILLed recorder) into a
finished one.

Every complete message is kept, in file order, with its channel (topic, type, offered QoS, type
hash) and schema copied; the caller's metadata records are kept; the `rosbag2` record and the
summary are written anew from what was read. What was in the last, unfinished chunk is lost
(at most about one chunk interval, 1 s by default). A damaged chunk (a torn record reads as a
message on a channel no record defines) is read on past that record, which is skipped and
counted. Exit status 0 on success, 2 with a one-line message on stderr for a missing, empty,
foreign or unreadable file.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import yaml

from .bag_reader import BagError, check_file, scan
from .mcap_writer import Ros2McapWriter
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


def recover(broken: str | Path, fixed: str | Path) -> dict:
    """Rewrite `broken` into the finished bag `fixed`; return a summary of what was kept."""
    broken = check_file(broken)
    fixed = Path(fixed)
    if fixed.exists() and fixed.resolve() == broken.resolve():
        raise BagError(f"{fixed}: the output must be a new file, not the input")
    # schemas, channels and metadata (and the first error) before writing
    head = scan(broken, skip_unknown_channels=True)
    writer = Ros2McapWriter(fixed, custom_data=_custom_data(head.metadata_named("rosbag2")))
    kept = {"messages": 0, "topics": {}, "finished_input": head.finished, "stopped": head.stopped,
            "skipped": head.skipped_messages}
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
    except OSError as error:
        print(f"recover: {args.fixed}: {error.strerror}", file=sys.stderr)
        return 2
    state = "was finished" if kept["finished_input"] else f"was cut short ({kept['stopped']})"
    if kept["skipped"]:
        state += (f", with {kept['skipped']} damaged record(s) read as messages on unknown "
                  "channels (skipped; what they overlaid is lost)")
    print(f"recover: {args.broken} {state}; wrote {args.fixed} with {kept['messages']} messages on "
          f"{len(kept['topics'])} topics", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
