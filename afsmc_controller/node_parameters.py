"""The parameter table of the afsmc_controller node (no ROS import): what the node declares,
what docs/nodes.md and config/afsmc_controller.yaml are generated from, and the AfsmcConfig it
builds."""

from __future__ import annotations

from typing import Any

from afsmc_common import contract
from afsmc_common.parameters import (
    AUTOSTART_SPEC,
    ParameterSpec,
    check_finite,
    cpu_latency_spec,
    declared_fields,
    pin_cpu_spec,
    realtime_priority_spec,
    specs_of,
    values_of,
)
from pendulum_sim.model import PendulumParameters

from .law import AfsmcConfig
from .reference_supervisor import ReferenceBounds

#: joint_states_reliability: how the measurements are subscribed
RELIABILITIES = ("best_effort", "reliable")
#: the watchdog_timeout range [s]: its checks run at ten times its rate (at most 1 kHz), and a
#: controller that waits longer than this for a sample is no safeguard
WATCHDOG_RANGE = (0.01, 30.0)

_BOUNDS = ReferenceBounds()

GAIN_NAMES = tuple(name for name, _, _ in declared_fields(AfsmcConfig))
PARAMETERS: tuple[ParameterSpec, ...] = (
    *specs_of(AfsmcConfig),
    *specs_of(PendulumParameters, "nominal.",
              "nominal {} (Eq. 1), for f_hat and h_hat", read_only=True),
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
    ParameterSpec("wait_for_command_subscribers", "int", 0, "",
                  "no measurement is answered until this many subscriptions have met command (>= 0; "
                  "the plant's, and a launcher's recorders), so that no command of the run goes "
                  "unheard (the plant re-sends its first sample until it is answered)",
                  minimum=0, maximum=100, read_only=True),
    ParameterSpec("wait_for_state_subscribers", "int", 0, "",
                  "likewise for controller_state (>= 0; a launcher that records the run counts its "
                  "recorders)", minimum=0, maximum=100, read_only=True),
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
    cpu_latency_spec(),
    AUTOSTART_SPEC,
)


def config_from(values: dict) -> AfsmcConfig:
    """Return the AfsmcConfig of the gain parameters in `values` (ValueError if invalid)."""
    check_finite({name: values[name] for name in GAIN_NAMES})
    return AfsmcConfig(**{name: values[name] for name in GAIN_NAMES})


def controller_parameters(config: AfsmcConfig, nominal: PendulumParameters) -> dict[str, Any]:
    """Return the parameter values of the law `config` and the nominal model `nominal`, the
    inverse of `config_from` (and of the nominal.* parameters the node builds f_hat from)."""
    return {**values_of(config), **values_of(nominal, "nominal.")}


def check_watchdog(watchdog_timeout: float, control_period: float) -> None:
    """ValueError unless WATCHDOG_RANGE holds watchdog_timeout and it spans 2 control periods."""
    low, high = WATCHDOG_RANGE
    if not low <= watchdog_timeout <= high:
        raise ValueError(f"watchdog_timeout must be in [{low}, {high}] s, got {watchdog_timeout}")
    if watchdog_timeout < 2.0 * control_period:
        raise ValueError(f"watchdog_timeout ({watchdog_timeout} s) must be at least 2 control "
                         f"periods ({2.0 * control_period} s)")
