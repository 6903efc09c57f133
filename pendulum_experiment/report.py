"""`report BAG [BAG_B] --out DIR`: the paper's figures and simulate's metrics from a bag alone.

Writes to DIR (no running graph needed):

* phase_portrait.png: phi_dot against phi, actual and desired (the paper's Figs. 1a / 2a);
* control_action.png: the command delta_l [mm] over time (Figs. 1b / 2b);
* tracking.png: the tracking error e = phi - phi_d [rad] and the sliding variable s [rad/s] over
  time;
* metrics.json: `pendulum_experiment.closed_loop.compute_metrics` over the steady window (the
  scenario's, when the bag holds it, else the second half of the run): the keys of simulate's
  metrics.json. With two bags, metrics.json is {"A": ..., "B": ...} and every figure shows
  the two runs side by side (e.g. AFSMC against SMC).

The state (phi, phi_dot) is the true state where the bag holds it (a simulated sensor model's
true_state, at each measurement's stamp), else what joint_states carried, with the controller's
rate estimate for an angle-only rig (pendulum_bag.bag_data); the report says which.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import yaml

from pendulum_bag.bag_data import BagRun, load_run
from pendulum_bag.bag_reader import BagError
from pendulum_experiment.closed_loop import compute_metrics
from pendulum_experiment.scenario import Scenario, ScenarioError, scenario_from_mapping


def bag_scenario(run: BagRun) -> Scenario | None:
    """The scenario stored in the bag (simulate's `scenario` record), or None."""
    text = run.metadata.get("scenario", {}).get("yaml")
    if not text:
        return None
    try:
        return scenario_from_mapping(yaml.safe_load(text), name=run.metadata["scenario"].get("name", ""))
    except (ScenarioError, yaml.YAMLError):
        return None


def steady_window(run: BagRun) -> tuple[float, float]:
    """The steady window of the bag's scenario, else the second half of the run."""
    scenario = bag_scenario(run)
    if scenario is not None:
        return scenario.window(run.duration)
    start = float(run.t[0]) if len(run.t) else 0.0
    return (start + 0.5 * run.duration, start + run.duration)


def run_metrics(run: BagRun) -> dict:
    """simulate's metrics of a run read from a bag."""
    scenario = bag_scenario(run)
    period = scenario.timing.control_period if scenario is not None else run.control_period
    return compute_metrics(run.t, run.phi, run.signal("phi_ref"), run.delta_l, steady_window(run), period)


def _figures(runs: Sequence[BagRun], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    columns = len(runs)

    def figure(name: str, rows: int = 1):
        fig, axes = plt.subplots(rows, columns, figsize=(5.5 * columns, 3.6 * rows), squeeze=False,
                                 sharex="row" if rows == 1 else "col", constrained_layout=True)
        return fig, axes

    fig, axes = figure("phase")
    for column, run in enumerate(runs):
        ax = axes[0][column]
        ax.plot(run.phi, run.phi_dot, lw=0.6, label="actual")
        phi_ref, phi_dot_ref = run.signal("phi_ref"), run.signal("phi_dot_ref")
        if np.any(np.isfinite(phi_ref)):
            ax.plot(phi_ref, phi_dot_ref, "--", lw=1.0, label="desired")
        ax.set(xlabel="phi [rad]", ylabel="phi_dot [rad/s]", title=f"{run.name}: phase portrait")
        ax.legend(loc="upper right")
        ax.grid(alpha=0.3)
    written.append(out / "phase_portrait.png")
    fig.savefig(written[-1], dpi=120)
    plt.close(fig)

    fig, axes = figure("control")
    for column, run in enumerate(runs):
        ax = axes[0][column]
        ax.plot(run.t, 1e3 * run.delta_l, lw=0.6)
        ax.set(xlabel="t [s]", ylabel="delta_l [mm]", title=f"{run.name}: control action")
        ax.grid(alpha=0.3)
    written.append(out / "control_action.png")
    fig.savefig(written[-1], dpi=120)
    plt.close(fig)

    fig, axes = figure("tracking", rows=2)
    for column, run in enumerate(runs):
        error = run.phi - run.signal("phi_ref")
        axes[0][column].plot(run.t, error, lw=0.6)
        axes[0][column].set(ylabel="e = phi - phi_d [rad]", title=f"{run.name}: tracking error")
        axes[1][column].plot(run.t, run.signal("s"), lw=0.6)
        axes[1][column].set(xlabel="t [s]", ylabel="s [rad/s]", title=f"{run.name}: sliding variable")
        for ax in (axes[0][column], axes[1][column]):
            ax.grid(alpha=0.3)
    written.append(out / "tracking.png")
    fig.savefig(written[-1], dpi=120)
    plt.close(fig)
    return written


def report(bags: Sequence[str | Path], out: str | Path) -> dict:
    """Write the figures and metrics.json of one bag, or of two side by side; return the metrics."""
    return report_runs([load_run(bag) for bag in bags], out)


def report_runs(runs: Sequence[BagRun], out: str | Path) -> dict:
    """`report` of runs already read from their bags."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    metrics = [run_metrics(run) for run in runs]
    result = metrics[0] if len(runs) == 1 else {"A": metrics[0], "B": metrics[1]}
    _figures(runs, out)
    (out / "metrics.json").write_text(json.dumps(result, indent=2) + "\n")
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="report", description="Figures and metrics of a run from its bag.")
    parser.add_argument("bags", type=Path, nargs="+", metavar="BAG", help="one bag, or two to compare")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    args = parser.parse_args(argv)
    if len(args.bags) > 2:
        parser.error("give one bag, or two to compare")
    try:
        runs = [load_run(bag) for bag in args.bags]
        report_runs(runs, args.out)
    except BagError as error:
        print(f"report: {error}", file=sys.stderr)
        return 2
    except OSError as error:
        print(f"report: {args.out}: {error.strerror}", file=sys.stderr)
        return 2
    print(f"report: wrote {args.out}/phase_portrait.png, control_action.png, tracking.png, metrics.json "
          f"(state from {'; '.join(run.state_source for run in runs)})", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
