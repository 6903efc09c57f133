"""`simulate`: run a scenario's closed loop offline; write trajectory.csv, metrics.json and the
run's bag run.mcap (the topics, types and encoding the ROS graph records, see
pendulum_experiment.offline_bag).

Exit status: 0 done; 1 an output file could not be written (a full disk, no permission: every
file of the run is removed again, and the message names the file); 2 bad arguments or a
scenario that cannot run (the message says which), before anything is simulated.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

from pendulum_bag.mcap_writer import BagWriteError, disk_full
from pendulum_experiment.offline_bag import write_offline_run

from .closed_loop import run_metrics, simulate, write_metrics, write_trajectory
from .scenario import ScenarioError, load_scenario


def default_run_dir(scenario_name: str) -> Path:
    """Return runs/<UTC timestamp>_<scenario>/ under the current directory."""
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    return Path("runs") / f"{stamp}_{scenario_name}"


def format_summary(name: str, duration: float, metrics: dict, wall: float, out: Path) -> str:
    def show(value, unit, scale=1.0):
        return "n/a" if value is None else f"{value * scale:.4g} {unit}"

    t0, t1 = metrics["window"]
    return "\n".join([
        f"scenario {name}: {duration:g} s simulated in {wall:.2f} s wall",
        f"  steady window        [{t0:g}, {t1:g}] s",
        f"  rms tracking error   {show(metrics['rms_tracking_error'], 'rad')}",
        f"  max tracking error   {show(metrics['max_tracking_error'], 'rad')}",
        f"  rms command          {show(metrics['rms_command'], 'mm', 1e3)}",
        f"  control energy       {show(metrics['control_energy'], 'm^2 s')}",
        f"  wrote {out / 'trajectory.csv'}, {out / 'metrics.json'} and {out / 'run.mcap'}",
    ])


class OutputError(Exception):
    """An output file that could not be written (its text is the one-line reason)."""


def write_outputs(out: Path, result, metrics: dict) -> None:
    """Write trajectory.csv, metrics.json and run.mcap into `out` (made if need be). A file
    that cannot be written whole (a full disk, no permission) is removed again, as are the
    ones written before it, and OutputError says which and why: no half-written run is left."""
    written: list[Path] = []
    try:
        out.mkdir(parents=True, exist_ok=True)
        for name, write in (("trajectory.csv", lambda path: write_trajectory(path, result.data)),
                            ("metrics.json", lambda path: write_metrics(path, metrics)),
                            ("run.mcap", lambda path: write_offline_run(result, path))):
            path = out / name
            written.append(path)
            write(path)
    except (OSError, BagWriteError) as error:
        for path in written:
            path.unlink(missing_ok=True)
        reason = "disk full" if disk_full(error) else (getattr(error, "strerror", None) or str(error))
        where = written[-1] if written else out
        raise OutputError(f"cannot write {where}: {reason}; nothing of the run is kept in {out}") from None


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="simulate", description="Offline closed loop of the AFSMC-controlled chaotic pendulum.")
    parser.add_argument("--scenario", default="generic_orbit",
                        help="a shipped scenario's name (config/scenarios/NAME.yaml) or a YAML file")
    parser.add_argument("--duration", type=float, default=None,
                        help="simulated time [s] (default: the scenario's)")
    parser.add_argument("--out", type=Path, default=None,
                        help="output directory (default: runs/<UTC timestamp>_<scenario>/)")
    parser.add_argument("--quiet", action="store_true", help="print nothing but errors")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        scenario = load_scenario(args.scenario)
        if args.duration is not None:
            if not (math.isfinite(args.duration) and args.duration > 0.0):
                raise ScenarioError(f"--duration must be a finite number of seconds > 0, got {args.duration}")
            try:
                scenario.timing.check_run(args.duration)
            except ValueError as error:
                raise ScenarioError(f"--duration {args.duration:g}: {error}") from None
        out = args.out if args.out is not None else default_run_dir(scenario.name)
        if out.exists() and not out.is_dir():
            raise ScenarioError(f"--out {out} is a file, not a directory")
    except (ScenarioError, LookupError) as error:
        print(f"simulate: {error}", file=sys.stderr)
        return 2
    start = time.perf_counter()
    result = simulate(scenario, args.duration)
    wall = time.perf_counter() - start
    metrics = run_metrics(result)
    try:
        write_outputs(out, result, metrics)
    except OutputError as error:
        print(f"simulate: {error}", file=sys.stderr)
        return 1
    if not args.quiet:
        print(format_summary(scenario.name, result.duration, metrics, wall, out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
