"""`upo_analysis`: figures and numbers of the uncontrolled pendulum's chaotic attractor
(lyapunov, bifurcation, section) and a tracking comparison of scenarios run offline
(tracking). Plain argparse over the core modules; no ROS import."""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from pathlib import Path

from afsmc_common.progress import ProgressBar
from pendulum_sim.model import PendulumParameters
from upo_planner import analysis
from upo_planner.catalog import DEFAULT_CATALOG, CatalogError, load_catalog
from upo_planner.section import DEFAULT_STEPS_PER_PERIOD

from .closed_loop import run_metrics, simulate
from .scenario import load_scenario


def analysis_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="upo_analysis", description="Analyses of the uncontrolled pendulum's chaotic attractor.")
    sub = parser.add_subparsers(dest="command", required=True)
    lyap = sub.add_parser("lyapunov", help="largest Lyapunov exponent, with its spread")
    lyap.add_argument("--omega", type=float, default=PendulumParameters().omega, help="forcing [rad/s]")
    lyap.add_argument("--trajectories", type=int, default=16, help="initial conditions")
    lyap.add_argument("--periods", type=int, default=300, help="forcing periods per trajectory")
    lyap.add_argument("--segments", type=int, default=6, help="segments each trajectory is cut into")
    lyap.add_argument("--transient", type=int, default=20, help="forcing periods discarded first")
    lyap.add_argument("--steps-per-period", type=int, default=DEFAULT_STEPS_PER_PERIOD)
    lyap.add_argument("--seed", type=int, default=2)
    lyap.add_argument("--out", type=Path, default=Path("docs/lyapunov"),
                      help="output prefix: writes PREFIX.json and PREFIX.png")
    bif = sub.add_parser("bifurcation", help="bifurcation diagram of the section over omega")
    bif.add_argument("--omega-min", type=float, default=4.0)
    bif.add_argument("--omega-max", type=float, default=7.0)
    bif.add_argument("--count", type=int, default=300, help="forcing frequencies")
    bif.add_argument("--transient", type=int, default=60, help="forcing periods discarded")
    bif.add_argument("--record", type=int, default=40, help="section points kept per frequency")
    bif.add_argument("--steps-per-period", type=int, default=200,
                     help="RK4 steps per forcing period of the sweep (default %(default)s)")
    bif.add_argument("--out", type=Path, default=Path("docs/bifurcation"),
                     help="output prefix: writes PREFIX.png and PREFIX.csv")
    sec = sub.add_parser("section", help="the Poincare section with the catalog's orbits marked")
    sec.add_argument("--catalog", default=DEFAULT_CATALOG, help="catalog name or file")
    sec.add_argument("--points", type=int, default=20000, help="section points of the attractor")
    sec.add_argument("--out", type=Path, default=Path("docs/poincare_section"),
                     help="output prefix: writes PREFIX.png and PREFIX.json")
    sec.add_argument("--steps-per-period", type=int, default=280,
                     help="RK4 steps per forcing period of the attractor's ensemble (default %(default)s)")
    track = sub.add_parser("tracking", help="simulate scenarios and compare tracking error and effort")
    track.add_argument("--scenarios", nargs="+", default=["generic_orbit", "upo_period1", "upo_period2"])
    track.add_argument("--duration", type=float, default=30.0, help="simulated time [s]")
    track.add_argument("--out", type=Path, default=Path("docs/upo_tracking"),
                       help="output prefix: writes PREFIX.png and PREFIX.json")
    for command in (lyap, bif, sec, track):
        command.add_argument("--quiet", action="store_true")
    return parser


def _tracking(scenarios: list[str], duration: float, figure: Path, progress: ProgressBar) -> dict:
    runs, summary = {}, {}
    for i, name in enumerate(scenarios):
        progress("simulate", i, len(scenarios))
        result = simulate(load_scenario(name), duration)
        summary[name] = run_metrics(result)
        runs[name] = {column: result.column(column)
                      for column in ("t", "phi", "phi_dot", "phi_ref", "phi_dot_ref", "delta_l")}
    progress("simulate", len(scenarios), len(scenarios))
    progress.close()
    analysis.plot_tracking(runs, figure)
    return summary


def _lyapunov(args: argparse.Namespace, bar: ProgressBar) -> str:
    parameters = PendulumParameters().with_values(omega=args.omega)
    result = analysis.largest_lyapunov_exponent(
        parameters, trajectories=args.trajectories, periods=args.periods, segments=args.segments,
        transient=args.transient, steps_per_period=args.steps_per_period, seed=args.seed,
        progress=bar)
    bar.close()
    summary = result.as_dict()
    Path(f"{args.out}.json").write_text(json.dumps(summary, indent=2) + "\n")
    analysis.plot_lyapunov(result, Path(f"{args.out}.png"))
    return (f"largest Lyapunov exponent at omega = {args.omega:g} rad/s: "
            f"{result.mean:.4f} 1/s (std {result.std:.4f} over {result.estimates.size} segments, "
            f"trajectory means {result.min_trajectory:.4f}..{result.max_trajectory:.4f} 1/s; "
            f"{result.mean * 2 * math.pi / args.omega:.4f} per forcing period)")


def _bifurcation(args: argparse.Namespace, bar: ProgressBar) -> str:
    sweep = analysis.bifurcation_sweep(
        PendulumParameters(), args.omega_min, args.omega_max, args.count, args.transient,
        args.record, args.steps_per_period, progress=bar)
    bar.close()
    analysis.write_bifurcation(sweep, Path(f"{args.out}.csv"))
    analysis.plot_bifurcation(sweep, Path(f"{args.out}.png"))
    return (f"bifurcation diagram: {args.count} frequencies in [{args.omega_min:g}, "
            f"{args.omega_max:g}] rad/s, {args.record} section points each")


def _tracking_comparison(args: argparse.Namespace, bar: ProgressBar) -> str:
    summary = _tracking(args.scenarios, args.duration, Path(f"{args.out}.png"), bar)
    Path(f"{args.out}.json").write_text(json.dumps(summary, indent=2) + "\n")
    first = args.scenarios[0]
    base = summary[first]["control_energy"]
    return "\n".join(
        f"{name:<16} rms error {m['rms_tracking_error']:.4g} rad, control energy "
        f"{m['control_energy']:.4g} m^2 s ({m['control_energy'] / base:.4f} x {first})"
        for name, m in summary.items())


def _section(args: argparse.Namespace, bar: ProgressBar) -> str:
    catalog = load_catalog(args.catalog)
    points = analysis.attractor_section(catalog.section, args.points,
                                        steps_per_period=args.steps_per_period, progress=bar)
    bar.close()
    analysis.plot_section(points, catalog, Path(f"{args.out}.png"))
    marked = {o.id: [[float(v) for v in x] for x in o.section_points] for o in catalog.orbits}
    summary = {"catalog": catalog.source, "points": int(points.shape[0]), "orbits": marked}
    Path(f"{args.out}.json").write_text(json.dumps(summary, indent=2) + "\n")
    return f"Poincare section: {points.shape[0]} points, {len(catalog.orbits)} orbits marked"


_COMMANDS = {"lyapunov": _lyapunov, "bifurcation": _bifurcation, "tracking": _tracking_comparison,
             "section": _section}


def analysis_main(argv: list[str] | None = None) -> int:
    """`upo_analysis lyapunov|bifurcation|section|tracking`: write PNG and numbers, print a
    summary. Exit status 0 done, 2 bad arguments or a file that cannot be read or written."""
    args = analysis_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    bar = ProgressBar(enabled=not args.quiet)
    try:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        text = _COMMANDS[args.command](args, bar)
    except (ValueError, OSError, CatalogError) as error:
        bar.close()
        print(f"upo_analysis: {error}", file=sys.stderr)
        return 2
    if not args.quiet:
        print(f"{text}; wrote {args.out}.*")
    return 0


if __name__ == "__main__":
    sys.exit(analysis_main())
