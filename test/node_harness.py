"""Helpers of the node tests: node processes that always die, and an rclpy probe node.

`NodeProcess` starts one node (`python -m module` or an installed executable) with the test's
ROS environment and a status file of its own (AFSMC_STATUS_FILE), and kills it on exit even
when the test fails. `Probe` is an rclpy node in the
test process, on its own context and domain, that records what it hears and can wait for it.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

from afsmc_common import status
from afsmc_common.processes import stop_group

ROOT = Path(__file__).resolve().parent.parent
MODULES = {"pendulum_sim": "pendulum_sim.node", "afsmc_controller": "afsmc_controller.node",
           "orbit_reference": "upo_planner.reference_node"}


class NodeProcess:
    """One node as a child process; a context manager that terminates, then kills, on exit."""

    def __init__(self, name: str, env: dict[str, str], log_dir: Path, ros_args: list[str] = (),
                 executable: str | None = None) -> None:
        env = dict(env)
        paths = [str(ROOT)]
        if executable:
            # what sourcing install/setup.bash adds: the package's site-packages (its entry points)
            prefix = Path(executable).resolve().parent.parent.parent
            version = f"python{sys.version_info.major}.{sys.version_info.minor}"
            paths.append(str(prefix / "lib" / version / "site-packages"))
        if env.get("PYTHONPATH"):
            paths.append(env["PYTHONPATH"])
        env["PYTHONPATH"] = os.pathsep.join(paths)
        command = [executable] if executable else [sys.executable, "-m", MODULES[name]]
        if ros_args:
            command += ["--ros-args", *ros_args]
        self.name = name
        #: the node's status events (afsmc_common.status)
        self.status_path = log_dir / f"{name}.{id(self)}.jsonl"
        env[status.ENVIRONMENT] = str(self.status_path)
        self.stdout_path = log_dir / f"{name}.{id(self)}.out"
        self.stderr_path = log_dir / f"{name}.{id(self)}.err"
        self._stdout = open(self.stdout_path, "w")
        self._stderr = open(self.stderr_path, "w")
        self.process = subprocess.Popen(command, env=env, stdout=self._stdout, stderr=self._stderr,
                                        cwd=ROOT, start_new_session=True)

    def __enter__(self) -> NodeProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.kill()

    def stop(self, signum: int = signal.SIGINT, timeout: float = 20.0) -> int:
        """Send `signum` and return the exit status (kills and fails after `timeout` s)."""
        if self.process.poll() is None:
            self.process.send_signal(signum)
        try:
            return self.process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            raise AssertionError(f"{self.name} did not exit within {timeout} s of signal {signum}") from None

    def kill(self) -> None:
        stop_group(self.process, timeout=5.0, name=self.name)
        for handle in (self._stdout, self._stderr):
            if not handle.closed:
                handle.close()

    def output(self) -> str:
        self._stdout.flush()
        self._stderr.flush()
        return self.stdout_path.read_text() + self.stderr_path.read_text()

    def stderr(self) -> str:
        self._stderr.flush()
        return self.stderr_path.read_text()

    def wait_active(self, timeout: float = 30.0) -> None:
        """Wait for the node's `state` event "active" (a managed node takes no input before)."""
        def check() -> None:
            if self.process.poll() is not None:
                raise AssertionError(f"{self.name} ended: {self.output()[-2000:]}")
        status.wait_for_event(self.status_path, "state", lambda e: e["state"] == "active",
                              timeout=timeout, check=check)

    def last_event(self, event: str) -> dict:
        """The node's last status event named `event` (AssertionError when there is none)."""
        found = status.last_event(self.status_path, event)
        assert found is not None, f"{self.name} emitted no {event!r} event: {self.output()[-2000:]}"
        return found


class Probe:
    """An rclpy node on its own context in the test's ROS domain; records messages per topic."""

    def __init__(self, env: dict[str, str], name: str = "probe") -> None:
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = env["ROS_AUTOMATIC_DISCOVERY_RANGE"]
        self.context = Context()
        rclpy.init(context=self.context, domain_id=int(env["ROS_DOMAIN_ID"]))
        self.node = Node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.messages: dict[str, list] = {}

    def __enter__(self) -> Probe:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    def listen(self, msg_type: type, topic: str, qos, raw: bool = False) -> list:
        received = self.messages.setdefault(topic, [])
        self.node.create_subscription(msg_type, topic, received.append, qos, raw=raw)
        return received

    def spin_until(self, condition: Callable[[], bool], timeout: float = 20.0,
                   what: str = "the condition") -> None:
        """Spin until `condition()` holds; AssertionError after `timeout` s."""
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout} s waiting for {what}")
            self.executor.spin_once(timeout_sec=0.02)

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)

    def wait_for_subscriber(self, publisher, timeout: float = 20.0) -> None:
        self.spin_until(lambda: publisher.get_subscription_count() > 0, timeout,
                        f"a subscriber of {publisher.topic_name}")

    def set_parameters(self, node: str, parameters: list[Parameter], timeout: float = 20.0):
        """Call `node`'s set_parameters service; return its SetParametersResult list."""
        from rcl_interfaces.srv import SetParameters
        client = self.node.create_client(SetParameters, f"{node}/set_parameters")
        try:
            self.spin_until(lambda: client.service_is_ready(), timeout, f"{node}/set_parameters")
            future = client.call_async(SetParameters.Request(
                parameters=[p.to_parameter_msg() for p in parameters]))
            self.spin_until(future.done, timeout, f"{node}/set_parameters to answer")
            return future.result().results
        finally:
            self.node.destroy_client(client)

    def get_parameters(self, node: str, names: list[str], timeout: float = 20.0) -> list:
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python
        client = self.node.create_client(GetParameters, f"{node}/get_parameters")
        try:
            self.spin_until(lambda: client.service_is_ready(), timeout, f"{node}/get_parameters")
            future = client.call_async(GetParameters.Request(names=names))
            self.spin_until(future.done, timeout, f"{node}/get_parameters to answer")
            return [parameter_value_to_python(v) for v in future.result().values]
        finally:
            self.node.destroy_client(client)
