"""Where the installed package is: its console scripts and its site-packages (ament index).

bringup starts the executables that `ros2 run afsmc_pendulum <exe>` starts, with the package's
installed site-packages first on PYTHONPATH (as in a sourced workspace), so the nodes run the
*installed* code.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from afsmc_common.paths import PACKAGE

from .launch_plan import BringupError


def find_executable(name: str, package: str = PACKAGE) -> Path:
    """Return lib/<package>/<name> under the package's ament prefix, as `ros2 run` finds it."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_prefix
    except ImportError as error:  # pragma: no cover - ament_index_python ships with rclpy
        raise BringupError(f"cannot look up executables: {error}") from None
    try:
        prefix = Path(get_package_prefix(package))
    except (PackageNotFoundError, ValueError) as error:
        raise BringupError(f"package {package} not found ({error}); build it with colcon and put its "
                           "install prefix on AMENT_PREFIX_PATH") from None
    path = prefix / "lib" / package / name
    if not (path.is_file() and os.access(path, os.X_OK)):
        raise BringupError(f"no executable {name} in {path.parent} (is the package built and installed?)")
    return path


def package_python_path(package: str = PACKAGE) -> Path | None:
    """Return the package's installed site-packages (what sourcing its setup script puts first on
    PYTHONPATH, and what its console scripts need to find their entry points), if it exists."""
    try:
        from ament_index_python.packages import get_package_prefix
        prefix = Path(get_package_prefix(package))
    except Exception:  # not installed: find_executable says so
        return None
    path = prefix / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    return path if path.is_dir() else None


def child_environment(base: dict[str, str] | None = None) -> dict[str, str]:
    """Return the nodes' environment: LOCALHOST discovery unless the user chose a range, and the
    package's site-packages on PYTHONPATH as in a sourced workspace."""
    env = dict(os.environ if base is None else base)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["PYTHONUNBUFFERED"] = "1"
    site = package_python_path()
    paths = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    if site is not None and str(site) not in paths:
        env["PYTHONPATH"] = os.pathsep.join([str(site), *paths])
    return env
