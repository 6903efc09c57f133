"""Realtime loop across a link beside loopback: command latency and late share (needs root).

    sudo .venv/bin/python bench/two_hosts.py [--repeats 3] [--duration 10] [--realtime-priority 0]

scripts/two_hosts.py's plant side and controller side in realtime on generic_orbit (1 kHz) for
`duration` s of plant time, each variant once per repeat, interleaved:
  - link: the plant side in one network namespace, the controller side in another, joined by a
    veth pair (10.231.0.1 - 10.231.0.2, test/netns.py; each side with its own /dev/shm and host
    name), discovery LOCALHOST + ROS_STATIC_PEERS of the other's address: every sample and
    command crosses the pair over UDP;
  - loopback: both sides in the root namespace, discovery LOCALHOST (rmw_fastrtps then gives
    every participant a shared-memory and a UDPv4 transport, and processes of one host talk
    through shared memory), as `bringup` runs.
For each run the plant's own figures (publishing t_k -> receiving the command for t_k, in the
plant's process): median and p99 latency, share of late periods; then the medians side by side.

ROS_DOMAIN_ID from the environment (default: one of 230..232 picked from the pid); the processes
of the root namespace keep ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST; the namespaces are removed at
the end (what still runs in them killed), also when a run fails.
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
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "test"))

from netns import VethLink, netns_available  # noqa: E402

SCRIPT = ROOT / "scripts" / "two_hosts.py"
VARIANTS = ("link (veth pair, UDP)", "loopback (one host)")


def run_pair(link: VethLink | None, out: Path, env: dict[str, str], duration: float,
             priority: int) -> dict:
    """Run both sides (in the link's namespaces, or both in this one with peer 127.0.0.1);
    return the plant side's latency.json."""
    args = ("--mode", "realtime", "--duration", str(duration), "--realtime-priority", str(priority),
            "--quiet")
    processes = []
    for host, side in ((0, "plant"), (1, "controller")):
        prefix = link.exec_prefix(host) if link is not None else []
        peer = link.addresses[1 - host] if link is not None else "127.0.0.1"
        processes.append(subprocess.Popen(
            [*prefix, sys.executable, str(SCRIPT), side, "--peer", peer, "--out", str(out / side), *args],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True))
    results = []
    for process in processes:
        try:
            _, err = process.communicate(timeout=duration + 300)
        except subprocess.TimeoutExpired:
            process.kill()
            _, err = process.communicate()
        results.append((process.returncode, err.strip().splitlines()[-1:] or [""]))
    if any(code != 0 for code, _ in results):
        raise RuntimeError("; ".join(f"{side} side {code}: {last[0]}"
                                     for side, (code, last) in zip(("plant", "controller"), results)))
    return json.loads((out / "plant" / "latency.json").read_text())


def median(values: list[float]) -> float:
    good = [v for v in values if not math.isnan(v)]
    return statistics.median(good) if good else math.nan


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3, help="runs of each variant, interleaved")
    parser.add_argument("--duration", type=float, default=10.0, help="plant time of each run [s]")
    parser.add_argument("--realtime-priority", type=int, default=0,
                        help="SCHED_FIFO priority of plant and controller (0: normal scheduling)")
    args = parser.parse_args(argv)
    why = netns_available()
    if why is not None:
        print(f"two_hosts bench: {why}", file=sys.stderr)
        return 2
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.setdefault("ROS_DOMAIN_ID", str(230 + os.getpid() % 3))
    paths = [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]
    base = dict(os.environ, PYTHONPATH=os.pathsep.join(paths))
    print(f"ROS_DOMAIN_ID={base['ROS_DOMAIN_ID']}, {os.cpu_count()} cores; realtime generic_orbit, "
          f"{args.duration:g} s at 1 kHz, {args.repeats} runs of each variant, interleaved", flush=True)
    figures: dict[str, list[dict]] = {variant: [] for variant in VARIANTS}
    link = VethLink.create(tag="b")
    try:
        with tempfile.TemporaryDirectory(prefix="bench_two_hosts_") as tmp:
            for repeat in range(args.repeats):
                for variant in VARIANTS:
                    env = dict(base)
                    out = Path(tmp) / f"{repeat}_{VARIANTS.index(variant)}"
                    try:
                        latency = run_pair(link if variant.startswith("link") else None, out, env,
                                           args.duration, args.realtime_priority)
                    except RuntimeError as error:
                        print(f"  run {repeat + 1} {variant}: failed: {error}", flush=True)
                        continue
                    figures[variant].append(latency)
                    print(f"  run {repeat + 1}/{args.repeats} {variant:30s} latency median "
                          f"{latency['median'] * 1e3:.3f} ms, p99 {latency['p99'] * 1e3:.3f} ms, late "
                          f"{100 * latency['late_share']:.3f} % of {latency['periods']} periods", flush=True)
    finally:
        link.remove()
    print("medians over the runs:")
    for variant, runs in figures.items():
        if not runs:
            print(f"  {variant:30s} no run succeeded")
            continue
        shares = [r["late_share"] for r in runs]
        print(f"  {variant:30s} latency median {median([r['median'] for r in runs]) * 1e3:.3f} ms, "
              f"p99 {median([r['p99'] for r in runs]) * 1e3:.3f} ms, late share "
              f"{100 * median(shares):.3f} % (runs {', '.join(f'{100 * v:.3f}' for v in shares)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
