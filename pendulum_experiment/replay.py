"""`replay`: re-run a fresh controller on a bag's measurements and compare with its commands.

    replay BAG [--tolerance 1e-9] [--json OUT]

The regression check for recorded runs: a new `AfsmcController` (fresh adaptive state, the
bag's recorded settings and nominal model) is fed, in stamp order, every joint_states message
of the bag with the reference the controller node would have used for its stamp (the newest
recorded window received before it that covers the stamp, sampled exactly as the node samples
it; for a stamp no recorded window covers, the reference the controller recorded for it in
controller_state). Its commands must reproduce the recorded ones. The settings come from the bag's metadata:
the `scenario` record (bags of `simulate`) or the `parameters <namespace>/afsmc_controller`
record (bags of the recorder, which asks the running node for its parameters).

Exit status: 0 when every replayed command is within the tolerance of the recorded one, 1 when
not, 2 for a bag that cannot be replayed (missing, corrupt, a topic of another type than the
graph's, a message that does not decode, no commands, no settings), with a one-line reason.
A bag marked `incomplete` (its recorder ran out of disk) is replayed as far as it goes, and the
summary line says so.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from bisect import bisect_right
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
import yaml
from mcap.exceptions import McapError
from mcap.reader import make_reader

from afsmc_common import contract
from afsmc_common.codec import CdrError, JointStateFields, WindowError, decode_joint_state, decode_window
from afsmc_common.reference_window import ReferenceWindow
from afsmc_common.stamps import time_from_nanoseconds
from afsmc_controller.law import AfsmcConfig, AfsmcController
from pendulum_bag.bag_reader import BagError, check_file
from pendulum_bag.mcap_writer import INCOMPLETE_RECORD
from pendulum_sim.model import PendulumParameters

NAMESPACE = "/" + contract.NAMESPACE
#: the type each replayed topic must hold (name under the namespace -> schema name)
TOPIC_TYPES = {topic.name: topic.type for topic in (contract.JOINT_STATES, contract.COMMAND,
                                                    contract.REFERENCE_WINDOWS, contract.CONTROLLER_STATE)}


@dataclass
class ReplayResult:
    """Recorded and replayed commands delta_l [m] at the answered stamps [ns]."""

    stamps_ns: np.ndarray
    recorded: np.ndarray
    replayed: np.ndarray
    unanswered: int  # measurements the replay could not answer (no reference for their stamp)
    reference_from_controller_state: int = 0  # stamps no recorded window covered
    incomplete: str | None = None  # the bag's `incomplete` reason (a recorder out of disk)

    @property
    def max_difference(self) -> float:
        return float(np.max(np.abs(self.replayed - self.recorded))) if self.recorded.size else math.nan


def controller_from_metadata(metadata: dict[str, dict[str, str]],
                             namespace: str = NAMESPACE) -> tuple[AfsmcConfig, PendulumParameters]:
    """Return the controller settings and nominal model a bag says its controller ran with."""
    node_record = metadata.get(f"parameters {namespace}/afsmc_controller")
    if node_record is not None:
        values = {name: _parameter_value(text) for name, text in node_record.items()}
        config = AfsmcConfig.from_mapping({f.name: values[f.name] for f in fields(AfsmcConfig)
                                           if f.name in values})
        nominal = PendulumParameters.from_mapping(
            {name[len("nominal."):]: value for name, value in values.items() if name.startswith("nominal.")})
        return config, nominal
    scenario_record = metadata.get("scenario", {}).get("yaml")
    if scenario_record:
        from pendulum_experiment.scenario import scenario_from_mapping

        scenario = scenario_from_mapping(yaml.safe_load(scenario_record))
        return scenario.controller, scenario.nominal
    raise BagError("the bag records neither the controller's parameters nor its scenario")


def _parameter_value(text: str):
    """A value of a `parameters <node>` record: JSON for non-strings, the string itself else."""
    try:
        return json.loads(text)
    except ValueError:
        return text


@dataclass
class _Recorded:
    """What a replay reads from a bag: the measurements with their arrival (log) times, the
    commands and the reference the controller recorded by stamp, the windows in log-time order."""

    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    measurements: list[tuple[int, float, float | None]] = field(default_factory=list)
    arrivals: list[int] = field(default_factory=list)
    commands: dict[int, float] = field(default_factory=dict)
    recorded_reference: dict[int, tuple[float, float, float]] = field(default_factory=dict)
    windows: list[tuple[int, ReferenceWindow]] = field(default_factory=list)


def _read_for_replay(path: Path, namespace: str) -> _Recorded:
    """Read the topics of TOPIC_TYPES under `namespace`; BagError naming the file when it
    cannot be read or a topic holds another type."""
    topics = [f"{namespace}/{name}" for name in TOPIC_TYPES]
    expected = {f"{namespace}/{name}": type_name for name, type_name in TOPIC_TYPES.items()}
    read = _Recorded()
    measurements, arrivals, commands = read.measurements, read.arrivals, read.commands
    recorded_reference, windows = read.recorded_reference, read.windows
    try:
        with path.open("rb") as stream:
            reader = make_reader(stream)
            read.metadata.update({record.name: dict(record.metadata) for record in reader.iter_metadata()})
            for schema, channel, message in reader.iter_messages(topics=topics, log_time_order=True):
                type_name = schema.name if schema is not None else "no schema"
                if type_name != expected[channel.topic]:
                    raise BagError(f"{path}: {channel.topic} holds {type_name}, not "
                                   f"{expected[channel.topic]}: not a bag of this graph")
                if channel.topic == topics[2]:
                    windows.append((message.log_time, decode_window(message.data)))
                    continue
                decoded = _joint_state(message.data, channel.topic, message.log_time)
                if channel.topic == topics[3]:
                    signals = dict(zip(decoded.name, decoded.position))
                    recorded_reference.setdefault(decoded.stamp_ns, tuple(
                        signals.get(name, math.nan) for name in ("phi_ref", "phi_dot_ref", "phi_ddot_ref")))
                elif channel.topic == topics[1]:
                    # the first command of a stamp answers it (a stale controller's zero
                    # commands may reuse the stamp of the last sample later)
                    commands.setdefault(decoded.stamp_ns, float(decoded.position[0]))
                else:
                    rate = float(decoded.velocity[0]) if len(decoded.velocity) else None
                    measurements.append((decoded.stamp_ns, float(decoded.position[0]), rate))
                    arrivals.append(message.log_time)
    except (McapError, WindowError, ValueError, IndexError, OSError) as error:
        raise BagError(f"{path}: cannot read it for a replay: {error}") from None
    if not commands:
        raise BagError(f"{path}: no commands recorded on {topics[1]}")
    return read


def replay(path: str | Path, namespace: str = NAMESPACE) -> ReplayResult:
    """Replay the bag at `path` through a fresh controller (see the module docstring)."""
    path = check_file(path)
    read = _read_for_replay(path, namespace)
    metadata, commands, windows = read.metadata, read.commands, read.windows
    config, nominal = controller_from_metadata(metadata, namespace)
    controller = AfsmcController(config, nominal)
    window_times = [log_time for log_time, _ in windows]
    stamps, recorded, replayed = [], [], []
    unanswered = from_controller_state = 0
    last_stamp = None
    for (stamp, phi, phi_dot), arrival in zip(read.measurements, read.arrivals):
        if last_stamp is not None and stamp <= last_stamp:
            continue  # the node answers each stamp once
        window = _covering_window(windows, window_times, arrival, stamp)
        if window is not None:
            reference = window.sample(stamp)
        elif all(math.isfinite(x) for x in read.recorded_reference.get(stamp, (math.nan,))):
            # the bag lacks the window (a recorder that met the reference node late): the
            # reference as the controller recorded it for this stamp
            reference = read.recorded_reference[stamp]
            from_controller_state += 1
        else:
            unanswered += 1
            continue
        out = controller.step(time_from_nanoseconds(stamp), phi, phi_dot, *reference)
        last_stamp = stamp
        if stamp in commands:
            stamps.append(stamp)
            recorded.append(commands[stamp])
            replayed.append(out.delta_l)
    return ReplayResult(np.array(stamps, dtype=np.int64), np.array(recorded), np.array(replayed),
                        unanswered, from_controller_state,
                        metadata.get(INCOMPLETE_RECORD, {}).get("reason"))


def _joint_state(data: bytes, topic: str, log_time: int) -> JointStateFields:
    """Decode one JointState; BagError naming the topic and log time if the bytes are not one."""
    try:
        return decode_joint_state(data)
    except CdrError as error:
        raise BagError(f"{topic}: the message at log time {log_time} ns is not a JointState "
                       f"({error})") from None


def _covering_window(windows, window_times, arrival: int, stamp: int) -> ReferenceWindow | None:
    """The newest window received at or before `arrival` that covers `stamp` (else any later
    one that does: the node waits for a window when none covers a measurement yet)."""
    newest = bisect_right(window_times, arrival)
    for index in range(newest - 1, -1, -1):
        if windows[index][1].covers(stamp):
            return windows[index][1]
    for _, window in windows[newest:]:
        if window.covers(stamp):
            return window
    return None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="replay", description=__doc__.splitlines()[0])
    parser.add_argument("bag", type=Path)
    parser.add_argument("--tolerance", type=float, default=1e-9, help="[m] (default 1e-9)")
    parser.add_argument("--namespace", default=NAMESPACE)
    parser.add_argument("--json", type=Path, default=None, help="write the figures to this file")
    args = parser.parse_args(argv)
    try:
        result = replay(args.bag, args.namespace)
    except (BagError, ValueError) as error:
        print(f"replay: {error}", file=sys.stderr)
        return 2
    difference = result.max_difference
    ok = bool(result.recorded.size) and difference <= args.tolerance
    figures = {"commands_compared": int(result.recorded.size), "unanswered": result.unanswered,
               "reference_from_controller_state": result.reference_from_controller_state,
               "max_abs_difference_m": difference, "tolerance_m": args.tolerance, "ok": ok}
    if result.incomplete:
        figures["incomplete"] = result.incomplete
    note = f" (the bag is incomplete: {result.incomplete})" if result.incomplete else ""
    print(f"replay {args.bag}: {figures['commands_compared']} commands compared, "
          f"max |replayed - recorded| = {difference:.3g} m (tolerance {args.tolerance:g} m): "
          f"{'reproduced' if ok else 'NOT reproduced'}{note}")
    if args.json is not None:
        args.json.write_text(json.dumps(figures, indent=2) + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
