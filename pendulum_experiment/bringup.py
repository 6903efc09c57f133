"""`bringup`: run a scenario on the ROS 2 graph and write what `simulate` writes.

    bringup --scenario NAME|FILE --duration S --mode lockstep|realtime --out DIR [--domain-id ID|auto]

Starts the plant, controller and reference nodes as separate processes (the executables that
`ros2 run afsmc_pendulum <exe>` starts), each with a parameters file made from the scenario,
waits until the graph has discovered itself, lets the run begin, follows the plant until its time
reaches t0 + duration (its /diagnostics and its `finished` status event), stops every process
(SIGINT, then SIGTERM, then SIGKILL, to each node's own process group) and writes
DIR/trajectory.csv and DIR/metrics.json with exactly the columns and keys of `simulate`: one row
per sample t_k = joint_states(t_k) (t, phi, phi_dot) + controller_state(t_k) (phi_ref,
phi_dot_ref, phi_ddot_ref, delta_l, s, p_hat). With a sensor model joint_states carries the
measurement, so the plant also publishes its true state on `true_state` and the row takes (t,
phi, phi_dot) from true_state(t_k); with a measurement delay of d periods the row's delta_l, s
and p_hat are those of controller_state(t_k-d) (what the controller sent at step k, as in
`simulate`) and its reference comes from the streamed windows. DIR also receives the scenario,
the parameters files, the nodes' logs, their status events (status/<name>.jsonl,
afsmc_common.status: readiness and counters, never parsed from logs; bringup's own `running` and
`result` in status/bringup.jsonl), nodes.json (executables, command lines, pids), graph.json
(loop rate, the plant's counters) and, in realtime, latency.json.

Recording: unless --no-bag, the `recorder` executable starts with the nodes, subscribed to every
topic of the contract (`recorder --contract`), and writes DIR/run.mcap (rosbag2-compatible MCAP
with the scenario, bringup's settings and every node's parameters as metadata); it is stopped
last, once the nodes are quiet, so the bag holds the whole run. `report DIR/run.mcap` draws it,
and bringup takes the rows from it (pendulum_experiment.run_rows). With --no-bag bringup's own
node records joint_states, controller_state (and true_state, the windows) itself instead.
With `--foxglove PORT` the recorder also serves the run live to Foxglove (docs/live_view.md).

Start: the recorder, plant, controller and reference together; the nodes import and wait at a
start gate until bringup's node watched the domain for CENSUS_WINDOW s (a node of the run's names
seen by then is another graph's: the run is refused, and that graph met none of the run's nodes),
then join it; then one wait for discovery: every node active, the recorder's subscriptions
matched to their publishers (its `matched` events; true_state, found by the recorder's
discovery, too), the graph's publishers adopted as the run's. Every process starts in the run's
own enclave (`--ros-args --enclave /afsmc_pendulum/run_<token>`, bringup's node too;
graph_identity.run_enclave): with ROS security off the enclave is only a name in each
participant's discovery data, and it tells the run's nodes from nodes of the same names started
by hand (enclave "/") even when both are listed, or the stray one only. Then bringup opens the
run: the reference sends its first window only once bringup's own subscription to it is there
too (graph_watch.GraphRecorder.open_gate). The controller sends nothing until it has a reference
and the plant does not step before the first command (a delayed sensor's first d periods
excepted, whose true states it re-sends with the first measurement until the run starts), so no
sample of the run goes unrecorded. A scenario without a controller starts no controller node:
bringup then answers each sample with delta_l = 0 (the uncontrolled plant of `simulate`). The
modules: launch_plan (scenario -> processes and parameters), graph_watch (bringup's node, the
census), run_rows (rows and figures), this one (the run's steps and the command line).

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
bringup then counts the commands: the controller's own count (its `exit` status event; the
plant's count of commands received when the controller was killed) against the bag's. Its last line
(and graph.json, "commands") says whether the bag holds them all or how many are not in it. A
dead node is named with the one line that says why (what it printed under its own name, say
"recorder: disk full ...", else its last ERROR/FATAL line, else the exception of a traceback).

One graph per domain (pendulum_experiment.graph_identity): bringup holds this machine's lock of its
ROS domain for the whole run, so a second bringup on the same domain refuses at once (status 3)
and names the first; `--domain-id auto` takes a free one of 1..100 instead. From before its
first node starts, bringup's own node also watches the domain: a node in its namespace that it
did not start (a node of one of its nodes' names in another enclave than the run's, or of
another name), seen before the loop runs, makes it refuse (status 3, no results, no bag); a
node of one of its nodes' names, or a foreign publisher of `command`, that appears while the
loop runs marks the run corrupted (status 3, no trajectory.csv or metrics.json; graph.json and
the bag say what happened). A publisher of the other loop topics from a node of another name
(another namespace, say) is reported, not fatal: bringup's rows take only the run's own samples
(run_rows.RunStreams), and graph.json counts what it kept out. Messages too short for a header stamp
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
import secrets
import signal
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from afsmc_common.cpu_latency import MAXIMUM as CPU_LATENCY_MAXIMUM
from afsmc_common.discovery import (
    ANNOUNCEMENT_PERIOD,
    PROFILES_VARIABLE,
    bringup_participant_profile,
    is_own_profile,
    use_participant_profile,
)
from afsmc_common.processes import START_GATE, ChildProcess, StopRequest, open_start_gate, stop_processes
from afsmc_common.progress import ProgressBar
from afsmc_common.stamps import time_from_nanoseconds
from afsmc_common.status import StatusFile

from .closed_loop import compute_metrics, write_metrics, write_trajectory
from .graph_identity import (
    AUTO_DOMAIN_IDS,
    DomainBusy,
    DomainLock,
    claim_free_domain,
    fully_qualified,
    lock_domain,
    owner_text,
    parse_domain_id,
    run_enclave,
)
from .graph_watch import GraphRecorder, GraphWatch, spin_for
from .installed import child_environment, find_executable
from .launch_plan import (
    BAG_RECORDER,
    CONFLICT_ADVICE,
    CONTROLLER,
    EXIT_CONFLICT,
    EXIT_ERROR,
    EXIT_USAGE,
    MAX_CLOCK_PERIOD,
    PLANT,
    BringupError,
    GraphConflict,
    Interrupted,
    LaunchPlan,
    NodeDiedInRun,
    NodeExited,
    RunOptions,
    UnsupportedScenario,
    node_parameters,
    plan_launch,
    write_manifest,
    write_params_file,
)
from .run_rows import (
    Recording,
    Rows,
    assemble_rows,
    command_accounting,
    format_commands,
    format_latency,
    latency_figures,
    loop_rate,
    plant_counters,
    plant_latency,
    recording_from_bag,
)
from .scenario import Scenario, ScenarioError, load_scenario
from .simulate_cli import default_run_dir, format_summary

#: what other tools take from bringup (the launch plan's and the rows' pieces live in their modules)
__all__ = ["BAG_DRAIN_TIME", "BringupError", "RunOptions", "RunRecord", "child_environment",
           "find_executable", "format_latency", "main", "node_parameters", "run_graph", "write_params_file"]

LOG = logging.getLogger(__name__)

#: wall time [s] the nodes stay up after the run so that the bag's recorder catches up
BAG_DRAIN_TIME = 3.0
#: the same without a bag (bringup's own node holds every sample once the run is complete)
DRAIN_TIME = 0.2
#: wall time [s] bringup's node watches the domain before the run's nodes join it: a node of
#: the run's names seen by then is another graph's, and the run is refused. The processes start
#: at once and import meanwhile, then wait at the start gate (processes.START_GATE), so that a
#: graph that was there first meets none of them (a plant waiting for its first command that
#: saw a second plant of its name would end itself). A participant of this package announces
#: itself every ANNOUNCEMENT_PERIOD s (afsmc_common.discovery), so one that was there first is
#: seen within a few periods: a plant and a reference started by hand were both listed 0.16 to
#: 0.77 s after a participant with bringup's profile came up (49 of 50 tries; once 1.12 s), so
#: three periods (0.75 s) let 4 of the 50 tries through; with Fast DDS's 3 s period, nodes
#: started by hand were missed by a 1 s watch in 3 of 5 tries. One seen later, until the run
#: opens, still has the run refused (it may have met the run's nodes then: a stray plant that
#: saw the run's one ends itself).
CENSUS_WINDOW = 4 * ANNOUNCEMENT_PERIOD
#: the same when the processes keep Fast DDS's announcement period (the user chose a profiles
#: file, or another rmw): 3 s, the period
FAST_DDS_CENSUS_WINDOW = 3.0


def check_stop(stop: StopRequest, what: str) -> None:
    """Raise Interrupted if a stop signal came (`what`: while doing what)."""
    if stop.received is not None:
        raise Interrupted(stop.received, f"interrupted by {signal.Signals(stop.received).name} {what}")


def write_graph_report(path: Path, report: dict) -> None:
    path.write_text(json.dumps(report, indent=2) + "\n")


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
    #: wall s from bringup's start to the plant's first command (None: it took none)
    first_command: float | None = None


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
    """Start the scenario's processes, run them for `duration` s of plant time and return the run.

    The rows come from the bag when there is one (options.bag), else from bringup's own node
    (which then records the run's streams itself). record=False (the benchmark's graph alone):
    no bag, bringup subscribes to nothing of the loop, waits for the plant's `finished` event and
    returns the plant's own steps/s; no rows, no metrics, nothing written.

    The run holds this machine's lock of its ROS domain (`domain_lock` if given, e.g. from
    `claim_free_domain`, else the lock of ROS_DOMAIN_ID, taken before anything is written) and
    watches the graph from before its first process starts (GraphCensus): another graph on the
    domain ends it with GraphConflict, before its loop runs if it is seen by then.
    """
    if not record:
        options = dataclasses.replace(options, bag=False, record=False)  # nothing recorded, no bag
    else:  # bringup records the streams itself only when no bag does
        options = dataclasses.replace(options, record=not options.bag)
    options = dataclasses.replace(options, gate=True)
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
    from rclpy.signals import SignalHandlerOptions

    enclave = run_enclave(secrets.token_hex(6))  # this run's name on the graph (ROS security stays off)
    plan = plan_launch(scenario, duration, out, options, params, find_executable, bag=options.bag,
                       enclave=enclave)
    env = child_environment()
    env["ROS_DOMAIN_ID"] = str(domain_id)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", env["ROS_AUTOMATIC_DISCOVERY_RANGE"])
    use_participant_profile(env)  # the nodes' discovery profile, unless the user chose one
    run = GraphRun(scenario, duration, out, options, plan, domain_id, env, log)
    with bringup_participant_profile():  # bringup's node is made in run.go
        rclpy.init(args=["bringup", "--ros-args", "--enclave", enclave],
                   signal_handler_options=SignalHandlerOptions.NO, domain_id=domain_id)
        try:
            with StopRequest(hangup=True, restore=True) as stop:
                run.go(stop, progress)
        except NodeDiedInRun as error:
            raise run.died(error, write) from None
        except GraphConflict as error:
            raise run.conflict(error, write) from None
        finally:
            rclpy.try_shutdown()  # also when the run failed before its stop (stop_all shuts it down)
    return run.results(write) if record else run.graph_alone()


class GraphRun:
    """One run of the graph, step by step: start the recorder, then the nodes together, wait for
    the graph once, open the run, follow the plant to its duration, let the recorders catch
    up, stop every process (the controller first, the recorder last); then the rows and
    figures."""

    def __init__(self, scenario: Scenario, duration: float, out: Path, options: RunOptions,
                 plan: LaunchPlan, domain_id: int, env: dict[str, str], log: Callable[[str], None]) -> None:
        self.scenario, self.duration, self.out, self.options = scenario, duration, out, options
        self.plan, self.domain_id, self.env, self.log = plan, domain_id, env, log
        self.processes = plan.processes
        self.stop: StopRequest | None = None
        self.node: GraphRecorder | None = None
        self.watch: GraphWatch | None = None
        self.executor = None
        self.loop_running = False  # from the opened gate on
        self.started, self.started_wall = time.monotonic(), time.time()
        self.graph_up = math.nan
        self.matched_wall: float | None = None  # time.time() when the recorders met their streams
        self.status = StatusFile(out / "status" / "bringup.jsonl")
        #: the nodes' start gate (a file bringup makes once it watched the domain)
        self.start_gate = out / "status" / "start_gate"
        self.start_gate.unlink(missing_ok=True)  # a reused --out
        profile = env.get(PROFILES_VARIABLE)
        #: how long bringup watches the domain before the nodes join it [s]
        self.census = CENSUS_WINDOW if profile and is_own_profile(profile) else FAST_DDS_CENSUS_WINDOW

    @property
    def bag_process(self) -> ChildProcess | None:
        return self.processes.get(BAG_RECORDER)

    def go(self, stop: StopRequest, progress: bool) -> None:
        """The run up to its stop; raises what ended it early."""
        self.stop = stop
        try:
            try:
                self.start()
                self.bring_up()
                self.follow(progress)
                drain = BAG_DRAIN_TIME if self.bag_process is not None else DRAIN_TIME
                if self.options.record or self.bag_process is not None:
                    self.log(f"all {len(self.plan.stamps)} samples in; the recorders catch up for "
                             f"{drain:g} s before the nodes stop")
                self.drain(drain, "while the recorders caught up after the run")
            except GraphConflict as error:
                if error.running and self.bag_alive():  # the bag is the record of what happened
                    self.log(f"{'; '.join(self.watch.intruders) or 'another graph'} joined the domain: the "
                             f"bag records {BAG_DRAIN_TIME:g} s more, then every node stops")
                    self.drain(BAG_DRAIN_TIME, "while the bag caught up")
                raise
            except NodeExited as error:
                self.record_the_reaction(error)
        finally:
            self.stop_all()

    def bag_alive(self) -> bool:
        return self.bag_process is not None and self.bag_process.returncode() is None

    # --- start and bring up ---------------------------------------------------------------

    def start(self) -> None:
        """bringup's node first (it watches the graph from before anything can interact), then
        the recorder and the nodes together."""
        from rclpy.experimental import EventsExecutor

        plan, options = self.plan, self.options
        self.node = GraphRecorder(options.namespace, list(self.processes), stamps=plan.stamps,
                                  record=options.record, drive_commands=CONTROLLER not in self.processes,
                                  probe_commands=options.mode == "realtime", true_state=plan.true_state)
        self.watch = GraphWatch(self.node, options.namespace, self.domain_id, plan.nodes, self.log,
                                enclave=plan.enclave)
        self.watching_since = time.monotonic()
        self.executor = EventsExecutor()
        self.executor.add_node(self.node.node)
        self.watch.review(running=False, force=True)  # before anything can interact
        self.launch([name for name in self.processes if name == BAG_RECORDER] + plan.nodes)
        # the nodes import meanwhile and wait at the start gate: they join the domain only once
        # bringup watched it, so that a graph that was there first meets none of them
        self.wait_for(self.census_window, "watching the domain for another graph")
        open_start_gate(self.start_gate)

    def census_window(self) -> list[str]:
        window = self.census - (time.monotonic() - self.watching_since)
        return [f"bringup watches the domain {window:.1f} s more for another graph"] if window > 0 else []

    def launch(self, names: Sequence[str]) -> None:
        for name in names:
            self.watch.census.mark_started(fully_qualified(self.options.namespace, name))
            process = self.processes[name]
            gated = {} if name == BAG_RECORDER else {START_GATE: str(self.start_gate)}
            process.start({**self.env, **gated})
            self.log(f"started {name} (pid {process.pid})"
                     + (f" writing {self.plan.bag}" if name == BAG_RECORDER else ""))
        write_manifest(self.out / "nodes.json", list(self.processes.values()), self.env)

    def bring_up(self) -> None:
        """Wait once for the whole graph, take its publishers as the run's, open the run."""
        self.wait_for(self.not_ready, "waiting for the graph to come up")
        self.wait_for(self.not_resent, "waiting for the plant's first sample to reach the recorders")
        self.watch.adopt()
        self.graph_up = time.monotonic() - self.started
        self.loop_running = True
        self.status.emit("running", graph_up=self.graph_up)  # before the run can begin
        self.node.open_gate()
        self.log(f"graph up after {self.graph_up:.1f} s; running {self.duration:g} s in "
                 f"{self.options.mode} mode")

    def not_ready(self) -> list[str]:
        """What the graph still lacks before the run may begin, in words ([] = ready): the nodes
        active and connected, the recorder's subscriptions matched to every stream's publisher
        (so that the bag holds each stream from its first sample)."""
        names = self.plan.nodes + ([BAG_RECORDER] if self.bag_process is not None else [])
        missing = self.node.missing(names, self.said_active)
        if self.bag_process is not None:
            topics = self.node.topic
            streams = [topics["joint_states"], topics["clock"]]
            if self.plan.true_state:
                streams.append(topics["true_state"])
            if CONTROLLER in self.processes:
                streams += [topics["command"], topics["controller_state"]]
            matched = {event.get("topic") for event in self.bag_process.events("matched")}
            missing += [f"the recorder has not matched {topic}" for topic in streams if topic not in matched]
        # every publisher of the loop's topics named (the census judges, and adopts, by name)
        unnamed = sorted({e.topic for e in self.node.snapshot()[1] if not e.node})
        missing += [f"a publisher of {topic} is not named on the graph yet" for topic in unnamed]
        return missing

    def not_resent(self) -> list[str]:
        """Until the first sample of each of the plant's streams is in the bag ([] after): the
        recorder says so with a `received` event per topic. The plant re-sends its first sample
        every WAIT_PERIOD s until the first command, because a subscription matched after a sample
        was sent may never get that sample (its publisher's side may not have matched it yet).
        Without a bag, bringup's own subscriptions: two re-sends after they met the publishers."""
        from pendulum_sim.node import WAIT_PERIOD

        bag = self.bag_process
        if bag is not None and not self.options.record:
            streams = [self.node.topic["joint_states"], self.node.topic["clock"]]
            if self.plan.true_state:
                streams.append(self.node.topic["true_state"])
            received = {event.get("topic") for event in bag.events("received")}
            return [f"the bag has no {topic} yet (the plant re-sends its first sample)"
                    for topic in streams if topic not in received]
        if self.matched_wall is None:
            self.matched_wall = time.time()
        wait = self.matched_wall + 2 * WAIT_PERIOD - time.time()
        return [f"{wait:.2f} s until the plant re-sent its first sample twice"] if wait > 0 else []

    def said_active(self, name: str) -> bool:
        """True once node `name`'s last `state` status event says it is active."""
        event = self.processes[name].last_event("state")
        return event is not None and event.get("state") == "active"

    def wait_for(self, lacking: Callable[[], list[str]], what: str) -> None:
        deadline = self.started + self.options.graph_timeout
        while True:
            self.check(f"while {what}")
            self.watch.review(running=False)
            missing = lacking()
            if not missing:
                return
            if time.monotonic() > deadline:
                raise BringupError(f"the graph did not come up within {self.options.graph_timeout:g} "
                                   "s: " + "; ".join(missing))
            self.executor.spin_once(timeout_sec=0.05)

    def check(self, what: str) -> None:
        """Raise if a stop signal came or a process ended."""
        check_stop(self.stop, what)
        for p in self.processes.values():
            code = p.returncode()
            if code is not None:
                raise self.ended(p, code, what)

    def ended(self, p: ChildProcess, code: int, what: str) -> BringupError:
        """The error for process `p` that ended with `code`: another graph, if that is why."""
        from pendulum_sim.node import EXIT_ANOTHER_PLANT

        reason = p.reason()
        if self.watch is not None:
            self.watch.review(running=self.loop_running, force=True)  # raises GraphConflict
        refused = p.name == PLANT and code == EXIT_ANOTHER_PLANT and not self.loop_running
        if refused and self.watch is not None:
            plant = fully_qualified(self.options.namespace, PLANT)
            return GraphConflict(self.watch.conflict_text(
                [f"{plant} (not started by this run: the run's own plant saw it and refused "
                 f"to start, log {p.log_path})"], running=False), self.domain_id, running=False)
        return NodeExited(f"node {p.name} exited with status {code} {what}"
                          f" (log {p.log_path}{': ' + reason if reason else ''})", p.name)

    # --- the run --------------------------------------------------------------------------

    def follow(self, progress: bool) -> None:
        """Spin until the run is complete, watching the graph, the plant's progress (its
        /diagnostics: a plant whose steps stop for stall_timeout s ends the run) and, in
        lockstep, that the plant never stepped without the controller's answer."""
        from afsmc_common.managed import DIAGNOSTICS_PERIOD

        bar = ProgressBar(enabled=progress, quarters=True)
        steps = len(self.plan.stamps) - 1
        last_steps, last_change, last_t = None, time.monotonic(), None
        try:
            while not self.complete():
                spin_for(self.executor, 0.1)
                self.check("during the run")
                self.watch.review(running=True)
                values, now = self.node.plant_values, time.monotonic()
                try:
                    self.check_determinism(values)
                    if values.get("steps") != last_steps:
                        rate = values.get("steps_last_period", 0.0) / DIAGNOSTICS_PERIOD
                        last_steps, last_change, last_t = values.get("steps"), now, values.get("t")
                        bar(self.options.mode, int(last_steps or 0), steps,
                            f"t = {last_t:.3f} / {time_from_nanoseconds(self.plan.stamps[-1]):g} s, "
                            f"{rate:.0f} steps/s")
                    elif now - last_change > self.options.stall_timeout:
                        at = "no sample" if last_t is None else f"t = {last_t:g} s"
                        raise BringupError(f"the plant's time stopped at {at} "
                                           f"for {self.options.stall_timeout:g} s")
                except BringupError as error:
                    self.watch.review(running=True, force=True)  # another graph, if that is why
                    raise BringupError(f"{error}{self.watch.foreign_hint(self.node.recording)}") from None
        finally:
            bar.close()

    def complete(self) -> bool:
        """True once the run is over: bringup's own recording holds the last sample and its
        answer (no bag), else the plant said it reached the duration (its `finished` event)."""
        if not self.options.record:
            return self.processes[PLANT].last_event("finished") is not None
        rec, stamps = self.node.recording, self.plan.stamps
        states = rec.true_state if self.plan.true_state else rec.joint_states
        last_answered = stamps[max(0, len(stamps) - 1 - self.plan.delay_periods)]
        return stamps[-1] in states and (CONTROLLER not in self.processes
                                         or last_answered in rec.controller_state)

    def check_determinism(self, values: dict) -> None:
        """In lockstep with a controller: a plant that held its last command (a lockstep
        timeout) stepped without the controller's answer, and the run can no longer be the
        deterministic one: end it with the nodes' own words for it."""
        timeouts = values.get("lockstep_timeouts", 0)
        if self.options.mode != "lockstep" or CONTROLLER not in self.processes or not timeouts > 0:
            return
        words = "; ".join(f"{name}: {self.processes[name].last_log_line()}" for name in (PLANT, CONTROLLER))
        raise BringupError(f"the plant stepped {timeouts:g} times without the controller's answer by "
                           f"t = {values.get('t', math.nan):g} s (lockstep timeouts): the run is no longer "
                           f"deterministic ({words})")

    def drain(self, seconds: float, what: str) -> None:
        """Spin for `seconds` (the recorders catch up), stopping at a stop signal."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            spin_for(self.executor, min(0.1, max(0.0, end - time.monotonic())))
            check_stop(self.stop, what)

    def record_the_reaction(self, error: NodeExited) -> None:
        """A node died: once the loop ran, as beside a rig whose driver died, the others go on
        (the controller's watchdog commands delta_l = 0) for BAG_DRAIN_TIME s and the bag
        records how they react (NodeDiedInRun); before, or without a live bag, `error` as it is."""
        if not self.loop_running or error.node == BAG_RECORDER or not self.bag_alive():
            raise error
        self.log(f"{error}; keeping the other nodes up {BAG_DRAIN_TIME:g} s so that the bag records "
                 "how the graph reacts, then stopping")
        self.drain(BAG_DRAIN_TIME, "while the bag recorded the graph's reaction")
        raise NodeDiedInRun(str(error), error.node) from None

    def stop_all(self) -> None:
        """Stop in the order of the loop's data: the controller first, while the plant and the
        recorder still listen, so that its last commands (stale zeros, the final delta_l = 0)
        reach both (stopped together, the bag lost the last ones); then the other nodes; the
        recorder last, once the nodes are quiet. Then bringup's own node."""
        import rclpy

        timeout = self.options.stop_timeout
        ordered = ([p for p in self.processes.values() if p.name == CONTROLLER],
                   [p for p in self.processes.values() if p.name not in (CONTROLLER, BAG_RECORDER)],
                   [p for p in self.processes.values() if p.name == BAG_RECORDER])
        statuses: dict[str, int | None] = {}
        for group in ordered:
            statuses.update(stop_processes(group, timeout))
        if self.executor is not None:
            self.executor.shutdown()
        if self.node is not None:
            self.node.destroy()
        rclpy.try_shutdown()
        write_manifest(self.out / "nodes.json", list(self.processes.values()), self.env)
        for name, code in statuses.items():
            if code not in (0, None) and self.stop is not None and self.stop.received is None:
                LOG.warning("%s exited with status %s when stopped", name, code)

    # --- what a run that ended early leaves --------------------------------------------------

    def died(self, error: NodeDiedInRun, write: bool) -> NodeExited:
        commands = command_accounting(self.processes, self.plan.bag, self.options.namespace)
        if write:
            write_graph_report(self.out / "graph.json", {
                "status": "node died", "reason": str(error), **self.watch.report(self.node.recording),
                "commands": commands})
        return NodeExited(f"{error}; the bag {self.plan.bag} holds the run up to it and the graph's "
                          f"reaction, {format_commands(commands)}", error.node)

    def conflict(self, error: GraphConflict, write: bool) -> GraphConflict:
        bag = self.plan.bag
        if not error.running:
            if bag is not None and bag.exists():
                bag.unlink()  # it holds the other graph's messages: no record of this run
            return error
        if write and self.watch is not None and self.node is not None:
            write_graph_report(self.out / "graph.json", {
                "status": "corrupted", "reason": str(error), **self.watch.report(self.node.recording),
                "commands": command_accounting(self.processes, bag, self.options.namespace)})
        if bag is not None and bag.exists():
            return GraphConflict(f"{error} The bag {bag} holds what its recorder heard of both.",
                                 error.domain_id, running=True)
        return error

    # --- results --------------------------------------------------------------------------

    def recording(self) -> Recording:
        """The run's own streams: bringup's recording, or the bag's (read now it is closed)."""
        if self.options.record:
            return self.node.recording
        return recording_from_bag(self.plan.bag, self.options.namespace, self.plan.stamps,
                                  self.watch.shared_keys())

    def graph_alone(self) -> RunRecord:
        """The benchmark's run without recording: the plant's own counters and steps/s."""
        report = plant_counters(self.processes[PLANT]) or {}
        rate = report.get("steps_per_second")
        return RunRecord(self.scenario, self.duration, None, None, math.nan,
                         math.nan if rate is None else rate, None, self.out, self.graph_up, report,
                         self.first_command())

    def results(self, write: bool) -> RunRecord:
        """Rows, metrics and figures of a complete run; written to DIR unless write=False."""
        plan, timing = self.plan, self.scenario.timing
        rec = self.recording()
        self.refuse_ambiguous(rec, write)
        rows = assemble_rows(rec, plan.stamps, CONTROLLER in self.processes,
                             self.scenario.reference is not None, plan.delay_periods, plan.true_state)
        steps_per_second, wall = loop_rate(rec, plan.stamps)
        plant_report = plant_counters(self.processes[PLANT])
        latency = None
        if self.options.mode == "realtime":
            where = ("the bag's recorder" if self.bag_process is not None else "bringup's node")
            latency = {"plant": plant_latency(plant_report, timing.control_period),
                       "probe": latency_figures(rec, plan.stamps[:len(plan.stamps) - plan.delay_periods],
                                                timing.control_period,
                                                f"{where} (state receipt -> command receipt)")}
        self.check_rows(rows)
        if self.options.mode == "lockstep" and plant_report and plant_report.get("lockstep_timeouts"):
            self.log(f"warning: the plant held its last command {plant_report['lockstep_timeouts']} "
                     "times (lockstep timeouts): this run is not the deterministic one")
        for line in self.watch.summary_lines(rec):
            self.log(line)
        commands = command_accounting(self.processes, plan.bag, self.options.namespace)
        if commands.get("missing"):
            self.log(f"warning: {format_commands(commands)}")
        metrics = compute_metrics(rows.data[:, 0], rows.data[:, 1], rows.data[:, 3], rows.data[:, 6],
                                  self.scenario.window(self.duration), timing.control_period)
        graph = {"mode": self.options.mode, "steps_per_second": steps_per_second, "wall": wall,
                 "graph_up": self.graph_up, "first_command": self.first_command(),
                 "samples": len(plan.stamps), "rows": int(rows.data.shape[0]), "plant": plant_report,
                 "status": "done", **self.watch.report(rec), "commands": commands}
        if write:
            write_trajectory(self.out / "trajectory.csv", rows.data)
            write_metrics(self.out / "metrics.json", metrics)
            write_graph_report(self.out / "graph.json", graph)
            if latency is not None:
                (self.out / "latency.json").write_text(json.dumps(latency, indent=2) + "\n")
        return RunRecord(self.scenario, self.duration, rows, metrics, wall, steps_per_second, latency,
                         self.out, self.graph_up, plant_report, graph["first_command"])

    def first_command(self) -> float | None:
        """Wall s from bringup's start to the plant's first command (its `started` event)."""
        event = self.processes[PLANT].last_event("started")
        return None if event is None else event["wall"] - self.started_wall

    def refuse_ambiguous(self, rec: Recording, write: bool) -> None:
        """GraphConflict if a sample time of the run came twice with different values while a
        foreign publisher was on its topic: which copy is the run's cannot be told."""
        stamps = set(self.plan.stamps)
        ambiguous = {topic: [s for s in times if s in stamps] for topic, times in rec.ambiguous.items()}
        ambiguous = {topic: times for topic, times in ambiguous.items() if times}
        if not ambiguous:
            return
        topic, times = next(iter(ambiguous.items()))
        if write:
            write_graph_report(self.out / "graph.json", {
                "status": "corrupted", "ambiguous": {k: len(v) for k, v in ambiguous.items()},
                **self.watch.report(rec),
                "commands": command_accounting(self.processes, self.plan.bag, self.options.namespace)})
        raise GraphConflict(
            f"the run is corrupted: {sum(map(len, ambiguous.values()))} of its samples came twice with "
            f"different values while foreign publishers were on the topic (first {topic} at t = "
            f"{time_from_nanoseconds(times[0]):g} s; {self.watch.foreign_text()}): which copy is the "
            f"run's cannot be told, so no results are written. {CONFLICT_ADVICE}", self.domain_id,
            running=True)

    def check_rows(self, rows: Rows) -> None:
        """A lockstep run lacking a sample is an error; a realtime one is said and written."""
        stamps = self.plan.stamps
        incomplete = len(rows.missing_states) + len(rows.missing_controller) + len(rows.missing_reference)
        state_topic = "true_state" if self.plan.true_state else "joint_states"
        lacks = (f"{len(rows.missing_states)} {state_topic}, {len(rows.missing_controller)} controller_state "
                 f"and {len(rows.missing_reference)} reference samples of {len(stamps)}")
        if incomplete and self.options.mode == "lockstep":
            lost = sorted(rows.missing_states + rows.missing_controller + rows.missing_reference)
            raise BringupError(f"the recording lacks {lacks} (first at t = "
                               f"{time_from_nanoseconds(lost[0]):g} s, last at t = "
                               f"{time_from_nanoseconds(lost[-1]):g} s)")
        if incomplete:
            self.log(f"the recording lacks {lacks}; trajectory.csv has the {rows.data.shape[0]} "
                     "complete rows")
        if rows.data.shape[0] == 0:
            raise BringupError("no complete sample was recorded")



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
    parser.add_argument("--cpu-latency", type=int, default=RunOptions.cpu_latency, metavar="US",
                        help="the plant and controller processes hold every CPU's wake-up latency at most "
                             f"this many microseconds while they run (0..{CPU_LATENCY_MAXIMUM}; 0: idle CPUs "
                             "poll, which spares the 1 kHz loop a halted CPU's wake-ups; -1: leave power "
                             "management alone; needs write access to /dev/cpu_dma_latency)")
    parser.add_argument("--clock-period", type=float, default=RunOptions.clock_period,
                        help="sim time [s] between two /clock messages of the plant (0: at every "
                             f"sample; at most {MAX_CLOCK_PERIOD} s: the reference sees the plant's "
                             "time by it)")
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


def _checked(args: argparse.Namespace) -> tuple[Scenario, float, RunOptions]:
    """The scenario, duration and options of the command line; ScenarioError (ValueError for
    the live view's options) with the one line to print when one is wrong."""
    scenario = load_scenario(args.scenario)
    duration = scenario.duration if args.duration is None else float(args.duration)
    if not (math.isfinite(duration) and duration > 0.0):
        raise ScenarioError(f"--duration must be > 0 s, got {args.duration}")
    for name in ("real_time_factor", "lockstep_timeout", "graph_timeout", "stall_timeout"):
        value = getattr(args, name)
        if not math.isfinite(value) or value < 0.0 or (value == 0.0 and name != "real_time_factor"):
            raise ScenarioError(f"--{name.replace('_', '-')} must be > 0, got {value}")
    if not 0 <= args.realtime_priority <= 99:
        raise ScenarioError(f"--realtime-priority must be in 0..99, got {args.realtime_priority}")
    if not (math.isfinite(args.clock_period) and 0.0 <= args.clock_period <= MAX_CLOCK_PERIOD):
        raise ScenarioError(f"--clock-period must be in [0, {MAX_CLOCK_PERIOD}] s (0: at every sample), "
                            f"got {args.clock_period}")
    if not -1 <= args.cpu_latency <= CPU_LATENCY_MAXIMUM:
        raise ScenarioError(f"--cpu-latency must be -1 (none) or in 0..{CPU_LATENCY_MAXIMUM} us, "
                            f"got {args.cpu_latency}")
    cpus = sorted(os.sched_getaffinity(0))
    if args.loop_cpu != -1 and args.loop_cpu not in cpus:
        raise ScenarioError(f"--loop-cpu must be -1 or one of the CPUs this process may use {cpus}, "
                            f"got {args.loop_cpu}")
    live_view = live_view_arguments(args)
    options = RunOptions(mode=args.mode, namespace=args.namespace, lockstep_timeout=args.lockstep_timeout,
                         real_time_factor=args.real_time_factor, graph_timeout=args.graph_timeout,
                         stall_timeout=args.stall_timeout, realtime_priority=args.realtime_priority,
                         loop_cpu=args.loop_cpu, cpu_latency=args.cpu_latency,
                         clock_period=args.clock_period, bag=args.bag,
                         recorder_args=live_view)
    return scenario, duration, options


def _domain(args: argparse.Namespace, out: Path, log: Callable[[str], None]) -> DomainLock | None:
    """Set ROS_DOMAIN_ID from --domain-id (auto: claim a free one, whose lock is returned)."""
    if args.domain_id == "auto":
        try:
            owner = owner_text(os.getpid(), args.namespace, str(out))
            lock = claim_free_domain(AUTO_DOMAIN_IDS, owner, start=os.getpid() % len(AUTO_DOMAIN_IDS))
        except DomainBusy as error:
            raise GraphConflict(f"--domain-id auto: {error}", -1, running=False) from None
        os.environ["ROS_DOMAIN_ID"] = str(lock.domain_id)
        log(f"running on ROS_DOMAIN_ID {lock.domain_id} (--domain-id auto)")
        return lock
    if args.domain_id is not None:
        try:
            os.environ["ROS_DOMAIN_ID"] = str(parse_domain_id(args.domain_id))
        except ValueError as error:
            raise UnsupportedScenario(f"--domain-id: {error} (or auto)") from None
    return None


def _run(args, scenario: Scenario, duration: float, options: RunOptions, out: Path,
         log: Callable[[str], None]) -> tuple[int, str, RunRecord | None]:
    """Run the graph; return (exit status, the one line that says why, the run)."""
    domain_lock = None
    try:
        domain_lock = _domain(args, out, log)
        record = run_graph(scenario, duration, out, options, log=log, progress=not args.quiet,
                           domain_lock=domain_lock)
    except Interrupted as error:
        return 128 + error.signum, f"{error}; stopped every node, wrote no results", None
    except UnsupportedScenario as error:
        return EXIT_USAGE, str(error), None
    except GraphConflict as error:
        return EXIT_CONFLICT, str(error), None
    except (BringupError, OSError) as error:
        return EXIT_ERROR, str(error), None
    finally:
        if domain_lock is not None:
            domain_lock.release()
    return 0, "done", record


def _print_summary(record: RunRecord, options: RunOptions, out: Path) -> None:
    summary = format_summary(record.scenario.name, record.duration, record.metrics, record.wall,
                             out).splitlines()
    written = ["trajectory.csv", "metrics.json", "graph.json"] + (
        ["latency.json"] if record.latency is not None else []) + (["run.mcap"] if options.bag else [])
    print("\n".join(summary[:-1]))  # simulate's lines, but for what bringup writes
    first = "" if record.first_command is None else f", first command after {record.first_command:.1f} s"
    print(f"  graph                {options.mode}, {record.steps_per_second:.0f} steps/s, "
          f"up after {record.graph_up:.1f} s{first}")
    if record.latency is not None:
        print(format_latency(record.latency))
    print(f"  wrote {', '.join(str(out / name) for name in written)}")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="bringup: %(message)s")

    def log(text: str) -> None:
        if not args.quiet:
            print(f"bringup: {text}", file=sys.stderr, flush=True)

    try:
        scenario, duration, options = _checked(args)
    except (ScenarioError, ValueError) as error:
        print(f"bringup: {error}", file=sys.stderr)
        return EXIT_USAGE
    out = args.out if args.out is not None else default_run_dir(scenario.name)
    code, reason, record = _run(args, scenario, duration, options, out, log)
    if (out / "status").is_dir():  # the run's own directory: bringup's last word in it
        try:
            StatusFile(out / "status" / "bringup.jsonl").emit("result", status=code, reason=reason)
        except OSError as error:  # a full disk: the exit status and the message still say it
            print(f"bringup: cannot write {out / 'status' / 'bringup.jsonl'}: {error}", file=sys.stderr)
    if record is None:
        print(f"bringup: {reason}", file=sys.stderr)
        return code
    if not args.quiet:
        _print_summary(record, options, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
