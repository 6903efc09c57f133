"""A bag's run as arrays: the step from messages to numbers that the report (and tests) use.

`load_run(path)` reads a finished bag (ours: simulate's or the recorder's) and returns a
`BagRun`: per measurement stamp t_k, phi and phi_dot from joint_states, delta_l from the command
answering it, the controller's signals from controller_state (phi_ref, s, ...), and the run
information of the metadata records. A simulated run with a sensor model also holds the true
state (true_state): phi and phi_dot are then the true state at each measurement's own stamp,
the measurement kept as `measured_phi` / `measured_phi_dot`. A rig's angle-only bag has no rate:
phi_dot is then the controller's estimate, error_rate + phi_dot_ref at that stamp. Messages are
decoded with afsmc_common.codec.decode_joint_state (no ROS needed); samples are joined by header
stamp, so the arrays line up even when the recorder received the topics in a different order.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from afsmc_common import contract
from afsmc_common.codec import decode_joint_state
from afsmc_common.stamps import time_from_nanoseconds

from .bag_reader import BagError, check_file

NAMESPACE = "/" + contract.NAMESPACE


@dataclass
class BagRun:
    """One run read back from a bag; arrays share the index of `stamps_ns` (measurements)."""

    path: Path
    stamps_ns: np.ndarray
    t: np.ndarray
    phi: np.ndarray
    phi_dot: np.ndarray
    delta_l: np.ndarray
    signals: dict[str, np.ndarray]
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    #: what joint_states carried (NaN rate: an angle-only sensor)
    measured_phi: np.ndarray | None = None
    measured_phi_dot: np.ndarray | None = None
    #: where phi, phi_dot come from: "joint_states", "true_state", or for an angle-only bag
    #: "joint_states, rate estimated by the controller"
    state_source: str = "joint_states"

    @property
    def name(self) -> str:
        run = self.metadata.get("afsmc_pendulum", {})
        return (run.get("scenario") or self.metadata.get("run", {}).get("scenario")
                or self.metadata.get("scenario", {}).get("name") or self.path.stem)

    def signal(self, name: str) -> np.ndarray:
        """A controller_state signal by name (NaN where it was not recorded)."""
        return self.signals.get(name, np.full(len(self.t), math.nan))

    @property
    def duration(self) -> float:
        """The run's duration [s]: as recorded by simulate or bringup when the measurements reach
        it (to within two periods: a delayed sensor's last one comes early), else first to last
        measurement (a run cut short, or a rig's recording)."""
        span = float(self.t[-1] - self.t[0]) if len(self.t) else 0.0
        recorded = (self.metadata.get("afsmc_pendulum", {}).get("duration")
                    or self.metadata.get("bringup", {}).get("duration"))
        if recorded is not None:
            try:
                value = float(json.loads(recorded))
            except (ValueError, TypeError):
                return span
            period = self.control_period if len(self.t) > 1 else 0.0
            if span >= value - 2.0 * period:
                return value
        return span

    @property
    def control_period(self) -> float:
        steps = np.diff(self.stamps_ns)
        return float(np.median(steps)) / 1e9 if steps.size else math.nan


@dataclass
class _Messages:
    """A bag's JointState topics by header stamp, and its metadata records."""

    states: dict[int, tuple[float, float]] = field(default_factory=dict)
    true_states: dict[int, tuple[float, float]] = field(default_factory=dict)
    commands: dict[int, float] = field(default_factory=dict)
    controller: dict[int, dict[str, float]] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)


def _read_messages(path: Path, namespace: str) -> _Messages:
    """Read the bag's joint_states, true_state, command and controller_state under
    `namespace` (BagError naming the file if it cannot be read)."""
    read = _Messages()
    states, true_states, commands, controller = read.states, read.true_states, read.commands, read.controller
    metadata = read.metadata
    topics = {f"{namespace}/joint_states", f"{namespace}/true_state", f"{namespace}/command",
              f"{namespace}/controller_state"}
    try:
        with path.open("rb") as stream:
            reader = make_reader(stream)
            if reader.get_header().profile != "ros2":
                raise BagError(f"{path}: not a ROS 2 bag (MCAP profile is not 'ros2')")
            for record in reader.iter_metadata():
                metadata[record.name] = dict(record.metadata)
            for _, channel, message in reader.iter_messages(topics=sorted(topics), log_time_order=True):
                decoded = decode_joint_state(message.data)
                stamp = decoded.stamp_ns
                if channel.topic.endswith("/joint_states") or channel.topic.endswith("/true_state"):
                    velocity = decoded.velocity[0] if len(decoded.velocity) else math.nan
                    (states if channel.topic.endswith("/joint_states") else true_states)[stamp] = (
                        decoded.position[0], velocity)
                # the first command / controller_state of a stamp is its answer (a stale
                # controller's zero commands may reuse the last sample's stamp later)
                elif channel.topic.endswith("/command"):
                    commands.setdefault(stamp, decoded.position[0])
                else:
                    controller.setdefault(stamp, dict(zip(decoded.name, decoded.position)))
    except BagError:
        raise
    except Exception as error:  # noqa: BLE001 - the mcap library raises many kinds
        raise BagError(f"{path}: cannot read the bag ({type(error).__name__}: {error}); "
                       "if it was cut short, run `recover` on it first") from None
    return read


def load_run(path: str | Path, namespace: str = NAMESPACE) -> BagRun:
    """Read the run in the finished bag `path` (topics under `namespace`)."""
    path = check_file(path)
    read = _read_messages(path, namespace)
    states, true_states, commands, controller = read.states, read.true_states, read.commands, read.controller
    metadata = read.metadata
    if not states:
        raise BagError(f"{path}: no {namespace}/joint_states messages")
    stamps = np.array(sorted(states), dtype=np.int64)
    nan = math.nan
    names = sorted({name for values in controller.values() for name in values})
    signals = {name: np.array([controller.get(int(s), {}).get(name, nan) for s in stamps]) for name in names}
    measured_phi = np.array([states[int(s)][0] for s in stamps])
    measured_phi_dot = np.array([states[int(s)][1] for s in stamps])
    phi, phi_dot = measured_phi.copy(), measured_phi_dot.copy()
    parts = []
    true = np.array([int(s) in true_states for s in stamps], dtype=bool)
    if true.any():  # the true state wherever the bag holds it
        phi[true] = [true_states[int(s)][0] for s in stamps[true]]
        phi_dot[true] = [true_states[int(s)][1] for s in stamps[true]]
        parts.append("true_state" if true.all()
                     else f"true_state at {int(true.sum())} of {len(stamps)} stamps")
    if not true.all():
        parts.append("joint_states" if not true.any() else "joint_states elsewhere")
        if "error_rate" in signals and "phi_dot_ref" in signals:  # no measured rate: the estimate
            estimate = signals["error_rate"] + signals["phi_dot_ref"]
            use = ~true & np.isnan(measured_phi_dot) & np.isfinite(estimate)
            if use.any():
                phi_dot[use] = estimate[use]
                parts.append(f"rate estimated by the controller at {int(use.sum())} stamps"
                             if use.sum() < (~true).sum() else "rate estimated by the controller")
    source = ", ".join(parts)
    return BagRun(
        path=path, stamps_ns=stamps,
        t=np.array([time_from_nanoseconds(int(s)) for s in stamps]),
        phi=phi, phi_dot=phi_dot, measured_phi=measured_phi, measured_phi_dot=measured_phi_dot,
        state_source=source,
        # no command at all: the uncontrolled pendulum, whose command is 0 (as in simulate's rows)
        delta_l=np.array([commands.get(int(s), nan if commands else 0.0) for s in stamps]),
        signals=signals, metadata=metadata)
