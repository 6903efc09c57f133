"""Loop rate of the ROS 2 graph in lockstep beside a bare rclpy ping-pong, and realtime latency.

    python bench/graph.py [--repeats 3] [--steps-duration 5] [--pingpong-duration 3]
                          [--duration 10] [--realtime-priority 0] [--skip-realtime] [--skip-lockstep]
                          [--skip-floor] [--loop-cpu -1] [--cpu-latency -1] [--realtime-repeats 1]

Measured in one run, interleaved, medians over `repeats`:
  - ping-pong: two processes, one sends a sensor_msgs/JointState (one joint, position and
    velocity), the other answers with a JointState echoing its stamp; the next ping goes when
    the answer arrives. Reliable, volatile, keep_last 100 (the graph's streams keep 5000), spun
    the way the nodes spin (spin_once in a loop), with the EventsExecutor (the nodes' executor)
    and with the SingleThreadedExecutor.
  - lockstep graph: `bringup`'s graph (plant, controller and reference nodes, each its own
    process) on generic_orbit, as fast as possible: alone (the plant's own steps/s, nobody else
    listening), the same with SingleThreadedExecutor nodes, and with the bag's recorder taking
    every sample (bringup's run with its bag; steps per wall second between the second and the
    last sample, by the recorder's receive times).
  - the core step without ROS (reference + AFSMC + one plant period in one process) and the
    ceiling it leaves the graph: one round trip plus one core step per control step.
  - the ratio lockstep / ping-pong with the nodes' executor (targets: >= 0.8 for the graph
    alone, >= 0.7 with the bag's recorder).
Then a realtime run at the scenario's control rate (1 kHz) for `--duration` s (the closing
figures use 60 s): the plant's command latency (median, p99) and share of late periods, and
beside it, measured in the same run (unless --skip-floor):
  - the machine's own floor: bench/jitter.py's do-nothing 1 kHz loop for min(duration, 10) s
    under SCHED_FIFO `--realtime-priority` (0: normal scheduling);
  - a bare rclpy realtime ping-pong: the ping process sends a JointState on a 1 kHz wall timer
    (rclpy timer, EventsExecutor spun with spin_once, the QoS above), the pong process answers
    it; a period is late when the answer to the previous tick's ping has not come when the next
    tick fires (the plant node's rule), both processes under SCHED_FIFO `--realtime-priority`
    (every thread, as the nodes do), for `--duration` s after 0.5 s of warm-up: round trip
    (median, p99) and share of late periods;
  - the ratio of the graph's late share to the bare ping-pong's, both after their first 0.5 s
    (the graph's from the plant's late steps; its whole-run share is printed beside it).
With `--loop-cpu N` each realtime run is made twice, interleaved: unpinned, and with plant and
controller (and ping and pong) pinned to CPU N; `--realtime-repeats` repeats the pair, and the
late shares' and p99s' medians per variant close the report, then the quiet runs: those whose
bare ping-pong was late in at most 0.05 % of its periods, where the graph must be at most 0.1 %.
`--cpu-latency US` adds one more variant, pinned when --loop-cpu is given: plant and controller
(bringup's --cpu-latency), ping and pong and, during the do-nothing loop, the bench itself hold
every CPU's wake-up latency at most US microseconds (afsmc_common.cpu_latency; 0: idle CPUs
poll instead of halting).

Every process runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and ROS_DOMAIN_ID from the
environment (default: one of 230..232 picked from the pid).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import jitter  # noqa: E402

from afsmc_common.cpu_latency import CpuLatencyLimit  # noqa: E402
from afsmc_common.processes import stop_group  # noqa: E402
from afsmc_common.status import ENVIRONMENT, last_event  # noqa: E402
from pendulum_experiment.bringup import (  # noqa: E402
    BringupError,
    RunOptions,
    child_environment,
    format_latency,
    run_graph,
)
from pendulum_experiment.scenario import load_scenario  # noqa: E402

NAMESPACE = "/bench_pingpong"
EXECUTORS = ("events", "single")
EXECUTOR_NAMES = {"events": "EventsExecutor", "single": "SingleThreadedExecutor"}


def _stream_qos():
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def _executor(kind: str):
    import rclpy.executors
    if kind == "events":
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    return rclpy.executors.SingleThreadedExecutor()


def pong(executor_kind: str, priority: int = 0, cpu: int = -1, cpu_latency: int = -1) -> int:
    """Answer every ping with a JointState echoing its stamp, until SIGINT / SIGTERM; every
    thread under SCHED_FIFO `priority` when > 0 (and the rest of `_realtime`)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from sensor_msgs.msg import JointState

    from afsmc_common.runtime import shut_down

    rclpy.init()
    node = rclpy.create_node("pong", namespace=NAMESPACE)
    publisher = node.create_publisher(JointState, "pong", _stream_qos())

    def answer(ping: JointState) -> None:
        msg = JointState()
        msg.header.stamp = ping.header.stamp
        msg.name = ["string_actuator"]
        msg.position = [0.0]
        publisher.publish(msg)

    node.create_subscription(JointState, "ping", answer, _stream_qos())
    executor = _executor(executor_kind)
    executor.add_node(node)
    _realtime(node, priority, cpu, cpu_latency)
    try:
        # spin_once in a loop: this Jazzy EventsExecutor never returns from (nor processes
        # anything in) a spin without a timeout
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        shut_down(executor, node)  # the nodes' teardown, within its timeout
    return 0


def _discover_pong(node, publisher, executor, deadline: float) -> bool:
    """Spin until ping and pong have met on both topics; print an error line at `deadline`."""
    while publisher.get_subscription_count() < 1 or node.count_publishers(f"{NAMESPACE}/pong") < 1:
        if time.monotonic() > deadline:
            print(json.dumps({"error": "pong not discovered"}))
            return False
        executor.spin_once(timeout_sec=0.05)
    return True


def ping(executor_kind: str, duration: float, warmup: float = 0.5, timeout: float = 30.0) -> int:
    """Send pings, each when the previous answer arrives; print round trips/s as JSON."""
    import rclpy
    from rclpy.task import Future
    from sensor_msgs.msg import JointState

    from afsmc_common.runtime import shut_down

    rclpy.init()
    node = rclpy.create_node("ping", namespace=NAMESPACE)
    publisher = node.create_publisher(JointState, "ping", _stream_qos())
    state = {"k": 0, "sent": 0.0, "start": None, "start_k": 0}
    done = Future()

    def send() -> None:
        msg = JointState()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(state["k"], 1_000_000_000)
        msg.name = ["pendulum"]
        msg.position = [0.1]
        msg.velocity = [0.2]
        state["sent"] = time.perf_counter()
        publisher.publish(msg)

    def on_pong(msg: JointState) -> None:
        k = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if k != state["k"] or done.done():
            return
        now = time.perf_counter()
        if state["start"] is None and now - first_answer[0] >= warmup:
            state["start"], state["start_k"] = now, k
        elif state["start"] is not None and now - state["start"] >= duration:
            done.set_result((k - state["start_k"]) / (now - state["start"]))
            return
        state["k"] += 1
        send()

    node.create_subscription(JointState, "pong", on_pong, _stream_qos())
    executor = _executor(executor_kind)
    executor.add_node(node)
    deadline = time.monotonic() + timeout
    if not _discover_pong(node, publisher, executor, deadline):
        return 1
    # resend the current ping while the match is one-sided and the answer does not come
    first_answer = [time.perf_counter()]
    node.create_timer(0.5, lambda: send() if state["k"] == 0 or
                      time.perf_counter() - state["sent"] > 0.5 else None)
    send()
    end = time.monotonic() + timeout + duration
    while not done.done() and time.monotonic() < end:  # spun the way the nodes spin
        executor.spin_once(timeout_sec=0.1)
    result = done.result() if done.done() else None
    shut_down(executor, node)  # the nodes' teardown, within its timeout
    print(json.dumps({"round_trips_per_second": result}))
    return 0 if result else 1


def _realtime(node, priority: int, cpu: int = -1, cpu_latency: int = -1) -> bool:
    """Every thread of this process under SCHED_FIFO `priority` (> 0) and pinned to `cpu`
    (>= 0), and the CPU wake-up latency limit `cpu_latency` [us] (>= 0) held, as the nodes do
    it; return whether SCHED_FIFO was applied."""
    from afsmc_common.runtime import apply_cpu_pinning, apply_realtime_priority, hold_cpu_latency_limit
    apply_cpu_pinning(node, cpu)
    hold_cpu_latency_limit(node, cpu_latency)
    return apply_realtime_priority(node, priority)


def realtime_ping(duration: float, priority: int, period: float = 0.001, warmup: float = 0.5,
                  timeout: float = 30.0, cpu: int = -1, cpu_latency: int = -1) -> int:
    """Send a ping on a `period` wall timer; a tick is late when the previous tick's ping has no
    answer yet (pendulum_sim.node's rule for its realtime ticks). After `warmup` s, count ticks,
    late ticks and the round trips of the answers that came in time, for `duration` s; print them
    as JSON (round trips [s])."""
    import rclpy
    from sensor_msgs.msg import JointState

    from afsmc_common.runtime import CPU_LATENCY, shut_down

    rclpy.init()
    node = rclpy.create_node("ping", namespace=NAMESPACE)
    publisher = node.create_publisher(JointState, "ping", _stream_qos())
    executor = _executor("events")
    executor.add_node(node)
    fifo = _realtime(node, priority, cpu, cpu_latency)
    latency_held = CPU_LATENCY.limit
    state = {"k": 0, "answered": False, "sent": 0.0, "start": None, "end": None, "ticks": 0, "late": 0}
    round_trips: list[float] = []

    def send(k: int) -> None:
        msg = JointState()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k, 1_000_000_000)
        msg.name = ["pendulum"]
        msg.position = [0.1]
        msg.velocity = [0.2]
        state["k"], state["answered"], state["sent"] = k, False, time.perf_counter()
        publisher.publish(msg)

    def on_pong(msg: JointState) -> None:
        k = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if k != state["k"] or state["answered"]:
            return  # an answer to an earlier ping, come late: counted by the tick without it
        state["answered"] = True
        if state["start"] is not None and state["end"] is None:
            round_trips.append(time.perf_counter() - state["sent"])

    def on_tick() -> None:
        now = time.perf_counter()
        if state["start"] is None and now - first_tick >= warmup:
            state["start"] = now
        if state["start"] is not None:
            if now - state["start"] >= duration:
                state["end"] = now
                return
            state["ticks"] += 1
            state["late"] += not state["answered"]
        send(state["k"] + 1)

    node.create_subscription(JointState, "pong", on_pong, _stream_qos())
    deadline = time.monotonic() + timeout
    if not _discover_pong(node, publisher, executor, deadline):
        return 1
    # one answered ping first (the match may be one-sided for a while), re-sent every 0.1 s
    while not state["answered"]:
        if time.monotonic() > deadline:
            print(json.dumps({"error": "pong does not answer"}))
            return 1
        send(0)
        until = time.monotonic() + 0.1
        while not state["answered"] and time.monotonic() < until:
            executor.spin_once(timeout_sec=0.01)
    first_tick = time.perf_counter()
    node.create_timer(period, on_tick)
    end = time.monotonic() + warmup + duration + timeout
    while state["end"] is None and time.monotonic() < end:  # spun the way the nodes spin
        executor.spin_once(timeout_sec=0.1)
    shut_down(executor, node)  # the nodes' teardown, within its timeout
    if state["end"] is None or not state["ticks"]:
        print(json.dumps({"error": "the timer did not run its duration"}))
        return 1
    round_trips.sort()
    count = len(round_trips)
    span = state["end"] - state["start"]
    print(json.dumps({
        "sched_fifo": fifo, "priority": priority, "cpu": cpu, "cpu_latency": cpu_latency,
        "cpu_latency_held": latency_held, "period": period, "ticks": state["ticks"],
        "expected_ticks": round(span / period), "late": state["late"],
        "late_share": state["late"] / state["ticks"], "answered": count,
        "median": statistics.median(round_trips) if count else math.nan,
        "p99": round_trips[min(count - 1, int(0.99 * count))] if count else math.nan}))
    return 0


def run_realtime_pingpong(duration: float, priority: int, env: dict[str, str], cpu: int = -1,
                          cpu_latency: int = -1) -> dict:
    """Run pong and the timed ping (realtime_ping) as two processes (both pinned to `cpu` when
    >= 0, both holding the CPU latency limit `cpu_latency` when >= 0); return ping's figures."""
    script = [sys.executable, str(Path(__file__).resolve())]
    realtime = ["--realtime-priority", str(priority), "--loop-cpu", str(cpu),
                "--cpu-latency", str(cpu_latency)]
    with tempfile.TemporaryDirectory() as tmp:
        pong_status = Path(tmp) / "pong.jsonl"
        answerer = subprocess.Popen(script + ["--role", "pong", "--executor", "events", *realtime],
                                    env={**env, ENVIRONMENT: str(pong_status)}, start_new_session=True,
                                    stderr=subprocess.DEVNULL)
        try:
            out = subprocess.run(script + ["--role", "realtime-ping", "--duration", str(duration), *realtime],
                                 env=env, capture_output=True, text=True, timeout=duration + 90)
        finally:
            stop_group(answerer, 10.0)
        scheduling = last_event(pong_status, "scheduling")  # afsmc_common.runtime says how it went
        pong_fifo = bool(scheduling and scheduling.get("fifo"))
        pong_latency = scheduling.get("cpu_latency", -1) if scheduling else -1
    lines = out.stdout.strip().splitlines()
    figures = json.loads(lines[-1]) if lines else {"error": out.stderr.strip()[-500:]}
    if "error" in figures:
        raise RuntimeError(f"realtime ping-pong failed: {figures['error']}")
    figures["pong_sched_fifo"] = pong_fifo
    figures["pong_cpu_latency"] = pong_latency
    return figures


def format_pingpong(figures: dict) -> str:
    if figures["priority"] > 0:
        scheduling = (f"SCHED_FIFO {figures['priority']}, applied in ping: "
                      f"{'yes' if figures['sched_fifo'] else 'NO'}, "
                      f"pong: {'yes' if figures['pong_sched_fifo'] else 'NO'}")
    else:
        scheduling = "normal scheduling"
    if figures.get("cpu", -1) >= 0:
        scheduling += f", both on CPU {figures['cpu']}"
    if figures.get("cpu_latency", -1) >= 0:
        wanted = figures["cpu_latency"]
        scheduling += (f", CPU wake-up latency <= {wanted} us, held by ping: "
                       f"{'yes' if figures.get('cpu_latency_held') == wanted else 'NO'}, pong: "
                       f"{'yes' if figures.get('pong_cpu_latency') == wanted else 'NO'}")
    return (f"  bare rclpy ping-pong ({scheduling}; {1 / figures['period']:.0f} Hz wall timer, "
            f"EventsExecutor): round trip median {figures['median'] * 1e3:.3f} ms, p99 "
            f"{figures['p99'] * 1e3:.3f} ms, late {100 * figures['late_share']:.3f} % of "
            f"{figures['ticks']} periods ({figures['expected_ticks']} wall periods)")


def run_pingpong(executor_kind: str, duration: float, env: dict[str, str]) -> float:
    """Run pong and ping as two processes; return ping's round trips per second."""
    script = [sys.executable, str(Path(__file__).resolve())]
    answerer = subprocess.Popen(script + ["--role", "pong", "--executor", executor_kind], env=env,
                                start_new_session=True)
    try:
        out = subprocess.run(script + ["--role", "ping", "--executor", executor_kind,
                                       "--pingpong-duration", str(duration)],
                             env=env, capture_output=True, text=True, timeout=duration + 90)
        value = json.loads(out.stdout.strip().splitlines()[-1]).get("round_trips_per_second")
        if not value:
            raise RuntimeError(f"ping-pong failed: {out.stdout} {out.stderr}")
        return float(value)
    finally:
        stop_group(answerer, 10.0)


def run_lockstep(duration: float, work: Path, record: bool, executor: str = "events") -> float:
    """Steps/s of one lockstep run of generic_orbit: the plant's own figure with record=False (the
    graph alone), with record=True what bringup achieves with its bag (the recorder's receive
    times; bringup reads the rows from the bag).
    `executor` is the nodes' executor (AFSMC_PENDULUM_EXECUTOR)."""
    scenario = load_scenario("generic_orbit")
    previous = os.environ.get("AFSMC_PENDULUM_EXECUTOR")
    os.environ["AFSMC_PENDULUM_EXECUTOR"] = executor
    try:
        record_ = run_graph(scenario, duration, work, RunOptions(mode="lockstep"), progress=False,
                            write=False, record=record)
    except BringupError as error:  # e.g. the recorder lost samples: the run does not count
        print(f"  lockstep run failed: {error}", flush=True)
        return math.nan
    finally:
        if previous is None:
            os.environ.pop("AFSMC_PENDULUM_EXECUTOR", None)
        else:
            os.environ["AFSMC_PENDULUM_EXECUTOR"] = previous
    return record_.steps_per_second


def core_rate(steps: int = 3000) -> float:
    """Steps/s of the same step computed in one process without ROS: reference sample, AFSMC
    step and one control period of the plant (what the graph adds to each round trip)."""
    from afsmc_controller.law import AfsmcController
    from pendulum_sim.plant import PendulumPlant

    scenario = load_scenario("generic_orbit")
    plant = PendulumPlant(scenario.plant)
    controller = AfsmcController(scenario.controller, scenario.nominal)
    reference = scenario.reference
    start = time.perf_counter()
    for _ in range(steps):
        t, phi, phi_dot = plant.state
        plant.set_command(controller.step(t, phi, phi_dot, *reference.sample(t)).delta_l)
        plant.update()
    return steps / (time.perf_counter() - start)


def report_lockstep(pingpong: dict[str, list[float]], alone: list[float], alone_single: list[float],
                    recorded: list[float], core: list[float]) -> None:
    print("ping-pong, two processes, JointState, reliable volatile keep_last 100 (round trips):")
    for kind in EXECUTORS:
        print(f"  {EXECUTOR_NAMES[kind]:34s} {show(pingpong[kind])}")
    print("lockstep graph, generic_orbit, EventsExecutor nodes (control steps):")
    print(f"  {'plant + controller + reference':34s} {show(alone)}")
    print(f"  {'  + the bag recording every sample':34s} {show(recorded)}")
    print(f"  {'same, SingleThreadedExecutor nodes':34s} {show(alone_single)}")
    print(f"  {'core step without ROS (1 process)':34s} {show(core)}")
    events = median(pingpong["events"])
    ceiling = 1.0 / (1.0 / events + 1.0 / median(core))
    print(f"  {'one round trip + one core step':34s} median {ceiling:8.0f} /s (the graph's ceiling)")
    for label, values, target in (("graph alone", alone, 0.8), ("graph + recorder", recorded, 0.7)):
        ratio = median(values) / events
        print(f"ratio lockstep ({label}) / ping-pong (EventsExecutor): {ratio:.2f} (target >= {target})")
    ratio = median(alone_single) / median(pingpong["single"])
    print(f"ratio lockstep (graph alone) / ping-pong, both SingleThreadedExecutor: {ratio:.2f}")


def median(values: list[float]) -> float:
    """Median of the runs that succeeded (NaN marks a failed run)."""
    good = [v for v in values if not math.isnan(v)]
    return statistics.median(good) if good else math.nan


def show(values: list[float]) -> str:
    return f"median {median(values):8.0f} /s   runs [{', '.join(f'{v:.0f}' for v in values)}]"


@dataclass(frozen=True)
class Variant:
    """How a realtime run places plant and controller (and ping and pong): pinned to `cpu`
    (-1: any CPU), holding the CPU wake-up latency limit `cpu_latency` [us] (-1: none)."""

    cpu: int = -1
    cpu_latency: int = -1

    @property
    def name(self) -> str:
        """The variant as the report names it."""
        where = f"plant and controller on CPU {self.cpu}" if self.cpu >= 0 else "unpinned"
        return where + (f", CPU latency <= {self.cpu_latency} us" if self.cpu_latency >= 0 else "")


def variants_of(args: argparse.Namespace) -> list[Variant]:
    """Unpinned; pinned to --loop-cpu when given; and, with --cpu-latency, the last of those
    again holding the limit."""
    variants = [Variant()] + ([Variant(args.loop_cpu)] if args.loop_cpu >= 0 else [])
    if args.cpu_latency >= 0:
        variants.append(Variant(variants[-1].cpu, args.cpu_latency))
    return variants


@dataclass
class RunFigures:
    """One realtime run of a variant and the bare ping-pong beside it (NaN: that side failed,
    as `median` counts it)."""

    graph_late: float = math.nan
    graph_p99: float = math.nan
    bare_late: float = math.nan
    bare_p99: float = math.nan


def report_realtime(args: argparse.Namespace, env: dict[str, str], tmp: Path) -> None:
    """The realtime graph beside the bare realtime ping-pong and the do-nothing loop, for each
    variant (variants_of), interleaved; then medians and the quiet runs."""
    scenario = load_scenario("generic_orbit")
    period = scenario.timing.control_period
    variants = variants_of(args)
    runs: dict[Variant, list[RunFigures]] = {variant: [] for variant in variants}
    for repeat in range(args.realtime_repeats):
        for number, variant in enumerate(variants):
            options = RunOptions(mode="realtime", realtime_priority=args.realtime_priority,
                                 loop_cpu=variant.cpu, cpu_latency=variant.cpu_latency)
            record = run_graph(scenario, args.duration, tmp / f"realtime_{repeat}_{number}", options,
                               progress=False, write=False)
            pingpong_figures = floor = None
            if not args.skip_floor:
                try:
                    pingpong_figures = run_realtime_pingpong(args.duration, args.realtime_priority, env,
                                                             variant.cpu, variant.cpu_latency)
                except (RuntimeError, ValueError, subprocess.TimeoutExpired) as error:
                    print(f"  {error}", flush=True)
                floor = _floor(min(args.duration, 10.0), period, args.realtime_priority, variant.cpu_latency)
            print(f"realtime, {1 / period:.0f} Hz, {args.duration:g} s, {variant.name} "
                  f"(run {repeat + 1}/{args.realtime_repeats}):")
            print(format_latency(record.latency))
            if pingpong_figures is not None:
                print(format_pingpong(pingpong_figures))
            if floor is not None:
                print("  " + jitter.format_figures(floor))
            plant = record.latency.get("plant") or {}
            # like for like: the ping-pong counts its periods after 0.5 s of warm-up
            late = plant.get("late_share_after_warmup", plant.get("late_share"))
            run = RunFigures(graph_late=math.nan if late is None else late,
                             graph_p99=math.nan if plant.get("p99") is None else plant["p99"])
            if "late_share_after_warmup" in plant:
                print(f"  graph late share after its first {plant['warmup']:g} s, as the ping-pong's: "
                      f"{100 * run.graph_late:.3f} % (whole run {100 * plant['late_share']:.3f} %)")
            if pingpong_figures is not None:
                run.bare_late, run.bare_p99 = pingpong_figures["late_share"], pingpong_figures["p99"]
            runs[variant].append(run)
            if not (math.isnan(run.graph_late) or math.isnan(run.bare_late)):
                ratio = (f"{run.graph_late / run.bare_late:.2f}" if run.bare_late > 0
                         else "n/a (no late period in the ping-pong)")
                print(f"ratio late share graph / bare ping-pong: {ratio} "
                      f"({100 * run.graph_late:.3f} % / {100 * run.bare_late:.3f} %)", flush=True)
    if len(variants) > 1 or args.realtime_repeats > 1:
        print_medians("late share, medians over the runs:", runs, "late", 100.0, "%", "target <= 2")
        print_medians("p99 command latency (bare: round trip), medians over the runs:", runs, "p99", 1e3,
                      "ms", "target <= 1.2 pinned")
    print_quiet_runs(runs)


def _floor(duration: float, period: float, priority: int, cpu_latency: int) -> dict:
    """bench/jitter.py's do-nothing loop, with the CPU latency limit held meanwhile (>= 0)."""
    with CpuLatencyLimit() as limit:
        if cpu_latency >= 0:
            try:
                limit.hold(cpu_latency)
            except OSError as error:
                print(f"  the do-nothing loop runs without its CPU latency limit: {error}", flush=True)
        return jitter.measure(duration, period, priority)


#: a bare ping-pong late in at most this share of its periods makes a quiet run, in which the
#: graph's late share must be at most QUIET_TARGET
QUIET_FLOOR, QUIET_TARGET = 0.0005, 0.001


def print_quiet_runs(runs: dict[Variant, list[RunFigures]]) -> None:
    """The runs whose bare ping-pong was late in at most QUIET_FLOOR of its periods, with the
    graph's late share beside it (target <= QUIET_TARGET); or the lowest bare run when none was."""
    print(f"runs whose bare ping-pong was late in at most {100 * QUIET_FLOOR:.2f} % of its periods "
          f"(target: the graph at most {100 * QUIET_TARGET:.1f} %):")
    for variant, figures in runs.items():
        pairs = [(run.graph_late, run.bare_late) for run in figures
                 if not (math.isnan(run.graph_late) or math.isnan(run.bare_late))]
        quiet = [(graph, bare) for graph, bare in pairs if bare <= QUIET_FLOOR]
        if quiet:
            met = sum(graph <= QUIET_TARGET for graph, _ in quiet)
            text = ", ".join(f"graph {100 * graph:.3f} % beside {100 * bare:.3f} % "
                             f"({'met' if graph <= QUIET_TARGET else 'NOT met'})" for graph, bare in quiet)
            text += f"; met in {met} of {len(quiet)}"
        elif pairs:
            graph, bare = min(pairs, key=lambda pair: pair[1])
            text = f"none (the lowest bare {100 * bare:.3f} %, the graph {100 * graph:.3f} % beside it)"
        else:
            text = "no run with both figures"
        print(f"  {variant.name:50s} {text}")


def print_medians(title: str, runs: dict[Variant, list[RunFigures]], figure: str, scale: float,
                  unit: str, target: str) -> None:
    """Print each variant's medians of the graph's and the bare runs' `figure` ("late" or "p99",
    times `scale`, in `unit`) and the ratio of the medians with the per-run ratios."""
    print(title)
    for variant, figures in runs.items():
        sides = {side: [getattr(run, f"{side}_{figure}") for run in figures] for side in ("graph", "bare")}
        line = ", ".join(f"{side} {scale * median(values):.3f} {unit} (runs "
                         f"{', '.join('failed' if math.isnan(v) else f'{scale * v:.3f}' for v in values)})"
                         for side, values in sides.items() if not math.isnan(median(values)))
        print(f"  {variant.name:50s} {line}")
        print(f"  {'':50s} {ratio_of_medians(sides['graph'], sides['bare'], target)}")


def ratio_of_medians(graph: list[float], bare: list[float], target: str) -> str:
    """'ratio graph / bare of the medians R (target; per-run ratios ...)', or why there is none.
    graph[i] and bare[i] are one run's two sides (NaN: that side failed)."""
    if math.isnan(median(graph)) or math.isnan(median(bare)):
        return "ratio: n/a (a side has no run)"
    if median(bare) <= 0:
        return "ratio: n/a (the bare median is 0)"
    runs = ", ".join(f"{g / b:.2f}" if b > 0 and not math.isnan(g) else "n/a"
                     for g, b in zip(graph, bare, strict=True))
    return f"ratio graph / bare of the medians {median(graph) / median(bare):.2f} ({target}; per run {runs})"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--role", choices=("bench", "ping", "pong", "realtime-ping"), default="bench",
                        help=argparse.SUPPRESS)
    parser.add_argument("--executor", choices=EXECUTORS, default="events", help=argparse.SUPPRESS)
    parser.add_argument("--repeats", type=int, default=3, help="repetitions of each measurement")
    parser.add_argument("--steps-duration", type=float, default=5.0,
                        help="plant time of each lockstep run [s]")
    parser.add_argument("--pingpong-duration", type=float, default=3.0,
                        help="wall time of each ping-pong measurement [s]")
    parser.add_argument("--duration", type=float, default=10.0, help="plant time of the realtime run [s]")
    parser.add_argument("--skip-realtime", action="store_true", help="leave out the realtime run")
    parser.add_argument("--realtime-priority", type=int, default=0,
                        help="SCHED_FIFO priority of plant and controller in the realtime run (0: normal)")
    parser.add_argument("--skip-lockstep", action="store_true", help="only the realtime run")
    parser.add_argument("--loop-cpu", type=int, default=-1,
                        help="also run the realtime graph (and the bare ping-pong) with plant and controller "
                             "pinned to this CPU, interleaved with the unpinned runs (-1: unpinned only)")
    parser.add_argument("--cpu-latency", type=int, default=-1, metavar="US",
                        help="also run the realtime graph, the bare ping-pong and the do-nothing loop with "
                             "every CPU's wake-up latency held at most US microseconds (bringup's "
                             "--cpu-latency), pinned when --loop-cpu is given (-1: not)")
    parser.add_argument("--realtime-repeats", type=int, default=1,
                        help="realtime runs of each variant, interleaved")
    parser.add_argument("--skip-floor", action="store_true",
                        help="leave out the do-nothing loop and the bare ping-pong beside the realtime run")
    args = parser.parse_args(argv)
    if args.loop_cpu != -1 and args.loop_cpu not in os.sched_getaffinity(0):
        parser.error(f"--loop-cpu must be -1 or one of the CPUs this process may use "
                     f"{sorted(os.sched_getaffinity(0))}")
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_DOMAIN_ID", str(230 + os.getpid() % 3))  # the benchmarks' ids
    if args.role == "pong":
        return pong(args.executor, args.realtime_priority, args.loop_cpu, args.cpu_latency)
    if args.role == "ping":
        return ping(args.executor, args.pingpong_duration)
    if args.role == "realtime-ping":
        return realtime_ping(args.duration, args.realtime_priority, cpu=args.loop_cpu,
                             cpu_latency=args.cpu_latency)

    env = child_environment()
    print(f"ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}, discovery {env['ROS_AUTOMATIC_DISCOVERY_RANGE']}, "
          f"{os.cpu_count()} cores")
    pingpong = {kind: [] for kind in EXECUTORS}
    alone: list[float] = []
    alone_single: list[float] = []
    recorded: list[float] = []
    core: list[float] = []
    with tempfile.TemporaryDirectory(prefix="bench_graph_") as tmp:
        for repeat in range(0 if args.skip_lockstep else args.repeats):
            for kind in EXECUTORS:
                pingpong[kind].append(run_pingpong(kind, args.pingpong_duration, env))
            alone.append(run_lockstep(args.steps_duration, Path(tmp) / f"alone_{repeat}", record=False))
            alone_single.append(run_lockstep(args.steps_duration, Path(tmp) / f"single_{repeat}",
                                             record=False, executor="single"))
            recorded.append(run_lockstep(args.steps_duration, Path(tmp) / f"recorded_{repeat}", record=True))
            core.append(core_rate())
            print(f"  repeat {repeat + 1}/{args.repeats}: ping-pong events {pingpong['events'][-1]:.0f}/s, "
                  f"single {pingpong['single'][-1]:.0f}/s; lockstep {alone[-1]:.0f} steps/s alone "
                  f"({alone_single[-1]:.0f} single), {recorded[-1]:.0f} recorded; "
                  f"core {core[-1]:.0f} steps/s", flush=True)
        if alone:
            report_lockstep(pingpong, alone, alone_single, recorded, core)
        if not args.skip_realtime:
            report_realtime(args, env, Path(tmp))
    return 0


if __name__ == "__main__":
    sys.exit(main())
