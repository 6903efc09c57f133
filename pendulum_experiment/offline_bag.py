"""The bag of an offline run: `simulate` writes the same topics, types and encoding as the graph.

Topics (namespace /pendulum), one message per control sample k at t_k = Timing.stamp_ns(k):

* ``/clock`` rosgraph_msgs/Clock t_k;
* ``joint_states`` sensor_msgs/JointState name [pendulum], position [phi], velocity [phi_dot]:
  what the plant node publishes, i.e. the sensor's measurement (the true state with ideal
  sensing; with a delay of d periods the sample of t_{k-d}, stamped t_{k-d}, and nothing in the
  first d periods; an empty velocity for an angle-only sensor);
* ``true_state`` sensor_msgs/JointState name [pendulum], the true phi, phi_dot at t_k, for a
  scenario with a sensor model only (as the plant node publishes it with publish_true_state);
* ``command`` sensor_msgs/JointState name [string_actuator], position [delta_l], stamped with
  the measurement it answers (controller_state likewise);
* ``controller_state`` sensor_msgs/JointState, name = CONTROLLER_SIGNALS + P_hat_0.. , position =
  their values (NaN for a signal the run did not keep);
* ``reference`` trajectory_msgs/JointTrajectory windows as the reference node streams them: every
  `reference_publish_period` a window starting at t_k with points every control period over
  `reference_window` seconds, sampled from the scenario's reference.

command, controller_state and reference exist only for a run with a controller and a reference.
log_time = publish_time = t_k (the run's time; nothing is received). All CDR bytes come from
`afsmc_common.codec` (exact length, zeroed padding), so a scenario gives the same messages on every run.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping

import numpy as np
import yaml

from afsmc_common import codec, contract
from afsmc_common.signals import COUNTERS, SIGNALS
from afsmc_common.stamps import time_from_nanoseconds
from pendulum_bag.mcap_writer import MessageBatch, Ros2McapWriter
from pendulum_bag.ros2_format import DURATION_INFINITE_NS, QosProfile
from pendulum_bag.run_info import RUN_RECORD, as_record, run_record
from pendulum_experiment.closed_loop import COLUMNS, MEASURED_COLUMNS, RunResult

NAMESPACE = "/" + contract.NAMESPACE
JOINT_NAME = contract.JOINT_NAME
ACTUATOR_NAME = contract.ACTUATOR_NAME
#: the signal order of controller_state, followed by P_hat_0 .. P_hat_{N-1}
CONTROLLER_SIGNALS = SIGNALS
JOINT_STATES = contract.JOINT_STATES.resolved()
TRUE_STATE = contract.TRUE_STATE.resolved()
COMMAND = contract.COMMAND.resolved()
CONTROLLER_STATE = contract.CONTROLLER_STATE.resolved()
REFERENCE = contract.REFERENCE_WINDOWS.resolved()

_WRITTEN = (contract.CLOCK_TOPIC, contract.JOINT_STATES, contract.TRUE_STATE, contract.COMMAND,
            contract.CONTROLLER_STATE, contract.REFERENCE_WINDOWS)
TYPES = {topic.resolved(): topic.type for topic in _WRITTEN}


def _offered(qos: contract.Qos) -> QosProfile:
    # what a publisher with the contract's policies and otherwise default QoS offers, as
    # discovery reports it: deadline, lifespan and lease "infinite"
    return QosProfile(history="keep_last", depth=qos.depth, reliability=qos.reliability,
                      durability=qos.durability, deadline_ns=DURATION_INFINITE_NS,
                      lifespan_ns=DURATION_INFINITE_NS,
                      liveliness_lease_duration_ns=DURATION_INFINITE_NS)


#: the QoS of the topic contract
STREAM_QOS = _offered(contract.STREAM)
REFERENCE_QOS = _offered(contract.REFERENCE)
CLOCK_QOS = _offered(contract.CLOCK)
QOS = {topic.resolved(): _offered(topic.qos) for topic in _WRITTEN}


def controller_state_rows(result: RunResult) -> tuple[list[str], np.ndarray]:
    """Return (signal names, values of shape (samples, signals)) of the run's controller_state."""
    nan = math.nan
    signals = result.signals or {}
    rows = len(result.data)
    p_hat_vector = signals.get("P_hat")
    rules = p_hat_vector.shape[1] if p_hat_vector is not None else 0
    names = [*CONTROLLER_SIGNALS, *(f"P_hat_{r}" for r in range(rules))]
    given = result.measured
    if given is not None:  # what the controller was given: the measurement, the reference at its stamp
        phi, phi_dot, phi_ref, phi_dot_ref, phi_ddot_ref = (given[:, MEASURED_COLUMNS.index(name)] for name in
                                                            MEASURED_COLUMNS[1:])
    else:
        phi, phi_dot, phi_ref, phi_dot_ref, phi_ddot_ref = (result.column(name) for name in
                                                            ("phi", "phi_dot", "phi_ref", "phi_dot_ref",
                                                             "phi_ddot_ref"))
    delta_l = result.column("delta_l")
    zeros, ones = np.zeros(rows), np.ones(rows)
    columns = {
        "phi_ref": phi_ref,
        "phi_dot_ref": phi_dot_ref,
        "phi_ddot_ref": phi_ddot_ref,
        "error": signals.get("error", phi - phi_ref),
        "error_rate": signals.get("error_rate", phi_dot - phi_dot_ref),
        "s": result.column("s"),
        "p_hat": result.column("p_hat"),
        "gain": signals.get("gain"),
        "u_hat": signals.get("u_hat"),
        "u": signals.get("u", -delta_l),
        "delta_l_raw": signals.get("delta_l_raw", delta_l),  # before the output limits
        "delta_l": delta_l,
        "f_hat": signals.get("f_hat"),
        **{name: zeros for name in COUNTERS},
        "stale": zeros,
        "output_enabled": ones,
    }
    table = [columns[name] if columns[name] is not None else np.full(rows, nan)
             for name in CONTROLLER_SIGNALS]
    table += [p_hat_vector[:, r] for r in range(rules)]
    return names, np.column_stack(table).astype(float) if table else np.empty((rows, 0))


#: control samples whose messages are encoded and written together: bounds the memory a long
#: run's bag needs while it is written, and blocks of a few MB reuse the memory of the last one
#: (10,000 cost a fresh process 2.6 times the page faults and 1.6 times the bag's time)
BLOCK_STEPS = 1000


def write_offline_run(result: RunResult, path: str | os.PathLike,
                      metadata: Mapping[str, Mapping] | None = None, *,
                      reference_window: float = 1.0, reference_publish_period: float = 0.1) -> dict:
    """Write `result` to the MCAP bag `path`; return {topic: message count}.

    `metadata` adds records (name -> mapping) beside the `afsmc_pendulum` run record and the
    `scenario` record (the scenario's YAML). reference_window and reference_publish_period [s]
    are the reference node's window length and publishing period (its defaults).

    The messages are encoded BLOCK_STEPS samples at a time, each topic's in one go
    (`codec.*_rows`), and handed to the writer together (`Ros2McapWriter.write_batch`).
    """
    scenario = result.scenario
    steps = len(result.data)
    controlled = scenario.controller_enabled and scenario.reference is not None
    true_state = not scenario.plant.sensor.ideal
    topics = ["/clock", JOINT_STATES]
    if true_state:
        topics.append(TRUE_STATE)
    if controlled:
        topics += [REFERENCE, COMMAND, CONTROLLER_STATE]
    state_names, state_values = controller_state_rows(result) if controlled else (None, None)

    with Ros2McapWriter(path, custom_data={"scenario": scenario.name}) as bag:
        bag.add_metadata(RUN_RECORD, run_record("simulate", scenario=scenario.name,
                                                duration=result.duration))
        bag.add_metadata("scenario", {"name": scenario.name,
                                      "yaml": yaml.safe_dump(scenario.spec, sort_keys=False)})
        if controlled:
            bag.add_metadata("afsmc_controller", as_record(scenario.controller.as_dict()))
        for name, values in (metadata or {}).items():
            bag.add_metadata(name, as_record(values))
        for topic in topics:
            bag.add_topic(topic, TYPES[topic], [QOS[topic]])
        for first in range(0, steps, BLOCK_STEPS):
            block = range(first, min(first + BLOCK_STEPS, steps))
            bag.write_batch(_block_messages(result, block, true_state, state_names, state_values,
                                            reference_window, reference_publish_period))
        counts = {topic: record.message_count for topic, record in bag.topics.items()}
    return counts


def _block_messages(result: RunResult, block: range, true_state: bool,
                    state_names: list[str] | None, state_values: np.ndarray | None,
                    reference_window: float, reference_publish_period: float) -> list[MessageBatch]:
    """The messages of samples `block` (a range of k), one MessageBatch per topic and layout, in
    the order the graph publishes them at one t_k: /clock, true_state, joint_states, reference,
    command, controller_state."""
    timing = result.scenario.timing
    period_ns = timing.period_ns
    k = np.arange(block.start, block.stop, dtype=np.int64)
    stamps = timing.t0_ns + k * period_ns
    rows = slice(block.start, block.stop)
    phi, phi_dot = result.column("phi")[rows, None], result.column("phi_dot")[rows, None]
    batches = [MessageBatch("/clock", stamps, stamps, codec.clock_rows(stamps))]
    if true_state:
        batches.append(MessageBatch(TRUE_STATE, stamps, stamps,
                                    codec.joint_state_rows(stamps, [JOINT_NAME], phi, phi_dot)))
    given = result.measured[rows] if result.measured is not None else None
    if given is None:
        answered = np.ones(len(k), dtype=bool)
        measured_stamps = stamps
        batches.append(MessageBatch(JOINT_STATES, stamps, stamps,
                                    codec.joint_state_rows(stamps, [JOINT_NAME], phi, phi_dot)))
    else:  # what the plant node publishes: the sensor's measurement (nothing while its delay fills)
        answered = given[:, 0] >= 0
        measured_stamps = timing.t0_ns + np.where(answered, given[:, 0], 0).astype(np.int64) * period_ns
        with_rate = ~np.isnan(given[:, 2])
        for sent, velocity in ((answered & with_rate, True), (answered & ~with_rate, False)):
            if sent.any():
                published = measured_stamps[sent]
                batches.append(MessageBatch(JOINT_STATES, stamps[sent], published, codec.joint_state_rows(
                    published, [JOINT_NAME], given[sent, 1:2], given[sent, 2:3] if velocity else None)))
    if state_names is None:
        return batches
    window_batch = _window_batch(result, k, reference_window, reference_publish_period)
    if window_batch is not None:
        batches.append(window_batch)
    delta_l = result.column("delta_l")[rows]
    log, published = stamps[answered], measured_stamps[answered]
    batches.append(MessageBatch(COMMAND, log, published,
                                codec.joint_state_rows(published, [ACTUATOR_NAME], delta_l[answered, None])))
    batches.append(MessageBatch(CONTROLLER_STATE, log, published, codec.joint_state_rows(
        published, state_names, state_values[rows][answered])))
    return batches


def _window_batch(result: RunResult, k: np.ndarray, reference_window: float,
                  reference_publish_period: float) -> MessageBatch | None:
    """The reference windows the reference node publishes at the samples `k` (None if none):
    every reference_publish_period one starting at t_k, with points every control period over
    reference_window seconds."""
    timing = result.scenario.timing
    period_ns = timing.period_ns
    window_points = round(reference_window * 1e9 / period_ns) + 1
    publish_every = max(1, round(reference_publish_period * 1e9 / period_ns))
    starts = k[k % publish_every == 0]
    if not starts.size:
        return None
    first = int(starts[0])
    samples = _reference_samples(result, first, int(starts[-1]) + window_points)
    points = (starts - first)[:, None] + np.arange(window_points)
    window_stamps = timing.t0_ns + starts * period_ns
    return MessageBatch(REFERENCE, window_stamps, window_stamps, codec.window_rows(
        window_stamps, JOINT_NAME, [j * period_ns for j in range(window_points)],
        samples[points, 0], samples[points, 1], samples[points, 2]))


_REFERENCE_COLUMNS = [COLUMNS.index(name) for name in ("phi_ref", "phi_dot_ref", "phi_ddot_ref")]


def _reference_samples(result: RunResult, first: int, stop: int) -> np.ndarray:
    """The scenario's reference (phi_d, phi_dot_d, phi_ddot_d) at t_i = Timing.time(i) for
    first <= i < stop, shape (stop - first, 3): the run's own rows where it has them (the loop
    sampled the reference at these very times), sampled anew beyond its end."""
    timing = result.scenario.timing
    known = result.data[first:stop][:, _REFERENCE_COLUMNS]
    sample = result.scenario.reference.sample
    beyond = [sample(time_from_nanoseconds(timing.stamp_ns(i))) for i in range(first + len(known), stop)]
    return np.concatenate([known, np.array(beyond, dtype=float).reshape(-1, 3)])
