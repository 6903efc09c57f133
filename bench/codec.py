"""Why the hot path packs fixed CDR layouts: afsmc_common.codec beside rclpy and rosbags, one run.

    python bench/codec.py [--repeats 21]

1. One reference window of 2001 points (2 s at 1 kHz, what the reference node publishes):
   `codec.encode_window` (one struct call), `codec.window_rows` per window (50 at once, the
   offline bag's), rclpy (building the JointTrajectory of 2001 JointTrajectoryPoints, then
   `serialize_message`) and rosbags (its generic serializer, from its message objects).
   Decoding it back: `codec.decode_window` against rclpy's `deserialize_message`.
2. One controller_state (a JointState of the controller's signals and P_hat, 40 values): the
   controller's `JointStateLayout.encode`, rclpy build + serialize, rosbags serialize; reading
   it: `codec.decode_joint_state` (rosbags' deserializer, the bags' reader) against rclpy's.

Medians of `repeats`; every encoder's bytes are checked to decode to the same values.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from afsmc_common import codec  # noqa: E402
from afsmc_common.signals import SIGNALS  # noqa: E402

POINTS = 2001
WINDOWS_AT_ONCE = 50


def median_seconds(run: Callable[[], object], repeats: int, per: int = 1) -> float:
    """Median wall time [s] of `run()` over `repeats` calls, divided by `per`."""
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        samples.append((time.perf_counter() - start) / per)
    return statistics.median(samples)


def window_figures(repeats: int) -> dict[str, float]:
    """Median seconds per 2001-point window of each encoder and decoder."""
    from rclpy.serialization import deserialize_message, serialize_message
    from rosbags.typesys import Stores, get_typestore
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    offsets = [j * 1_000_000 for j in range(POINTS)]
    t = np.arange(POINTS) * 1e-3
    omega = 2 * math.pi
    columns = 2.3 * np.sin(omega * t), 2.3 * omega * np.cos(omega * t), -2.3 * omega ** 2 * np.sin(omega * t)
    lists = tuple(column.tolist() for column in columns)

    def rclpy_build() -> JointTrajectory:
        message = JointTrajectory()
        message.joint_names = ["pendulum"]
        points = []
        for j in range(POINTS):
            point = JointTrajectoryPoint()
            point.positions = [lists[0][j]]
            point.velocities = [lists[1][j]]
            point.accelerations = [lists[2][j]]
            point.time_from_start.sec, point.time_from_start.nanosec = divmod(offsets[j], 1_000_000_000)
            points.append(point)
        message.points = points
        return message

    store = get_typestore(Stores.ROS2_JAZZY)
    types = store.types
    point_type = types["trajectory_msgs/msg/JointTrajectoryPoint"]
    duration = types["builtin_interfaces/msg/Duration"]

    def rosbags_build():
        points = [point_type(positions=np.array([p]), velocities=np.array([v]), accelerations=np.array([a]),
                             effort=np.empty(0), time_from_start=duration(*divmod(o, 1_000_000_000)))
                  for o, p, v, a in zip(offsets, *lists)]
        header = types["std_msgs/msg/Header"](stamp=types["builtin_interfaces/msg/Time"](0, 0), frame_id="")
        return types["trajectory_msgs/msg/JointTrajectory"](header=header, joint_names=["pendulum"],
                                                            points=points)

    trajectory = "trajectory_msgs/msg/JointTrajectory"
    message, bag_message = rclpy_build(), rosbags_build()
    ours = codec.encode_window(0, "pendulum", offsets, *lists)
    serialized = serialize_message(message)
    stamps = np.zeros(WINDOWS_AT_ONCE, dtype=np.int64)
    many = [np.tile(column, (WINDOWS_AT_ONCE, 1)) for column in columns]
    # the same window whichever way it was written
    assert bytes(store.serialize_cdr(bag_message, trajectory)) == ours
    assert codec.window_rows(stamps, "pendulum", offsets, *many)[0].tobytes() == ours
    assert codec.decode_window(serialized).phi == tuple(lists[0])  # rclpy's padding is not zeroed
    return {
        "encode_window": median_seconds(lambda: codec.encode_window(0, "pendulum", offsets, *lists), repeats),
        "window_rows (per window)": median_seconds(
            lambda: codec.window_rows(stamps, "pendulum", offsets, *many), repeats, WINDOWS_AT_ONCE),
        "rclpy build": median_seconds(rclpy_build, repeats),
        "rclpy serialize": median_seconds(lambda: serialize_message(message), repeats),
        "rosbags build": median_seconds(rosbags_build, repeats),
        "rosbags serialize": median_seconds(lambda: store.serialize_cdr(bag_message, trajectory), repeats),
        "decode_window": median_seconds(lambda: codec.decode_window(ours), repeats),
        "rclpy deserialize": median_seconds(lambda: deserialize_message(ours, JointTrajectory), repeats),
    }


def joint_state_figures(repeats: int, batch: int = 1000) -> dict[str, float]:
    """Median seconds per controller_state message (40 values) of each encoder and decoder."""
    from rclpy.serialization import deserialize_message, serialize_message
    from rosbags.typesys import Stores, get_typestore
    from sensor_msgs.msg import JointState

    names = [*SIGNALS, *(f"P_hat_{r}" for r in range(40 - len(SIGNALS)))]
    values = [0.001 * i for i in range(len(names))]
    layout = codec.JointStateLayout(names, len(names))
    store = get_typestore(Stores.ROS2_JAZZY)
    joint_state = "sensor_msgs/msg/JointState"
    ours = layout.encode(1_000_000_001, values)

    def rclpy_message() -> JointState:
        message = JointState()
        message.header.stamp.sec, message.header.stamp.nanosec = 1, 1
        message.name = names
        message.position = values
        return message

    bag_message = store.deserialize_cdr(ours, joint_state)
    assert bytes(store.serialize_cdr(bag_message, joint_state)) == ours
    assert codec.decode_joint_state(ours).position == tuple(values)

    def each(run: Callable[[], object]) -> Callable[[], None]:
        def loop() -> None:
            for _ in range(batch):
                run()
        return loop

    return {
        "JointStateLayout.encode": median_seconds(each(lambda: layout.encode(1_000_000_001, values)),
                                                  repeats, batch),
        "rclpy build + serialize": median_seconds(each(lambda: serialize_message(rclpy_message())),
                                                  repeats, batch),
        "rosbags serialize": median_seconds(each(lambda: store.serialize_cdr(bag_message, joint_state)),
                                            repeats, batch),
        "decode_joint_state": median_seconds(each(lambda: codec.decode_joint_state(ours)), repeats, batch),
        "JointStateLayout.decode": median_seconds(each(lambda: layout.decode(ours)), repeats, batch),
        "rclpy deserialize": median_seconds(each(lambda: deserialize_message(ours, JointState)),
                                            repeats, batch),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=21)
    args = parser.parse_args(argv)
    window = window_figures(args.repeats)
    print(f"one {POINTS}-point reference window, medians of {args.repeats}")
    for name, seconds in window.items():
        print(f"  {name:26s} {1e3 * seconds:9.3f} ms")
    rclpy = window["rclpy build"] + window["rclpy serialize"]
    rosbags = window["rosbags build"] + window["rosbags serialize"]
    print(f"  rclpy (build + serialize) / encode_window      {rclpy / window['encode_window']:7.1f}")
    print(f"  rosbags (build + serialize) / encode_window    {rosbags / window['encode_window']:7.1f}")
    print(f"  rclpy deserialize / decode_window              "
          f"{window['rclpy deserialize'] / window['decode_window']:7.1f}")
    print()
    state = joint_state_figures(max(3, args.repeats // 4))
    print("one controller_state JointState (40 values), medians of 1000-message batches")
    for name, seconds in state.items():
        print(f"  {name:26s} {1e6 * seconds:9.2f} us")
    print(f"  rclpy (build + serialize) / JointStateLayout.encode  "
          f"{state['rclpy build + serialize'] / state['JointStateLayout.encode']:7.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
