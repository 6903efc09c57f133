"""Shared fixtures: the repository root on sys.path, an isolated ROS environment per test, and
the `ros` marker that `make test-core` leaves out."""

from __future__ import annotations

import fcntl
import importlib.abc
import os
import sys
import tempfile
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

# --- the `ros` marker and `make test-core` -------------------------------------------------------
# A test needs ROS when it uses the ros_env fixture (ROS processes), rclpy or message types in its
# own process, or the colcon-installed package: it is marked `ros` (a module of such tests says
# `pytestmark = ROS` after its imports). `make test-core` (AFSMC_TEST_CORE=1, -m "not ros") runs
# the rest with every ROS import made to fail, so that a core test that reaches ROS, itself or
# through the product code, fails instead of passing on a machine that happens to have ROS.
ROS = pytest.mark.ros
_ROS_MODULE = "pytestmark = ROS"
CORE_ONLY = os.environ.get("AFSMC_TEST_CORE") == "1"
_ROS_TOP = {"rclpy", "rcl_interfaces", "builtin_interfaces", "ament_index_python", "launch",
            "launch_ros", "rpyutils", "rmw", "rcutils", "std_srvs"}


class _NoRos(importlib.abc.MetaPathFinder):
    """Refuses every ROS package (`make test-core`)."""

    def find_spec(self, name, path=None, target=None):
        top = name.split(".")[0]
        if top in _ROS_TOP or top.endswith(("_msgs", "_srvs")) or top.startswith("rosidl"):
            raise ImportError(f"{name} imported by a test of `make test-core`: mark the test "
                              "@pytest.mark.ros (or its module `pytestmark = ROS`)")
        return None


if CORE_ONLY:
    sys.meta_path.insert(0, _NoRos())


def pytest_ignore_collect(collection_path, config):
    """In `make test-core`, the modules of ROS tests are not even imported."""
    if CORE_ONLY and collection_path.suffix == ".py" and collection_path.name.startswith("test_"):
        return _ROS_MODULE in collection_path.read_text()
    return None


def pytest_collection_modifyitems(config, items):
    for item in items:
        if "ros_env" in getattr(item, "fixturenames", ()):
            item.add_marker(ROS)


# rclpy contexts made inside the test process read this too: no DDS traffic leaves the machine.
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

# Domain ids 1..100 are left to people, 140..219 and 230..232 to manual runs and benchmarks; tests
# claim one of the others with an exclusive lock file, so that two suites running at once on one
# machine (a developer's and CI's, say) never share a domain.
_TEST_DOMAIN_IDS = [*range(101, 140), *range(220, 230)]
_LOCK_DIR = Path(tempfile.gettempdir()) / "afsmc_pendulum_ros_domains"


def claim_domain_id() -> tuple[int, object]:
    """Return a free test domain id and the open lock file that holds it (close to release)."""
    _LOCK_DIR.mkdir(exist_ok=True)
    start = os.getpid() % len(_TEST_DOMAIN_IDS)
    for _attempt in range(200):
        for offset in range(len(_TEST_DOMAIN_IDS)):
            domain_id = _TEST_DOMAIN_IDS[(start + offset) % len(_TEST_DOMAIN_IDS)]
            handle = open(_LOCK_DIR / f"{domain_id}.lock", "w")
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                handle.close()
                continue
            return domain_id, handle
        time.sleep(0.1)
    raise RuntimeError(f"no free ROS domain id among {_TEST_DOMAIN_IDS} (locks in {_LOCK_DIR})")


@pytest.fixture
def ros_env():
    """Environment for a multi-process ROS test: its own ROS_DOMAIN_ID, discovery on localhost."""
    domain_id, lock = claim_domain_id()
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("AMENT_PREFIX_PATH", f"{ROOT / 'install' / 'afsmc_pendulum'}:{Path(sys.prefix)}")
    env["PYTHONUNBUFFERED"] = "1"
    try:
        yield env
    finally:
        lock.close()
