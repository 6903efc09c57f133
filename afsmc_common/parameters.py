"""Parameters as data (no ROS import): one table of `ParameterSpec` per node.

A core config (a frozen dataclass such as PendulumParameters or AfsmcConfig) declares each of
its fields once, with `parameter(...)`: default, unit, description and bounds in the field's
metadata. `specs_of` turns those fields into a node's ParameterSpecs, `check_bounds` validates
an instance against them, and `values_of` / `from_values` go from a config to its parameter
values and back. The node declares its parameters from its table
(afsmc_common.runtime.declare_parameters, with a ParameterDescriptor built by
runtime.descriptor), reads them back as plain values, and `config/<node>.yaml` and
docs/nodes.md are rendered from the same table (pendulum_experiment.node_docs), so the node,
its documentation and its params file cannot drift apart.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import MISSING, dataclass, field, fields
from typing import Any, TypeVar

from .cpu_latency import MAXIMUM as CPU_LATENCY_MAXIMUM

#: parameter kinds and the Python type of their values
KINDS = {"bool": bool, "int": int, "double": float, "string": str, "double_array": tuple}


@dataclass(frozen=True)
class ParameterSpec:
    """One declared parameter: name, type, default, unit, description and bounds.

    `kind` is one of bool, int, double, string, double_array. `minimum` / `maximum` become the
    descriptor's floating_point_range or integer_range (inclusive, as ROS ranges are; a strict
    bound such as lambda > 0 is stated in the description and enforced by the node's check).
    `read_only` parameters are fixed once the node has started.
    """

    name: str
    kind: str
    default: Any
    unit: str
    description: str
    minimum: float | None = None
    maximum: float | None = None
    read_only: bool = False
    choices: tuple[str, ...] = ()
    #: what the range cannot say (a strict bound, a relation to another parameter, an array's
    #: shape), shown by `ros2 param describe` as its additional constraints
    constraints: str = ""

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"parameter {self.name}: unknown kind {self.kind!r}")
        python_type = KINDS[self.kind]
        if not isinstance(self.default, python_type) or (self.kind != "bool"
                                                          and isinstance(self.default, bool)):
            raise TypeError(f"parameter {self.name}: default {self.default!r} is not {self.kind}")

    @property
    def value(self) -> Any:
        """The default as rclpy declares it (arrays as lists)."""
        return list(self.default) if self.kind == "double_array" else self.default

    @property
    def additional_constraints(self) -> str:
        """The constraints beside the range, as one line ('' when there are none)."""
        parts = [f"one of {', '.join(self.choices)}"] if self.choices else []
        if self.constraints:
            parts.append(self.constraints)
        return "; ".join(parts)


ParameterTable = Sequence[ParameterSpec]

#: every managed node's autostart parameter (afsmc_common.managed)
AUTOSTART_SPEC = ParameterSpec(
    "autostart", "bool", True, "",
    "configure and activate the node as it starts (false: it starts unconfigured and waits for "
    "ros2 lifecycle set <node> configure, then activate)", read_only=True)


def plain_value(value: Any) -> Any:
    """Return a parameter value as plain Python: arrays as tuples of floats."""
    if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
        return value
    return tuple(float(v) for v in value)


def check_finite(values: Mapping[str, Any]) -> None:
    """Raise ValueError naming the first double (or double array) value that is NaN or infinite."""
    for name, value in values.items():
        items = value if isinstance(value, tuple) else (value,)
        for item in items:
            if isinstance(item, float) and not math.isfinite(item):
                raise ValueError(f"{name} must be finite, got {value}")


def group(values: Mapping[str, Any], prefix: str) -> dict[str, Any]:
    """Return the values named `prefix.x` as {x: value} (e.g. model.a -> a)."""
    start = prefix + "."
    return {name[len(start):]: value for name, value in values.items() if name.startswith(start)}


def params_file_text(node_names: str, table: ParameterTable, header: str = "") -> str:
    """Render `table` as a ROS params file (`/**:` by default) with each default, unit and bound.

    Dotted names (model.a) are written nested, the way rcl's YAML parser joins them again.
    """
    lines = [f"# {line}".rstrip() for line in header.strip().splitlines()]
    lines += [f"{node_names}:", "  ros__parameters:"]
    open_groups: list[str] = []
    for spec in table:
        *groups, leaf = spec.name.split(".")
        common = 0
        while common < min(len(groups), len(open_groups)) and groups[common] == open_groups[common]:
            common += 1
        open_groups = open_groups[:common]
        for level in range(common, len(groups)):
            lines.append("    " + "  " * level + f"{groups[level]}:")
            open_groups.append(groups[level])
        indent = "    " + "  " * len(groups)
        comment = spec.description + (f" [{spec.unit}]" if spec.unit else "")
        if spec.minimum is not None or spec.maximum is not None:
            comment += f", range [{yaml_scalar(spec.minimum) if spec.minimum is not None else '-inf'}, " \
                       f"{yaml_scalar(spec.maximum) if spec.maximum is not None else 'inf'}]"
        if spec.choices:
            comment += f", one of {', '.join(spec.choices)}"
        if spec.read_only:
            comment += ", read-only after start"
        lines.append(f"{indent}# {comment}")
        lines.append(f"{indent}{leaf}: {yaml_value(spec)}")
    return "\n".join(lines) + "\n"


def yaml_scalar(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace('"', '\\"') + '"'
    return str(value)


def yaml_value(spec: ParameterSpec) -> str:
    if spec.kind == "double_array":
        return "[" + ", ".join(repr(float(v)) for v in spec.default) + "]"
    return yaml_scalar(spec.default)


def flatten_params(mapping: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Return a nested `ros__parameters` mapping as {dotted.name: value}; an empty mapping
    (`x: {}`) is kept as the value of x, for the reader to refuse."""
    flat: dict[str, Any] = {}
    for key, value in mapping.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            flat.update(flatten_params(value, name + "."))
        else:
            flat[name] = value
    return flat


def realtime_priority_spec() -> ParameterSpec:
    """The `realtime_priority` parameter of the nodes on the hot loop."""
    return ParameterSpec("realtime_priority", "int", 0, "",
                         "SCHED_FIFO priority of every thread of the process (1..99; 0: normal "
                         "scheduling); needs CAP_SYS_NICE, else a warning", minimum=0, maximum=99,
                         read_only=True)


def pin_cpu_spec() -> ParameterSpec:
    """The `pin_cpu` parameter of the nodes on the hot loop."""
    return ParameterSpec("pin_cpu", "int", -1, "",
                         "CPU (0-based) that every thread of the process is pinned to (-1: any); "
                         "plant and controller on one CPU spare a 1 kHz loop the cross-CPU wake-ups",
                         minimum=-1, maximum=4095, read_only=True)


def cpu_latency_spec() -> ParameterSpec:
    """The `cpu_latency` parameter of the nodes on the hot loop (afsmc_common.cpu_latency)."""
    return ParameterSpec("cpu_latency", "int", -1, "us",
                         "limit on every CPU's wake-up latency that the process holds while it runs "
                         "(Linux CPU latency QoS, /dev/cpu_dma_latency; 0: idle CPUs poll instead of "
                         "sleeping, which spares a 1 kHz loop the wake-ups of a halted CPU; -1: the "
                         "machine's power management as it is); needs write access to the device, "
                         "else a warning", minimum=-1, maximum=CPU_LATENCY_MAXIMUM, read_only=True)


# --- parameters declared on the core's dataclasses -----------------------------------------------

#: the dataclass field metadata key that holds a field's `Declaration`
PARAMETER = "afsmc_parameter"


@dataclass(frozen=True)
class Declaration:
    """What a config field declares of itself as a parameter (see `parameter`)."""

    unit: str
    description: str
    minimum: float | None = None
    maximum: float | None = None
    above: bool = False
    read_only: bool = True
    choices: tuple[str, ...] = ()
    constraints: str = ""

    def lower_text(self) -> str:
        """The lower bound as a relation, '> 0' or '>= 1' ('' without one)."""
        if self.minimum is None:
            return ""
        return f"{'>' if self.above else '>='} {self.minimum:g}"


def parameter(default: Any, unit: str, description: str, *, minimum: float | None = None,
              maximum: float | None = None, above: bool = False, read_only: bool = True,
              choices: tuple[str, ...] = (), constraints: str = "") -> Any:
    """A dataclass field with `default` that declares itself as a parameter: its unit, what it
    is, and its bounds (`minimum` inclusive, or exclusive with above=True; `maximum`
    inclusive). `read_only`: fixed once a node runs. `constraints`: what the bounds cannot say
    (a relation to another field, an array's shape)."""
    return field(default=default, metadata={PARAMETER: Declaration(
        unit, description, minimum, maximum, above, read_only, tuple(choices), constraints)})


def declared_fields(cls: type) -> list[tuple[str, Any, Declaration]]:
    """Return (name, default, declaration) of every field of dataclass `cls` that declares
    itself a parameter, in field order."""
    return [(f.name, f.default, f.metadata[PARAMETER]) for f in fields(cls)
            if PARAMETER in f.metadata and f.default is not MISSING]


def _kind(default: Any) -> str:
    for kind in ("bool", "int", "double", "string", "double_array"):
        if type(default) is KINDS[kind]:
            return kind
    raise TypeError(f"no parameter kind for a default of type {type(default).__name__}")


def specs_of(cls: type, prefix: str = "", describe: str = "{}",
             read_only: bool | None = None) -> tuple[ParameterSpec, ...]:
    """Return one ParameterSpec per declared field of dataclass `cls`, named prefix + field, in
    field order. `describe` frames each description ("true {} (Eq. 1)"); `read_only` overrides
    the fields' own. A strict lower bound (above=True) is added to the description as "(> m)"
    and to the constraints, since a ROS range is inclusive."""
    specs = []
    for name, default, declared in declared_fields(cls):
        kind = _kind(default)
        description = describe.format(declared.description)
        constraints = [declared.constraints] if declared.constraints else []
        if declared.above:
            description += f" ({declared.lower_text()})"
            constraints.insert(0, declared.lower_text())
        bound = float if kind == "double" else int
        specs.append(ParameterSpec(
            prefix + name, kind, tuple(float(v) for v in default) if kind == "double_array" else default,
            declared.unit, description,
            minimum=None if declared.minimum is None else bound(declared.minimum),
            maximum=None if declared.maximum is None else bound(declared.maximum),
            read_only=declared.read_only if read_only is None else read_only,
            choices=declared.choices, constraints="; ".join(constraints)))
    return tuple(specs)


def check_bounds(instance: Any, owner: str) -> None:
    """Validate every declared number field of the dataclass `instance` and store it as a float
    (double fields): a real number (TypeError else), finite and within its bounds (ValueError
    "<owner> <name> must be > 0, got -1.0" else). Fields of other kinds are left to the class."""
    for name, default, declared in declared_fields(type(instance)):
        if _kind(default) != "double":
            continue
        value = getattr(instance, name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise TypeError(f"{owner} {name} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise ValueError(f"{owner} {name} must be finite, got {value}")
        if declared.minimum is not None and (value < declared.minimum
                                             or (declared.above and value == declared.minimum)):
            relation = ">" if declared.above else ">="
            raise ValueError(f"{owner} {name} must be {relation} {declared.minimum}, got {value}")
        if declared.maximum is not None and value > declared.maximum:
            raise ValueError(f"{owner} {name} must be <= {declared.maximum}, got {value}")
        object.__setattr__(instance, name, float(value))


def values_of(instance: Any, prefix: str = "") -> dict[str, Any]:
    """Return the declared fields of the dataclass `instance` as {prefix + name: value}: the
    parameter values that give it back (`from_values`)."""
    return {prefix + name: getattr(instance, name) for name, _, _ in declared_fields(type(instance))}


Config = TypeVar("Config")


def from_values(cls: type[Config], values: Mapping[str, Any], prefix: str = "") -> Config:
    """Return cls(**the values named prefix + field), the inverse of `values_of` (a declared
    field without a value keeps its default; the class validates)."""
    names = {name for name, _, _ in declared_fields(cls)}
    return cls(**{name: value for name, value in
                  (group(values, prefix.rstrip(".")) if prefix else values).items() if name in names})
