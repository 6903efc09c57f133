"""The machine's own timing floor: how late a do-nothing periodic loop wakes up.

    python bench/jitter.py [--duration 10] [--period 0.001] [--realtime-priority 50]

A loop that sleeps until each period boundary t_k = t_0 + k T (absolute deadlines, as a rig's
driver timer) and records how late it woke up, in a process of its own under SCHED_FIFO
`--realtime-priority` (0: normal scheduling). No ROS, no Python work beyond the clock reads:
what it shows is what the kernel and the host give any 1 kHz loop on this machine. A control
loop that needs a share `budget` of its period is late in at least the share of periods whose
wake-up came later than (1 - budget) T, so bench/graph.py and bench/faults.py print this floor
beside their own figures, measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

#: wake-up lateness thresholds [s] reported as shares of periods
THRESHOLDS = (0.0002, 0.0005, 0.001, 0.005)


def run_loop(duration: float, period: float, priority: int) -> dict:
    """Run the sleeping loop here for `duration` s; return its lateness figures [s]."""
    scheduled = False
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            scheduled = True
        except (OSError, AttributeError):
            pass
    count = max(1, round(duration / period))
    late = [0.0] * count
    deadline = time.monotonic()
    for k in range(count):
        deadline += period
        delay = deadline - time.monotonic()
        if delay > 0.0:
            time.sleep(delay)
        late[k] = time.monotonic() - deadline
    late.sort()
    return {"periods": count, "period": period, "sched_fifo": scheduled, "priority": priority,
            "median": late[count // 2], "p99": late[int(0.99 * count)], "p999": late[int(0.999 * count)],
            "max": late[-1],
            "late_share": {f"{threshold:g}": sum(x > threshold for x in late) / count
                           for threshold in THRESHOLDS}}


def measure(duration: float, period: float = 0.001, priority: int = 0) -> dict:
    """Run the loop in a child process (its scheduling class stays its own); return its figures."""
    output = subprocess.run([sys.executable, __file__, "--json", "--duration", str(duration),
                             "--period", str(period), "--realtime-priority", str(priority)],
                            check=True, capture_output=True, text=True, timeout=duration + 60.0)
    return json.loads(output.stdout)


def format_figures(figures: dict) -> str:
    """One line: the loop's wake-up lateness and the shares of periods past each threshold."""
    shares = ", ".join(f"> {float(t) * 1e3:g} ms {share * 100:.2f} %"
                       for t, share in figures["late_share"].items())
    scheduling = f"SCHED_FIFO {figures['priority']}" if figures["sched_fifo"] else "normal scheduling"
    return (f"do-nothing {1 / figures['period']:.0f} Hz loop ({scheduling}), {figures['periods']} periods: "
            f"wake-up late by median {figures['median'] * 1e3:.3f} ms, p99 {figures['p99'] * 1e3:.3f} ms, "
            f"p99.9 {figures['p999'] * 1e3:.3f} ms, max {figures['max'] * 1e3:.3f} ms; {shares}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0, help="wall time of the loop [s]")
    parser.add_argument("--period", type=float, default=0.001, help="loop period [s]")
    parser.add_argument("--realtime-priority", type=int, default=50,
                        help="SCHED_FIFO priority of the loop (0: normal scheduling)")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args(argv)
    if not (args.duration > 0 and args.period > 0 and 0 <= args.realtime_priority <= 99):
        parser.error("--duration and --period must be > 0, --realtime-priority in 0..99")
    figures = run_loop(args.duration, args.period, args.realtime_priority)
    print(json.dumps(figures) if args.json else format_figures(figures))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
