"""A node's ROS command line read in plain Python: its params files and `-p` rules (no ROS import).

rcl parses `--ros-args` itself but reports neither which params files a node was given nor
which node names their entries address, so a file written for another node is silently
ignored. `CommandLine.parse(argv)` reads the same arguments, `read_params_file` a file the way
rcl's YAML parser nests it, and `CommandLine.check(fqn, declared)` says what of it reaches a
node: nothing at all from a file whose entries all name other nodes (a refusal), and
parameters that the node does not declare (a warning each).

Which entries reach a node follows rclpy (rclpy/src/rclpy/_rclpy_pybind11 node.cpp,
`_populate_node_parameters_from_rcl_params`): a key gets a leading "/", then "/*" in it stands
for one or more name tokens ("/**" any number), matched against the whole fully qualified name.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .parameters import flatten_params

PARAMETERS_KEY = "ros__parameters"


class ArgumentError(ValueError):
    """A command line or params file that no node can use; the text is the one-line reason."""


def ros_argument_tokens(argv: Sequence[str]) -> list[str]:
    """Return the tokens of every `--ros-args ... [--]` section of `argv`, in order."""
    tokens: list[str] = []
    inside = False
    for token in argv:
        if token == "--ros-args":
            inside = True
        elif token == "--" and inside:
            inside = False
        elif inside:
            tokens.append(token)
    return tokens


def node_key_matches(key: str, fully_qualified_name: str) -> bool:
    """True when a params-file key (or a `-p node:` prefix) addresses the node named
    `fully_qualified_name` (e.g. /pendulum/afsmc_controller): "/**", "/pendulum/*",
    "afsmc_controller" does not (it means /afsmc_controller), "/pendulum/afsmc_controller" does."""
    name = key if key.startswith("/") else "/" + key
    try:
        return re.fullmatch(name.replace("/*", r"(/\w+)"), fully_qualified_name) is not None
    except re.error:
        return False


def _entries(mapping: Mapping[Any, Any], path: Path, prefix: str = "") -> dict[str, dict[str, Any]]:
    entries: dict[str, dict[str, Any]] = {}
    for key, value in mapping.items():
        node = f"{prefix}{key}"
        if not isinstance(value, Mapping):
            raise ArgumentError(f"params file {path}: entry {node!r} must be a mapping holding "
                                f"{PARAMETERS_KEY}, got {type(value).__name__}")
        if PARAMETERS_KEY in value:
            parameters = value[PARAMETERS_KEY]
            if not isinstance(parameters, Mapping):
                raise ArgumentError(f"params file {path}: {node}: {PARAMETERS_KEY} must be a "
                                    f"mapping of parameter names to values")
            entries[node] = flatten_params(parameters)
        else:  # rcl nests namespaces: pendulum: {afsmc_controller: {ros__parameters: ...}}
            entries.update(_entries(value, path, node.rstrip("/") + "/"))
    return entries


_INTEGER = re.compile(r"[-+]?[0-9]+")
_DOUBLE = re.compile(r"[-+]?([0-9]+\.[0-9]*|\.[0-9]+|[0-9]+(\.[0-9]*)?[eE][-+]?[0-9]+|"
                     r"\.[0-9]+[eE][-+]?[0-9]+)")


def _mixed_sequence(node: yaml.Node) -> yaml.Node | None:
    """Return the first sequence under `node` that mixes integers and doubles (rcl refuses it:
    "Sequence should be of same type"), judged as rcl types plain scalars."""
    if isinstance(node, yaml.SequenceNode):
        kinds = set()
        for item in node.value:
            if isinstance(item, yaml.ScalarNode) and not item.style:
                if _INTEGER.fullmatch(item.value):
                    kinds.add("integer")
                elif _DOUBLE.fullmatch(item.value):
                    kinds.add("double")
        if kinds == {"integer", "double"}:
            return node
    children = node.value if isinstance(node, (yaml.SequenceNode, yaml.MappingNode)) else []
    for child in children:
        for part in (child if isinstance(child, tuple) else (child,)):
            found = _mixed_sequence(part)
            if found is not None:
                return found
    return None


def check_value_types(text: str, where: str) -> None:
    """Raise ArgumentError when YAML `text` (a params file, a `-p` value) has an array that
    mixes integers and doubles, with `where` it is, the line and the fix."""
    try:
        root = yaml.compose(text)
    except yaml.YAMLError:
        return  # reported by whoever reads the text
    mixed = _mixed_sequence(root) if root is not None else None
    if mixed is not None:
        line = f" line {mixed.start_mark.line + 1}:" if "\n" in text.strip() else ""
        items = ", ".join(item.value for item in mixed.value if isinstance(item, yaml.ScalarNode))
        raise ArgumentError(f"{where}:{line} the array [{items}] mixes integers and doubles, which "
                            "ROS refuses; write every element of a double array with a decimal "
                            "point (2.0, not 2)")


def read_params_file(path: str | Path) -> dict[str, dict[str, Any]]:
    """Return {node key: {dotted parameter name: value}} of a ROS params file.

    Raises ArgumentError with a one-line reason for a missing or unreadable file, text that is
    not YAML, a layout rcl would refuse (entries without ros__parameters) or an array that
    mixes integers and doubles. Values are read by PyYAML and serve only to list names (rcl
    reads the values itself; `1e3` is a string to PyYAML, a double to rcl).
    """
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ArgumentError(f"params file {path} does not exist") from None
    except (OSError, UnicodeDecodeError) as error:
        raise ArgumentError(f"cannot read params file {path}: {getattr(error, 'strerror', None) or error}") \
            from None
    try:
        content = yaml.safe_load(text)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(error, "problem", None) or str(error).splitlines()[0]
        raise ArgumentError(f"params file {path} is not YAML: {problem}{where}") from None
    check_value_types(text, f"params file {path}")
    if content is None:
        return {}
    if not isinstance(content, Mapping):
        raise ArgumentError(f"params file {path} must map node names to {{{PARAMETERS_KEY}: ...}}, "
                            f"got a {type(content).__name__}")
    return _entries(content, path)


@dataclass(frozen=True)
class ParameterRule:
    """One `-p [node:]name:=value` rule; `node` None applies to every node of the process."""

    node: str | None
    name: str


@dataclass
class CommandLine:
    """The params files and `-p` rules of a node's command line (see the module docstring)."""

    params_files: dict[str, dict[str, dict[str, Any]]] = field(default_factory=dict)
    rules: list[ParameterRule] = field(default_factory=list)

    @classmethod
    def parse(cls, argv: Sequence[str]) -> CommandLine:
        """Read `argv`'s --ros-args sections and every params file they name (ArgumentError
        with a one-line reason for a file that cannot be used)."""
        tokens = ros_argument_tokens(argv)
        files: dict[str, dict[str, dict[str, Any]]] = {}
        rules: list[ParameterRule] = []
        index = 0
        while index < len(tokens):
            token = tokens[index]
            if token in ("--params-file", "-p", "--param"):
                if index + 1 >= len(tokens):
                    raise ArgumentError(f"{token} needs a value")
                value = tokens[index + 1]
                if token == "--params-file":
                    files[value] = read_params_file(value)
                else:
                    rule, separator, text = value.partition(":=")
                    if separator:
                        check_value_types(text, f"{token} {value}")
                        node, colon, name = rule.rpartition(":")
                        rules.append(ParameterRule(node if colon else None, name))
                index += 2
                continue
            index += 1
        return cls(files, rules)

    def entries_for(self, fully_qualified_name: str) -> dict[str, list[str]]:
        """Return {params file: [its keys that address the node]} for every file given."""
        return {path: [key for key in entries if node_key_matches(key, fully_qualified_name)]
                for path, entries in self.params_files.items()}

    def given_names(self, fully_qualified_name: str) -> set[str]:
        """Names of the parameters the command line sets for the node (files and rules)."""
        names = {rule.name for rule in self.rules
                 if rule.node is None or node_key_matches(rule.node, fully_qualified_name)}
        for path, keys in self.entries_for(fully_qualified_name).items():
            for key in keys:
                names.update(self.params_files[path][key])
        return names

    def check(self, fully_qualified_name: str, declared: Callable[[str], bool]) -> list[str]:
        """Return warnings about what of this command line does not reach the node; raise
        ArgumentError when params files were given and none of them addresses the node.

        Warned: a params file with no entry for the node (while another has one), and each
        parameter the node does not declare (`declared(name)` false) that an entry naming the
        node itself (not a wildcard such as /**, which may serve several nodes) or a `-p` rule
        sets.
        """
        matches = self.entries_for(fully_qualified_name)
        if matches and not any(matches.values()):
            keys = sorted({key for entries in self.params_files.values() for key in entries})
            raise ArgumentError(
                f"no entry for {fully_qualified_name} in params file(s) {', '.join(matches)} "
                f"(entries: {', '.join(keys) if keys else 'none'}); key it {fully_qualified_name} "
                "or /** (a file for another node would leave this one at its defaults)")
        warnings = [f"params file {path} has no entry for {fully_qualified_name}: it sets nothing here"
                    for path, keys in matches.items() if not keys]
        for path, keys in matches.items():
            for key in keys:
                if "*" in key:
                    continue
                unknown = sorted(name for name in self.params_files[path][key] if not declared(name))
                if unknown:
                    warnings.append(f"params file {path}: {key} sets {', '.join(unknown)}, which "
                                    f"{fully_qualified_name} does not declare (ignored)")
        unknown_rules = sorted({rule.name for rule in self.rules if not declared(rule.name) and (
            rule.node is None or node_key_matches(rule.node, fully_qualified_name))})
        if unknown_rules:
            warnings.append(f"-p {', '.join(unknown_rules)}: not a parameter of "
                            f"{fully_qualified_name} (ignored)")
        return warnings
