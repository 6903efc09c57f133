"""What the live view (recorder --foxglove) costs the recorder and the realtime loop.

    python bench/live_view.py [--repeats 5] [--duration 10] [--messages 20000]
                              [--realtime-priority 0] [--skip-recorder] [--skip-realtime]

Measured in one run:
  - the recorder's write: Ros2McapWriter.write alone (the reference) beside ServedBag.write
    (the bag, then the live view) with no client, with a client subscribed that reads everything,
    and with a client subscribed that stopped reading (its queue overflows, the SDK drops its
    oldest messages): time per write of a joint_states-sized CDR message [us], median over
    `repeats` blocks of `messages` writes, the variants interleaved;
  - the realtime loop: `bringup --mode realtime` on generic_orbit for `duration` s of plant time,
    runs interleaved without the live view and with `--foxglove 0` and a client (the tests'
    independent one, test/foxglove_client.py) subscribed to every topic of the run from before
    the first sample: the plant's late share and command latency of each run, and the medians
    side by side; the spread (max - min) of the runs without the live view is the bench's noise.

Every process runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and ROS_DOMAIN_ID from the
environment (default: one of 230..232 picked from the pid).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "test"))

from foxglove_client import FoxgloveClient  # noqa: E402

from afsmc_common.status import last_event  # noqa: E402

TOPICS = ["/pendulum/joint_states", "/pendulum/command", "/pendulum/controller_state", "/clock",
          "/pendulum/reference"]


class ClientProcess:
    """The tests' Foxglove client in a process of its own (as a Foxglove app would be), subscribed
    to `topics` at the recorder's live view: at `url`, or at the one the recorder's `log` names."""

    def __init__(self, topics: list[str], *, url: str | None = None, log: Path | None = None,
                 read: bool = True) -> None:
        command = [sys.executable, str(Path(__file__).resolve()), "--role", "client",
                   "--topics", *topics, *(["--url", url] if url else ["--log", str(log)])]
        if not read:
            command.append("--stop-reading")
        self.process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                        text=True, start_new_session=True)

    def wait_subscribed(self, timeout: float = 60.0) -> None:
        line = _read_line(self.process, timeout)
        if line != "subscribed":
            self.process.kill()
            raise RuntimeError(f"the client did not subscribe: {line!r}")

    def stop(self) -> dict[str, int]:
        """Stop it; return how many messages of each topic it received."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
        try:
            out, _ = self.process.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            self.process.kill()
            out, _ = self.process.communicate()
        lines = [line for line in out.splitlines() if line.startswith("{")]
        return json.loads(lines[-1]) if lines else {}


def _read_line(process: subprocess.Popen, timeout: float) -> str:
    result: list[str] = []
    reader = threading.Thread(target=lambda: result.append(process.stdout.readline().strip()),
                              daemon=True)
    reader.start()
    reader.join(timeout)
    return result[0] if result else ""


def client_role(url: str | None, log: Path | None, topics: list[str], read: bool) -> int:
    """Subscribe (once the URL is known), print `subscribed`, count messages until SIGINT /
    SIGTERM, then print the counts as JSON."""
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    while url is None and not stop.is_set():
        event = last_event(log, "serving") if log is not None else None
        url = event["url"] if event is not None else None
        time.sleep(0.05)
    if url is None:
        return 1
    client = FoxgloveClient(url, topics, read=read).start()
    try:
        client.wait_subscribed(120.0)
    except AssertionError as error:
        print(f"error: {error}", flush=True)
        return 1
    print("subscribed", flush=True)
    while not stop.is_set():
        stop.wait(0.1)
    client.stop()
    print(json.dumps({topic: len(messages) for topic, messages in client.received.messages.items()}),
          flush=True)
    return 0


def _joint_state_cdr(k: int) -> bytes:
    from afsmc_common.codec import JointStateLayout
    return JointStateLayout(["pendulum"], positions=1, velocities=1).encode(k * 1_000_000, (0.1,), (0.2,))


VARIANTS = ("bag alone", "bag + live view, no client", "bag + live view, client reading",
            "bag + live view, client not reading")


def write_cost(messages: int, repeats: int) -> dict[str, list[float]]:
    """Time per write [s] of each variant, `repeats` blocks of `messages` writes, interleaved;
    the client in a process of its own."""
    from pendulum_bag.live_view import LiveView, ServedBag
    from pendulum_bag.mcap_writer import Ros2McapWriter

    topic = TOPICS[0]
    data = [_joint_state_cdr(k) for k in range(messages)]
    costs: dict[str, list[float]] = {variant: [] for variant in VARIANTS}
    with tempfile.TemporaryDirectory(prefix="bench_live_view_") as tmp:
        for repeat in range(repeats):
            for variant in VARIANTS:
                bag = Ros2McapWriter(Path(tmp) / f"{repeat}_{VARIANTS.index(variant)}.mcap")
                live = client = None
                if variant != "bag alone":
                    live = LiveView(0)
                    bag = ServedBag(bag, live)
                bag.add_topic(topic, "sensor_msgs/msg/JointState")
                if variant.endswith("reading"):
                    client = ClientProcess([topic], url=live.url, read=variant.endswith("client reading"))
                    client.wait_subscribed()
                    _wait_for_sink(live, topic)
                start = time.perf_counter()
                for k, message in enumerate(data):
                    bag.write(topic, message, k, k)
                costs[variant].append((time.perf_counter() - start) / messages)
                if client is not None:
                    time.sleep(0.5)  # what is queued reaches the client
                    received = client.stop().get(topic, 0)
                    if variant.endswith("client reading") and received == 0:
                        print(f"  warning: the reading client received nothing ({variant})")
                bag.close()
    return costs


def _wait_for_sink(live, topic: str, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not live.has_clients(topic) and time.monotonic() < deadline:
        time.sleep(0.01)


def realtime_runs(repeats: int, duration: float, priority: int, work: Path) -> dict[str, list[dict]]:
    """Realtime bringup runs, interleaved: without and with the live view (+ a client)."""
    from pendulum_experiment.bringup import BringupError, RunOptions, run_graph
    from pendulum_experiment.scenario import load_scenario

    scenario = load_scenario("generic_orbit")
    runs: dict[str, list[dict]] = {"without live view": [], "with live view + client": []}
    for repeat in range(repeats):
        for variant in runs:
            out = work / f"{repeat}_{'live' if 'with ' in variant else 'plain'}"
            live = variant.startswith("with ")
            options = RunOptions(mode="realtime", realtime_priority=priority,
                                 recorder_args=("--foxglove", "0") if live else ())
            watcher = ClientProcess(TOPICS, log=out / "status" / "recorder.jsonl") if live else None
            try:
                record = run_graph(scenario, duration, out, options, progress=False, write=False)
            except BringupError as error:
                print(f"  run {repeat + 1} {variant}: failed: {error}", flush=True)
                continue
            finally:
                received = watcher.stop() if watcher is not None else {}
            plant = (record.latency or {}).get("plant") or {}
            figures = {"late_share": plant.get("late_share", math.nan),
                       "median": plant.get("median", math.nan), "p99": plant.get("p99", math.nan),
                       "received": received}
            runs[variant].append(figures)
            seen = (", client received " + ", ".join(f"{t} {n}" for t, n in sorted(received.items()))
                    if live else "")
            print(f"  run {repeat + 1}/{repeats} {variant:24s}: late {100 * figures['late_share']:.3f} %, "
                  f"latency median {figures['median'] * 1e3:.3f} ms, p99 {figures['p99'] * 1e3:.3f} ms{seen}",
                  flush=True)
    return runs


def median(values: list[float]) -> float:
    good = [v for v in values if not math.isnan(v)]
    return statistics.median(good) if good else math.nan


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--role", choices=("bench", "client"), default="bench", help=argparse.SUPPRESS)
    parser.add_argument("--url", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--log", type=Path, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--topics", nargs="+", default=TOPICS, help=argparse.SUPPRESS)
    parser.add_argument("--stop-reading", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--repeats", type=int, default=5, help="runs of each variant, interleaved")
    parser.add_argument("--duration", type=float, default=10.0, help="plant time of each realtime run [s]")
    parser.add_argument("--messages", type=int, default=20000, help="writes per block of the write bench")
    parser.add_argument("--realtime-priority", type=int, default=0,
                        help="SCHED_FIFO priority of plant and controller (0: normal scheduling)")
    parser.add_argument("--skip-recorder", action="store_true", help="leave out the write bench")
    parser.add_argument("--skip-realtime", action="store_true", help="leave out the realtime runs")
    args = parser.parse_args(argv)
    if args.role == "client":
        return client_role(args.url, args.log, args.topics, read=not args.stop_reading)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_DOMAIN_ID", str(230 + os.getpid() % 3))
    print(f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']}, discovery "
          f"{os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE']}, {os.cpu_count()} cores")
    if not args.skip_recorder:
        costs = write_cost(args.messages, args.repeats)
        print(f"recorder write of one joint_states message ({args.messages} per block, "
              f"{args.repeats} blocks):")
        for variant, values in costs.items():
            print(f"  {variant:38s} median {median(values) * 1e6:7.2f} us   runs "
                  f"[{', '.join(f'{v * 1e6:.2f}' for v in values)}]")
    if not args.skip_realtime:
        with tempfile.TemporaryDirectory(prefix="bench_live_view_") as tmp:
            print(f"realtime bringup, generic_orbit, {args.duration:g} s, 1 kHz, "
                  f"{args.repeats} runs of each, interleaved:", flush=True)
            runs = realtime_runs(args.repeats, args.duration, args.realtime_priority, Path(tmp))
        print("late share, medians:")
        plain = [r["late_share"] for r in runs["without live view"]]
        for variant, values in runs.items():
            shares = [r["late_share"] for r in values]
            latency = median([r["median"] for r in values])
            print(f"  {variant:24s} {100 * median(shares):.3f} %   (runs "
                  f"{', '.join(f'{100 * v:.3f}' for v in shares)}; latency median {latency * 1e3:.3f} ms)")
        live = [r["late_share"] for r in runs["with live view + client"]]
        if plain and live:
            noise = max(plain) - min(plain)
            difference = median(live) - median(plain)
            verdict = "within" if abs(difference) <= noise else "OUTSIDE"
            print(f"difference of the medians {100 * difference:+.3f} points; spread of the runs without "
                  f"the live view {100 * noise:.3f} points: {verdict} the bench's noise")
    return 0


if __name__ == "__main__":
    sys.exit(main())
