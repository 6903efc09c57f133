"""Shared fixtures: the repository root on sys.path, and an isolated ROS environment per test."""

from __future__ import annotations

import fcntl
import os
import sys
import tempfile
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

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
