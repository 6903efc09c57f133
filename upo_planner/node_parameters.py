"""The parameter table of the orbit_reference node (no ROS import): what the node declares,
what docs/nodes.md and config/orbit_reference.yaml are generated from, and the options of the
reference it streams."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import yaml

from afsmc_common import contract
from afsmc_common.parameters import AUTOSTART_SPEC, ParameterSpec, declared_fields, specs_of

from .reference import REFERENCE_TYPES, GenericOrbit, ReferenceBounds, UpoOptions

#: where the windows' time comes from (time_source)
TIME_SOURCES = ("clock", "joint_states")
#: the parameters whose change switches the streamed reference live
LIVE_PARAMETERS = ("reference_type", "amplitude", "frequency", "catalog", "orbit", "options", "transition")

#: reference type -> the parameters of this node passed to its factory as options (declared on
#: the options' dataclass)
REFERENCE_OPTIONS: dict[str, tuple[str, ...]] = {
    kind: tuple(name for name, _, _ in declared_fields(options))
    for kind, options in (("generic_orbit", GenericOrbit), ("upo", UpoOptions))}

#: what every streamed sample is checked against (module docstring)
BOUNDS = ReferenceBounds()
#: the most points a window may have (window / sample_period + 1)
MAX_WINDOW_POINTS = 100_001
PARAMETERS: tuple[ParameterSpec, ...] = (
    ParameterSpec("reference_type", "string", "generic_orbit", "",
                  "kind of reference streamed", choices=tuple(sorted(REFERENCE_TYPES))),
    *specs_of(GenericOrbit),
    *specs_of(UpoOptions),
    ParameterSpec("options", "string", "", "",
                  "the reference's options as a YAML mapping (e.g. a switching schedule); when "
                  "set, they replace the typed options above"),
    ParameterSpec("transition", "double", 2.0, "s",
                  "blend time of a live switch (> 0): setting any reference parameter above "
                  "while the node runs switches to the new reference from the current time, "
                  "phi_d and its derivatives continuous", minimum=0.0, maximum=600.0,
                  constraints="> 0"),
    ParameterSpec("window", "double", 1.0, "s",
                  "length of each streamed window (> 0, a whole multiple of sample_period, "
                  f"at most {MAX_WINDOW_POINTS - 1} of them)",
                  minimum=0.0, maximum=60.0, read_only=True,
                  constraints=f"> 0, a whole multiple of sample_period, at most "
                              f"{MAX_WINDOW_POINTS - 1} sample periods"),
    ParameterSpec("publish_period", "double", 0.1, "s",
                  "ROS time between two windows (> 0)", minimum=0.0, maximum=60.0, read_only=True,
                  constraints="> 0"),
    ParameterSpec("sample_period", "double", 0.001, "s",
                  "time between two points of a window (> 0, whole nanoseconds)",
                  minimum=0.0, maximum=1.0, read_only=True,
                  constraints="> 0, a whole number of nanoseconds"),
    ParameterSpec("joint_name", "string", contract.JOINT_NAME, "", "joint the reference is for",
                  read_only=True),
    ParameterSpec("wait_for_subscribers", "int", 0, "",
                  "the first window waits until this many subscriptions have met the reference "
                  "publisher (>= 0; a launcher that records the run counts its recorder), so "
                  "that no window of the run goes unheard", minimum=0, read_only=True),
    ParameterSpec("clock_restart_after", "double", 2.0, "s",
                  "wall time without a /clock taken after which a /clock that went back is a "
                  "restart, streamed from (> 0); until then one behind the newest is ignored and "
                  "counted; more than the longest gap of the plant's /clock", minimum=0.0,
                  maximum=3600.0, constraints="> 0"),
    ParameterSpec("time_source", "string", "clock", "",
                  "where the windows' time comes from: clock (the ROS clock: /clock with "
                  "use_sim_time, else the system clock) or joint_states (the measurements' "
                  "stamps, for a rig whose driver publishes no /clock)", read_only=True,
                  choices=TIME_SOURCES),
    AUTOSTART_SPEC,
)


def reference_options(kind: str, values: dict) -> dict:
    """Return the options of reference `kind`: the `options` YAML mapping when it is set,
    else the typed parameters REFERENCE_OPTIONS names for the kind."""
    if values["options"].strip():
        try:
            options = yaml.safe_load(values["options"])
        except yaml.YAMLError as error:
            raise ValueError(f"options is not YAML: {error}") from None
        if not isinstance(options, dict) or "type" in options:
            raise ValueError(f"options must be a YAML mapping without 'type', got {values['options']!r}")
        return options
    return {name: values[name] for name in REFERENCE_OPTIONS.get(kind, ())}


def reference_parameters(spec: Mapping[str, Any]) -> dict[str, Any]:
    """Return the parameter values of the reference `spec` ({type: kind, **options}, as a
    scenario states it), the inverse of the node's reference_type and `reference_options`:
    reference_type and the typed options. ValueError for a type whose options this node takes
    only as the YAML `options`."""
    options = dict(spec)
    kind = str(options.pop("type"))
    if kind not in REFERENCE_OPTIONS:
        raise ValueError(f"the orbit_reference node streams {sorted(REFERENCE_OPTIONS)}, "
                         f"not reference type {kind!r}")
    return {"reference_type": kind, **options}
