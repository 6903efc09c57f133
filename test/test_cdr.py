"""`afsmc_common.codec` against two independent codecs, both ways: rosbags (strict about length and
padding) and rclpy's own serialiser (what the nodes exchange). The fixed layouts of the hot loop,
the bulk encoders of the offline bag and the reference windows write the bytes rosbags writes."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from conftest import ROS

pytest.importorskip("rclpy")

from builtin_interfaces.msg import Duration  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402

from afsmc_common import codec  # noqa: E402
from afsmc_common.codec import (  # noqa: E402
    ClockLayout,
    JointStateLayout,
    WindowError,
    decode_window,
    encode_window,
)
from pendulum_experiment.offline_bag import CONTROLLER_SIGNALS  # noqa: E402
from upo_planner.reference import GenericOrbit  # noqa: E402

pytestmark = ROS

MS = 1_000_000
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
JOINT_STATE = "sensor_msgs/msg/JointState"
TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"


def rosbags_round_trip(data: bytes, type_name: str) -> bytes:
    """rosbags' bytes of the message rosbags reads from `data` (which must have exact length)."""
    return TYPESTORE.serialize_cdr(TYPESTORE.deserialize_cdr(data, type_name), type_name)


def rosbags_joint_state(stamp_ns: int, names, position, velocity=(), effort=(), frame_id: str = ""):
    """rosbags' own CDR of a sensor_msgs/JointState (an encoder independent of ours)."""
    types = TYPESTORE.types
    header = types["std_msgs/msg/Header"](
        stamp=types["builtin_interfaces/msg/Time"](*divmod(stamp_ns, 10**9)), frame_id=frame_id)
    arrays = (np.array(values, dtype=float) for values in (position, velocity, effort))
    message = types[JOINT_STATE](header, list(names), *arrays)
    return bytes(TYPESTORE.serialize_cdr(message, JOINT_STATE))


def rosbags_window(stamp_ns: int, joint_name: str, offsets_ns, phi, phi_dot, phi_ddot) -> bytes:
    """rosbags' own CDR of a one-joint JointTrajectory (a reference window)."""
    types = TYPESTORE.types
    point = types["trajectory_msgs/msg/JointTrajectoryPoint"]
    duration = types["builtin_interfaces/msg/Duration"]
    points = [point(positions=np.array([p]), velocities=np.array([v]), accelerations=np.array([a]),
                    effort=np.array([], dtype=float), time_from_start=duration(*divmod(o, 10**9)))
              for o, p, v, a in zip(offsets_ns, phi, phi_dot, phi_ddot)]
    header = types["std_msgs/msg/Header"](
        stamp=types["builtin_interfaces/msg/Time"](*divmod(stamp_ns, 10**9)), frame_id="")
    message = types[TRAJECTORY](header=header, joint_names=[joint_name], points=points)
    return bytes(TYPESTORE.serialize_cdr(message, TRAJECTORY))


# --- JointState of any shape (the layout cached per shape) ------------------------------------

JOINT_STATE_CASES = [
    (0, [], [], [], []),
    (1_000_000_005, ["pendulum"], [1.0], [2.0], []),
    (2_500_000_000, ["string_actuator"], [-0.01], [], []),
    (7, ["a", "bb", "ccc"], [1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0]),
    (123_456_789_012, list(CONTROLLER_SIGNALS), [float(i) for i in range(len(CONTROLLER_SIGNALS))], [], []),
]


@pytest.mark.parametrize("stamp, names, position, velocity, effort", JOINT_STATE_CASES)
def test_joint_state_cdr_is_what_an_independent_encoder_writes(stamp, names, position, velocity, effort):
    data = codec.joint_state(stamp, names, position, velocity, effort)
    assert data == rosbags_joint_state(stamp, names, position, velocity, effort)
    assert rosbags_round_trip(data, JOINT_STATE) == data  # strict about length
    message = deserialize_message(data, JointState)
    assert (message.header.stamp.sec, message.header.stamp.nanosec) == divmod(stamp, 10**9)
    assert list(message.name) == names
    assert list(message.position) == position
    assert list(message.velocity) == velocity
    assert list(message.effort) == effort
    # the fixed layout of that shape writes the same bytes and reads them back
    layout = JointStateLayout(names, len(position), len(velocity), len(effort))
    assert layout.encode(stamp, position, velocity, effort) == data
    assert layout.decode(data) == (stamp, tuple(position), tuple(velocity))


def test_serialize_message_pads_empty_float64_sequences():
    """The reason for `cdr`: rclpy's buffer counts an 8-byte alignment after the length of an
    empty float64[] even though nothing is written there, and leaves the extra tail
    uninitialised; the stream itself is the exact CDR."""
    one_joint = JointState(name=["pendulum"], position=[1.0], velocity=[2.0])
    ours = codec.joint_state(0, ["pendulum"], [1.0], [2.0])
    theirs = bytes(serialize_message(one_joint))
    assert (len(ours), len(theirs)) == (72, 76)
    assert len(bytes(serialize_message(JointState()))) - len(codec.joint_state(0, [], [])) == 8
    full = JointState(name=["a"], position=[1.0], velocity=[2.0], effort=[3.0])
    # with no empty float64[] the lengths agree (the padding bytes inside are not zeroed by rclpy)
    assert len(bytes(serialize_message(full))) == len(codec.joint_state(0, ["a"], [1.0], [2.0], [3.0]))
    with pytest.raises(Exception, match="size mismatch"):
        TYPESTORE.deserialize_cdr(theirs, JOINT_STATE)
    # the decoders take rclpy's longer buffer
    assert JointStateLayout(["pendulum"], 1, 1).decode(theirs) == (0, (1.0,), (2.0,))


def test_clock_cdr():
    clock = codec.clock(5_000_000_007)
    assert rosbags_round_trip(clock, "rosgraph_msgs/msg/Clock") == clock
    assert deserialize_message(clock, Clock).clock.nanosec == 7
    assert clock == ClockLayout.encode(5_000_000_007)


# --- fixed layouts of the hot loop -----------------------------------------------------------

@pytest.mark.parametrize("names,positions,velocities", [
    (["pendulum"], 1, 1), (["string_actuator"], 1, 0), ([f"P_hat_{r}" for r in range(21)], 21, 0)])
def test_joint_state_layout_matches_rclpy(names, positions, velocities):
    layout = JointStateLayout(names, positions, velocities)
    values = [0.1 * (i + 1) for i in range(positions)]
    rates = [-2.5] * velocities
    data = layout.encode(12_345_678_901, values, rates)
    msg = deserialize_message(data, JointState)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (12, 345_678_901)
    assert msg.header.frame_id == "" and list(msg.name) == names
    assert list(msg.position) == values and list(msg.velocity) == rates and list(msg.effort) == []
    # rclpy's bytes (longer, padding uninitialised) decode at the same offsets
    assert layout.decode(serialize_message(msg)) == (12_345_678_901, tuple(values), tuple(rates))
    # and rosbags' bytes of the message
    rosbags_bytes = TYPESTORE.serialize_cdr(TYPESTORE.deserialize_cdr(data, JOINT_STATE), JOINT_STATE)
    assert rosbags_bytes == data
    assert layout.decode(rosbags_bytes) == (12_345_678_901, tuple(values), tuple(rates))


def test_joint_state_layout_refuses_other_shapes():
    layout = JointStateLayout(["pendulum"], 1, 1)
    for msg in (JointState(name=["other"], position=[1.0], velocity=[0.0]),
                JointState(name=["pendulum"], position=[1.0]),
                JointState(name=["pendulum", "x"], position=[1.0, 2.0], velocity=[0.0, 0.0]),
                JointState(name=[], position=[1.0], velocity=[0.0])):
        assert layout.decode(serialize_message(msg)) is None
    assert layout.decode(b"\x00\x01\x00\x00") is None


@pytest.mark.parametrize("names, frame_id", [(["pendulum"], ""), (["ab", "c"], "base_link")])
def test_joint_state_layout_decode_ignores_exactly_the_padding(names, frame_id):
    """A changed byte that rosbags reads as the same message (padding) is ignored; any other
    changes the result (other values) or is refused (another shape)."""
    layout = JointStateLayout(names, len(names), len(names), frame_id=frame_id)
    data = layout.encode(5 * MS, [1.0] * len(names), [2.0] * len(names))
    original = layout.decode(data)
    ignored = 0
    for index in range(4, len(data)):
        damaged = bytearray(data)
        damaged[index] ^= 0x5A
        try:
            same = rosbags_round_trip(bytes(damaged), JOINT_STATE) == data
        except Exception:  # a length rosbags cannot follow: another shape
            same = False
        decoded = layout.decode(bytes(damaged))
        assert (decoded == original) == same, index
        ignored += same
    assert ignored > 0  # the layout has padding (after the frame_id, the names, the counts)


def test_clock_layout_matches_rclpy_and_rosbags():
    msg = deserialize_message(ClockLayout.encode(7_000_000_001), Clock)
    assert (msg.clock.sec, msg.clock.nanosec) == (7, 1)
    assert ClockLayout.decode(serialize_message(msg)) == 7_000_000_001
    rosbags_bytes = rosbags_round_trip(ClockLayout.encode(7_000_000_001), "rosgraph_msgs/msg/Clock")
    assert ClockLayout.decode(rosbags_bytes) == 7_000_000_001


# --- reference windows -----------------------------------------------------------------------

def _window(start_ns: int, count: int) -> tuple[list[int], list[float], list[float], list[float]]:
    orbit = GenericOrbit()
    samples = [orbit.sample((start_ns + j * MS) / 1e9) for j in range(count)]
    return ([j * MS for j in range(count)], [s.phi for s in samples], [s.phi_dot for s in samples],
            [s.phi_ddot for s in samples])


def test_window_bytes_are_a_joint_trajectory():
    offsets, phi, phi_dot, phi_ddot = _window(1_500 * MS, 1001)
    data = encode_window(1_500 * MS, "pendulum", offsets, phi, phi_dot, phi_ddot)
    msg = deserialize_message(data, JointTrajectory)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1, 500 * MS)
    assert list(msg.joint_names) == ["pendulum"] and len(msg.points) == 1001
    for j, point in enumerate(msg.points):
        assert point.time_from_start.sec * 10 ** 9 + point.time_from_start.nanosec == offsets[j]
        assert (list(point.positions), list(point.velocities), list(point.accelerations)) == (
            [phi[j]], [phi_dot[j]], [phi_ddot[j]])
        assert list(point.effort) == []
    window = decode_window(serialize_message(msg), "pendulum")
    assert window.times_ns == tuple(1_500 * MS + o for o in offsets)
    assert (window.phi, window.phi_dot, window.phi_ddot) == (tuple(phi), tuple(phi_dot), tuple(phi_ddot))
    # exactly what rosbags writes of those points
    assert data == rosbags_window(1_500 * MS, "pendulum", offsets, phi, phi_dot, phi_ddot)
    assert rosbags_round_trip(data, TRAJECTORY) == data


def test_window_of_several_joints_and_other_layouts_decodes():
    msg = JointTrajectory(joint_names=["motor", "pendulum"])
    for j in range(5):
        msg.points.append(JointTrajectoryPoint(
            positions=[9.0, 0.1 * j], velocities=[9.0, 1.0], accelerations=[9.0, 0.0], effort=[1.0, 2.0],
            time_from_start=Duration(sec=0, nanosec=j * 10 * MS)))
    window = decode_window(serialize_message(msg), "pendulum")
    assert window.phi == (0.0, 0.1, 0.2, 0.30000000000000004, 0.4)
    assert window.times_ns == tuple(j * 10 * MS for j in range(5))
    with pytest.raises(WindowError, match="no joint"):
        decode_window(serialize_message(msg), "elbow")
    # the same trajectory from rosbags' encoder
    rosbags_bytes = rosbags_round_trip(bytes(serialize_message(msg)), TRAJECTORY)
    assert decode_window(rosbags_bytes, "pendulum") == window


@pytest.mark.parametrize("damage", ["truncated", "nan", "decreasing", "one point", "missing value"])
def test_malformed_windows_raise_window_error(damage):
    offsets, phi, phi_dot, phi_ddot = _window(0, 10)
    if damage == "nan":
        phi[3] = math.nan
    if damage == "decreasing":
        offsets[5] = offsets[4]
    if damage == "one point":
        offsets, phi, phi_dot, phi_ddot = offsets[:1], phi[:1], phi_dot[:1], phi_ddot[:1]
    data = encode_window(0, "pendulum", offsets, phi, phi_dot, phi_ddot)
    if damage == "truncated":
        data = data[:len(data) // 2]
    if damage == "missing value":
        msg = deserialize_message(data, JointTrajectory)
        msg.points[2].velocities = []
        data = serialize_message(msg)
    with pytest.raises(WindowError):
        decode_window(data, "pendulum")


def test_window_reader_agrees_with_rclpy_at_every_alignment():
    """The one-joint reader (numpy views at the points' offsets) reads what rclpy reads, for
    headers of every length mod 8 (frame_id and joint name move the points' alignment) and
    windows of 2, 3 and many points; a NaN or times that do not increase are refused."""
    rng = np.random.default_rng(7)
    for frame_id in ("", "a", "ab", "abc", "abcd", "frame_6", "frame_07"):
        for joint in ("p", "pe", "pendulum"):
            for count in (2, 3, 250):
                offsets = np.sort(rng.choice(10**10, size=count, replace=False)).tolist()
                values = rng.uniform(-5.0, 5.0, size=(3, count)).tolist()
                stamp = int(rng.integers(0, 10**12))
                data = encode_window(stamp, joint, offsets, *values, frame_id=frame_id)
                window = decode_window(data, joint)
                msg = deserialize_message(data, JointTrajectory)
                points = msg.points
                assert window.start_ns == stamp and window.joint_names == (joint,)
                assert window.times_ns == tuple(stamp + p.time_from_start.sec * 10**9
                                                + p.time_from_start.nanosec for p in points)
                assert window.phi == tuple(p.positions[0] for p in points)
                assert window.phi_dot == tuple(p.velocities[0] for p in points)
                assert window.phi_ddot == tuple(p.accelerations[0] for p in points)
    values = [[0.0, 1.0, math.nan], [0.0] * 3, [0.0] * 3]
    with pytest.raises(WindowError) as error:
        decode_window(encode_window(0, "p", [0, 1, 2], *values, frame_id="abc"))
    assert error.value.kind == "nonfinite"
    with pytest.raises(WindowError, match="increase"):
        decode_window(encode_window(0, "p", [0, 2, 2], [0.0] * 3, [0.0] * 3, [0.0] * 3))


def test_window_sample_is_exact_on_samples_and_hermite_between():
    offsets, phi, phi_dot, phi_ddot = _window(0, 201)
    window = decode_window(encode_window(0, "pendulum", offsets, phi, phi_dot, phi_ddot))
    orbit = GenericOrbit()
    for j in (0, 1, 57, 200):
        assert tuple(window.sample(j * MS)) == orbit.sample(j * MS / 1e9)
    worst = [0.0, 0.0, 0.0]
    for t_ns in range(250_000, 200 * MS, 3_333_333):
        got, exact = window.sample(t_ns), orbit.sample(t_ns / 1e9)
        worst = [max(w, abs(g - e)) for w, g, e in zip(worst, got, exact)]
    # Hermite: |error| <= h^4/384 max|phi''''| = 2.3 (2 pi)^4 1e-12 / 384; linear: h^2/8 max|f''|
    assert worst[0] <= 2.3 * (2 * math.pi) ** 4 * 1e-12 / 384
    assert worst[1] <= 2.3 * (2 * math.pi) ** 3 * 1e-6 / 8
    assert worst[2] <= 2.3 * (2 * math.pi) ** 4 * 1e-6 / 8
    # a cubic with its exact derivative is reproduced by the Hermite interpolant
    times = [j * MS for j in range(4)]
    cubic = [(t / 1e9) ** 3 for t in times]
    window = decode_window(encode_window(0, "p", times, cubic, [3 * (t / 1e9) ** 2 for t in times],
                                         [0.0] * 4))
    assert window.sample(1_500_000).phi == pytest.approx(1.5e-3 ** 3, rel=1e-12)


def test_header_stamp_is_read_in_either_byte_order():
    from afsmc_common.codec import header_stamp_ns, joint_state

    little = joint_state(3_000_000_007, ["pendulum"], [1.0], [2.0])
    assert header_stamp_ns(little) == 3_000_000_007
    big = b"\x00\x00\x00\x00" + struct.pack(">iI", 3, 7)
    assert header_stamp_ns(big) == 3_000_000_007


def test_rows_encoders_give_the_bytes_of_the_one_message_encoders():
    """Each row of the bulk encoders is the message the one-message encoder writes, for any
    stamps, values (NaN and signed zeros too) and shapes."""
    rng = np.random.default_rng(7)
    count = 40
    stamps = rng.integers(0, codec.NANOSECONDS_PER_SECOND * 2**31, count)
    values = rng.normal(size=(count, 30))
    values[::7, 0], values[1::9, 1] = math.nan, -0.0
    for names, position, velocity in ((["pendulum"], values[:, :1], values[:, 1:2]),
                                      (["pendulum"], values[:, :1], None),
                                      ([f"signal_{i}" for i in range(23)], values[:, :23], None),
                                      (["a", "bb"], values[:, :2], values[:, 2:4])):
        rows = codec.joint_state_rows(stamps, names, position, velocity)
        for i in range(count):
            assert rows[i].tobytes() == codec.joint_state(int(stamps[i]), names, position[i],
                                                        [] if velocity is None else velocity[i])
    clocks = codec.clock_rows(stamps)
    assert all(clocks[i].tobytes() == codec.clock(int(stamps[i])) for i in range(count))
    offsets = [j * 1_000_000 for j in range(101)]
    phi, phi_dot, phi_ddot = (rng.normal(size=(3, 101)) for _ in range(3))
    windows = codec.window_rows(stamps[:3], "pendulum", offsets, phi, phi_dot, phi_ddot)
    for i in range(3):
        assert windows[i].tobytes() == codec.encode_window(int(stamps[i]), "pendulum", offsets,
                                                         phi[i], phi_dot[i], phi_ddot[i])
    with pytest.raises(ValueError, match="int32 seconds"):
        codec.clock_rows(np.array([2**31 * codec.NANOSECONDS_PER_SECOND]))


def test_decode_joint_state_reads_what_rclpy_reads():
    """decode_joint_state (the ROS-free reader of bags and replays) gives every field that
    rclpy's deserialize_message gives, for any names, frame_id and array lengths (NaN and inf
    included), also with the up to 3 bytes of padding a DDS payload may carry after the
    message, and a CdrError for bytes that are not a JointState."""
    import random

    rng = random.Random(11)
    for trial in range(400):
        stamp = rng.randrange(2**31) * 1_000_000_000 + rng.randrange(10**9)
        names = [rng.choice(["pendulum", "phi_ref", "P_hat_12", ""]) for _ in range(rng.randrange(5))]
        data = rosbags_joint_state(
            stamp, names, [rng.uniform(-1e3, 1e3) for _ in range(rng.randrange(40))],
            [rng.choice([math.nan, math.inf, rng.random()]) for _ in range(rng.randrange(3))],
            [rng.random() for _ in range(rng.randrange(3))], rng.choice(["", "a", "base_link"]))
        data += bytes(trial % 4)
        fields, expected = codec.decode_joint_state(data), deserialize_message(data, JointState)
        assert fields.stamp_ns == expected.header.stamp.sec * 1_000_000_000 + expected.header.stamp.nanosec
        assert (fields.frame_id, fields.name) == (expected.header.frame_id, tuple(expected.name))
        for got, want in ((fields.position, expected.position), (fields.velocity, expected.velocity),
                          (fields.effort, expected.effort)):
            assert len(got) == len(want)
            assert all(a == b or (math.isnan(a) and math.isnan(b)) for a, b in zip(got, want))
    for damaged in (b"", b"\x00\x01\x00\x00", b"\x00\x00\x00\x00" + bytes(20),
                    b"\x00\x01\x00\x00" + b"\xff" * 40, serialize_message(JointState())[:9],
                    codec.joint_state(0, ["pendulum"], [1.0], [2.0]) + bytes(8)):
        with pytest.raises(codec.CdrError):
            codec.decode_joint_state(damaged)
