"""`ensemble`: run scenarios over a grid and/or random draws of the plant, the disturbance and the
controller settings on the batch engine; write members.csv, summary.json and figures.

    ensemble --scenario generic_orbit --grid zeta_scale=0.5:2:64:log --grid mu_scale=0.5:2:64:log \\
             --grid fuzzy_enabled=true,false --out runs/robustness
    ensemble --spec robustness_generic_orbit --workers 2          # a shipped study (config/ensembles)
    ensemble --scenario upo_period1 --random zeta_scale=loguniform:0.5:2 --draws 500 --seed 1
    ensemble ... --scheduler tcp://10.0.0.5:8786                 # on a running dask cluster
    ensemble ... --print-member 17 > member17.yaml; simulate --scenario member17.yaml

Exit status: 0 done (members that diverged are results, counted in the summary), 1 the run
failed, 2 bad arguments, 130 interrupted. Nothing is written before every member has run.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import yaml

from pendulum_experiment.scenario import ScenarioError, load_scenario, resolve_config_file

from . import report
from .batch import DIVERGENCE_BOUND, METRICS, check_scenario
from .runner import run_ensemble
from .study import QUANTITIES, EnsembleError, EnsembleSpec, GridAxis, RandomAxis, member_parts, member_spec

ENSEMBLE_DIR = Path("config") / "ensembles"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ensemble", description="Monte Carlo ensembles and robustness maps of the AFSMC "
        "pendulum on the batch engine.", epilog="Quantities: " + ", ".join(QUANTITIES))
    study = parser.add_argument_group("the study (or --spec)")
    study.add_argument("--spec", help="a shipped ensemble (config/ensembles/NAME.yaml) or a YAML file")
    study.add_argument("--scenario", action="append", default=None,
                       help="a scenario's name or file; repeat for several (default generic_orbit)")
    study.add_argument("--grid", action="append", default=[], metavar="NAME=VALUES",
                       help="a grid axis: NAME=v1,v2,... or NAME=START:STOP:COUNT[:log]")
    study.add_argument("--random", action="append", default=[], metavar="NAME=DIST",
                       help="a random quantity: NAME=uniform:LOW:HIGH, loguniform:LOW:HIGH or "
                            "normal:MEAN:STD")
    study.add_argument("--draws", type=int, default=None, help="random draws per grid cell")
    study.add_argument("--seed", type=int, default=None, help="seed of the draws (default 0)")
    parser.add_argument("--duration", type=float, default=None,
                        help="simulated time per member [s] (default: the spec's, else the scenario's)")
    parser.add_argument("--out", type=Path, default=None,
                        help="output directory (default: runs/<UTC timestamp>_ensemble_<scenario>/)")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=1, help="local processes (default 1: in-process)")
    where.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="run on the dask.distributed scheduler at ADDRESS (e.g. tcp://host:8786)")
    parser.add_argument("--chunk-size", type=int, default=None,
                        help="members per batch (default: an equal share per worker, at most 4096)")
    parser.add_argument("--metric", choices=METRICS, default=None,
                        help="metric of the figures and the summary (default rms_tracking_error)")
    parser.add_argument("--threshold", type=float, default=None,
                        help="the metric's bound for the shares in the summary (default 0.05)")
    parser.add_argument("--divergence-bound", type=float, default=None,
                        help=f"tracking error [rad] beyond which a member has lost the orbit "
                             f"(default {DIVERGENCE_BOUND})")
    parser.add_argument("--map", default=None, metavar="X,Y",
                        help="the two grid quantities of the robustness map (default: the first two)")
    parser.add_argument("--no-figures", action="store_true", help="write members.csv and summary.json only")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    parser.add_argument("--print-member", type=int, default=None, metavar="K",
                        help="print member K's scenario (for simulate) as YAML and run nothing")
    parser.add_argument("--quiet", action="store_true", help="print nothing but errors")
    return parser


def _split(text: str, flag: str) -> tuple[str, str]:
    name, sep, value = text.partition("=")
    if not sep or not name.strip() or not value.strip():
        raise EnsembleError(f"{flag} {text!r}: expected NAME=VALUES")
    return name.strip(), value.strip()


def load_spec_file(name_or_file: str) -> dict:
    """Return the mapping of a shipped ensemble (config/ensembles/NAME.yaml) or of a YAML file."""
    path = resolve_config_file(name_or_file, ENSEMBLE_DIR, "ensemble", EnsembleError)
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as error:
        raise EnsembleError(f"cannot read ensemble {path}: {error}") from None
    if not isinstance(data, dict):
        raise EnsembleError(f"ensemble {path} must be a mapping at the top level")
    return data


def study_from_arguments(args: argparse.Namespace) -> tuple[EnsembleSpec, dict]:
    """Return the ensemble the arguments describe and the options of its spec file."""
    options: dict = {}
    if args.spec is not None:
        given = [flag for flag, value in (("--scenario", args.scenario), ("--grid", args.grid),
                                          ("--random", args.random), ("--draws", args.draws),
                                          ("--seed", args.seed)) if value]
        if given:
            raise EnsembleError(f"--spec states the study; drop {', '.join(given)}")
        mapping = load_spec_file(args.spec)
        spec = EnsembleSpec.from_mapping(mapping, where=f"ensemble {args.spec}")
        options = {k: mapping[k] for k in ("map", "metric", "threshold", "divergence_bound") if k in mapping}
    else:
        grid = tuple(GridAxis.parse(*_split(text, "--grid")) for text in args.grid)
        random = tuple(RandomAxis.parse(*_split(text, "--random")) for text in args.random)
        spec = EnsembleSpec(tuple(args.scenario or ["generic_orbit"]), grid, random,
                            args.draws or 0, args.seed or 0, None)
    if args.duration is not None:
        spec = EnsembleSpec(spec.scenarios, spec.grid, spec.random, spec.draws, spec.seed, args.duration)
    return spec, options


def default_out_dir(spec: EnsembleSpec) -> Path:
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    return Path("runs") / f"{stamp}_ensemble_{Path(spec.scenarios[0]).stem}"


def _option(args_value, options: dict, key: str, default):
    value = args_value if args_value is not None else options.get(key, default)
    return value


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        spec, options = study_from_arguments(args)
        metric = _option(args.metric, options, "metric", "rms_tracking_error")
        if metric not in METRICS:
            raise EnsembleError(f"metric must be one of {list(METRICS)}, got {metric!r}")
        threshold = float(_option(args.threshold, options, "threshold", 0.05))
        bound = float(_option(args.divergence_bound, options, "divergence_bound", DIVERGENCE_BOUND))
        for label, value in (("--threshold", threshold), ("--divergence-bound", bound)):
            if not value > 0.0 or value == float("inf"):
                raise EnsembleError(f"{label} must be a finite number > 0, got {value}")
        if args.workers < 1:
            raise EnsembleError(f"--workers must be >= 1, got {args.workers}")
        if args.chunk_size is not None and args.chunk_size < 1:
            raise EnsembleError(f"--chunk-size must be >= 1, got {args.chunk_size}")
        map_axes = _option(args.map, options, "map", None)
        if isinstance(map_axes, str):
            map_axes = [a.strip() for a in map_axes.split(",")]
        numeric = report.numeric_grid(spec)
        if map_axes is not None and (len(map_axes) != 2 or not set(map_axes) <= set(numeric)
                                     or map_axes[0] == map_axes[1]):
            raise EnsembleError(f"--map needs two of the grid's numeric quantities {numeric}, got {map_axes}")
        scenarios = {}
        for name in spec.scenarios:
            scenario = load_scenario(name)
            check_scenario(scenario)
            scenarios[name] = scenario
        members = spec.members()
        for member in members:  # a bad value fails here, before the run
            member_parts(scenarios[member.scenario], member.settings)
        if args.print_member is not None:
            if not 0 <= args.print_member < len(members):
                raise EnsembleError(f"--print-member must be in 0..{len(members) - 1}, "
                                    f"got {args.print_member}")
            member = members[args.print_member]
            mapping = member_spec(scenarios[member.scenario], member.settings, spec.duration,
                                  name=f"{scenarios[member.scenario].name}_member{member.index}")
            print(yaml.safe_dump(mapping, sort_keys=False), end="")
            return 0
        out = args.out if args.out is not None else default_out_dir(spec)
        if out.exists() and not out.is_dir():
            raise EnsembleError(f"--out {out} exists and is not a directory")
    except (EnsembleError, ScenarioError, LookupError) as error:
        print(f"ensemble: {error}", file=sys.stderr)
        return 2
    try:
        return _run(args, spec, scenarios, members, out, metric, threshold, bound, map_axes)
    except EnsembleError as error:
        print(f"ensemble: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("ensemble: interrupted, nothing written", file=sys.stderr)
        return 130
    except Exception as error:  # a worker or the cluster failed: say so in one line
        print(f"ensemble: the run failed: {type(error).__name__}: {error}", file=sys.stderr)
        return 1


def _run(args, spec, scenarios, members, out, metric, threshold, bound, map_axes) -> int:
    from tqdm import tqdm

    show = not (args.quiet or args.no_progress)
    bar = tqdm(total=len(members), unit="member", file=sys.stderr, disable=None if show else True,
               smoothing=0.1, bar_format="{l_bar}{bar}| {n:.0f}/{total_fmt} members "
               "[{elapsed}<{remaining}, {rate_fmt}]")
    plan = {}

    def planned(chunks) -> None:
        plan["chunks"] = len(chunks)

    member_steps = sum(s.timing.steps_for(spec.duration or s.duration) + 1
                       for s in (scenarios[m.scenario] for m in members))
    done = [0]

    def progress(steps: int) -> None:
        done[0] += steps
        bar.update(min(len(members), done[0] * len(members) / member_steps) - bar.n)

    how = (f"dask scheduler {args.scheduler}" if args.scheduler else
           f"{args.workers} local processes" if args.workers > 1 else "in-process")
    start = time.perf_counter()
    try:
        results = run_ensemble(scenarios, members, spec.duration, args.workers, args.scheduler,
                               args.chunk_size, bound, progress, planned)
    finally:
        bar.close()
    wall = time.perf_counter() - start
    summary = report.summarise(spec, scenarios, members, results, metric, threshold, bound)
    summary["run"] = {"how": how, "chunks": plan.get("chunks"), "wall_s": wall,
                      "members_per_s": len(members) / wall if wall > 0 else None,
                      "cpu_count": os.cpu_count()}
    out.mkdir(parents=True, exist_ok=True)
    figures = [] if args.no_figures else report.write_figures(out, spec, scenarios, members, results,
                                                              metric, threshold, map_axes)
    summary["figures"] = figures
    report.write_atomically(out / "members.csv", report.members_csv(spec, scenarios, members, results))
    report.write_summary(out / "summary.json", summary)
    if not args.quiet:
        print(format_summary(summary, out))
    return 0


def format_summary(summary: dict, out: Path) -> str:
    metric, unit, threshold = summary["metric"], summary["metric_unit"], summary["threshold"]
    run = summary["run"]
    lines = [f"ensemble: {summary['members']} members ({run['how']}, {run['chunks']} chunks) in "
             f"{run['wall_s']:.1f} s wall, {run['members_per_s']:.1f} members/s; "
             f"{summary['counts']['diverged']} diverged, {summary['counts']['limited']} hit limits"]
    for g in summary["groups"]:
        q = g[metric]
        median = "n/a" if q["median"] is None else f"{q['median']:.4g}"
        worst = "n/a" if q["max"] is None else f"{q['max']:.4g}"
        line = (f"  {g['scenario']} {g['controller']}: {g['members']} members, median {metric} "
                f"{median} {unit} (max {worst}), {100 * g['share_under_threshold']:.1f} % under "
                f"{threshold:g}, {g['diverged']} diverged, {g['limited']} limited")
        if "largest_scale_factor_under_threshold" in g:
            factor = g["largest_scale_factor_under_threshold"]
            line += (", no plant kept under it" if factor is None else
                     f", every plant within a factor {factor:.3g} kept under it")
        lines.append(line)
    for pair in summary["afsmc_vs_smc"]:
        share = pair["share_afsmc_lower"]
        lines.append(f"  {pair['scenario']}: AFSMC below SMC in {pair['afsmc_lower']} of {pair['pairs']} "
                     f"pairs ({'n/a' if share is None else f'{100 * share:.1f} %'})")
    lines.append(f"  wrote {out / 'members.csv'}, {out / 'summary.json'}"
                 + "".join(f", {out / f}" for f in summary["figures"]))
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
