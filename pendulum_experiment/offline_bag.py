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
`cdr` (exact length, zeroed padding), so a scenario gives the same messages on every run.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping

import yaml

from afsmc_common import codec, contract
from afsmc_common.signals import COUNTERS, SIGNALS
from pendulum_bag.mcap_writer import Ros2McapWriter
from pendulum_bag.ros2_format import DURATION_INFINITE_NS, QosProfile
from pendulum_bag.run_info import RUN_RECORD, as_record, run_record
from pendulum_experiment.closed_loop import MEASURED_COLUMNS, RunResult

NAMESPACE = "/" + contract.NAMESPACE
JOINT_NAME = contract.JOINT_NAME
ACTUATOR_NAME = contract.ACTUATOR_NAME
#: the signal order of controller_state, followed by P_hat_0 .. P_hat_{N-1}
CONTROLLER_SIGNALS = SIGNALS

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


def controller_state_rows(result: RunResult) -> tuple[list[str], list[list[float]]]:
    """Return (signal names, one row of values per sample) of the run's controller_state."""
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
        **{name: [0.0] * rows for name in COUNTERS},
        "stale": [0.0] * rows,
        "output_enabled": [1.0] * rows,
    }
    table = [columns[name] if columns[name] is not None else [nan] * rows
             for name in CONTROLLER_SIGNALS]
    table += [p_hat_vector[:, r] for r in range(rules)]
    values = [[float(column[k]) for column in table] for k in range(rows)]
    return names, values


def write_offline_run(result: RunResult, path: str | os.PathLike,
                      metadata: Mapping[str, Mapping] | None = None, *,
                      reference_window: float = 1.0, reference_publish_period: float = 0.1) -> dict:
    """Write `result` to the MCAP bag `path`; return {topic: message count}.

    `metadata` adds records (name -> mapping) beside the `afsmc_pendulum` run record and the
    `scenario` record (the scenario's YAML). reference_window and reference_publish_period [s]
    are the reference node's window length and publishing period (its defaults).
    """
    scenario = result.scenario
    timing = scenario.timing
    period_ns = timing.period_ns
    steps = len(result.data)
    controlled = scenario.controller_enabled and scenario.reference is not None
    window_points = round(reference_window * 1e9 / period_ns) + 1
    publish_every = max(1, round(reference_publish_period * 1e9 / period_ns))

    joint_states_topic = f"{NAMESPACE}/joint_states"
    command_topic = f"{NAMESPACE}/command"
    state_topic = f"{NAMESPACE}/controller_state"
    reference_topic = f"{NAMESPACE}/reference"
    true_state_topic = f"{NAMESPACE}/true_state"
    topics = ["/clock", joint_states_topic]
    true_state = not scenario.plant.sensor.ideal
    if true_state:
        topics.append(true_state_topic)
    if controlled:
        topics += [reference_topic, command_topic, state_topic]

    phi = result.column("phi").tolist()
    phi_dot = result.column("phi_dot").tolist()
    delta_l = result.column("delta_l").tolist()
    if controlled:
        names, state_rows = controller_state_rows(result)
        reference = scenario.reference
        from afsmc_common.stamps import time_from_nanoseconds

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
        given = result.measured
        for k in range(steps):
            stamp = timing.stamp_ns(k)
            bag.write("/clock", codec.clock(stamp), stamp, stamp)
            if true_state:
                bag.write(true_state_topic, codec.joint_state(stamp, [JOINT_NAME], [phi[k]], [phi_dot[k]]),
                          stamp, stamp)
            if given is None:
                bag.write(joint_states_topic,
                          codec.joint_state(stamp, [JOINT_NAME], [phi[k]], [phi_dot[k]]), stamp, stamp)
                measured_stamp = stamp
            elif given[k, 0] >= 0:  # what the plant node publishes: the sensor's measurement
                measured_stamp = timing.stamp_ns(int(given[k, 0]))
                rate = given[k, 2]
                bag.write(joint_states_topic,
                          codec.joint_state(measured_stamp, [JOINT_NAME], [given[k, 1]],
                                          [] if math.isnan(rate) else [rate]), stamp, measured_stamp)
            else:
                measured_stamp = None  # the sensor's delay line is filling: nothing to answer
            if not controlled:
                continue
            if k % publish_every == 0:
                points = []
                for j in range(window_points):
                    sample = reference.sample(time_from_nanoseconds(stamp + j * period_ns))
                    points.append(codec.TrajectoryPoint([sample.phi], [sample.phi_dot],
                                                      [sample.phi_ddot], j * period_ns))
                bag.write(reference_topic, codec.joint_trajectory(stamp, [JOINT_NAME], points),
                          stamp, stamp)
            if measured_stamp is None:
                continue
            bag.write(command_topic, codec.joint_state(measured_stamp, [ACTUATOR_NAME], [delta_l[k]]),
                      stamp, measured_stamp)
            bag.write(state_topic, codec.joint_state(measured_stamp, names, state_rows[k]), stamp,
                      measured_stamp)
        counts = {topic: record.message_count for topic, record in bag.topics.items()}
    return counts
