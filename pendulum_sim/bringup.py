"""`bringup`: run a scenario on the ROS 2 graph and write what `simulate` writes.

    bringup --scenario NAME|FILE --duration S --mode lockstep|realtime --out DIR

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

Modes (DESIGN.md section 3): `lockstep` reproduces `simulate` sample for sample; `realtime` runs
the plant on its wall-clock timer (delta_l in a row is the controller's answer to that sample,
or to t_k-d with a delayed sensor, which the plant applies from when it arrives), and bringup
reports the command latency that the plant measured (publishing t_k -> receiving its command)
beside its own probe.

A node that dies once the loop runs (a killed plant, say) ends the run with status 1, but with
a bag recording not at once: the others stay up BAG_DRAIN_TIME s more, as they would beside a
rig whose driver died, so the bag records their reaction (the controller's watchdog commanding
delta_l = 0) and is closed whole; no trajectory.csv is written for the cut run. Without a bag
(--no-bag), or when the recorder itself died, bringup stops at once.

Exit status: 0 done; 1 a node died, the graph did not come up, the run stalled or lost samples;
2 bad arguments or a scenario the nodes cannot run (e.g. a sensor model the plant node lacks);
128 + signal number when SIGINT / SIGTERM / SIGHUP stopped it (every node is stopped first).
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

from .cdr import header_stamp_ns
from .closed_loop import COLUMNS, compute_metrics, write_metrics, write_trajectory
from .plant import time_from_nanoseconds
from .scenario import PACKAGE, Scenario, ScenarioError, load_scenario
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
JOINT_NAME, ACTUATOR_NAME = "pendulum", "string_actuator"
#: the controller_state signals a trajectory row takes, by trajectory column
STATE_SIGNALS = {"phi_ref": "phi_ref", "phi_dot_ref": "phi_dot_ref", "phi_ddot_ref": "phi_ddot_ref",
                 "delta_l": "delta_l", "s": "s", "p_hat": "p_hat"}
#: reference window streamed ahead of the current time [s] and its publish period [s]: the
#: reference node may fall up to window - period = 1.75 s of plant time behind (0.6 s of wall time
#: at 3000 lockstep steps/s) before the controller runs out of reference, for 8000 points per
#: second of plant time (its default 1 s / 0.1 s: 0.9 s for 10000)
REFERENCE_WINDOW, REFERENCE_PUBLISH_PERIOD = 2.0, 0.25

EXIT_ERROR, EXIT_USAGE = 1, 2


class BringupError(RuntimeError):
    """A run that cannot start or complete; the message is the one line the user sees."""


class NodeExited(BringupError):
    """A node of the graph exited by itself (or was killed) while the graph ran."""

    def __init__(self, message: str, node: str) -> None:
        super().__init__(message)
        self.node = node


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
    namespace: str = "/pendulum"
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
    from afsmc_controller.node import PARAMETERS as controller_table
    from upo_planner.reference_node import PARAMETERS as reference_table

    from .node import PARAMETERS as plant_table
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
    from upo_planner.reference_node import REFERENCE_OPTIONS

    from .instruments import ActuatorConfig, SensorConfig

    timing, plant = scenario.timing, scenario.plant
    wanted: dict[str, dict] = {}
    delayed = getattr(plant, "sensor", SensorConfig()).delay_periods > 0
    plant_wanted = {
        "mode": options.mode, "control_period": timing.control_period, "substeps": timing.substeps,
        "t0": timing.t0, "initial_state": plant.initial_state,
        "lockstep_timeout": options.lockstep_timeout, "real_time_factor": options.real_time_factor,
        "duration": duration, "joint_name": JOINT_NAME, "actuator_name": ACTUATOR_NAME,
        **{f"model.{k}": v for k, v in plant.parameters.as_dict().items()},
        **{f"disturbance.{k}": getattr(plant.disturbance, k) for k in ("bias", "amplitude", "frequency",
                                                                      "phase")},
    }
    wanted[PLANT] = {name: (value, REQUIRED) for name, value in plant_wanted.items()}
    # the run starts once everyone who must hear it from its first sample listens: the
    # controller, bringup's own recording (it also drives a controller-less plant) and the bag
    listeners = (int(scenario.controller_enabled) + int(options.bag)
                 + int(options.record or not scenario.controller_enabled))
    wanted[PLANT]["wait_for_subscribers"] = (listeners, 0)
    wanted[PLANT]["realtime_priority"] = (options.realtime_priority, 0)
    wanted[PLANT]["pin_cpu"] = (options.loop_cpu, -1)
    sensor = getattr(plant, "sensor", SensorConfig())
    ideal_sensor = SensorConfig(seed=sensor.seed)
    if not sensor.ideal:
        # simulate's rows hold the true state at t_k; with a sensor model joint_states carries the
        # measurement (quantised, noisy, delayed, maybe without rate): the rows then come from
        # the plant's true_state, which bringup's recording and the bag hear from the first sample
        wanted[PLANT]["publish_true_state"] = (True, False)
        wanted[PLANT]["wait_for_true_state_subscribers"] = (int(options.bag) + int(options.record), 0)
    wanted[PLANT].update({f"sensor.{k}": (v, getattr(ideal_sensor, k)) for k, v in sensor.as_dict().items()})
    actuator = getattr(plant, "actuator", ActuatorConfig())
    wanted[PLANT].update({f"actuator.{k}": (v, getattr(ActuatorConfig(), k))
                          for k, v in actuator.as_dict().items()})
    if scenario.controller_enabled:
        defaults = AfsmcConfig().as_dict()
        wanted[CONTROLLER] = {name: (value, defaults[name])
                              for name, value in scenario.controller.as_dict().items()}
        wanted[CONTROLLER].update({f"nominal.{k}": (v, REQUIRED)
                                   for k, v in scenario.nominal.as_dict().items()})
        wanted[CONTROLLER].update({"joint_name": (JOINT_NAME, REQUIRED),
                                   "actuator_name": (ACTUATOR_NAME, REQUIRED),
                                   "realtime_priority": (options.realtime_priority, 0),
                                   "pin_cpu": (options.loop_cpu, -1)})
    if scenario.reference is not None:
        spec = dict(scenario.spec.get("reference") or {})
        kind = str(spec.pop("type"))
        if kind not in REFERENCE_OPTIONS:
            raise UnsupportedScenario(f"scenario {scenario.name}: the {REFERENCE} node streams "
                                      f"{sorted(REFERENCE_OPTIONS)}, not reference type {kind!r} "
                                      "(simulate runs it offline)")
        wanted[REFERENCE] = {"reference_type": (kind, REQUIRED),
                             **{name: (value, REQUIRED) for name, value in spec.items()},
                             "window": (REFERENCE_WINDOW, REQUIRED),
                             "publish_period": (REFERENCE_PUBLISH_PERIOD, REQUIRED),
                             "sample_period": (timing.control_period, REQUIRED),
                             "joint_name": (JOINT_NAME, REQUIRED),
                             # the first window waits for everyone who must hear the whole run:
                             # the controller, the bag's recorder, bringup's own recording
                             # (bringup's own takes the rows' reference from the windows
                             # without a controller, or with a delayed sensor)
                             "wait_for_subscribers": (
                                 int(scenario.controller_enabled) + int(options.bag)
                                 + int(not scenario.controller_enabled or delayed), 0)}
    return wanted


def node_parameters(scenario: Scenario, duration: float, options: RunOptions) -> dict[str, dict]:
    """Return {node name: ROS parameters} for the nodes the scenario needs.

    The plant takes the true parameters, disturbance, initial state and time base; the controller
    its AfsmcConfig and the nominal model; the reference its type and options, sampled at the
    control period so that the controller finds the reference at every sample time exactly.
    A disabled controller starts no controller node; no reference starts no reference node.
    Values are typed after each node's parameter table; a scenario setting that a node does not
    declare (e.g. a sensor model the plant node lacks) raises BringupError naming it, rather than
    running a graph that differs from `simulate`. Controller and reference run on sim time.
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
    """What the recorder received: serialized messages by stamp [ns], and wall receive times."""

    joint_states: dict[int, bytes] = field(default_factory=dict)
    #: the plant's true_state by stamp (runs with a sensor model: the rows' phi, phi_dot)
    true_state: dict[int, bytes] = field(default_factory=dict)
    controller_state: dict[int, bytes] = field(default_factory=dict)
    commands: dict[int, bytes] = field(default_factory=dict)
    received_ns: dict[int, int] = field(default_factory=dict)
    command_received_ns: dict[int, int] = field(default_factory=dict)
    references: list[bytes] = field(default_factory=list)
    latest_stamp_ns: int | None = None


class GraphRecorder:
    """bringup's own node: checks the graph, records its topics, drives a controller-less lockstep."""

    def __init__(self, namespace: str, nodes: Sequence[str], drive_commands: bool,
                 record_reference: bool, probe_commands: bool = False, record: bool = True,
                 true_state: bool = False) -> None:
        import rclpy
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import JointTrajectory

        self.namespace = namespace.rstrip("/") or ""
        self.nodes = list(nodes)
        self.recording = Recording()
        self.node = rclpy.create_node("bringup_recorder", namespace=namespace or "/")
        # KEEP_ALL: a keep-last reader, however deep, lost samples here when it fell behind
        qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
        stream_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                                reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
        self.topic = {name: f"{self.namespace}/{name}"
                      for name in ("joint_states", "true_state", "command", "controller_state",
                                   "reference")}
        self.topic["clock"] = "/clock"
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
        self._JointState = JointState
        self.command_publisher = (self.node.create_publisher(JointState, self.topic["command"], stream_qos)
                                  if drive_commands else None)
        self.driving = False

    # callbacks: keep them short; messages are decoded after the run
    def _on_joint_states(self, data: bytes) -> None:
        stamp = header_stamp_ns(data)
        rec = self.recording
        if stamp not in rec.joint_states:
            rec.joint_states[stamp] = data
            rec.received_ns[stamp] = time.monotonic_ns()
        rec.latest_stamp_ns = stamp if rec.latest_stamp_ns is None else max(rec.latest_stamp_ns, stamp)
        if self.driving:
            self.send_zero_command(stamp)

    def _on_true_state(self, data: bytes) -> None:
        self.recording.true_state.setdefault(header_stamp_ns(data), data)

    def _on_controller_state(self, data: bytes) -> None:
        self.recording.controller_state.setdefault(header_stamp_ns(data), data)

    def _on_command(self, data: bytes) -> None:
        stamp = header_stamp_ns(data)
        if stamp not in self.recording.commands:
            self.recording.commands[stamp] = data
            self.recording.command_received_ns[stamp] = time.monotonic_ns()

    def _on_reference(self, data: bytes) -> None:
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


# --- turning the recording into the run's rows ----------------------------------------------------

def reference_table(references: Sequence[bytes]) -> dict[int, tuple[float, float, float]]:
    """Return {sample time [ns]: (phi_d, phi_dot_d, phi_ddot_d)} from streamed reference windows."""
    from rclpy.serialization import deserialize_message
    from trajectory_msgs.msg import JointTrajectory

    table: dict[int, tuple[float, float, float]] = {}
    for data in references:
        msg = deserialize_message(data, JointTrajectory)
        start = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        for point in msg.points:
            offset = point.time_from_start.sec * 1_000_000_000 + point.time_from_start.nanosec
            table[start + offset] = (point.positions[0], point.velocities[0], point.accelerations[0])
    return table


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
    index: dict[str, int] | None = None
    windows = reference and (not controller or delay_periods > 0)
    table = reference_table(recording.references) if windows else {}
    states = recording.true_state if true_state else recording.joint_states
    for k, stamp in enumerate(stamps):
        data = states.get(stamp)
        if data is None:
            missing_states.append(stamp)
            continue
        state = deserialize_message(data, JointState)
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
            cs = deserialize_message(cs_data, JointState)
            if index is None:
                index = {name: i for i, name in enumerate(cs.name)}
                absent = sorted(set(STATE_SIGNALS.values()) - set(index))
                if absent:
                    raise BringupError(f"controller_state lacks the signals {absent}; has {list(cs.name)}")
            signals = {col: cs.position[index[sig]] for col, sig in STATE_SIGNALS.items()}
            ref = (table[stamp] if windows else
                   (signals["phi_ref"], signals["phi_dot_ref"], signals["phi_ddot_ref"]))
            rows.append((t, phi, phi_dot, *ref, signals["delta_l"], signals["s"], signals["p_hat"]))
        else:
            ref = table[stamp] if reference else (nan, nan, nan)
            rows.append((t, phi, phi_dot, *ref, 0.0, nan, nan))
    data = np.array(rows, dtype=float).reshape(-1, len(COLUMNS))
    return Rows(data, missing_states, missing_controller, missing_reference)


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


def run_graph(scenario: Scenario, duration: float, out: Path, options: RunOptions,
              log: Callable[[str], None] = lambda text: None, progress: bool = True,
              write: bool = True, record: bool = True) -> RunRecord:
    """Start the scenario's nodes, run them for `duration` s of plant time and return the run.

    record=False (the benchmark's graph alone): bringup subscribes to nothing once the graph is
    up, waits for the plant to log that it reached the duration, and returns the plant's own
    steps/s; no rows, no metrics, nothing written.
    """
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.signals import SignalHandlerOptions

    if not record:
        options = dataclasses.replace(options, bag=False, record=False)  # nothing recorded, no bag
    timing = scenario.timing
    steps = timing.steps_for(duration)
    stamps = [timing.stamp_ns(k) for k in range(steps + 1)]
    t_end = time_from_nanoseconds(stamps[-1])
    params = node_parameters(scenario, duration, options)
    # a sensor model: the rows' state from the plant's true_state, commands d periods behind
    true_state = bool(params[PLANT].get("publish_true_state", False))
    delay_periods = int(params[PLANT].get("sensor.delay_periods", 0))
    out.mkdir(parents=True, exist_ok=True)
    (out / "logs").mkdir(exist_ok=True)
    (out / "scenario.yaml").write_text(yaml.safe_dump(scenario.spec, sort_keys=False))
    env = child_environment()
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
                last = p.last_log_line()
                raise NodeExited(f"node {p.name} exited with status {code} {what}"
                                 f" (log {p.log_path}{': ' + last if last else ''})", p.name)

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

    first_nodes = [n for n in (PLANT, CONTROLLER) if n in processes]
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    recorder = None
    executor = None
    started = time.monotonic()
    with SignalGuard() as guard:
        try:
            uncontrolled = CONTROLLER not in processes
            recorder = GraphRecorder(options.namespace, list(processes), drive_commands=uncontrolled,
                                     record_reference=REFERENCE in processes and (
                                         uncontrolled or delay_periods > 0),
                                     probe_commands=record and options.mode == "realtime",
                                     record=record, true_state=true_state)
            executor = EventsExecutor()
            executor.add_node(recorder.node)

            def wait_for_log(process: NodeProcess, lines: Sequence[str], what: str) -> None:
                deadline = started + options.graph_timeout
                while True:
                    guard.check(f"while {what}")
                    check_alive(f"while {what}")
                    text = process.log_path.read_text(errors="replace")
                    missing = [line for line in lines if not re.search(re.escape(line) + r"$", text,
                                                                        re.MULTILINE)]
                    if not missing:
                        return
                    if time.monotonic() > deadline:
                        raise BringupError(f"the graph did not come up within {options.graph_timeout:g} s: "
                                           f"{process.name} has not logged " + "; ".join(missing))
                    executor.spin_once(timeout_sec=0.05)

            def wait_for(nodes: Sequence[str], what: str) -> None:
                deadline = started + options.graph_timeout
                while True:
                    guard.check(f"while {what}")
                    check_alive(f"while {what}")
                    missing = recorder.missing(nodes)
                    if not missing:
                        return
                    if time.monotonic() > deadline:
                        raise BringupError(f"the graph did not come up within {options.graph_timeout:g} s: "
                                           + "; ".join(missing))
                    executor.spin_once(timeout_sec=0.05)

            if bag_process is not None:  # first, so that it hears the run from its first message
                bag_process.start(env)
                log(f"started {BAG_RECORDER} (pid {bag_process.pid}) writing {out / 'run.mcap'}")
                write_manifest()
                wait_for([BAG_RECORDER], "waiting for the recorder")
            for name in first_nodes:
                processes[name].start(env)
                log(f"started {name} (pid {processes[name].pid})")
            write_manifest()
            wait_for(first_nodes, "waiting for the plant and the controller")
            if bag_process is not None:  # the streams must reach the bag from their first sample
                streams = [recorder.topic["joint_states"], recorder.topic["clock"]]
                if true_state:
                    streams.append(recorder.topic["true_state"])
                if CONTROLLER in processes:
                    streams += [recorder.topic["command"], recorder.topic["controller_state"]]
                wait_for_log(bag_process, [f"matched {topic}" for topic in streams],
                             "waiting for the recorder to meet the nodes")
            if REFERENCE in processes:
                processes[REFERENCE].start(env)
                log(f"started {REFERENCE} (pid {processes[REFERENCE].pid})")
                write_manifest()
                wait_for(list(processes), "waiting for the reference")
            graph_up = time.monotonic() - started
            log(f"graph up after {graph_up:.1f} s; running {duration:g} s in {options.mode} mode")
            if recorder.command_publisher is not None:
                recorder.start_driving()
            bar = Progress(sys.stderr, time_from_nanoseconds(stamps[0]), t_end, enabled=progress)
            rec = recorder.recording
            last_stamp, last_change = None, time.monotonic()
            need_controller = CONTROLLER in processes
            if not record:
                _wait_for_plant_finish(processes[PLANT], steps, options, guard, check_alive,
                                       lambda: spin_for(executor, 0.1))
            watch = (LockstepWatch(rec, stamps, processes)
                     if options.mode == "lockstep" and need_controller else None)
            try:
                while record:
                    spin_for(executor, 0.1)
                    guard.check("during the run")
                    check_alive("during the run")
                    now = time.monotonic()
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
                    last_answered = stamps[max(0, len(stamps) - 1 - delay_periods)]
                    if stamps[-1] in (rec.true_state if true_state else rec.joint_states) and (
                            not need_controller or last_answered in rec.controller_state):
                        break
            finally:
                bar.close()
            # the last messages of the run may still be in flight on the other topics; a
            # recorder that fell behind on a loaded machine drains what the nodes' writers still
            # hold before they are stopped (a stopped writer takes its history with it)
            spin_for(executor, BAG_DRAIN_TIME if bag_process is not None else 0.2)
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
            raise NodeExited(f"{error}; the bag {out / 'run.mcap'} holds the run up to it and the "
                             "graph's reaction", error.node) from None
        finally:
            statuses = stop_processes([p for p in processes.values() if p is not bag_process],
                                      options.stop_timeout)
            if bag_process is not None:  # last: it finishes the bag once the nodes are quiet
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
    if not record:
        plant_report = parse_plant_summary(processes[PLANT].log_path) or {}
        return RunRecord(scenario, duration, None, None, math.nan,
                         plant_report.get("steps_per_second", math.nan), None, out, graph_up, plant_report)
    rows = assemble_rows(rec, stamps, need_controller, scenario.reference is not None,
                         delay_periods, true_state)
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
    metrics = compute_metrics(rows.data[:, 0], rows.data[:, 1], rows.data[:, 3], rows.data[:, 6],
                              scenario.window(duration), timing.control_period)
    graph = {"mode": options.mode, "steps_per_second": steps_per_second, "wall": wall,
             "graph_up": graph_up, "samples": len(stamps), "rows": int(rows.data.shape[0]),
             "plant": plant_report}
    if write:
        write_trajectory(out / "trajectory.csv", rows.data)
        write_metrics(out / "metrics.json", metrics)
        (out / "graph.json").write_text(json.dumps(graph, indent=2) + "\n")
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
    try:
        record = run_graph(scenario, duration, out, options, log=log, progress=not quiet)
    except Interrupted as error:
        print(f"bringup: {error}; stopped every node, wrote no results", file=sys.stderr)
        return 128 + error.signum
    except UnsupportedScenario as error:
        print(f"bringup: {error}", file=sys.stderr)
        return EXIT_USAGE
    except (BringupError, OSError) as error:
        print(f"bringup: {error}", file=sys.stderr)
        return EXIT_ERROR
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
