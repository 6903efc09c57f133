"""bringup's launch plan: which processes a scenario needs, with which parameters (no ROS).

`node_parameters` maps a scenario onto each node's ROS parameters (typed after the nodes' own
parameter tables; a setting no node declares raises UnsupportedScenario), `plan_launch` writes
what the run's processes start from into DIR (scenario.yaml, a params file per node, the bag's
run_info.yaml) and returns the run's processes, each with its log file and its status file
DIR/status/<name>.jsonl (afsmc_common.status). The run itself is pendulum_experiment.bringup.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from afsmc_common import contract
from afsmc_common.parameters import plain_value
from afsmc_common.processes import ChildProcess

from .scenario import Scenario

PLANT, CONTROLLER, REFERENCE = "pendulum_sim", "afsmc_controller", "orbit_reference"
BAG_RECORDER = "recorder"
#: the node of `recorder` that holds its subscriptions (pendulum_bag.recorder)
BAG_RECORDER_SUBSCRIBER = "pendulum_recorder_subscriptions"
#: executable (console script) of each process, as `ros2 run afsmc_pendulum <exe>` names it
EXECUTABLES = {PLANT: "pendulum_sim", CONTROLLER: "afsmc_controller", REFERENCE: "orbit_reference",
               BAG_RECORDER: "recorder"}
JOINT_NAME, ACTUATOR_NAME = contract.JOINT_NAME, contract.ACTUATOR_NAME
#: reference window streamed ahead of the current time [s] and its publish period [s]: the
#: reference node may fall up to window - period = 1.75 s of plant time behind (0.6 s of wall time
#: at 3000 lockstep steps/s) before the controller runs out of reference, for 8000 points per
#: second of plant time (its default 1 s / 0.1 s: 0.9 s for 10000)
REFERENCE_WINDOW, REFERENCE_PUBLISH_PERIOD = 2.0, 0.25
#: the publish period in realtime [s]: plant time runs at wall speed there, so a window a
#: second keeps the controller 1 s of reference ahead, and the controller checks a 2001-point
#: window once a second instead of four times (each check is work in the 1 kHz loop's thread)
REALTIME_REFERENCE_PUBLISH_PERIOD = 1.0
#: sim time between two /clock messages in bringup's runs [s] (0: at every sample), and its
#: bound. The reference is the only node on sim time and publishes a window every 0.25 s (1 s in
#: realtime); /clock at every sample was two more deliveries per step (reference, recorder):
#: alternating runs gave about half the realtime late periods and 1.2 times the lockstep rate
#: with 10 ms (docs/performance.md). The samples' stamps never depend on it; lockstep stays
#: equal to `simulate`.
CLOCK_PERIOD, MAX_CLOCK_PERIOD = 0.01, 0.1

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
    cpu_latency: int = -1  # the CPU wake-up latency limit [us] they hold (-1: none)
    clock_period: float = CLOCK_PERIOD  # sim time between two /clock messages [s] (0: every sample)
    bag: bool = True  # record every topic to DIR/run.mcap with the `recorder` executable
    record: bool = True  # bringup records joint_states and controller_state itself
    recorder_args: tuple[str, ...] = ()  # more options of the `recorder` (the live view's)
    #: bringup opens the run: the reference also waits for bringup's own subscription to it
    #: (made once the graph is up); False for nodes started by hand
    gate: bool = False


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
        "pin_cpu": (options.loop_cpu, -1), "cpu_latency": (options.cpu_latency, -1),
        "clock_period": (options.clock_period, 0.0)})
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
        # the controller answers once its streams' listeners have met them: the plant and the
        # bag's recorder on command, the bag's recorder or bringup's own recording on
        # controller_state (a reader that met the writer first would lose the first messages)
        wanted[CONTROLLER].update({"joint_name": (JOINT_NAME, REQUIRED),
                                   "actuator_name": (ACTUATOR_NAME, REQUIRED),
                                   "wait_for_command_subscribers": (1 + int(options.bag), 0),
                                   "wait_for_state_subscribers": (int(options.bag) + int(options.record), 0),
                                   "realtime_priority": (options.realtime_priority, 0),
                                   "pin_cpu": (options.loop_cpu, -1),
                                   "cpu_latency": (options.cpu_latency, -1)})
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
        publish_period = (REALTIME_REFERENCE_PUBLISH_PERIOD if options.mode == "realtime"
                          else REFERENCE_PUBLISH_PERIOD)
        wanted[REFERENCE] = {**{name: (value, REQUIRED) for name, value in reference.items()},
                             "window": (REFERENCE_WINDOW, REQUIRED),
                             "publish_period": (publish_period, REQUIRED),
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
    running a graph that differs from `simulate`. The reference runs on sim time (the plant's
    /clock; the controller needs no clock, it answers each sample at its stamp), and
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
            elif plain_value(value) != plain_value(default):
                unsupported.append(f"{node} has no parameter {name} (scenario: {plain_value(value)!r})")
        if node == REFERENCE:  # the controller needs no clock: every sample carries its stamp
            values["use_sim_time"] = True
        if node == CONTROLLER:  # a sample lost to a best-effort reader would end determinism
            values["joint_states_reliability"] = "reliable"
        params[node] = values
    if unsupported:
        raise UnsupportedScenario(f"scenario {scenario.name} cannot run on the graph: "
                                  + "; ".join(unsupported) + " (simulate runs it offline)")
    if options.gate:
        _gate_the_reference(scenario, params)
    return params


def _gate_the_reference(scenario: Scenario, params: dict[str, dict]) -> None:
    """bringup opens the run: its own subscription to the reference, made once every process is
    up and matched, is the last one the reference waits for before its first window. Where the
    reference does not count it yet (a controller, no delay: bringup takes the rows' reference
    from controller_state), it waits for one more subscriber."""
    if REFERENCE not in params or "wait_for_subscribers" not in params[REFERENCE]:
        return
    delayed = int(params[PLANT].get("sensor.delay_periods", 0)) > 0
    if scenario.controller_enabled and not delayed:
        params[REFERENCE]["wait_for_subscribers"] += 1


def write_params_file(path: Path, node_name: str, namespace: str, parameters: dict) -> Path:
    """Write a `--params-file` for one node, keyed by its fully qualified name."""
    fqn = f"{namespace.rstrip('/')}/{node_name}"
    path.write_text(yaml.safe_dump({fqn: {"ros__parameters": parameters}}, sort_keys=False))
    return path



@dataclass
class LaunchPlan:
    """What a run starts: the sample stamps [ns], the nodes' parameters, the processes (in start
    order; the recorder first when there is a bag), and where the bag goes."""

    stamps: list[int]
    params: dict[str, dict]
    processes: dict[str, ChildProcess]
    bag: Path | None
    #: the rows' state comes from the plant's true_state (a sensor model)
    true_state: bool
    #: the sensor's delay [control periods]: a row's command answers the sample d periods back
    delay_periods: int
    #: the enclave every process starts in (graph_identity.run_enclave; None: none given)
    enclave: str | None = None

    @property
    def nodes(self) -> list[str]:
        """The ROS nodes of the run (the recorder excepted)."""
        return [name for name in self.processes if name != BAG_RECORDER]


def plan_launch(scenario: Scenario, duration: float, out: Path, options: RunOptions, params: dict,
                executable: Callable[[str], Path], bag: bool, enclave: str | None = None) -> LaunchPlan:
    """Write DIR/scenario.yaml, the params files and (with `bag`) the bag's run_info.yaml, and
    return the run's processes; `executable(name)` finds an installed console script. With
    `enclave` each process starts with `--ros-args --enclave ENCLAVE` (the run's name on the
    graph: graph_identity.run_enclave; ROS security stays off)."""
    in_enclave = ["--enclave", enclave] if enclave is not None else []
    timing = scenario.timing
    stamps = [timing.stamp_ns(k) for k in range(timing.steps_for(duration) + 1)]
    for sub in ("logs", "status"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    (out / "status" / "bringup.jsonl").unlink(missing_ok=True)  # this run's events only
    (out / "scenario.yaml").write_text(yaml.safe_dump(scenario.spec, sort_keys=False))
    processes: dict[str, ChildProcess] = {}
    if bag:
        processes[BAG_RECORDER] = _recorder_process(scenario, duration, out, options, executable,
                                                    ["--ros-args", *in_enclave] if in_enclave else [])
    for name, values in params.items():
        params_file = write_params_file(out / f"{name}.params.yaml", name, options.namespace, values)
        command = [str(executable(EXECUTABLES[name])), "--ros-args", "-r", f"__ns:={options.namespace}",
                   "-r", f"__node:={name}", "--params-file", str(params_file), *in_enclave]
        processes[name] = ChildProcess(name, command, out / "logs" / f"{name}.log",
                                       out / "status" / f"{name}.jsonl")
    return LaunchPlan(stamps, params, processes, out / "run.mcap" if bag else None,
                      bool(params[PLANT].get("publish_true_state", False)),
                      int(params[PLANT].get("sensor.delay_periods", 0)), enclave)


def _recorder_process(scenario: Scenario, duration: float, out: Path, options: RunOptions,
                      executable: Callable[[str], Path], ros_arguments: Sequence[str]) -> ChildProcess:
    """The `recorder --contract` process of the run's bag, its metadata in run_info.yaml
    (`ros_arguments`: a --ros-args section for its nodes, or none)."""
    run_info = out / "run_info.yaml"
    run_info.write_text(yaml.safe_dump({
        "scenario": {"name": scenario.name, "yaml": yaml.safe_dump(scenario.spec, sort_keys=False)},
        "bringup": {"mode": options.mode, "duration": duration, "namespace": options.namespace}},
        sort_keys=False))
    return ChildProcess(BAG_RECORDER, [
        str(executable(EXECUTABLES[BAG_RECORDER])), "--out", str(out / "run.mcap"),
        "--namespace", options.namespace, "--contract", "--metadata", str(run_info),
        *options.recorder_args, *ros_arguments],
        out / "logs" / "recorder.log", out / "status" / f"{BAG_RECORDER}.jsonl")


def write_manifest(path: Path, processes: Sequence[ChildProcess], env: dict[str, str]) -> None:
    """DIR/nodes.json: each process's pid, command line and log; the ROS environment."""
    manifest: dict[str, Any] = {p.name: {"pid": p.pid, "command": p.command, "log": str(p.log_path)}
                                for p in processes}
    manifest["environment"] = {k: env.get(k) for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE",
                                                        "RMW_IMPLEMENTATION")}
    path.write_text(json.dumps(manifest, indent=2) + "\n")
