"""The offline closed loop: plant, AFSMC controller and reference stepped together (no ROS import).

Sample k at t_k = t0 + k T: the sensor hands out a measurement (the state at t_k with ideal
sensing; with a delay of d periods the one taken at t_{k-d}, answered against the reference at
its own stamp), the controller computes the command, the actuator holds it over [t_k, t_k + T]
while RK4 integrates the plant. The run has one row per sample, k = 0..n with n = duration / T,
so the last row is the state at t0 + duration. Rows hold the true state and the reference at t_k
(what the tracking metrics are about) beside the controller's command and signals.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from afsmc_controller.law import AfsmcController
from pendulum_sim.plant import PendulumPlant

from .scenario import Scenario

LOG = logging.getLogger(__name__)

#: the columns of trajectory.csv, in order
COLUMNS = ("t", "phi", "phi_dot", "phi_ref", "phi_dot_ref", "phi_ddot_ref", "delta_l", "s", "p_hat")
#: the columns of RunResult.measured: the measurement and the reference at its stamp
MEASURED_COLUMNS = ("step", "phi", "phi_dot", "phi_ref", "phi_dot_ref", "phi_ddot_ref")


@dataclass
class RunResult:
    """The trajectory of a run: `data[:, i]` is column COLUMNS[i], one row per control period."""

    scenario: Scenario
    duration: float
    data: np.ndarray
    #: the controller's other per-step signals beside COLUMNS (None without a controller):
    #: error, error_rate, gain, u_hat, u, f_hat (and delta_l_raw, the command before the output
    #: limits, where the law has them) of shape (rows,), P_hat of shape (rows, rules)
    signals: dict[str, np.ndarray] | None = None
    #: what the controller was given at each row (None without a controller): columns
    #: MEASURED_COLUMNS, step = -1 where the sensor handed out nothing, phi_dot NaN where the
    #: sensor measures no rate. With ideal sensing these equal the true state and reference.
    measured: np.ndarray | None = None

    def column(self, name: str) -> np.ndarray:
        return self.data[:, COLUMNS.index(name)]


def simulate(scenario: Scenario, duration: float | None = None) -> RunResult:
    """Run the scenario's closed loop for `duration` s (default: the scenario's) and return it."""
    duration = scenario.duration if duration is None else float(duration)
    timing = scenario.timing
    steps = timing.steps_for(duration)
    plant = PendulumPlant(scenario.plant)
    controller = (AfsmcController(scenario.controller, scenario.nominal)
                  if scenario.controller_enabled else None)
    reference = scenario.reference
    nan = math.nan
    rows = []
    outputs = []
    given = []
    for _ in range(steps + 1):
        t, phi, phi_dot = plant.state
        ref = reference.sample(t) if reference is not None else (nan, nan, nan)
        if controller is not None:
            measured = plant.measure()
            if measured is None:  # the sensor's delay line is still filling
                out = controller.hold(t)
                given.append((-1, nan, nan, nan, nan, nan))
            else:
                t_measured = timing.time(measured.step)
                ref_measured = ref if measured.step == plant.step_index else reference.sample(t_measured)
                out = controller.step(t_measured, measured.phi, measured.phi_dot, *ref_measured)
                rate = nan if measured.phi_dot is None else measured.phi_dot
                given.append((measured.step, measured.phi, rate, *ref_measured))
            plant.set_command(out.delta_l)
            outputs.append(out)
            rows.append((t, phi, phi_dot, *ref, out.delta_l, out.s, out.p_hat))
        else:
            rows.append((t, phi, phi_dot, *ref, 0.0, nan, nan))
        plant.update()
    LOG.debug("simulated %s: %d steps", scenario.name, steps)
    return RunResult(scenario, duration, np.array(rows, dtype=float), _signals(outputs),
                     np.array(given, dtype=float) if given else None)


def _signals(outputs: list) -> dict[str, np.ndarray] | None:
    if not outputs:
        return None
    names = [name for name in ("error", "error_rate", "gain", "u_hat", "u", "f_hat", "delta_l_raw")
             if hasattr(outputs[0], name)]
    signals = {name: np.array([getattr(out, name) for out in outputs], dtype=float) for name in names}
    signals["P_hat"] = np.array([out.adaptive_vector for out in outputs], dtype=float)
    return signals


def _rms(x: np.ndarray) -> float | None:
    return float(np.sqrt(np.mean(x * x))) if x.size else None


def compute_metrics(t: np.ndarray, phi: np.ndarray, phi_ref: np.ndarray, delta_l: np.ndarray,
                    window: tuple[float, float], control_period: float) -> dict:
    """Return the run's figures over the steady window [t0, t1] s.

    rms_tracking_error, max_tracking_error [rad] of e = phi - phi_ref over samples t0 <= t <= t1
    (null when there is no reference); rms_command [m] and control_energy = integral of
    delta_l^2 dt [m^2 s] over the commands held in [t0, t1), exact for the zero-order hold.
    """
    t0, t1 = window
    tolerance = 1e-9 * control_period
    tracked = (t >= t0 - tolerance) & (t <= t1 + tolerance)
    held = (t >= t0 - tolerance) & (t < t1 - tolerance)
    error = (phi - phi_ref)[tracked]
    has_reference = error.size > 0 and bool(np.all(np.isfinite(error)))
    commands = delta_l[held]
    return {
        "rms_tracking_error": _rms(error) if has_reference else None,
        "max_tracking_error": float(np.max(np.abs(error))) if has_reference else None,
        "rms_command": _rms(commands),
        "control_energy": float(np.sum(commands * commands) * control_period),
        "window": [float(t0), float(t1)],
    }


def run_metrics(result: RunResult) -> dict:
    """`compute_metrics` of a simulated run over its scenario's steady window."""
    return compute_metrics(result.column("t"), result.column("phi"), result.column("phi_ref"),
                           result.column("delta_l"), result.scenario.window(result.duration),
                           result.scenario.timing.control_period)


def write_trajectory(path: Path, data: np.ndarray) -> None:
    """Write rows as CSV with the header COLUMNS; floats round-trip exactly (17 digits)."""
    tmp = path.with_name(path.name + ".partial")
    np.savetxt(tmp, data, fmt="%.17g", delimiter=",", header=",".join(COLUMNS), comments="")
    tmp.replace(path)


def write_metrics(path: Path, metrics: dict) -> None:
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text(json.dumps(metrics, indent=2) + "\n")
    tmp.replace(path)


def read_trajectory(path: Path) -> dict[str, np.ndarray]:
    """Read a trajectory.csv back as {column: array}."""
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    header = Path(path).read_text().splitlines()[0].split(",")
    return {name: data[:, i] for i, name in enumerate(header)}
