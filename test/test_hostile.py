"""Hostile and foreign messages on a running graph (test/hostile.py sends them): no node dies,
the controller's counters on controller_state show each rejected message by kind, no command
answers a measurement with a reference that does not cover it, and where the foreign messages
carried nothing the loop should take a lockstep loop still equals `simulate` bit for bit.

The first test runs the controller alone, the harness being its plant and its reference
publisher as well as the hostile ones: every step is checked against the law fed the right
reference. The others run plant, controller and reference as processes in lockstep (no
bringup, no recorder: what the controller answered at the plant's stamps is compared with
`simulate`), with one class of hostile messages at a time.
"""

from __future__ import annotations

import math
import signal
from contextlib import ExitStack
from pathlib import Path

import pytest
from conftest import ROS
from hostile import (
    EMPTY,
    MS,
    Hostile,
    Schedule,
    clock_message,
    huge_window,
    nan_window,
    sample,
    truncations,
    window,
)
from node_harness import NodeProcess

pytestmark = ROS

JOINT, ACTUATOR = "pendulum", "string_actuator"


def _keep_all():
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def _stamp(data: bytes) -> int:
    from afsmc_common.codec import header_stamp_ns
    return header_stamp_ns(data)


def _signals(data: bytes) -> dict[str, float]:
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    msg = deserialize_message(data, JointState)
    return dict(zip(msg.name, msg.position))


def _command(data: bytes) -> float:
    from afsmc_common.codec import JointStateLayout
    decoded = JointStateLayout([ACTUATOR], positions=1).decode(data)
    assert decoded is not None, "a command in the controller's layout"
    return decoded[1][0]


def _answers(commands: list[bytes]) -> dict[int, float]:
    """The first command of each stamp: the answer (stale zeros repeat the last answered stamp)."""
    answers: dict[int, float] = {}
    for data in commands:
        answers.setdefault(_stamp(data), _command(data))
    return answers


# ---------------------------------------------------------------------------------------------
# the controller alone: the harness is its plant and its reference, and hostile besides


def test_the_controller_answers_every_sample_against_a_covering_reference_whatever_else_comes(
        ros_env, tmp_path):
    from sensor_msgs.msg import JointState

    from afsmc_controller.law import AfsmcController
    from upo_planner.reference import GenericOrbit

    args = ["-p", "watchdog_timeout:=1.0", "-p", "use_sim_time:=false"]
    with Hostile(ros_env) as hostile, ExitStack() as stack:
        commands = hostile.listen(JointState, "/pendulum/command", _keep_all(), raw=True)
        states = hostile.listen(JointState, "/pendulum/controller_state", _keep_all(), raw=True)
        plant, reference = hostile.publisher("joint_states"), hostile.publisher("reference")
        stray, stray_reference = hostile.publisher("joint_states"), hostile.publisher("reference")
        # a plant that has been running: its publication numbers are far above a newcomer's
        # (sent before the controller exists, on a volatile topic: nobody hears them)
        for _ in range(1000):
            hostile.raw(plant, b"")
        controller = stack.enter_context(NodeProcess("afsmc_controller", ros_env, tmp_path, args))
        for publisher in (plant, reference, stray, stray_reference):
            hostile.wait_for_subscribers(publisher)
        hostile.spin_until(lambda: hostile.node.count_publishers("/pendulum/controller_state") > 0,
                           30.0, "the controller's publishers")
        hostile.spin_for(0.5)  # the reverse matches settle

        offline, orbit = AfsmcController(), GenericOrbit()
        answered: list[int] = []

        def step(stamp_ns: int, phi: float, wait: bool = True) -> None:
            """The plant's sample; answered, its command is the law's against the true orbit."""
            hostile.raw(plant, sample(stamp_ns, phi, 0.5))
            if not wait:
                return
            hostile.spin_until(lambda: any(_stamp(d) == stamp_ns for d in states[-5:]), 20.0,
                               f"the answer to t = {stamp_ns / 1e9} s")
            out = offline.step(stamp_ns / 1e9, phi, 0.5, *orbit.sample(stamp_ns / 1e9))
            assert _answers(commands)[stamp_ns] == out.delta_l, stamp_ns
            assert _signals(states[-1])["phi_ref"] == orbit.sample(stamp_ns / 1e9).phi
            answered.append(stamp_ns)

        def send_window(publisher, data: bytes) -> None:
            hostile.raw(publisher, data)
            hostile.spin_for(0.25)  # the depth-1 subscription: one window at a time

        # before any reference and any time base: a lone stray sample; broken windows
        hostile.raw(stray, sample(9000 * MS))
        for data in truncations(window(0, points=11)):
            send_window(stray_reference, data)
        send_window(stray_reference, huge_window(0))
        send_window(stray_reference, nan_window(0))
        send_window(stray_reference, window(0, points=51, joint="elbow"))
        send_window(stray_reference, window(5000 * MS, points=51))  # valid, covers nothing used
        # the reference: [0, 50] ms; the plant's first sample, re-sent (a time base)
        send_window(reference, window(0, points=51))
        step(0, 0.1, wait=False)
        step(0, 0.1)
        assert not any(_stamp(d) == 9000 * MS for d in commands)
        step(1 * MS, 0.11)
        for data in truncations(sample(2 * MS)):  # raw junk on joint_states
            hostile.raw(stray, data)
        step(2 * MS, 0.12)
        for stamp in (2002 * MS, 0, 3 * MS):  # another publisher: ahead, behind, even the next
            hostile.raw(stray, sample(stamp, 2.0))
        step(3 * MS, 0.13)
        hostile.raw(plant, sample(2004 * MS, 2.0))  # the plant's own number, 2 s ahead: held
        step(4 * MS, 0.14)
        hostile.raw(plant, sample(1 * MS, 2.0))  # and behind
        step(5 * MS, 0.15)
        for _ in range(2):  # a second reference stream: another orbit, covering now
            send_window(stray_reference, window(0, points=51, amplitude=1.0))
        step(6 * MS, 0.16)
        send_window(reference, window(30 * MS, points=21))  # the newest covers 7 ms no more
        step(7 * MS, 0.17)
        send_window(reference, huge_window(0))
        send_window(reference, nan_window(0))
        for k in range(8, 51):
            step(k * MS, 0.1 + 0.01 * k)
        # past every window: nothing is answered, the watchdog commands delta_l = 0
        sent = len(commands)
        step(51 * MS, 0.61, wait=False)
        hostile.spin_until(lambda: any(_signals(d)["stale"] == 1.0 for d in states[-3:]), 20.0,
                           "the watchdog's zeros")
        zeros = commands[sent:]
        assert zeros and all(_stamp(d) == 50 * MS and _command(d) == 0.0 for d in zeros)
        send_window(reference, window(50 * MS, points=51))  # the waiting sample is answered
        hostile.spin_until(lambda: 51 * MS in _answers(commands), 20.0, "the waiting sample")
        out = offline.step(0.051, 0.61, 0.5, *orbit.sample(0.051))
        assert _answers(commands)[51 * MS] == out.delta_l
        step(52 * MS, 0.62)
        for kind in ("joint_states", "reference"):  # empty messages: delivered to no one
            hostile.raw(hostile.publisher(kind), EMPTY)
        step(53 * MS, 0.63)
        final = _signals(states[-1])
        print({name: value for name, value in final.items() if not name.startswith("P_hat")})
        assert final["stale"] == 0.0 and final["watchdog_trips"] == 1.0
        expected = {"rejected_lone": 1, "rejected_layout": 6, "rejected_foreign": 3,
                    "rejected_ahead": 1, "rejected_backwards": 1, "rejected_nonfinite": 0,
                    "rejected_joint": 0, "rejected_law": 0,
                    "rejected_window_malformed": 6, "rejected_window_joint": 1,
                    "rejected_window_bounds": 4, "rejected_window_foreign": 2}
        assert {name: final[name] for name in expected} == expected
        assert final["rejected_measurements"] == 12 and final["rejected_windows"] == 13
        assert final["uncovered_measurements"] == 1 and final["window_fallbacks"] >= 1
        # only the plant's samples were answered, each once, with the law's command
        assert set(_answers(commands)) == {*answered, 51 * MS}
        assert controller.stop(signal.SIGINT) == 0
        summary = controller.output()
        assert "12 measurements rejected (layout 6, backwards 1, ahead 1, foreign 3, lone 1)" in summary
        assert ("13 reference windows rejected (window_malformed 6, window_joint 1, "
                "window_bounds 4, window_foreign 2)") in summary
        assert "Traceback" not in summary


# ---------------------------------------------------------------------------------------------
# the lockstep graph under one class of hostile messages at a time

DURATION = 2.0  # simulated seconds of each run


def _params_files(tmp_path: Path) -> dict[str, Path]:
    from pendulum_experiment.bringup import RunOptions, node_parameters, write_params_file
    from pendulum_experiment.scenario import load_scenario
    options = RunOptions(mode="lockstep", real_time_factor=1.0, bag=False, record=False)
    params = node_parameters(load_scenario("generic_orbit"), DURATION, options)
    files = {name: write_params_file(tmp_path / f"{name}.params.yaml", name, "/pendulum", values)
             for name, values in params.items()}
    # a second reference is its own node: a params file keyed by its own name (a node refuses
    # a file that names no entry for it)
    files["orbit_reference_2"] = write_params_file(tmp_path / "orbit_reference_2.params.yaml",
                                                   "orbit_reference_2", "/pendulum",
                                                   params["orbit_reference"])
    return files


def _classes(hostile: Hostile, start_node, refusals: list) -> dict[str, tuple]:
    """Hostile class -> (what starts with the graph, what starts once its loop runs (with a
    schedule of messages), the counters that must rise). Live parameter changes append
    (node, name, value, accepted, reason) to `refusals`."""
    def foreign_clock(schedule: Schedule) -> None:
        clock = hostile.publisher("clock")
        schedule.every("clock t = 0", 0.1, lambda: hostile.raw(clock, clock_message(0)))

    def second_reference_before() -> None:
        # another orbit_reference with other parameters, started with the graph, that sends
        # its first window (and every later one, covering the graph's time) once a second
        # subscription meets it: the harness's, made once the loop runs
        start_node("orbit_reference", ["-r", "__node:=orbit_reference_2", "-p", "amplitude:=1.0",
                                       "-p", "wait_for_subscribers:=2"])

    def second_reference(schedule: Schedule) -> None:
        from trajectory_msgs.msg import JointTrajectory

        from afsmc_common.runtime import REFERENCE_QOS
        hostile.listen(JointTrajectory, "/pendulum/reference", REFERENCE_QOS, raw=True)

    def stray_joint_states(schedule: Schedule) -> None:
        stray = hostile.publisher("joint_states")

        def ahead_and_behind() -> bool:
            now = hostile.clock_ns
            if now is None:
                return False
            hostile.raw(stray, sample(now + 400 * MS, 2.0))
            hostile.raw(stray, sample(max(now - 300 * MS, 0), -2.0))
            return True
        schedule.every("stray samples", 0.05, ahead_and_behind)

    def raw_bytes(schedule: Schedule) -> None:
        cuts = truncations(sample(0)) + truncations(window(0, points=11))
        targets = [(hostile.publisher("joint_states"), cuts), (hostile.publisher("reference"), cuts),
                   (hostile.publisher("clock"), truncations(clock_message(10**9)))]

        def junk() -> None:
            for publisher, messages in targets:
                for data in messages:
                    assert hostile.raw(publisher, data)
        schedule.every("raw junk", 0.05, junk)

    def bad_windows(schedule: Schedule) -> None:
        stray = hostile.publisher("reference")
        kinds = [nan_window, huge_window, lambda t: window(t, points=101, joint="elbow"),
                 lambda t: window(0, points=101)]
        turn = [0]

        def one() -> bool:
            now = hostile.clock_ns
            if now is None:
                return False
            hostile.raw(stray, kinds[turn[0] % len(kinds)](now // MS * MS))
            turn[0] += 1
            return True
        schedule.every("bad windows", 0.05, one)

    def parameter_extremes(schedule: Schedule) -> None:
        # a careless user's live changes of every node, each of which must be refused with a
        # reason: then the loop takes nothing of them and still equals simulate
        from rclpy.parameter import Parameter
        from rclpy.parameter_client import AsyncParameterClient
        extremes = {
            "afsmc_controller": [("surface_slope", 1e300), ("reaching_rate", math.inf),
                                 ("adaptation_rate", math.nan), ("boundary_layer", -1.0),
                                 ("output_limit", 0.0), ("control_period", 1e6),
                                 ("centres", [1e300, 1e301]), ("centres", [2.0, 1.0])],
            "orbit_reference": [("amplitude", 1e308), ("frequency", 1e12)],
            "pendulum_sim": [("disturbance.amplitude", 1e308), ("disturbance.frequency", 1e300),
                             ("lockstep_timeout", 1e300), ("real_time_factor", -1.0)],
        }
        for node_name, changes in extremes.items():
            client = AsyncParameterClient(hostile.node, f"/pendulum/{node_name}")
            hostile.spin_until(client.services_are_ready, 30.0,
                               f"{node_name}'s parameter services")
            for name, value in changes:
                future = client.set_parameters([Parameter(name, value=value)])
                hostile.spin_until(future.done, 30.0, f"{node_name} answering {name}")
                result = future.result().results[0]
                refusals.append((node_name, name, value, result.successful, result.reason))

    def nothing() -> None:
        pass
    return {"foreign_clock": (nothing, foreign_clock, ()),
            "second_reference": (second_reference_before, second_reference,
                                 ("rejected_window_foreign",)),
            "stray_joint_states": (nothing, stray_joint_states, ("rejected_foreign",)),
            "raw_bytes": (nothing, raw_bytes, ("rejected_layout", "rejected_windows")),
            "bad_windows": (nothing, bad_windows, ("rejected_windows",)),
            "parameter_extremes": (nothing, parameter_extremes, ())}


@pytest.mark.parametrize("hostile_class", ["foreign_clock", "second_reference", "stray_joint_states",
                                           "raw_bytes", "bad_windows", "parameter_extremes"])
def test_a_lockstep_loop_under_hostile_messages_equals_simulate(ros_env, tmp_path, hostile_class):
    from sensor_msgs.msg import JointState

    from pendulum_experiment.closed_loop import simulate
    from pendulum_experiment.scenario import load_scenario

    scenario = load_scenario("generic_orbit")
    offline = simulate(scenario, DURATION)
    steps = scenario.timing.steps_for(DURATION)
    files = _params_files(tmp_path)
    with ExitStack() as stack, Hostile(ros_env) as hostile:
        commands = hostile.listen(JointState, "/pendulum/command", _keep_all(), raw=True)
        states = hostile.listen(JointState, "/pendulum/controller_state", _keep_all(), raw=True)
        hostile.follow_clock()
        nodes: dict[str, NodeProcess] = {}

        def start_node(name: str, extra: list[str] = ()) -> NodeProcess:
            key = next((a.split(":=", 1)[1] for a in extra if a.startswith("__node:=")), name)
            node = stack.enter_context(NodeProcess(name, ros_env, tmp_path,
                                                   ["--params-file", str(files[key]), *extra]))
            nodes[key] = node
            return node
        refusals: list[tuple] = []
        before, setup, rising = _classes(hostile, start_node, refusals)[hostile_class]
        start_node("pendulum_sim")
        start_node("afsmc_controller")
        before()
        hostile.spin_until(lambda: hostile.node.count_publishers("/pendulum/command") > 0
                           and hostile.node.count_publishers("/pendulum/controller_state") > 0,
                           60.0, "the controller's publishers")
        hostile.spin_for(1.0)  # the matches settle: the harness hears the first answer
        start_node("orbit_reference")
        # the loop running for a while: the graph's publishers have counted past a newcomer's
        hostile.spin_until(lambda: len(commands) > 500, 60.0, "the loop running")
        schedule = Schedule()
        setup(schedule)
        last = (steps - 1) * MS
        schedule.run(hostile, 120.0, until=lambda: any(_stamp(d) == last for d in commands[-20:]))
        hostile.spin_for(0.3)
        for name, node in nodes.items():
            assert node.process.poll() is None, f"{name} died: {node.output()[-2000:]}"
        final = _signals(states[-1])
        counters = {name: value for name, value in final.items()
                    if name.startswith(("rejected", "uncovered", "window", "stale", "watchdog"))}
        print(f"{hostile_class}: sent {schedule.sent}; controller_state {counters}")
        for name in rising:
            assert final[name] > 0, (name, counters)
        for node_name, name, value, accepted, reason in refusals:
            print(f"  {node_name} {name} := {value}: {reason}")
            assert not accepted and reason, (node_name, name, value)
        # the plant stepped on every sample's own answer (no timeout: no answer went missing)
        assert nodes["pendulum_sim"].stop(signal.SIGINT) == 0
        assert nodes["pendulum_sim"].last_event("exit")["lockstep_timeouts"] == 0
        for name, node in nodes.items():
            if name != "pendulum_sim":
                assert node.stop(signal.SIGINT) == 0, name
                assert "Traceback" not in node.output(), name
    answers = _answers(commands)
    references = {}
    for data in states:
        references.setdefault(_stamp(data), _signals(data)["phi_ref"])
    delta_l, phi_ref = offline.column("delta_l"), offline.column("phi_ref")
    missing = [k for k in range(steps) if k * MS not in answers]
    assert not missing, f"{len(missing)} samples unanswered, from t = {missing[0] / 1e3} s"
    differ = [k for k in range(steps) if answers[k * MS] != delta_l[k]
              or references[k * MS] != phi_ref[k]]
    assert not differ, (f"{len(differ)} commands or references differ from simulate's, from "
                        f"t = {differ[0] / 1e3} s")
    assert math.isfinite(max(abs(v) for v in answers.values()))
    stray_stamps = set(answers) - {k * MS for k in range(steps + 1)}
    assert not stray_stamps, f"answers to stamps the plant never sent: {sorted(stray_stamps)[:5]}"
