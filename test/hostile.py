"""A hostile device on the test's ROS domain: publishes foreign and malformed messages onto a
running graph, and listens to what the controller answers.

`Hostile` is an rclpy node on its own context (like node_harness.Probe, whose spin helpers it
has): every `publisher(...)` is a publisher of its own (its own DDS writer, so its own
publication sequence numbers, as another process's would be), and `raw(...)` sends any bytes,
truncated CDR included. The message builders make what a careless user or a broken device
sends: joint_states samples of any stamp, reference windows of another orbit, non-covering,
non-finite or absurd ones, /clock at t = 0. `Schedule` sends several kinds at their own rates
while the harness spins.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from node_harness import Probe
from orbit_windows import window

from afsmc_common.codec import JointStateLayout, clock
from afsmc_common.runtime import CLOCK_QOS, REFERENCE_QOS, STREAM_QOS

MS = 1_000_000
NAMESPACE = "/pendulum"
JOINT = "pendulum"


class Hostile(Probe):
    """An rclpy node in the test's domain that publishes hostile messages and records topics."""

    def __init__(self, env: dict[str, str], name: str = "hostile") -> None:
        super().__init__(env, name)
        self.clock_ns: int | None = None  # the newest non-zero /clock heard (the graph's time)

    def publisher(self, kind: str):
        """A new publisher (its own writer) of `kind`: "joint_states", "reference" or "clock"."""
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import JointTrajectory
        msg_type, topic, qos = {
            "joint_states": (JointState, f"{NAMESPACE}/joint_states", STREAM_QOS),
            "reference": (JointTrajectory, f"{NAMESPACE}/reference", REFERENCE_QOS),
            "clock": (Clock, "/clock", CLOCK_QOS),
        }[kind]
        return self.node.create_publisher(msg_type, topic, qos)

    def raw(self, publisher, data: bytes) -> bool:
        """Publish `data` as it is (rclpy sends bytes unserialised); False when the publisher
        refuses it (more bytes than a bounded type such as Clock can have: Fast DDS sends
        nothing then)."""
        from rclpy._rclpy_pybind11 import RCLError
        try:
            publisher.publish(bytes(data))
        except RCLError:
            return False
        return True

    def follow_clock(self) -> None:
        """Record the graph's time from /clock (t = 0 messages, e.g. our own, are skipped)."""
        from rosgraph_msgs.msg import Clock

        def heard(data: bytes) -> None:
            decoded = int.from_bytes(data[4:8], "little", signed=True) * 10**9 + int.from_bytes(
                data[8:12], "little") if len(data) >= 12 else 0
            if decoded > 0:
                self.clock_ns = max(self.clock_ns or 0, decoded)
        self.node.create_subscription(Clock, "/clock", heard, CLOCK_QOS, raw=True)

    def wait_for_subscribers(self, publisher, count: int = 1, timeout: float = 30.0) -> None:
        self.spin_until(lambda: publisher.get_subscription_count() >= count, timeout,
                        f"{count} subscribers of {publisher.topic_name}")


# --- messages ----------------------------------------------------------------------------------

MEASUREMENT = JointStateLayout([JOINT], positions=1, velocities=1)


def sample(stamp_ns: int, phi: float = 0.1, phi_dot: float = 0.0) -> bytes:
    """A joint_states sample in the plant's layout."""
    return MEASUREMENT.encode(stamp_ns, (phi,), (phi_dot,))


def truncations(data: bytes) -> list[bytes]:
    """`data` cut short: 1, 3, 4 (the encapsulation only), 12 bytes, half, all but 5 bytes (DDS
    pads a payload to whole 4-byte words with zeros: all but 1 could arrive whole again).

    Not empty: an empty payload (rclpy publishes it) reaches no subscriber in another process,
    and with Fast DDS none of that publisher's later messages do either (`EMPTY` sends one from
    a publisher of its own)."""
    return [data[:n] for n in (1, 3, 4, 12, len(data) // 2, len(data) - 5)]


#: an empty message: see `truncations`
EMPTY = b""


def clock_message(t_ns: int) -> bytes:
    return clock(t_ns)


# --- a schedule of hostile messages --------------------------------------------------------------

class Schedule:
    """Sends messages at their own rates while the harness spins: `every(period, send)` calls
    `send()` every `period` s of wall time; `run(hostile, seconds, until)` spins and sends
    until `seconds` pass or `until()` holds. `sent` counts the calls per name."""

    def __init__(self) -> None:
        self._jobs: list[list] = []
        self.sent: dict[str, int] = {}

    def every(self, name: str, period: float, send: Callable[[], bool | None]) -> None:
        """`send()` may return False for "nothing to send yet" (not counted)."""
        self._jobs.append([name, period, send, 0.0])
        self.sent.setdefault(name, 0)

    def run(self, hostile: Hostile, seconds: float, until: Callable[[], bool] | None = None) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline and not (until and until()):
            now = time.monotonic()
            for job in self._jobs:
                name, period, send, due = job
                if now >= due:
                    if send() is not False:
                        self.sent[name] += 1
                    job[3] = now + period
            hostile.executor.spin_once(timeout_sec=0.002)


def nan_window(start_ns: int) -> bytes:
    return window(start_ns, points=101, value=lambda j, phi: math.nan if j == 50 else phi)


def huge_window(start_ns: int) -> bytes:
    return window(start_ns, points=101, value=lambda j, phi: 1e300)
