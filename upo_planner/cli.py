"""The planner's console script `upo_search` (build a catalog), plain argparse over the core
modules; no ROS import. `upo_analysis` is pendulum_experiment.analysis_cli (it runs scenarios)."""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

from afsmc_common.progress import ProgressBar
from pendulum_sim.model import PendulumParameters

from .catalog import DEFAULT_CATALOG, UpoCatalog
from .orbit import PeriodicOrbit
from .search import CloseReturnSearch, OrbitFinder, find_orbits, parse_periods
from .section import DEFAULT_STEPS_PER_PERIOD

LOG = logging.getLogger(__name__)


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


if __name__ == "__main__":
    sys.exit(search_main())
