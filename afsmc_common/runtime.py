"""What the three nodes share on the ROS side: parameter tables, QoS, stamps and `main`.

Parameters are data (one table of `ParameterSpec` per node): the node declares them from the
table with a ParameterDescriptor (description with the unit, range where one applies), reads
them back as plain values, and `config/<node>.yaml` is rendered from and tested against the
same table, so the node, its documentation and its params file cannot drift apart.

Stamps travel as whole nanoseconds: `stamp_to_ns` / `set_stamp` convert exactly, and every
conversion to seconds goes through `pendulum_sim.plant.time_from_nanoseconds`.
"""

from __future__ import annotations

import faulthandler
import math
import os
import re
import signal
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    NameValidationException,
    ParameterException,
)
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from .ros_arguments import ArgumentError, CommandLine
from .stamps import NANOSECONDS_PER_SECOND

#: wall time [s] a node's teardown may take after SIGINT / SIGTERM; a teardown that hangs (the
#: middleware's, on a starved machine) is cut off with the threads' tracebacks and status 1
#: (under bringup's stop_timeout of 5 s, so that the traceback comes before its SIGKILL)
TEARDOWN_TIMEOUT = 4.0

#: every node runs in this namespace unless remapped with --ros-args -r __ns:=/other
DEFAULT_NAMESPACE = "pendulum"

#: history of joint_states, command, controller_state: 5 s at 1 kHz. A reliable keep-last
#: writer drops what a reader has not acknowledged once its history is full, so the depth is
#: what a passive reader (a recorder on a loaded machine) may fall behind without losing a
#: sample; with 100 a reader stalled for 1 s lost 813 of 8000 samples, with 3000 none.
STREAM_DEPTH = 5000
#: joint_states, command, controller_state: reliable and deep enough that lockstep loses nothing
STREAM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=STREAM_DEPTH,
                        reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
#: reference windows: the latest one is kept for a late-joining controller
REFERENCE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: /clock as the plant publishes it (the time source subscribes best effort, depth 1)
#: history of /clock: 1 s at 1 kHz, so that a recorder that stalls for a moment loses none
CLOCK_DEPTH = 1000
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=CLOCK_DEPTH,
                       reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)

#: the command line of the node `run_node` is starting, for `declare_parameters` to check
_COMMAND_LINE: CommandLine | None = None

_TYPES = {
    "bool": (ParameterType.PARAMETER_BOOL, bool),
    "int": (ParameterType.PARAMETER_INTEGER, int),
    "double": (ParameterType.PARAMETER_DOUBLE, float),
    "string": (ParameterType.PARAMETER_STRING, str),
    "double_array": (ParameterType.PARAMETER_DOUBLE_ARRAY, tuple),
}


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

    def __post_init__(self) -> None:
        if self.kind not in _TYPES:
            raise ValueError(f"parameter {self.name}: unknown kind {self.kind!r}")
        python_type = _TYPES[self.kind][1]
        if not isinstance(self.default, python_type) or (self.kind != "bool"
                                                          and isinstance(self.default, bool)):
            raise TypeError(f"parameter {self.name}: default {self.default!r} is not {self.kind}")

    @property
    def value(self) -> Any:
        """The default as rclpy declares it (arrays as lists)."""
        return list(self.default) if self.kind == "double_array" else self.default

    @property
    def descriptor(self) -> ParameterDescriptor:
        text = self.description
        if self.unit:
            text = f"{text} [{self.unit}]"
        if self.choices:
            text = f"{text}; one of {', '.join(self.choices)}"
        descriptor = ParameterDescriptor(name=self.name, type=_TYPES[self.kind][0],
                                         description=text, read_only=self.read_only)
        if self.minimum is not None or self.maximum is not None:
            if self.kind == "int":
                descriptor.integer_range = [IntegerRange(
                    from_value=int(self.minimum if self.minimum is not None else -2 ** 63),
                    to_value=int(self.maximum if self.maximum is not None else 2 ** 63 - 1), step=0)]
            elif self.kind == "double":
                descriptor.floating_point_range = [FloatingPointRange(
                    from_value=float(self.minimum if self.minimum is not None else -math.inf),
                    to_value=float(self.maximum if self.maximum is not None else math.inf), step=0.0)]
        return descriptor


ParameterTable = Sequence[ParameterSpec]


def declare_parameters(node: Node, table: ParameterTable) -> dict[str, Any]:
    """Declare every parameter of `table` on `node` and return their values (see `plain_value`).

    An integer given for a double (`-p duration:=3`, `initial_state: [0, 0]`) is taken as the
    double it means. An empty value (`-p "centres:=[]"`, `x: {}`: rcl gives it no type, and
    rclpy cannot hold an empty double array) is refused, as is any other type mismatch or a
    value outside the declared range: ValueError naming the parameter, the value and what it
    takes. With the command line `run_node` read, what of it does not reach the node is
    checked last (`CommandLine.check`: ArgumentError, a ValueError, for params files that all
    name other nodes; a warning each for parameters the node does not declare).
    """
    overrides = _overrides(node)
    for spec in table:
        given = overrides.get(spec.name)
        if given is not None:
            given = overrides[spec.name] = _as_declared_type(spec, given)
        try:
            node.declare_parameter(spec.name, spec.value, spec.descriptor)
        except InvalidParameterTypeException:
            raise ValueError(f"parameter {spec.name} takes {_a(spec.kind)}, got {given.value!r} "
                             f"({_a(given.type_.name.lower())})") from None
        except InvalidParameterValueException as error:
            if "out of range" not in str(error):
                raise ValueError(f"parameter {spec.name}: {one_line(error)}") from None
            low = "-inf" if spec.minimum is None else _yaml_scalar(spec.minimum)
            high = "inf" if spec.maximum is None else _yaml_scalar(spec.maximum)
            unit = f" {spec.unit}" if spec.unit else ""
            raise ValueError(f"parameter {spec.name} = {given.value!r}{unit} is outside its range "
                             f"[{low}, {high}]{unit}") from None
    if _COMMAND_LINE is not None:
        for warning in _COMMAND_LINE.check(node.get_fully_qualified_name(), node.has_parameter):
            node.get_logger().warning(warning)
    return {spec.name: plain_value(node.get_parameter(spec.name).value) for spec in table}


def _a(kind: str) -> str:
    return f"an {kind}" if kind[0] in "aeiou" else f"a {kind}"


def _as_declared_type(spec: ParameterSpec, given: Parameter) -> Parameter:
    """Return an override as the type `spec` declares where the meaning is plain (see
    declare_parameters); ValueError for an empty value."""
    if given.type_ == Parameter.Type.NOT_SET:  # [] or {}: rcl gives no type
        raise ValueError(f"parameter {spec.name} takes {_a(spec.kind)}, got an empty value "
                         f"([] or {{}}, which ROS cannot type); give one, e.g. "
                         f"{spec.name}:={_yaml_value(spec).replace(' ', '')}")
    if spec.kind == "double" and given.type_ == Parameter.Type.INTEGER:
        return Parameter(spec.name, Parameter.Type.DOUBLE, float(given.value))
    if spec.kind == "double_array" and given.type_ == Parameter.Type.INTEGER_ARRAY:
        return Parameter(spec.name, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in given.value])
    return given


def _overrides(node: Node) -> dict[str, Parameter]:
    """The overrides rcl matched to `node` (params files, -p rules, the constructor's
    parameter_overrides) before its parameters are declared. rclpy has no public accessor of
    them; this is the one place that reads Node._parameter_overrides."""
    return getattr(node, "_parameter_overrides", {})


def plain_value(value: Any) -> Any:
    """Return a parameter value as plain Python: arrays as tuples of floats."""
    if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
        return value
    return tuple(float(v) for v in value)


def changed_values(parameters: Iterable[Parameter]) -> dict[str, Any]:
    """Return {name: plain value} of the parameters an on-set callback is asked to accept."""
    return {p.name: plain_value(p.value) for p in parameters}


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
            comment += f", range [{_yaml_scalar(spec.minimum) if spec.minimum is not None else '-inf'}, " \
                       f"{_yaml_scalar(spec.maximum) if spec.maximum is not None else 'inf'}]"
        if spec.choices:
            comment += f", one of {', '.join(spec.choices)}"
        if spec.read_only:
            comment += ", read-only after start"
        lines.append(f"{indent}# {comment}")
        lines.append(f"{indent}{leaf}: {_yaml_value(spec)}")
    return "\n".join(lines) + "\n"


def _yaml_scalar(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace('"', '\\"') + '"'
    return str(value)


def _yaml_value(spec: ParameterSpec) -> str:
    if spec.kind == "double_array":
        return "[" + ", ".join(repr(float(v)) for v in spec.default) + "]"
    return _yaml_scalar(spec.default)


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


def stamp_to_ns(stamp: Any) -> int:
    """Return a builtin_interfaces/Time as whole nanoseconds."""
    return stamp.sec * NANOSECONDS_PER_SECOND + stamp.nanosec


def set_stamp(stamp: Any, nanoseconds: int) -> None:
    """Set a builtin_interfaces/Time to whole nanoseconds (>= 0)."""
    stamp.sec, stamp.nanosec = divmod(nanoseconds, NANOSECONDS_PER_SECOND)


def use_sim_time_by_default(node: Node) -> None:
    """Switch `node` to sim time (/clock) unless the user gave use_sim_time on the command line
    or in a params file (see `_overrides`)."""
    if "use_sim_time" not in _overrides(node):
        node.set_parameters([Parameter("use_sim_time", Parameter.Type.BOOL, True)])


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


def apply_cpu_pinning(node: Node, cpu: int) -> bool:
    """Pin every thread of this process (the executor's and the middleware's) to CPU `cpu`;
    return whether it worked (-1: leave the affinity as it is). Threads made later inherit it."""
    if cpu < 0:
        return False
    return _for_every_thread(node, lambda task: os.sched_setaffinity(task, {cpu}),
                             f"pinned to CPU {cpu}", f"cannot pin to CPU {cpu}", "running on any CPU")


def apply_realtime_priority(node: Node, priority: int) -> bool:
    """Put every thread of this process (the executor's and the middleware's) under SCHED_FIFO
    at `priority`, as a rig's driver runs; return whether it worked (0: leave scheduling)."""
    if priority <= 0:
        return False
    return _for_every_thread(
        node, lambda task: os.sched_setscheduler(task, os.SCHED_FIFO, os.sched_param(priority)),
        f"running with SCHED_FIFO priority {priority}", f"cannot use SCHED_FIFO priority {priority}",
        "running with normal scheduling")


def _for_every_thread(node: Node, apply: Callable[[int], None], done: str, failed: str,
                      instead: str) -> bool:
    """Apply a scheduling setting to every thread of this process; log the outcome."""
    try:
        for task in os.listdir("/proc/self/task"):
            apply(int(task))
    except (OSError, AttributeError) as error:
        node.get_logger().warn(f"{failed}: {error}; {instead}")
        return False
    node.get_logger().info(done)
    return True


def make_executor(kind: str = "events") -> rclpy.executors.Executor:
    """Return the EventsExecutor (lower per-message overhead) or a SingleThreadedExecutor."""
    if kind == "events":
        try:
            from rclpy.experimental import EventsExecutor
            return EventsExecutor()
        except ImportError:  # pragma: no cover - rclpy without the experimental executor
            pass
    return rclpy.executors.SingleThreadedExecutor()


class StopSignals:
    """SIGINT and SIGTERM as a request to stop, not an exception: while active (a context
    manager), each only appends its number to `signals`, so no callback is cut off halfway
    (a KeyboardInterrupt raised inside a bag writer's record would leave a chunk no reader
    can parse). `ignore()` (and leaving) ignores both from then on, for good (the process is
    ending; children started later inherit it): a teardown that writes a file's end runs to
    completion. Truthy once a stop was requested."""

    HANDLED = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.signals: list[int] = []

    def __enter__(self) -> StopSignals:
        for sig in self.HANDLED:
            signal.signal(sig, self._request)
        return self

    def __exit__(self, *exc: object) -> None:
        self.ignore()

    def __bool__(self) -> bool:
        return bool(self.signals)

    def _request(self, signum: int, _frame: object) -> None:
        self.signals.append(signum)

    def ignore(self) -> None:
        for sig in self.HANDLED:
            signal.signal(sig, signal.SIG_IGN)


#: wall time between two log lines about callbacks that raised [s]
CALLBACK_ERROR_LOG_PERIOD = 5.0


def spin_until_stopped(spinner: rclpy.executors.Executor, node: Node, stop: StopSignals,
                       until: Callable[[], bool] | None = None) -> int:
    """Spin until a stop is requested, the context shuts down or `until()` is true (within
    0.1 s of either); return how many callbacks raised.

    A callback that raises does not end the node: the error is logged in one line (the first
    at once, then at most every CALLBACK_ERROR_LOG_PERIOD s with the count) and spinning goes
    on. rclpy's own /clock subscription of a node on sim time raises on a /clock before t = 0
    ("Seconds value must not be negative"): one such message on the domain would otherwise end
    every node on sim time.

    EventsExecutor.spin() of the Jazzy wheels neither fires timers nor returns on a signal;
    spin_once in a loop does both."""
    errors = 0
    logged = -math.inf
    while not stop and node.context.ok() and not (until is not None and until()):
        try:
            spinner.spin_once(timeout_sec=0.1)
        except ExternalShutdownException:
            raise
        except Exception as error:  # noqa: BLE001 - no callback's error ends the node
            errors += 1
            now = time.monotonic()
            if now - logged >= CALLBACK_ERROR_LOG_PERIOD:
                logged = now
                node.get_logger().error(f"a callback raised {type(error).__name__}: {one_line(error)} "
                                        f"({errors} so far); going on")
    return errors


def shut_down(spinner: rclpy.executors.Executor, node: Node,
              first: Callable[[], None] | None = None) -> None:
    """Run `first` (if given), shut the executor down, destroy the node and shut rclpy down,
    all within TEARDOWN_TIMEOUT s: a teardown that hangs ends the process with every thread's
    traceback on stderr and status 1."""
    faulthandler.dump_traceback_later(TEARDOWN_TIMEOUT, exit=True)
    try:
        if first is not None:
            first()
        spinner.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    finally:
        faulthandler.cancel_dump_traceback_later()


def rcl_error_text(error: BaseException) -> str:
    """Return an rcl error (rclpy.init's RCLError) as one line, without rcl's source locations
    ("..., at /project/src/parse.c:350")."""
    text = " ".join(str(error).split())
    return re.sub(r",? at /\S+:\d+", "", text).removeprefix("failed to initialize rcl: ")


def one_line(error: BaseException) -> str:
    """Return an exception's text as one line (rclpy's name errors put the name and a caret
    under it on two more lines)."""
    if isinstance(error, NameValidationException):
        return str(error).splitlines()[0].rstrip(":")
    return rcl_error_text(error)


def init_rclpy(args: list[str] | None, **options: Any) -> CommandLine:
    """rclpy.init(args) (sys.argv if None) after reading its --ros-args in plain Python; return
    what they hold. A command line no node can use (a params file that is missing, not YAML or
    mixes integers and doubles in an array; a -p rule rcl cannot parse) raises ArgumentError
    with a one-line reason, before rcl would print its own error and raise RCLError."""
    command_line = CommandLine.parse(sys.argv if args is None else args)
    try:
        rclpy.init(args=args, **options)
    except RuntimeError as error:  # rclpy's RCLError
        raise ArgumentError(f"invalid arguments: {rcl_error_text(error)}") from None
    return command_line


def run_node(factory: Callable[[], Node], args: list[str] | None = None,
             executor: str | None = None) -> int:
    """Run one node in the Jazzy idiom; return the exit status.

    Exit status: 0 after SIGINT / SIGTERM; 1 when the teardown hangs; 2 for a command line or
    start-up parameters the node cannot run with (a params file that is missing, not YAML or
    names no entry for this node; a value of the wrong type, out of range or refused by the
    node's checks), each with a one-line reason on stderr and before the node publishes
    anything.

    SIGINT and SIGTERM end the spin loop at the next event or within 0.1 s (the handlers only
    set a flag, so no callback is cut off halfway and nothing publishes on a shut-down
    context); then the node is destroyed and rclpy shut down, within TEARDOWN_TIMEOUT s (else
    the process ends with every thread's traceback on stderr and status 1, rather than
    outliving the launcher that stopped it). `executor` (default: the environment variable
    AFSMC_PENDULUM_EXECUTOR, else "events") picks the EventsExecutor or the
    SingleThreadedExecutor ("single").
    """
    global _COMMAND_LINE
    logger = rclpy.logging.get_logger("afsmc_pendulum")
    with StopSignals() as stop:
        try:
            _COMMAND_LINE = init_rclpy(args, signal_handler_options=SignalHandlerOptions.NO)
        except ArgumentError as error:
            logger.fatal(str(error))
            return 2
        try:
            node = factory()
        except ArgumentError as error:
            logger.fatal(f"invalid arguments: {error}")
            rclpy.try_shutdown()
            return 2
        except (ValueError, TypeError, ParameterException, NameValidationException) as error:
            logger.fatal(f"invalid parameters: {one_line(error)}")
            rclpy.try_shutdown()
            return 2
        finally:
            _COMMAND_LINE = None
        kind = executor or os.environ.get("AFSMC_PENDULUM_EXECUTOR", "events")
        spinner = make_executor(kind)
        try:
            spinner.add_node(node)
            spin_until_stopped(spinner, node, stop)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        finally:
            stop.ignore()  # a second signal during teardown is no error
            shut_down(spinner, node, first=getattr(node, "close", None))
    return 0
