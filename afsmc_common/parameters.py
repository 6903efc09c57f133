"""Parameters as data (no ROS import): one table of `ParameterSpec` per node.

The node declares its parameters from its table (afsmc_common.runtime.declare_parameters, with
a ParameterDescriptor built by runtime.descriptor), reads them back as plain values, and
`config/<node>.yaml` and docs/nodes.md are rendered from the same table
(pendulum_experiment.node_docs), so the node, its documentation and its params file cannot
drift apart.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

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
    """Return a nested `ros__parameters` mapping as {dotted.name: value}."""
    flat: dict[str, Any] = {}
    for key, value in mapping.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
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
