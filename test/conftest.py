"""Shared fixtures: the repository root on sys.path, and an isolated ROS environment per test."""

from __future__ import annotations

import itertools
import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

# Domain ids 1..100 are left to people; tests draw from 101..230, offset by the pytest process
# so that two suites on one machine do not share one either.
_DOMAIN_IDS = itertools.count(101 + (os.getpid() % 13) * 10)


def next_domain_id() -> int:
    return 101 + (next(_DOMAIN_IDS) - 101) % 130


@pytest.fixture
def ros_env() -> dict[str, str]:
    """Environment for a multi-process ROS test: its own ROS_DOMAIN_ID, discovery on localhost."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(next_domain_id())
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("AMENT_PREFIX_PATH", f"{ROOT / 'install' / 'afsmc_pendulum'}:{Path(sys.prefix)}")
    env["PYTHONUNBUFFERED"] = "1"
    return env
