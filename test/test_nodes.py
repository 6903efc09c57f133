"""Node-level tests of the ROS graph: each node alone, driven and observed by an rclpy probe.

Each test starts its node(s) as separate processes in a ROS domain of its own (the `ros_env`
fixture) and checks the topic contract (afsmc_common/contract.py, docs/nodes.md) against the
offline core: the plant's states and the controller's commands are compared bit for bit with PendulumPlant and
AfsmcController fed the same inputs.
"""

from __future__ import annotations

import ast
import math
import os
import signal
import time
from pathlib import Path

import pytest
import yaml
from conftest import ROS

pytest.importorskip("rclpy")

from builtin_interfaces.msg import Duration  # noqa: E402
from node_harness import ROOT, NodeProcess, Probe  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402

from afsmc_common.parameters import flatten_params  # noqa: E402
from afsmc_common.runtime import CLOCK_QOS, REFERENCE_QOS, STREAM_QOS, descriptor, set_stamp, stamp_to_ns  # noqa: E402
from afsmc_common.stamps import time_from_nanoseconds  # noqa: E402
from afsmc_controller import node as controller_node  # noqa: E402
from afsmc_controller.law import AfsmcController  # noqa: E402
from pendulum_sim import node as plant_node  # noqa: E402
from pendulum_sim.model import Disturbance  # noqa: E402
from pendulum_sim.plant import PendulumPlant, PlantConfig  # noqa: E402
from upo_planner import reference_node  # noqa: E402
from upo_planner.reference import GenericOrbit  # noqa: E402

pytestmark = ROS

MS = 1_000_000  # ns
TABLES = {"pendulum_sim": plant_node.PARAMETERS, "afsmc_controller": controller_node.PARAMETERS,
          "orbit_reference": reference_node.PARAMETERS}
SIGNALS = ["phi_ref", "phi_dot_ref", "phi_ddot_ref", "error", "error_rate", "s", "p_hat", "gain",
           "u_hat", "u", "delta_l_raw", "delta_l", "f_hat", "rejected_measurements",
           "rejected_nonfinite", "rejected_joint", "rejected_layout", "rejected_backwards", "stale",
           "watchdog_trips", "output_enabled", "rejected_ahead", "rejected_foreign", "rejected_lone",
           "rejected_law", "rejected_windows", "rejected_window_malformed", "rejected_window_joint",
           "rejected_window_bounds", "rejected_window_foreign", "uncovered_measurements",
           "window_fallbacks"]


def _measurement(stamp_ns: int, phi: float, phi_dot: float, name: str = "pendulum") -> JointState:
    msg = JointState(name=[name], position=[phi], velocity=[phi_dot])
    set_stamp(msg.header.stamp, stamp_ns)
    return msg


def _command(stamp_ns: int, delta_l: float) -> JointState:
    msg = JointState(name=["string_actuator"], position=[delta_l])
    set_stamp(msg.header.stamp, stamp_ns)
    return msg


def _stamps(messages: list) -> list[int]:
    return [stamp_to_ns(m.header.stamp) for m in messages]


def _reasons(results) -> list[str]:
    return [r.reason for r in results if not r.successful]


# ---------------------------------------------------------------------------------------------
# no ROS processes


def test_config_files_hold_every_parameter_default():
    """config/<node>.yaml names exactly the parameters of the node's table, with its defaults."""
    for name, table in TABLES.items():
        document = yaml.safe_load((ROOT / "config" / f"{name}.yaml").read_text())
        assert list(document) == ["/**"], name
        values = flatten_params(document["/**"]["ros__parameters"])
        assert list(values) == [spec.name for spec in table], name
        for spec in table:
            value = values[spec.name]
            if spec.kind == "double_array":
                assert tuple(value) == spec.default and all(isinstance(v, float) for v in value)
            else:
                assert value == spec.default and type(value) is type(spec.default), spec.name


def test_params_files_and_node_page_are_derived_from_the_tables():
    """config/<node>.yaml and docs/nodes.md are what `python -m pendulum_experiment.node_docs` writes."""
    from pendulum_experiment.node_docs import expected_files
    for path, text in expected_files().items():
        assert path.read_text() == text, f"{path} is stale: run python -m pendulum_experiment.node_docs"


def test_parameter_descriptors_state_unit_and_range():
    for table in TABLES.values():
        for spec in table:
            described = descriptor(spec)
            assert described.name == spec.name and described.description
            if spec.unit:
                assert f"[{spec.unit}]" in described.description
            if spec.minimum is not None and spec.kind == "double":
                assert described.floating_point_range[0].from_value == spec.minimum
            if spec.minimum is not None and spec.kind == "int":
                assert described.integer_range[0].from_value == spec.minimum
    by_name = {spec.name: spec for spec in controller_node.PARAMETERS}
    assert by_name["surface_slope"].default == 10.0 and by_name["centres"].kind == "double_array"
    assert by_name["nominal.I"].read_only and not by_name["boundary_layer"].read_only


def test_ros2_run_finds_every_console_script(ros_env):
    """`ros2 run afsmc_pendulum <exe>` looks up <prefix>/lib/afsmc_pendulum/<exe> of the package
    found in the ament index; every console script of setup.py must be there, executable."""
    from ament_index_python.packages import get_package_prefix, get_package_share_directory
    os.environ["AMENT_PREFIX_PATH"] = ros_env["AMENT_PREFIX_PATH"]
    prefix = Path(get_package_prefix("afsmc_pendulum"))
    tree = ast.parse((ROOT / "setup.py").read_text())
    scripts = next(ast.literal_eval(node.value) for node in ast.walk(tree) if isinstance(node, ast.Assign)
                   and getattr(node.targets[0], "id", "") == "CONSOLE_SCRIPTS")
    names = [entry.split("=")[0].strip() for entry in scripts]
    assert {"pendulum_sim", "afsmc_controller", "orbit_reference"} <= set(names)
    for name in names:
        path = prefix / "lib" / "afsmc_pendulum" / name
        assert path.is_file() and os.access(path, os.X_OK), f"{path} is not an executable file"
    share = Path(get_package_share_directory("afsmc_pendulum"))
    assert (share / "launch" / "afsmc.launch.py").is_file()
    for name in TABLES:
        assert (share / "config" / f"{name}.yaml").is_file()


# ---------------------------------------------------------------------------------------------
# pendulum_sim


def test_plant_lockstep_contract(ros_env, tmp_path):
    """t0 is re-published until answered; each command stamped t_k steps the plant exactly as
    PendulumPlant does; other stamps are ignored; a missing command is held after the timeout."""
    timeout = 0.5
    ros_args = ["-p", "initial_state:=[0.3, -0.2]", "-p", f"lockstep_timeout:={timeout}",
                "-p", "disturbance.bias:=1.5", "-p", "model.zeta:=3.0e-5"]
    with NodeProcess("pendulum_sim", ros_env, tmp_path, ros_args) as sim, Probe(ros_env) as probe:
        states = probe.listen(JointState, "/pendulum/joint_states", STREAM_QOS)
        clocks = probe.listen(Clock, "/clock", CLOCK_QOS)
        commands = probe.node.create_publisher(JointState, "/pendulum/command", STREAM_QOS)
        probe.spin_until(lambda: len(states) >= 3 and clocks, 30.0, "t0 re-published")
        assert set(_stamps(states)) == {0}, "the plant must not step before the first command"
        assert {stamp_to_ns(c.clock) for c in clocks} == {0}
        first = states[0]
        assert list(first.name) == ["pendulum"]
        assert list(first.position) == [0.3] and list(first.velocity) == [-0.2]
        assert ("pendulum_sim", "/pendulum") in probe.node.get_node_names_and_namespaces()
        probe.wait_for_subscriber(commands)

        offline = PendulumPlant(PlantConfig(
            parameters=PlantConfig().parameters.with_values(zeta=3.0e-5),
            disturbance=Disturbance(bias=1.5), initial_state=(0.3, -0.2)))
        steps = 30
        for k in range(steps):
            stamp = k * MS
            probe.spin_until(lambda stamp=stamp: stamp in _stamps(states), 20.0, f"the state at t_{k}")
            state = states[_stamps(states).index(stamp)]
            _, phi, phi_dot = offline.state
            assert (state.position[0], state.velocity[0]) == (phi, phi_dot), f"step {k}"
            delta_l = 1e-3 * math.sin(0.3 * k)
            commands.publish(_command(stamp + 7 * MS, -0.05))  # another stamp: ignored
            if k % 10 == 5:  # another layout (two actuators): decoded through rclpy, by name
                other = JointState(name=["motor", "string_actuator"], position=[9.0, delta_l])
                set_stamp(other.header.stamp, stamp)
                commands.publish(other)
            else:
                commands.publish(_command(stamp, delta_l))
            offline.set_command(delta_l)
            offline.update()
        final = steps * MS
        probe.spin_until(lambda: final in _stamps(states), 20.0, "the last answered step")
        assert states[_stamps(states).index(final)].position[0] == offline.phi
        probe.spin_until(lambda: final in {stamp_to_ns(c.clock) for c in clocks}, 20.0, "/clock at t_n")
        assert {k * MS for k in range(steps + 1)} <= {stamp_to_ns(c.clock) for c in clocks}, \
            "/clock at every sample"

        # no answer: after lockstep_timeout the plant holds the last command and steps on
        start = time.monotonic()
        probe.spin_until(lambda: final + MS in _stamps(states), 20.0, "a step after the timeout")
        assert time.monotonic() - start >= 0.8 * timeout
        offline.update()
        held = states[_stamps(states).index(final + MS)]
        assert (held.position[0], held.velocity[0]) == (offline.phi, offline.phi_dot)
        assert sim.stop(signal.SIGINT) == 0
        counters = sim.last_event("exit")
        assert counters["lockstep_timeouts"] == 1 and counters["ignored_commands"] == steps
        assert counters["steps"] == steps + 1 and counters["commands_received"] >= 2 * steps
        assert sim.last_event("started")["t"] == 0.0


def test_plant_realtime_runs_on_the_wall_clock(ros_env, tmp_path):
    """Realtime: t0 until the first command, then one sample per control period of wall time
    with the latest command held; the latency summary at exit."""
    with NodeProcess("pendulum_sim", ros_env, tmp_path, ["-p", "mode:=realtime"]) as sim, \
            Probe(ros_env) as probe:
        states = probe.listen(JointState, "/pendulum/joint_states", STREAM_QOS)
        commands = probe.node.create_publisher(JointState, "/pendulum/command", STREAM_QOS)
        answering = []

        def answer(msg: JointState) -> None:
            if answering:
                commands.publish(_command(stamp_to_ns(msg.header.stamp), 1e-3))

        probe.node.create_subscription(JointState, "/pendulum/joint_states", answer, STREAM_QOS)
        probe.spin_until(lambda: len(states) >= 2, 30.0, "t0 re-published")
        probe.wait_for_subscriber(commands)
        probe.spin_for(0.3)
        assert set(_stamps(states)) == {0}, "no tick before the first command"
        answering.append(True)
        probe.spin_until(lambda: max(_stamps(states)) > 0, 20.0, "the first tick")
        start_wall, start_ns = time.monotonic(), max(_stamps(states))
        probe.spin_for(1.5)
        elapsed_ns = max(_stamps(states)) - start_ns
        wall = time.monotonic() - start_wall
        stamps = _stamps(states)
        assert all(stamp % MS == 0 for stamp in stamps)
        ticks = [stamp for stamp in stamps if stamp > 0]
        assert all(b > a for a, b in zip(ticks, ticks[1:])), "samples in order"
        # sim time follows the wall clock (loosely: the machine is shared, the timer may lag)
        assert 0.3 * wall * 1e9 <= elapsed_ns <= 1.1 * wall * 1e9 + 50 * MS
        assert sim.stop(signal.SIGINT) == 0
        counters = sim.last_event("exit")
        assert 0.0 < counters["latency_median"] <= counters["latency_p99"] < 1.0
        assert 0 <= counters["late_periods"] <= counters["steps"]
        assert "command latency median" in sim.output(), "the log line, from the same counters"


def test_plant_parameters_refused_with_reason_and_disturbance_live(ros_env, tmp_path):
    with NodeProcess("pendulum_sim", ros_env, tmp_path) as sim, Probe(ros_env) as probe:
        states = probe.listen(JointState, "/pendulum/joint_states", STREAM_QOS)
        commands = probe.node.create_publisher(JointState, "/pendulum/command", STREAM_QOS)
        name = "/pendulum/pendulum_sim"
        refused = {
            "model.a": Parameter("model.a", Parameter.Type.DOUBLE, 0.2),
            "control_period": Parameter("control_period", Parameter.Type.DOUBLE, -1.0e-3),
            "disturbance.bias": Parameter("disturbance.bias", Parameter.Type.DOUBLE, math.nan),
            "disturbance.frequency": Parameter("disturbance.frequency", Parameter.Type.DOUBLE, -1.0),
            "lockstep_timeout": Parameter("lockstep_timeout", Parameter.Type.DOUBLE, 0.0),
            "clock_period": Parameter("clock_period", Parameter.Type.DOUBLE, -0.01),
        }
        for key, parameter in refused.items():
            reasons = _reasons(probe.set_parameters(name, [parameter]))
            assert reasons and reasons[0], f"{key} = {parameter.value} must be refused with a reason"
            assert key in reasons[0] or "read-only" in reasons[0], reasons[0]
        assert probe.get_parameters(name, ["model.a", "disturbance.bias"]) == [0.16, 0.0]

        # a valid disturbance acts from the next step on
        ok = probe.set_parameters(name, [Parameter("disturbance.bias", Parameter.Type.DOUBLE, 4.0)])
        assert all(r.successful for r in ok)
        probe.spin_until(lambda: states, 20.0, "the t0 state")
        probe.wait_for_subscriber(commands)
        commands.publish(_command(0, 0.0))
        probe.spin_until(lambda: MS in _stamps(states), 20.0, "the first step")
        offline = PendulumPlant(PlantConfig(disturbance=Disturbance(bias=4.0)))
        offline.update()
        assert states[_stamps(states).index(MS)].velocity[0] == offline.phi_dot != 0.0
        assert sim.stop(signal.SIGTERM) == 0


# ---------------------------------------------------------------------------------------------
# afsmc_controller


def _window_message(start_ns: int, points: int, sample_ns: int = MS) -> JointTrajectory:
    """A reference window built with plain rclpy messages (not the node's CDR packer)."""
    orbit = GenericOrbit()
    msg = JointTrajectory(joint_names=["pendulum"])
    set_stamp(msg.header.stamp, start_ns)
    for j in range(points):
        phi, phi_dot, phi_ddot = orbit.sample(time_from_nanoseconds(start_ns + j * sample_ns))
        sec, nanosec = divmod(j * sample_ns, 1_000_000_000)
        msg.points.append(JointTrajectoryPoint(positions=[phi], velocities=[phi_dot],
                                               accelerations=[phi_ddot],
                                               time_from_start=Duration(sec=sec, nanosec=nanosec)))
    return msg


def test_controller_contract_and_live_parameters(ros_env, tmp_path):
    """One command per measurement, stamped with it, equal to AfsmcController fed the same
    reference sample; nothing before a window covers the stamp; stale, NaN and malformed
    measurements cause no adaptation step; invalid gains are refused with the AfsmcConfig
    reason, valid ones act in the next step."""
    # a watchdog that never trips at this test's pace (test_faults.py tests it)
    with NodeProcess("afsmc_controller", ros_env, tmp_path, ["-p", "watchdog_timeout:=30.0"]) as ctl, \
            Probe(ros_env) as probe:
        commands = probe.listen(JointState, "/pendulum/command", STREAM_QOS)
        signals = probe.listen(JointState, "/pendulum/controller_state", STREAM_QOS)
        measurements = probe.node.create_publisher(JointState, "/pendulum/joint_states", STREAM_QOS)
        reference = probe.node.create_publisher(JointTrajectory, "/pendulum/reference", REFERENCE_QOS)
        probe.wait_for_subscriber(measurements)
        probe.wait_for_subscriber(reference)
        probe.spin_until(lambda: probe.node.count_publishers("/pendulum/command") > 0, 20.0,
                         "the command publisher")
        ctl.wait_active()  # measurements before that are not looked at
        time.sleep(0.3)  # let the reverse (publisher -> probe) match settle

        def readers(topic: str) -> set[str]:
            return {e.node_name for e in probe.node.get_subscriptions_info_by_topic(topic)}

        # the graph lists an endpoint before the name of its node, which comes with the node's
        # discovery info (up to about a second later here): wait for the name, then look
        probe.spin_until(lambda: "afsmc_controller" in readers("/pendulum/joint_states"), 20.0,
                         "the controller's name on its joint_states subscription")
        # it answers each measurement at its stamp: no /clock wakes it (use_sim_time false)
        assert "afsmc_controller" not in readers("/clock"), "the controller subscribes no /clock"

        offline = AfsmcController()
        orbit = GenericOrbit()

        def expect(stamp_ns: int, phi: float, phi_dot: float) -> JointState:
            """Wait for the command and the signals stamped `stamp_ns`; check them offline."""
            probe.spin_until(lambda: stamp_ns in _stamps(commands) and stamp_ns in _stamps(signals),
                             20.0, f"the command stamped {stamp_ns} ns")
            assert _stamps(commands).count(stamp_ns) == 1 and _stamps(signals).count(stamp_ns) == 1
            command = commands[_stamps(commands).index(stamp_ns)]
            assert list(command.name) == ["string_actuator"]
            out = offline.step(time_from_nanoseconds(stamp_ns), phi, phi_dot,
                               *orbit.sample(time_from_nanoseconds(stamp_ns)))
            assert command.position[0] == out.delta_l
            state = signals[_stamps(signals).index(stamp_ns)]
            values = dict(zip(state.name, state.position))
            assert values["s"] == out.s and values["delta_l"] == out.delta_l
            assert values["delta_l_raw"] == getattr(out, "delta_l_raw", -out.u) == -out.u
            assert [values[f"P_hat_{r}"] for r in range(7)] == list(out.adaptive_vector)
            return state

        # no window yet: the measurement waits, nothing is published (sent twice, as a plant
        # re-sends its first sample until answered: a time base opens on two that agree)
        measurements.publish(_measurement(0, 0.1, 0.0))
        measurements.publish(_measurement(0, 0.1, 0.0))
        probe.spin_for(1.0)
        assert commands == [] and signals == []
        # a window covering t = 0: the waiting measurement is answered
        reference.publish(_window_message(0, 201))
        state = expect(0, 0.1, 0.0)
        assert list(state.name) == SIGNALS + [f"P_hat_{r}" for r in range(7)]
        phi_ref = dict(zip(state.name, state.position))["phi_ref"]
        assert phi_ref == orbit.sample(0.0).phi

        for k in range(1, 6):
            measurements.publish(_measurement(k * MS, 0.1 + 0.01 * k, 0.5))
            expect(k * MS, 0.1 + 0.01 * k, 0.5)
        # older stamp: rejected (backwards); same stamp: the same command again, no adaptation step
        measurements.publish(_measurement(3 * MS, 0.9, 0.9))
        measurements.publish(_measurement(5 * MS, 0.9, 0.9))
        probe.spin_until(lambda: len(commands) >= 7, 20.0, "the re-sent command")
        assert _stamps(commands) == [k * MS for k in range(6)] + [5 * MS]
        assert commands[6].position[0] == commands[5].position[0]
        assert len(signals) == 6, "no second adaptation step for one stamp"
        # NaN and malformed measurements: skipped and counted
        measurements.publish(_measurement(6 * MS, math.nan, 0.0))
        bad = JointState(name=["pendulum"], position=[], velocity=[0.2])  # no angle
        set_stamp(bad.header.stamp, 7 * MS)
        measurements.publish(bad)
        measurements.publish(_measurement(8 * MS, 0.2, 0.4))
        state = expect(8 * MS, 0.2, 0.4)
        counters = dict(zip(state.name, state.position))
        assert counters["rejected_measurements"] == 3.0  # the old stamp, the NaN, the empty array
        assert (counters["rejected_backwards"], counters["rejected_nonfinite"],
                counters["rejected_layout"], counters["rejected_joint"]) == (1.0, 1.0, 1.0, 0.0)
        assert (counters["stale"], counters["output_enabled"]) == (0.0, 1.0)

        # between two window samples: Hermite phi_d, linear derivatives
        stamp = 8 * MS + 400_000
        measurements.publish(_measurement(stamp, 0.2, 0.4))
        probe.spin_until(lambda: stamp in _stamps(signals), 20.0, "the off-grid command")
        values = dict(zip(signals[-1].name, signals[-1].position))
        exact = orbit.sample(time_from_nanoseconds(stamp))
        assert abs(values["phi_ref"] - exact.phi) < 1e-10
        assert abs(values["phi_dot_ref"] - exact.phi_dot) < 1e-4
        assert abs(values["phi_ddot_ref"] - exact.phi_ddot) < 1e-3
        offline.step(time_from_nanoseconds(stamp), 0.2, 0.4, values["phi_ref"], values["phi_dot_ref"],
                     values["phi_ddot_ref"])

        # parameters: invalid ones refused with the reason, valid ones in the next step
        name = "/pendulum/afsmc_controller"
        invalid = {
            "surface_slope": [Parameter("surface_slope", Parameter.Type.DOUBLE, 0.0)],
            "boundary_layer": [Parameter("boundary_layer", Parameter.Type.DOUBLE, -0.5)],
            "centres": [Parameter("centres", Parameter.Type.DOUBLE_ARRAY, [0.0, 1.0, 0.5])],
            "reaching_rate": [Parameter("reaching_rate", Parameter.Type.DOUBLE, math.nan)],
            "control_period": [Parameter("control_period", Parameter.Type.DOUBLE, -1.0e-3)],
        }
        for key, parameters in invalid.items():
            reasons = _reasons(probe.set_parameters(name, parameters))
            assert reasons and key in reasons[0], (key, reasons)
        assert probe.get_parameters(name, ["surface_slope"]) == [10.0]
        results = probe.set_parameters(name, [Parameter("surface_slope", Parameter.Type.DOUBLE, 25.0),
                                              Parameter("centres", Parameter.Type.DOUBLE_ARRAY,
                                                        [-2.0, -1.0, -0.5, 0.0, 0.5, 1.0, 2.5])])
        assert all(r.successful for r in results)
        offline.configure(offline.config.__class__(**{**offline.config.as_dict(), "surface_slope": 25.0,
                                                      "centres": (-2.0, -1.0, -0.5, 0.0, 0.5, 1.0, 2.5)}))
        measurements.publish(_measurement(9 * MS, 0.25, 0.3))
        expect(9 * MS, 0.25, 0.3)
        # another layout (two joints, the pendulum second): found by name
        two = JointState(name=["motor", "pendulum"], position=[5.0, 0.26], velocity=[5.0, 0.31])
        set_stamp(two.header.stamp, 10 * MS)
        measurements.publish(two)
        expect(10 * MS, 0.26, 0.31)
        # an angle-only measurement (no velocity): answered, with the observer's rate
        angle_only = JointState(name=["pendulum"], position=[0.27])
        set_stamp(angle_only.header.stamp, 11 * MS)
        measurements.publish(angle_only)
        probe.spin_until(lambda: 11 * MS in _stamps(commands), 20.0, "the angle-only answer")
        assert math.isfinite(commands[-1].position[0])
        assert ctl.stop(signal.SIGINT) == 0
        assert "Traceback" not in ctl.stderr()


# ---------------------------------------------------------------------------------------------
# orbit_reference


@pytest.mark.parametrize("publish_period", [0.1, 10.0])
def test_reference_windows_follow_the_sim_clock(ros_env, tmp_path, publish_period):
    """No window before /clock; at the first /clock (t = 0) a window from t_s = 0 with the
    offline samples exactly; past the middle of a window a new one from the clock rounded down
    (by the periodic timer, or by the middle check when publish_period > window / 2); a late
    subscriber gets the latest window (transient local)."""
    ros_args = ["-p", "window:=0.5", "-p", f"publish_period:={publish_period}"]
    with NodeProcess("orbit_reference", ros_env, tmp_path, ros_args) as ref, \
            Probe(ros_env) as probe:
        windows = probe.listen(JointTrajectory, "/pendulum/reference", REFERENCE_QOS)
        clock = probe.node.create_publisher(Clock, "/clock", CLOCK_QOS)
        probe.spin_until(lambda: clock.get_subscription_count() >= 2, 20.0, "the /clock subscriptions")
        ref.wait_active()
        probe.spin_until(lambda: probe.node.count_publishers("/pendulum/reference") > 0, 20.0,
                         "the reference publisher")
        probe.spin_for(0.5)
        assert windows == [], "no window before the clock is valid"
        orbit = GenericOrbit()

        def check(window: JointTrajectory, start_ns: int) -> None:
            assert stamp_to_ns(window.header.stamp) == start_ns
            assert list(window.joint_names) == ["pendulum"]
            assert len(window.points) == 501
            for j, point in enumerate(window.points):
                assert stamp_to_ns(point.time_from_start) == j * MS
                expected = orbit.sample(time_from_nanoseconds(start_ns + j * MS))
                assert (point.positions[0], point.velocities[0], point.accelerations[0]) == expected

        clock.publish(Clock())  # t = 0 is a valid sim time
        probe.spin_until(lambda: windows, 20.0, "the first window")
        check(windows[0], 0)
        now = Clock()
        set_stamp(now.clock, 260_400_000)  # past the middle (0.25 s) of the first window
        clock.publish(now)
        probe.spin_until(lambda: 260 * MS in _stamps(windows), 20.0, "the window from 0.260 s")
        check(windows[_stamps(windows).index(260 * MS)], 260 * MS)

        late: list = []
        probe.node.create_subscription(JointTrajectory, "/pendulum/reference", late.append, REFERENCE_QOS)
        probe.spin_until(lambda: late, 20.0, "the latched window")
        assert stamp_to_ns(late[0].header.stamp) == max(_stamps(windows))
        assert ref.stop(signal.SIGTERM) == 0


# ---------------------------------------------------------------------------------------------
# process behaviour


def _executable(ros_env: dict[str, str], name: str) -> str | None:
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix
    os.environ["AMENT_PREFIX_PATH"] = ros_env["AMENT_PREFIX_PATH"]
    try:
        path = Path(get_package_prefix("afsmc_pendulum")) / "lib" / "afsmc_pendulum" / name
    except PackageNotFoundError:
        return None
    return str(path) if path.is_file() else None


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signals_exit_cleanly(ros_env, tmp_path, signum):
    """The installed executables (what `ros2 run` starts), given their default params files,
    exit with status 0 and no traceback."""
    names = list(TABLES)
    with Probe(ros_env) as probe:
        processes = [NodeProcess(name, ros_env, tmp_path, executable=_executable(ros_env, name),
                                 ros_args=["--params-file", str(ROOT / "config" / f"{name}.yaml")])
                     for name in names]
        try:
            probe.spin_until(lambda: all((name, "/pendulum") in probe.node.get_node_names_and_namespaces()
                                         for name in names), 30.0, "the three nodes")
            probe.spin_for(0.5)
            for process in processes:
                process.process.send_signal(signum)
            for process in processes:
                assert process.stop(signum) == 0, process.output()
                assert "Traceback" not in process.stderr(), process.stderr()
        finally:
            for process in processes:
                process.kill()


def test_invalid_start_up_parameters_exit_with_reason(ros_env, tmp_path):
    with NodeProcess("afsmc_controller", ros_env, tmp_path,
                     ["-p", "boundary_layer:=-1.0"]) as ctl:
        assert ctl.process.wait(timeout=30.0) == 2
        assert "boundary_layer" in ctl.output() and "Traceback" not in ctl.stderr()
    with NodeProcess("pendulum_sim", ros_env, tmp_path, ["-p", "mode:=fast"]) as sim:
        assert sim.process.wait(timeout=30.0) == 2
        assert "mode" in sim.output()


@pytest.mark.parametrize("name, ros_args, words", [
    ("afsmc_controller", ["-p", "centres:=[]"], "parameter centres takes a double_array, got an empty value"),
    ("orbit_reference", ["-p", "window:=[]"], "parameter window takes a double, got an empty value"),
    ("pendulum_sim", ["-p", "t0:=1e12"], "t0 must be at most 2147483647.999999999 s"),
    ("pendulum_sim", ["-p", "use_sim_time:=notabool"], "'use_sim_time' to 'notabool' of type 'STRING', "
                                                       "expecting type 'BOOL'"),
    ("afsmc_controller", ["-p", "use_sim_time:=notabool"], "use_sim_time"),
    ("orbit_reference", ["--params-file", "{tmp}/missing.yaml"], "missing.yaml does not exist"),
    ("afsmc_controller", ["--params-file", "{tmp}/malformed.yaml"], "malformed.yaml is not YAML"),
    ("pendulum_sim", ["--params-file", "{tmp}/other_node.yaml"],
     "no entry for /pendulum/pendulum_sim in params file(s)"),
    ("afsmc_controller", ["-p", "centres:=[-2,-1.0,0.0,1.0]"], "mixes integers and doubles"),
    ("orbit_reference", ["-p", "amplitude:=1e308"],
     "amplitude = 1e+308 rad is outside its range [-20.0, 20.0]"),
    ("pendulum_sim", ["-p", "substeps:=ten"], "parameter substeps takes an int, got 'ten' (a string)"),
])
def test_a_bad_command_line_ends_the_node_with_one_line_and_status_2(ros_env, tmp_path, name, ros_args,
                                                                    words):
    """Each start-up mistake is one line on stderr naming it and exit status 2, before the node
    publishes anything (no traceback)."""
    (tmp_path / "malformed.yaml").write_text("/**:\n  ros__parameters: [1\n")
    (tmp_path / "other_node.yaml").write_text("/pendulum/other_node:\n  ros__parameters:\n    t0: 3.0\n")
    ros_args = [arg.format(tmp=tmp_path) for arg in ros_args]
    with NodeProcess(name, ros_env, tmp_path, ros_args) as node, Probe(ros_env) as probe:
        heard = probe.listen(JointState, "/pendulum/joint_states", STREAM_QOS)
        assert node.process.wait(timeout=30.0) == 2
        lines = [line for line in node.stderr().splitlines() if line.strip()]
        assert len(lines) == 1 and words in lines[0], lines
        assert "Traceback" not in node.output()
        assert heard == []


def test_namespace_remap_and_params_file(ros_env, tmp_path):
    """-r __ns:= moves the node and its relative topics; --params-file sets parameters."""
    params = tmp_path / "ctl.yaml"
    params.write_text("/**:\n  ros__parameters:\n    surface_slope: 12.5\n    use_sim_time: false\n")
    with NodeProcess("afsmc_controller", ros_env, tmp_path,
                     ["-r", "__ns:=/rig", "--params-file", str(params)]), Probe(ros_env) as probe:
        probe.spin_until(lambda: ("afsmc_controller", "/rig") in probe.node.get_node_names_and_namespaces(),
                         30.0, "the controller in /rig")
        values = probe.get_parameters("/rig/afsmc_controller", ["surface_slope", "use_sim_time"])
        assert values == [12.5, False]
        probe.spin_until(lambda: probe.node.count_publishers("/rig/command") == 1, 20.0, "/rig/command")


def test_launch_file_describes_the_three_nodes():
    """Only where launch_ros is installed (a ROS install; not the pip wheels)."""
    pytest.importorskip("launch_ros")
    import importlib.util
    spec = importlib.util.spec_from_file_location("afsmc_launch", ROOT / "launch" / "afsmc.launch.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    arguments = {entity.name for entity in description.entities if hasattr(entity, "default_value")}
    assert {"namespace", "use_sim_time", "params_file"} <= arguments
    assert set(module.NODES) == set(TABLES)


def test_reference_switches_live_and_continuously(ros_env, tmp_path):
    """Setting the reference parameters while the node runs switches generic -> P1a -> P2a:
    each new window carries the blend from the switch time on, phi_d and phi_dot_d continuous;
    after the transition the window is the new orbit's exactly; a bad orbit is refused."""
    from upo_planner.reference import reference_from_spec

    ros_args = ["-p", "window:=0.5", "-p", "publish_period:=0.1", "-p", "transition:=0.2"]
    with NodeProcess("orbit_reference", ros_env, tmp_path, ros_args) as ref, \
            Probe(ros_env) as probe:
        windows = probe.listen(JointTrajectory, "/pendulum/reference", REFERENCE_QOS)
        clock = probe.node.create_publisher(Clock, "/clock", CLOCK_QOS)
        probe.spin_until(lambda: clock.get_subscription_count() >= 2, 20.0, "the /clock subscriptions")
        ref.wait_active()

        def tick(t_ns: int) -> None:
            now = Clock()
            set_stamp(now.clock, t_ns)
            clock.publish(now)
            probe.spin_for(0.3)

        tick(0)
        probe.spin_until(lambda: windows, 20.0, "the first window")
        old = windows[-1]
        tick(120 * MS)  # the node's time is now 0.120 s
        for orbit, expected_at in (("P1a", 120 * MS), ("P2a", 120 * MS)):
            count = len(windows)
            results = probe.set_parameters("/pendulum/orbit_reference",
                                           [Parameter("reference_type", value="upo"),
                                            Parameter("orbit", value=orbit)])
            assert all(r.successful for r in results), [r.reason for r in results]
            probe.spin_until(lambda c=count: len(windows) > c, 20.0, f"the window of {orbit}")
            new = windows[-1]
            assert stamp_to_ns(new.header.stamp) == expected_at
            # continuous at the switch: the new window starts where the old stream was
            previous = old.points[expected_at // MS - stamp_to_ns(old.header.stamp) // MS]
            first = new.points[0]
            assert first.positions[0] == pytest.approx(previous.positions[0], abs=1e-9)
            assert first.velocities[0] == pytest.approx(previous.velocities[0], abs=1e-9)
            steps = [abs(b.positions[0] - a.positions[0]) for a, b in zip(new.points, new.points[1:])]
            assert max(steps) < 0.05  # no jump anywhere in the blend (samples 1 ms apart)
            # after the 0.2 s transition: the orbit itself
            target = reference_from_spec({"type": "upo", "catalog": "upo_catalog", "orbit": orbit})
            late = new.points[300]
            sample = target.sample(time_from_nanoseconds(expected_at + 300 * MS))
            assert (late.positions[0], late.velocities[0]) == (sample.phi, sample.phi_dot)
            old = new
        results = probe.set_parameters("/pendulum/orbit_reference", [Parameter("orbit", value="nope")])
        assert not results[0].successful and "nope" in results[0].reason
        assert ref.stop(signal.SIGTERM) == 0


def _clock_counts(log: str) -> dict[str, int]:
    """The /clock counts of the reference node's last log line ("/clock: 5 taken, 0 restarts, ...")."""
    import re
    line = [text for text in log.splitlines() if "/clock:" in text][-1]
    return {kind: int(count) for count, kind in re.findall(r"(\d+) (taken|restarts|backwards|late|"
                                                          r"out of range|malformed)", line)}


def test_reference_never_goes_back_on_a_foreign_clock(ros_env, tmp_path):
    """A forward /clock (5 ms steps) with a foreign /clock of t = 0 at about 10 Hz interleaved:
    every window the node publishes starts at or after the one before, it follows the forward
    clock to its end, and it counts each foreign message as backwards (no restart: the forward
    stream never paused; clock_restart_after is raised from 2 s to 10 s so that a stall of this
    busy machine cannot pass for one). A /clock before t = 0 is dropped too."""
    ros_args = ["-p", "window:=0.5", "-p", "publish_period:=0.1", "-p", "clock_restart_after:=10.0"]
    with NodeProcess("orbit_reference", ros_env, tmp_path, ros_args) as ref, \
            Probe(ros_env) as probe:
        windows = probe.listen(JointTrajectory, "/pendulum/reference", REFERENCE_QOS)
        plant_clock = probe.node.create_publisher(Clock, "/clock", CLOCK_QOS)
        foreign_clock = probe.node.create_publisher(Clock, "/clock", CLOCK_QOS)
        probe.spin_until(lambda: plant_clock.get_subscription_count() >= 2
                         and foreign_clock.get_subscription_count() >= 2, 20.0, "the /clock subscriptions")
        ref.wait_active()
        foreign = 0
        last_ns = 0
        for k in range(400):  # about 2 s of wall time
            now = Clock()
            last_ns = k * 5 * MS
            set_stamp(now.clock, last_ns)
            plant_clock.publish(now)
            if k >= 10 and k % 20 == 0:
                foreign_clock.publish(Clock())  # t = 0
                foreign += 1
            if k == 200:
                late = Clock()
                late.clock.sec = -5  # before the epoch: no window can start there
                foreign_clock.publish(late)
            probe.spin_for(0.005)
        last_start = last_ns - last_ns % MS
        probe.spin_until(lambda: windows and max(_stamps(windows)) >= last_start - 250 * MS, 20.0,
                         "the windows of the forward clock's end")
        probe.spin_for(0.5)
        assert ref.process.poll() is None
        assert ref.stop(signal.SIGTERM) == 0
        log, errors = ref.output(), ref.stderr()
    stamps = _stamps(windows)
    assert stamps == sorted(stamps), "a window went back"
    assert stamps.count(0) == 1  # only the first window starts at t = 0
    counts = _clock_counts(log)
    print(f"{len(stamps)} windows from 0 to {stamps[-1] / 1e9} s; /clock counts {counts}")
    # every forward message taken; every foreign one refused as backwards, but the first may
    # come before the forward t = 5 ms (two writers' messages keep no order between them: seen
    # once in a full-suite run), and a t = 0 no later than the newest time is taken, rightly
    overtaken = counts["taken"] - 400
    assert overtaken in (0, 1) and counts["restarts"] == 0 and counts["out of range"] == 1
    assert counts["backwards"] + counts["late"] + overtaken == foreign and counts["late"] <= 1
    assert "Traceback" not in errors


def test_a_clock_before_zero_ends_no_node_on_sim_time(ros_env, tmp_path):
    """rclpy's own /clock subscription raises on a negative time; the nodes on sim time log it in
    one line and go on (before, one such message on the domain ended controller and reference).
    The controller runs on sim time only when told (it needs no /clock by default)."""
    with NodeProcess("afsmc_controller", ros_env, tmp_path, ["-p", "use_sim_time:=true"]) as ctl, \
            NodeProcess("orbit_reference", ros_env, tmp_path) as ref, Probe(ros_env) as probe:
        clock = probe.node.create_publisher(Clock, "/clock", CLOCK_QOS)
        probe.spin_until(lambda: clock.get_subscription_count() >= 3, 30.0, "the /clock subscriptions")
        ctl.wait_active()
        ref.wait_active()
        negative = Clock()
        negative.clock.sec = -1
        raised = "a callback raised ValueError: Seconds value must not be negative"
        deadline = time.monotonic() + 20.0  # until each node took one (a reader matched late)
        while time.monotonic() < deadline and not all(raised in n.stderr() for n in (ctl, ref)):
            clock.publish(negative)
            probe.spin_for(0.2)
        probe.spin_for(1.0)
        for node in (ctl, ref):
            assert node.process.poll() is None, node.stderr()
            assert raised in node.stderr()
            assert node.stop(signal.SIGTERM) == 0
            assert "Traceback" not in node.stderr()


def test_reference_parameters_are_bounded_and_a_failing_window_goes_back(ros_env, tmp_path):
    """amplitude = 1e308 is refused with its range, a reference beyond the bounds (f = 20 Hz:
    phi_ddot_d 3.6e4 rad/s^2) with the bound, and the node streams on; a schedule whose 22nd
    entry (beyond the ones checked at once) leaves the bounds is taken, and when the clock
    reaches that entry the node goes back to the reference and parameters before the switch:
    the window from there is the generic orbit's, exactly."""
    entries = [{"at": 0.0, "reference": {"type": "generic_orbit"}}]
    entries += [{"at": float(k), "reference": {"type": "generic_orbit", "amplitude": 2.0 + 0.01 * k}}
                for k in range(1, 22)]
    entries.append({"at": 30.0, "reference": {"type": "generic_orbit", "amplitude": 20.0, "frequency": 20.0}})
    schedule = yaml.safe_dump({"transition": 0.5, "schedule": entries})
    with NodeProcess("orbit_reference", ros_env, tmp_path,
                     ["-p", "window:=0.5", "-p", "publish_period:=0.1"]) as ref, Probe(ros_env) as probe:
        windows = probe.listen(JointTrajectory, "/pendulum/reference", REFERENCE_QOS)
        clock = probe.node.create_publisher(Clock, "/clock", CLOCK_QOS)
        probe.spin_until(lambda: clock.get_subscription_count() >= 2, 20.0, "the /clock subscriptions")
        ref.wait_active()

        def tick(t_ns: int) -> None:
            now = Clock()
            set_stamp(now.clock, t_ns)
            clock.publish(now)
            probe.spin_for(0.3)

        tick(0)
        probe.spin_until(lambda: windows, 20.0, "the first window")
        node = "/pendulum/orbit_reference"
        results = probe.set_parameters(node, [Parameter("amplitude", value=1e308)])
        assert not results[0].successful and "out of range" in results[0].reason, results[0].reason
        results = probe.set_parameters(node, [Parameter("frequency", value=20.0)])
        assert not results[0].successful and "phi_ddot_d" in results[0].reason, results[0].reason
        assert probe.get_parameters(node, ["amplitude", "frequency"]) == [2.3, 1.0]
        from rcl_interfaces.srv import SetParametersAtomically
        client = probe.node.create_client(SetParametersAtomically, f"{node}/set_parameters_atomically")
        probe.spin_until(client.service_is_ready, 20.0, "set_parameters_atomically")
        future = client.call_async(SetParametersAtomically.Request(parameters=[
            Parameter("reference_type", value="switching").to_parameter_msg(),
            Parameter("options", value=schedule).to_parameter_msg()]))
        probe.spin_until(future.done, 20.0, "set_parameters_atomically to answer")
        assert future.result().result.successful, future.result().result.reason
        count = len(windows)
        tick(30_000 * MS)
        probe.spin_until(lambda: 30_000 * MS in _stamps(windows[count:]), 20.0, "the window from 30 s")
        window = windows[count:][_stamps(windows[count:]).index(30_000 * MS)]
        orbit = GenericOrbit()
        for j, point in enumerate(window.points):
            assert (point.positions[0], point.velocities[0], point.accelerations[0]) == \
                orbit.sample(time_from_nanoseconds(30_000 * MS + j * MS))
        assert probe.get_parameters(node, ["reference_type", "options"]) == ["generic_orbit", ""]
        assert ref.process.poll() is None
        assert ref.stop(signal.SIGTERM) == 0
        errors = ref.stderr()
    assert "left the bounds" in errors and "Traceback" not in errors


def test_offline_bag_offers_the_nodes_qos():
    """simulate's bag states the QoS the nodes offer (so a replay of it behaves like the graph)."""
    from afsmc_common.runtime import CLOCK_QOS, REFERENCE_QOS, STREAM_QOS
    from pendulum_experiment import offline_bag as offline

    for ours, nodes in ((offline.STREAM_QOS, STREAM_QOS), (offline.CLOCK_QOS, CLOCK_QOS),
                        (offline.REFERENCE_QOS, REFERENCE_QOS)):
        assert ours.depth == nodes.depth
        assert ours.reliability == nodes.reliability.name.lower()
        assert ours.durability == nodes.durability.name.lower()
