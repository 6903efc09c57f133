"""The closed loop of many members of one scenario at once, on the batch engine (no ROS import).

`run_members` steps BatchPendulumPlant, BatchAfsmcController and the scenario's reference
together exactly as `pendulum_experiment.closed_loop.simulate` steps their scalar twins (sample k at
t_k: the command from the state at t_k, held over [t_k, t_k + T] by the actuator while RK4
integrates), with the same arithmetic, so each member's figures are those `simulate` gives for
that member's scenario (`study.member_spec`). It keeps no trajectory: the metrics of
`closed_loop.compute_metrics` are accumulated over the steady window as the run goes.

A member is marked
    diverged   its state became non-finite, or its tracking error in the steady window exceeded
               `divergence_bound` [rad] (it lost the orbit),
and counted (over the whole run)
    limited_steps    steps whose command the controller's output limits clipped (its adaptation
                     frozen),
    saturated_steps  steps whose command lay beyond the actuator's range,
    rejected_steps   steps whose measurement or law was not finite (the last command held).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from afsmc_controller.law import BatchAfsmcController
from pendulum_experiment.scenario import Scenario
from pendulum_sim.plant import BatchPendulumPlant

from .study import EnsembleError, Member, member_parts

#: the metrics of metrics.json, then the member's marks, as run_members returns them
METRICS = ("rms_tracking_error", "max_tracking_error", "rms_command", "control_energy")
MARKS = ("diverged", "limited_steps", "saturated_steps", "rejected_steps")
#: a member whose tracking error leaves this band in the steady window has lost the orbit [rad]
DIVERGENCE_BOUND = 1.0


def check_scenario(scenario: Scenario) -> None:
    """Raise EnsembleError unless the batch engine runs `scenario` as `simulate` does."""
    if not scenario.controller_enabled or scenario.reference is None:
        raise EnsembleError(f"scenario {scenario.name}: an ensemble needs a controller and a reference")
    if not scenario.plant.sensor.ideal:
        raise EnsembleError(f"scenario {scenario.name}: the batch engine runs ideal sensing only "
                            f"(this one has the sensor {scenario.plant.sensor.as_dict()})")


@dataclass
class MemberResults:
    """Per member (arrays of shape (N,)): the METRICS (NaN where simulate gives null) and MARKS."""

    columns: dict[str, np.ndarray]

    def __len__(self) -> int:
        return len(next(iter(self.columns.values())))

    @staticmethod
    def concatenate(parts: Sequence[MemberResults]) -> MemberResults:
        return MemberResults({name: np.concatenate([p.columns[name] for p in parts])
                              for name in parts[0].columns})


class _SteadyFigures:
    """The metrics of `compute_metrics` accumulated step by step over the steady window
    [t0, t1]: tracking error over samples t0 <= t <= t1, commands over t0 <= t < t1."""

    def __init__(self, n: int, window: tuple[float, float], control_period: float) -> None:
        self.t0, self.t1 = window
        self.tolerance = 1e-9 * control_period
        self.control_period = control_period
        self.square_error = np.zeros(n)
        self.max_error = np.zeros(n)
        self.error_finite = np.ones(n, dtype=bool)
        self.square_command = np.zeros(n)
        self.tracked = self.held = 0

    def add(self, t: float, error: np.ndarray, delta_l: np.ndarray) -> None:
        """Count sample t [s]: its tracking error phi - phi_d [rad] and command delta_l [m]."""
        t0, t1, tolerance = self.t0, self.t1, self.tolerance
        if t0 - tolerance <= t <= t1 + tolerance:
            self.error_finite &= np.isfinite(error)
            self.square_error += error * error
            np.maximum(self.max_error, np.abs(error), out=self.max_error)
            self.tracked += 1
        if t0 - tolerance <= t < t1 - tolerance:
            self.square_command += delta_l * delta_l
            self.held += 1

    def columns(self, state_finite: np.ndarray, divergence_bound: float) -> dict[str, np.ndarray]:
        """METRICS (NaN where simulate gives null) and the `diverged` mark."""
        n = len(self.square_error)
        has_reference = self.error_finite if self.tracked else np.zeros(n, dtype=bool)
        nan = np.full(n, np.nan)
        return {
            "rms_tracking_error": np.where(has_reference,
                                           np.sqrt(self.square_error / max(self.tracked, 1)), nan),
            "max_tracking_error": np.where(has_reference, self.max_error, nan),
            "rms_command": np.sqrt(self.square_command / self.held) if self.held else nan,
            "control_energy": self.square_command * self.control_period,
            "diverged": (~state_finite | (bool(self.tracked) & ~self.error_finite)
                         | (self.max_error > divergence_bound)),
        }


def _batch(scenario: Scenario, members: Sequence[Member]
           ) -> tuple[BatchPendulumPlant, BatchAfsmcController]:
    """The batch plant and controller of `members`, each with its own settings."""
    parts = [member_parts(scenario, member.settings) for member in members]
    n = len(parts)
    plant = BatchPendulumPlant([p[0] for p in parts], np.tile(scenario.plant.initial_state, (n, 1)),
                               [p[1] for p in parts], scenario.timing, [p[3] for p in parts])
    return plant, BatchAfsmcController(n, [p[2] for p in parts], scenario.nominal)


def run_members(scenario: Scenario, members: Sequence[Member], duration: float | None = None,
                divergence_bound: float = DIVERGENCE_BOUND,
                progress: Callable[[int], None] | None = None,
                progress_every: int = 250) -> MemberResults:
    """Run `members` (all of `scenario`) for `duration` s (default: the scenario's) as one batch.

    `progress(k)` is told every `progress_every` control periods how many member-steps were
    done since it was last told.
    """
    check_scenario(scenario)
    if not members:
        raise EnsembleError("no members to run")
    duration = scenario.duration if duration is None else float(duration)
    plant, controller = _batch(scenario, members)
    n = plant.size
    timing = scenario.timing
    steps = timing.steps_for(duration)
    reference = scenario.reference
    figures = _SteadyFigures(n, scenario.window(duration), timing.control_period)
    limited = np.zeros(n, dtype=np.int64)
    saturated = np.zeros(n, dtype=np.int64)
    reported = 0
    with np.errstate(all="ignore"):  # a diverging member overflows; it is marked, not stopped
        for k in range(steps + 1):
            t = plant.time
            phi_d, phi_dot_d, phi_ddot_d = reference.sample(t)
            out = controller.step(t, plant.phi, plant.phi_dot, phi_d, phi_dot_d, phi_ddot_d)
            delta_l = out["delta_l"]
            limited += out["limited"]
            if plant.actuator is not None:
                saturated += plant.actuator.saturated(delta_l)
            figures.add(t, plant.phi - phi_d, delta_l)
            if k == steps:
                break
            plant.set_command(delta_l)
            plant.update()
            if progress is not None and (k + 1) % progress_every == 0:
                progress(n * (k + 1 - reported))
                reported = k + 1
        if progress is not None and steps > reported:
            progress(n * (steps - reported))
        state_finite = np.isfinite(plant.phi) & np.isfinite(plant.phi_dot)
        columns = {**figures.columns(state_finite, divergence_bound),
                   "limited_steps": limited, "saturated_steps": saturated,
                   "rejected_steps": controller.rejected.copy()}
    return MemberResults(columns)
