"""The parameter table of the afsmc_controller node (no ROS import): what the node declares,
what docs/nodes.md and config/afsmc_controller.yaml are generated from, and the AfsmcConfig it
builds."""

from __future__ import annotations

from dataclasses import fields

from afsmc_common import contract
from afsmc_common.parameters import (
    AUTOSTART_SPEC,
    ParameterSpec,
    check_finite,
    pin_cpu_spec,
    realtime_priority_spec,
)
from pendulum_sim.model import PendulumParameters

from .law import AfsmcConfig
from .reference_supervisor import ReferenceBounds

#: joint_states_reliability: how the measurements are subscribed
RELIABILITIES = ("best_effort", "reliable")
#: the watchdog_timeout range [s]: its checks run at ten times its rate (at most 1 kHz), and a
#: controller that waits longer than this for a sample is no safeguard
WATCHDOG_RANGE = (0.01, 30.0)

_DEFAULTS = AfsmcConfig()
_BOUNDS = ReferenceBounds()
#: AfsmcConfig field -> (unit, description); every field is declared as a parameter
_GAIN_TEXT = {
    "surface_slope": ("1/s", "lambda of the sliding variable s = e_dot + lambda e (> 0)"),
    "reaching_rate": ("rad/s^2", "eta of the sliding condition 1/2 d(s^2)/dt <= -eta |s| (> 0)"),
    "adaptation_rate": ("1/s", "gamma of the adaptation law dP_hat/dt = gamma s Psi(s) (> 0)"),
    "gain_margin": ("", "H, bound of h_hat/h in [1/H, H] (>= 1)"),
    "boundary_layer": ("rad/s", "thickness of the saturation sat(s / boundary_layer) (> 0)"),
    "uncertainty_bound": ("rad/s^2", "F of |f_hat - f| <= F (>= 0)"),
    "disturbance_bound": ("rad/s^2", "P of |p| <= P (>= 0)"),
    "centres": ("rad/s", "centres of the fuzzy sets over s (at least 2, strictly increasing)"),
    "projection_bound": ("rad/s^2", "bound of each |P_hat_r| (> 0)"),
    "fuzzy_enabled": ("", "false gives the baseline SMC (p_hat = 0, no adaptation)"),
    "control_period": ("s", "step of the adaptation law's integration (> 0, at most half of "
                            "watchdog_timeout)"),
    "output_limit": ("m", "range of the command, |delta_l| <= output_limit (> 0)"),
    "output_rate_limit": ("m/s", "bound of |d delta_l / dt| (>= 0, 0: no rate limit)"),
    "observer_bandwidth": ("rad/s", "bandwidth of the rate observer used when a measurement has "
                                    "no velocity (> 0, times control_period < 1)"),
}
#: what a gain's range cannot say (shown as its additional constraints)
_GAIN_CONSTRAINTS = {
    "centres": "at least 2 finite values, strictly increasing",
    "control_period": "at most watchdog_timeout / 2",
    "observer_bandwidth": "observer_bandwidth * control_period < 1",
}
_NOMINAL_UNITS = {"a": "m", "b": "m", "d": "m", "D": "m", "m": "kg", "I": "kg m^2", "k": "N/m",
                  "zeta": "kg m^2/s", "mu": "N m", "g": "m/s^2", "omega": "rad/s"}


def _gain_spec(name: str) -> ParameterSpec:
    default = getattr(_DEFAULTS, name)
    unit, description = _GAIN_TEXT.get(name, ("", f"AFSMC setting {name} (see AfsmcConfig)"))
    if isinstance(default, tuple):
        return ParameterSpec(name, "double_array", tuple(float(v) for v in default), unit,
                             description, constraints=_GAIN_CONSTRAINTS.get(name, ""))
    if isinstance(default, bool):
        return ParameterSpec(name, "bool", default, unit, description)
    lower, inclusive = AfsmcConfig.BOUNDS.get(name, (None, True))
    constraints = [] if lower is None else [f"finite, {'>=' if inclusive else '>'} {lower:g}"]
    if name in _GAIN_CONSTRAINTS:
        constraints.append(_GAIN_CONSTRAINTS[name])
    return ParameterSpec(name, "double", float(default), unit, description, minimum=lower,
                         maximum=AfsmcConfig.UPPER_BOUNDS.get(name),
                         constraints="; ".join(constraints))


GAIN_NAMES = tuple(f.name for f in fields(AfsmcConfig))
PARAMETERS: tuple[ParameterSpec, ...] = (
    *(_gain_spec(name) for name in GAIN_NAMES),
    *(ParameterSpec(f"nominal.{f.name}", "double", float(f.default), _NOMINAL_UNITS[f.name],
                    f"nominal model {f.name} of Eq. 1 that f_hat and h_hat are built from",
                    minimum=0.0, read_only=True)
      for f in fields(PendulumParameters)),
    ParameterSpec("joint_name", "string", contract.JOINT_NAME, "", "joint measured in joint_states",
                  read_only=True),
    ParameterSpec("actuator_name", "string", contract.ACTUATOR_NAME, "", "actuator named in command",
                  read_only=True),
    ParameterSpec("joint_states_reliability", "string", "best_effort", "",
                  "QoS reliability of the joint_states subscription: best_effort matches every "
                  "publisher (a driver's sensor-data QoS too) but a reliable writer then never "
                  "re-sends a lost sample; reliable matches reliable publishers only and loses "
                  "none (a lockstep simulation: bringup sets it)", read_only=True,
                  choices=RELIABILITIES),
    ParameterSpec("watchdog_timeout", "double", 0.05, "s",
                  "longest wall (steady-clock) time without an answered measurement before "
                  "delta_l = 0 is commanded at the control rate and the state is stale (at "
                  "least 2 control periods; checked every tenth of it); also how long a silent "
                  "joint_states publisher keeps its latch, and how far ahead of the last sample "
                  "a stamp may be on one time base",
                  minimum=WATCHDOG_RANGE[0], maximum=WATCHDOG_RANGE[1], read_only=True,
                  constraints="at least 2 control_period"),
    ParameterSpec("reference_phi_bound", "double", _BOUNDS.phi, "rad",
                  "a reference window with |phi_d| beyond this is rejected (> 0)",
                  minimum=0.0, read_only=True),
    ParameterSpec("reference_phi_dot_bound", "double", _BOUNDS.phi_dot, "rad/s",
                  "a reference window with |phi_dot_d| beyond this is rejected (> 0)",
                  minimum=0.0, read_only=True),
    ParameterSpec("reference_phi_ddot_bound", "double", _BOUNDS.phi_ddot, "rad/s^2",
                  "a reference window with |phi_ddot_d| beyond this is rejected (> 0)",
                  minimum=0.0, read_only=True),
    realtime_priority_spec(),
    pin_cpu_spec(),
    AUTOSTART_SPEC,
)


def config_from(values: dict) -> AfsmcConfig:
    """Return the AfsmcConfig of the gain parameters in `values` (ValueError if invalid)."""
    check_finite({name: values[name] for name in GAIN_NAMES})
    return AfsmcConfig(**{name: values[name] for name in GAIN_NAMES})


def check_watchdog(watchdog_timeout: float, control_period: float) -> None:
    """ValueError unless WATCHDOG_RANGE holds watchdog_timeout and it spans 2 control periods."""
    low, high = WATCHDOG_RANGE
    if not low <= watchdog_timeout <= high:
        raise ValueError(f"watchdog_timeout must be in [{low}, {high}] s, got {watchdog_timeout}")
    if watchdog_timeout < 2.0 * control_period:
        raise ValueError(f"watchdog_timeout ({watchdog_timeout} s) must be at least 2 control "
                         f"periods ({2.0 * control_period} s)")
