"""What the three nodes share on the ROS side: declaring a parameter table (tables are data, in
afsmc_common.parameters), QoS profiles, stamps and `main`.

Stamps travel as whole nanoseconds: `stamp_to_ns` / `set_stamp` convert exactly, and every
conversion to seconds goes through `afsmc_common.stamps.time_from_nanoseconds`.
"""

from __future__ import annotations

import faulthandler
import gc
import inspect
import math
import os
import re
import sys
import time
from collections.abc import Callable, Iterable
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

from . import contract, status
from .cpu_latency import CpuLatencyLimit
from .discovery import use_participant_profile
from .parameters import (
    ParameterSpec,
    ParameterTable,
    plain_value,
    yaml_scalar,
    yaml_value,
)
from .processes import StopRequest as StopSignals
from .processes import wait_at_start_gate
from .ros_arguments import ArgumentError, CommandLine
from .stamps import NANOSECONDS_PER_SECOND

#: wall time [s] a node's teardown may take after SIGINT / SIGTERM; a teardown that hangs (the
#: middleware's, on a starved machine) is cut off with the threads' tracebacks and status 1
#: (under bringup's stop_timeout of 5 s, so that the traceback comes before its SIGKILL)
TEARDOWN_TIMEOUT = 4.0

#: every node runs in this namespace unless remapped with --ros-args -r __ns:=/other
DEFAULT_NAMESPACE = contract.NAMESPACE
STREAM_DEPTH, CLOCK_DEPTH = contract.STREAM.depth, contract.CLOCK.depth
_RELIABILITY = {"reliable": ReliabilityPolicy.RELIABLE, "best_effort": ReliabilityPolicy.BEST_EFFORT}
_DURABILITY = {"volatile": DurabilityPolicy.VOLATILE, "transient_local": DurabilityPolicy.TRANSIENT_LOCAL}


def qos_profile(qos: contract.Qos) -> QoSProfile:
    """The rclpy QoSProfile of a contract Qos (keep_last its depth)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=qos.depth,
                      reliability=_RELIABILITY[qos.reliability], durability=_DURABILITY[qos.durability])


#: joint_states, command, controller_state, true_state (see afsmc_common.contract)
STREAM_QOS = qos_profile(contract.STREAM)
#: joint_states as the controller subscribes it by default (best effort; see afsmc_common.contract)
MEASUREMENT_QOS = qos_profile(contract.MEASUREMENT)
#: reference windows: the latest one is kept for a late-joining controller
REFERENCE_QOS = qos_profile(contract.REFERENCE)
#: /clock as the plant publishes it (the time source subscribes best effort, depth 1)
CLOCK_QOS = qos_profile(contract.CLOCK)

#: the command line of the node `run_node` is starting, for `declare_parameters` to check
_COMMAND_LINE: CommandLine | None = None

_TYPES = {
    "bool": ParameterType.PARAMETER_BOOL,
    "int": ParameterType.PARAMETER_INTEGER,
    "double": ParameterType.PARAMETER_DOUBLE,
    "string": ParameterType.PARAMETER_STRING,
    "double_array": ParameterType.PARAMETER_DOUBLE_ARRAY,
}


def descriptor(spec: ParameterSpec) -> ParameterDescriptor:
    """The ParameterDescriptor of `spec`: description with the unit (and the choices), type,
    read_only, and the bounds as an integer or floating-point range (inclusive)."""
    text = spec.description
    if spec.unit:
        text = f"{text} [{spec.unit}]"
    if spec.choices:
        text = f"{text}; one of {', '.join(spec.choices)}"
    result = ParameterDescriptor(name=spec.name, type=_TYPES[spec.kind], description=text,
                                 read_only=spec.read_only,
                                 additional_constraints=spec.additional_constraints)
    if spec.minimum is not None or spec.maximum is not None:
        if spec.kind == "int":
            result.integer_range = [IntegerRange(
                from_value=int(spec.minimum if spec.minimum is not None else -2 ** 63),
                to_value=int(spec.maximum if spec.maximum is not None else 2 ** 63 - 1), step=0)]
        elif spec.kind == "double":
            result.floating_point_range = [FloatingPointRange(
                from_value=float(spec.minimum if spec.minimum is not None else -math.inf),
                to_value=float(spec.maximum if spec.maximum is not None else math.inf), step=0.0)]
    return result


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
            node.declare_parameter(spec.name, spec.value, descriptor(spec))
        except InvalidParameterTypeException:
            raise ValueError(f"parameter {spec.name} takes {_a(spec.kind)}, got {given.value!r} "
                             f"({_a(given.type_.name.lower())})") from None
        except InvalidParameterValueException as error:
            if "out of range" not in str(error):
                raise ValueError(f"parameter {spec.name}: {one_line(error)}") from None
            low = "-inf" if spec.minimum is None else yaml_scalar(spec.minimum)
            high = "inf" if spec.maximum is None else yaml_scalar(spec.maximum)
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
                         f"{spec.name}:={yaml_value(spec).replace(' ', '')}")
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


def changed_values(parameters: Iterable[Parameter]) -> dict[str, Any]:
    """Return {name: plain value} of the parameters an on-set callback is asked to accept."""
    return {p.name: plain_value(p.value) for p in parameters}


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


#: this process's CPU wake-up latency request (hold_cpu_latency_limit), held until it ends
CPU_LATENCY = CpuLatencyLimit()


def hold_cpu_latency_limit(node: Node, microseconds: int) -> bool:
    """Hold a limit of `microseconds` on every CPU's wake-up latency for as long as this process
    runs (afsmc_common.cpu_latency; 0: idle CPUs poll), as a rig's realtime loop asks for it;
    return whether it is held (-1: no request). It needs write access to the device, else a
    warning: the loop then runs with the machine's power management as it is."""
    if microseconds < 0:
        return False
    try:
        CPU_LATENCY.hold(microseconds)
    except (OSError, ValueError) as error:
        return _said(node, reason=f"cannot hold a CPU wake-up latency limit of {microseconds} us "
                     f"({CPU_LATENCY.device}): {error}; idle CPUs sleep as the kernel chooses")
    return _said(node, done=f"holding every CPU's wake-up latency at most {microseconds} us "
                 f"({CPU_LATENCY.device}, while this process runs)")


def scheduling() -> dict[str, Any]:
    """This process's scheduling as the `scheduling` status event states it: fifo (SCHED_FIFO),
    priority, cpu (the one CPU it is pinned to, -1: any), cpu_latency (the CPU wake-up latency
    limit it holds [us], -1: none)."""
    held = CPU_LATENCY.limit
    try:
        fifo = os.sched_getscheduler(0) == os.SCHED_FIFO
        priority = os.sched_getparam(0).sched_priority
        cpus = os.sched_getaffinity(0)
    except (OSError, AttributeError):
        return {"fifo": False, "priority": 0, "cpu": -1, "cpu_latency": held}
    return {"fifo": fifo, "priority": priority, "cpu": next(iter(cpus)) if len(cpus) == 1 else -1,
            "cpu_latency": held}


def _for_every_thread(node: Node, apply: Callable[[int], None], done: str, failed: str,
                      instead: str) -> bool:
    """Apply a scheduling setting to every thread of this process; log the outcome and emit
    it as a `scheduling` status event (the process's scheduling after it, and why it failed)."""
    try:
        for task in os.listdir("/proc/self/task"):
            apply(int(task))
    except (OSError, AttributeError) as error:
        return _said(node, reason=f"{failed}: {error}; {instead}")
    return _said(node, done=done)


def _said(node: Node, done: str = "", reason: str = "") -> bool:
    """Log how a scheduling setting went (`reason`: why it failed, a warning; else `done`) and
    emit it as a `scheduling` status event; return whether it worked."""
    if reason:
        node.get_logger().warn(reason)
    else:
        node.get_logger().info(done)
    status.emit("scheduling", **scheduling(), reason=reason)
    return not reason


class WithMessageInfo:
    """A subscription callback given (message, message info dict) under either rclpy executor:
    its signature takes (message, info), so rclpy hands it the message info; rclpy 7's
    EventsExecutor passes the pair as one tuple, the SingleThreadedExecutor as two."""

    __signature__ = inspect.Signature([
        inspect.Parameter("message", inspect.Parameter.POSITIONAL_ONLY),
        inspect.Parameter("info", inspect.Parameter.POSITIONAL_ONLY)])

    def __init__(self, callback: Callable[[Any, dict | None], None]) -> None:
        self._callback = callback

    def __call__(self, *args) -> None:
        message, info = args if len(args) == 2 else args[0]
        self._callback(message, info)


def make_executor(kind: str = "events") -> rclpy.executors.Executor:
    """Return the EventsExecutor (lower per-message overhead) or a SingleThreadedExecutor."""
    if kind == "events":
        try:
            from rclpy.experimental import EventsExecutor
            return EventsExecutor()
        except ImportError:  # pragma: no cover - rclpy without the experimental executor
            pass
    return rclpy.executors.SingleThreadedExecutor()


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
    with a one-line reason, before rcl would print its own error and raise RCLError. The
    process's participant takes this package's discovery profile (discovery.py) unless the
    user chose one."""
    command_line = CommandLine.parse(sys.argv if args is None else args)
    use_participant_profile()
    try:
        rclpy.init(args=args, **options)
    except RuntimeError as error:  # rclpy's RCLError
        raise ArgumentError(f"invalid arguments: {rcl_error_text(error)}") from None
    return command_line


def freeze_start_up_objects() -> None:
    """Collect once, then move every object alive (modules, the node, its core: they live as
    long as the process) out of the cyclic collector's reach (gc.freeze). A full collection
    over them took 8 to 13 ms, i.e. 8 to 13 late periods of a 1 kHz loop in a row whenever
    Python ran one; after the freeze it scans only what the loop made since."""
    gc.collect()
    gc.freeze()


def run_node(factory: Callable[[], Node], args: list[str] | None = None,
             executor: str | None = None) -> int:
    """Run one node in the Jazzy idiom; return the exit status.

    Exit status: 0 after SIGINT / SIGTERM (or a managed node's shutdown transition); 1 when
    the teardown hangs, or when a start gate (processes.START_GATE, set by bringup) was not
    opened before its supervisor ended or within START_GATE_TIMEOUT s; 2 for a command line or
    start-up parameters the node cannot run with (a params file that is missing, not YAML or
    names no entry for this node; a value of the wrong type, out of range or refused by the
    node's checks), each with a one-line reason on stderr and before the node publishes
    anything.

    Once started, the node's start-up objects are frozen out of the cyclic garbage collector
    (`freeze_start_up_objects`). SIGINT and SIGTERM end the spin loop at the next event or
    within 0.1 s (the handlers only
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
        held = wait_at_start_gate(stop)  # a supervisor's (bringup's) go, when it set one
        if held is not None:
            logger.warning(f"not started: {held}")
            return 0 if stop.received is not None else 1
        try:
            _COMMAND_LINE = init_rclpy(args, signal_handler_options=SignalHandlerOptions.NO)
        except ArgumentError as error:
            logger.fatal(str(error))
            return 2
        node = None
        try:
            node = factory()
            start = getattr(node, "start", None)  # a managed node's autostart (configure, activate)
            if start is not None:
                start()
        except ArgumentError as error:
            logger.fatal(f"invalid arguments: {error}")
            rclpy.try_shutdown()
            return 2
        except (ValueError, TypeError, ParameterException, NameValidationException) as error:
            logger.fatal(f"invalid parameters: {one_line(error)}")
            if node is not None:
                node.destroy_node()
            rclpy.try_shutdown()
            return 2
        finally:
            _COMMAND_LINE = None
        freeze_start_up_objects()
        kind = executor or os.environ.get("AFSMC_PENDULUM_EXECUTOR", "events")
        spinner = make_executor(kind)
        try:
            spinner.add_node(node)
            # a managed node ends once finalized (`ros2 lifecycle set <node> shutdown`)
            spin_until_stopped(spinner, node, stop,
                               until=lambda: getattr(node, "lifecycle_state", "") == "finalized")
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        finally:
            stop.ignore()  # a second signal during teardown is no error
            shut_down(spinner, node, first=getattr(node, "close", None))
    return 0
