"""Test publisher for the bag tests: publishes the run's topic contract at a fixed rate.

    python test/bag_publisher.py --rate 500 --duration 3 [--late-topic-after 1.0]

Waits until every publisher has a subscriber (the recorder), publishes joint_states, command,
controller_state and /clock at `rate` Hz and reference windows at 10 Hz for `duration` s of wall
time (stamps t_k = k / rate), waits until reliable messages are acknowledged, then prints one
JSON line {topic: messages published} and exits; a line `publishing <ns>` (system time) is
printed first, when publishing starts. With --late-topic-after, /pendulum/late
(std_msgs/String) is created only that many seconds after the start, to test discovery.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time

import rclpy
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

STREAM = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)
LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--rate", type=float, default=500.0)
    parser.add_argument("--duration", type=float, default=3.0)
    parser.add_argument("--late-topic-after", type=float, default=None)
    parser.add_argument("--forever", action="store_true", help="keep publishing until killed")
    options = parser.parse_args()
    rclpy.init()
    node = rclpy.create_node("bag_test_publisher", namespace="/pendulum")
    node.declare_parameter("rate", options.rate)
    node.declare_parameter("joint_name", "pendulum")
    executor = SingleThreadedExecutor()  # answers the parameter services while the loop publishes
    executor.add_node(node)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)

    spinner = threading.Thread(target=spin)
    spinner.start()
    publishers = {
        "/pendulum/joint_states": node.create_publisher(JointState, "joint_states", STREAM),
        "/pendulum/command": node.create_publisher(JointState, "command", STREAM),
        "/pendulum/controller_state": node.create_publisher(JointState, "controller_state", STREAM),
        "/pendulum/reference": node.create_publisher(JointTrajectory, "reference", LATCHED),
        "/clock": node.create_publisher(Clock, "/clock", STREAM),
    }
    deadline = time.monotonic() + 30.0
    while any(p.get_subscription_count() == 0 for p in publishers.values()):
        if time.monotonic() > deadline:
            print("bag_publisher: no subscriber after 30 s", file=sys.stderr)
            stop.set()
            spinner.join()
            return 1
        time.sleep(0.02)
    time.sleep(0.2)
    print(f"publishing {time.time_ns()}", flush=True)
    counts = dict.fromkeys(publishers, 0)
    period_ns = round(1e9 / options.rate)
    start = time.monotonic()
    k = 0
    late = None
    try:
        while options.forever or time.monotonic() - start < options.duration:
            stamp = k * period_ns
            sec, nanosec = divmod(stamp, 1_000_000_000)
            clock = Clock()
            clock.clock.sec, clock.clock.nanosec = sec, nanosec
            publishers["/clock"].publish(clock)
            state = JointState(name=["pendulum"], position=[0.001 * k], velocity=[1.0])
            state.header.stamp = clock.clock
            publishers["/pendulum/joint_states"].publish(state)
            command = JointState(name=["string_actuator"], position=[-0.0001 * k])
            command.header.stamp = clock.clock
            publishers["/pendulum/command"].publish(command)
            signals = JointState(name=["phi_ref", "s"], position=[0.5, 0.25 * k])
            signals.header.stamp = clock.clock
            publishers["/pendulum/controller_state"].publish(signals)
            counts["/clock"] += 1
            counts["/pendulum/joint_states"] += 1
            counts["/pendulum/command"] += 1
            counts["/pendulum/controller_state"] += 1
            if k % max(1, round(options.rate / 10)) == 0:
                window = JointTrajectory(joint_names=["pendulum"])
                window.header.stamp = clock.clock
                window.points = [
                    JointTrajectoryPoint(positions=[0.1 * j], velocities=[0.2], accelerations=[0.3])
                    for j in range(20)]
                publishers["/pendulum/reference"].publish(window)
                counts["/pendulum/reference"] += 1
            if options.late_topic_after is not None and late is None \
                    and time.monotonic() - start >= options.late_topic_after:
                late = node.create_publisher(String, "late", STREAM)
                publishers["/pendulum/late"] = late
                counts["/pendulum/late"] = 0
                wait_until = time.monotonic() + 10.0
                while late.get_subscription_count() == 0 and time.monotonic() < wait_until:
                    time.sleep(0.01)
            if late is not None:
                late.publish(String(data=f"late {k}"))
                counts["/pendulum/late"] += 1
            k += 1
            next_time = start + k * period_ns / 1e9
            pause = next_time - time.monotonic()
            if pause > 0:
                time.sleep(pause)
    except KeyboardInterrupt:  # --forever ends with SIGINT
        stop.set()
        spinner.join()
        return 0
    for publisher in publishers.values():
        publisher.wait_for_all_acked(Duration(seconds=5))
    print(json.dumps(counts), flush=True)
    time.sleep(0.3)
    stop.set()
    spinner.join()
    executor.shutdown(timeout_sec=1.0)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
