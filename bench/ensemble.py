"""Wall time of the `ensemble` command beside the scalar path it stands for, measured in one run.

    python bench/ensemble.py [--repeats 3] [--side 64] [--duration 20] [--workers 2]
    python bench/ensemble.py --profile          # where the time of one batch goes (cProfile)

The ensemble: generic_orbit over a side x side geometric grid of zeta and mu scales from 0.5 to 2
(side 64: 4096 members), `duration` s each, run by the command as a user runs it (a fresh
process, figures included): in-process, then with --workers N. The scalar path: `simulate` of
members of the same grid, one after the other in this process, for `scalar-duration` s each
(members per second scale as 1 / duration). Printed: the medians over `repeats` interleaved
rounds, members per second, and the ratios to the scalar path; the two members.csv are compared
byte for byte.
"""

from __future__ import annotations

import argparse
import cProfile
import filecmp
import json
import os
import pstats
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pendulum_ensemble.batch import run_members  # noqa: E402
from pendulum_ensemble.study import EnsembleSpec, GridAxis, member_spec  # noqa: E402
from pendulum_experiment.closed_loop import simulate  # noqa: E402
from pendulum_experiment.scenario import load_scenario, scenario_from_mapping  # noqa: E402


def grid_arguments(side: int) -> list[str]:
    return ["--scenario", "generic_orbit", "--grid", f"zeta_scale=0.5:2:{side}:log",
            "--grid", f"mu_scale=0.5:2:{side}:log"]


def run_command(side: int, duration: float, out: Path, workers: int) -> tuple[float, float, dict]:
    """Run `ensemble` in a fresh process; return (its wall time [s], the CPU time [s] it and its
    workers used, its summary)."""
    command = [sys.executable, "-m", "pendulum_ensemble.cli", *grid_arguments(side),
               "--duration", str(duration), "--out", str(out), "--no-progress", "--quiet",
               "--workers", str(workers)]
    env = dict(os.environ, PYTHONPATH=str(ROOT), MPLBACKEND="Agg")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(command, check=True, env=env, cwd=ROOT)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    return wall, cpu, json.loads((out / "summary.json").read_text())


def scalar_members_per_second(side: int, duration: float, count: int = 3) -> float:
    """Return members/s of `simulate` for `duration`-s members of the grid (a few of them)."""
    scenario = load_scenario("generic_orbit")
    spec = EnsembleSpec(("generic_orbit",), (GridAxis.parse("zeta_scale", f"0.5:2:{side}:log"),
                                             GridAxis.parse("mu_scale", f"0.5:2:{side}:log")))
    members = spec.members()
    picked = [members[i] for i in range(0, len(members), max(1, len(members) // count))][:count]
    built = [scenario_from_mapping(member_spec(scenario, m.settings, duration)) for m in picked]
    start = time.perf_counter()
    for member_scenario in built:
        simulate(member_scenario)
    return len(built) / (time.perf_counter() - start)


def profile(side: int, duration: float) -> None:
    scenario = load_scenario("generic_orbit")
    spec = EnsembleSpec(("generic_orbit",), (GridAxis.parse("zeta_scale", f"0.5:2:{side}:log"),
                                             GridAxis.parse("mu_scale", f"0.5:2:{side}:log")))
    members = spec.members()
    profiler = cProfile.Profile()
    profiler.enable()
    run_members(scenario, members, duration)
    profiler.disable()
    print(f"cProfile of one batch: {len(members)} members x {duration:g} s")
    pstats.Stats(profiler).sort_stats("tottime").print_stats(12)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--side", type=int, default=64, help="grid side (members = side^2)")
    parser.add_argument("--duration", type=float, default=20.0, help="simulated time per member [s]")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--scalar-duration", type=float, default=2.0,
                        help="simulated time per scalar member [s] (members/s scaled to --duration)")
    parser.add_argument("--profile", action="store_true", help="profile one 1 s batch and stop")
    args = parser.parse_args(argv)
    if args.profile:
        profile(args.side, 1.0)
        return 0
    members = args.side ** 2
    keys = ("scalar", "wall_1", "run_1", "cpu_1", "wall_n", "run_n", "cpu_n", "ratio_1", "ratio_n",
            "speedup")
    samples: dict[str, list[float]] = {k: [] for k in keys}
    identical = []
    with tempfile.TemporaryDirectory() as tmp:
        for repeat in range(args.repeats):
            load = os.getloadavg()[0]
            scalar = scalar_members_per_second(args.side, args.scalar_duration)
            scalar *= args.scalar_duration / args.duration
            one, one_cpu, one_summary = run_command(args.side, args.duration, Path(tmp) / f"one{repeat}", 1)
            many, many_cpu, many_summary = run_command(args.side, args.duration,
                                                       Path(tmp) / f"many{repeat}", args.workers)
            for key, value in (("scalar", scalar), ("wall_1", one), ("cpu_1", one_cpu),
                               ("run_1", one_summary["run"]["wall_s"]), ("wall_n", many),
                               ("cpu_n", many_cpu), ("run_n", many_summary["run"]["wall_s"]),
                               ("ratio_1", members / one / scalar), ("ratio_n", members / many / scalar),
                               ("speedup", one / many)):
                samples[key].append(value)
            identical.append(filecmp.cmp(Path(tmp) / f"one{repeat}" / "members.csv",
                                         Path(tmp) / f"many{repeat}" / "members.csv", shallow=False))
            print(f"  round {repeat + 1} (load average {load:.2f} before): scalar {scalar:.3f} members/s; "
                  f"command {one:.1f} s wall / {one_cpu:.1f} s CPU (1 process), {many:.1f} s wall / "
                  f"{many_cpu:.1f} s CPU ({args.workers} workers)", flush=True)
    median = {k: statistics.median(v) for k, v in samples.items()}
    scalar = median["scalar"]
    print(f"ensemble of {members} members x {args.duration:g} s (generic_orbit, zeta x mu grid 0.5..2), "
          f"median of {args.repeats} interleaved rounds, {os.cpu_count()} CPUs")
    print(f"  {'path':<24} {'wall [s]':>9} {'CPU [s]':>8} {'members/s':>10} {'/ scalar':>9}")
    print(f"  {'scalar (simulate)':<24} {members / scalar:>9.0f} {'':>8} {scalar:>10.3f} {1.0:>9.1f}"
          "   (extrapolated)")
    for label, tag in (("command, 1 process", "1"), (f"command, {args.workers} workers", "n")):
        print(f"  {label:<24} {median['wall_' + tag]:>9.1f} {median['cpu_' + tag]:>8.1f} "
              f"{members / median['wall_' + tag]:>10.1f} {median['ratio_' + tag]:>9.1f}   "
              f"(members alone {median['run_' + tag]:.1f} s)")
    print("  (/ scalar: the median of each round's ratio to that round's scalar path)")
    print(f"  {args.workers} workers / 1 process: {median['speedup']:.2f}x faster (median of rounds); "
          f"members.csv identical in {sum(identical)} of {len(identical)} rounds; target: 1 process "
          f"<= 90 s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
