"""The CDR packers of the hot loop and of reference windows, against rclpy's own serialiser."""

from __future__ import annotations

import math

import pytest

pytest.importorskip("rclpy")

from builtin_interfaces.msg import Duration  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402

from pendulum_sim.joint_state_cdr import ClockLayout, JointStateLayout  # noqa: E402
from upo_planner.reference import GenericOrbit  # noqa: E402
from upo_planner.trajectory_cdr import WindowError, decode_window, encode_window  # noqa: E402

MS = 1_000_000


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


def test_joint_state_layout_refuses_other_shapes():
    layout = JointStateLayout(["pendulum"], 1, 1)
    for msg in (JointState(name=["other"], position=[1.0], velocity=[0.0]),
                JointState(name=["pendulum"], position=[1.0]),
                JointState(name=["pendulum", "x"], position=[1.0, 2.0], velocity=[0.0, 0.0]),
                JointState(name=[], position=[1.0], velocity=[0.0])):
        assert layout.decode(serialize_message(msg)) is None
    assert layout.decode(b"\x00\x01\x00\x00") is None


def test_clock_layout_matches_rclpy():
    msg = deserialize_message(ClockLayout.encode(7_000_000_001), Clock)
    assert (msg.clock.sec, msg.clock.nanosec) == (7, 1)
    assert ClockLayout.decode(serialize_message(msg)) == 7_000_000_001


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
