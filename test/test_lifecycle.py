"""The nodes as lifecycle nodes, their /diagnostics, a best-effort driver, the launch arguments.

In process (each node on a private context, transitions triggered directly): autostart false
leaves a node unconfigured; configure builds the core, activate arms it, deactivate disarms it
(the controller's last command is delta_l = 0 and nothing more is answered), cleanup drops it.
Across processes: a driver stand-in publishing joint_states with sensor-data QoS (best effort)
drives a controller that is configured and activated through its ~/change_state service, and
/diagnostics carries the controller's status (ERROR while stale).
"""

from __future__ import annotations

import math
import time

import pytest
from conftest import ROS
from node_harness import NodeProcess, Probe
from orbit_windows import window as orbit_window
from test_faults import ACTUATOR, JOINT, MS, _joint_state

from afsmc_controller.supervisor import COMMAND, CONTROLLER_STATE

pytestmark = ROS


@pytest.fixture(scope="module")
def private_context():
    import rclpy
    from conftest import claim_domain_id
    from rclpy.context import Context

    domain_id, lock = claim_domain_id()
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    made = []
    yield context, made
    for node in made:
        node.destroy_node()
    rclpy.try_shutdown(context=context)
    lock.close()


class Published:
    """Stands in for a publisher: keeps the CDR bytes it is given."""

    def __init__(self) -> None:
        self.messages: list[bytes] = []

    def publish(self, data) -> None:
        from rclpy.serialization import serialize_message
        self.messages.append(data if isinstance(data, bytes) else serialize_message(data))


def _commands(node) -> list[tuple[int, float]]:
    """(stamp_ns, delta_l) of the commands the controller node published."""
    from afsmc_common.codec import JointStateLayout
    layout = JointStateLayout([ACTUATOR], positions=1)
    return [(stamp, position[0]) for stamp, position, _ in
            (layout.decode(data) for data in node.outlets[COMMAND].messages)]


def _measure(node, msg) -> None:
    """A sensor_msgs/JointState into the controller node's joint_states callback."""
    from rclpy.serialization import serialize_message
    node._on_measurement(serialize_message(msg))


def _make(private_context, factory, **overrides):
    from rclpy.parameter import Parameter
    context, made = private_context
    kinds = {bool: Parameter.Type.BOOL, int: Parameter.Type.INTEGER, float: Parameter.Type.DOUBLE,
             str: Parameter.Type.STRING}
    parameters = [Parameter(name, kinds[type(value)], value) for name, value in
                  {"use_sim_time": False, "autostart": False, **overrides}.items()]
    node = factory(context=context, parameter_overrides=parameters)
    made.append(node)
    node.start()  # as run_node does: with autostart false it only logs that it waits
    return node


def _ok(result) -> bool:
    from rclpy.lifecycle import TransitionCallbackReturn
    return result == TransitionCallbackReturn.SUCCESS


def test_controller_transitions_build_arm_zero_and_release(private_context):
    from afsmc_common.health import Level
    from afsmc_controller.node import AfsmcControllerNode

    node = _make(private_context, AfsmcControllerNode)
    node.outlets[COMMAND] = commands = Published()
    node.outlets[CONTROLLER_STATE] = Published()
    assert node.lifecycle_state == "unconfigured" and node.controller is None
    node._on_reference(orbit_window(0, 2001))  # kept for configure (transient_local comes once)
    _measure(node, _joint_state(0, [JOINT], [0.1], [0.0]))
    assert commands.messages == [], "unconfigured: nothing answered"

    assert _ok(node.trigger_configure()) and node.lifecycle_state == "inactive"
    assert node.controller is not None and node.supervisor.reference.window_for(0) is not None
    node._on_measurement(b"\x00\x01\x00\x00" + bytes(40))
    assert commands.messages == [] and node.supervisor.measurement_rejections.total == 0, \
        "inactive: measurements are not even looked at"

    assert _ok(node.trigger_activate()) and node.lifecycle_state == "active"
    node._watchdog_timer.cancel()  # driven by hand below
    for k in (0, 0, 1, 2, 3):
        _measure(node, _joint_state(k * MS, [JOINT], [0.3], [0.0]))
    answered = _commands(node)
    assert [stamp for stamp, _ in answered] == [k * MS for k in range(4)]
    assert all(value != 0.0 for _, value in answered), "e = 0.3 rad: the law commands"
    assert node.health().level == Level.OK

    assert _ok(node.trigger_deactivate()) and node.lifecycle_state == "inactive"
    assert _commands(node)[-1] == (3 * MS, 0.0), "deactivate sends delta_l = 0, last stamp"
    sent = len(commands.messages)
    _measure(node, _joint_state(4 * MS, [JOINT], [0.3], [0.0]))
    assert len(commands.messages) == sent, "inactive: no answer"
    assert node.health().message.startswith("inactive")

    assert _ok(node.trigger_cleanup()) and node.controller is None
    assert node.lifecycle_state == "unconfigured"
    assert _ok(node.trigger_configure()) and _ok(node.trigger_activate()), "configurable again"
    node._watchdog_timer.cancel()
    assert node.controller.adaptive_vector == [0.0] * node.controller.partition.size, \
        "cleanup dropped what was learnt"
    _measure(node, _joint_state(10 * MS, [JOINT], [0.3], [0.0]))
    _measure(node, _joint_state(10 * MS, [JOINT], [0.3], [0.0]))
    assert _commands(node)[-1][0] == 10 * MS and _commands(node)[-1][1] != 0.0
    assert _ok(node.trigger_shutdown()) and node.lifecycle_state == "finalized"
    assert _commands(node)[-1] == (10 * MS, 0.0), "shutdown from active: delta_l = 0 first"
    assert node.controller is None


def test_a_refused_configure_leaves_the_controller_unconfigured_with_the_reason(private_context):
    from afsmc_common.health import Level
    from afsmc_controller.node import AfsmcControllerNode

    node = _make(private_context, AfsmcControllerNode, watchdog_timeout=0.01, control_period=0.006)
    assert not _ok(node.trigger_configure())
    assert node.lifecycle_state == "unconfigured" and node.controller is None
    assert "watchdog_timeout" in node.configure_error
    health = node.health()
    assert health.level == Level.ERROR and "watchdog_timeout" in health.message


def test_controller_diagnostics_report_the_watchdog_rejections_and_adaptation(private_context):
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message

    from afsmc_common.health import Level
    from afsmc_controller.node import AfsmcControllerNode

    node = _make(private_context, AfsmcControllerNode, watchdog_timeout=0.05)
    node.outlets[COMMAND] = Published()
    node.outlets[CONTROLLER_STATE] = Published()
    node._diagnostics_publisher = diagnostics = Published()
    assert _ok(node.trigger_configure()) and _ok(node.trigger_activate())
    node._watchdog_timer.cancel()
    node._on_reference(orbit_window(0, 2001))
    for k in (0, 0, 1, 2):
        _measure(node, _joint_state(k * MS, [JOINT], [0.3], [0.0]))
    _measure(node, _joint_state(3 * MS, [JOINT], [math.nan], [0.0]))
    _measure(node, _joint_state(3 * MS, ["motor"], [0.1], [0.0]))
    node.publish_diagnostics()
    status = deserialize_message(diagnostics.messages[-1], DiagnosticArray).status[0]
    values = {kv.key: kv.value for kv in status.values}
    assert status.name == "/pendulum/afsmc_controller" and status.level == bytes([Level.WARN])
    assert values["lifecycle_state"] == "active"
    assert values["rejected_nonfinite"] == "1" and values["rejected_joint"] == "1"
    assert values["rejected_measurements"] == "2" and values["stale"] == "0"
    p_hat = [float(values[f"P_hat_{r}"]) for r in range(node.controller.partition.size)]
    assert p_hat == pytest.approx(node.controller.adaptive_vector, rel=1e-5, abs=1e-12)
    assert float(values["P_hat_max_abs"]) == pytest.approx(max(abs(v) for v in p_hat), rel=1e-5)
    assert node.health().level == Level.OK, "no new rejections since the last status"

    assert node.supervisor.timebase.check(time.monotonic() + 0.04), "0.8 of the timeout later: stale"
    node.publish_diagnostics()
    status = deserialize_message(diagnostics.messages[-1], DiagnosticArray).status[0]
    assert status.level == bytes([Level.ERROR]) and status.message.startswith("stale")
    assert {kv.key: kv.value for kv in status.values}["stale"] == "1"


def test_plant_transitions_publish_step_and_stop(private_context):
    from afsmc_common.health import Level
    from pendulum_sim.node import PendulumSimNode

    node = _make(private_context, PendulumSimNode)
    assert node.stepper is None and node.lifecycle_state == "unconfigured"
    assert _ok(node.trigger_configure()) and node.stepper.states_published == 0, "inactive: silent"
    stepper = node.stepper
    assert _ok(node.trigger_activate()) and stepper.states_published == 1, "the first sample"
    assert node.health().message == "waiting for the first command"
    command = stepper.command_layout.encode(stepper.stamp_ns, (0.01,))
    node._on_command(command)
    assert stepper.started and node.plant.step_index == 1 and node.plant.delta_l == 0.01
    assert _ok(node.trigger_deactivate()) and not node.stepping
    node._on_command(stepper.command_layout.encode(stepper.stamp_ns, (0.02,)))
    assert node.plant.step_index == 1 and stepper.commands_received == 1, "inactive: ignored"
    health = node.health()
    assert health.level == Level.OK and health.values["steps"] == 1
    assert _ok(node.trigger_activate()) and node.stepping
    node._on_command(stepper.command_layout.encode(stepper.stamp_ns, (0.02,)))
    assert node.plant.step_index == 2, "active again: it steps on where it stopped"
    assert _ok(node.trigger_deactivate()) and _ok(node.trigger_cleanup()) and node.stepper is None


def test_reference_transitions_stream_and_stop(private_context):
    from upo_planner.reference_node import OrbitReferenceNode

    node = _make(private_context, OrbitReferenceNode)
    assert node.stream is None
    assert _ok(node.trigger_configure()) and node.stream.windows_published == 0
    assert _ok(node.trigger_activate()) and node.stream.windows_published == 1, \
        "the first window at once"
    assert _ok(node.trigger_deactivate()) and not node.streaming
    node._on_clock(b"")  # ignored while inactive (not even counted as malformed)
    assert node.stream.malformed_clock == 0
    assert node.health().values["windows_published"] == 1
    assert _ok(node.trigger_cleanup()) and node.stream is None


def test_launch_arguments_pick_the_nodes_and_their_overrides():
    from pendulum_sim.launch_settings import node_settings

    sim = node_settings("sim", "realtime", "false", "auto")
    assert sim["pendulum_sim"] == {"autostart": False, "mode": "realtime"}
    assert sim["afsmc_controller"]["use_sim_time"] is False, "the controller needs no /clock"
    assert sim["orbit_reference"]["use_sim_time"] is True
    assert node_settings("sim", "lockstep", "true", "true")["afsmc_controller"]["use_sim_time"] is True
    assert sim["orbit_reference"]["time_source"] == "clock"
    rig = node_settings("none", "lockstep", "true", "auto")
    assert "pendulum_sim" not in rig, "plant:=none starts no plant"
    assert rig["afsmc_controller"] == {"autostart": True, "use_sim_time": False,
                                       "joint_states_reliability": "best_effort"}
    assert sim["afsmc_controller"]["joint_states_reliability"] == "reliable"
    assert rig["orbit_reference"]["time_source"] == "joint_states", "no /clock on a rig"
    with pytest.raises(ValueError, match=r"plant:='real' must be one of sim, none"):
        node_settings("real", "lockstep", "true", "auto")
    with pytest.raises(ValueError, match="mode"):
        node_settings("sim", "fast", "true", "auto")


def test_launch_file_declares_its_arguments():
    pytest.importorskip("launch_ros.actions", reason="launch_ros is not installed here")
    import importlib.util

    from node_harness import ROOT
    spec = importlib.util.spec_from_file_location("afsmc_launch", ROOT / "launch" / "afsmc.launch.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    from launch.actions import DeclareLaunchArgument
    declared = {a.name: a for a in module.generate_launch_description().entities
                if isinstance(a, DeclareLaunchArgument)}
    assert {"plant", "mode", "autostart", "log_level"} <= set(declared)
    assert declared["plant"].choices == ["sim", "none"]


@pytest.mark.timeout(180)
def test_a_best_effort_driver_drives_a_controller_armed_through_its_lifecycle(ros_env, tmp_path):
    """A driver stand-in publishing with sensor-data QoS; the controller starts unconfigured and
    answers only once configured and active; deactivate ends its commands with delta_l = 0;
    /diagnostics shows it stale (ERROR) while the driver pauses."""
    from diagnostic_msgs.msg import DiagnosticArray
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState, GetState
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState

    from afsmc_common.runtime import STREAM_QOS, stamp_to_ns

    common = ["-p", "use_sim_time:=false"]
    with NodeProcess("afsmc_controller", ros_env, tmp_path,
                     common + ["-p", "autostart:=false"]) as controller, \
            NodeProcess("orbit_reference", ros_env, tmp_path,
                        common + ["-p", "time_source:=joint_states"]) as reference, \
            Probe(ros_env, "driver") as probe:
        node = probe.node
        driver = node.create_publisher(JointState, "/pendulum/joint_states", qos_profile_sensor_data)
        commands = probe.listen(JointState, "/pendulum/command", STREAM_QOS)
        diagnostics = probe.listen(DiagnosticArray, "/diagnostics", 10)
        get_state = node.create_client(GetState, "/pendulum/afsmc_controller/get_state")
        change_state = node.create_client(ChangeState, "/pendulum/afsmc_controller/change_state")
        probe.spin_until(lambda: get_state.service_is_ready() and change_state.service_is_ready(),
                         60.0, "the controller's lifecycle services")

        def call(client, request):
            future = client.call_async(request)
            probe.spin_until(future.done, 30.0, "a lifecycle service to answer")
            return future.result()

        def transition(transition_id: int) -> None:
            assert call(change_state, ChangeState.Request(
                transition=Transition(id=transition_id))).success

        assert call(get_state, GetState.Request()).current_state.label == "unconfigured"
        probe.spin_until(lambda: driver.get_subscription_count() >= 2, 60.0,
                         "controller and reference to match the best-effort driver")
        published: list[int] = []
        step = [0]

        def drive(seconds: float) -> None:  # one sample per 2 ms of wall time, 1 ms apart
            deadline = time.monotonic() + seconds
            while time.monotonic() < deadline:
                msg = JointState(name=[JOINT], position=[0.3 * math.sin(step[0] * 1e-3)],
                                 velocity=[0.0])
                msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(step[0] * MS, 10**9)
                driver.publish(msg)
                published.append(step[0] * MS)
                step[0] += 1
                probe.spin_for(0.002)

        drive(1.0)
        assert commands == [], "unconfigured: no command"
        transition(Transition.TRANSITION_CONFIGURE)
        drive(0.5)
        assert commands == [], "inactive: no command"
        transition(Transition.TRANSITION_ACTIVATE)
        before = len(published)
        drive(2.0)
        answered = [(stamp_to_ns(m.header.stamp), m.position[0]) for m in commands]
        sent = len(published) - before
        assert len(answered) >= sent // 2 > 10, f"{len(answered)} commands to {sent} samples"
        assert {stamp for stamp, _ in answered} <= set(published), "each answers a sample"
        assert all(list(m.name) == [ACTUATOR] for m in commands)
        assert any(value != 0.0 for _, value in answered)

        probe.spin_until(lambda: any(
            s.name == "/pendulum/afsmc_controller" and s.level == b"\x02"
            for d in diagnostics for s in d.status), 10.0, "an ERROR status while the driver pauses")
        stale = [s for d in diagnostics for s in d.status
                 if s.name == "/pendulum/afsmc_controller" and s.level == b"\x02"][-1]
        assert stale.message.startswith("stale")
        drive(1.0)
        count = len(commands)
        assert count > len(answered), "answering again"
        transition(Transition.TRANSITION_DEACTIVATE)
        probe.spin_for(0.5)
        assert commands[-1].position[0] == 0.0, "deactivate: delta_l = 0 last"
        count = len(commands)
        drive(0.5)
        assert len(commands) == count, "inactive: no more commands"
        transition(Transition.TRANSITION_CLEANUP)
        assert call(get_state, GetState.Request()).current_state.label == "unconfigured"
        assert controller.stop() == 0 and reference.stop() == 0


def test_recorder_diagnostics_count_messages_and_what_a_lone_publisher_lost():
    from types import SimpleNamespace

    from afsmc_common.health import Level
    from pendulum_bag.recorder import RecorderNode

    recorder = SimpleNamespace(lost={}, _last_sequence={}, _recorded={"/a": None, "/b": None},
                               received={"/a": 7, "/b": 3}, not_recorded=0, write_failure=None)
    for seq in (1, 2, 3, 6, 7):  # 4 and 5 never came
        RecorderNode._count_lost(recorder, "/a", seq, True)
    for seq in (10, 1, 12):  # two publishers: nothing can be told from their numbers
        RecorderNode._count_lost(recorder, "/b", seq, False)
    assert recorder.lost == {"/a": 2}
    health = RecorderNode.health(recorder)
    assert health.level == Level.WARN and "2 messages lost" in health.message
    assert health.values["messages"] == 10 and health.values["lost /a"] == 2
    recorder.write_failure, recorder.not_recorded = "disk full", 5
    health = RecorderNode.health(recorder)
    assert health.level == Level.ERROR and health.values["not_recorded"] == 5
