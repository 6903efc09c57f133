"""A graph run's rows and figures: from the recorded messages to what `simulate` writes (no ROS).

bringup's run yields a `Recording`: the run's own serialized messages by sample stamp [ns], and
their receive times. With a bag the recording is read from DIR/run.mcap after the run
(`recording_from_bag`: the recorder's log time is each message's receive time); without one
(--no-bag) bringup's own node fills it while the run goes (`RunStreams.offer`). Either way each
topic goes through a SampleStream over the run's sample times (graph_identity), so only the
run's own stream enters the rows: a topic on which the census saw a publisher that is not the
run's is *shared*, and then only the stream's next sample time is taken.

`assemble_rows` turns the recording into trajectory.csv's rows (the columns of `simulate`),
`latency_figures` the receive times into the recorder's view of the answer time,
`command_accounting` the nodes' exit counters and the bag into the commands' count.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from afsmc_common.codec import CdrError, WindowError, decode_joint_state, decode_window, header_stamp_ns
from afsmc_common.processes import ChildProcess
from afsmc_common.stamps import time_from_nanoseconds

from .closed_loop import COLUMNS
from .graph_identity import SampleStream
from .launch_plan import CONTROLLER, PLANT, BringupError

#: the controller_state signals a trajectory row takes, by trajectory column
STATE_SIGNALS = {"phi_ref": "phi_ref", "phi_dot_ref": "phi_dot_ref", "phi_ddot_ref": "phi_ddot_ref",
                 "delta_l": "delta_l", "s": "s", "p_hat": "p_hat"}
#: the recorded topics by key (the names in graph.json's counts), relative to the namespace
STREAM_TOPICS = {"joint_states": "joint_states", "true_state": "true_state",
                 "controller_state": "controller_state", "command": "command", "reference": "reference"}


@dataclass
class Recording:
    """What was received of the run's own streams: serialized messages by stamp [ns], and
    receive times [ns]; what was kept out of them, counted by topic."""

    joint_states: dict[int, bytes] = field(default_factory=dict)
    #: the plant's true_state by stamp (runs with a sensor model: the rows' phi, phi_dot)
    true_state: dict[int, bytes] = field(default_factory=dict)
    controller_state: dict[int, bytes] = field(default_factory=dict)
    commands: dict[int, bytes] = field(default_factory=dict)
    received_ns: dict[int, int] = field(default_factory=dict)
    command_received_ns: dict[int, int] = field(default_factory=dict)
    #: reference windows that came while the run's reference node was the topic's one publisher
    references: list[bytes] = field(default_factory=list)
    #: windows that came while another publisher was on the topic (whose they are is unknown)
    shared_references: list[bytes] = field(default_factory=list)
    latest_stamp_ns: int | None = None
    #: messages too short for a header stamp, by topic
    malformed: dict[str, int] = field(default_factory=dict)
    #: messages kept out of the run's streams (SampleStream: foreign), by topic
    foreign: dict[str, int] = field(default_factory=dict)
    #: sample times of the run that came twice with different values while another publisher
    #: was on the topic, by topic: which copy is the run's cannot be told
    ambiguous: dict[str, list[int]] = field(default_factory=dict)


def stale_restatement(data: bytes) -> bool:
    """True for a controller_state that the controller sent while stale (signal stale = 1): the
    watchdog's re-send of the last answered stamp, not an answer."""
    try:
        msg = decode_joint_state(data)
        return "stale" in msg.name and msg.position[msg.name.index("stale")] == 1.0
    except (CdrError, IndexError):
        return False


class RunStreams:
    """The run's streams of stamped samples (SampleStream per topic) filling one Recording."""

    def __init__(self, stamps: Sequence[int]) -> None:
        self.recording = rec = Recording()
        self.streams = {"joint_states": SampleStream(stamps, rec.joint_states),
                        "true_state": SampleStream(stamps, rec.true_state),
                        "controller_state": SampleStream(stamps, rec.controller_state,
                                                         restatement=stale_restatement),
                        "command": SampleStream(stamps, rec.commands)}

    def offer(self, key: str, data: bytes, shared: Callable[[str], bool], received_ns: int) -> str:
        """File one message of topic `key` received at `received_ns`; return what it was
        (SampleStream.offer's outcome, or "malformed", or "window"). `shared(key)`: the topic
        may carry a publisher that is not the run's. The controller's answers are taken in
        order also while joint_states is shared (it may answer a foreign measurement)."""
        rec = self.recording
        if key == "reference":
            (rec.shared_references if shared(key) else rec.references).append(data)
            return "window"
        try:
            stamp = header_stamp_ns(data)
        except ValueError:
            rec.malformed[key] = rec.malformed.get(key, 0) + 1
            return "malformed"
        answer = key in ("controller_state", "command")
        stream = self.streams[key]
        outcome = stream.offer(stamp, data, shared(key),
                               shared(key) or shared("joint_states") if answer else None)
        if outcome == "foreign":
            rec.foreign[key] = stream.foreign
            if stream.ambiguous:
                rec.ambiguous[key] = stream.ambiguous
        elif outcome == "sample" and key == "joint_states":
            rec.received_ns[stamp] = received_ns
            rec.latest_stamp_ns = stream.newest
        elif outcome == "sample" and key == "command":
            rec.command_received_ns[stamp] = received_ns
        return outcome


def recording_from_bag(path: Path, namespace: str, stamps: Sequence[int],
                       shared_keys: Iterable[str]) -> Recording:
    """The run's Recording from the bag at `path`, in the order the recorder received the
    messages; `shared_keys`: the topics on which the census saw a publisher not of the run.
    BringupError if the bag cannot be read."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    prefix = namespace.rstrip("/")
    keys = {f"{prefix}/{topic}": key for key, topic in STREAM_TOPICS.items()}
    shared = frozenset(shared_keys)
    streams = RunStreams(stamps)
    try:
        with open(path, "rb") as handle:
            for _, channel, message in make_reader(handle).iter_messages(topics=list(keys),
                                                                        log_time_order=True):
                streams.offer(keys[channel.topic], bytes(message.data), shared.__contains__,
                              message.log_time)
    except (OSError, McapError, ValueError) as error:
        raise BringupError(f"cannot read the run's rows from the bag {path}: {error}") from None
    return streams.recording


def reference_table(references: Sequence[bytes]) -> dict[int, tuple[float, float, float]]:
    """Return {sample time [ns]: (phi_d, phi_dot_d, phi_ddot_d)} from streamed reference windows
    (a window that cannot be decoded is left out)."""
    table: dict[int, tuple[float, float, float]] = {}
    for data in references:
        try:
            window = decode_window(data)
        except WindowError:  # a malformed window is none of the run's
            continue
        table.update(zip(window.times_ns, zip(window.phi, window.phi_dot, window.phi_ddot)))
    return table


def agreed_references(references: Sequence[bytes]) -> dict[int, tuple[float, float, float]]:
    """Return the sample times on which every one of `references` that holds them agrees
    (windows of unknown origin: only what no window contradicts is taken)."""
    agreed: dict[int, tuple[float, float, float]] = {}
    contradicted: set[int] = set()
    for data in references:
        for stamp, value in reference_table([data]).items():
            if agreed.setdefault(stamp, value) != value:
                contradicted.add(stamp)
    return {stamp: value for stamp, value in agreed.items() if stamp not in contradicted}


@dataclass
class Rows:
    """The rows of trajectory.csv and what could not be filled."""

    data: np.ndarray
    missing_states: list[int]
    missing_controller: list[int]
    #: samples whose reference no recorded window holds (rows that take it from the windows)
    missing_reference: list[int] = field(default_factory=list)


def _decoded(data: bytes | None):
    """The JointState fields in `data`, or None if absent, not decodable or without position."""
    if data is None:
        return None
    try:
        msg = decode_joint_state(data)
    except CdrError:
        return None
    return msg if len(msg.position) else None


class _Signals:
    """The row's columns of a controller_state, by its signal names (checked once per names)."""

    def __init__(self) -> None:
        self.indexes: dict[tuple[str, ...], dict[str, int]] = {}

    def of(self, cs) -> dict[str, float] | None:
        names = cs.name
        if names not in self.indexes:
            self.indexes[names] = {name: i for i, name in enumerate(names)}
            absent = sorted(set(STATE_SIGNALS.values()) - set(self.indexes[names]))
            if absent:
                raise BringupError(f"controller_state lacks the signals {absent}; has {list(names)}")
        if len(cs.position) != len(names):  # not the controller's: a row without its signals
            return None
        index = self.indexes[names]
        return {col: cs.position[index[sig]] for col, sig in STATE_SIGNALS.items()}


def assemble_rows(recording: Recording, stamps: Sequence[int], controller: bool,
                  reference: bool, delay_periods: int = 0, true_state: bool = False) -> Rows:
    """Return one row per sample stamp: joint_states(t_k) + controller_state(t_k), as `simulate`.

    Without a controller the row carries delta_l = 0 and NaN for s and p_hat (as `simulate`), and
    the reference, if any, from the streamed windows. With a sensor model (`true_state`) the
    state comes from the plant's true_state(t_k); with a measurement delay of d periods the
    command and signals of row k answer the measurement of t_k-d (controller_state(t_k-d):
    what the controller sent at step k), rows k < d hold the zero the plant stepped on with
    (s and p_hat NaN, as `simulate`), and the reference at t_k comes from the streamed windows.
    """
    nan = math.nan
    rows = Rows(np.empty((0, len(COLUMNS))), [], [], [])
    windows = reference and (not controller or delay_periods > 0)
    table = {}
    if windows:  # the run's own windows first, then what the windows of unknown origin agree on
        table = agreed_references(recording.shared_references)
        table.update(reference_table(recording.references))
    states = recording.true_state if true_state else recording.joint_states
    signals = _Signals()
    found = []
    for k, stamp in enumerate(stamps):
        state = _decoded(states.get(stamp))
        if state is None:  # not recorded, not decodable, or no position: a row without its state
            rows.missing_states.append(stamp)
            continue
        head = (time_from_nanoseconds(stamp), state.position[0],
                state.velocity[0] if len(state.velocity) else nan)
        if windows and stamp not in table:
            rows.missing_reference.append(stamp)
        elif controller and k < delay_periods:  # the delay line filling: nothing to answer yet
            found.append((*head, *table[stamp], 0.0, nan, nan))
        elif controller:
            answered = stamps[k - delay_periods]
            cs = _decoded(recording.controller_state.get(answered))
            values = signals.of(cs) if cs is not None else None
            if values is None:
                rows.missing_controller.append(answered)
                continue
            ref = (table[stamp] if windows else
                   (values["phi_ref"], values["phi_dot_ref"], values["phi_ddot_ref"]))
            found.append((*head, *ref, values["delta_l"], values["s"], values["p_hat"]))
        else:
            found.append((*head, *(table[stamp] if reference else (nan, nan, nan)), 0.0, nan, nan))
    rows.data = np.array(found, dtype=float).reshape(-1, len(COLUMNS))
    return rows


def latency_figures(recording: Recording, stamps: Sequence[int], control_period: float,
                    measured_at: str) -> dict:
    """Wall-clock answer time seen by a recorder beside the plant: receipt of joint_states(t_k)
    to receipt of command(t_k), both in the recorder's process [s]; a period is late when that
    exceeds the period.

    This is a probe beside the plant, not the plant's own figure: it leaves out the plant-to-
    recorder delivery of the state and adds the controller-to-recorder delivery of the command.
    """
    answer = [recording.command_received_ns[s] - recording.received_ns[s] for s in stamps
              if s in recording.command_received_ns and s in recording.received_ns]
    unanswered = sum(1 for s in stamps if s not in recording.command_received_ns)
    values = np.array(answer, dtype=float) * 1e-9
    if values.size == 0:
        return {"samples": 0, "unanswered": unanswered}
    late = int(np.sum(values > control_period)) + unanswered
    return {
        "measured_at": measured_at,
        "samples": int(values.size),
        "unanswered": unanswered,
        "median": float(np.median(values)),
        "p99": float(np.percentile(values, 99)),
        "max": float(np.max(values)),
        "late_share": late / (values.size + unanswered),
        "control_period": control_period,
    }


def loop_rate(recording: Recording, stamps: Sequence[int]) -> tuple[float, float]:
    """(steps per wall second, wall s) of the loop from sample 1 on (sample 0 waits for the
    graph), by the receive times of joint_states."""
    received = [s for s in stamps[1:] if s in recording.received_ns]
    wall = ((recording.received_ns[received[-1]] - recording.received_ns[received[0]]) * 1e-9
            if len(received) > 1 else 0.0)
    return ((len(received) - 1) / wall if wall > 0 else math.nan), wall


#: wall time [s] at a realtime run's start that `late_share_after_warmup` leaves out (the
#: bare ping-pong of bench/graph.py counts from 0.5 s on too)
LATENCY_WARMUP = 0.5


def plant_latency(report: Mapping | None, control_period: float) -> dict:
    """Latency figures [s] from the plant's counters (its `exit` status event): the plant
    measures where it can be measured, from publishing t_k to receiving the command stamped
    t_k, in its own process."""
    if not report or report.get("latency_median") is None:
        return {"measured_at": "pendulum_sim (no latency in its counters)"}
    steps = max(int(report["steps"]), 1)
    figures = {"measured_at": "pendulum_sim (publishing t_k -> receiving its command)",
               "median": report["latency_median"], "p99": report["latency_p99"],
               "late_periods": report["late_periods"], "periods": steps,
               "late_share": report["late_periods"] / steps, "control_period": control_period}
    late_steps = report.get("late_steps")
    warmup = round(LATENCY_WARMUP / control_period)
    if isinstance(late_steps, list) and len(late_steps) == report["late_periods"] and steps > warmup:
        # the same figure without the first LATENCY_WARMUP s (a benchmark's floor leaves them out)
        late = sum(1 for step in late_steps if step >= warmup)
        figures.update(warmup=LATENCY_WARMUP, late_share_after_warmup=late / (steps - warmup))
    return figures


def format_latency(latency: dict) -> str:
    """Return the summary lines of the realtime latency figures (plant first, then the probe)."""
    lines = []
    for key, label in (("plant", "command latency"), ("probe", "  seen by the recorder")):
        figures = latency.get(key) or {}
        if "median" not in figures:
            lines.append(f"  {label:20s} n/a ({figures.get('measured_at', 'not measured')})")
            continue
        lines.append(f"  {label:20s} median {figures['median'] * 1e3:.3f} ms, "
                     f"p99 {figures['p99'] * 1e3:.3f} ms, late {100 * figures['late_share']:.3f} % "
                     f"of periods ({figures['measured_at']})")
    return "\n".join(lines)


def bag_message_count(path: Path, topic: str) -> int | None:
    """Messages on `topic` in the MCAP file at `path` (its summary's statistics, or a scan of a
    file without one), None if it cannot be read."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as handle:
            reader = make_reader(handle)
            summary = reader.get_summary()
            if summary is not None and summary.statistics is not None:
                ids = [cid for cid, channel in summary.channels.items() if channel.topic == topic]
                return sum(summary.statistics.channel_message_counts.get(cid, 0) for cid in ids)
            handle.seek(0)
            return sum(1 for _ in make_reader(handle).iter_messages(topics=[topic]))
    except Exception:  # noqa: BLE001 - an unreadable bag is reported as such, not raised
        return None


def _exit_count(process: ChildProcess | None, counter: str) -> int | None:
    event = process.last_event("exit") if process is not None else None
    value = event.get(counter) if event is not None else None
    return int(value) if isinstance(value, (int, float)) else None


def command_accounting(processes: Mapping[str, ChildProcess], bag: Path | None, namespace: str) -> dict:
    """Compare the commands the controller published (its `exit` status event; the plant's
    count of commands received when the controller did not stop cleanly) with those in the bag.

    Returns {"published", "received_by_plant", "in_bag", "missing"} (None where unknown):
    missing = (published, else received_by_plant) - in_bag, at least 0.
    """
    published = _exit_count(processes.get(CONTROLLER), "commands")
    received = _exit_count(processes.get(PLANT), "commands_received")
    topic = f"{namespace.rstrip('/')}/command"
    in_bag = bag_message_count(bag, topic) if bag is not None and bag.is_file() else None
    sent = published if published is not None else received
    missing = max(0, sent - in_bag) if sent is not None and in_bag is not None else None
    return {"published": published, "received_by_plant": received, "in_bag": in_bag, "missing": missing}


def format_commands(commands: dict) -> str:
    """One clause on whether the bag holds every command (see `command_accounting`)."""
    in_bag, published, received = commands["in_bag"], commands["published"], commands["received_by_plant"]
    if in_bag is None:
        return "the bag's command count is unknown (no readable bag)"
    if published is not None:
        source = f"the {published} commands the controller published"
    elif received is not None:
        source = f"the {received} commands the plant received (the controller left no count)"
    else:
        return f"the bag holds {in_bag} commands (neither the controller nor the plant left a count)"
    if not commands["missing"]:
        return f"the bag holds all {source}"
    return f"the bag holds {in_bag} of {source}: {commands['missing']} are not in it"


def plant_counters(plant: ChildProcess | None) -> dict | None:
    """The plant's counters as it stopped (its `exit` event, else its `finished` one), or None."""
    if plant is None:
        return None
    event = plant.last_event("exit") or plant.last_event("finished")
    if event is None:
        return None
    return {k: v for k, v in event.items() if k not in ("event", "wall", "pid")}

