"""The adaptive fuzzy sliding mode control law of Eqs. (3), (4), (6) of the paper (no ROS import).

For phi_ddot = f + h u + p, tracking phi_d:

    e = phi - phi_d,  s = e_dot + lambda e                                  (sliding variable)
    p_hat = P_hat^T Psi(s)                                                  (TSK output, Eq. (6))
    u_hat = h_hat^-1 (-f_hat - p_hat + phi_ddot_d - lambda e_dot)           (equivalent control)
    K = H h_hat^-1 (eta + |p_hat| + P + F) + (H - 1) |u_hat|               (gain, Eq. (4))
    u = u_hat - K sat(s / boundary_layer)                                   (Eq. (3), sgn -> sat)
    dP_hat/dt = adaptation_rate s Psi(s), each |P_hat_r| <= projection_bound  (adaptation law)

The gain K makes the sliding condition 1/2 d(s^2)/dt <= -eta |s| hold (Eq. (5)); the sliding
variable and the adaptation law are written inline in the paper, without numbers.

and the command sent to the string actuator is delta_l = -u [m].

`AfsmcController` is one loop on plain floats; `BatchAfsmcController` runs N loops on numpy
arrays with the same arithmetic. With `fuzzy_enabled=False` the same law, with p_hat = 0 and no
adaptation, is the baseline SMC.

The defaults that the paper leaves open, and why:

* boundary_layer = 1.0 rad/s. Inside |s| < boundary_layer the s dynamics are
  s_dot = (f - f_hat) + p - p_hat - h K s / boundary_layer, a first-order loop of bandwidth
  (eta + |p_hat| + P + F) / boundary_layer = 6 rad/s: far below the 1 kHz control rate (the
  sampled loop is stable up to 2 / control_period) and the 1 ms measurement delay of a rig, so it
  does not chatter, and well above the 1 Hz orbits. The price is a steady |s| of up to
  boundary_layer * |uncertainty| / (h K), which is the residual the adaptive term removes.
* uncertainty_bound F = 3.0 rad/s^2 and disturbance_bound P = 2.5 rad/s^2 (Assumptions 1 and
  3): the default uncertain scenario mismatches the dry friction, damping and mass, a few
  rad/s^2 along the orbits, and adds p(t) of at most 2.5 rad/s^2.
* centres (-2, -1, -0.5, 0, 0.5, 1, 2) rad/s: the sets are dense where s lives in steady state
  (inside the boundary layer) and the shoulders cover every s beyond.
* projection_bound = 20 rad/s^2 on each |P_hat_r|: several times the uncertainty the scenarios
  carry, so the projection never shapes a healthy run, but a fault (a broken sensor, a jammed
  actuator) cannot wind the adaptive vector up without limit.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, fields, replace
from types import SimpleNamespace
from typing import Any, NamedTuple

import numpy as np

from afsmc_common.parameters import check_bounds, parameter
from pendulum_sim.model import (
    ARRAY_MATH,
    MathBackend,
    ModelCoefficients,
    PendulumParameters,
    drift,
    drift_function,
)

from .estimation import VelocityObserver
from .fuzzy import (
    CENTRE_BOUND,
    FuzzyPartition,
    adaptation_step,
    clip_scalar,
    tsk_output,
    validate_centres,
)

DEFAULT_CENTRES = (-2.0, -1.0, -0.5, 0.0, 0.5, 1.0, 2.0)


@dataclass(frozen=True)
class AfsmcConfig:
    """Parameters of the AFSMC law, each declared with its unit, meaning and bounds.

    The upper bounds are the largest values that still mean something on this loop: far beyond
    any tuning (lambda 1e4 1/s is ten times a 1 kHz loop's bandwidth, kept for studies of where
    the sampled loop fails; bounds of 1e4 rad/s^2 are about 100 times the pendulum's own drift
    along its orbits), so that a typo or a hostile live change is refused instead of saturating
    the output. output_limit has none: a limit beyond the actuator's reach is no limit, which is
    what an unbounded study wants. The paper's gamma is adaptation_rate = 1; gain_margin H = 1
    means h_hat = h. While the output is limited (range or rate) the adaptation is frozen
    (anti-windup).
    """

    surface_slope: float = parameter(10.0, "1/s", "lambda of the sliding variable s = e_dot + lambda e",
                                     minimum=0.0, above=True, maximum=1.0e4, read_only=False)
    reaching_rate: float = parameter(0.5, "rad/s^2", "eta of the sliding condition 1/2 d(s^2)/dt "
                                     "<= -eta |s| (Eq. 5)", minimum=0.0, above=True, maximum=1.0e4,
                                     read_only=False)
    adaptation_rate: float = parameter(1.0, "1/s", "gamma of the adaptation law dP_hat/dt = "
                                       "gamma s Psi(s)", minimum=0.0, above=True, maximum=1.0e4,
                                       read_only=False)
    gain_margin: float = parameter(1.0, "", "H, bound of h_hat/h in [1/H, H]", minimum=1.0,
                                   maximum=100.0, read_only=False)
    boundary_layer: float = parameter(1.0, "rad/s", "thickness of the saturation "
                                      "sat(s / boundary_layer)", minimum=0.0, above=True,
                                      maximum=1.0e3, read_only=False)
    uncertainty_bound: float = parameter(3.0, "rad/s^2", "F of |f_hat - f| <= F (Assumption 1)",
                                         minimum=0.0, maximum=1.0e4, read_only=False)
    disturbance_bound: float = parameter(2.5, "rad/s^2", "P of |p| <= P (Assumption 3)",
                                         minimum=0.0, maximum=1.0e4, read_only=False)
    centres: tuple[float, ...] = parameter(
        DEFAULT_CENTRES, "rad/s", f"centres of the fuzzy sets over s (at least 2, strictly "
        f"increasing, each within +-{CENTRE_BOUND:g} rad/s)", read_only=False,
        constraints=f"at least 2 finite values, strictly increasing, each within "
                    f"+-{CENTRE_BOUND:g}")
    projection_bound: float = parameter(20.0, "rad/s^2", "bound of each |P_hat_r|", minimum=0.0,
                                        above=True, maximum=1.0e4, read_only=False)
    fuzzy_enabled: bool = parameter(True, "", "false gives the baseline SMC (p_hat = 0, no "
                                    "adaptation)", read_only=False)
    control_period: float = parameter(1.0e-3, "s", "step of the adaptation law's integration, "
                                      "at most half of watchdog_timeout", minimum=0.0, above=True,
                                      maximum=1.0, read_only=False,
                                      constraints="at most watchdog_timeout / 2")
    output_limit: float = parameter(1.0, "m", "range of the command, |delta_l| <= output_limit",
                                    minimum=0.0, above=True, read_only=False)
    output_rate_limit: float = parameter(0.0, "m/s", "bound of |d delta_l / dt| (0: no rate limit)",
                                         minimum=0.0, maximum=1.0e3, read_only=False)
    observer_bandwidth: float = parameter(
        100.0, "rad/s", "bandwidth of the rate observer used when a measurement has no velocity "
        "(estimation.VelocityObserver), times control_period < 1", minimum=0.0, above=True,
        maximum=1.0e5, read_only=False, constraints="observer_bandwidth * control_period < 1")

    def __post_init__(self) -> None:
        check_bounds(self, "controller parameter")
        if not isinstance(self.fuzzy_enabled, bool):
            raise TypeError(f"fuzzy_enabled must be true or false, got {self.fuzzy_enabled!r}")
        object.__setattr__(self, "centres", validate_centres(self.centres))
        if self.observer_bandwidth * self.control_period >= 1.0:
            raise ValueError(f"observer_bandwidth {self.observer_bandwidth} rad/s is too high for a "
                             f"control_period of {self.control_period} s (need their product < 1)")

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any] | None = None,
                     base: AfsmcConfig | None = None) -> AfsmcConfig:
        """Return `base` (default: the defaults) with `values` set; unknown names raise ValueError."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values or {}) - known)
        if unknown:
            raise ValueError(f"unknown controller parameter(s) {unknown}; known: {sorted(known)}")
        return replace(base if base is not None else cls(), **dict(values or {}))

    def as_dict(self) -> dict[str, Any]:
        values = asdict(self)
        values["centres"] = list(self.centres)
        return values


class ControlOutput(NamedTuple):
    """One step of the law: the command and every internal signal (units of Eq. 2).

    delta_l [m]: the command after the output limits; delta_l_raw = -u [m] before them;
    u, u_hat, gain [m]; error [rad], error_rate [rad/s], s [rad/s]; f_hat, p_hat [rad/s^2];
    adaptive_vector P_hat [rad/s^2] after this step's update; phi_dot [rad/s] the rate used
    (measured or estimated); limited: the output was clipped (adaptation frozen); accepted:
    False when the input was not finite (then the previous command is held, nothing updated).
    """

    t: float
    delta_l: float
    u: float
    u_hat: float
    gain: float
    s: float
    error: float
    error_rate: float
    f_hat: float
    p_hat: float
    adaptive_vector: tuple[float, ...]
    delta_l_raw: float = math.nan
    phi_dot: float = math.nan
    limited: bool = False
    accepted: bool = True


def sliding_surface(error: Any, error_rate: Any, surface_slope: float) -> Any:
    """Return s = e_dot + lambda e [rad/s] (the sliding variable of the paper)."""
    return error_rate + surface_slope * error


def equivalent_control(f_hat: Any, p_hat: Any, phi_ddot_d: Any, error_rate: Any,
                       surface_slope: float, h_hat: float) -> Any:
    """Return u_hat = h_hat^-1 (-f_hat - p_hat + phi_ddot_d - lambda e_dot) [m]."""
    return (-f_hat - p_hat + phi_ddot_d - surface_slope * error_rate) / h_hat


def switching_gain(p_hat: Any, u_hat: Any, config: AfsmcConfig, h_hat: float) -> Any:
    """Return K = H h_hat^-1 (eta + |p_hat| + P + F) + (H - 1) |u_hat| [m] (Eq. (4))."""
    H = config.gain_margin
    return (H / h_hat * (config.reaching_rate + abs(p_hat) + config.disturbance_bound
                         + config.uncertainty_bound)
            + (H - 1.0) * abs(u_hat))


def saturation(x: Any, clip: Callable[[Any, float, float], Any] = clip_scalar) -> Any:
    """Return sat(x) = x for |x| <= 1, sgn(x) beyond: the smooth stand-in for sgn(s) of Eq. (3)
    (`clip`: min/max on floats, np.clip on the batch path's arrays)."""
    return clip(x, -1.0, 1.0)


class AfsmcController:
    """One AFSMC loop on plain floats; `step` once per control period.

    `step` never raises on bad numbers: a non-finite input (or a law output that overflows)
    is rejected, the previous command is held and the state is left as it was, so a broken
    sensor cannot crash or wind up the loop. `rejected` counts such steps.
    """

    def __init__(self, config: AfsmcConfig | None = None,
                 nominal: PendulumParameters | None = None) -> None:
        self.nominal = nominal or PendulumParameters()
        self._coefficients = self.nominal.coefficients()
        self.h_hat = self._coefficients.input_gain
        #: f_hat(phi, phi_dot, t) of the nominal model (model.drift_function, made once)
        self._nominal_drift = drift_function(self._coefficients)
        self.configure(config or AfsmcConfig())
        self.reset()

    def configure(self, config: AfsmcConfig) -> None:
        """Change the parameters; takes effect in the next step. The adaptive vector is kept
        unless the number of rules changes (then it restarts from zero)."""
        old = getattr(self, "config", None)
        self.config = config
        self.partition = FuzzyPartition(config.centres)
        if old is None or len(old.centres) != len(config.centres):
            self.adaptive_vector = [0.0] * self.partition.size
        if old is None or (old.observer_bandwidth, old.control_period) != (
                config.observer_bandwidth, config.control_period):
            self.observer = VelocityObserver(config.observer_bandwidth, config.control_period,
                                             self._coefficients)

    def reset(self) -> None:
        """Restart the adaptation from P_hat = 0, the observer and the output from zero."""
        self.adaptive_vector = [0.0] * self.partition.size
        self.observer.reset()
        self.last_command = 0.0
        self.rejected = 0

    def hold(self, t: float) -> ControlOutput:
        """Return the output of a period without a usable measurement: the last command held,
        every internal signal NaN, nothing updated."""
        nan = math.nan
        held = self.last_command
        return ControlOutput(t, held, -held, nan, nan, nan, nan, nan, nan, nan,
                             tuple(self.adaptive_vector), held, nan, False, False)

    def _reject(self, t: float) -> ControlOutput:
        self.rejected += 1
        return self.hold(t)

    def step(self, t: float, phi: float, phi_dot: float | None,
             phi_d: float, phi_dot_d: float, phi_ddot_d: float) -> ControlOutput:
        """Return the command for the measurement (phi [rad], phi_dot [rad/s]) at time t [s]
        against the reference (phi_d [rad], phi_dot_d [rad/s], phi_ddot_d [rad/s^2]); then
        advance the adaptive vector by one control period.

        phi_dot None means the measurement has no rate: the observer estimates it from phi.
        """
        try:
            return self._step(t, phi, phi_dot, phi_d, phi_dot_d, phi_ddot_d)
        except (ValueError, OverflowError):  # e.g. cos of an absurd time: math domain error
            return self._reject(t)

    def _step(self, t: float, phi: float, phi_dot: float | None,
              phi_d: float, phi_dot_d: float, phi_ddot_d: float) -> ControlOutput:
        config = self.config
        if phi_dot is None:
            if not _all_finite(t, phi):
                return self._reject(t)
            phi_dot = self.observer.update(t, phi, -self.last_command)[1]
        if not _all_finite(t, phi, phi_dot, phi_d, phi_dot_d, phi_ddot_d):
            return self._reject(t)
        error = phi - phi_d
        error_rate = phi_dot - phi_dot_d
        s = sliding_surface(error, error_rate, config.surface_slope)
        P_hat = self.adaptive_vector
        if config.fuzzy_enabled:
            r, w = self.partition.bracket(s)
            p_hat = tsk_output(P_hat[r], P_hat[r + 1], w)
        else:
            p_hat = 0.0
        f_hat = self._nominal_drift(phi, phi_dot, t)
        u_hat = equivalent_control(f_hat, p_hat, phi_ddot_d, error_rate, config.surface_slope, self.h_hat)
        gain = switching_gain(p_hat, u_hat, config, self.h_hat)
        u = u_hat - gain * saturation(s / config.boundary_layer)
        if not math.isfinite(s + u):  # finite inputs can still overflow on the way
            return self._reject(t)
        delta_l = limit_output(-u, self.last_command, config)
        limited = delta_l != -u
        if config.fuzzy_enabled and not limited:
            increment = config.adaptation_rate * s * config.control_period
            P_hat[r], P_hat[r + 1] = adaptation_step(P_hat[r], P_hat[r + 1], w, increment,
                                                     config.projection_bound, clip_scalar)
        self.last_command = delta_l
        # the NamedTuple made by tuple.__new__ from all its fields in order, without its
        # Python-level __new__ (a third of a microsecond per control period)
        return tuple.__new__(ControlOutput, (t, delta_l, u, u_hat, gain, s, error, error_rate, f_hat,
                                             p_hat, tuple(P_hat), -u, phi_dot, limited, True))


def _all_finite(*values: Any) -> bool:
    """Return True when every value is a finite real number (and their sum does not overflow)."""
    try:
        return math.isfinite(sum(values))
    except (TypeError, OverflowError):
        return False


def limit_output(delta_l: float, previous: float, config: AfsmcConfig) -> float:
    """Return delta_l [m] clipped to the rate limit around `previous` and to the range limit."""
    if config.output_rate_limit > 0.0:
        step = config.output_rate_limit * config.control_period
        delta_l = clip_scalar(delta_l, previous - step, previous + step)
    return clip_scalar(delta_l, -config.output_limit, config.output_limit)


class BatchAfsmcController:
    """N AFSMC loops on numpy arrays of shape (N,), one nominal model for all.

    `config` is one AfsmcConfig for every loop or a sequence of N, one per loop (they may differ
    in every setting but the rule centres and the control period). Each loop does what
    `AfsmcController.step` does with ideal sensing, in the same arithmetic: a loop whose inputs
    are not finite (or whose law overflows) holds its last command and is counted in `rejected`;
    the output is limited in rate and range, and while it is limited the loop's adaptation is
    frozen.
    """

    #: settings that may differ from loop to loop (the others must be shared)
    PER_LOOP = ("surface_slope", "reaching_rate", "adaptation_rate", "gain_margin", "boundary_layer",
                "uncertainty_bound", "disturbance_bound", "projection_bound", "fuzzy_enabled",
                "output_limit", "output_rate_limit")

    def __init__(self, size: int, config: AfsmcConfig | Sequence[AfsmcConfig] | None = None,
                 nominal: PendulumParameters | None = None) -> None:
        self.size = int(size)
        configs = [config or AfsmcConfig()] if isinstance(config, (AfsmcConfig, type(None))) \
            else list(config)
        if len(configs) not in (1, self.size):
            raise ValueError(f"need one controller config or {self.size}, got {len(configs)}")
        self.config = configs[0]
        for other in configs[1:]:
            if (other.centres, other.control_period) != (self.config.centres, self.config.control_period):
                raise ValueError("the loops of a batch must share the rule centres and the control period")
        #: each PER_LOOP setting: a plain value where every loop has the same, else an array (N,)
        self.settings = SimpleNamespace(**{
            name: _shared_or_array([getattr(c, name) for c in configs]) for name in self.PER_LOOP})
        self.nominal = nominal or PendulumParameters()
        self._coefficients: ModelCoefficients = self.nominal.coefficients()
        self.h_hat = self._coefficients.input_gain
        self.partition = FuzzyPartition(self.config.centres)
        self._rows = np.arange(self.size)
        self.reset()

    def reset(self) -> None:
        """Restart every loop from P_hat = 0 and a zero command."""
        self.adaptive_vector = np.zeros((self.size, self.partition.size))
        self.last_command = np.zeros(self.size)
        self.rejected = np.zeros(self.size, dtype=np.int64)

    def step(self, t: float, phi: np.ndarray, phi_dot: np.ndarray,
             phi_d: Any, phi_dot_d: Any, phi_ddot_d: Any) -> dict[str, np.ndarray]:
        """`AfsmcController.step` for N loops; returns the signals as a dict of arrays: delta_l,
        u, u_hat, gain, s, p_hat, limited, accepted (NaN signals where a loop was rejected)."""
        settings = self.settings
        xp: MathBackend = ARRAY_MATH
        with np.errstate(all="ignore"):  # a diverging loop overflows; it is rejected below
            inputs_finite = np.isfinite(t + phi + phi_dot + phi_d + phi_dot_d + phi_ddot_d)
            error = phi - phi_d
            error_rate = phi_dot - phi_dot_d
            s = sliding_surface(error, error_rate, settings.surface_slope)
            P_hat = self.adaptive_vector
            fuzzy = settings.fuzzy_enabled
            rows = self._rows
            if fuzzy is False:
                p_hat = np.zeros(self.size)
            else:
                r, w = self.partition.bracket_batch(s)
                p_hat = tsk_output(P_hat[rows, r], P_hat[rows, r + 1], w)
                if fuzzy is not True:
                    p_hat = np.where(fuzzy, p_hat, 0.0)
            f_hat = drift(phi, phi_dot, t, self._coefficients, xp)
            u_hat = equivalent_control(f_hat, p_hat, phi_ddot_d, error_rate, settings.surface_slope,
                                       self.h_hat)
            gain = switching_gain(p_hat, u_hat, settings, self.h_hat)
            u = u_hat - gain * saturation(s / settings.boundary_layer, np.clip)
            accepted = inputs_finite & np.isfinite(s + u)
            delta_l = np.where(accepted, limit_output_batch(-u, self.last_command, settings,
                                                            self.config.control_period),
                               self.last_command)
        limited = accepted & (delta_l != -u)
        if fuzzy is not False:
            adapt = accepted & ~limited
            if fuzzy is not True:
                adapt &= fuzzy
            increment = settings.adaptation_rate * s * self.config.control_period
            low, high = P_hat[rows, r], P_hat[rows, r + 1]
            new_low, new_high = adaptation_step(low, high, w, increment, settings.projection_bound,
                                                np.clip)
            P_hat[rows, r] = np.where(adapt, new_low, low)
            P_hat[rows, r + 1] = np.where(adapt, new_high, high)
        self.rejected += ~accepted
        self.last_command = delta_l
        if not accepted.all():
            s, p_hat, u_hat, gain = (np.where(accepted, x, np.nan) for x in (s, p_hat, u_hat, gain))
            u = np.where(accepted, u, -delta_l)
        return {"delta_l": delta_l, "u": u, "u_hat": u_hat, "gain": gain, "s": s, "p_hat": p_hat,
                "limited": limited, "accepted": accepted}


def limit_output_batch(delta_l: np.ndarray, previous: np.ndarray, settings: Any,
                       control_period: float) -> np.ndarray:
    """`limit_output` for N loops: `settings.output_rate_limit` and `.output_limit` are plain
    values or arrays (N,) (a rate limit of 0 means none)."""
    rate_limit = settings.output_rate_limit
    if np.any(rate_limit > 0.0):
        step = rate_limit * control_period
        clipped = np.clip(delta_l, previous - step, previous + step)
        delta_l = clipped if np.all(rate_limit > 0.0) else np.where(rate_limit > 0.0, clipped, delta_l)
    return np.clip(delta_l, -settings.output_limit, settings.output_limit)


def _shared_or_array(values: list) -> Any:
    """Return the value all loops share, or the values as an array (N,) where they differ."""
    first = values[0]
    if all(value == first for value in values):
        return first
    return np.array(values, dtype=bool if isinstance(first, bool) else float)
