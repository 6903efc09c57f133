"""Console scripts of the planner: `upo_search` (build a catalog) and `upo_analysis` (attractor
figures and numbers). Plain argparse over the core modules; no ROS import."""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from pathlib import Path

from pendulum_sim.model import PendulumParameters

from .catalog import DEFAULT_CATALOG, CatalogError, UpoCatalog, load_catalog
from .orbit import PeriodicOrbit
from .search import CloseReturnSearch, OrbitFinder, find_orbits, parse_periods
from .section import DEFAULT_STEPS_PER_PERIOD

LOG = logging.getLogger(__name__)


class ProgressBar:
    """A one-line text progress bar on stderr: `stage [#####.....] done/total`."""

    def __init__(self, stream=None, width: int = 30, enabled: bool = True) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.width = width
        # redrawn in place on a terminal only; a log file gets nothing
        self.enabled = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self._stage = None
        self._drawn = None

    def __call__(self, stage: str, done: int, total: int) -> None:
        if not self.enabled:
            return
        if stage != self._stage and self._stage is not None:
            self.stream.write("\n")
        self._stage = stage
        fraction = min(max(done / total, 0.0), 1.0) if total else 1.0
        filled = int(round(fraction * self.width))
        if (stage, filled, done == total) == self._drawn:
            return
        self._drawn = (stage, filled, done == total)
        self.stream.write(f"\r{stage:<16} [{'#' * filled}{'.' * (self.width - filled)}] {done}/{total}")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self._stage is not None:
            self.stream.write("\n")
            self.stream.flush()
        self._stage = None
        self._drawn = None


def _parameter_overrides(items: list[str]) -> dict[str, float]:
    values = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--parameter takes NAME=VALUE, got {item!r}")
        values[name.strip()] = float(value)
    return values


def _multiplier_text(z: complex) -> str:
    return f"{z.real:.4g}{z.imag:+.4g}j" if z.imag else f"{z.real:.5g}"


def orbit_table(orbits: list[PeriodicOrbit]) -> str:
    """Return the catalog as a text table, one orbit per line."""
    lines = [f"{'id':<6}{'p':>3}{'pT [s]':>9}{'phi* [rad]':>14}{'phi_dot* [rad/s]':>18}"
             f"  {'multipliers':<30}{'max|m|':>10}{'stable':>8}{'residual':>10}{'x0=0':>6}"]
    for o in orbits:
        mult = ", ".join(_multiplier_text(z) for z in o.multipliers)
        lines.append(f"{o.id:<6}{o.period:>3}{o.duration:>9.4f}{o.section_point[0]:>14.8f}"
                     f"{o.section_point[1]:>18.8f}  {mult:<30}{o.instability:>10.4g}"
                     f"{'yes' if o.stable else 'no':>8}{o.residual:>10.1e}{o.crossings:>6}")
    return "\n".join(lines)


def search_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="upo_search",
        description="Find the unstable periodic orbits of the uncontrolled chaotic pendulum (close "
                    "returns on the stroboscopic section, Newton shooting, Floquet multipliers) and "
                    "write a catalog.")
    parser.add_argument("--periods", default="1-4", help="periods in forcing periods, e.g. 1-4 or 1,2")
    parser.add_argument("--out", type=Path, default=Path(f"{DEFAULT_CATALOG}.yaml"), help="catalog file")
    parser.add_argument("--section-phase", type=float, default=0.0,
                        help="forcing phase theta0 of the section [rad] (default 0)")
    parser.add_argument("--steps-per-period", type=int, default=DEFAULT_STEPS_PER_PERIOD,
                        help="RK4 steps per forcing period of the catalog's map (default %(default)s)")
    parser.add_argument("--ensemble", type=int, default=CloseReturnSearch.ensemble_size,
                        help="trajectories of the close-return search (default %(default)s)")
    parser.add_argument("--recorded-periods", type=int, default=CloseReturnSearch.recorded_periods,
                        help="section points per trajectory after the transient (default %(default)s)")
    parser.add_argument("--seed", type=int, default=CloseReturnSearch.seed, help="seed of the ensemble")
    parser.add_argument("--parameter", action="append", default=[], metavar="NAME=VALUE",
                        help="a model parameter other than the table's, e.g. omega=5.5 (repeatable)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar and no table")
    return parser


def search_main(argv: list[str] | None = None) -> int:
    """`upo_search --periods 1-4 --out catalog.yaml`: build a catalog and print its table."""
    args = search_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        periods = parse_periods(args.periods)
        parameters = PendulumParameters.from_mapping(_parameter_overrides(args.parameter))
        search = CloseReturnSearch(ensemble_size=args.ensemble, recorded_periods=args.recorded_periods,
                                   seed=args.seed)
        finder = OrbitFinder(search=search)
        bar = ProgressBar(enabled=not args.quiet)
        start = time.perf_counter()
        section, orbits = find_orbits(parameters, periods, args.section_phase, args.steps_per_period,
                                      finder, bar)
        wall = time.perf_counter() - start
        bar.close()
        UpoCatalog(section, tuple(orbits), str(args.out)).write(args.out)
    except (ValueError, OSError) as error:
        print(f"upo_search: {error}", file=sys.stderr)
        return 2
    missing = [p for p in periods if not any(o.period == p for o in orbits)]
    if not args.quiet:
        print(orbit_table(orbits))
        print(f"{len(orbits)} orbits of periods {sorted({o.period for o in orbits})} in {wall:.2f} s wall "
              f"(RK4 step T/{section.steps_per_period} = {section.step:.6g} s, section phase "
              f"{section.section_phase:g} rad); wrote {args.out}")
    if missing:
        print(f"upo_search: no orbit of period(s) {missing} found; try a larger --ensemble or "
              f"--recorded-periods", file=sys.stderr)
        return 1
    return 0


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
    from pendulum_experiment.closed_loop import run_metrics, simulate
    from pendulum_experiment.scenario import load_scenario

    from . import analysis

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


def analysis_main(argv: list[str] | None = None) -> int:
    """`upo_analysis lyapunov|bifurcation|section`: write PNG and numbers, print a summary."""
    args = analysis_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    from . import analysis

    bar = ProgressBar(enabled=not args.quiet)
    try:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        if args.command == "lyapunov":
            parameters = PendulumParameters().with_values(omega=args.omega)
            result = analysis.largest_lyapunov_exponent(
                parameters, trajectories=args.trajectories, periods=args.periods, segments=args.segments,
                transient=args.transient, steps_per_period=args.steps_per_period, seed=args.seed,
                progress=bar)
            bar.close()
            summary = result.as_dict()
            Path(f"{args.out}.json").write_text(json.dumps(summary, indent=2) + "\n")
            analysis.plot_lyapunov(result, Path(f"{args.out}.png"))
            text = (f"largest Lyapunov exponent at omega = {args.omega:g} rad/s: "
                    f"{result.mean:.4f} 1/s (std {result.std:.4f} over {result.estimates.size} segments, "
                    f"trajectory means {result.min_trajectory:.4f}..{result.max_trajectory:.4f} 1/s; "
                    f"{result.mean * 2 * math.pi / args.omega:.4f} per forcing period)")
        elif args.command == "bifurcation":
            sweep = analysis.bifurcation_sweep(
                PendulumParameters(), args.omega_min, args.omega_max, args.count, args.transient,
                args.record, args.steps_per_period, progress=bar)
            bar.close()
            analysis.write_bifurcation(sweep, Path(f"{args.out}.csv"))
            analysis.plot_bifurcation(sweep, Path(f"{args.out}.png"))
            text = (f"bifurcation diagram: {args.count} frequencies in [{args.omega_min:g}, "
                    f"{args.omega_max:g}] rad/s, {args.record} section points each")
        elif args.command == "tracking":
            summary = _tracking(args.scenarios, args.duration, Path(f"{args.out}.png"), bar)
            Path(f"{args.out}.json").write_text(json.dumps(summary, indent=2) + "\n")
            first = args.scenarios[0]
            base = summary[first]["control_energy"]
            text = "\n".join(
                f"{name:<16} rms error {m['rms_tracking_error']:.4g} rad, control energy "
                f"{m['control_energy']:.4g} m^2 s ({m['control_energy'] / base:.4f} x {first})"
                for name, m in summary.items())
        else:
            catalog = load_catalog(args.catalog)
            points = analysis.attractor_section(catalog.section, args.points,
                                                steps_per_period=args.steps_per_period, progress=bar)
            bar.close()
            analysis.plot_section(points, catalog, Path(f"{args.out}.png"))
            marked = {o.id: [[float(v) for v in x] for x in o.section_points] for o in catalog.orbits}
            summary = {"catalog": catalog.source, "points": int(points.shape[0]), "orbits": marked}
            Path(f"{args.out}.json").write_text(json.dumps(summary, indent=2) + "\n")
            text = f"Poincare section: {points.shape[0]} points, {len(catalog.orbits)} orbits marked"
    except (ValueError, OSError, CatalogError) as error:
        bar.close()
        print(f"upo_analysis: {error}", file=sys.stderr)
        return 2
    if not args.quiet:
        print(f"{text}; wrote {args.out}.*")
    return 0


if __name__ == "__main__":
    sys.exit(search_main())
