"""Recording a 1 kHz run on the ROS 2 graph: losses, a SIGKILLed recorder, CPU, size and replay.

    python bench/recording.py [--duration 10] [--kill-after 5] [--realtime-priority 50]
                              [--skip-normal] [--keep DIR]

Measured on the real graph (bringup's plant, controller and reference nodes, each its own
process, and the `recorder` executable), every process with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
and a ROS_DOMAIN_ID of its own part (230, 231, 232):

1. a realtime bringup of generic_orbit at 1 kHz for `--duration` s with everything recorded
   (bringup starts `recorder --contract`, DIR/run.mcap), with SCHED_FIFO `--realtime-priority`
   for plant and controller (domain 230) and with normal scheduling (domain 232); the bag read
   with rosbags (typestore ROS2_JAZZY): messages per topic, every message decoded, against what
   the nodes say they published in their exit log lines (plant: joint_states and /clock;
   controller: command and controller_state; reference: windows), table topic | published |
   recorded | lost. The plant's count of commands received is shown beside them;
2. `recorder --out X.mcap --contract` started alone, then a realtime bringup --no-bag (domain 231);
   the recorder SIGKILLed `--kill-after` s of wall time after the loop's first step (a probe
   subscriber in this process sees the first sample after t0); X.mcap
   read with the mcap StreamReader (span of log time read, what the kill cost), then
   `recover X.mcap FIXED.mcap` and FIXED read with rosbags;
3. the recorder's CPU seconds per second of the 1 kHz loop (utime + stime from /proc/<pid>/stat,
   sampled every 50 ms, between the log times of the bag's first and last samples of the loop),
   and the bag's size per minute of run;
4. `replay DIR/run.mcap` on the realtime bags: do the replayed commands reproduce the recorded
   ones to 1e-9 m?

The machine may be shared: the figures are noisy; repeat a run to see by how much.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from afsmc_common.processes import stop_group  # noqa: E402
from afsmc_common.status import ENVIRONMENT, find_events, last_event  # noqa: E402
from pendulum_experiment.installed import child_environment, find_executable  # noqa: E402
from pendulum_experiment.run_rows import format_latency  # noqa: E402

NAMESPACE = "/pendulum"
DOMAIN_REALTIME, DOMAIN_KILL, DOMAIN_NORMAL = 230, 231, 232
TOPICS = ("/pendulum/joint_states", "/clock", "/pendulum/command", "/pendulum/controller_state",
          "/pendulum/reference")
CLOCK_TICKS = os.sysconf("SC_CLK_TCK")



def ros_environment(domain: int) -> dict[str, str]:
    env = child_environment()
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(domain)
    return env


def fifo_applied(status_dir: Path, nodes: tuple[str, ...] = ("pendulum_sim", "afsmc_controller")) -> bool:
    """True when every one of `nodes` said (its `scheduling` status event) it runs under SCHED_FIFO."""
    events = [last_event(status_dir / f"{n}.jsonl", "scheduling") for n in nodes]
    return all(e is not None and e.get("fifo") for e in events)


# --- CPU of a process ----------------------------------------------------------------------------

def cpu_seconds(pid: int) -> float | None:
    """utime + stime of `pid` [s], None once it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text.rpartition(")")[2].split()
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS


class CpuWatch(threading.Thread):
    """Samples (wall time ns, CPU s) of one process every `period` s until it exits."""

    def __init__(self, pid: int, period: float = 0.05) -> None:
        super().__init__(daemon=True)
        self.pid, self.period = pid, period
        self.samples: list[tuple[int, float]] = []

    def run(self) -> None:
        while True:
            cpu = cpu_seconds(self.pid)
            if cpu is None:
                return
            self.samples.append((time.time_ns(), cpu))
            time.sleep(self.period)

    def at(self, wall_ns: int) -> float:
        """CPU seconds at `wall_ns`, interpolated between samples."""
        samples = self.samples
        if not samples:
            return float("nan")
        if wall_ns <= samples[0][0]:
            return samples[0][1]
        for (t0, c0), (t1, c1) in zip(samples, samples[1:]):
            if t0 <= wall_ns <= t1:
                return c0 + (c1 - c0) * (wall_ns - t0) / max(t1 - t0, 1)
        return samples[-1][1]


# --- reading bags --------------------------------------------------------------------------------

def read_with_rosbags(path: Path) -> dict:
    """Messages per topic, decode failures, and per JointState topic the distinct stamps and the
    log times [ns] of the first sample after t0 and of the last message."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    counts: dict[str, int] = {}
    failed: dict[str, int] = {}
    stamps: dict[str, set[int]] = {}
    first_after_t0: dict[str, int] = {}
    last: dict[str, int] = {}
    at_t0: dict[str, int] = {}
    windows: list[float] = []  # start time [s] of each recorded reference window
    longest_gap = 0  # longest time between two joint_states receptions [ns]
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        for connection in reader.connections:
            counts.setdefault(connection.topic, 0)
            failed.setdefault(connection.topic, 0)
        for connection, log_time, raw in reader.messages():
            topic = connection.topic
            counts[topic] += 1
            if topic == TOPICS[0] and topic in last:
                longest_gap = max(longest_gap, log_time - last[topic])
            last[topic] = max(last.get(topic, 0), log_time)
            try:
                message = reader.deserialize(raw, connection.msgtype)
            except Exception:  # noqa: BLE001 - counted: every message must decode
                failed[topic] += 1
                continue
            if connection.msgtype == "trajectory_msgs/msg/JointTrajectory":
                windows.append(message.header.stamp.sec + message.header.stamp.nanosec * 1e-9)
            if connection.msgtype in ("sensor_msgs/msg/JointState", "rosgraph_msgs/msg/Clock"):
                header = message.clock if topic == "/clock" else message.header.stamp
                at_t0[topic] = at_t0.get(topic, 0) + (header.sec == 0 and header.nanosec == 0)
                stamp = header.sec * 1_000_000_000 + header.nanosec
                stamps.setdefault(topic, set()).add(stamp)
                if stamp > 0 and topic not in first_after_t0:
                    first_after_t0[topic] = log_time
    return {"counts": counts, "failed": failed, "stamps": {t: len(s) for t, s in stamps.items()},
            "first_after_t0": first_after_t0, "last": last, "at_t0": at_t0, "windows": windows,
            "longest_gap": longest_gap * 1e-9}


def stream_read(path: Path) -> dict:
    """Read a possibly truncated MCAP file with the mcap StreamReader up to where it breaks."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    channels: dict[int, str] = {}
    counts: dict[str, int] = {}
    first = last = None
    stopped = None
    with path.open("rb") as stream:
        try:
            for record in StreamReader(stream).records:
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Message):
                    topic = channels.get(record.channel_id, f"channel {record.channel_id}")
                    counts[topic] = counts.get(topic, 0) + 1
                    first = record.log_time if first is None else min(first, record.log_time)
                    last = record.log_time if last is None else max(last, record.log_time)
        except Exception as error:  # noqa: BLE001 - a cut-off file ends in a broken record
            stopped = f"{type(error).__name__}: {error}"
    return {"counts": counts, "first": first, "last": last, "stopped": stopped}


# --- the runs ------------------------------------------------------------------------------------

def published_by_nodes(status_dir: Path) -> dict:
    """What the nodes' `exit` status events say they published, by topic."""
    def counters(name: str) -> dict:
        return last_event(status_dir / f"{name}.jsonl", "exit") or {}

    plant, controller = counters("pendulum_sim"), counters("afsmc_controller")
    reference = counters("orbit_reference")
    wanted = {"/pendulum/joint_states": plant.get("published_joint_states"),
              "/clock": plant.get("published_clock"),
              "commands received by the plant": plant.get("commands_received"),
              "/pendulum/command": controller.get("commands"),
              "/pendulum/controller_state": controller.get("controller_states"),
              "/pendulum/reference": reference.get("windows_published")}
    return {key: int(value) for key, value in wanted.items() if value is not None}


def realtime_run(duration: float, out: Path, domain: int, priority: int) -> dict:
    """One realtime bringup with its recorder; CPU of the recorder sampled along."""
    env = ros_environment(domain)
    command = [sys.executable, "-m", "pendulum_experiment.bringup", "--scenario", "generic_orbit",
               "--mode", "realtime", "--duration", f"{duration:g}", "--out", str(out)]
    if priority > 0:
        command += ["--realtime-priority", str(priority)]
    shutil.rmtree(out, ignore_errors=True)
    started = time.monotonic()
    process = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               text=True, start_new_session=True)
    watch = None
    try:
        while watch is None and process.poll() is None:  # bringup names the recorder's pid
            try:
                pid = json.loads((out / "nodes.json").read_text())["recorder"]["pid"]
            except (OSError, ValueError, KeyError, TypeError):
                pid = None
            if pid:
                watch = CpuWatch(pid)
                watch.start()
            else:
                time.sleep(0.02)
        output, _ = process.communicate(timeout=duration * 3 + 180)
    finally:
        stop_group(process, 10.0)
    if watch is not None:
        watch.join(5)
    result = {"exit": process.returncode, "wall": time.monotonic() - started, "output": output,
              "out": out, "priority": priority}
    if process.returncode != 0:
        return result
    status_dir = out / "status"
    result["fifo"] = fifo_applied(status_dir) if priority > 0 else False
    result["published"] = published_by_nodes(status_dir)
    bag = out / "run.mcap"
    result["bag"] = read_with_rosbags(bag)
    result["size"] = bag.stat().st_size
    wrote = last_event(status_dir / "recorder.jsonl", "wrote")
    result["recorder_line"] = ("recorder: no 'wrote' event" if wrote is None else
                               f"recorder wrote {wrote['path']}: " + ", ".join(
                                   f"{topic} {count}" for topic, count in sorted(wrote["messages"].items()))
                               + f"; {wrote['dropped']} dropped")
    result["graph"] = json.loads((out / "graph.json").read_text())
    latency = out / "latency.json"
    result["latency"] = json.loads(latency.read_text()) if latency.is_file() else None
    start_ns = result["bag"]["first_after_t0"].get("/pendulum/joint_states")
    end_ns = result["bag"]["last"].get("/pendulum/joint_states")
    if watch is not None and watch.samples and start_ns and end_ns and end_ns > start_ns:
        span = (end_ns - start_ns) * 1e-9
        result["loop_wall"] = span
        result["cpu_per_second"] = (watch.at(end_ns) - watch.at(start_ns)) / span
        life = (watch.samples[-1][0] - watch.samples[0][0]) * 1e-9
        result["cpu_total"] = watch.samples[-1][1]
        result["life"] = life
    from pendulum_experiment.replay import replay
    replayed = replay(bag)
    result["replay"] = {"compared": int(replayed.recorded.size), "max": replayed.max_difference,
                        "unanswered": replayed.unanswered,
                        "from_controller_state": replayed.reference_from_controller_state}
    if replayed.recorded.size:
        import numpy as np
        difference = np.abs(replayed.replayed - replayed.recorded)
        bad = np.nonzero(difference > 1e-9)[0]
        result["replay"]["over_tolerance"] = int(bad.size)
        if bad.size:
            result["replay"]["first_over_t"] = float(replayed.stamps_ns[bad[0]] * 1e-9)
    return result


class LoopProbe:
    """A subscriber (in this process, on `domain`) to joint_states that notes the wall time
    [ns] of the first sample after t0: the loop's start."""

    def __init__(self, domain: int) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import JointState

        from afsmc_common.runtime import STREAM_QOS

        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("bench_recording_probe", context=self.context)
        self.started_ns: int | None = None
        self.node.create_subscription(JointState, f"{NAMESPACE}/joint_states", self._on_state,
                                      STREAM_QOS, raw=True)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def _on_state(self, data: bytes) -> None:
        # CDR: 4 bytes of encapsulation, then header.stamp sec, nanosec
        if self.started_ns is None and any(data[4:12]):
            self.started_ns = time.time_ns()

    def wait(self, timeout: float, alive) -> int | None:
        deadline = time.monotonic() + timeout
        while self.started_ns is None and time.monotonic() < deadline and alive():
            self.executor.spin_once(timeout_sec=0.005)
        return self.started_ns

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


def kill_run(duration: float, kill_after: float, work: Path, domain: int) -> dict:
    """A recorder started alone, SIGKILLed `kill_after` s into a realtime run; then recover."""
    from pendulum_bag.recorder import subscribed_up_front  # rclpy, imported where it is used

    env = ros_environment(domain)
    broken, fixed = work / "killed.mcap", work / "fixed.mcap"
    for path in (broken, fixed):
        path.unlink(missing_ok=True)
    recorder_log, recorder_status = work / "killed_recorder.log", work / "killed_recorder.jsonl"
    recorder_status.unlink(missing_ok=True)
    with recorder_log.open("wb") as log:
        recorder = subprocess.Popen([str(find_executable("recorder")), "--out", str(broken),
                                     "--namespace", NAMESPACE, "--contract"],
                                    env={**env, ENVIRONMENT: str(recorder_status)},
                                    stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    bringup = None
    result: dict = {}
    try:
        deadline = time.monotonic() + 60
        up_front = set(subscribed_up_front(NAMESPACE))  # joint_states, command once the loop is there
        while not up_front <= {e["topic"] for e in find_events(recorder_status, "subscribed")}:
            if time.monotonic() > deadline or recorder.poll() is not None:
                raise RuntimeError(f"the recorder did not subscribe: {recorder_log.read_text()[-500:]}")
            time.sleep(0.05)
        shutil.rmtree(work / "run", ignore_errors=True)
        probe = LoopProbe(domain)
        bringup_log = (work / "killed_bringup.log").open("wb")
        bringup = subprocess.Popen(
            [sys.executable, "-m", "pendulum_experiment.bringup", "--scenario", "generic_orbit", "--mode",
             "realtime", "--duration", f"{duration:g}", "--out", str(work / "run"), "--no-bag"],
            env=env, stdout=subprocess.DEVNULL, stderr=bringup_log, start_new_session=True)
        try:
            loop_ns = probe.wait(120.0, lambda: bringup.poll() is None)
        finally:
            probe.close()
        if loop_ns is None:
            raise RuntimeError("the loop did not start")
        time.sleep(max(0.0, kill_after - (time.time_ns() - loop_ns) * 1e-9))
        os.kill(recorder.pid, signal.SIGKILL)
        kill_ns = time.time_ns()
        recorder.wait(10)
        bringup.wait(duration * 3 + 120)
        bringup_log.close()
        result.update(probe_ns=loop_ns, kill_ns=kill_ns, bringup_exit=bringup.returncode)
    finally:
        stop_group(recorder, 10.0)
        if bringup is not None:
            stop_group(bringup, 10.0)
    result["stream"] = stream_read(broken)
    result["size"] = broken.stat().st_size
    recovered = subprocess.run([str(find_executable("recover")), str(broken), str(fixed)], env=env,
                               capture_output=True, text=True, timeout=120)
    result["recover_exit"] = recovered.returncode
    result["recover_output"] = (recovered.stdout + recovered.stderr).strip()
    result["fixed"] = read_with_rosbags(fixed) if recovered.returncode == 0 else None
    # the loop's first sample after t0 as bringup's own recording saw it is not kept (--no-bag):
    # the killed bag's own first sample after t0 marks the loop's start
    first = None
    try:
        from mcap.records import Channel, Message
        from mcap.stream_reader import StreamReader

        with broken.open("rb") as stream:
            channels: dict[int, str] = {}
            for record in StreamReader(stream).records:
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Message) and channels.get(record.channel_id) == TOPICS[0]:
                    # CDR: 4 bytes of encapsulation, then header.stamp sec, nanosec
                    sec = int.from_bytes(record.data[4:8], "little")
                    nanosec = int.from_bytes(record.data[8:12], "little")
                    if sec or nanosec:
                        first = record.log_time
                        break
    except Exception:  # noqa: BLE001 - the broken tail
        pass
    result["loop_start_ns"] = first
    return result


# --- printing ------------------------------------------------------------------------------------

def realtime_with_retry(duration: float, out: Path, domain: int, priority: int) -> dict | None:
    """A realtime run; a failed bringup (e.g. the graph not up in time) is said and run again once."""
    for attempt in (1, 2):
        result = realtime_run(duration, out, domain, priority)
        if result["exit"] == 0:
            result["attempts"] = attempt
            return result
        lines = [ln for ln in result["output"].splitlines() if ln.strip()]
        print(f"\n   realtime run (priority {priority}) failed, exit {result['exit']}, attempt {attempt}: "
              f"{lines[-1] if lines else ''}", flush=True)
    return None


def print_realtime(result: dict, duration: float) -> None:
    label = (f"SCHED_FIFO {result['priority']}" + ("" if result["fifo"] else " (NOT applied)")
             if result["priority"] > 0 else "normal scheduling")
    print(f"\n== 1. realtime bringup, generic_orbit, 1 kHz, {label}: exit {result['exit']}, "
          f"{result['wall']:.1f} s wall (attempt {result['attempts']})", flush=True)
    graph = result["graph"]
    print(f"   graph {graph['mode']}, {graph['steps_per_second']:.0f} steps/s, up after "
          f"{graph['graph_up']:.1f} s")
    if result["latency"] is not None:
        print("\n".join("   " + line.strip() for line in format_latency(result["latency"]).splitlines()))
    bag, published = result["bag"], result["published"]
    print(f"   {'topic':28s} | {'published':>9s} | {'recorded':>8s} | {'lost':>5s} | "
          f"{'undecodable':>11s} | {'at t0':>5s} | distinct stamps | samples missing")
    samples = round(duration / 1e-3) + 1
    for topic in TOPICS:
        sent = published.get(topic)
        got = bag["counts"].get(topic, 0)
        lost = "?" if sent is None else str(sent - got)
        print(f"   {topic:28s} | {sent if sent is not None else '?':>9} | {got:>8d} | {lost:>5s} | "
              f"{bag['failed'].get(topic, 0):>11d} | {bag['at_t0'].get(topic, ''):>5} | "
              f"{bag['stamps'].get(topic, ''):>15} | "
              f"{samples - bag['stamps'][topic] if topic in bag['stamps'] else '':>15}")
    extra = sorted(set(bag["counts"]) - set(TOPICS))
    for topic in extra:
        print(f"   {topic:28s} | {'?':>9s} | {bag['counts'][topic]:>8d} |")
    if bag["windows"]:
        print(f"   reference windows in the bag start at t = {min(bag['windows']):g} .. "
              f"{max(bag['windows']):g} s ({len(bag['windows'])} windows)")
    print(f"   longest time between two joint_states receptions: {bag['longest_gap'] * 1e3:.1f} ms")
    received = published.get("commands received by the plant")
    if received is not None:
        print(f"   commands received by the plant: {received} (of {published.get('/pendulum/command', '?')} "
              "sent)")
    print(f"   {result['recorder_line']}")


def print_cpu_size(results: list[dict], duration: float) -> None:
    print("\n== 3. recorder CPU and bag size (1 kHz, generic_orbit)")
    print(f"   {'run':8s} | {'CPU s / s of loop':>17s} | {'loop wall s':>11s} | {'CPU s, whole life':>17s} | "
          f"{'bag MB':>7s} | {'MB / min of run':>15s}")
    for r in results:
        label = f"FIFO {r['priority']}" if r["priority"] > 0 else "normal"
        size_mb = r["size"] / 1e6
        print(f"   {label:8s} | {r.get('cpu_per_second', float('nan')):17.3f} | "
              f"{r.get('loop_wall', float('nan')):11.1f} | {r.get('cpu_total', float('nan')):11.2f} "
              f"in {r.get('life', float('nan')):4.0f} s | {size_mb:7.2f} | {size_mb / (duration / 60):15.2f}")


def print_kill(result: dict, kill_after: float) -> None:
    stream = result["stream"]
    print(f"\n== 2. recorder SIGKILLed {kill_after:g} s after the loop started (realtime, 1 kHz)")
    start = result.get("loop_start_ns")
    kill = result["kill_ns"]
    print(f"   loop started (a probe's first sample after t0) -> SIGKILL: "
          f"{(kill - result['probe_ns']) * 1e-9:.3f} s")
    if start:
        print(f"   loop started (the bag's first sample after t0)  -> SIGKILL: {(kill - start) * 1e-9:.3f} s")
    print(f"   file {result['size'] / 1e6:.2f} MB; bringup exit {result['bringup_exit']}")
    if stream["first"] is not None:
        span = (stream["last"] - stream["first"]) * 1e-9
        print(f"   StreamReader: {sum(stream['counts'].values())} messages, log time span "
              f"{span:.3f} s (target >= 4 s); last message read {(kill - stream['last']) * 1e-9:.3f} s "
              "before the kill")
        if start:
            print(f"   span of the loop read: {(stream['last'] - start) * 1e-9:.3f} s")
    else:
        print("   StreamReader: no message read")
    print(f"   stopped at: {stream['stopped']}")
    print("   " + ", ".join(f"{t} {n}" for t, n in sorted(stream["counts"].items())))
    print(f"   recover: exit {result['recover_exit']}: {result['recover_output']}")
    if result["fixed"] is not None:
        fixed = result["fixed"]
        print("   FIXED read with rosbags: " + ", ".join(
            f"{t} {n} ({fixed['failed'][t]} undecodable)" for t, n in sorted(fixed["counts"].items())))


def print_replay(results: list[dict]) -> None:
    print("\n== 4. replay of the realtime bags (fresh controller, the bag's parameters)")
    for r in results:
        rp = r["replay"]
        label = f"FIFO {r['priority']}" if r["priority"] > 0 else "normal"
        verdict = "reproduced" if rp["compared"] and rp["max"] <= 1e-9 else "NOT reproduced"
        print(f"   {label:8s}: {rp['compared']} commands compared, max |replayed - recorded| = "
              f"{rp['max']:.3g} m, {rp.get('over_tolerance', 0)} over 1e-9 m"
              + (f" (first at t = {rp['first_over_t']:g} s)" if rp.get("first_over_t") is not None else "")
              + f", {rp['unanswered']} unanswered, {rp['from_controller_state']} references from "
              f"controller_state: {verdict}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=10.0, help="plant time of the runs [s]")
    parser.add_argument("--kill-after", type=float, default=5.0,
                        help="wall s after the loop's first step when the recorder is SIGKILLed")
    parser.add_argument("--kill-duration", type=float, default=None,
                        help="plant time of the SIGKILL run [s] (default: kill-after + 5)")
    parser.add_argument("--realtime-priority", type=int, default=50,
                        help="SCHED_FIFO priority of plant and controller in part 1 (0: normal only)")
    parser.add_argument("--skip-normal", action="store_true",
                        help="leave out the realtime run with normal scheduling")
    parser.add_argument("--keep", type=Path, default=None, help="keep the runs in this directory")
    args = parser.parse_args(argv)
    work = args.keep or Path(tempfile.mkdtemp(prefix="bench_recording_"))
    work.mkdir(parents=True, exist_ok=True)
    print(f"{os.cpu_count()} cores; runs in {work}; discovery LOCALHOST, domains "
          f"{DOMAIN_REALTIME} (FIFO), {DOMAIN_KILL} (SIGKILL), {DOMAIN_NORMAL} (normal)", flush=True)
    try:
        results = []
        if args.realtime_priority > 0:
            result = realtime_with_retry(args.duration, work / "realtime_fifo", DOMAIN_REALTIME,
                                         args.realtime_priority)
            if result is not None:
                results.append(result)
                print_realtime(result, args.duration)
        if not args.skip_normal or args.realtime_priority <= 0:
            result = realtime_with_retry(args.duration, work / "realtime_normal", DOMAIN_NORMAL, 0)
            if result is not None:
                results.append(result)
                print_realtime(result, args.duration)
        try:
            kill = kill_run(args.kill_duration or args.kill_after + 5.0, args.kill_after, work, DOMAIN_KILL)
            print_kill(kill, args.kill_after)
        except (RuntimeError, OSError, subprocess.TimeoutExpired) as error:
            print(f"\n== 2. the SIGKILL run failed: {error}")
        print_cpu_size(results, args.duration)
        print_replay(results)
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
