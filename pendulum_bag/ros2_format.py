"""What rosbag2 (Jazzy) stores beside the CDR bytes, as rosbag2 itself writes it (no rclpy import).

* `message_definition`: the schema data of rosbag2's LocalMessageDefinitionSource (encoding
  `ros2msg`): the type's .msg text, then for each dependency (sorted, depth first, each once) a
  line of 80 `=`, a line `MSG: pkg/Type` and that type's text.
* `type_description_hash`: the REP-2011 hash (`RIHS01_...`) from share/<pkg>/msg/<Type>.json.
* `QosProfile` and `dump_qos_profiles`: the channel metadata `offered_qos_profiles`, a YAML
  sequence as rosbag2_storage's qos.cpp encodes it for metadata version 9 (policies as strings,
  durations as {sec, nsec}), in yaml-cpp's block style.
* `bag_metadata_yaml`: the `serialized_metadata` of the `rosbag2` metadata record, i.e.
  yaml-cpp's dump of rosbag2_storage::BagMetadata (rosbag2_storage/yaml.hpp).

The .msg and .json files are looked up with ament_index (AMENT_PREFIX_PATH), like rosbag2 does.
"""

from __future__ import annotations

import functools
import json
import re
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from afsmc_common.paths import share_directory

#: rosbag2 metadata version written (rosbag2_storage::BagMetadata::version in Jazzy)
METADATA_VERSION = 9
#: rmw's RMW_DURATION_INFINITE, INT64_MAX nanoseconds (sec 9223372036, nsec 854775807)
DURATION_INFINITE_NS = 2**63 - 1

_TYPE_NAME = re.compile(r"^([a-zA-Z0-9_]+)/(?:msg/)?([a-zA-Z0-9_]+)$")
# the field-type pattern of rosbag2_cpp's local_message_definition_source.cpp (MSG_FIELD_TYPE_REGEX)
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = frozenset({"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16",
                         "uint16", "int32", "uint32", "int64", "uint64", "string"})
_DELIMITER = "=" * 80 + "\n"


class DefinitionNotFoundError(LookupError):
    """A message type whose .msg or .json file is not in any ament prefix."""


def split_type_name(type_name: str) -> tuple[str, str]:
    """Return (package, type) of `pkg/msg/Type` or `pkg/Type`."""
    match = _TYPE_NAME.match(type_name)
    if match is None:
        raise DefinitionNotFoundError(f"message type name {type_name!r} is not pkg/msg/Type")
    return match.group(1), match.group(2)


def _interface_file(type_name: str, suffix: str) -> Path:
    package, name = split_type_name(type_name)
    share = share_directory(package)
    if share is None:
        # not in the ament index (or AMENT_PREFIX_PATH unset): the interpreter's prefix is where
        # the ROS wheels install their share/ directories
        share = Path(sys.prefix) / "share" / package
        if not share.is_dir():
            raise DefinitionNotFoundError(
                f"package {package} of {type_name} not found in AMENT_PREFIX_PATH nor in "
                f"{sys.prefix}/share; is AMENT_PREFIX_PATH set?")
    path = share / "msg" / f"{name}{suffix}"
    if not path.is_file():
        raise DefinitionNotFoundError(f"no {path} for {type_name}")
    return path


def _dependencies(text: str, package: str) -> list[str]:
    found = set()
    for match in _FIELD_TYPE.finditer(text):
        field_type = match.group(1)
        if field_type in _PRIMITIVES:
            continue
        found.add(field_type if "/" in field_type else f"{package}/{field_type}")
    return sorted(found)


@functools.cache
def message_definition(type_name: str) -> str:
    """Return the full ros2msg definition of `type_name` (e.g. sensor_msgs/msg/JointState)."""
    seen: set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise DefinitionNotFoundError(f"recursion too deep resolving {type_name}")
        text = _interface_file(name, ".msg").read_text()
        result = text
        for dependency in _dependencies(text, split_type_name(name)[0]):
            if dependency not in seen:
                seen.add(dependency)
                result += "\n" + _DELIMITER + f"MSG: {dependency}\n" + append(dependency, depth - 1)
        return result

    return append(type_name, 50)


@functools.cache
def type_description_hash(type_name: str) -> str:
    """Return the RIHS01 type hash of `type_name` from its share/<pkg>/msg/<Type>.json."""
    package, name = split_type_name(type_name)
    canonical = f"{package}/msg/{name}"
    description = json.loads(_interface_file(type_name, ".json").read_text())
    for entry in description.get("type_hashes", []):
        if entry.get("type_name") == canonical:
            return str(entry["hash_string"])
    raise DefinitionNotFoundError(f"no type hash for {canonical} in its .json file")


def canonical_type_name(type_name: str) -> str:
    """Return `pkg/msg/Type` for `pkg/msg/Type` or `pkg/Type`."""
    package, name = split_type_name(type_name)
    return f"{package}/msg/{name}"


@dataclass(frozen=True)
class QosProfile:
    """One offered QoS profile, with the policy names of rmw's qos_string_conversions.

    history: keep_last, keep_all, system_default or unknown; reliability: reliable,
    best_effort, system_default, best_available or unknown; durability: volatile,
    transient_local, system_default, best_available or unknown; liveliness: automatic,
    manual_by_topic, system_default, best_available or unknown. Durations in integer
    nanoseconds (0: unspecified, DURATION_INFINITE_NS: infinite).
    """

    history: str = "keep_last"
    depth: int = 10
    reliability: str = "reliable"
    durability: str = "volatile"
    deadline_ns: int = 0
    lifespan_ns: int = 0
    liveliness: str = "automatic"
    liveliness_lease_duration_ns: int = 0
    avoid_ros_namespace_conventions: bool = False

    def as_rosbag2(self) -> dict:
        """Return the mapping rosbag2 writes for this profile (version 9, in its key order)."""

        def duration(ns: int) -> dict:
            sec, nsec = divmod(int(ns), 1_000_000_000)
            return {"sec": sec, "nsec": nsec}

        return {
            "history": self.history,
            "depth": int(self.depth),
            "reliability": self.reliability,
            "durability": self.durability,
            "deadline": duration(self.deadline_ns),
            "lifespan": duration(self.lifespan_ns),
            "liveliness": self.liveliness,
            "liveliness_lease_duration": duration(self.liveliness_lease_duration_ns),
            "avoid_ros_namespace_conventions": bool(self.avoid_ros_namespace_conventions),
        }

    @classmethod
    def from_rosbag2(cls, node: Mapping) -> QosProfile:
        """Inverse of `as_rosbag2` (version 9 strings)."""

        def ns(value: Mapping) -> int:
            return int(value["sec"]) * 1_000_000_000 + int(value["nsec"])

        return cls(history=str(node["history"]), depth=int(node["depth"]),
                   reliability=str(node["reliability"]), durability=str(node["durability"]),
                   deadline_ns=ns(node["deadline"]), lifespan_ns=ns(node["lifespan"]),
                   liveliness=str(node["liveliness"]),
                   liveliness_lease_duration_ns=ns(node["liveliness_lease_duration"]),
                   avoid_ros_namespace_conventions=bool(node["avoid_ros_namespace_conventions"]))


# --- a small emitter of yaml-cpp's block style (YAML::Dump), for byte-compatible metadata ---

_PLAIN = re.compile(r"^[A-Za-z0-9_./][A-Za-z0-9_./ :-]*$")
_RESERVED = frozenset({"true", "false", "yes", "no", "on", "off", "null", "~", "y", "n"})


def _scalar(value) -> str:
    if value is None:
        return "~"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    text = str(value)
    plain = (_PLAIN.match(text) and text.lower() not in _RESERVED and ": " not in text
             and not text.endswith((" ", ":")) and not _looks_numeric(text))
    return text if plain else json.dumps(text)


def _looks_numeric(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _emit(value, indent: int) -> list[str]:
    pad = " " * indent
    if isinstance(value, Mapping):
        if not value:
            return [pad + "{}"]
        lines = []
        for key, item in value.items():
            if isinstance(item, Mapping) and item:
                lines.append(f"{pad}{key}:")
                lines += _emit(item, indent + 2)
            elif isinstance(item, (list, tuple)) and item:
                lines.append(f"{pad}{key}:")
                lines += _emit(item, indent + 2)
            elif isinstance(item, (list, tuple)):
                lines.append(f"{pad}{key}: []")
            elif isinstance(item, Mapping):
                lines.append(f"{pad}{key}: {{}}")
            else:
                lines.append(f"{pad}{key}: {_scalar(item)}")
        return lines
    if isinstance(value, (list, tuple)):
        if not value:
            return [pad + "[]"]
        lines = []
        for item in value:
            if isinstance(item, (Mapping, list, tuple)) and item:
                inner = _emit(item, indent + 2)
                lines.append(f"{pad}- {inner[0][indent + 2:]}")
                lines += inner[1:]
            else:
                lines.append(f"{pad}- {_emit(item, 0)[0]}")
        return lines
    return [pad + _scalar(value)]


def dump_yaml(value) -> str:
    """Return `value` (mappings, sequences, scalars) as yaml-cpp's YAML::Dump writes it."""
    return "\n".join(_emit(value, 0))


def dump_qos_profiles(profiles: Sequence[QosProfile]) -> str:
    """Return the `offered_qos_profiles` channel metadata string (rosbag2 version 9)."""
    return dump_yaml([profile.as_rosbag2() for profile in profiles])


@dataclass
class TopicRecord:
    """A topic as rosbag2's TopicInformation: its metadata and how many messages were written."""

    name: str
    type: str
    offered_qos_profiles: tuple[QosProfile, ...]
    type_description_hash: str
    message_count: int = 0
    serialization_format: str = "cdr"


def bag_metadata(topics: Sequence[TopicRecord], file_name: str, starting_time_ns: int,
                 duration_ns: int, custom_data: Mapping[str, str] | None = None,
                 ros_distro: str = "jazzy") -> dict:
    """Return rosbag2_storage::BagMetadata of a one-file MCAP bag as a mapping in rosbag2's order.

    starting_time_ns is the earliest log time (INT64_MAX for an empty bag, as rosbag2 writes),
    duration_ns the span to the latest one.
    """
    message_count = sum(topic.message_count for topic in topics)
    return {
        "version": METADATA_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": int(duration_ns)},
        "starting_time": {"nanoseconds_since_epoch": int(starting_time_ns)},
        "message_count": message_count,
        "topics_with_message_count": [
            {"topic_metadata": {
                "name": topic.name,
                "type": topic.type,
                "serialization_format": topic.serialization_format,
                "offered_qos_profiles": [p.as_rosbag2() for p in topic.offered_qos_profiles],
                "type_description_hash": topic.type_description_hash,
            }, "message_count": topic.message_count}
            for topic in topics],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [file_name],
        "files": [{
            "path": file_name,
            "starting_time": {"nanoseconds_since_epoch": int(starting_time_ns)},
            "duration": {"nanoseconds": int(duration_ns)},
            "message_count": message_count,
        }],
        "custom_data": dict(custom_data) if custom_data else None,
        "ros_distro": ros_distro,
    }


def bag_metadata_yaml(*args, **kwargs) -> str:
    """`bag_metadata` dumped as the rosbag2 MCAP plugin's `serialized_metadata`."""
    return dump_yaml(bag_metadata(*args, **kwargs))
