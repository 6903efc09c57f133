"""The controller's watchdog against a SIGKILLed plant, on the real graph, repeated.

    python bench/faults.py [--runs 5] [--realtime-priority 50] [--kill-after 2.0] [--keep DIR]

Each run is what a user does: `bringup --scenario generic_orbit --duration 600 --mode realtime
--out DIR/run_i --realtime-priority N` (the installed executable, as `ros2 run` finds it; plant,
controller, reference and recorder each a process of its own), waited on until the plant says
(its `started` status event) that the first command came, then `--kill-after` s of control, then
SIGKILL to the plant (its pid from DIR/run_i/nodes.json), as a rig's driver dies. bringup must
keep the others up its drain time, then exit with status 1, its last stderr line naming "node
pendulum_sim exited". The runs alternate SCHED_FIFO `--realtime-priority` for plant and
controller (odd runs) and normal scheduling (even runs, priority 0) when `--runs` >= 2. Every
process runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and ROS_DOMAIN_ID from the environment
(default: one of the benchmarks' ids 230..232, picked from the pid; Fast DDS's default ports take
no id above 232); the runs share it, one after the other, each stopped whole before the next
starts.

From each bag DIR/run_i/run.mcap (mcap's make_reader; publish_time is the sender's source time):
  - delay: publish_time of the first delta_l = 0 on /pendulum/command sent after the last
    joint_states sample, minus that sample's publish_time (both are send times, so the
    recorder's own lag does not count); the watchdog's design bound is watchdog_timeout
    (the controller's default, 0.05 s, or what the run's parameters file sets);
  - whether the bag ends on delta_l = 0, whether every command from the first zero on is zero,
    and the rate of the zeros, 1 / their median interval (the control rate, 1 kHz, is what the
    watchdog promises); pendulum_experiment.watchdog computes these;
  - the controller's own figure: the silence of its last `watchdog_trip` status event;
  - every message decoded by an independent reader (rosbags AnyReader).
Printed: a table of the runs, then per scheduling class the median and max delay and the
count of runs with delay <= watchdog_timeout; beside them, measured in the same invocation,
the machine's own timing floor (bench/jitter.py, a do-nothing 1 kHz loop for 5 s with each
priority used).

Exit status 1 when a run broke (bringup not ending with status 1 naming the plant, or no zero
after the last sample). The machine may be shared: the figures are noisy; repeat a run to see
by how much.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import jitter  # noqa: E402
import yaml  # noqa: E402
from recording import fifo_applied  # noqa: E402

from afsmc_common.processes import stop_group  # noqa: E402
from afsmc_common.status import last_event  # noqa: E402
from pendulum_experiment.installed import child_environment, find_executable  # noqa: E402
from pendulum_experiment.watchdog import watchdog_reaction  # noqa: E402

SAMPLES, COMMANDS = "/pendulum/joint_states", "/pendulum/command"
#: wall time [s] a run may take to reach the plant's first command (its `started` event)
START_TIMEOUT = 120.0
#: wall time [s] bringup may take to exit after the kill (its drain time is 3 s)
EXIT_TIMEOUT = 60.0
#: the controller's default watchdog_timeout [s], if its parameter table cannot be read
WATCHDOG_TIMEOUT = 0.05



def ros_environment() -> dict[str, str]:
    """The nodes' environment: LOCALHOST discovery, the environment's ROS_DOMAIN_ID (else one of
    230..232, as bench/graph.py picks it)."""
    env = child_environment()
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("ROS_DOMAIN_ID", str(230 + os.getpid() % 3))
    return env


def default_watchdog_timeout() -> float:
    """The controller's declared default of watchdog_timeout [s] (afsmc_controller.node)."""
    try:
        from afsmc_controller.node_parameters import PARAMETERS
    except ImportError:
        return WATCHDOG_TIMEOUT
    return next((float(p.default) for p in PARAMETERS if p.name == "watchdog_timeout"), WATCHDOG_TIMEOUT)


def run_watchdog_timeout(out: Path, default: float) -> float:
    """watchdog_timeout [s] the run's controller got: its parameters file, else the default."""
    try:
        document = yaml.safe_load((out / "afsmc_controller.params.yaml").read_text())
        for entry in document.values():
            value = entry["ros__parameters"].get("watchdog_timeout")
            if value is not None:
                return float(value)
    except (OSError, AttributeError, KeyError, TypeError, ValueError, yaml.YAMLError):
        pass
    return default


# --- processes -----------------------------------------------------------------------------------

def node_pids(out: Path) -> dict[str, int]:
    """Pids of the run's processes as bringup's nodes.json names them (those known so far)."""
    try:
        manifest = json.loads((out / "nodes.json").read_text())
    except (OSError, ValueError):
        return {}
    return {name: entry["pid"] for name, entry in manifest.items()
            if isinstance(entry, dict) and isinstance(entry.get("pid"), int)}


def stop(process: subprocess.Popen, out: Path, timeout: float = 15.0) -> None:
    """SIGINT, then SIGKILL, to bringup's process group; then SIGKILL any node of this run still
    alive (a node is its own process group; its command line names the run's directory)."""
    stop_group(process, timeout)
    for pid in node_pids(out).values():
        try:
            command = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue  # gone
        if str(out) in command:
            try:
                os.killpg(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass




def fault_run(out: Path, priority: int, kill_after: float, env: dict[str, str]) -> dict:
    """One realtime bringup whose plant is SIGKILLed `kill_after` s after its first command."""
    shutil.rmtree(out, ignore_errors=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    stderr_path, stdout_path = (out.parent / f"{out.name}.{stream}" for stream in ("stderr", "stdout"))
    command = [str(find_executable("bringup")), "--scenario", "generic_orbit", "--duration", "600",
               "--mode", "realtime", "--out", str(out), "--realtime-priority", str(priority)]
    result: dict = {"out": out, "priority": priority}
    with stderr_path.open("w") as stderr, stdout_path.open("w") as stdout:
        process = subprocess.Popen(command, env=env, stdout=stdout, stderr=stderr, start_new_session=True)
        try:
            plant_status = out / "status" / "pendulum_sim.jsonl"
            deadline = time.monotonic() + START_TIMEOUT
            while process.poll() is None and last_event(plant_status, "started") is None:
                if time.monotonic() > deadline:
                    raise RuntimeError(f"no 'started' event in {plant_status} within {START_TIMEOUT:g} s")
                time.sleep(0.05)
            if process.poll() is not None:
                raise RuntimeError(f"bringup ended before the kill, status {process.returncode}")
            time.sleep(kill_after)
            pid = node_pids(out).get("pendulum_sim")
            if pid is None:
                raise RuntimeError(f"no pid of pendulum_sim in {out / 'nodes.json'}")
            os.kill(pid, signal.SIGKILL)
            try:
                result["exit"] = process.wait(EXIT_TIMEOUT)
            except subprocess.TimeoutExpired:
                raise RuntimeError(f"bringup still running {EXIT_TIMEOUT:g} s after the kill") from None
        except RuntimeError as error:
            result["error"] = str(error)
        finally:
            stop(process, out)
    lines = [ln for ln in stderr_path.read_text(errors="replace").splitlines() if ln.strip()]
    result["last_line"] = lines[-1] if lines else ""
    printed = [ln for ln in stdout_path.read_text(errors="replace").splitlines() if ln.strip()]
    result["last_stdout_line"] = printed[-1] if printed else ""
    result.setdefault("exit", process.returncode)
    result["fifo"] = priority > 0 and fifo_applied(out / "status")
    trip = last_event(out / "status" / "afsmc_controller.jsonl", "watchdog_trip")
    # the last trip is the kill's (a loaded host may have tripped the watchdog briefly before)
    result["controller_silence"] = trip["silence"] if trip is not None else None
    if (out / "run.mcap").is_file():
        result.update(read_bag(out / "run.mcap"))
    return result


# --- the bag -------------------------------------------------------------------------------------

def read_bag(path: Path) -> dict:
    """The watchdog's reaction in a bag: see the module docstring (times [s], rate [Hz])."""
    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader

    from afsmc_common.codec import JointStateLayout

    layout = JointStateLayout(["string_actuator"], positions=1)
    samples: list[int] = []
    commands: list[tuple[int, float]] = []
    total = 0
    with path.open("rb") as handle:
        for _, channel, message in make_reader(handle).iter_messages(log_time_order=False):
            total += 1
            if channel.topic == SAMPLES:
                samples.append(message.publish_time)
            elif channel.topic == COMMANDS:
                decoded = layout.decode(message.data)
                if decoded is not None:
                    commands.append((message.publish_time, decoded[1][0]))
    decoded = failed = 0
    with AnyReader([path]) as reader:  # an independent reader must decode every message
        for connection, _, raw in reader.messages():
            try:
                reader.deserialize(raw, connection.msgtype)
                decoded += 1
            except Exception:  # noqa: BLE001 - counted: every message must decode
                failed += 1
    figures: dict = {"messages": total, "decoded": decoded, "undecodable": failed,
                     "samples": len(samples), "commands": len(commands)}
    if not samples or not commands:
        return figures
    reaction = watchdog_reaction(samples, commands)
    figures["ends_on_zero"] = reaction.ends_on_zero
    if reaction.first_zero_ns is None:
        return figures
    figures["delay"] = reaction.delay
    figures["zeros_only"] = reaction.zeros_only
    figures["zeros"] = reaction.zeros
    interval = reaction.median_zero_interval
    figures["zero_rate"] = 1.0 / interval if interval > 0.0 else float("nan")
    return figures


# --- printing ------------------------------------------------------------------------------------

def label(priority: int) -> str:
    return f"FIFO {priority}" if priority > 0 else "normal"


def _ms(value: float | None) -> str:
    return "-" if value is None else f"{value * 1e3:.1f}"


def _yes(value: bool | None) -> str:
    return "-" if value is None else ("yes" if value else "NO")


def print_table(results: list[dict]) -> int:
    """Print the runs' table and what went wrong in each; return the number of broken runs."""
    print(f"\n{'run':>3s} | {'sched':13s} | {'exit':>4s} | {'names plant':>11s} | {'samples':>7s} | "
          f"{'delay ms':>8s} | {'ctrl silence ms':>15s} | {'ends on 0':>9s} | {'zeros only':>10s} | "
          f"{'zeros':>5s} | {'zeros Hz':>8s} | rosbags decoded")
    for i, r in enumerate(results, 1):
        sched = label(r["priority"]) + ("" if r["priority"] <= 0 or r["fifo"] else " (NOT)")
        names = "node pendulum_sim exited" in r["last_line"]
        rate = r.get("zero_rate")
        decoded = "-"
        if "decoded" in r:
            decoded = f"{r['decoded']}/{r['messages']}" + (
                f" ({r['undecodable']} failed)" if r["undecodable"] else "")
        print(f"{i:>3d} | {sched:13s} | {r['exit']!s:>4s} | {_yes(names):>11s} | {r.get('samples', 0):>7d} | "
              f"{_ms(r.get('delay')):>8s} | {_ms(r['controller_silence']):>15s} | "
              f"{_yes(r.get('ends_on_zero')):>9s} | {_yes(r.get('zeros_only')):>10s} | "
              f"{r.get('zeros', 0):>5d} | {'-' if rate is None else f'{rate:.0f}':>8s} | {decoded}")
    broken = 0
    for i, r in enumerate(results, 1):
        problems = []
        if r.get("error"):
            problems.append(r["error"])
        if r["exit"] != 1:
            problems.append(f"bringup exit {r['exit']} (expected 1)")
        if "node pendulum_sim exited" not in r["last_line"]:
            stdout = r["last_stdout_line"]
            problems.append(f"last stderr line: {r['last_line']!r}"
                            + (f", last stdout line: {stdout!r}" if stdout else ""))
        if "delay" not in r:
            problems.append("no delta_l = 0 after the last sample in the bag")
        if problems:
            broken += 1
            print(f"  run {i} ({r['out']}): " + "; ".join(problems))
    return broken


def print_summary(results: list[dict], watchdog: float) -> None:
    print(f"\nlast sample sent -> first delta_l = 0 sent, against watchdog_timeout {watchdog * 1e3:g} ms:")
    for priority in sorted({r["priority"] for r in results}, reverse=True):
        runs = [r for r in results if r["priority"] == priority]
        delays = [r["delay"] for r in runs if "delay" in r]
        within = sum(r["delay"] <= r["watchdog_timeout"] for r in runs if "delay" in r)
        if delays:
            print(f"  {label(priority):8s}: median {statistics.median(delays) * 1e3:.1f} ms, max "
                  f"{max(delays) * 1e3:.1f} ms; {within} of {len(runs)} runs within watchdog_timeout"
                  + (f" ({len(runs) - len(delays)} without a zero)" if len(delays) < len(runs) else ""))
        else:
            print(f"  {label(priority):8s}: no run with a delay ({len(runs)} runs)")
    delays = [r for r in results if "delay" in r]
    within = sum(r["delay"] <= r["watchdog_timeout"] for r in delays)
    print(f"  all     : {within} of {len(results)} runs within watchdog_timeout")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=5, help="number of killed runs")
    parser.add_argument("--realtime-priority", type=int, default=50,
                        help="SCHED_FIFO priority of plant and controller in the FIFO runs (0: normal only)")
    parser.add_argument("--kill-after", type=float, default=2.0,
                        help="wall s after the plant's first command when it is SIGKILLed")
    parser.add_argument("--keep", type=Path, default=None, help="keep the runs in this directory")
    args = parser.parse_args(argv)
    if args.runs < 1 or not 0 <= args.realtime_priority <= 99 or args.kill_after < 0:
        parser.error("--runs must be >= 1, --realtime-priority in 0..99, --kill-after >= 0")
    if args.runs >= 2 and args.realtime_priority > 0:
        priorities = [args.realtime_priority if i % 2 == 0 else 0 for i in range(args.runs)]
    else:
        priorities = [args.realtime_priority] * args.runs
    work = (args.keep or Path(tempfile.mkdtemp(prefix="bench_faults_"))).resolve()
    work.mkdir(parents=True, exist_ok=True)
    watchdog = default_watchdog_timeout()
    env = ros_environment()
    print(f"{os.cpu_count()} cores; runs in {work}; discovery {env['ROS_AUTOMATIC_DISCOVERY_RANGE']}, "
          f"ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}; generic_orbit realtime 1 kHz, plant SIGKILLed "
          f"{args.kill_after:g} s after its first command", flush=True)
    results = []
    try:
        for i, priority in enumerate(priorities, 1):
            out = work / f"run_{i}"
            result = fault_run(out, priority, args.kill_after, env)
            result["watchdog_timeout"] = run_watchdog_timeout(out, watchdog)
            results.append(result)
            print(f"  run {i}/{args.runs} ({label(priority)}): exit {result['exit']}, delay "
                  f"{_ms(result.get('delay'))} ms" + (f"; {result['error']}" if result.get("error") else ""),
                  flush=True)
        broken = print_table(results)
        print_summary(results, watchdog)
        print("\nthe machine's own timing floor, measured now (bench/jitter.py, 5 s each):")
        for priority in sorted(set(priorities), reverse=True):
            print("  " + jitter.format_figures(jitter.measure(5.0, 0.001, priority)), flush=True)
    except KeyboardInterrupt:
        print("interrupted: every process of the run stopped", file=sys.stderr)
        return 130
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    return 1 if broken else 0


if __name__ == "__main__":
    sys.exit(main())
