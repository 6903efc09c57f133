"""Run the loop across two hosts: the plant (and the bag) on one, controller and reference on the other.

    # on the rig's computer (the plant host), e.g. 10.231.0.1:
    python scripts/two_hosts.py plant --peer 10.231.0.2 --scenario generic_orbit --duration 10 \\
        --mode lockstep --out runs/two_hosts
    # on the controller's computer, e.g. 10.231.0.2 (same scenario, duration and mode):
    python scripts/two_hosts.py controller --peer 10.231.0.1 --scenario generic_orbit --duration 10 \\
        --mode lockstep --out runs/two_hosts_controller

Each side starts its nodes the way `bringup` does (the installed executables, a parameters file
each, made by bringup's node_parameters from the scenario) with DDS discovery limited to the
link: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and ROS_STATIC_PEERS=<the other host's address>
(Jazzy: a node discovers the nodes of its own host and of the static peers, unicast, nothing
else; both hosts need the same ROS_DOMAIN_ID). docs/two_hosts.md says how to set the hosts up.

plant side: starts `recorder --contract` (the bag, OUT/run.mcap), then the plant, which waits
until the controller and the recorder listen; runs until the plant reached the duration; stops
both (the plant first, once the bag had BAG_DRAIN_TIME s to receive the last answers); then
writes what `bringup` writes, from the bag: OUT/trajectory.csv and metrics.json (the columns and
keys of `simulate`), graph.json, and in realtime latency.json (the plant's command latency and
late share: publishing t_k -> receiving the command for t_k, across the link).

controller side: starts the controller; once it sees the plant and the recorder in the graph
(the plant's joint_states, their subscriptions to command and controller_state), the
reference, which streams once the controller and the recorder listen; runs until the plant has
left the graph (the plant side stopped it), then stops both.

Either side: SIGINT / SIGTERM stop its nodes (exit 128 + signal); a node that exits, or a graph
that does not come up within --graph-timeout, ends it with one line and status 1; bad arguments,
status 2. The scenario must have a controller (the split has nothing to put on the controller's
host otherwise).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import yaml  # noqa: E402

from afsmc_common.codec import header_stamp_ns  # noqa: E402
from afsmc_common.processes import ChildProcess as NodeProcess  # noqa: E402
from afsmc_common.processes import StopRequest, stop_processes  # noqa: E402
from pendulum_experiment.bringup import BAG_DRAIN_TIME, check_stop  # noqa: E402
from pendulum_experiment.closed_loop import compute_metrics, write_metrics, write_trajectory  # noqa: E402
from pendulum_experiment.installed import child_environment, find_executable  # noqa: E402
from pendulum_experiment.launch_plan import (  # noqa: E402
    BAG_RECORDER,
    CONTROLLER,
    EXECUTABLES,
    PLANT,
    REFERENCE,
    BringupError,
    Interrupted,
    RunOptions,
    node_parameters,
    write_params_file,
)
from pendulum_experiment.run_rows import Recording, assemble_rows, plant_counters, plant_latency  # noqa: E402
from pendulum_experiment.scenario import ScenarioError, load_scenario  # noqa: E402

EXIT_ERROR, EXIT_USAGE = 1, 2
#: how often a side looks at its nodes' logs and at the graph [s]
POLL = 0.05


def link_environment(peers: Sequence[str], discovery_range: str = "LOCALHOST",
                     base: dict[str, str] | None = None) -> dict[str, str]:
    """The nodes' environment on one host: bringup's, with discovery limited to this host and
    the static peers (ROS_AUTOMATIC_DISCOVERY_RANGE, ROS_STATIC_PEERS: addresses separated by ;)."""
    env = child_environment(base)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = discovery_range
    env["ROS_STATIC_PEERS"] = ";".join(peers)
    return env


def side_parameters(scenario, duration: float, options: RunOptions) -> dict[str, dict]:
    """bringup's parameters of the nodes, but for listeners: here no bringup recording listens,
    only the controller and the bag's recorder (the plant waits for both on joint_states, the
    reference for both on reference; true_state for the recorder alone)."""
    if not scenario.controller_enabled:
        raise BringupError(f"scenario {scenario.name} has no controller: nothing to run on the "
                           "controller's host (run it with bringup on one host)")
    params = node_parameters(scenario, duration, options)
    params[PLANT]["wait_for_subscribers"] = 2
    if "wait_for_true_state_subscribers" in params[PLANT]:
        params[PLANT]["wait_for_true_state_subscribers"] = 1
    if REFERENCE in params:
        params[REFERENCE]["wait_for_subscribers"] = 2
    return params


def node_command(name: str, namespace: str, params_file: Path) -> list[str]:
    return [str(find_executable(EXECUTABLES[name])), "--ros-args", "-r", f"__ns:={namespace}",
            "-r", f"__node:={name}", "--params-file", str(params_file)]


def network_namespace(pid: int | None) -> str | None:
    """The network namespace of process `pid` (e.g. 'net:[4026531840]'), None if unknown."""
    try:
        return os.readlink(f"/proc/{pid}/ns/net")
    except (OSError, TypeError):
        return None


class Side:
    """The nodes of one host: started, watched, stopped; nodes.json lists them."""

    def __init__(self, out: Path, env: dict[str, str], guard: StopRequest) -> None:
        self.out, self.env, self.guard = out, env, guard
        self.processes: dict[str, NodeProcess] = {}
        self.network_namespaces: dict[str, str | None] = {}  # of each node, read when it started
        self.limit: tuple[float, str] | None = None  # (monotonic deadline, the error then)

    def allow(self, seconds: float, message: str) -> None:
        """From now on, time out after `seconds` s with `message` (BringupError)."""
        self.limit = (time.monotonic() + seconds, message)

    def start(self, name: str, command: list[str]) -> NodeProcess:
        process = NodeProcess(name, command, self.out / "logs" / f"{name}.log",
                              self.out / "status" / f"{name}.jsonl")
        process.start(self.env)
        self.processes[name] = process
        self.network_namespaces[name] = network_namespace(process.pid)
        self.write_manifest()
        return process

    def write_manifest(self) -> None:
        manifest = {name: {"pid": p.pid, "command": p.command, "log": str(p.log_path),
                           "network_namespace": self.network_namespaces.get(name)}
                    for name, p in self.processes.items()}
        manifest["environment"] = {k: self.env.get(k) for k in (
            "ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS", "RMW_IMPLEMENTATION")}
        (self.out / "nodes.json").write_text(json.dumps(manifest, indent=2) + "\n")

    def check(self, what: str) -> None:
        """Raise if a signal came, a node exited, or the time is up."""
        check_stop(self.guard, what)
        for p in self.processes.values():
            code = p.returncode()
            if code is not None:
                last = p.last_log_line()
                raise BringupError(f"node {p.name} exited with status {code} {what}"
                                   f" (log {p.log_path}{': ' + last if last else ''})")
        if self.limit is not None and time.monotonic() > self.limit[0]:
            raise BringupError(self.limit[1])

    def wait_for_events(self, process: NodeProcess, event: str, what: str,
                        topics: Sequence[str] = ()) -> None:
        """Wait for `process`'s status event `event` (one per topic of `topics`, if given)."""
        while True:
            self.check(what)
            found = process.events(event)
            if found and set(topics) <= {e.get("topic") for e in found}:
                return
            time.sleep(POLL)

    def stop(self, names: Sequence[str], timeout: float = 5.0) -> None:
        stop_processes([self.processes[n] for n in names if n in self.processes], timeout)


# --- the plant's host --------------------------------------------------------------------------

def run_plant_side(args: argparse.Namespace, log) -> dict:
    from pendulum_bag.recorder import subscribed_up_front  # rclpy, like the other ROS imports here

    scenario = load_scenario(args.scenario)
    duration = scenario.duration if args.duration is None else float(args.duration)
    options = RunOptions(mode=args.mode, namespace=args.namespace, realtime_priority=args.realtime_priority,
                         loop_cpu=args.loop_cpu, record=False)
    params = side_parameters(scenario, duration, options)
    out = args.out
    (out / "logs").mkdir(parents=True, exist_ok=True)
    (out / "scenario.yaml").write_text(yaml.safe_dump(scenario.spec, sort_keys=False))
    plant_params = write_params_file(out / f"{PLANT}.params.yaml", PLANT, args.namespace, params[PLANT])
    run_info = out / "run_info.yaml"
    run_info.write_text(yaml.safe_dump({
        "scenario": {"name": scenario.name, "yaml": yaml.safe_dump(scenario.spec, sort_keys=False)},
        "two_hosts": {"side": "plant", "mode": args.mode, "duration": duration,
                      "namespace": args.namespace, "peers": ";".join(args.peer)}}, sort_keys=False))
    timing = scenario.timing
    steps = timing.steps_for(duration)
    stamps = [timing.stamp_ns(k) for k in range(steps + 1)]
    true_state = bool(params[PLANT].get("publish_true_state", False))
    delay_periods = int(params[PLANT].get("sensor.delay_periods", 0))
    env = link_environment(args.peer, args.discovery_range)
    prefix = "/" + args.namespace.strip("/")
    with StopRequest(hangup=True, restore=True) as guard:
        side = Side(out, env, guard)
        try:
            side.allow(args.graph_timeout, f"no answer from the controller's host within "
                       f"{args.graph_timeout:g} s: is its side running, with --peer set to this "
                       "host's address, and the same ROS_DOMAIN_ID?")
            recorder = side.start(BAG_RECORDER, [
                str(find_executable(EXECUTABLES[BAG_RECORDER])), "--out", str(out / "run.mcap"),
                "--namespace", args.namespace, "--contract", "--metadata", str(run_info)])
            log(f"started {BAG_RECORDER} (pid {recorder.pid}) writing {out / 'run.mcap'}")
            # joint_states and command it subscribes to once their publisher and loop reader are
            # there, and the plant and the controller wait for it on them (wait_for_subscribers,
            # wait_for_command_subscribers)
            side.wait_for_events(recorder, "subscribed", "while waiting for the recorder",
                                 subscribed_up_front(args.namespace))
            plant = side.start(PLANT, node_command(PLANT, args.namespace, plant_params))
            log(f"started {PLANT} (pid {plant.pid}); waiting for the controller's host "
                f"({', '.join(args.peer)})")
            side.wait_for_events(plant, "started", "while waiting for the controller")
            side.allow(args.run_timeout, f"the run took more than {args.run_timeout:g} s")
            started = time.monotonic()
            log(f"the loop runs ({args.mode}, {duration:g} s of plant time)")
            side.wait_for_events(plant, "finished", "during the run")
            wall = time.monotonic() - started
            drain_end = time.monotonic() + BAG_DRAIN_TIME  # the last answers reach the bag
            while time.monotonic() < drain_end:
                side.check("while the bag received the last answers")
                time.sleep(POLL)
        finally:
            side.stop([PLANT])
            side.stop([BAG_RECORDER])  # last: it finishes the bag once the plant is quiet
            side.write_manifest()
    recording = read_recording(out / "run.mcap", prefix, true_state)
    rows = assemble_rows(recording, stamps, controller=True, reference=scenario.reference is not None,
                         delay_periods=delay_periods, true_state=true_state)
    lost = len(rows.missing_states) + len(rows.missing_controller) + len(rows.missing_reference)
    lacks = (f"{len(rows.missing_states)} state, {len(rows.missing_controller)} controller_state and "
             f"{len(rows.missing_reference)} reference samples of {len(stamps)}")
    if lost and args.mode == "lockstep":
        raise BringupError(f"the bag lacks {lacks}")
    if lost:
        log(f"the bag lacks {lacks}; trajectory.csv has the {rows.data.shape[0]} complete rows")
    if rows.data.shape[0] == 0:
        raise BringupError("no complete sample was recorded")
    report = plant_counters(side.processes[PLANT]) or {}
    if args.mode == "lockstep" and report.get("lockstep_timeouts"):
        log(f"warning: the plant held its last command {report['lockstep_timeouts']} times "
            "(lockstep timeouts): this run is not the deterministic one")
    metrics = compute_metrics(rows.data[:, 0], rows.data[:, 1], rows.data[:, 3], rows.data[:, 6],
                              scenario.window(duration), timing.control_period)
    write_trajectory(out / "trajectory.csv", rows.data)
    write_metrics(out / "metrics.json", metrics)
    graph = {"mode": args.mode, "wall": wall, "samples": len(stamps), "rows": int(rows.data.shape[0]),
             "plant": report, "peers": list(args.peer)}
    (out / "graph.json").write_text(json.dumps(graph, indent=2) + "\n")
    latency = None
    if args.mode == "realtime":
        latency = plant_latency(report, timing.control_period)
        (out / "latency.json").write_text(json.dumps(latency, indent=2) + "\n")
    return {"metrics": metrics, "latency": latency, "wall": wall, "duration": duration,
            "scenario": scenario.name}


def read_recording(bag: Path, prefix: str, true_state: bool) -> Recording:
    """The bag's joint_states, true_state, controller_state (first per stamp, as bringup keeps
    them) and reference windows, as bringup's own Recording."""
    from mcap.reader import make_reader

    recording = Recording()
    by_topic = {f"{prefix}/joint_states": recording.joint_states,
                f"{prefix}/controller_state": recording.controller_state}
    if true_state:
        by_topic[f"{prefix}/true_state"] = recording.true_state
    with open(bag, "rb") as handle:
        for _, channel, message in make_reader(handle).iter_messages(log_time_order=True):
            if channel.topic in by_topic:
                by_topic[channel.topic].setdefault(header_stamp_ns(message.data), message.data)
            elif channel.topic == f"{prefix}/reference":
                recording.references.append(message.data)
    return recording


# --- the controller's host ---------------------------------------------------------------------

def run_controller_side(args: argparse.Namespace, log) -> dict:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    scenario = load_scenario(args.scenario)
    duration = scenario.duration if args.duration is None else float(args.duration)
    options = RunOptions(mode=args.mode, namespace=args.namespace, realtime_priority=args.realtime_priority,
                         loop_cpu=args.loop_cpu, record=False)
    params = side_parameters(scenario, duration, options)
    out = args.out
    (out / "logs").mkdir(parents=True, exist_ok=True)
    files = {name: write_params_file(out / f"{name}.params.yaml", name, args.namespace, params[name])
             for name in (CONTROLLER, REFERENCE) if name in params}
    env = link_environment(args.peer, args.discovery_range)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = env["ROS_AUTOMATIC_DISCOVERY_RANGE"]
    os.environ["ROS_STATIC_PEERS"] = env["ROS_STATIC_PEERS"]
    prefix = "/" + args.namespace.strip("/")
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    probe = rclpy.create_node("two_hosts_controller_side")  # outside the namespace the bag records
    executor = SingleThreadedExecutor()
    executor.add_node(probe)
    plant_seen = False

    def plant_in_graph() -> bool:
        return (PLANT, prefix) in {(n, ns) for n, ns in probe.get_node_names_and_namespaces()}

    with StopRequest(hangup=True, restore=True) as guard:
        side = Side(out, env, guard)
        try:
            controller = side.start(CONTROLLER, node_command(CONTROLLER, args.namespace, files[CONTROLLER]))
            log(f"started {CONTROLLER} (pid {controller.pid}); waiting for the plant's host "
                f"({', '.join(args.peer)})")
            graph_deadline = time.monotonic() + args.graph_timeout
            while True:
                side.check("while waiting for the plant's host")
                missing = [what for what, ok in (
                    ("the plant", plant_in_graph()),
                    ("the plant's joint_states", probe.count_publishers(f"{prefix}/joint_states") >= 1),
                    ("the plant and the recorder on command",
                     probe.count_subscribers(f"{prefix}/command") >= 2),
                    ("the recorder on controller_state",
                     probe.count_subscribers(f"{prefix}/controller_state") >= 1),
                    ("the recorder on reference", probe.count_subscribers(f"{prefix}/reference") >= 2),
                ) if not ok]
                if not missing:
                    break
                if time.monotonic() > graph_deadline:
                    raise BringupError(f"the graph did not come up within {args.graph_timeout:g} s: "
                                       "not seen: " + ", ".join(missing))
                executor.spin_once(timeout_sec=POLL)
            plant_seen = True
            side.allow(args.run_timeout, f"the run took more than {args.run_timeout:g} s")
            if REFERENCE in files:
                reference = side.start(REFERENCE, node_command(REFERENCE, args.namespace, files[REFERENCE]))
                log(f"started {REFERENCE} (pid {reference.pid})")
            log("running until the plant leaves the graph")
            while plant_in_graph():
                side.check("during the run")
                executor.spin_once(timeout_sec=0.2)
            log("the plant left the graph: stopping")
        finally:
            side.stop([REFERENCE, CONTROLLER])
            side.write_manifest()
            executor.shutdown()
            probe.destroy_node()
            rclpy.try_shutdown()
    return {"plant_seen": plant_seen}


# --- command line ------------------------------------------------------------------------------

def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="two_hosts.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("side", choices=("plant", "controller"),
                        help="plant: plant and bag on this host; controller: controller and reference")
    parser.add_argument("--peer", action="append", required=True, metavar="ADDRESS",
                        help="the other host's address (ROS_STATIC_PEERS; repeat for several)")
    parser.add_argument("--scenario", default="generic_orbit",
                        help="a shipped scenario's name or a YAML file (the same on both hosts)")
    parser.add_argument("--duration", type=float, default=None, help="plant time to run [s] (both hosts)")
    parser.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep", help="both hosts")
    parser.add_argument("--out", type=Path, required=True, help="output directory of this side")
    parser.add_argument("--namespace", default=RunOptions.namespace, help="namespace of the nodes")
    parser.add_argument("--discovery-range", choices=("LOCALHOST", "SUBNET"), default="LOCALHOST",
                        help="ROS_AUTOMATIC_DISCOVERY_RANGE besides the static peers (default "
                             "LOCALHOST: this host and the peers only)")
    parser.add_argument("--graph-timeout", type=float, default=120.0,
                        help="wall time [s] allowed for the other host's nodes to appear")
    parser.add_argument("--run-timeout", type=float, default=600.0,
                        help="wall time [s] allowed for the run once the graph is up")
    parser.add_argument("--realtime-priority", type=int, default=0,
                        help="SCHED_FIFO priority (1..99) of this side's loop node; 0: normal scheduling")
    parser.add_argument("--loop-cpu", type=int, default=-1, help="pin this side's loop node to this CPU")
    parser.add_argument("--quiet", action="store_true", help="print nothing but errors")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    # the checkout's build, as the Makefile sets it, unless a sourced workspace says otherwise
    os.environ.setdefault("AMENT_PREFIX_PATH", os.pathsep.join(
        [str(ROOT / "install" / "afsmc_pendulum"), sys.prefix]))
    name = f"two_hosts {args.side}"

    def log(text: str) -> None:
        if not args.quiet:
            print(f"{name}: {text}", file=sys.stderr, flush=True)

    problems = [f"--peer {p!r} is not an address" for p in args.peer if not p or ";" in p or " " in p]
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        problems.append(f"--duration must be > 0 s, got {args.duration}")
    if not 0 <= args.realtime_priority <= 99:
        problems.append(f"--realtime-priority must be in 0..99, got {args.realtime_priority}")
    if not (args.graph_timeout > 0 and args.run_timeout > 0):
        problems.append("--graph-timeout and --run-timeout must be > 0 s")
    try:
        load_scenario(args.scenario)
    except ScenarioError as error:
        problems.append(str(error))
    if problems:
        print(f"{name}: {'; '.join(problems)}", file=sys.stderr)
        return EXIT_USAGE
    try:
        if args.side == "plant":
            result = run_plant_side(args, log)
        else:
            result = run_controller_side(args, log)
    except Interrupted as error:
        print(f"{name}: {error}; stopped this host's nodes", file=sys.stderr)
        return 128 + error.signum
    except (BringupError, OSError) as error:
        print(f"{name}: {error}", file=sys.stderr)
        return EXIT_ERROR
    if args.side == "plant" and not args.quiet:
        metrics = result["metrics"]
        print(f"scenario {result['scenario']}: {result['duration']:g} s in {result['wall']:.2f} s wall "
              f"across the link to {', '.join(args.peer)} ({args.mode})")
        print(f"  rms tracking error   {metrics['rms_tracking_error']:.4g} rad")
        latency = result["latency"]
        if latency is not None and "median" in latency:
            print(f"  command latency      median {latency['median'] * 1e3:.3f} ms, p99 "
                  f"{latency['p99'] * 1e3:.3f} ms, late {100 * latency['late_share']:.3f} % of "
                  f"{latency['periods']} periods ({latency['measured_at']})")
        print(f"  wrote {args.out / 'trajectory.csv'}, {args.out / 'metrics.json'}, {args.out / 'run.mcap'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
