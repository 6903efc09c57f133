"""`player BAG`: publish a bag's messages onto the graph, raw, as they were recorded.

    player BAG [--rate R] [--start S] [--topics T ...] [--remap FROM:=TO ...] [--loop]
               [--wait-for-subscribers S] [--ros-args ...]

Every message is published as its recorded CDR bytes on its topic (or the remapped one), in
log-time order, at its recorded pace scaled by --rate (2: twice as fast), from --start s after
the bag's first message. /clock is one of the bag's topics, so the recorded clock is replayed
with the rest. Each topic's publisher offers the recorded QoS: reliability and durability of the
recorded offers when they all agree (rosbag2's adapt_offer_to_recorded_offers), keep_last with the
recorded depth (at least 10). A missing, empty, truncated or foreign file gets a one-line error
and exit status 2; a truncated file can be finished with `recover` first.

Exit status: 0 played (or stopped by SIGINT); 2 bad arguments (a --remap that is not FROM:=TO,
names no topic of the bag or a TO that is not a valid topic name; an unknown --topics entry; a
--rate or --start out of range; --ros-args rcl refuses) or a bag that cannot be played, each
with a one-line reason; 1 when --wait-for-subscribers runs out.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import yaml
from mcap.reader import make_reader

from .bag_reader import BagError, check_file

NODE_NAME = "pendulum_player"


class NoSubscriber(Exception):
    """--wait-for-subscribers ran out; the text names the topics nobody subscribed to."""


def parse_remaps(pairs: Sequence[str]) -> dict[str, str]:
    """Return {from: to} of FROM:=TO pairs; ValueError for a pair that is not FROM:=TO or a TO
    that is not a valid topic name (relative names resolve in the root namespace)."""
    remaps = {}
    for pair in pairs:
        source, separator, target = pair.partition(":=")
        if not separator or not source or not target:
            raise ValueError(f"--remap takes FROM:=TO, got {pair!r}")
        check_topic_name(target, f"--remap {pair}")
        remaps[source] = target
    return remaps


def check_topic_name(name: str, where: str) -> None:
    """ValueError (one line) unless `name` is a valid ROS topic name, as rclpy would expand it
    for the player's node in the root namespace."""
    from rclpy.exceptions import NameValidationException
    from rclpy.expand_topic_name import expand_topic_name
    from rclpy.validate_full_topic_name import validate_full_topic_name
    from rclpy.validate_topic_name import validate_topic_name

    from afsmc_common.runtime import one_line

    try:
        validate_topic_name(name)
        validate_full_topic_name(expand_topic_name(name, NODE_NAME, "/"))
    except (NameValidationException, ValueError, RuntimeError) as error:
        raise ValueError(f"{where}: {name!r} is no valid topic name: "
                         f"{one_line(error).removeprefix('Invalid topic name: ')}") from None


def _qos_profile(offered_yaml: str):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    try:
        offers = yaml.safe_load(offered_yaml) or []
    except yaml.YAMLError:
        offers = []
    reliability = {str(o.get("reliability")) for o in offers if isinstance(o, dict)}
    durability = {str(o.get("durability")) for o in offers if isinstance(o, dict)}
    depths = [int(o.get("depth", 0) or 0) for o in offers if isinstance(o, dict)]
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=max([10, *depths]),
        reliability=(ReliabilityPolicy.BEST_EFFORT if reliability == {"best_effort"}
                     else ReliabilityPolicy.RELIABLE),
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if durability == {"transient_local"}
                    else DurabilityPolicy.VOLATILE))


class Bag:
    """A finished bag opened for playback: its channels and schemas, and time-ordered messages."""

    def __init__(self, path: str | Path) -> None:
        self.path = check_file(path)
        try:
            with self.path.open("rb") as stream:
                reader = make_reader(stream)
                header = reader.get_header()
                summary = reader.get_summary()
        except BagError:
            raise
        except Exception as error:  # noqa: BLE001 - the mcap library raises many kinds
            raise BagError(f"{self.path}: not a finished MCAP bag ({type(error).__name__}); "
                           "if it was cut short, run `recover` on it first") from None
        if header.profile != "ros2":
            raise BagError(f"{self.path}: MCAP profile {header.profile!r}, not a ROS 2 bag")
        if summary is None or summary.statistics is None:
            raise BagError(f"{self.path}: no summary (the bag was not finished); "
                           "run `recover` on it first")
        self.channels = summary.channels
        self.schemas = summary.schemas
        self.start_ns = summary.statistics.message_start_time
        self.end_ns = summary.statistics.message_end_time
        self.message_count = summary.statistics.message_count

    def topics(self) -> dict[str, str]:
        """Topic -> type name."""
        return {c.topic: self.schemas[c.schema_id].name for c in self.channels.values()}

    def messages(self, topics: set[str], start_ns: int) -> Iterator[tuple[str, int, bytes]]:
        """(topic, log_time, data) in log-time order from start_ns on."""
        with self.path.open("rb") as stream:
            reader = make_reader(stream)
            for _, channel, message in reader.iter_messages(topics=sorted(topics), log_time_order=True):
                if message.log_time >= start_ns:
                    yield channel.topic, message.log_time, message.data


def play(node, bag: Bag, *, rate: float = 1.0, start: float = 0.0, topics: Sequence[str] | None = None,
         remaps: dict[str, str] | None = None, loop: bool = False,
         wait_for_subscribers: float = 0.0) -> int:
    """Publish `bag` with `node`'s publishers; return how many messages were published.

    wait_for_subscribers > 0: first wait up to that many seconds until every publisher has a
    subscriber (e.g. a recorder), so that nothing is published into the void."""
    from .recorder import message_class

    remaps = remaps or {}
    available = bag.topics()
    selected = set(topics) if topics else set(available)
    unknown = sorted(selected - set(available))
    if unknown:
        raise BagError(f"{bag.path}: no topic(s) {unknown}; the bag has {sorted(available)}")
    unknown = sorted(set(remaps) - set(available))
    if unknown:
        raise BagError(f"--remap {', '.join(unknown)}: no such topic in {bag.path}; it has "
                       f"{sorted(available)}")
    publishers = {}
    for channel in bag.channels.values():
        if channel.topic not in selected:
            continue
        try:
            message_type = message_class(available[channel.topic])
        except (ImportError, AttributeError, ValueError):
            raise BagError(f"{bag.path}: {channel.topic} holds {available[channel.topic]}, a type "
                           "not installed here") from None
        publishers[channel.topic] = node.create_publisher(
            message_type, remaps.get(channel.topic, channel.topic),
            _qos_profile(channel.metadata.get("offered_qos_profiles", "")))
    if wait_for_subscribers > 0.0:
        deadline = time.monotonic() + wait_for_subscribers
        while any(p.get_subscription_count() == 0 for p in publishers.values()):
            if time.monotonic() > deadline:
                missing = sorted(t for t, p in publishers.items() if p.get_subscription_count() == 0)
                raise NoSubscriber(f"no subscriber on {missing} after {wait_for_subscribers:g} s")
            time.sleep(0.02)
    first_ns = bag.start_ns + round(start * 1e9)
    published = 0
    while True:
        wall_start = None
        for topic, log_time, data in bag.messages(selected, first_ns):
            if wall_start is None:  # the clock starts with the first message, once it is read
                wall_start = time.monotonic() - (log_time - first_ns) / 1e9 / rate
            due = wall_start + (log_time - first_ns) / 1e9 / rate
            pause = due - time.monotonic()
            if pause > 0:
                time.sleep(pause)
            publishers[topic].publish(data)
            published += 1
        if not loop:
            return published


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="player", description="Publish a bag's messages onto the graph.")
    parser.add_argument("bag", type=Path, help="MCAP bag to play")
    parser.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1)")
    parser.add_argument("--start", type=float, default=0.0,
                        help="start this many seconds after the first message (default 0)")
    parser.add_argument("--topics", nargs="+", default=None, metavar="TOPIC", help="play only these topics")
    parser.add_argument("--remap", nargs="+", default=[], metavar="FROM:=TO", help="publish FROM on TO")
    parser.add_argument("--loop", action="store_true", help="play again from the start when done")
    parser.add_argument("--wait-for-subscribers", type=float, default=0.0, metavar="SECONDS",
                        help="before playing, wait up to this long for a subscriber on every topic")
    return parser


def main(args: list[str] | None = None) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException

    argv = sys.argv if args is None else ["player", *args]
    # our FROM:=TO arguments are not ROS remapping rules: only what follows --ros-args goes to rclpy
    split = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
    options = build_parser().parse_args(argv[1:split])
    ros_args = [argv[0], *argv[split:]]
    try:
        if not options.rate > 0.0:
            raise ValueError(f"--rate must be > 0, got {options.rate}")
        if options.start < 0.0:
            raise ValueError(f"--start must be >= 0 s, got {options.start}")
        remaps = parse_remaps(options.remap)
        bag = Bag(options.bag)
    except (BagError, ValueError) as error:
        print(f"player: {error}", file=sys.stderr)
        return 2
    from afsmc_common.ros_arguments import ArgumentError
    from afsmc_common.runtime import init_rclpy

    try:
        init_rclpy(ros_args)
    except ArgumentError as error:
        print(f"player: {error}", file=sys.stderr)
        return 2
    node = rclpy.create_node(NODE_NAME)
    try:
        count = play(node, bag, rate=options.rate, start=options.start, topics=options.topics,
                     remaps=remaps, loop=options.loop,
                     wait_for_subscribers=options.wait_for_subscribers)
        print(f"player: published {count} messages from {bag.path}", file=sys.stderr)
        time.sleep(0.5)  # let reliable subscribers take the last messages
    except BagError as error:
        print(f"player: {error}", file=sys.stderr)
        return 2
    except NoSubscriber as error:
        print(f"player: {error}", file=sys.stderr)
        return 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
