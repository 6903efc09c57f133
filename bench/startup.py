"""How long the graph takes to come up, beside bare rclpy processes started the same way.

    python bench/startup.py [--repeats 5] [--duration 1]

Measured in one run, interleaved, medians over `repeats` (wall time from the moment the command
is launched, so that Python's start-up and every import count):
  - graph: the `bringup` executable, `--scenario generic_orbit --mode lockstep` as `make demo`
    runs it (with its bag), launched until the plant takes its first command (the plant's
    `started` status event); beside it bringup's own figures from graph.json: `graph_up` (its
    start to the run's opening) and `first_command` (its start to the first command);
  - floor: five bare rclpy processes launched at once (as many as bringup, the recorder, the
    plant, the controller and the reference): a ping process sends a JointState every 10 ms
    until the first answer of a pong process comes; the other three only create a node each
    and spin. The figure is the launch to that first answer: start-up, discovery and one round
    trip of two processes sharing the machine with three more. They keep Fast DDS's discovery
    defaults (the graph's processes announce themselves every 0.25 s: afsmc_common.discovery).
  - the ratio graph / floor.
Every process runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and ROS_DOMAIN_ID from the
environment (default: one of 215..217 picked from the pid; Fast DDS takes domain ids up to 232).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from afsmc_common.status import read_events  # noqa: E402
from pendulum_experiment.installed import child_environment, find_executable  # noqa: E402

NAMESPACE = "/bench_startup"
#: wall time [s] a floor or graph launch may take before the bench gives up on it
TIMEOUT = 60.0


def bare(role: str) -> int:
    """One bare process of the floor: `ping` prints the wall time of the first answer as JSON,
    `pong` answers every ping, `idle` only spins; until SIGINT / SIGTERM (ping: its answer)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from afsmc_common.runtime import shut_down

    rclpy.init()
    node = rclpy.create_node(role, namespace=NAMESPACE)
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    answered: list[float] = []
    if role == "pong":
        publisher = node.create_publisher(JointState, "pong", qos)
        node.create_subscription(JointState, "ping", publisher.publish, qos)
    elif role == "ping":
        publisher = node.create_publisher(JointState, "ping", qos)
        node.create_subscription(JointState, "pong", lambda _: answered.append(time.time()), qos)
        node.create_timer(0.01, lambda: publisher.publish(JointState(name=["pendulum"], position=[0.1])))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while rclpy.ok() and not answered:
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        shut_down(executor, node)  # the nodes' teardown, within its timeout
    if role == "ping":
        print(json.dumps({"answered": answered[0] if answered else None}))
    return 0


def run_floor(env: dict[str, str]) -> float:
    """Launch the five bare processes at once; return launch to the first answer [s]."""
    command = [sys.executable, __file__, "--role"]
    launched = time.time()
    ping = subprocess.Popen([*command, "ping"], env=env, stdout=subprocess.PIPE, text=True)
    others = [subprocess.Popen([*command, role], env=env, stdout=subprocess.DEVNULL)
              for role in ("pong", "idle", "idle", "idle")]
    try:
        out, _ = ping.communicate(timeout=TIMEOUT)
    finally:
        for process in [ping, *others]:
            if process.poll() is None:
                process.terminate()
        for process in [ping, *others]:
            process.wait(timeout=10)
    answered = json.loads(out.strip().splitlines()[-1])["answered"]
    if answered is None:
        raise RuntimeError("the floor's ping had no answer")
    return answered - launched


def run_graph(env: dict[str, str], out: Path, duration: float) -> tuple[float, float, float]:
    """Launch bringup as `make demo` does; return (launch to the first command, bringup's
    graph_up, bringup's first_command) [s]."""
    command = [str(find_executable("bringup")), "--scenario", "generic_orbit", "--mode", "lockstep",
               "--duration", str(duration), "--out", str(out)]
    launched = time.time()
    result = subprocess.run(command, env=env, capture_output=True, text=True, timeout=TIMEOUT + duration)
    if result.returncode != 0:
        raise RuntimeError(f"bringup exited with {result.returncode}: {result.stderr[-2000:]}")
    started = [e for e in read_events(out / "status" / "pendulum_sim.jsonl") if e["event"] == "started"]
    graph = json.loads((out / "graph.json").read_text())
    return started[0]["wall"] - launched, graph["graph_up"], graph["first_command"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--role", choices=("bench", "ping", "pong", "idle"), default="bench",
                        help=argparse.SUPPRESS)
    parser.add_argument("--repeats", type=int, default=5, help="repetitions of each measurement")
    parser.add_argument("--duration", type=float, default=1.0, help="plant time of each bringup run [s]")
    args = parser.parse_args(argv)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_DOMAIN_ID", str(215 + os.getpid() % 3))  # below 233: Fast DDS
    if args.role != "bench":
        return bare(args.role)
    env = child_environment()
    print(f"ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}, discovery {env['ROS_AUTOMATIC_DISCOVERY_RANGE']}, "
          f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}")
    floor, graph, graph_up, first = [], [], [], []
    with tempfile.TemporaryDirectory(prefix="bench_startup_") as tmp:
        for repeat in range(args.repeats):
            floor.append(run_floor(env))
            launched, up, command = run_graph(env, Path(tmp) / f"run_{repeat}", args.duration)
            graph.append(launched)
            graph_up.append(up)
            first.append(command)
            print(f"  repeat {repeat + 1}/{args.repeats}: floor {floor[-1]:.2f} s; graph: first command "
                  f"{graph[-1]:.2f} s after launch (bringup: up {up:.2f} s, first command {command:.2f} s "
                  f"after its start)", flush=True)
    median = statistics.median
    print(f"launch to the first command, medians of {args.repeats}: graph {median(graph):.2f} s "
          f"(max {max(graph):.2f}); floor, five bare processes to a first answer {median(floor):.2f} s "
          f"(max {max(floor):.2f}); ratio {median(graph) / median(floor):.2f}")
    print(f"bringup's own figures: graph_up {median(graph_up):.2f} s, first_command {median(first):.2f} s "
          f"(target: first command within 2 s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
