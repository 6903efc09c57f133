"""An ensemble's results as files: members.csv, summary.json and figures (no ROS import).

members.csv has one row per member, in member order: `member`, `scenario`, `draw` (with random
draws), each varied quantity, `controller` (AFSMC or SMC), `status` (diverged, limited or ok),
the marks of pendulum_ensemble.batch (diverged, limited_steps, saturated_steps, rejected_steps)
and the metrics of metrics.json as `simulate` computes them (empty where it gives null). Floats
are written so that they read back exactly; the file depends only on the ensemble, not on where
it ran.

summary.json: per scenario and controller the counts and quantiles of the metric, the share of
members under the threshold and the largest plant-scale error kept under it; AFSMC against SMC
member by member; how the ensemble ran and how fast.

Figures (matplotlib, Agg): `distribution.png` always; `robustness_map.png` over two numeric grid
quantities, AFSMC beside SMC and their ratio; `sweep.png` over one; `comparison.png` without any.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pendulum_experiment.scenario import Scenario

from .batch import MARKS, METRICS, MemberResults
from .study import EnsembleSpec, Member, quantity, scale_factor

METRIC_UNITS = {"rms_tracking_error": "rad", "max_tracking_error": "rad", "rms_command": "m",
                "control_energy": "m^2 s"}


def controller_name(scenario: Scenario, member: Member) -> str:
    """Return AFSMC or SMC: whether the member's law has its fuzzy term."""
    fuzzy = member.settings.get("fuzzy_enabled", scenario.controller.fuzzy_enabled)
    return "AFSMC" if fuzzy else "SMC"


def status(results: MemberResults, i: int) -> str:
    c = results.columns
    if c["diverged"][i]:
        return "diverged"
    if c["limited_steps"][i] or c["saturated_steps"][i]:
        return "limited"
    return "ok"


def _text(value: Any) -> str:
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    value = float(value)
    return "" if math.isnan(value) else repr(value)


def members_csv(spec: EnsembleSpec, scenarios: dict[str, Scenario], members: Sequence[Member],
                results: MemberResults) -> str:
    """Return members.csv's text (see the module docstring)."""
    header = ["member", "scenario"] + (["draw"] if spec.draws else []) + spec.varied
    header += ["controller", "status", *MARKS, *METRICS]
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(header)
    for member in members:
        i = member.index
        row = [str(i), member.scenario] + ([str(member.draw)] if spec.draws else [])
        row += [_text(member.settings[name]) for name in spec.varied]
        row += [controller_name(scenarios[member.scenario], member), status(results, i)]
        row += [_text(results.columns[name][i]) for name in (*MARKS, *METRICS)]
        writer.writerow(row)
    return out.getvalue()


def write_atomically(path: Path, text: str) -> None:
    """Write `text` to `path` through a temporary file, so no reader sees half a file."""
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text(text)
    tmp.replace(path)


def _score(results: MemberResults, metric: str) -> np.ndarray:
    """The metric per member, +inf where the member diverged or the metric is null."""
    values = results.columns[metric].astype(float)
    return np.where(results.columns["diverged"] | np.isnan(values), np.inf, values)


def _groups(scenarios: dict[str, Scenario], members: Sequence[Member]) -> dict[tuple[str, str], list[int]]:
    groups: dict[tuple[str, str], list[int]] = defaultdict(list)
    for member in members:
        groups[(member.scenario, controller_name(scenarios[member.scenario], member))].append(member.index)
    return dict(groups)


def _quantiles(values: np.ndarray) -> dict[str, float | None]:
    finite = values[np.isfinite(values)]
    if not finite.size:
        return {key: None for key in ("min", "p05", "median", "p95", "max")}
    q = np.quantile(finite, [0.0, 0.05, 0.5, 0.95, 1.0])
    return dict(zip(("min", "p05", "median", "p95", "max"), (float(x) for x in q)))


def largest_scale_factor_kept(members: Sequence[Member], good: np.ndarray,
                              scale_names: Sequence[str]) -> float | None:
    """Return the largest factor F such that every member whose plant is within F of the
    scenario's (study.scale_factor <= F) is `good`; None when the closest one already fails."""
    factors = np.array([scale_factor(m.settings, scale_names) for m in members])
    order = np.argsort(factors, kind="stable")
    kept = None
    for value in np.unique(factors[order]):
        if not good[factors <= value].all():
            break
        kept = float(value)
    return kept


def summarise(spec: EnsembleSpec, scenarios: dict[str, Scenario], members: Sequence[Member],
              results: MemberResults, metric: str, threshold: float, divergence_bound: float) -> dict:
    """Return summary.json's content (without the run's timing, which the caller adds)."""
    score = _score(results, metric)
    c = results.columns
    scale_names = [n for n in spec.varied if quantity(n).kind == "scale"]
    groups = []
    for (scenario, controller), indices in _groups(scenarios, members).items():
        idx = np.array(indices)
        good = score[idx] < threshold
        entry = {
            "scenario": scenario, "controller": controller, "members": len(idx),
            "diverged": int(c["diverged"][idx].sum()),
            "limited": int(((c["limited_steps"][idx] > 0) | (c["saturated_steps"][idx] > 0)).sum()),
            "rejected": int((c["rejected_steps"][idx] > 0).sum()),
            metric: _quantiles(c[metric][idx].astype(float)),
            "rms_command": _quantiles(c["rms_command"][idx].astype(float)),
            "share_under_threshold": float(good.mean()),
        }
        if scale_names:
            entry["largest_scale_factor_under_threshold"] = largest_scale_factor_kept(
                [members[i] for i in idx], good, scale_names)
        groups.append(entry)
    summary = {
        "ensemble": spec.describe(),
        "members": len(members),
        "metric": metric, "metric_unit": METRIC_UNITS[metric], "threshold": threshold,
        "divergence_bound": divergence_bound,
        "counts": {"diverged": int(c["diverged"].sum()),
                   "limited": int(((c["limited_steps"] > 0) | (c["saturated_steps"] > 0)).sum()),
                   "rejected": int((c["rejected_steps"] > 0).sum())},
        "windows": {name: list(s.window(spec.duration or s.duration)) for name, s in scenarios.items()},
        "groups": groups,
        "afsmc_vs_smc": afsmc_against_smc(spec, scenarios, members, score),
        "scenario_specs": {name: s.spec for name, s in scenarios.items()},
    }
    return summary


def _twin_key(member: Member) -> tuple:
    settings = tuple(sorted((k, v) for k, v in member.settings.items() if k != "fuzzy_enabled"))
    return (member.scenario, member.draw, settings)


def afsmc_against_smc(spec: EnsembleSpec, scenarios: dict[str, Scenario], members: Sequence[Member],
                      score: np.ndarray) -> list[dict]:
    """Per scenario: over the pairs of members alike but for fuzzy_enabled, how often the
    AFSMC's metric is lower than the SMC's (a diverged member's counts as infinite)."""
    if "fuzzy_enabled" not in spec.varied:
        return []
    twins: dict[tuple, dict[str, int]] = defaultdict(dict)
    for member in members:
        twins[_twin_key(member)][controller_name(scenarios[member.scenario], member)] = member.index
    table: dict[str, list[int]] = defaultdict(lambda: [0, 0, 0])
    for key, pair in twins.items():
        if set(pair) != {"AFSMC", "SMC"}:
            continue
        a, s = score[pair["AFSMC"]], score[pair["SMC"]]
        table[key[0]][0 if a < s else 1 if s < a else 2] += 1
    return [{"scenario": name, "pairs": sum(counts), "afsmc_lower": counts[0],
             "smc_lower": counts[1], "equal": counts[2],
             "share_afsmc_lower": counts[0] / sum(counts) if sum(counts) else None}
            for name, counts in table.items()]


# --- figures -------------------------------------------------------------------------------------

def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> None:
    tmp = path.with_name(path.name + ".partial")
    fig.savefig(tmp, dpi=110, format="png")
    tmp.replace(path)


def numeric_grid(spec: EnsembleSpec) -> list[str]:
    """The grid quantities a figure can put on an axis (all but fuzzy_enabled), with >1 value."""
    return [a.name for a in spec.grid if not quantity(a.name).is_bool and len(a.values) > 1]


def _label(name: str) -> str:
    q = quantity(name)
    return name if q.unit == "-" else f"{name} [{q.unit}]"


def _log_axis(spec: EnsembleSpec, name: str) -> bool:
    for axis in spec.grid:
        if axis.name == name:
            values = np.array(axis.values, dtype=float)
            return axis.spacing == "log" or (values.min() > 0 and values.max() / values.min() >= 20)
    return False


def write_figures(out: Path, spec: EnsembleSpec, scenarios: dict[str, Scenario],
                  members: Sequence[Member], results: MemberResults, metric: str,
                  threshold: float, map_axes: Sequence[str] | None = None) -> list[str]:
    """Draw the figures (see the module docstring) into `out`; return their file names."""
    plt = _pyplot()
    written = []
    numeric = numeric_grid(spec)
    axes = list(map_axes) if map_axes else numeric[:2]
    if len(axes) == 2:
        fig = robustness_map(plt, spec, scenarios, members, results, metric, threshold, axes)
        _save(fig, out / "robustness_map.png")
        written.append("robustness_map.png")
        plt.close(fig)
    elif len(numeric) == 1:
        fig = sweep(plt, spec, scenarios, members, results, metric, threshold, numeric[0])
        _save(fig, out / "sweep.png")
        written.append("sweep.png")
        plt.close(fig)
    elif not numeric:
        fig = comparison(plt, scenarios, members, results, metric, threshold)
        _save(fig, out / "comparison.png")
        written.append("comparison.png")
        plt.close(fig)
    fig = distribution(plt, scenarios, members, results, metric, threshold)
    _save(fig, out / "distribution.png")
    written.append("distribution.png")
    plt.close(fig)
    return written


def _cell_medians(indices: Sequence[int], members: Sequence[Member], score: np.ndarray,
                  axes: Sequence[str], values: Sequence[Sequence[float]]) -> np.ndarray:
    """Median of `score` over the members in each cell of the (y, x) grid (inf: diverged)."""
    cells: dict[tuple[int, int], list[float]] = defaultdict(list)
    position = [{v: k for k, v in enumerate(vals)} for vals in values]
    for i in indices:
        s = members[i].settings
        cells[(position[1][s[axes[1]]], position[0][s[axes[0]]])].append(score[i])
    grid = np.full((len(values[1]), len(values[0])), np.nan)
    for (row, col), scores in cells.items():
        grid[row, col] = float(np.median(scores))
    return grid


def robustness_map(plt, spec, scenarios, members, results, metric, threshold, axes):
    """The metric over two grid quantities, one row per scenario: AFSMC, SMC, their ratio."""
    from matplotlib.colors import LogNorm, TwoSlopeNorm

    score = _score(results, metric)
    values = [next(a.values for a in spec.grid if a.name == name) for name in axes]
    groups = _groups(scenarios, members)
    rows = list(scenarios)
    controllers = [c for c in ("AFSMC", "SMC") if any((r, c) in groups for r in rows)]
    columns = controllers + (["ratio"] if len(controllers) == 2 else [])
    fig, grid_axes = plt.subplots(len(rows), len(columns), figsize=(4.6 * len(columns), 3.9 * len(rows)),
                                  squeeze=False, constrained_layout=True)
    finite = score[np.isfinite(score)]
    low = max(float(finite.min()) if finite.size else threshold / 10, 1e-6)
    high = max(float(finite.max()) if finite.size else threshold * 10, low * 2)
    cmap = plt.get_cmap("viridis").with_extremes(bad="black", over="black")
    for r, scenario in enumerate(rows):
        medians = {c: _cell_medians(groups[(scenario, c)], members, score, axes, values)
                   for c in controllers if (scenario, c) in groups}
        for k, column in enumerate(columns):
            ax = grid_axes[r][k]
            if column == "ratio":
                a, s = medians["AFSMC"], medians["SMC"]
                with np.errstate(all="ignore"):
                    ratio = np.log10(np.where(np.isfinite(a) & np.isfinite(s), a / s,
                                              np.where(np.isfinite(a), -3.0, 3.0)))
                ratio = np.where(np.isfinite(a) | np.isfinite(s), ratio, np.nan)
                span = max(0.3, float(np.nanmax(np.abs(ratio))) if np.isfinite(ratio).any() else 0.3)
                mesh = ax.pcolormesh(values[0], values[1], ratio, shading="nearest", cmap="RdBu_r",
                                     norm=TwoSlopeNorm(0.0, -span, span))
                lower = np.isfinite(a) & (~np.isfinite(s) | (a < s))
                share = lower.mean()
                ax.set_title(f"{scenario}: log10 AFSMC/SMC\nAFSMC lower in {100 * share:.1f} % of cells")
                fig.colorbar(mesh, ax=ax, label="log10 ratio (blue: AFSMC better)")
            else:
                grid = medians[column]
                shown = np.where(np.isfinite(grid), grid, np.nan)
                mesh = ax.pcolormesh(values[0], values[1], np.ma.masked_invalid(shown), shading="nearest",
                                     cmap=cmap, norm=LogNorm(low, high))
                if np.isfinite(shown).any() and np.nanmin(shown) < threshold < np.nanmax(shown):
                    ax.contour(values[0], values[1], np.where(np.isfinite(grid), grid, high * 10),
                               levels=[threshold], colors="white", linewidths=1.2)
                under = np.isfinite(grid) & (grid < threshold)
                diverged = int(np.isinf(grid).sum())
                ax.set_title(f"{scenario}: {column}\n{metric} < {threshold:g} in {100 * under.mean():.1f} % "
                             f"of cells" + (f", {diverged} diverged (black)" if diverged else ""))
                fig.colorbar(mesh, ax=ax, label=f"{metric} [{METRIC_UNITS[metric]}]")
            ax.set_xlabel(_label(axes[0]))
            ax.set_ylabel(_label(axes[1]))
            own = _scenario_value(scenarios[scenario], axes[0]), _scenario_value(scenarios[scenario], axes[1])
            if None not in own:
                ax.plot(*own, "+", color="red", ms=12, mew=2)
            _axis_scales(ax, spec, axes[0], axes[1])
        grid_axes[r][0].annotate("+: the scenario's own plant", (0.02, 0.02), xycoords="axes fraction",
                                 color="red", fontsize=8)
    return fig


def _scenario_value(scenario: Scenario, name: str) -> float | None:
    """The value of a scale quantity in the scenario itself (its parameter_scale, default 1)."""
    q = quantity(name)
    if q.kind != "scale":
        return None
    return float(((scenario.spec.get("plant") or {}).get("parameter_scale") or {}).get(q.target, 1.0))


def _axis_scales(ax, spec: EnsembleSpec, x: str | None, y: str | None) -> None:
    """Log scales where the grid is geometric, ticks as plain numbers."""
    from matplotlib.ticker import FuncFormatter, NullFormatter

    plain = FuncFormatter(lambda value, _: f"{value:g}")
    for name, axis, set_scale in ((x, ax.xaxis, ax.set_xscale), (y, ax.yaxis, ax.set_yscale)):
        if name is not None and _log_axis(spec, name):
            set_scale("log")
            values = next(a.values for a in spec.grid if a.name == name)
            axis.set_major_formatter(plain)
            axis.set_minor_formatter(plain if max(values) / min(values) < 20 else NullFormatter())
            axis.set_tick_params(which="minor", labelsize=7)


def _colours(plt, scenarios) -> dict[str, Any]:
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    return {name: cycle[k % len(cycle)] for k, name in enumerate(scenarios)}


def _metric_values(results: MemberResults, metric: str) -> np.ndarray:
    """The metric per member as written (a diverged member keeps its figure), +inf where null."""
    values = results.columns[metric].astype(float)
    return np.where(np.isnan(values), np.inf, values)


def sweep(plt, spec, scenarios, members, results, metric, threshold, name):
    """The metric and the rms command over one grid quantity, a line per scenario and law
    (medians over the members at each value; x: a median member that diverged)."""
    values_of = _metric_values(results, metric)
    diverged = results.columns["diverged"]
    command = results.columns["rms_command"].astype(float)
    values = next(a.values for a in spec.grid if a.name == name)
    colours = _colours(plt, scenarios)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7.5, 7.0), sharex=True, constrained_layout=True)
    for (scenario, controller), indices in _groups(scenarios, members).items():
        per_value: dict[float, list[int]] = defaultdict(list)
        for i in indices:
            per_value[members[i].settings[name]].append(i)
        xs = [v for v in values if v in per_value]
        med = np.array([np.median(values_of[per_value[v]]) for v in xs])
        lost = np.array([np.median(diverged[per_value[v]]) > 0.5 for v in xs])
        cmd = np.array([np.median(command[per_value[v]]) for v in xs])
        style = "-" if controller == "AFSMC" else "--"
        colour = colours[scenario]
        top.plot(xs, np.where(np.isfinite(med), med, np.nan), style, marker="o", ms=3, color=colour,
                 label=f"{scenario} {controller}")
        if lost.any():
            top.plot(np.array(xs)[lost], np.where(np.isfinite(med[lost]), med[lost], np.nan), "x",
                     color=colour, ms=9)
        bottom.plot(xs, cmd * 1e3, style, marker="o", ms=3, color=colour)
    top.axhline(threshold, color="grey", lw=0.8, ls=":")
    top.set_ylabel(f"{metric} [{METRIC_UNITS[metric]}]")
    top.set_yscale("log")
    top.legend(fontsize=7, ncol=2)
    top.set_title(f"{metric} over {name} (solid: AFSMC, dashed: SMC, x: diverged)")
    bottom.set_ylabel("rms command [mm]")
    bottom.set_yscale("log")
    bottom.set_xlabel(_label(name))
    _axis_scales(bottom, spec, name, None)
    return fig


def comparison(plt, scenarios, members, results, metric, threshold):
    """The metric and the rms command of each scenario, AFSMC beside SMC (medians)."""
    score = _score(results, metric)
    command = results.columns["rms_command"].astype(float)
    groups = _groups(scenarios, members)
    names = list(scenarios)
    controllers = [c for c in ("AFSMC", "SMC") if any((n, c) in groups for n in names)]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(max(6.0, 1.3 * len(names) + 2), 7.0),
                                      sharex=True, constrained_layout=True)
    width = 0.8 / len(controllers)
    x = np.arange(len(names))
    for k, controller in enumerate(controllers):
        med = [float(np.median(score[groups[(n, controller)]])) if (n, controller) in groups else np.nan
               for n in names]
        cmd = [float(np.median(command[groups[(n, controller)]])) * 1e3 if (n, controller) in groups
               else np.nan for n in names]
        shown = [m if np.isfinite(m) else np.nan for m in med]
        bars = top.bar(x + (k - (len(controllers) - 1) / 2) * width, shown, width, label=controller)
        for bar, m in zip(bars, med):
            if np.isfinite(m):
                top.annotate(f"{m:.3g}", (bar.get_x() + bar.get_width() / 2, m), ha="center",
                             va="bottom", fontsize=7)
        bars = bottom.bar(x + (k - (len(controllers) - 1) / 2) * width, cmd, width, label=controller)
        for bar, m in zip(bars, cmd):
            if np.isfinite(m):
                bottom.annotate(f"{m:.3g}", (bar.get_x() + bar.get_width() / 2, m), ha="center",
                                va="bottom", fontsize=7)
    top.axhline(threshold, color="grey", lw=0.8, ls=":")
    top.set_yscale("log")
    top.set_ylabel(f"{metric} [{METRIC_UNITS[metric]}]")
    top.legend()
    bottom.set_yscale("log")
    bottom.set_ylabel("rms command [mm]")
    bottom.set_xticks(x, names, rotation=20, ha="right", fontsize=8)
    return fig


def distribution(plt, scenarios, members, results, metric, threshold):
    """The empirical distribution of the metric per scenario and law; diverged members are on
    their curve as x (with their figure; one with no figure keeps the curve below 1)."""
    values_of = _metric_values(results, metric)
    diverged = results.columns["diverged"]
    colours = _colours(plt, scenarios)
    fig, ax = plt.subplots(figsize=(7.5, 4.6), constrained_layout=True)
    for (scenario, controller), indices in _groups(scenarios, members).items():
        idx = np.array(indices)
        order = np.argsort(values_of[idx], kind="stable")
        values, lost = values_of[idx][order], diverged[idx][order]
        share = np.arange(1, len(values) + 1) / len(values)
        finite = np.isfinite(values)
        label = f"{scenario} {controller} (n = {len(values)}"
        label += f", {int(lost.sum())} diverged)" if lost.any() else ")"
        style = "-" if controller == "AFSMC" else "--"
        ax.step(values[finite], share[finite], where="post", ls=style, color=colours[scenario], label=label)
        marked = finite & lost
        if marked.any():
            ax.plot(values[marked], share[marked], "x", color=colours[scenario], ms=4)
    ax.axvline(threshold, color="grey", lw=0.8, ls=":")
    ax.set_xscale("log")
    ax.set_ylim(0.0, 1.02)
    ax.set_xlabel(f"{metric} [{METRIC_UNITS[metric]}]")
    ax.set_ylabel("share of members at or below")
    ax.legend(fontsize=7)
    ax.set_title(f"distribution of {metric} ({len(members)} members; x: diverged; dotted: {threshold:g})")
    return fig


def write_summary(path: Path, summary: dict) -> None:
    write_atomically(path, json.dumps(summary, indent=2, default=_json_default, allow_nan=False) + "\n")


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, tuple):
        return list(value)
    raise TypeError(f"not JSON: {value!r}")
