"""The plant node's stepping protocol on plain calls (pendulum_sim.stepper, no ROS): which command
steps the plant, the lockstep timeout, realtime latency and late periods, /clock thinning, the
duration, and the counters the `exit` status event carries.

Wall time is a hand-driven clock; messages are the CDR bytes the stepper returns, read back with
the fixed layouts of afsmc_common.codec.
"""

from __future__ import annotations

import math

import pytest

from afsmc_common.codec import ClockLayout, JointStateLayout
from afsmc_common.health import Level
from pendulum_sim.instruments import SensorConfig
from pendulum_sim.model import Disturbance
from pendulum_sim.plant import PendulumPlant, PlantConfig
from pendulum_sim.stepper import CLOCK, STATE, TRUE_STATE, PlantStepper, summary_line

MS = 1_000_000
JOINT, ACTUATOR = "pendulum", "string_actuator"
LIVE = {"lockstep_timeout": 0.5, "real_time_factor": 0.0, "duration": 0.0, "clock_period": 0.0}


class Wall:
    """A steady clock moved by hand [s]."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def _config(**overrides) -> PlantConfig:
    return PlantConfig(disturbance=Disturbance(bias=1.5), initial_state=(0.3, -0.2), **overrides)


def _stepper(mode: str = "lockstep", live: dict | None = None, events: list | None = None,
             config: PlantConfig | None = None, **options) -> tuple[PlantStepper, Wall]:
    wall = Wall()
    emitted = events if events is not None else []
    stepper = PlantStepper(PendulumPlant(config or _config()), mode, JOINT, ACTUATOR,
                           {**LIVE, **(live or {})}, clock=wall,
                           emit=lambda event, **fields: emitted.append((event, fields)), **options)
    return stepper, wall


def _states(out) -> list[tuple[int, float, float | None]]:
    layout = JointStateLayout([JOINT], positions=1, velocities=1)
    decoded = [layout.decode(data) for topic, data in out if topic == STATE]
    return [(stamp, position[0], velocity[0]) for stamp, position, velocity in decoded]


def _clocks(out) -> list[int]:
    return [ClockLayout.decode(data) for topic, data in out if topic == CLOCK]


def _command(stepper: PlantStepper, stamp_ns: int, value: float) -> bytes:
    return stepper.command_layout.encode(stamp_ns, (value,))


def _no_other_layout(data: bytes):
    raise ValueError("not a JointState")


def _listening() -> bool:
    return True


def test_lockstep_steps_exactly_as_the_plant_on_the_command_for_the_stamp_published_last():
    stepper, _ = _stepper()
    offline = PendulumPlant(_config())
    out = stepper.first_sample()
    assert _states(out) == [(0, 0.3, -0.2)] and _clocks(out) == [0]
    for k in range(20):
        delta_l = 1e-3 * math.sin(0.3 * k)
        assert stepper.command(_command(stepper, k * MS + 7 * MS, 0.05), _no_other_layout,
                               _listening) == [], "another stamp: ignored"
        out = stepper.command(_command(stepper, k * MS, delta_l), _no_other_layout, _listening)
        assert stepper.command(_command(stepper, k * MS, 0.05), _no_other_layout,
                               _listening) == [], "the answer again, after its step: ignored"
        offline.set_command(delta_l)
        offline.update()
        assert _states(out) == [((k + 1) * MS, offline.phi, offline.phi_dot)], f"step {k}"
        assert _clocks(out) == [(k + 1) * MS], "/clock at every sample"
    counters = stepper.counters()
    assert counters["steps"] == 20 and counters["commands_received"] == 60
    assert counters["ignored_commands"] == 40 and counters["lockstep_timeouts"] == 0


def test_before_the_start_the_first_sample_is_re_sent_and_commands_wait_for_the_listeners():
    stepper, _ = _stepper()
    first = stepper.first_sample()
    again = stepper.wait()
    assert _states(again) == _states(first) and _clocks(again) == [0]
    assert stepper.command(_command(stepper, 0, 0.01), _no_other_layout, lambda: False) == []
    assert not stepper.started and stepper.ignored_commands == 1, "nobody listens yet: ignored"
    out = stepper.command(_command(stepper, 0, 0.01), _no_other_layout, _listening)
    assert stepper.started and [s for s, _, _ in _states(out)] == [MS]


def test_a_missing_lockstep_command_is_held_after_the_timeout():
    warnings: list[str] = []
    stepper, wall = _stepper(warn=warnings.append)
    stepper.first_sample()
    stepper.command(_command(stepper, 0, 0.02), _no_other_layout, _listening)
    wall.now += 0.4
    assert stepper.wait() == [], "within lockstep_timeout: waits"
    wall.now += 0.2
    out = stepper.wait()
    offline = PendulumPlant(_config())
    offline.set_command(0.02)
    offline.update()
    offline.update()
    assert _states(out) == [(2 * MS, offline.phi, offline.phi_dot)], "the held command, one step"
    assert stepper.lockstep_timeouts == 1 and len(warnings) == 1 and "holding" in warnings[0]


def test_realtime_latency_late_ticks_and_the_newest_command_held():
    stepper, wall = _stepper("realtime")
    stepper.first_sample()
    wall.now += 0.0004
    stepper.command(_command(stepper, 0, 0.01), _no_other_layout, _listening)
    assert stepper.started and stepper.latencies == [pytest.approx(0.0004)]
    stepper.tick()  # on time: t_1 out
    stepper.tick()  # no command for t_1: late, t_2 out
    assert stepper.late_periods == 1
    stepper.command(_command(stepper, 1 * MS, 0.03), _no_other_layout, _listening)
    assert stepper.plant.delta_l == 0.03 and len(stepper.latencies) == 1, "late: applied, not timed"
    stepper.command(_command(stepper, 0, 0.05), _no_other_layout, _listening)
    stepper.command(_command(stepper, 3 * MS, 0.05), _no_other_layout, _listening)
    assert stepper.plant.delta_l == 0.03 and stepper.ignored_commands == 2, \
        "older than the one applied, or for a sample not published yet: ignored"
    counters = stepper.counters()
    assert counters["late_periods"] == 1 and counters["latency_median"] == pytest.approx(0.0004)
    assert counters["late_steps"] == [1], "the late tick went without the command for t_1"
    assert "command latency median 0.400 ms" in summary_line(counters)


def test_realtime_ticks_after_the_duration_step_nothing_and_count_no_late_period():
    stepper, wall = _stepper("realtime", live={"duration": 0.003})
    stepper.first_sample()
    stepper.command(_command(stepper, 0, 0.0), _no_other_layout, _listening)
    stepper.tick()  # t_1 out
    stepper.tick()  # no command for t_1: late, t_2 out
    stepper.command(_command(stepper, 2 * MS, 0.0), _no_other_layout, _listening)
    out = stepper.tick()  # t_3: the duration's last sample
    assert stepper.finished and _states(out) and stepper.late_periods == 1
    for _ in range(3):  # its command never comes (the graph is stopping): no period of the run
        assert stepper.tick() == []
    assert stepper.late_periods == 1 and stepper.late_steps == [1]
    assert stepper.counters()["steps"] == 3


def test_the_late_share_after_the_warm_up_leaves_out_the_first_half_second():
    """bringup's latency figures: the late share of the whole run, and the one after the first
    0.5 s (as the benchmark's bare ping-pong counts), from the plant's late steps."""
    from pendulum_experiment.run_rows import plant_latency

    report = {"latency_median": 3e-4, "latency_p99": 6e-4, "steps": 2000,
              "late_periods": 4, "late_steps": [3, 10, 499, 1500]}
    figures = plant_latency(report, 0.001)
    assert figures["late_share"] == 4 / 2000
    assert figures["warmup"] == 0.5 and figures["late_share_after_warmup"] == 1 / 1500
    truncated = {**report, "late_periods": 20_000}  # more late periods than the steps kept
    assert "late_share_after_warmup" not in plant_latency(truncated, 0.001)


def test_the_measurement_goes_out_last_and_its_latency_counts_from_its_publish():
    """A tick publishes /clock first and joint_states last (what the controller waits for is the
    plant's last work of the period); the node marks the joint_states publish (state_sent), and
    the command's latency counts from there, not from the publishes ahead of it."""
    stepper, wall = _stepper("realtime")
    stepper.first_sample()
    stepper.command(_command(stepper, 0, 0.01), _no_other_layout, _listening)
    out = stepper.tick()
    assert [topic for topic, _ in out] == [CLOCK, STATE] and _clocks(out) == [MS]
    wall.now += 0.0002  # the /clock publish
    stepper.state_sent()
    wall.now += 0.0003
    stepper.command(_command(stepper, MS, 0.02), _no_other_layout, _listening)
    assert stepper.latencies[-1] == pytest.approx(0.0003)


def test_realtime_integrates_the_next_period_when_its_command_comes():
    """The on-time command integrates the next period at once (the tick then only publishes):
    the same states as integrating at the tick, and the counters count published samples."""
    ahead, wall = _stepper("realtime")
    reference = PendulumPlant(_config())
    ahead.first_sample()
    for k, value in enumerate((0.01, -0.02, 0.03)):
        ahead.command(_command(ahead, k * MS, value), _no_other_layout, _listening)
        assert ahead.published_step == k and ahead.counters()["steps"] == k
        reference.set_command(value)
        reference.update()
        assert ahead.plant.state == reference.state, "integrated with its command already"
        out = ahead.tick()
        assert _states(out) == [((k + 1) * MS, reference.phi, reference.phi_dot)]
        assert ahead.published_step == k + 1
    late = ahead.tick()  # no command for t_3: integrated now, with the one held
    reference.update()
    assert ahead.late_periods == 1 and _states(late) == [(4 * MS, reference.phi, reference.phi_dot)]


def test_bad_commands_are_rejected_and_other_layouts_read_by_actuator_name():
    warnings: list[str] = []
    stepper, wall = _stepper(warn=warnings.append)
    stepper.first_sample()
    for _ in range(3):
        stepper.command(_command(stepper, 0, math.nan), _no_other_layout, _listening)
    stepper.command(b"\x00\x01\x00\x00garbage", _no_other_layout, _listening)
    assert stepper.rejected_commands == 4 and len(warnings) == 2, "throttled per kind"
    assert stepper.command(b"x", lambda data: (0, ["motor"], [1.0]), _listening) == []
    assert stepper.ignored_commands == 1, "other actuators only: ignored"
    out = stepper.command(b"x", lambda data: (0, ["motor", ACTUATOR], [9.0, 0.01]), _listening)
    assert stepper.plant.delta_l == 0.01 and _states(out)[0][0] == MS
    assert stepper.plant.step_index == 1 and stepper.commands_received == 6


def test_a_delayed_sensor_is_stepped_through_its_delay_line_and_true_states_re_sent():
    config = _config(sensor=SensorConfig(delay_periods=2))
    stepper, _ = _stepper(config=config, true_state=True)
    out = stepper.first_sample()
    assert stepper.plant.step_index == 2 and [s for s, _, _ in _states(out)] == [0]
    assert [topic for topic, _ in out].count(TRUE_STATE) == 3 and _clocks(out) == [0]
    again = stepper.wait()
    assert [topic for topic, _ in again].count(TRUE_STATE) == 3, "the delay line's true states"
    started = stepper.command(_command(stepper, 0, 0.0), _no_other_layout, _listening)
    assert [topic for topic, _ in started].count(TRUE_STATE) == 4, "once more, then the new one"
    assert _clocks(started) == [3 * MS]


def test_clock_thinned_to_its_period_and_the_duration_ends_the_run_with_its_counters():
    events: list = []
    stepper, wall = _stepper(live={"clock_period": 0.005, "duration": 0.012}, events=events)
    stepper.first_sample()
    clocks = []
    for k in range(20):
        wall.now += 0.001
        clocks += _clocks(stepper.command(_command(stepper, k * MS, 0.0), _no_other_layout,
                                          _listening))
    assert stepper.finished and stepper.plant.step_index == 12
    assert clocks == [1 * MS, 6 * MS, 11 * MS, 12 * MS], "every clock_period, and the last sample"
    assert [event for event, _ in events] == ["started", "finished"]
    finished = events[-1][1]
    assert finished["steps"] == 12 and finished["published_clock"] == 5, "the last sample's too"
    assert finished["steps_per_second"] == pytest.approx(12 / 0.011), \
        "12 steps in the 11 ms from the first command to the last step"
    assert stepper.plant.step_index == 12 and stepper.ignored_commands == 7, \
        "finished: the answer to the last sample is taken, not stepped; later stamps are ignored"


def test_health_gives_the_late_share_and_latency_of_the_last_period():
    stepper, _ = _stepper("realtime")
    stepper.first_sample()
    stepper.command(_command(stepper, 0, 0.0), _no_other_layout, _listening)
    stepper.tick()  # t_1 out (integrated when the command for t_0 came)
    stepper.latencies[:] = [0.001] * 99 + [0.010]
    stepper.plant.step_index = 100
    first = stepper.health(True)
    assert first.level == Level.OK and first.values["latency_median_ms"] == pytest.approx(1.0)
    assert first.values["latency_p99_ms"] == pytest.approx(10.0)
    stepper.plant.step_index, stepper.late_periods = 200, 5  # 5 of the last 100 periods late
    stepper.latencies += [0.002] * 95
    second = stepper.health(True, {"deadline_missed": 0})
    assert second.level == Level.WARN and "5.0 %" in second.message
    assert second.values["late_share_last_period_percent"] == pytest.approx(5.0)
    assert second.values["late_share_percent"] == pytest.approx(2.5)
    assert second.values["latency_median_ms"] == pytest.approx(2.0), "this period's only"
    assert stepper.health(False).message.startswith("inactive")


def test_a_live_disturbance_carries_the_state_over():
    stepper, _ = _stepper()
    stepper.first_sample()
    stepper.command(_command(stepper, 0, 0.01), _no_other_layout, _listening)
    stepper.set_disturbance(Disturbance(bias=-2.0))
    out = stepper.command(_command(stepper, MS, 0.01), _no_other_layout, _listening)
    offline = PendulumPlant(_config())
    offline.set_command(0.01)
    offline.update()
    offline = _carry(offline, Disturbance(bias=-2.0))
    offline.update()
    assert _states(out) == [(2 * MS, offline.phi, offline.phi_dot)]


def _carry(old: PendulumPlant, disturbance: Disturbance) -> PendulumPlant:
    from dataclasses import replace
    plant = PendulumPlant(replace(old.config, disturbance=disturbance))
    plant.step_index, plant.phi, plant.phi_dot, plant.delta_l, plant.applied = (
        old.step_index, old.phi, old.phi_dot, old.delta_l, old.applied)
    return plant
