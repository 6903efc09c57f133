"""Faults a rig meets, injected: bad measurements, a dead plant, a restarted one, bad parameters.

In-process tests drive the controller's ROS-free supervisor (afsmc_controller.supervisor) by
plain calls, and the node only for its parameter refusals; the graph tests run plant,
controller, reference and the recorder as processes in the test's own ROS domain, inject
faults and read the bag afterwards. The lockstep test checks that the plant node with the
rig_rehearsal sensor and actuator models gives the offline loop's numbers.
"""

from __future__ import annotations

import gc
import math
import re
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import ROS
from hypothesis import given, settings
from hypothesis import strategies as st
from node_harness import ROOT, NodeProcess, Probe
from orbit_windows import window as orbit_window

pytestmark = ROS

MS = 1_000_000
#: the stamp of the injected measurements: off the sample grid, older than the loop's samples
BAD_STAMP = 10 * MS + 1
JOINT, ACTUATOR = "pendulum", "string_actuator"
FLOATS = st.floats(allow_nan=True, allow_infinity=True, width=64)


# ---------------------------------------------------------------------------------------------
# the controller in-process: its supervisor called directly


class Loop:
    """A ControllerSupervisor on the node's parameter defaults (and `overrides`), driven by
    plain calls on a hand-moved steady clock; keeps the CDR bytes it gives to publish."""

    def __init__(self, **overrides) -> None:
        from afsmc_controller.node_parameters import PARAMETERS
        from afsmc_controller.supervisor import ControllerSupervisor
        values = {**{spec.name: spec.default for spec in PARAMETERS}, **overrides}
        self.now = 100.0
        self.supervisor = ControllerSupervisor(values, JOINT, ACTUATOR, values["watchdog_timeout"],
                                               ros_now=lambda: 0, clock=lambda: self.now)
        self.law = self.supervisor.law
        self.commands: list[bytes] = []
        self.states: list[bytes] = []

    def take(self, out) -> None:
        from afsmc_controller.supervisor import COMMAND
        for topic, data in out:
            (self.commands if topic == COMMAND else self.states).append(data)

    def window(self, data: bytes) -> None:
        self.take(self.supervisor.window(data, None))

    def measurement(self, msg) -> None:
        """A sensor_msgs/JointState of any layout, as the node's rclpy path hands it over."""
        from afsmc_common.runtime import stamp_to_ns
        self.take(self.supervisor.joint_state(stamp_to_ns(msg.header.stamp), list(msg.name),
                                              list(msg.position), list(msg.velocity), None))

    def measurement_bytes(self, data: bytes) -> None:
        from afsmc_controller.node import decode_measurement
        self.take(self.supervisor.measurement(data, None, decode_measurement))


@pytest.fixture(scope="module")
def controller_factory():
    """Make AfsmcControllerNode instances on a private context; all destroyed at the end."""
    import rclpy
    from conftest import claim_domain_id
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from afsmc_controller.node import AfsmcControllerNode

    # a test domain of its own: no other participant's discovery reaches these nodes
    domain_id, lock = claim_domain_id()
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)  # no traffic: nothing is spun or matched
    made = []

    def make(**overrides):
        parameters = [Parameter("use_sim_time", Parameter.Type.BOOL, False)]
        for name, value in overrides.items():
            kind = {bool: Parameter.Type.BOOL, int: Parameter.Type.INTEGER,
                    float: Parameter.Type.DOUBLE}[type(value)]
            parameters.append(Parameter(name, kind, value))
        node = AfsmcControllerNode(context=context, parameter_overrides=parameters)
        made.append(node)
        node.start()  # autostart: configured and active, as run_node leaves it
        return node

    yield make
    for node in made:
        node.destroy_node()
    gc.collect()  # nodes refused half-made go before their context (see _refusal)
    rclpy.try_shutdown(context=context)
    lock.close()


def _commands(loop: Loop) -> list[tuple[int, float]]:
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    from afsmc_common.runtime import stamp_to_ns
    out = []
    for data in loop.commands:
        msg = deserialize_message(data, JointState)
        assert list(msg.name) == [ACTUATOR] and len(msg.position) == 1
        out.append((stamp_to_ns(msg.header.stamp), msg.position[0]))
    return out


def _last_signals(loop: Loop) -> dict[str, float]:
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    msg = deserialize_message(loop.states[-1], JointState)
    return dict(zip(msg.name, msg.position))


def _joint_state(stamp_ns: int, names, position, velocity):
    from sensor_msgs.msg import JointState

    from afsmc_common.runtime import set_stamp
    msg = JointState(name=list(names), position=list(position), velocity=list(velocity))
    set_stamp(msg.header.stamp, stamp_ns)
    return msg


measurements = st.tuples(
    st.integers(min_value=0, max_value=2000 * MS),
    st.lists(st.sampled_from([JOINT, "motor", ""]), max_size=3),
    st.lists(FLOATS, max_size=3),
    st.lists(FLOATS, max_size=3),
    st.booleans(),
)


@settings(max_examples=150, deadline=None)
@given(st.lists(measurements, min_size=1, max_size=30))
def test_arbitrary_messages_never_escape_and_commands_stay_within_limits(sequence):
    """Any stamps, names, floats (NaN, inf, huge) and array lengths through both handlers (the
    rclpy message and the raw bytes): no exception, every command finite, |delta_l| within
    output_limit and each step within output_rate_limit * control_period of the one before."""
    from rclpy.serialization import serialize_message
    node = Loop(output_limit=0.03, output_rate_limit=0.5, watchdog_timeout=30.0)
    node.window(orbit_window(0, 2001))
    for stamp_ns, names, position, velocity, as_bytes in sequence:
        msg = _joint_state(stamp_ns, names, position, velocity)
        if as_bytes:
            node.measurement_bytes(serialize_message(msg))
        else:
            node.measurement(msg)
    node.take(node.supervisor.stale_tick())
    values = [value for _, value in _commands(node)]
    assert all(math.isfinite(v) and abs(v) <= 0.03 for v in values)
    step = 0.5 * node.law.config.control_period
    assert all(abs(b - a) <= step + 1e-15 for a, b in zip([0.0, *values], values))
    assert all(math.isfinite(p) for p in node.law.adaptive_vector)


@settings(max_examples=300, deadline=None)
@given(st.tuples(FLOATS, FLOATS, st.one_of(st.none(), FLOATS), FLOATS, FLOATS, FLOATS))
def test_arbitrary_floats_into_the_law_give_a_bounded_command(args):
    from afsmc_controller.law import AfsmcConfig, AfsmcController
    controller = AfsmcController(AfsmcConfig(output_limit=0.03, output_rate_limit=0.5))
    for _ in range(2):
        out = controller.step(*args)
        assert math.isfinite(out.delta_l) and abs(out.delta_l) <= 0.03
        assert abs(out.delta_l) <= 0.5 * 1e-3 * 2 + 1e-15  # two rate-limited steps from 0


def test_watchdog_reaction_reads_the_send_times():
    """pendulum_experiment.watchdog on made-up send times: answers in flight after the last sample,
    then zeros at 1 ms with one 30 ms stall (the median interval stays the period), cut at a
    restart; and a law's answer after the first zero is caught."""
    from pendulum_experiment.watchdog import watchdog_reaction

    samples = [k * MS for k in range(100)]                      # the last at 99 ms
    answers = [(k * MS + MS // 2, 0.01) for k in range(100)]   # one in flight past 99 ms
    zeros = [(140 * MS + k * MS, 0.0) for k in range(50)] + [(220 * MS + k * MS, 0.0) for k in range(50)]
    restart = 400 * MS
    later = [(restart + k * MS, 0.02) for k in range(10)]     # the new plant's answers
    reaction = watchdog_reaction(samples + [restart + MS], answers + zeros + later, until_ns=restart)
    assert reaction.last_sample_ns == 99 * MS and reaction.first_zero_ns == 140 * MS
    assert reaction.delay == pytest.approx(0.041)
    assert reaction.zeros == 100 and reaction.zeros_only and reaction.ends_on_zero
    assert reaction.median_zero_interval == pytest.approx(1e-3)
    # uncut, the restarted plant's answers are what the bag ends on
    assert not watchdog_reaction(samples, answers + zeros + later).ends_on_zero
    mixed = watchdog_reaction(samples, answers + zeros + [(160 * MS + MS // 2, 0.01)])
    assert not mixed.zeros_only and mixed.ends_on_zero
    assert watchdog_reaction(samples, answers).first_zero_ns is None
    with pytest.raises(ValueError, match="nothing to judge"):
        watchdog_reaction([], answers)


def test_each_bad_measurement_is_rejected_and_counted_by_kind():
    node = Loop(watchdog_timeout=30.0)
    node.window(orbit_window(0, 2001))
    for _ in range(2):  # a time base opens on two samples that agree: the first one re-sent
        node.measurement(_joint_state(5 * MS, [JOINT], [0.1], [0.0]))
    bad = [
        ("nonfinite", _joint_state(6 * MS, [JOINT], [math.nan], [0.0])),
        ("nonfinite", _joint_state(6 * MS, [JOINT], [0.1], [math.inf])),
        ("joint", _joint_state(6 * MS, ["motor"], [0.1], [0.0])),
        ("layout", _joint_state(6 * MS, [JOINT], [], [])),
        ("layout", _joint_state(6 * MS, [JOINT], [0.1], [0.0, 1.0])),
        ("layout", _joint_state(6 * MS, [JOINT, "motor"], [0.1], [])),
        ("backwards", _joint_state(4 * MS, [JOINT], [0.1], [0.0])),
    ]
    for _, msg in bad:
        node.measurement(msg)
    node.measurement_bytes(b"\x00\x01\x00\x00garbage")  # undecodable: a layout fault
    node.measurement(_joint_state(6 * MS, [JOINT], [0.11], [0.1]))
    counters = _last_signals(node)
    assert counters["rejected_nonfinite"] == 2 and counters["rejected_joint"] == 1
    assert counters["rejected_layout"] == 4 and counters["rejected_backwards"] == 1
    assert counters["rejected_measurements"] == 8
    assert [stamp for stamp, _ in _commands(node)] == [5 * MS, 6 * MS]  # only the good ones


def test_angle_only_measurements_use_the_observer():
    from afsmc_common.codec import JointStateLayout
    node = Loop(watchdog_timeout=30.0)
    node.window(orbit_window(0, 2001))
    layout = JointStateLayout([JOINT], positions=1)  # what an angle-only plant publishes
    node.measurement_bytes(layout.encode(0, (0.0,)))  # the first sample, re-sent below
    for k in range(50):
        node.measurement_bytes(layout.encode(k * MS, (0.01 * k,)))
    assert len(_commands(node)) == 50
    assert abs(node.law.observer.phi_dot - 10.0) < 1.0  # d(0.01 k)/dt = 10 rad/s


def test_output_limits_act_live_and_services_disable_and_reset():
    from afsmc_controller.node_parameters import GAIN_NAMES, PARAMETERS, config_from
    gains = {spec.name: spec.default for spec in PARAMETERS if spec.name in GAIN_NAMES}
    node = Loop(watchdog_timeout=30.0)
    node.window(orbit_window(0, 2001))
    with pytest.raises(ValueError, match="output_limit"):
        config_from({**gains, "output_limit": -1.0})
    node.supervisor.reconfigure(config_from({**gains, "output_limit": 1e-3}))
    node.measurement(_joint_state(0, [JOINT], [0.5], [0.0]))  # the first sample, re-sent below
    for k in range(20):
        node.measurement(_joint_state(k * MS, [JOINT], [0.5], [0.0]))  # far off the orbit
    values = [v for _, v in _commands(node)]
    assert max(abs(v) for v in values) == pytest.approx(1e-3)
    signals = _last_signals(node)
    assert abs(signals["delta_l_raw"]) > 1e-3 and signals["delta_l"] == pytest.approx(
        math.copysign(1e-3, signals["delta_l_raw"]))
    # limited all along: anti-windup kept P_hat at 0
    assert node.law.adaptive_vector == [0.0] * node.law.partition.size

    node.supervisor.reconfigure(config_from({**gains, "output_limit": 10.0}))
    for k in range(20, 40):
        node.measurement(_joint_state(k * MS, [JOINT], [0.3], [0.0]))
    learnt = list(node.law.adaptive_vector)
    assert any(learnt), "not limited: the adaptation runs"
    assert "disabled" in node.supervisor.set_output(False)
    for k in range(40, 60):
        node.measurement(_joint_state(k * MS, [JOINT], [0.3], [0.0]))
    assert [v for _, v in _commands(node)[-20:]] == [0.0] * 20
    assert node.law.adaptive_vector == learnt, "adaptation frozen while disabled"
    assert _last_signals(node)["output_enabled"] == 0.0 and _last_signals(node)["delta_l_raw"] != 0.0
    node.supervisor.set_output(True)
    node.measurement(_joint_state(60 * MS, [JOINT], [0.3], [0.0]))
    assert _commands(node)[-1][1] != 0.0 and _last_signals(node)["output_enabled"] == 1.0
    assert "reset to 0" in node.supervisor.reset_adaptation()
    assert node.law.adaptive_vector == [0.0] * node.law.partition.size


def test_watchdog_zeros_are_published_and_a_sample_on_the_time_base_ends_them():
    """The node's side of the watchdog (the rules are test_timebase.py's): stale, each tick
    publishes delta_l = 0 stamped with the last answered stamp and controller_state with
    stale = 1; the last answered stamp re-sent gets delta_l = 0, no adaptation step; the next
    sample of the time base is answered by the law, with its state kept."""
    node = Loop(watchdog_timeout=0.05)
    node.window(orbit_window(0, 2001))
    for k in (0, 0, 1, 2, 3):
        node.measurement(_joint_state((1000 + k) * MS, [JOINT], [0.1], [0.0]))
    assert [stamp for stamp, _ in _commands(node)] == [(1000 + k) * MS for k in range(4)]
    node.now += 0.034
    assert node.supervisor.watchdog() == [], "0.68 of the timeout later: not stale yet"
    node.now += 0.002
    node.take(node.supervisor.watchdog())  # 0.72 of the timeout: stale, the first zero
    assert _commands(node)[-1] == (1003 * MS, 0.0)
    node.take(node.supervisor.stale_tick())
    assert _commands(node)[-2:] == [(1003 * MS, 0.0)] * 2, "a zero every stale tick"
    signals = _last_signals(node)
    assert signals["stale"] == 1.0 and signals["delta_l"] == 0.0 and math.isnan(signals["s"])
    assert signals["watchdog_trips"] == 1.0
    learnt = list(node.law.adaptive_vector)
    node.measurement(_joint_state(1003 * MS, [JOINT], [0.1], [0.0]))  # re-sent while stale
    assert _commands(node)[-1] == (1003 * MS, 0.0) and node.law.adaptive_vector == learnt
    observer = (node.law.observer.phi, node.law.observer.initialised)
    node.measurement(_joint_state(1004 * MS, [JOINT], [0.1], [0.0]))
    assert _commands(node)[-1][0] == 1004 * MS and _last_signals(node)["stale"] == 0.0
    assert (node.law.observer.phi, node.law.observer.initialised) == observer
    assert node.supervisor.stale_tick() == [], "a tick after the stale period: nothing"
    assert _commands(node)[-1][0] == 1004 * MS and _commands(node)[-1][1] != 0.0


@pytest.mark.parametrize("overrides, reason", [
    ({"watchdog_timeout": 0.0}, "watchdog_timeout"),
    ({"watchdog_timeout": 1e-6}, "watchdog_timeout"),  # checks at 10 MHz: 100 % CPU
    ({"watchdog_timeout": 1e9}, "watchdog_timeout"),
    ({"watchdog_timeout": 0.015, "control_period": 0.008, "observer_bandwidth": 10.0},
     "2 control periods"),
    ({"reference_phi_bound": 0.0}, "reference_phi_bound"),
    ({"output_limit": 0.0}, "output_limit"),
    ({"output_rate_limit": -1.0}, "output_rate_limit"),
    ({"observer_bandwidth": 2000.0}, "observer_bandwidth"),
])
def test_invalid_controller_parameters_are_refused_with_a_reason(controller_factory, overrides, reason):
    assert re.search(reason, _refusal(controller_factory, **overrides))


def _started(node):
    """`node` after its autostart; destroyed (and the error raised on) if the start fails."""
    try:
        node.start()
    except ValueError:
        node.destroy_node()
        raise
    return node


def _refusal(make, **overrides) -> str:
    """The ValueError text of a node that `make` refuses to build.

    The exception's traceback holds the half-made node; it is dropped here, so that the node
    is destroyed while its context is alive: destroyed after the context's shutdown, its DDS
    participant can wait forever in rmw_destroy_node for a discovery listener to finish."""
    try:
        make(**overrides)
    except ValueError as error:
        return str(error)
    raise AssertionError(f"{overrides} accepted")


def test_a_live_control_period_beyond_half_the_watchdog_is_refused(controller_factory):
    from rclpy.parameter import Parameter
    node = controller_factory(watchdog_timeout=0.05, observer_bandwidth=10.0)
    result = node.set_parameters([Parameter("control_period", Parameter.Type.DOUBLE, 0.03)])[0]
    assert not result.successful and "2 control periods" in result.reason
    assert node.set_parameters([Parameter("control_period", Parameter.Type.DOUBLE, 0.02)])[0].successful


def test_the_controller_takes_windows_and_diagnostics_in_the_slack_after_a_command(
        controller_factory, monkeypatch):
    """In the loop, a window and the /diagnostics due wait until a command is out, one of them
    a period; out of the loop /diagnostics go out at the timer."""
    from afsmc_common.codec import JointStateLayout
    node = controller_factory()
    sent: list[str] = []
    diagnostics: list[tuple[int, int]] = []  # (stamp answered, commands sent) when published
    send = node._send
    monkeypatch.setattr(node, "_send", lambda out: (sent.extend(topic for topic, _ in out), send(out)))
    monkeypatch.setattr(node, "publish_diagnostics", lambda: diagnostics.append(
        (node.supervisor.timebase.answered_ns, sent.count("command"))))
    layout = JointStateLayout([JOINT], positions=1, velocities=1)

    def measure(k: int) -> None:
        node._on_measurement(layout.encode(k * MS, (0.1,), (0.0,)), None)

    node._on_reference(orbit_window(0, 2001), None)
    assert not node.in_loop()
    node._on_diagnostics_timer()
    assert diagnostics == [(-1, 0)], "out of the loop: at the timer"
    for k in (0, 0, 1):
        measure(k)
    assert node.in_loop() and sent.count("command") == 2
    node._on_diagnostics_timer()
    node._on_reference(orbit_window(1000 * MS, 2001), None)
    assert len(diagnostics) == 1 and node.supervisor.queued_window, "in the loop: both wait"
    measure(2)
    assert not node.supervisor.queued_window and len(diagnostics) == 1, \
        "the window after the command; the diagnostics wait for the next period"
    assert node.supervisor.reference.window_for(2500 * MS) is not None
    measure(3)
    assert diagnostics[1:] == [(3 * MS, 4)], "after the command of the next period"
    node._on_diagnostics_timer()
    node._on_diagnostics_timer()
    assert diagnostics[2:] == [(3 * MS, 4)], "no slack came for a whole period: at the timer"


def test_the_controller_answers_only_once_its_streams_have_their_listeners(controller_factory, monkeypatch):
    """wait_for_command_subscribers: measurements go unanswered (no command, no signals) until
    that many subscriptions have met command; then they are answered, and stay so."""
    import rclpy
    from sensor_msgs.msg import JointState

    from afsmc_common.codec import JointStateLayout
    from afsmc_controller.supervisor import COMMAND

    node = controller_factory(wait_for_command_subscribers=1)
    sent: list[str] = []
    send = node._send
    monkeypatch.setattr(node, "_send", lambda out: (sent.extend(topic for topic, _ in out), send(out)))
    layout = JointStateLayout([JOINT], positions=1, velocities=1)
    node._on_reference(orbit_window(0, 2001), None)
    for k in range(3):
        node._on_measurement(layout.encode(k * MS, (0.1,), (0.0,)), None)
    assert sent == [] and node.supervisor.timebase.answered_ns == -1, "nobody listens: no answer"
    listener = rclpy.create_node("command_listener", context=node.context, namespace="/pendulum")
    listener.create_subscription(JointState, node.outlets[COMMAND].topic_name, lambda _: None, 10)
    deadline = time.monotonic() + 20.0
    while node.outlets[COMMAND].get_subscription_count() < 1 and time.monotonic() < deadline:
        time.sleep(0.01)
    try:
        for k in range(3, 6):
            node._on_measurement(layout.encode(k * MS, (0.1,), (0.0,)), None)
        # as from a fresh start: the first sample is the time base's candidate, the next two answered
        assert sent.count(COMMAND) == 2 and sent.count("controller_state") == 2
    finally:
        listener.destroy_node()


def test_the_plant_publishes_diagnostics_in_the_slack_after_a_command(monkeypatch):
    """A realtime plant: before the run's start /diagnostics go out at the timer; once it steps
    they wait for the next command to be applied (not the tick's publish), at most one timer
    period; after the run's duration at the timer again."""
    import rclpy
    from conftest import claim_domain_id
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from afsmc_common.codec import JointStateLayout
    from pendulum_sim.node import PendulumSimNode

    domain_id, lock = claim_domain_id()
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)  # nothing is spun: the test drives the callbacks
    node = None
    try:
        node = _started(PendulumSimNode(context=context, parameter_overrides=[
            Parameter("mode", Parameter.Type.STRING, "realtime"),
            Parameter("use_sim_time", Parameter.Type.BOOL, False),
            Parameter("wait_for_subscribers", Parameter.Type.INTEGER, 0),
            Parameter("duration", Parameter.Type.DOUBLE, 0.004)]))
        stepper = node.stepper
        published: list[tuple[int, int]] = []  # (command applied, sample published) when published
        monkeypatch.setattr(node, "publish_diagnostics", lambda: published.append(
            (stepper._applied_ns, stepper.stamp_ns)))
        layout = JointStateLayout([ACTUATOR], positions=1)

        def answer() -> None:  # the command for the last sample published, on time
            node._on_command(layout.encode(stepper.stamp_ns, (0.001,)))

        node._on_diagnostics_timer()
        assert not node.in_loop() and published == [(-1, 0)], "before the start: at the timer"
        answer()
        assert stepper.started and node.in_loop() and len(published) == 1
        node._on_diagnostics_timer()
        node._on_tick()  # the next sample goes out: not the slack
        assert len(published) == 1 and stepper.stamp_ns == MS, "in the loop: it waits"
        answer()
        assert published[1:] == [(MS, MS)], "published once the command of t = 1 ms was applied"
        node._on_tick()
        answer()
        assert len(published) == 2, "nothing due: nothing published"
        node._on_diagnostics_timer()
        node._on_tick()
        node._on_diagnostics_timer()  # no command came within a timer period: published then
        assert published[2:] == [(2 * MS, 3 * MS)]
        while not stepper.finished:
            answer()
            node._on_tick()
        node._on_diagnostics_timer()
        assert not node.in_loop() and len(published) == 4, "the run's duration reached: at the timer"
    finally:
        if node is not None:
            node.destroy_node()
        gc.collect()
        rclpy.try_shutdown(context=context)
        lock.close()


@pytest.mark.parametrize("overrides, reason", [
    ({"sensor.counts_per_revolution": -1}, "sensor.counts_per_revolution"),
    ({"sensor.angle_noise": -0.1}, "sensor.angle_noise"),
    ({"sensor.delay_periods": 20000}, "sensor.delay_periods"),
    ({"actuator.range_limit": -0.01}, "actuator.range_limit"),
    ({"actuator.time_constant": math.nan}, "actuator.time_constant"),
])
def test_invalid_plant_parameters_are_refused_with_a_reason(overrides, reason):
    import rclpy
    from conftest import claim_domain_id
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from pendulum_sim.node import PendulumSimNode
    domain_id, lock = claim_domain_id()
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    try:
        parameters = [Parameter(name, Parameter.Type.INTEGER if isinstance(value, int)
                                else Parameter.Type.DOUBLE, value) for name, value in overrides.items()]
        text = _refusal(lambda: _started(PendulumSimNode(context=context, parameter_overrides=parameters)))
        assert reason.split(".")[1] in text
    finally:
        gc.collect()
        rclpy.try_shutdown(context=context)
        lock.close()


# ---------------------------------------------------------------------------------------------
# the graph: plant, controller, reference and recorder as processes


#: SCHED_FIFO priority of plant and controller in the realtime tests (bringup's --realtime-priority)
REALTIME_PRIORITY = 50


def _params_files(tmp_path: Path, scenario: str, mode: str, duration: float,
                  real_time_factor: float = 0.0, recorded: bool = False,
                  **controller: float) -> dict[str, Path]:
    """Params files of the three nodes for a scenario, as bringup writes them, with the
    controller's parameters in `controller` changed. `recorded`: the plant also waits for the
    recorder's subscriptions before it starts, as bringup's with a bag (only the plant's file
    is meant to be used then: the reference's would wait for bringup's own subscription too).
    A realtime loop runs plant and controller under SCHED_FIFO REALTIME_PRIORITY, as on a rig,
    where the machine allows it (else the nodes warn and run with normal scheduling: the
    assertions hold either way, with less margin)."""
    from pendulum_experiment.launch_plan import RunOptions, node_parameters, write_params_file
    from pendulum_experiment.scenario import load_scenario
    # the nodes of these tests are started by hand: the plant and the reference wait for the
    # controller only (not for bringup's recordings)
    options = RunOptions(mode=mode, real_time_factor=real_time_factor, bag=recorded, record=False,
                         realtime_priority=REALTIME_PRIORITY if mode == "realtime" else 0)
    params = node_parameters(load_scenario(scenario), duration, options)
    params["afsmc_controller"].update(controller)
    tmp_path.mkdir(parents=True, exist_ok=True)
    return {name: write_params_file(tmp_path / f"{name}.params.yaml", name, "/pendulum", values)
            for name, values in params.items()}


def _node(name: str, env: dict[str, str], tmp_path: Path, files: dict[str, Path]) -> NodeProcess:
    return NodeProcess(name, env, tmp_path, ["--params-file", str(files[name])])


class Recorder:
    """pendulum_bag.recorder as a child process; SIGINT finishes the bag, exit kills it."""

    def __init__(self, env: dict[str, str], bag: Path, log_dir: Path) -> None:
        env = {**env, "PYTHONPATH": str(ROOT)}
        self.log = open(log_dir / "recorder.log", "w")
        self.process = subprocess.Popen([sys.executable, "-m", "pendulum_bag.recorder", "--out", str(bag)],
                                        env=env, cwd=ROOT, stdout=self.log, stderr=subprocess.STDOUT,
                                        start_new_session=True)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait(timeout=10)
        self.log.close()

    def finish(self) -> int:
        self.process.send_signal(signal.SIGINT)
        return self.process.wait(timeout=60)


def _keep_all():
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def _decode(data: bytes):
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    return deserialize_message(data, JointState)


def _stamp(data: bytes) -> int:
    sec, nanosec = struct.unpack_from("<iI", data, 4)
    return sec * 1_000_000_000 + nanosec


def stamp_of(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _read_bag(path: Path, time_of: str = "log_time") -> dict[str, list[tuple[int, object]]]:
    """Return {topic: [(time ns, JointState)]} of the bag's JointState topics in log-time order;
    the time is the recorder's receive time (log_time) or the sender's (publish_time)."""
    from mcap.reader import make_reader
    topics: dict[str, list] = {}
    with open(path, "rb") as handle:
        for _schema, channel, message in make_reader(handle).iter_messages(log_time_order=True):
            if channel.topic.startswith("/pendulum/") and _schema.name == "sensor_msgs/msg/JointState":
                topics.setdefault(channel.topic, []).append((getattr(message, time_of),
                                                             _decode(message.data)))
    return topics


def _start_graph(env, tmp_path, files, probe, stack, bag: Path) -> Recorder:
    """The recorder, plant and controller first; the reference (which lets the loop start) once
    the recorder subscribes to their topics, as bringup does."""
    recorder = stack.enter_context(Recorder(env, bag, tmp_path))
    recorder.plant = stack.enter_context(_node("pendulum_sim", env, tmp_path, files))
    recorder.controller = stack.enter_context(_node("afsmc_controller", env, tmp_path, files))
    wanted = {"joint_states": 2, "command": 2, "controller_state": 1}  # + the recorder's
    probe.spin_until(lambda: all(probe.node.count_subscribers(f"/pendulum/{t}") >= n
                                 for t, n in wanted.items()), 60.0, "the recorder's subscriptions")
    probe.spin_for(1.0)  # let the matches settle
    stack.enter_context(_node("orbit_reference", env, tmp_path, files))
    return recorder


def test_rig_rehearsal_lockstep_equals_simulate(ros_env, tmp_path):
    """The plant node with the rig's sensor (1440 counts, angle only, noise, 1 ms delay) and
    actuator (range, rate, lag) in lockstep gives `simulate`'s numbers: every published angle is
    the offline sensor's output (|d phi| <= 1e-9), every command and s the offline loop's."""
    from contextlib import ExitStack

    from sensor_msgs.msg import JointState

    from pendulum_experiment.closed_loop import simulate
    from pendulum_experiment.scenario import load_scenario
    from pendulum_sim.instruments import Sensor

    duration = 3.0
    scenario = load_scenario("rig_rehearsal")
    result = simulate(scenario, duration)
    steps = scenario.timing.steps_for(duration)
    sensor = Sensor(scenario.plant.sensor)
    phi, phi_dot = result.column("phi"), result.column("phi_dot")
    offline = {}
    for k in range(steps + 1):
        measured = sensor.sample(k, phi[k], phi_dot[k])
        if measured is not None:
            offline[measured.step * MS] = (measured.phi, k)  # handed out at step k
    # paced at real time: a recorder starved of CPU on a small machine loses no sample
    files = _params_files(tmp_path, "rig_rehearsal", "lockstep", duration, real_time_factor=1.0)
    bag = tmp_path / "lockstep.mcap"
    with ExitStack() as stack, Probe(ros_env) as probe:
        answered = probe.listen(JointState, "/pendulum/command", _keep_all(), raw=True)
        recorder = _start_graph(ros_env, tmp_path, files, probe, stack, bag)
        last = (steps - 1) * MS
        probe.spin_until(lambda: last in {_stamp(d) for d in answered[-50:]}, 180.0,
                         "the controller's answer to the last sample")
        probe.spin_for(0.5)
        assert recorder.finish() == 0
        recorder.plant.stop()
    topics = _read_bag(bag)
    published = {stamp_of(m): m for _, m in topics["/pendulum/joint_states"]}
    commands = [m for _, m in topics["/pendulum/command"]]
    signals = [m for _, m in topics["/pendulum/controller_state"]]
    # a recorder starved of CPU on a small machine may miss a burst (the publishers keep 100
    # samples): every sample it has is compared; a chaotic loop that parted anywhere would
    # differ in all that follow, and the plant's own summary says it never held a command
    assert set(published) <= set(offline) and len(published) >= 0.9 * len(offline)
    assert recorder.plant.last_event("exit")["lockstep_timeouts"] == 0
    worst = max(abs(m.position[0] - offline[s][0]) for s, m in published.items())
    first = min((s for s, m in published.items() if abs(m.position[0] - offline[s][0]) > 1e-9),
                default=None)
    print(f"lockstep rig_rehearsal: {len(published)} of {len(offline)} samples in the bag, "
          f"max |d phi| = {worst:.3g} rad")
    assert worst <= 1e-9, f"the angles part from t = {first} ns on"
    assert all(len(m.velocity) == 0 for m in published.values()), "angle only: empty velocity"
    # the first command (and controller_state) of a stamp answers it: once the plant stops, the
    # stale controller's zeros repeat the last answered stamp
    answers, state = {}, {}
    for m in commands:
        answers.setdefault(stamp_of(m), m.position[0])
    for m in signals:
        state.setdefault(stamp_of(m), dict(zip(m.name, m.position)))
    delta_l, s = result.column("delta_l"), result.column("s")
    assert delta_l[0] == 0.0  # the delay line filling: the held zero
    compared = 0
    for stamp, (_, k) in offline.items():
        if stamp in answers:
            assert answers[stamp] == delta_l[k], (stamp, answers[stamp], delta_l[k])
            compared += 1
        if stamp in state:
            assert state[stamp]["s"] == s[k]
    print(f"commands equal to simulate's: {compared} of {len(offline)}")
    assert compared >= 0.9 * len(offline)
    assert max(abs(v) for v in answers.values()) <= 0.03 + 1e-15


def _signal_series(topics, name: str) -> list[tuple[int, float]]:
    """(time ns as read by _read_bag, value) of one controller_state signal, in log-time order."""
    return [(t, dict(zip(m.name, m.position))[name]) for t, m in topics["/pendulum/controller_state"]]


def test_injected_bad_measurements_are_rejected_counted_and_recorded(ros_env, tmp_path):
    """A realtime rig_rehearsal loop while NaN, wrong-joint, empty and valid but old-stamped
    measurements (of another publisher: foreign) come at 1 kHz for a second (250 of each): the
    loop keeps running (no trip of a 0.5 s watchdog, no gap in the plant's samples, each
    answered), every bad one is rejected and counted by kind, and the bag shows the counters
    rising during the injection."""
    from contextlib import ExitStack

    from sensor_msgs.msg import JointState

    from afsmc_common.runtime import STREAM_QOS

    # a watchdog_timeout of 0.5 s, not the default 50 ms: a busy 2-core host stalls the loop's
    # processes for more than 40 ms now and then (that the watchdog catches such a stall is
    # test_plant_killed_then_restarted's); here the watchdog must show that no flood of bad
    # measurements stands in for the good ones. (The injected ones come from another publisher
    # than the plant's, which is alive: none can open a time base.)
    files = _params_files(tmp_path, "rig_rehearsal", "realtime", 600.0, watchdog_timeout=0.5)
    bag = tmp_path / "faults.mcap"
    per_kind = 250
    with ExitStack() as stack, Probe(ros_env) as probe:
        answered = probe.listen(JointState, "/pendulum/command", _keep_all(), raw=True)
        injector = probe.node.create_publisher(JointState, "/pendulum/joint_states", STREAM_QOS)
        recorder = _start_graph(ros_env, tmp_path, files, probe, stack, bag)
        probe.spin_until(lambda: len(answered) > 1000, 90.0, "a second of control")
        # the injector must have met the controller and the recorder first (on a loaded host
        # discovery takes seconds: once, the bag held none of the injected messages)
        probe.spin_until(lambda: injector.get_subscription_count() >= 2, 60.0,
                         "the injector matched by controller and recorder")
        probe.spin_for(0.5)
        # the content is checked first; a valid sample (here: an old stamp) of another
        # publisher than the plant's is rejected as foreign, whatever its stamp
        kinds = {
            "nonfinite": lambda: _joint_state(BAD_STAMP, [JOINT], [math.nan], []),
            "joint": lambda: _joint_state(BAD_STAMP, ["motor"], [0.1], []),
            "layout": lambda: _joint_state(BAD_STAMP, [JOINT], [], []),
            "foreign": lambda: _joint_state(BAD_STAMP, [JOINT], [0.1], []),
        }
        injection_start = time.time_ns()
        start = time.monotonic()
        for i in range(4 * per_kind):  # 1 kHz, the kinds interleaved
            injector.publish(list(kinds.values())[i % 4]())
            delay = start + (i + 1) * 1e-3 - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        injection_end = time.time_ns()
        probe.spin_for(1.0)
        assert recorder.controller.process.poll() is None and recorder.plant.process.poll() is None
        assert recorder.finish() == 0
    topics = _read_bag(bag)
    final = dict(zip(topics["/pendulum/controller_state"][-1][1].name,
                     topics["/pendulum/controller_state"][-1][1].position))
    injected = [m for _, m in topics["/pendulum/joint_states"] if stamp_of(m) == BAD_STAMP]
    print(f"the bag holds {len(injected)} of the {4 * per_kind} injected messages")
    assert len(injected) >= 0.8 * 4 * per_kind, "the recorder has the injected messages"
    # each kind is counted; the contract's keep-last-100 queues may drop a few of the 2 kHz a
    # busy 2-core machine cannot take in time, but none is ever answered
    counted = {kind: final[f"rejected_{kind}"] for kind in kinds}
    print(f"rejected per kind {counted} of {per_kind} each; total {final['rejected_measurements']}")
    assert all(0.8 * per_kind <= n <= per_kind for n in counted.values()), counted
    assert final["rejected_measurements"] == sum(counted.values())
    assert not any(stamp_of(m) == BAD_STAMP for _, m in topics["/pendulum/command"])
    assert final["watchdog_trips"] == 0 and final["stale"] == 0
    # the bag holds the injected messages themselves and the counters rising while they came
    samples = [(t, m) for t, m in topics["/pendulum/joint_states"]]
    assert sum(1 for _, m in samples if list(m.name) == ["motor"]) >= 0.8 * per_kind
    rising = _signal_series(topics, "rejected_measurements")
    assert all(a[1] <= b[1] for a, b in zip(rising, rising[1:]))
    before = [v for t, v in rising if t < injection_start]
    assert before and before[-1] == 0
    assert any(0 < v < 4 * per_kind for t, v in rising if injection_start <= t <= injection_end + 10**8)
    # the loop kept running: the plant's own samples have no gap, and nearly all are answered
    plant_stamps = sorted(stamp_of(m) for _, m in samples if list(m.name) == [JOINT]
                          and len(m.position) == 1 and stamp_of(m) != BAD_STAMP)
    # through the injection: the plant's samples the recorder got while it lasted (1000 on an
    # idle machine; a host starved of CPU runs fewer periods, never none)
    during = [t for t, m in samples if injection_start <= t <= injection_end
              and list(m.name) == [JOINT] and stamp_of(m) != BAD_STAMP]
    print(f"{len(during)} plant samples during the injection")
    assert len(during) > 100
    # (the recorder may miss a few samples on a busy machine; the loop itself never paused
    # 50 ms of its sample time)
    assert max(b - a for a, b in zip(plant_stamps, plant_stamps[1:])) < 50 * MS
    commands = {stamp_of(m) for _, m in topics["/pendulum/command"]}
    assert len(commands & set(plant_stamps)) >= 0.95 * len(plant_stamps)


def test_plant_killed_then_restarted(ros_env, tmp_path):
    """SIGKILL the realtime plant mid-run: within the watchdog time the controller commands
    delta_l = 0 (at the control rate, stale = 1); a new plant process (its time from t0 again)
    is answered and controlled; the recorder, running through it all, shows each phase."""
    from contextlib import ExitStack

    from sensor_msgs.msg import JointState

    from afsmc_common.codec import JointStateLayout
    from pendulum_experiment.watchdog import watchdog_reaction

    files = _params_files(tmp_path, "rig_rehearsal", "realtime", 600.0)
    bag = tmp_path / "kill.mcap"
    watchdog = 0.05  # the default watchdog_timeout
    with ExitStack() as stack, Probe(ros_env) as probe:
        answered = probe.listen(JointState, "/pendulum/command", _keep_all(), raw=True)
        recorder = _start_graph(ros_env, tmp_path, files, probe, stack, bag)
        probe.spin_until(lambda: len(answered) > 1500, 90.0, "1.5 s of control")
        recorder.plant.process.kill()  # SIGKILL: no goodbye
        recorder.plant.process.wait(timeout=10)
        killed = time.time_ns()
        layout = JointStateLayout([ACTUATOR], positions=1)
        zeros = {"next": len(answered), "count": 0}

        def stale_zeros() -> bool:  # past the answers in flight: the watchdog's zeros
            for data in answered[zeros["next"]:]:
                decoded = layout.decode(data)
                zeros["count"] += bool(decoded and decoded[1][0] == 0.0)
            zeros["next"] = len(answered)
            return zeros["count"] > 1000
        probe.spin_until(stale_zeros, 30.0, "a second of delta_l = 0 from the watchdog")
        restarted = time.time_ns()
        # the new plant starts its loop once the recorder, too, has matched it (as bringup's
        # plant does): discovery of a new process can take seconds on a busy machine
        restart_files = _params_files(tmp_path / "restart", "rig_rehearsal", "realtime", 600.0,
                                      recorded=True)
        stack.enter_context(_node("pendulum_sim", ros_env, tmp_path, restart_files))
        seen = {"next": len(answered), "nonzero": 0}

        def resumed() -> bool:  # the law's (non-zero) answers to the new plant, counted as they come
            for data in answered[seen["next"]:]:
                decoded = layout.decode(data)
                seen["nonzero"] += bool(decoded and decoded[1][0] != 0.0)
            seen["next"] = len(answered)
            return seen["nonzero"] > 300
        # the new plant must be discovered by controller and reference (a second or more on
        # a busy machine); it may start on the watchdog's zeros before the reference has it
        probe.spin_until(resumed, 60.0, "the new plant controlled")
        probe.spin_for(0.5)
        assert recorder.controller.process.poll() is None
        assert recorder.finish() == 0
    topics = _read_bag(bag, "publish_time")  # when plant and controller sent them
    states = topics["/pendulum/joint_states"]
    commands = topics["/pendulum/command"]
    reaction = watchdog_reaction([t for t, _ in states], [(t, m.position[0]) for t, m in commands],
                                 until_ns=restarted)
    last_sample = reaction.last_sample_ns
    # answers in flight when the plant died, then only zeros, the first within the watchdog time
    assert reaction.zeros_only, "only zeros once the watchdog acts"
    delay = reaction.delay
    print(f"last sample sent -> first delta_l = 0 sent: {delay * 1e3:.1f} ms (watchdog_timeout "
          f"{watchdog * 1e3:.0f} ms, checked every {watchdog * 100:.0f} ms); {reaction.zeros} zeros, "
          f"median interval {reaction.median_zero_interval * 1e3:.3f} ms")
    # the zero leaves at 0.7-0.8 of the timeout; a host that stalls the controller's process
    # delays the check, so the bound has slack (bench/faults.py measures repeated kills)
    assert 0.0 < delay <= watchdog + 0.15
    assert 0.5e-3 <= reaction.median_zero_interval <= 2e-3  # the control rate, stalls aside
    stale = _signal_series(topics, "stale")
    assert any(v == 1.0 for t, v in stale if last_sample < t < restarted)
    # the new plant: time from t0 again, answered with the law's commands, stale cleared
    # (the new plant waited for the recorder; its re-sent first sample from before the match
    # may be missing from the bag)
    old_last = max(stamp_of(m) for t, m in states if t < killed)
    new_first = min(stamp_of(m) for t, m in states if t > restarted)
    print(f"plant killed at t = {old_last / 1e9} s; the bag has the new plant from t = {new_first / 1e9} s")
    assert new_first < old_last
    new = [m.position[0] for t, m in commands if t > restarted]
    assert sum(1 for v in new if v != 0.0) > 300
    final = dict(zip(topics["/pendulum/controller_state"][-1][1].name,
                     topics["/pendulum/controller_state"][-1][1].position))
    # one trip for the kill; a 2-core machine running the whole graph may add short ones (a
    # host that stalls the new plant for more than the 50 ms watchdog near the end leaves
    # the bag's last controller_state stale: seen once in a full suite, a 0.3 s stall), so
    # the stale period of the kill must have ended while the new plant was answered
    print(f"watchdog trips {final['watchdog_trips']:.0f}; last stale {final['stale']:.0f}")
    assert any(v == 0.0 for t, v in stale if t > restarted), "stale cleared by the new plant"
    assert final["watchdog_trips"] >= 1.0
    assert final["rejected_backwards"] == 0.0, "the restarted time base is taken, not rejected"
