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
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import chain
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
    #: what the controller was given at each row with a sensor model: columns
    #: MEASURED_COLUMNS, step = -1 where the sensor handed out nothing, phi_dot NaN where the
    #: sensor measures no rate. None without a controller, and with ideal sensing, where the
    #: controller was given the true state and the reference of each row.
    measured: np.ndarray | None = None

    def column(self, name: str) -> np.ndarray:
        return self.data[:, COLUMNS.index(name)]


def simulate(scenario: Scenario, duration: float | None = None) -> RunResult:
    """Run the scenario's closed loop for `duration` s (default: the scenario's) and return it."""
    duration = scenario.duration if duration is None else float(duration)
    steps = scenario.timing.steps_for(duration)
    plant = PendulumPlant(scenario.plant)
    trace = _Trace()
    if not scenario.controller_enabled:
        _free_run(scenario, plant, steps, trace)
    elif scenario.plant.sensor.ideal:
        _ideal_run(scenario, plant, steps, trace)
    else:
        _instrumented_run(scenario, plant, steps, trace)
    LOG.debug("simulated %s: %d steps", scenario.name, steps)
    return trace.result(scenario, duration)


#: steps whose rows and controller outputs are turned into arrays at once (their Python objects
#: are then freed and their memory reused: a long run touches little new memory)
_TRACE_BLOCK = 1000


class _Trace:
    """The rows, controller outputs and what the controller was given, step by step; every
    _TRACE_BLOCK steps turned into arrays."""

    def __init__(self) -> None:
        self.rows: list[tuple] = []
        self.outputs: list = []
        self.given: list[tuple] = []
        self._blocks: list[tuple[np.ndarray, dict | None, np.ndarray | None]] = []

    def flush(self) -> None:
        if self.rows:
            self._blocks.append((_float_rows(self.rows), _signals(self.outputs),
                                 np.array(self.given, dtype=float) if self.given else None))
            self.rows.clear()
            self.outputs.clear()
            self.given.clear()

    def result(self, scenario: Scenario, duration: float) -> RunResult:
        self.flush()
        data = np.concatenate([block[0] for block in self._blocks])
        parts = [block[1] for block in self._blocks if block[1] is not None]
        signals = ({name: np.concatenate([part[name] for part in parts]) for name in parts[0]}
                   if parts else None)
        given = [block[2] for block in self._blocks if block[2] is not None]
        return RunResult(scenario, duration, data, signals, np.concatenate(given) if given else None)


def _sampler(scenario: Scenario):
    """The reference's `sample(t)`, NaNs without a reference."""
    if scenario.reference is not None:
        return scenario.reference.sample
    no_reference = (math.nan,) * 3
    return lambda t: no_reference


def _free_run(scenario: Scenario, plant: PendulumPlant, steps: int, trace: _Trace) -> None:
    """The rows of `steps` periods of the plant without a controller (zero command)."""
    time_of, sample = scenario.timing.time, _sampler(scenario)
    nan = math.nan
    rows = trace.rows
    for k in range(steps + 1):
        t = time_of(k)  # plant.time: the plant is at step k
        rows.append((t, plant.phi, plant.phi_dot, *sample(t), 0.0, nan, nan))
        plant.update()
        if len(rows) == _TRACE_BLOCK:
            trace.flush()


def _ideal_run(scenario: Scenario, plant: PendulumPlant, steps: int, trace: _Trace) -> None:
    """Trace `steps` closed-loop periods with ideal sensing: the controller is given the true
    state at t_k and the reference at t_k (the rows)."""
    time_of, sample = scenario.timing.time, _sampler(scenario)
    controller = AfsmcController(scenario.controller, scenario.nominal)
    law, set_command, update = controller.step, plant.set_command, plant.update
    rows, outputs = trace.rows, trace.outputs
    t = time_of(0)
    for _ in range(steps + 1):  # the plant is at step k, at t = time_of(k)
        phi_d, phi_dot_d, phi_ddot_d = sample(t)
        phi, phi_dot = plant.phi, plant.phi_dot
        out = law(t, phi, phi_dot, phi_d, phi_dot_d, phi_ddot_d)
        delta_l = out.delta_l
        set_command(delta_l)
        outputs.append(out)
        rows.append((t, phi, phi_dot, phi_d, phi_dot_d, phi_ddot_d, delta_l, out.s, out.p_hat))
        t = update()[0]  # time_of(k + 1)
        if len(rows) == _TRACE_BLOCK:
            trace.flush()


def _instrumented_run(scenario: Scenario, plant: PendulumPlant, steps: int, trace: _Trace) -> None:
    """Trace `steps` closed-loop periods with the scenario's sensor model (noise,
    quantisation, delay, angle only), and what the controller was given."""
    time_of, sample = scenario.timing.time, _sampler(scenario)
    controller = AfsmcController(scenario.controller, scenario.nominal)
    measure, set_command, update = plant.measure, plant.set_command, plant.update
    law, hold = controller.step, controller.hold
    nan = math.nan
    rows, outputs, given = trace.rows, trace.outputs, trace.given
    for k in range(steps + 1):
        t = time_of(k)  # plant.time: the plant is at step k
        ref = sample(t)
        measured = measure()
        if measured is None:  # the sensor's delay line is still filling
            out = hold(t)
            given.append((-1, nan, nan, nan, nan, nan))
        else:
            if measured.step == k:
                t_measured, ref_measured = t, ref
            else:  # a delayed measurement, answered against the reference at its own stamp
                t_measured = time_of(measured.step)
                ref_measured = sample(t_measured)
            out = law(t_measured, measured.phi, measured.phi_dot, *ref_measured)
            rate = nan if measured.phi_dot is None else measured.phi_dot
            given.append((measured.step, measured.phi, rate, *ref_measured))
        set_command(out.delta_l)
        outputs.append(out)
        rows.append((t, plant.phi, plant.phi_dot, *ref, out.delta_l, out.s, out.p_hat))
        update()
        if len(rows) == _TRACE_BLOCK:
            trace.flush()


#: the controller's per-step signals RunResult.signals keeps beside COLUMNS
_SIGNALS = ("error", "error_rate", "gain", "u_hat", "u", "f_hat", "delta_l_raw")


def _float_rows(rows: Sequence[Sequence[float]]) -> np.ndarray:
    """np.array(rows, dtype=float) of rows of equal length, read value by value (np.fromiter:
    no search for the nested sequences' shape)."""
    count = len(rows)
    return np.fromiter(chain.from_iterable(rows), float, count * len(rows[0])).reshape(count, -1)


def _signals(outputs: list) -> dict[str, np.ndarray] | None:
    if not outputs:
        return None
    fields = type(outputs[0])._fields
    columns = dict(zip(fields, zip(*outputs)))
    count = len(outputs)
    signals = {name: np.fromiter(columns[name], float, count) for name in _SIGNALS if name in columns}
    signals["P_hat"] = _float_rows(columns["adaptive_vector"])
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


#: rows of trajectory.csv formatted in one `%` operation (bounds the text held at once)
_CSV_BLOCK_ROWS = 10_000


def write_trajectory(path: Path, data: np.ndarray) -> None:
    """Write rows as CSV with the header COLUMNS; floats round-trip exactly (17 digits).

    The text is that of `np.savetxt(fmt="%.17g", delimiter=",")`, formatted a block of rows
    per `%` operation on Python floats rather than row by row on numpy scalars."""
    tmp = path.with_name(path.name + ".partial")
    data = np.asarray(data, dtype=float)
    if data.ndim == 1:  # one value per row, as savetxt writes it
        data = data[:, None]
    row = ",".join(["%.17g"] * data.shape[1]) + "\n"
    with open(tmp, "w", encoding="ascii") as file:
        file.write(",".join(COLUMNS) + "\n")
        for first in range(0, len(data), _CSV_BLOCK_ROWS):
            block = data[first:first + _CSV_BLOCK_ROWS]
            file.write((row * len(block)) % tuple(block.ravel().tolist()))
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
