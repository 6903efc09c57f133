"""`bringup`: run a scenario on the ROS 2 graph and write what `simulate` writes.

    bringup --scenario NAME|FILE --duration S --mode lockstep|realtime --out DIR [--domain-id ID|auto]

Starts the plant, controller and reference nodes as separate processes (the executables that
`ros2 run afsmc_pendulum <exe>` starts), each with a parameters file made from the scenario, waits
until the graph has discovered itself, records `joint_states` and `controller_state` until the
plant's time reaches t0 + duration, stops every process (SIGINT, then SIGTERM, then SIGKILL, to
each node's own process group) and writes DIR/trajectory.csv and DIR/metrics.json with exactly
the columns and keys of `simulate`: one row per sample t_k = joint_states(t_k) (t, phi, phi_dot)
+ controller_state(t_k) (phi_ref, phi_dot_ref, phi_ddot_ref, delta_l, s, p_hat). With a sensor
model joint_states carries the measurement, so the plant also publishes its true state on
`true_state` and the row takes (t, phi, phi_dot) from true_state(t_k); with a measurement delay
of d periods the row's delta_l, s and p_hat are those of controller_state(t_k-d) (what the
controller sent at step k, as in `simulate`) and its reference comes from the streamed windows. DIR also
receives the scenario, the parameters files, the nodes' logs, nodes.json (executables, command
lines, pids), graph.json (loop rate, the plant's counters) and, in realtime, latency.json.

Recording: unless --no-bag, the `recorder` executable starts before the nodes, subscribed to every
topic of the contract (`recorder --contract`), and writes DIR/run.mcap (rosbag2-compatible MCAP
with the scenario, bringup's settings and every node's parameters as metadata); it is stopped
last, once the nodes are quiet, so the bag holds the whole run. `report DIR/run.mcap` draws it.
With `--foxglove PORT` the recorder also serves the run live to Foxglove (docs/live_view.md).

Start order: the recorder; then the plant and the controller; the reference last, once the recorder's
subscriptions are matched to them (true_state, found by the recorder's discovery, too). The
controller sends nothing until it has a reference and the plant does not step before the first
command (a delayed sensor's first d periods excepted, whose true states it re-sends with the
first measurement until the run starts), so no sample of the run goes unrecorded. A scenario
without a controller starts no controller node: bringup then answers each sample with
delta_l = 0 (the uncontrolled plant of `simulate`).

Modes (docs/architecture.md): `lockstep` reproduces `simulate` sample for sample; `realtime` runs
the plant on its wall-clock timer (delta_l in a row is the controller's answer to that sample,
or to t_k-d with a delayed sensor, which the plant applies from when it arrives), and bringup
reports the command latency that the plant measured (publishing t_k -> receiving its command)
beside its own probe.

A node that dies once the loop runs (a killed plant, say) ends the run with status 1, but with
a bag recording not at once: the others stay up BAG_DRAIN_TIME s more, as they would beside a
rig whose driver died, so the bag records their reaction (the controller's watchdog commanding
delta_l = 0) and is closed whole; no trajectory.csv is written for the cut run. Without a bag
(--no-bag), or when the recorder itself died, bringup stops at once. The nodes stop in the
order of the loop's data (the controller first, then the others, the recorder last), and
bringup then counts the commands: the controller's own count (its exit summary; the plant's
count of commands received when the controller was killed) against the bag's. Its last line
(and graph.json, "commands") says whether the bag holds them all or how many are not in it. A
dead node is named with the one line that says why (what it printed under its own name, say
"recorder: disk full ...", else its last ERROR/FATAL line, else the exception of a traceback).

One graph per domain (pendulum_experiment.graph_identity): bringup holds this machine's lock of its
ROS domain for the whole run, so a second bringup on the same domain refuses at once (status 3)
and names the first; `--domain-id auto` takes a free one of 1..100 instead. From before its
first node starts, bringup's own node also watches the domain: a node in its namespace that it
did not start, seen before the loop runs, makes it refuse (status 3, no results, no bag); a
node of one of its nodes' names, or a foreign publisher of `command`, that appears while the
loop runs marks the run corrupted (status 3, no trajectory.csv or metrics.json; graph.json and
the bag say what happened). A publisher of the other loop topics from a node of another name
(another namespace, say) is reported, not fatal: bringup's rows take only the run's own samples
(GraphRecorder), and graph.json counts what it kept out. Messages too short for a header stamp
are counted as malformed, never raised.

Exit status: 0 done; 1 a node died, the graph did not come up, the run stalled or lost samples;
2 bad arguments or a scenario the nodes cannot run (e.g. a sensor model the plant node lacks);
3 another graph on the ROS domain (refused before the loop ran, or corrupted while it ran);
128 + signal number when SIGINT / SIGTERM / SIGHUP stopped it, also during the drain after the
last sample (every node is stopped first, the bag closed whole, no results written).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from afsmc_common import contract
from afsmc_common.codec import header_stamp_ns
from afsmc_common.paths import PACKAGE
from afsmc_common.stamps import time_from_nanoseconds

from .closed_loop import COLUMNS, compute_metrics, write_metrics, write_trajectory
from .graph_identity import (
    AUTO_DOMAIN_IDS,
    DomainBusy,
    DomainLock,
    Endpoint,
    GraphCensus,
    SampleStream,
    claim_free_domain,
    fully_qualified,
    lock_domain,
    owner_text,
    parse_domain_id,
)
from .scenario import Scenario, ScenarioError, load_scenario
from .simulate_cli import default_run_dir, format_summary

LOG = logging.getLogger(__name__)

PLANT, CONTROLLER, REFERENCE = "pendulum_sim", "afsmc_controller", "orbit_reference"
BAG_RECORDER = "recorder"
#: wall time [s] the nodes stay up after the run so that the bag's recorder catches up
BAG_DRAIN_TIME = 3.0
#: the node of `recorder` that holds its subscriptions (pendulum_bag.recorder)
BAG_RECORDER_SUBSCRIBER = "pendulum_recorder_subscriptions"
#: executable (console script) of each process, as `ros2 run afsmc_pendulum <exe>` names it
EXECUTABLES = {PLANT: "pendulum_sim", CONTROLLER: "afsmc_controller", REFERENCE: "orbit_reference",
               BAG_RECORDER: "recorder"}
JOINT_NAME, ACTUATOR_NAME = contract.JOINT_NAME, contract.ACTUATOR_NAME
#: the controller_state signals a trajectory row takes, by trajectory column
STATE_SIGNALS = {"phi_ref": "phi_ref", "phi_dot_ref": "phi_dot_ref", "phi_ddot_ref": "phi_ddot_ref",
                 "delta_l": "delta_l", "s": "s", "p_hat": "p_hat"}
#: reference window streamed ahead of the current time [s] and its publish period [s]: the
#: reference node may fall up to window - period = 1.75 s of plant time behind (0.6 s of wall time
#: at 3000 lockstep steps/s) before the controller runs out of reference, for 8000 points per
#: second of plant time (its default 1 s / 0.1 s: 0.9 s for 10000)
REFERENCE_WINDOW, REFERENCE_PUBLISH_PERIOD = 2.0, 0.25

#: the node name the graph gives an endpoint whose node it does not know yet (rmw's)
UNKNOWN_NODE_NAME = "_NODE_NAME_UNKNOWN_"
#: wall time [s] between two reviews of the graph (GraphWatch) while bringup waits or runs
CENSUS_PERIOD = 0.25

EXIT_ERROR, EXIT_USAGE, EXIT_CONFLICT = 1, 2, 3
#: what to do when another graph shares the domain (the end of bringup's conflict messages)
CONFLICT_ADVICE = ("Give each graph a ROS domain of its own: set another ROS_DOMAIN_ID "
                   "(e.g. ROS_DOMAIN_ID=42 bringup ...) or pass --domain-id auto")


class BringupError(RuntimeError):
    """A run that cannot start or complete; the message is the one line the user sees."""


class NodeExited(BringupError):
    """A node of the graph exited by itself (or was killed) while the graph ran."""

    def __init__(self, message: str, node: str) -> None:
        super().__init__(message)
        self.node = node


class NodeDiedInRun(NodeExited):
    """A node died once the loop ran; the others ran on while the bag recorded their reaction."""


class GraphConflict(BringupError):
    """Another graph shares the ROS domain (exit status 3): seen before the loop ran (`running`
    False: the run refused), or joined while it ran (the run is corrupted, no results)."""

    def __init__(self, message: str, domain_id: int, running: bool) -> None:
        super().__init__(message)
        self.domain_id, self.running = domain_id, running


class UnsupportedScenario(BringupError):
    """A scenario setting that no node of the graph takes; `simulate` runs it offline."""


class Interrupted(BringupError):
    """SIGINT, SIGTERM or SIGHUP reached bringup; `signum` says which."""

    def __init__(self, signum: int, message: str) -> None:
        super().__init__(message)
        self.signum = signum


# --- scenario -> parameters --------------------------------------------------------------------

@dataclass(frozen=True)
class RunOptions:
    """How bringup runs a scenario (command-line options, SI units, wall times in s)."""

    mode: str = "lockstep"
    namespace: str = "/" + contract.NAMESPACE
    lockstep_timeout: float = 2.0
    real_time_factor: float = 0.0
    graph_timeout: float = 60.0
    stall_timeout: float = 20.0
    stop_timeout: float = 5.0
    realtime_priority: int = 0
    loop_cpu: int = -1  # the CPU plant and controller are pinned to (-1: any)
    bag: bool = True  # record every topic to DIR/run.mcap with the `recorder` executable
    record: bool = True  # bringup records joint_states and controller_state itself
    recorder_args: tuple[str, ...] = ()  # more options of the `recorder` (the live view's)


REQUIRED = object()  # marks a parameter every node of the contract must declare


def _node_tables() -> dict[str, dict]:
    """Return {node name: {parameter name: ParameterSpec}}: what each node declares."""
    from afsmc_controller.node_parameters import PARAMETERS as controller_table
    from pendulum_sim.node_parameters import PARAMETERS as plant_table
    from upo_planner.node_parameters import PARAMETERS as reference_table
    return {name: {spec.name: spec for spec in table}
            for name, table in ((PLANT, plant_table), (CONTROLLER, controller_table),
                                (REFERENCE, reference_table))}


def _typed(kind: str, value: Any) -> Any:
    """Return `value` as the ROS parameter type `kind` (a params file is typed by its text)."""
    if kind == "double":
        return float(value)
    if kind == "int":
        return int(value)
    if kind == "double_array":
        return [float(v) for v in value]
    if kind == "bool":
        return bool(value)
    return str(value)


def _wanted_parameters(scenario: Scenario, duration: float, options: RunOptions) -> dict[str, dict]:
    """Return {node: {parameter: (value, default)}}; default is REQUIRED for the contract's own
    parameters, else the value that means "not used" (a node that does not declare such a
    parameter can still run the scenario when the scenario leaves it at that value)."""
    from afsmc_controller.law import AfsmcConfig
    from afsmc_controller.node_parameters import controller_parameters
    from pendulum_sim.node_parameters import plant_parameters, rig_model_defaults
    from upo_planner.node_parameters import reference_parameters

    plant = scenario.plant
    unused = rig_model_defaults(plant)
    wanted = {PLANT: {name: (value, unused.get(name, REQUIRED))
                      for name, value in plant_parameters(plant).items()}}
    # the run starts once everyone who must hear it from its first sample listens: the
    # controller, bringup's own recording (it also drives a controller-less plant) and the bag
    listeners = (int(scenario.controller_enabled) + int(options.bag)
                 + int(options.record or not scenario.controller_enabled))
    wanted[PLANT].update({
        "mode": (options.mode, REQUIRED), "lockstep_timeout": (options.lockstep_timeout, REQUIRED),
        "real_time_factor": (options.real_time_factor, REQUIRED), "duration": (duration, REQUIRED),
        "joint_name": (JOINT_NAME, REQUIRED), "actuator_name": (ACTUATOR_NAME, REQUIRED),
        "wait_for_subscribers": (listeners, 0), "realtime_priority": (options.realtime_priority, 0),
        "pin_cpu": (options.loop_cpu, -1)})
    if not plant.sensor.ideal:
        # simulate's rows hold the true state at t_k; with a sensor model joint_states carries the
        # measurement (quantised, noisy, delayed, maybe without rate): the rows then come from
        # the plant's true_state, which bringup's recording and the bag hear from the first sample
        wanted[PLANT]["publish_true_state"] = (True, False)
        wanted[PLANT]["wait_for_true_state_subscribers"] = (int(options.bag) + int(options.record), 0)
    if scenario.controller_enabled:
        gains = AfsmcConfig().as_dict()  # a gain at its default needs no declaration
        wanted[CONTROLLER] = {name: (value, gains.get(name, REQUIRED)) for name, value
                              in controller_parameters(scenario.controller, scenario.nominal).items()}
        wanted[CONTROLLER].update({"joint_name": (JOINT_NAME, REQUIRED),
                                   "actuator_name": (ACTUATOR_NAME, REQUIRED),
                                   "realtime_priority": (options.realtime_priority, 0),
                                   "pin_cpu": (options.loop_cpu, -1)})
    if scenario.reference is not None:
        try:
            reference = reference_parameters(scenario.spec["reference"])
        except ValueError as error:
            raise UnsupportedScenario(f"scenario {scenario.name}: {error} (simulate runs it "
                                      "offline)") from None
        # the first window waits for everyone who must hear the whole run: the controller, the
        # bag's recorder, bringup's own recording (bringup's own takes the rows' reference from
        # the windows without a controller, or with a delayed sensor)
        waiting = (int(scenario.controller_enabled) + int(options.bag)
                   + int(not scenario.controller_enabled or plant.sensor.delay_periods > 0))
        wanted[REFERENCE] = {**{name: (value, REQUIRED) for name, value in reference.items()},
                             "window": (REFERENCE_WINDOW, REQUIRED),
                             "publish_period": (REFERENCE_PUBLISH_PERIOD, REQUIRED),
                             "sample_period": (scenario.timing.control_period, REQUIRED),
                             "joint_name": (JOINT_NAME, REQUIRED), "wait_for_subscribers": (waiting, 0)}
    return wanted


def node_parameters(scenario: Scenario, duration: float, options: RunOptions) -> dict[str, dict]:
    """Return {node name: ROS parameters} for the nodes the scenario needs.

    The plant takes the true parameters, disturbance, initial state and time base; the controller
    its AfsmcConfig and the nominal model; the reference its type and options, sampled at the
    control period so that the controller finds the reference at every sample time exactly.
    A disabled controller starts no controller node; no reference starts no reference node.
    Values are typed after each node's parameter table; a scenario setting that a node does not
    declare (e.g. a sensor model the plant node lacks) raises BringupError naming it, rather than
    running a graph that differs from `simulate`. Controller and reference run on sim time, and
    the controller subscribes joint_states reliably (its default, best effort, is for drivers).
    """
    tables = _node_tables()
    params: dict[str, dict] = {}
    unsupported: list[str] = []
    for node, wanted in _wanted_parameters(scenario, duration, options).items():
        table = tables[node]
        values: dict[str, Any] = {}
        for name, (value, default) in wanted.items():
            spec = table.get(name)
            if spec is not None:
                values[name] = _typed(spec.kind, value)
            elif default is REQUIRED:
                unsupported.append(f"{node} declares no parameter {name}")
            elif _plain(value) != _plain(default):
                unsupported.append(f"{node} has no parameter {name} (scenario: {_plain(value)!r})")
        if node != PLANT:
            values["use_sim_time"] = True
        if node == CONTROLLER:  # a sample lost to a best-effort reader would end determinism
            values["joint_states_reliability"] = "reliable"
        params[node] = values
    if unsupported:
        raise UnsupportedScenario(f"scenario {scenario.name} cannot run on the graph: "
                                  + "; ".join(unsupported) + " (simulate runs it offline)")
    return params


def _plain(value: Any) -> Any:
    return [float(v) for v in value] if isinstance(value, (tuple, list)) else value


def write_params_file(path: Path, node_name: str, namespace: str, parameters: dict) -> Path:
    """Write a `--params-file` for one node, keyed by its fully qualified name."""
    fqn = f"{namespace.rstrip('/')}/{node_name}"
    path.write_text(yaml.safe_dump({fqn: {"ros__parameters": parameters}}, sort_keys=False))
    return path


def find_executable(name: str, package: str = PACKAGE) -> Path:
    """Return lib/<package>/<name> under the package's ament prefix, as `ros2 run` finds it."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_prefix
    except ImportError as error:  # pragma: no cover - ament_index_python ships with rclpy
        raise BringupError(f"cannot look up executables: {error}") from None
    try:
        prefix = Path(get_package_prefix(package))
    except (PackageNotFoundError, ValueError) as error:
        raise BringupError(f"package {package} not found ({error}); build it with colcon and put its "
                           "install prefix on AMENT_PREFIX_PATH") from None
    path = prefix / "lib" / package / name
    if not (path.is_file() and os.access(path, os.X_OK)):
        raise BringupError(f"no executable {name} in {path.parent} (is the package built and installed?)")
    return path


# --- processes -----------------------------------------------------------------------------------

def package_python_path(package: str = PACKAGE) -> Path | None:
    """Return the package's installed site-packages (what sourcing its setup script puts first on
    PYTHONPATH, and what its console scripts need to find their entry points), if it exists."""
    try:
        from ament_index_python.packages import get_package_prefix
        prefix = Path(get_package_prefix(package))
    except Exception:  # not installed: find_executable says so
        return None
    path = prefix / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    return path if path.is_dir() else None


def child_environment(base: dict[str, str] | None = None) -> dict[str, str]:
    """Return the nodes' environment: LOCALHOST discovery unless the user chose a range, and the
    package's site-packages on PYTHONPATH as in a sourced workspace."""
    env = dict(os.environ if base is None else base)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["PYTHONUNBUFFERED"] = "1"
    site = package_python_path()
    paths = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    if site is not None and str(site) not in paths:
        env["PYTHONPATH"] = os.pathsep.join([str(site), *paths])
    return env


@dataclass
class NodeProcess:
    """One node as its own process group (so a terminal's Ctrl-C reaches bringup alone, and
    bringup stops the node), its output in `log_path`. Where util-linux `setpriv` exists the node
    also gets SIGTERM from the kernel if bringup itself dies without stopping it (SIGKILL)."""

    name: str
    command: list[str]
    log_path: Path
    process: subprocess.Popen | None = field(default=None, repr=False)

    def start(self, env: dict[str, str]) -> None:
        setpriv = shutil.which("setpriv")
        if setpriv is not None:  # it sets the parent-death signal, then execs the node (same pid)
            self.command = [setpriv, "--pdeathsig", "TERM", "--", *self.command]
        with open(self.log_path, "wb") as log:
            self.process = subprocess.Popen(self.command, stdin=subprocess.DEVNULL, stdout=log,
                                            stderr=subprocess.STDOUT, env=env, start_new_session=True)

    @property
    def pid(self) -> int | None:
        return self.process.pid if self.process is not None else None

    def returncode(self) -> int | None:
        return None if self.process is None else self.process.poll()

    def signal_group(self, signum: int) -> None:
        if self.process is None or self.process.poll() is not None:
            return
        try:
            os.killpg(self.process.pid, signum)
        except ProcessLookupError:
            pass

    def reason(self) -> str:
        """The one line that says why the process ended, from its log: the last line it wrote
        under its own name ("recorder: disk full ..."), else the last ERROR or FATAL log line,
        else the exception of the last traceback, else the last line."""
        try:
            raw = [ln.rstrip() for ln in self.log_path.read_text(errors="replace").splitlines() if ln.strip()]
        except OSError:
            return ""
        command = self.command[self.command.index("--") + 1:] if "--" in self.command else self.command
        executable = Path(command[0]).name if command else self.name
        for prefixes in ((f"{executable}: ", f"{self.name}: "), ("[FATAL]", "[ERROR]")):
            own = [ln for ln in raw if ln.startswith(prefixes)]
            if own:
                return own[-1]
        tracebacks = [i for i, ln in enumerate(raw) if ln.startswith("Traceback (most recent call last)")]
        if tracebacks:
            after = [ln for ln in raw[tracebacks[-1] + 1:] if not ln[:1].isspace()]
            if after:
                return after[0] + " (traceback in the log)"
        return raw[-1].strip() if raw else ""

    def last_log_line(self) -> str:
        try:
            lines = [ln for ln in self.log_path.read_text(errors="replace").splitlines() if ln.strip()]
        except OSError:
            return ""
        return lines[-1].strip() if lines else ""


def stop_processes(processes: Sequence[NodeProcess], timeout: float = 5.0) -> dict[str, int | None]:
    """Stop every process: SIGINT, then SIGTERM, then SIGKILL, each after `timeout` s of waiting.

    Signals go to each node's process group, so nothing the node started survives it. Returns
    {name: exit status} (negative: killed by that signal).
    """
    running = [p for p in processes if p.process is not None]
    for signum, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, timeout), (signal.SIGKILL, timeout)):
        alive = [p for p in running if p.process.poll() is None]
        if not alive:
            break
        if signum != signal.SIGINT:
            LOG.warning("%s did not stop after %s; sending %s", ", ".join(p.name for p in alive),
                        "SIGINT" if signum == signal.SIGTERM else "SIGTERM", signum.name)
        for p in alive:
            p.signal_group(signum)
        deadline = time.monotonic() + wait
        for p in alive:
            try:
                p.process.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
    for p in running:  # the group may hold children of the node; make sure none outlives it
        try:
            os.killpg(p.process.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
    return {p.name: p.process.poll() for p in running}


class SignalGuard:
    """Turn SIGINT/SIGTERM/SIGHUP into a flag the run loop checks (and restore on exit)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def __init__(self) -> None:
        self.received: int | None = None
        self._previous: dict[int, object] = {}

    def __enter__(self) -> SignalGuard:
        for signum in self.SIGNALS:
            self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def _handle(self, signum: int, frame: object) -> None:
        if self.received is None:
            self.received = signum

    def check(self, what: str) -> None:
        if self.received is not None:
            name = signal.Signals(self.received).name
            raise Interrupted(self.received, f"interrupted by {name} {what}")

    def __exit__(self, *exc: object) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)


# --- the recorder --------------------------------------------------------------------------------

@dataclass
class Recording:
    """What the recorder received of the run's own streams: serialized messages by stamp [ns],
    and wall receive times; what it kept out of them, counted by topic."""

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
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    try:
        msg = deserialize_message(data, JointState)
        return "stale" in msg.name and msg.position[list(msg.name).index("stale")] == 1.0
    except Exception:  # noqa: BLE001 - rclpy raises its own error types for malformed CDR
        return False


class GraphRecorder:
    """bringup's own node: checks the graph, records its topics, drives a controller-less lockstep.

    Each recorded topic goes through a SampleStream over the run's sample times, so that only the
    run's own stream enters the Recording: a topic counts as shared (only the stream's next
    sample time is taken, and no other bytes for a sample time held) while it has more than one
    publisher, or while the census has not confirmed (`set_owned`) that its one publisher is a
    node of the run. The controller's answers (controller_state, command) are also taken in
    order only while joint_states is shared (it may answer a foreign measurement).
    """

    #: the name of bringup's own node, in the run's namespace
    NODE_NAME = "bringup_recorder"

    def __init__(self, namespace: str, nodes: Sequence[str], drive_commands: bool,
                 record_reference: bool, probe_commands: bool = False, record: bool = True,
                 true_state: bool = False, *, stamps: Sequence[int]) -> None:
        import rclpy
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import JointTrajectory

        self.namespace = namespace.rstrip("/") or ""
        self.nodes = list(nodes)
        self.recording = Recording()
        rec = self.recording
        self.streams = {"joint_states": SampleStream(stamps, rec.joint_states),
                        "true_state": SampleStream(stamps, rec.true_state),
                        "controller_state": SampleStream(stamps, rec.controller_state,
                                                         restatement=stale_restatement),
                        "command": SampleStream(stamps, rec.commands)}
        #: topic key -> the census found only the run's own publishers on it
        self.owned: dict[str, bool] = {}
        self.node = rclpy.create_node(self.NODE_NAME, namespace=namespace or "/")
        # KEEP_ALL: a keep-last reader, however deep, lost samples here when it fell behind
        qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
        stream_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                                reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
        self.topic = {topic.name: topic.resolved(self.namespace)
                      for topic in (contract.JOINT_STATES, contract.TRUE_STATE, contract.COMMAND,
                                    contract.CONTROLLER_STATE, contract.REFERENCE_WINDOWS)}
        self.topic["clock"] = contract.CLOCK_TOPIC.name
        from afsmc_common.managed import LifecycleWatch  # rclpy's: bringup's core runs without ROS

        self.lifecycle = LifecycleWatch(self.node, self.namespace,
                                        [name for name in nodes if name in (PLANT, CONTROLLER, REFERENCE)])
        self.subscriptions = {}
        if record or drive_commands:
            self.subscriptions["joint_states"] = self.node.create_subscription(
                JointState, self.topic["joint_states"], self._on_joint_states, qos, raw=True)
        if record and true_state:
            self.subscriptions["true_state"] = self.node.create_subscription(
                JointState, self.topic["true_state"], self._on_true_state, qos, raw=True)
        if record:
            self.subscriptions["controller_state"] = self.node.create_subscription(
                JointState, self.topic["controller_state"], self._on_controller_state, qos, raw=True)
        if probe_commands:  # realtime: the recorder's own view of the answer time
            self.subscriptions["command"] = self.node.create_subscription(
                JointState, self.topic["command"], self._on_command, qos, raw=True)
        if record_reference:
            latched = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                                 reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
            self.subscriptions["reference"] = self.node.create_subscription(
                JointTrajectory, self.topic["reference"], self._on_reference, latched, raw=True)
        self._publisher_count = {key: sub.get_publisher_count for key, sub in self.subscriptions.items()}
        self._JointState = JointState
        self.command_publisher = (self.node.create_publisher(JointState, self.topic["command"], stream_qos)
                                  if drive_commands else None)
        self.driving = False

    def set_owned(self, key: str, owned: bool) -> None:
        """Record what the census found: only the run's own publishers are on topic `key`."""
        self.owned[key] = owned

    def shared(self, key: str) -> bool:
        """True while topic `key` may carry messages of a publisher that is not the run's."""
        if not self.owned.get(key, False):
            return True
        count = self._publisher_count.get(key)
        return count is not None and count() > 1

    def _take(self, key: str, data: bytes, shared: bool,
              ordered: bool | None = None) -> tuple[int | None, str]:
        """File one message of topic `key` in its stream (SampleStream.offer); return (stamp,
        what it was)."""
        try:
            stamp = header_stamp_ns(data)
        except ValueError:
            self.recording.malformed[key] = self.recording.malformed.get(key, 0) + 1
            return None, "malformed"
        stream = self.streams[key]
        outcome = stream.offer(stamp, data, shared, ordered)
        if outcome == "foreign":
            self.recording.foreign[key] = stream.foreign
            if stream.ambiguous:
                self.recording.ambiguous[key] = stream.ambiguous
        return stamp, outcome

    # callbacks: keep them short; messages are decoded after the run
    def _on_joint_states(self, data: bytes) -> None:
        stamp, outcome = self._take("joint_states", data, self.shared("joint_states"))
        if outcome == "sample":
            rec = self.recording
            rec.received_ns[stamp] = time.monotonic_ns()
            rec.latest_stamp_ns = self.streams["joint_states"].newest
        if self.driving and outcome in ("sample", "repeat"):
            self.send_zero_command(stamp)

    def _on_true_state(self, data: bytes) -> None:
        self._take("true_state", data, self.shared("true_state"))

    def _on_controller_state(self, data: bytes) -> None:
        shared = self.shared("controller_state")
        self._take("controller_state", data, shared, shared or self.shared("joint_states"))

    def _on_command(self, data: bytes) -> None:
        shared = self.shared("command")
        stamp, outcome = self._take("command", data, shared, shared or self.shared("joint_states"))
        if outcome == "sample":
            self.recording.command_received_ns[stamp] = time.monotonic_ns()

    def _on_reference(self, data: bytes) -> None:
        if self.shared("reference"):
            self.recording.shared_references.append(data)
        else:
            self.recording.references.append(data)

    def send_zero_command(self, stamp_ns: int) -> None:
        """Answer sample `stamp_ns` with delta_l = 0 (the uncontrolled plant of `simulate`)."""
        msg = self._JointState()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        msg.name = [ACTUATOR_NAME]
        msg.position = [0.0]
        self.command_publisher.publish(msg)

    def start_driving(self) -> None:
        self.driving = True
        if self.recording.latest_stamp_ns is not None:
            self.send_zero_command(self.recording.latest_stamp_ns)

    # graph checks
    def snapshot(self) -> tuple[list[str], list[Endpoint]]:
        """Return the graph as the census reads it: every node's fully qualified name (one entry
        per node, so a name used twice is listed twice) and the publishers of the loop topics."""
        nodes = [fully_qualified(ns, name) for name, ns in self.node.get_node_names_and_namespaces()]
        endpoints = []
        for topic in self.topic.values():
            for info in self.node.get_publishers_info_by_topic(topic):
                # DDS discovery knows an endpoint before the node that owns it is named
                named = info.node_name and info.node_name != UNKNOWN_NODE_NAME
                endpoints.append(Endpoint(topic, fully_qualified(info.node_namespace, info.node_name)
                                          if named else "", bytes(info.endpoint_gid).hex()))
        return nodes, endpoints

    def _topics_of(self, node_name: str) -> tuple[set[str], set[str]] | None:
        ns = self.namespace or "/"
        try:
            pubs = self.node.get_publisher_names_and_types_by_node(node_name, ns)
            subs = self.node.get_subscriber_names_and_types_by_node(node_name, ns)
        except Exception:  # rclpy raises NodeNameNonExistentError until the node is discovered
            return None
        return {name for name, _ in pubs}, {name for name, _ in subs}

    def missing(self, nodes: Sequence[str]) -> list[str]:
        """Return what the graph still lacks for `nodes` to run together, in words ([] = ready)."""
        t = self.topic
        needs = {
            PLANT: ({t["joint_states"], t["clock"]}, {t["command"]}),
            CONTROLLER: ({t["command"], t["controller_state"]}, {t["joint_states"], t["reference"],
                                                                  t["clock"]}),
            REFERENCE: ({t["reference"]}, {t["clock"]}),
        }
        missing = []
        for name in nodes:  # the managed nodes: ready once active (autostart configures them)
            if name in self.lifecycle.labels:
                state = self.lifecycle.state(name)
                if state != "active":
                    missing.append(f"{name} is not active ({state or 'no lifecycle state yet'})")
        if BAG_RECORDER in nodes:
            missing += self._bag_recorder_missing()
            nodes = [name for name in nodes if name != BAG_RECORDER]
        for name in nodes:
            topics = self._topics_of(name)
            if topics is None:
                missing.append(f"node {name} not discovered")
                continue
            pubs, subs = topics
            wanted_pubs, wanted_subs = needs[name]
            missing += [f"{name} does not publish {x}" for x in sorted(wanted_pubs - pubs)]
            missing += [f"{name} does not subscribe to {x}" for x in sorted(wanted_subs - subs)]
        matched = {"joint_states": PLANT, "true_state": PLANT, "controller_state": CONTROLLER,
                   "command": CONTROLLER}
        for key, owner in matched.items():
            if owner in nodes and key in self.subscriptions \
                    and self.subscriptions[key].get_publisher_count() < 1:
                missing.append(f"recorder not yet matched to {t[key]}")
        if self.command_publisher is not None and PLANT in nodes \
                and self.command_publisher.get_subscription_count() < 1:
            missing.append(f"plant not yet matched to the recorder's {t['command']}")
        return missing

    def _bag_recorder_missing(self) -> list[str]:
        """What the `recorder --contract` process has not subscribed to yet."""
        try:
            subs = self.node.get_subscriber_names_and_types_by_node(BAG_RECORDER_SUBSCRIBER, "/")
        except Exception:  # rclpy raises NodeNameNonExistentError until the node is discovered
            return ["the recorder not discovered"]
        t = self.topic
        wanted = {t["joint_states"], t["command"], t["controller_state"], t["reference"], t["clock"]}
        return [f"the recorder does not subscribe to {x}" for x in sorted(wanted - {n for n, _ in subs})]

    def destroy(self) -> None:
        self.node.destroy_node()


class GraphWatch:
    """bringup's view of who else is on its domain: a GraphCensus fed with snapshots of the
    graph from bringup's node, at most every CENSUS_PERIOD s (or at once with force=True).

    Intruders (GraphCensus) end the run with GraphConflict; foreign publishers of the loop
    topics and visitors in the namespace are logged once each and reported in graph.json. Each
    review also tells the GraphRecorder which topics hold only the run's own publishers.
    """

    def __init__(self, recorder: GraphRecorder, namespace: str, domain_id: int,
                 nodes: Sequence[str], log: Callable[[str], None]) -> None:
        self.recorder, self.domain_id, self.log = recorder, domain_id, log
        ns = recorder.namespace or "/"
        own = [fully_qualified(ns, name) for name in nodes] + [fully_qualified(ns, GraphRecorder.NODE_NAME)]
        self.census = GraphCensus(ns, own, recorder.topic.values(), exclusive=[recorder.topic["command"]])
        self.census.mark_started(fully_qualified(ns, GraphRecorder.NODE_NAME))
        self.visitors: list[str] = []
        self.intruders: list[str] = []  # what ended the run, if anything did
        self._last = -math.inf

    def adopt(self) -> None:
        """Take the publishers of the nodes started so far as the run's own, then review."""
        self.census.adopt(*self.recorder.snapshot())
        self.review(running=False, force=True)

    def review(self, running: bool, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last < CENSUS_PERIOD:
            return
        self._last = now
        nodes, endpoints = self.recorder.snapshot()
        found = self.census.review(nodes, endpoints, running)
        for endpoint in found.new_foreign:
            self.log(f"a publisher that is not of this run is on {endpoint.topic}: node {endpoint.node}; "
                     "its messages are kept out of the run's rows")
        for node in found.visitors:
            if node not in self.visitors:
                self.visitors.append(node)
                self.log(f"node {node} joined the namespace (it publishes nothing on the loop's topics)")
        for key, topic in self.recorder.topic.items():
            gids = [e.gid for e in endpoints if e.topic == topic]
            self.recorder.set_owned(key, bool(gids) and all(g in self.census.own_gids for g in gids))
        if found.intruders:
            self.intruders = found.intruders
            raise GraphConflict(self.conflict_text(found.intruders, running), self.domain_id, running)

    def conflict_text(self, intruders: Sequence[str], running: bool) -> str:
        listed = "; ".join(intruders)
        if not running:
            return (f"another graph is on ROS_DOMAIN_ID {self.domain_id}: {listed}. This run would mix "
                    "with it, so it stopped before its loop ran and wrote no results. Stop those nodes, "
                    f"or {CONFLICT_ADVICE[0].lower()}{CONFLICT_ADVICE[1:]}")
        return (f"the run is corrupted: {listed} joined ROS_DOMAIN_ID {self.domain_id} while it ran, "
                "so its messages may have mixed with the run's; no results are written. "
                f"{CONFLICT_ADVICE}")

    def foreign_text(self) -> str:
        publishers = sorted({f"{e.node} on {e.topic}" for e in self.census.foreign.values()})
        return "foreign publishers: " + (", ".join(publishers) if publishers
                                         else "none seen (they left before bringup could name them)")

    def foreign_hint(self, recording: Recording) -> str:
        """A clause for an error message when messages of other publishers came ("" if none)."""
        if not recording.foreign:
            return ""
        counts = ", ".join(f"{self.recorder.topic[k]} {n}" for k, n in sorted(recording.foreign.items()))
        return (f" ({sum(recording.foreign.values())} messages of other publishers came meanwhile: {counts}; "
                f"{self.foreign_text()}; another graph may share ROS_DOMAIN_ID {self.domain_id})")

    def report(self, recording: Recording) -> dict:
        """The graph.json entries: the domain, foreign publishers and what was kept out."""
        return {"domain_id": self.domain_id,
                "intruders": list(self.intruders),
                "foreign": {"publishers": [dataclasses.asdict(e) for e in self.census.foreign.values()],
                            "visitors": list(self.visitors),
                            "messages": dict(recording.foreign)},
                "malformed": dict(recording.malformed)}

    def summary_lines(self, recording: Recording) -> list[str]:
        lines = []
        if recording.foreign or self.census.foreign:
            counts = ", ".join(f"{self.recorder.topic[k]} {n}" for k, n in sorted(recording.foreign.items()))
            lines.append(f"kept {sum(recording.foreign.values())} messages that are not the run's out of "
                         f"its rows ({counts or 'none'}; {self.foreign_text()})")
        if recording.malformed:
            counts = ", ".join(f"{self.recorder.topic[k]} {n}"
                               for k, n in sorted(recording.malformed.items()))
            lines.append(f"ignored {sum(recording.malformed.values())} malformed messages ({counts})")
        return lines


def write_graph_report(path: Path, report: dict) -> None:
    path.write_text(json.dumps(report, indent=2) + "\n")


_CONTROLLER_PUBLISHED = re.compile(r"published (\d+) commands")
_PLANT_RECEIVED = re.compile(r"received (\d+) commands")


def _last_count(path: Path, pattern: re.Pattern) -> int | None:
    try:
        matches = pattern.findall(path.read_text(errors="replace"))
    except OSError:
        return None
    return int(matches[-1]) if matches else None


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


def command_accounting(processes: dict[str, NodeProcess], bag: Path | None, namespace: str) -> dict:
    """Compare the commands the controller published (its exit summary; the plant's count of
    commands received when the controller did not stop cleanly) with those in the bag.

    Returns {"published", "received_by_plant", "in_bag", "missing"} (None where unknown):
    missing = (published, else received_by_plant) - in_bag, at least 0.
    """
    published = (_last_count(processes[CONTROLLER].log_path, _CONTROLLER_PUBLISHED)
                 if CONTROLLER in processes else None)
    received = _last_count(processes[PLANT].log_path, _PLANT_RECEIVED) if PLANT in processes else None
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


# --- turning the recording into the run's rows ----------------------------------------------------

def reference_table(references: Sequence[bytes]) -> dict[int, tuple[float, float, float]]:
    """Return {sample time [ns]: (phi_d, phi_dot_d, phi_ddot_d)} from streamed reference windows
    (a window that cannot be decoded is left out)."""
    from rclpy.serialization import deserialize_message
    from trajectory_msgs.msg import JointTrajectory

    table: dict[int, tuple[float, float, float]] = {}
    for data in references:
        try:
            msg = deserialize_message(data, JointTrajectory)
            start = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            points = {start + point.time_from_start.sec * 1_000_000_000 + point.time_from_start.nanosec:
                      (point.positions[0], point.velocities[0], point.accelerations[0])
                      for point in msg.points}
        except Exception:  # noqa: BLE001 - a malformed window is none of the run's
            continue
        table.update(points)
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
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    nan = math.nan
    rows, missing_states, missing_controller, missing_reference = [], [], [], []
    indexes: dict[tuple[str, ...], dict[str, int]] = {}  # signal index by signal names
    windows = reference and (not controller or delay_periods > 0)
    table = {}
    if windows:  # the run's own windows first, then what the windows of unknown origin agree on
        table = agreed_references(recording.shared_references)
        table.update(reference_table(recording.references))
    states = recording.true_state if true_state else recording.joint_states
    for k, stamp in enumerate(stamps):
        data = states.get(stamp)
        if data is None:
            missing_states.append(stamp)
            continue
        state = _joint_state(data, deserialize_message, JointState)
        if state is None:  # not decodable, or no position: a row without its state
            missing_states.append(stamp)
            continue
        t = time_from_nanoseconds(stamp)
        phi, phi_dot = state.position[0], (state.velocity[0] if len(state.velocity) else nan)
        if windows and stamp not in table:
            missing_reference.append(stamp)
            continue
        if controller and k < delay_periods:  # the delay line filling: nothing to answer yet
            rows.append((t, phi, phi_dot, *table[stamp], 0.0, nan, nan))
        elif controller:
            answered = stamps[k - delay_periods]
            cs_data = recording.controller_state.get(answered)
            if cs_data is None:
                missing_controller.append(answered)
                continue
            cs = _joint_state(cs_data, deserialize_message, JointState)
            if cs is None:
                missing_controller.append(answered)
                continue
            names = tuple(cs.name)
            if names not in indexes:
                indexes[names] = {name: i for i, name in enumerate(names)}
                absent = sorted(set(STATE_SIGNALS.values()) - set(indexes[names]))
                if absent:
                    raise BringupError(f"controller_state lacks the signals {absent}; has {list(cs.name)}")
            if len(cs.position) != len(names):  # not the controller's: a row without its signals
                missing_controller.append(answered)
                continue
            index = indexes[names]
            signals = {col: cs.position[index[sig]] for col, sig in STATE_SIGNALS.items()}
            ref = (table[stamp] if windows else
                   (signals["phi_ref"], signals["phi_dot_ref"], signals["phi_ddot_ref"]))
            rows.append((t, phi, phi_dot, *ref, signals["delta_l"], signals["s"], signals["p_hat"]))
        else:
            ref = table[stamp] if reference else (nan, nan, nan)
            rows.append((t, phi, phi_dot, *ref, 0.0, nan, nan))
    data = np.array(rows, dtype=float).reshape(-1, len(COLUMNS))
    return Rows(data, missing_states, missing_controller, missing_reference)


def _joint_state(data: bytes, deserialize_message, message_type):
    """The JointState in `data`, or None if it cannot be decoded or has no position."""
    try:
        msg = deserialize_message(data, message_type)
    except Exception:  # noqa: BLE001 - rclpy raises its own error types for malformed CDR
        return None
    return msg if len(msg.position) else None


def latency_figures(recording: Recording, stamps: Sequence[int], control_period: float) -> dict:
    """Wall-clock answer time seen by the recorder: receipt of joint_states(t_k) to receipt of
    command(t_k), both in bringup's process [s]; a period is late when that exceeds the period.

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
        "measured_at": "bringup recorder (state receipt -> command receipt)",
        "samples": int(values.size),
        "unanswered": unanswered,
        "median": float(np.median(values)),
        "p99": float(np.percentile(values, 99)),
        "max": float(np.max(values)),
        "late_share": late / (values.size + unanswered),
        "control_period": control_period,
    }


# --- the run -------------------------------------------------------------------------------------

class Progress:
    """A one-line progress on a TTY (rewritten in place), a line per quarter otherwise."""

    def __init__(self, stream, t_start: float, t_end: float, enabled: bool = True) -> None:
        self.stream, self.t_start, self.t_end, self.enabled = stream, t_start, t_end, enabled
        self.tty = enabled and hasattr(stream, "isatty") and stream.isatty()
        self._next_quarter = 1
        self._last_draw = 0.0

    def update(self, t: float, rate: float) -> None:
        if not self.enabled:
            return
        share = min(1.0, (t - self.t_start) / max(self.t_end - self.t_start, 1e-12))
        text = f"  t = {t:.3f} / {self.t_end:g} s  ({100 * share:3.0f} %)  {rate:7.0f} steps/s"
        if self.tty:
            now = time.monotonic()
            if now - self._last_draw >= 0.1 or share >= 1.0:
                self.stream.write("\r" + text + "  ")
                self.stream.flush()
                self._last_draw = now
        elif share >= self._next_quarter / 4:
            while share >= self._next_quarter / 4:
                self._next_quarter += 1
            self.stream.write(text + "\n")
            self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


@dataclass
class RunRecord:
    """The outcome of `run_graph`: rows, metrics, figures, and where they were written."""

    scenario: Scenario
    duration: float
    rows: Rows | None
    metrics: dict | None
    wall: float
    steps_per_second: float
    latency: dict | None
    out: Path
    graph_up: float
    plant_report: dict | None = None


def current_domain_id() -> int:
    """The ROS domain id this process (and every node it starts) uses: ROS_DOMAIN_ID, else 0."""
    text = os.environ.get("ROS_DOMAIN_ID", "").strip()
    try:
        return parse_domain_id(text) if text else 0
    except ValueError as error:
        raise UnsupportedScenario(f"ROS_DOMAIN_ID: {error}") from None


def lock_run_domain(domain_id: int, options: RunOptions, out: Path) -> DomainLock:
    """Take this machine's lock of `domain_id` for one run; GraphConflict naming the holder if
    another bringup has it."""
    try:
        return lock_domain(domain_id, owner_text(os.getpid(), options.namespace, str(out)))
    except DomainBusy as error:
        raise GraphConflict(f"ROS_DOMAIN_ID {domain_id} is in use by {error}: two graphs on one domain "
                            f"would mix their topics and /clock. {CONFLICT_ADVICE}", domain_id,
                            running=False) from None


def run_graph(scenario: Scenario, duration: float, out: Path, options: RunOptions,
              log: Callable[[str], None] = lambda text: None, progress: bool = True,
              write: bool = True, record: bool = True,
              domain_lock: DomainLock | None = None) -> RunRecord:
    """Start the scenario's nodes, run them for `duration` s of plant time and return the run.

    record=False (the benchmark's graph alone): bringup subscribes to nothing once the graph is
    up, waits for the plant to log that it reached the duration, and returns the plant's own
    steps/s; no rows, no metrics, nothing written.

    The run holds this machine's lock of its ROS domain (`domain_lock` if given, e.g. from
    `claim_free_domain`, else the lock of ROS_DOMAIN_ID, taken before anything is written) and
    watches the graph from before its first process starts (GraphCensus): another graph on the
    domain ends it with GraphConflict, before its loop runs if it is seen by then.
    """

    if not record:
        options = dataclasses.replace(options, bag=False, record=False)  # nothing recorded, no bag
    domain_id = current_domain_id()
    params = node_parameters(scenario, duration, options)
    lock = domain_lock if domain_lock is not None else lock_run_domain(domain_id, options, out)
    try:
        return _run_graph(scenario, duration, out, options, params, domain_id, log, progress, write, record)
    finally:
        if domain_lock is None:
            lock.release()


def _run_graph(scenario: Scenario, duration: float, out: Path, options: RunOptions, params: dict,
               domain_id: int, log: Callable[[str], None], progress: bool, write: bool,
               record: bool) -> RunRecord:
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.signals import SignalHandlerOptions

    from pendulum_sim.node import EXIT_ANOTHER_PLANT

    timing = scenario.timing
    steps = timing.steps_for(duration)
    stamps = [timing.stamp_ns(k) for k in range(steps + 1)]
    t_end = time_from_nanoseconds(stamps[-1])
    # a sensor model: the rows' state from the plant's true_state, commands d periods behind
    true_state = bool(params[PLANT].get("publish_true_state", False))
    delay_periods = int(params[PLANT].get("sensor.delay_periods", 0))
    out.mkdir(parents=True, exist_ok=True)
    (out / "logs").mkdir(exist_ok=True)
    (out / "scenario.yaml").write_text(yaml.safe_dump(scenario.spec, sort_keys=False))
    env = child_environment()
    env["ROS_DOMAIN_ID"] = str(domain_id)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", env["ROS_AUTOMATIC_DISCOVERY_RANGE"])
    processes: dict[str, NodeProcess] = {}
    for name, values in params.items():
        params_file = write_params_file(out / f"{name}.params.yaml", name, options.namespace, values)
        command = [str(find_executable(EXECUTABLES[name])), "--ros-args", "-r", f"__ns:={options.namespace}",
                   "-r", f"__node:={name}", "--params-file", str(params_file)]
        processes[name] = NodeProcess(name, command, out / "logs" / f"{name}.log")

    def write_manifest() -> None:
        manifest = {name: {"pid": p.pid, "command": p.command, "log": str(p.log_path)}
                    for name, p in processes.items()}
        manifest["environment"] = {k: env.get(k) for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE",
                                                            "RMW_IMPLEMENTATION")}
        (out / "nodes.json").write_text(json.dumps(manifest, indent=2) + "\n")

    def check_alive(what: str) -> None:
        for p in processes.values():
            code = p.returncode()
            if code is not None:
                reason = p.reason()
                if watch_graph is not None:  # another graph, if that is why it ended
                    watch_graph.review(running=loop_running, force=True)
                if p.name == PLANT and code == EXIT_ANOTHER_PLANT and not loop_running \
                        and watch_graph is not None:
                    plant = fully_qualified(options.namespace, PLANT)
                    raise GraphConflict(watch_graph.conflict_text(
                        [f"{plant} (not started by this run: the run's own plant saw it and refused "
                         f"to start, log {p.log_path})"], running=False), domain_id, running=False)
                raise NodeExited(f"node {p.name} exited with status {code} {what}"
                                 f" (log {p.log_path}{': ' + reason if reason else ''})", p.name)

    bag_process = None
    if options.bag and record:
        run_info = out / "run_info.yaml"
        run_info.write_text(yaml.safe_dump({
            "scenario": {"name": scenario.name, "yaml": yaml.safe_dump(scenario.spec, sort_keys=False)},
            "bringup": {"mode": options.mode, "duration": duration, "namespace": options.namespace}},
            sort_keys=False))
        bag_process = NodeProcess(BAG_RECORDER, [
            str(find_executable(EXECUTABLES[BAG_RECORDER])), "--out", str(out / "run.mcap"),
            "--namespace", options.namespace, "--contract", "--metadata", str(run_info),
            *options.recorder_args], out / "logs" / "recorder.log")
        processes[BAG_RECORDER] = bag_process
    bag_path = out / "run.mcap" if bag_process is not None else None

    first_nodes = [n for n in (PLANT, CONTROLLER) if n in processes]
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO, domain_id=domain_id)
    recorder = None
    executor = None
    watch_graph: GraphWatch | None = None
    loop_running = False  # from graph-up on
    started = time.monotonic()
    try:
        with SignalGuard() as guard:
            try:
                uncontrolled = CONTROLLER not in processes
                recorder = GraphRecorder(options.namespace, list(processes), drive_commands=uncontrolled,
                                         record_reference=REFERENCE in processes and (
                                             uncontrolled or delay_periods > 0),
                                         probe_commands=record and options.mode == "realtime",
                                         record=record, true_state=true_state, stamps=stamps)
                watch_graph = GraphWatch(recorder, options.namespace, domain_id,
                                         [n for n in processes if n != BAG_RECORDER], log)
                executor = EventsExecutor()
                executor.add_node(recorder.node)

                def start(name: str) -> None:
                    watch_graph.census.mark_started(fully_qualified(options.namespace, name))
                    processes[name].start(env)
                    log(f"started {name} (pid {processes[name].pid})"
                        + (f" writing {out / 'run.mcap'}" if name == BAG_RECORDER else ""))
                    write_manifest()

                def wait_for_log(process: NodeProcess, lines: Sequence[str], what: str) -> None:
                    deadline = started + options.graph_timeout
                    while True:
                        guard.check(f"while {what}")
                        check_alive(f"while {what}")
                        watch_graph.review(running=False)
                        text = process.log_path.read_text(errors="replace")
                        missing = [line for line in lines if not re.search(re.escape(line) + r"$", text,
                                                                            re.MULTILINE)]
                        if not missing:
                            return
                        if time.monotonic() > deadline:
                            raise BringupError(f"the graph did not come up within {options.graph_timeout:g} "
                                               f"s: {process.name} has not logged " + "; ".join(missing))
                        executor.spin_once(timeout_sec=0.05)

                def wait_for(nodes: Sequence[str], what: str) -> None:
                    deadline = started + options.graph_timeout
                    while True:
                        guard.check(f"while {what}")
                        check_alive(f"while {what}")
                        watch_graph.review(running=False)
                        missing = recorder.missing(nodes)
                        if not missing:
                            return
                        if time.monotonic() > deadline:
                            raise BringupError(f"the graph did not come up within {options.graph_timeout:g} "
                                               "s: " + "; ".join(missing))
                        executor.spin_once(timeout_sec=0.05)

                if bag_process is not None:  # first, so that it hears the run from its first message
                    start(BAG_RECORDER)
                    wait_for([BAG_RECORDER], "waiting for the recorder")
                watch_graph.review(running=False, force=True)  # before anything can interact
                for name in first_nodes:
                    start(name)
                wait_for(first_nodes, "waiting for the plant and the controller")
                watch_graph.adopt()
                if bag_process is not None:  # the streams must reach the bag from their first sample
                    streams = [recorder.topic["joint_states"], recorder.topic["clock"]]
                    if true_state:
                        streams.append(recorder.topic["true_state"])
                    if CONTROLLER in processes:
                        streams += [recorder.topic["command"], recorder.topic["controller_state"]]
                    wait_for_log(bag_process, [f"matched {topic}" for topic in streams],
                                 "waiting for the recorder to meet the nodes")
                if REFERENCE in processes:
                    watch_graph.review(running=False, force=True)  # the loop runs once it streams
                    start(REFERENCE)
                    wait_for(list(processes), "waiting for the reference")
                    watch_graph.adopt()
                graph_up = time.monotonic() - started
                loop_running = True
                log(f"graph up after {graph_up:.1f} s; running {duration:g} s in {options.mode} mode")
                if recorder.command_publisher is not None:
                    recorder.start_driving()
                bar = Progress(sys.stderr, time_from_nanoseconds(stamps[0]), t_end, enabled=progress)
                rec = recorder.recording
                last_stamp, last_change = None, time.monotonic()
                need_controller = CONTROLLER in processes
                if not record:
                    def spin_and_watch() -> None:
                        spin_for(executor, 0.1)
                        watch_graph.review(running=True)
                    _wait_for_plant_finish(processes[PLANT], steps, options, guard, check_alive,
                                           spin_and_watch)
                watch = (LockstepWatch(rec, stamps, processes)
                         if options.mode == "lockstep" and need_controller else None)
                try:
                    while record:
                        spin_for(executor, 0.1)
                        guard.check("during the run")
                        check_alive("during the run")
                        watch_graph.review(running=True)
                        now = time.monotonic()
                        try:
                            if watch is not None:
                                watch.check(now)
                            if rec.latest_stamp_ns != last_stamp:
                                last_stamp, last_change = rec.latest_stamp_ns, now
                                rate = _rate(rec, stamps)
                                bar.update(time_from_nanoseconds(last_stamp), rate)
                            elif now - last_change > options.stall_timeout:
                                at = ("no sample" if last_stamp is None
                                      else f"t = {time_from_nanoseconds(last_stamp):g} s")
                                raise BringupError(f"the plant's time stopped at {at} "
                                                   f"for {options.stall_timeout:g} s")
                        except BringupError as error:
                            watch_graph.review(running=True, force=True)  # another graph, if that is why
                            raise BringupError(f"{error}{watch_graph.foreign_hint(rec)}") from None
                        last_answered = stamps[max(0, len(stamps) - 1 - delay_periods)]
                        if stamps[-1] in (rec.true_state if true_state else rec.joint_states) and (
                                not need_controller or last_answered in rec.controller_state):
                            break
                finally:
                    bar.close()
                # the last messages of the run may still be in flight on the other topics; a
                # recorder that fell behind on a loaded machine drains what the nodes' writers
                # still hold before they are stopped (a stopped writer takes its history with it)
                if record:
                    log(f"all {len(stamps)} samples in; the recorders catch up for "
                        f"{BAG_DRAIN_TIME if bag_process is not None else 0.2:g} s before the nodes stop")
                drain_end = time.monotonic() + (BAG_DRAIN_TIME if bag_process is not None else 0.2)
                while time.monotonic() < drain_end:
                    spin_for(executor, min(0.1, max(0.0, drain_end - time.monotonic())))
                    guard.check("while the recorders caught up after the run")
            except GraphConflict as error:
                if error.running and bag_process is not None and bag_process.returncode() is None:
                    # the bag is the record of what happened: let it catch up before the stop
                    log(f"{'; '.join(watch_graph.intruders) or 'another graph'} joined the domain: the "
                        f"bag records {BAG_DRAIN_TIME:g} s more, then every node stops")
                    drain_end = time.monotonic() + BAG_DRAIN_TIME
                    while time.monotonic() < drain_end:
                        spin_for(executor, 0.1)
                        guard.check("while the bag caught up")
                raise
            except NodeExited as error:
                running = recorder is not None and len(recorder.recording.joint_states) > 1
                if not running or bag_process is None or error.node == BAG_RECORDER \
                        or bag_process.returncode() is not None:
                    raise
                # the loop ran (maybe before bringup saw the whole graph): as beside a rig whose
                # driver died, the others go on (the controller's watchdog commands delta_l = 0)
                # and the bag records how they react
                log(f"{error}; keeping the other nodes up {BAG_DRAIN_TIME:g} s so that the bag records "
                    "how the graph reacts, then stopping")
                drain_end = time.monotonic() + BAG_DRAIN_TIME
                while time.monotonic() < drain_end:
                    spin_for(executor, 0.1)
                    guard.check("while the bag recorded the graph's reaction")
                raise NodeDiedInRun(str(error), error.node) from None
            finally:
                # in the order of the loop's data: the controller first, while the plant and the
                # recorder still listen, so that its last commands (stale zeros, the final
                # delta_l = 0) reach both (stopped together, the bag lost the last ones); then the
                # other nodes; the recorder last, once the nodes are quiet
                statuses = stop_processes([p for p in processes.values() if p.name == CONTROLLER],
                                          options.stop_timeout)
                statuses.update(stop_processes([p for p in processes.values()
                                                if p is not bag_process and p.name != CONTROLLER],
                                               options.stop_timeout))
                if bag_process is not None:
                    statuses.update(stop_processes([bag_process], options.stop_timeout))
                if executor is not None:
                    executor.shutdown()
                if recorder is not None:
                    recorder.destroy()
                rclpy.try_shutdown()
                write_manifest()
                for name, code in statuses.items():
                    if code not in (0, None) and guard.received is None:
                        LOG.warning("%s exited with status %s when stopped", name, code)
    except NodeDiedInRun as error:
        commands = command_accounting(processes, bag_path, options.namespace)
        if write:
            write_graph_report(out / "graph.json", {
                "status": "node died", "reason": str(error), **watch_graph.report(recorder.recording),
                "commands": commands})
        raise NodeExited(f"{error}; the bag {bag_path} holds the run up to it and the graph's reaction, "
                         f"{format_commands(commands)}", error.node) from None
    except GraphConflict as error:
        if not error.running:
            if bag_path is not None and bag_path.exists():
                bag_path.unlink()  # it holds the other graph's messages: no record of this run
            raise
        if write and watch_graph is not None and recorder is not None:
            write_graph_report(out / "graph.json", {
                "status": "corrupted", "reason": str(error), **watch_graph.report(recorder.recording),
                "commands": command_accounting(processes, bag_path, options.namespace)})
        if bag_path is not None and bag_path.exists():
            raise GraphConflict(f"{error} The bag {bag_path} holds what its recorder heard of both.",
                                error.domain_id, running=True) from None
        raise
    if not record:
        plant_report = parse_plant_summary(processes[PLANT].log_path) or {}
        return RunRecord(scenario, duration, None, None, math.nan,
                         plant_report.get("steps_per_second", math.nan), None, out, graph_up, plant_report)
    graph_report = watch_graph.report(rec)
    rows = assemble_rows(rec, stamps, need_controller, scenario.reference is not None,
                         delay_periods, true_state)
    ambiguous = {topic: [s for s in times if s in set(stamps)] for topic, times in rec.ambiguous.items()}
    ambiguous = {topic: times for topic, times in ambiguous.items() if times}
    if ambiguous:
        topic, times = next(iter(ambiguous.items()))
        if write:
            write_graph_report(out / "graph.json", {
                "status": "corrupted", "ambiguous": {k: len(v) for k, v in ambiguous.items()},
                **graph_report, "commands": command_accounting(processes, bag_path, options.namespace)})
        raise GraphConflict(
            f"the run is corrupted: {sum(map(len, ambiguous.values()))} of its samples came twice with "
            f"different values while foreign publishers were on the topic (first {topic} at t = "
            f"{time_from_nanoseconds(times[0]):g} s; {watch_graph.foreign_text()}): which copy is the "
            f"run's cannot be told, so no results are written. {CONFLICT_ADVICE}", domain_id, running=True)
    # the loop runs from the first command on: time it from sample 1 (sample 0 waits for the graph)
    received = [s for s in stamps[1:] if s in rec.received_ns]
    wall = (rec.received_ns[received[-1]] - rec.received_ns[received[0]]) * 1e-9 if len(received) > 1 else 0.0
    steps_per_second = (len(received) - 1) / wall if wall > 0 else math.nan
    plant_report = parse_plant_summary(processes[PLANT].log_path)
    latency = None
    if options.mode == "realtime":
        latency = {"plant": plant_latency(plant_report, timing.control_period),
                   "probe": latency_figures(rec, stamps[:len(stamps) - delay_periods],
                                            timing.control_period)}
    incomplete = len(rows.missing_states) + len(rows.missing_controller) + len(rows.missing_reference)
    state_topic = "true_state" if true_state else "joint_states"
    lacks = (f"{len(rows.missing_states)} {state_topic}, {len(rows.missing_controller)} controller_state "
             f"and {len(rows.missing_reference)} reference samples of {len(stamps)}")
    if incomplete and options.mode == "lockstep":
        lost = sorted(rows.missing_states + rows.missing_controller + rows.missing_reference)
        raise BringupError(f"the recording lacks {lacks} (first at t = {time_from_nanoseconds(lost[0]):g} s, "
                           f"last at t = {time_from_nanoseconds(lost[-1]):g} s)")
    if incomplete:
        log(f"the recording lacks {lacks}; trajectory.csv has the {rows.data.shape[0]} complete rows")
    if rows.data.shape[0] == 0:
        raise BringupError("no complete sample was recorded")
    if options.mode == "lockstep" and plant_report and plant_report.get("lockstep_timeouts"):
        log(f"warning: the plant held its last command {plant_report['lockstep_timeouts']} times "
            "(lockstep timeouts): this run is not the deterministic one")
    for line in watch_graph.summary_lines(rec):
        log(line)
    commands = command_accounting(processes, bag_path, options.namespace)
    if commands.get("missing"):
        log(f"warning: {format_commands(commands)}")
    metrics = compute_metrics(rows.data[:, 0], rows.data[:, 1], rows.data[:, 3], rows.data[:, 6],
                              scenario.window(duration), timing.control_period)
    graph = {"mode": options.mode, "steps_per_second": steps_per_second, "wall": wall,
             "graph_up": graph_up, "samples": len(stamps), "rows": int(rows.data.shape[0]),
             "plant": plant_report, "status": "done", **graph_report, "commands": commands}
    if write:
        write_trajectory(out / "trajectory.csv", rows.data)
        write_metrics(out / "metrics.json", metrics)
        write_graph_report(out / "graph.json", graph)
        if latency is not None:
            (out / "latency.json").write_text(json.dumps(latency, indent=2) + "\n")
    return RunRecord(scenario, duration, rows, metrics, wall, steps_per_second, latency, out, graph_up,
                     plant_report)


def _wait_for_plant_finish(plant: NodeProcess, steps: int, options: RunOptions, guard: SignalGuard,
                           check_alive: Callable[[str], None], spin: Callable[[], None]) -> None:
    """Wait (without subscribing to anything) until the plant logs that it reached the duration."""
    allowed = options.stall_timeout + steps / 200.0
    deadline = time.monotonic() + allowed
    while True:
        spin()
        guard.check("during the run")
        check_alive("during the run")
        if "reached the duration" in plant.log_path.read_text(errors="replace"):
            return
        if time.monotonic() > deadline:
            raise BringupError(f"the plant did not reach the duration within {allowed:g} s")


_SUMMARY = re.compile(
    r"(?P<steps>\d+) steps to t = (?P<t>\S+) s; (?P<lockstep_timeouts>\d+) lockstep timeouts, "
    r"(?P<ignored_commands>\d+) ignored and (?P<rejected_commands>\d+) rejected commands"
    r"(?:; (?P<steps_per_second>[\d.]+) steps/s of wall time)?"
    r"(?:; command latency median (?P<median_ms>[\d.]+) ms, p99 (?P<p99_ms>[\d.]+) ms, "
    r"(?P<late_periods>\d+) late periods)?")


def parse_plant_summary(log_path: Path) -> dict | None:
    """Return the counters of the plant's last summary line (it logs one when it stops), or None.

    The plant measures the command latency where it can be measured: from publishing t_k to
    receiving the command stamped t_k, in its own process. It reports it only in this line.
    """
    try:
        text = log_path.read_text(errors="replace")
    except OSError:
        return None
    matches = list(_SUMMARY.finditer(text))
    if not matches:
        return None
    found = {k: v for k, v in matches[-1].groupdict().items() if v is not None}
    report: dict[str, Any] = {}
    for key, value in found.items():
        report[key] = float(value) if ("." in value or key == "t") else int(value)
    return report


def plant_latency(report: dict | None, control_period: float) -> dict:
    """Latency figures [s] from the plant's summary (see `parse_plant_summary`)."""
    if not report or "median_ms" not in report:
        return {"measured_at": "pendulum_sim (no latency in its summary)"}
    steps = max(int(report["steps"]), 1)
    return {"measured_at": "pendulum_sim (publishing t_k -> receiving its command)",
            "median": report["median_ms"] * 1e-3, "p99": report["p99_ms"] * 1e-3,
            "late_periods": report["late_periods"], "periods": steps,
            "late_share": report["late_periods"] / steps, "control_period": control_period}


class LockstepWatch:
    """Ends a lockstep run as soon as it can no longer be the deterministic one.

    In lockstep the plant publishes t_k+1 only after it applied the command for t_k, or after
    its lockstep timeout with the last command held. So once joint_states(t_k+1) is in, the
    controller_state(t_k) published with that command must come too; if it is still missing
    `grace` wall seconds later, the plant stepped without the controller (a timeout) or the
    recorder lost it, and the run stops with the nodes' own words for it.
    """

    def __init__(self, recording: Recording, stamps: Sequence[int], processes: dict[str, NodeProcess],
                 grace: float = 1.0) -> None:
        self.recording, self.stamps, self.processes, self.grace = recording, stamps, processes, grace
        self.index = 0
        self.noticed: float | None = None

    def check(self, now: float) -> None:
        rec, stamps = self.recording, self.stamps
        while self.index + 1 < len(stamps) and stamps[self.index + 1] in rec.joint_states:
            if stamps[self.index] in rec.controller_state:
                self.index += 1
                self.noticed = None
                continue
            if self.noticed is None:
                self.noticed = now
            elif now - self.noticed > self.grace:
                words = "; ".join(f"{name}: {self.processes[name].last_log_line()}"
                                  for name in (PLANT, CONTROLLER) if name in self.processes)
                raise BringupError(
                    f"the plant stepped past t = {time_from_nanoseconds(stamps[self.index]):g} s without "
                    f"the controller_state of that sample: the run is no longer deterministic ({words})")
            return


def spin_for(executor, seconds: float) -> None:
    """Process callbacks for `seconds` of wall time in one executor call (the per-message cost
    stays in the executor, not in a Python loop around spin_once)."""
    from rclpy.task import Future
    executor.spin_until_future_complete(Future(), timeout_sec=seconds)


def _rate(rec: Recording, stamps: Sequence[int]) -> float:
    """Steps per wall second over the run so far (0 before two samples)."""
    first = rec.received_ns.get(stamps[1] if len(stamps) > 1 else stamps[0])
    last = rec.received_ns.get(rec.latest_stamp_ns) if rec.latest_stamp_ns is not None else None
    if first is None or last is None or last <= first:
        return 0.0
    steps = (rec.latest_stamp_ns - stamps[1]) / max(stamps[1] - stamps[0], 1)
    return steps / ((last - first) * 1e-9)


def format_latency(latency: dict) -> str:
    """Return the summary lines of the realtime latency figures (plant first, then the probe)."""
    lines = []
    for key, label in (("plant", "command latency"), ("probe", "  seen by bringup")):
        figures = latency.get(key) or {}
        if "median" not in figures:
            lines.append(f"  {label:20s} n/a ({figures.get('measured_at', 'not measured')})")
            continue
        lines.append(f"  {label:20s} median {figures['median'] * 1e3:.3f} ms, "
                     f"p99 {figures['p99'] * 1e3:.3f} ms, late {100 * figures['late_share']:.3f} % "
                     f"of periods ({figures['measured_at']})")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="bringup",
        description="Run a scenario on the ROS 2 graph (plant, controller and reference nodes as "
                    "separate processes) and write trajectory.csv and metrics.json like simulate.")
    parser.add_argument("--scenario", default="generic_orbit",
                        help="a shipped scenario's name (config/scenarios/NAME.yaml) or a YAML file")
    parser.add_argument("--duration", type=float, default=None,
                        help="plant time to run [s] (default: the scenario's)")
    parser.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                        help="lockstep: as fast as the graph allows, deterministic; realtime: wall-clock "
                             "timer at the control rate")
    parser.add_argument("--out", type=Path, default=None,
                        help="output directory (default: runs/<UTC timestamp>_<scenario>/)")
    parser.add_argument("--namespace", default=RunOptions.namespace, help="namespace of the nodes")
    parser.add_argument("--real-time-factor", type=float, default=RunOptions.real_time_factor,
                        help="lockstep pace as a multiple of real time (0: as fast as possible)")
    parser.add_argument("--lockstep-timeout", type=float, default=RunOptions.lockstep_timeout,
                        help="wall time [s] the lockstep plant waits for a command before holding the last")
    parser.add_argument("--graph-timeout", type=float, default=RunOptions.graph_timeout,
                        help="wall time [s] allowed for the nodes to start and discover each other")
    parser.add_argument("--stall-timeout", type=float, default=RunOptions.stall_timeout,
                        help="wall time [s] without a new sample after which the run is abandoned")
    parser.add_argument("--realtime-priority", type=int, default=RunOptions.realtime_priority,
                        help="SCHED_FIFO priority (1..99) of the plant and controller processes; 0: normal "
                             "scheduling (needs CAP_SYS_NICE)")
    parser.add_argument("--loop-cpu", type=int, default=RunOptions.loop_cpu,
                        help="pin the plant and controller processes to this CPU (0-based; -1: any), "
                             "so that the 1 kHz loop's wake-ups stay on one CPU")
    parser.add_argument("--no-bag", dest="bag", action="store_false",
                        help="do not record the run to DIR/run.mcap (the recorder is not started)")
    parser.add_argument("--domain-id", default=None, metavar="ID|auto",
                        help="ROS domain of the run's nodes (default: ROS_DOMAIN_ID, else 0); auto: the "
                             f"first of {AUTO_DOMAIN_IDS.start}..{AUTO_DOMAIN_IDS.stop - 1} that no other "
                             "bringup on this machine uses. bringup refuses (status 3) a domain that "
                             "another graph uses")
    parser.add_argument("--quiet", action="store_true", help="print nothing but errors")
    parser.add_argument("--foxglove", type=int, default=None, metavar="PORT",
                        help="the recorder also serves the run live to Foxglove on this port "
                             "(docs/live_view.md; 0: any free port, named in DIR/logs/recorder.log)")
    parser.add_argument("--foxglove-host", default=None, metavar="HOST",
                        help="address the live view binds to (default 127.0.0.1)")
    return parser


def live_view_arguments(args: argparse.Namespace) -> tuple[str, ...]:
    """Return the recorder's options for --foxglove / --foxglove-host; ValueError if they are wrong."""
    if args.foxglove is None:
        if args.foxglove_host is not None:
            raise ValueError("--foxglove-host needs --foxglove PORT")
        return ()
    if not 0 <= args.foxglove <= 65535:
        raise ValueError(f"--foxglove must be a port in 0..65535, got {args.foxglove}")
    if not args.bag:
        raise ValueError("--foxglove serves what the recorder records: it cannot go with --no-bag")
    host = () if args.foxglove_host is None else ("--foxglove-host", args.foxglove_host)
    return ("--foxglove", str(args.foxglove), *host)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="bringup: %(message)s")
    quiet = args.quiet

    def log(text: str) -> None:
        if not quiet:
            print(f"bringup: {text}", file=sys.stderr, flush=True)

    try:
        scenario = load_scenario(args.scenario)
        duration = scenario.duration if args.duration is None else float(args.duration)
        if not (math.isfinite(duration) and duration > 0.0):
            raise ScenarioError(f"--duration must be > 0 s, got {args.duration}")
        for name in ("real_time_factor", "lockstep_timeout", "graph_timeout", "stall_timeout"):
            value = getattr(args, name)
            if not math.isfinite(value) or value < 0.0 or (value == 0.0 and name != "real_time_factor"):
                raise ScenarioError(f"--{name.replace('_', '-')} must be > 0, got {value}")
    except ScenarioError as error:
        print(f"bringup: {error}", file=sys.stderr)
        return EXIT_USAGE
    if not 0 <= args.realtime_priority <= 99:
        print(f"bringup: --realtime-priority must be in 0..99, got {args.realtime_priority}", file=sys.stderr)
        return EXIT_USAGE
    cpus = sorted(os.sched_getaffinity(0))
    if args.loop_cpu != -1 and args.loop_cpu not in cpus:
        print(f"bringup: --loop-cpu must be -1 or one of the CPUs this process may use {cpus}, "
              f"got {args.loop_cpu}", file=sys.stderr)
        return EXIT_USAGE
    try:
        live_view = live_view_arguments(args)
    except ValueError as error:
        print(f"bringup: {error}", file=sys.stderr)
        return EXIT_USAGE
    options = RunOptions(mode=args.mode, namespace=args.namespace, lockstep_timeout=args.lockstep_timeout,
                         real_time_factor=args.real_time_factor, graph_timeout=args.graph_timeout,
                         stall_timeout=args.stall_timeout, realtime_priority=args.realtime_priority,
                         loop_cpu=args.loop_cpu, bag=args.bag, recorder_args=live_view)
    out = args.out if args.out is not None else default_run_dir(scenario.name)
    domain_lock = None
    try:
        if args.domain_id == "auto":
            try:
                owner = owner_text(os.getpid(), args.namespace, str(out))
                domain_lock = claim_free_domain(AUTO_DOMAIN_IDS, owner,
                                                start=os.getpid() % len(AUTO_DOMAIN_IDS))
            except DomainBusy as error:
                raise GraphConflict(f"--domain-id auto: {error}", -1, running=False) from None
            os.environ["ROS_DOMAIN_ID"] = str(domain_lock.domain_id)
            log(f"running on ROS_DOMAIN_ID {domain_lock.domain_id} (--domain-id auto)")
        elif args.domain_id is not None:
            try:
                os.environ["ROS_DOMAIN_ID"] = str(parse_domain_id(args.domain_id))
            except ValueError as error:
                raise UnsupportedScenario(f"--domain-id: {error} (or auto)") from None
        record = run_graph(scenario, duration, out, options, log=log, progress=not quiet,
                           domain_lock=domain_lock)
    except Interrupted as error:
        print(f"bringup: {error}; stopped every node, wrote no results", file=sys.stderr)
        return 128 + error.signum
    except UnsupportedScenario as error:
        print(f"bringup: {error}", file=sys.stderr)
        return EXIT_USAGE
    except GraphConflict as error:
        print(f"bringup: {error}", file=sys.stderr)
        return EXIT_CONFLICT
    except (BringupError, OSError) as error:
        print(f"bringup: {error}", file=sys.stderr)
        return EXIT_ERROR
    finally:
        if domain_lock is not None:
            domain_lock.release()
    if not quiet:
        summary = format_summary(scenario.name, duration, record.metrics, record.wall, out).splitlines()
        written = ["trajectory.csv", "metrics.json", "graph.json"] + (
            ["latency.json"] if record.latency is not None else []) + (
            ["run.mcap"] if options.bag else [])
        print("\n".join(summary[:-1]))  # simulate's lines, but for what bringup writes
        print(f"  graph                {options.mode}, {record.steps_per_second:.0f} steps/s, "
              f"up after {record.graph_up:.1f} s")
        if record.latency is not None:
            print(format_latency(record.latency))
        print(f"  wrote {', '.join(str(out / name) for name in written)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
