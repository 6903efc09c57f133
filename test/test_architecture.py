"""The packages form a one-way stack: every import points down, no two packages import each
other, and the core (every module but the ROS adapters of ROS_MODULES) imports no ROS package.

Imports are read from the source with `ast`, those inside functions included (a lazy import is
an edge like any other), relative imports resolved against the importing module. Edit LAYERS
when a package is added, ROS_MODULES when a module starts talking to ROS.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

import pytest

ROOT = Path(__file__).resolve().parent.parent

#: package -> layer: a module imports packages of lower layers only (its own layer: none)
LAYERS = {
    "afsmc_common": 0,          # the contract and the plumbing
    "pendulum_sim": 1,          # the plant
    "pendulum_bag": 1,          # the bag format, recorder and player
    "afsmc_controller": 2,      # the controller (its nominal model is pendulum_sim.model)
    "upo_planner": 2,           # references and the UPO search (the model and its RK4)
    "pendulum_experiment": 3,   # scenarios, offline loop, simulate, bringup, report, replay
    "pendulum_ensemble": 4,     # many experiments
}

#: the modules that talk to ROS; every other product module is core
#: (bringup's split adds "pendulum_experiment.graph")
ROS_MODULES = {
    "afsmc_common.runtime",
    "afsmc_common.managed",
    "pendulum_sim.node",
    "afsmc_controller.node",
    "upo_planner.reference_node",
    "pendulum_bag.recorder",
    "pendulum_bag.player",
    "pendulum_experiment.bringup",
    "pendulum_experiment.graph_watch",
    "pendulum_experiment.installed",
}

#: top-level names of ROS packages, beside every *_msgs, *_srvs, rosidl* and rclpy*
ROS_PACKAGES = {"rclpy", "rcl_interfaces", "builtin_interfaces", "ament_index_python", "launch",
                "launch_ros", "rpyutils", "rmw", "rcutils", "std_srvs"}

#: top-level directories that are not product code (they may import anything)
NOT_PRODUCT = {"test", "bench", "scripts", "launch", "build", "install", "log", "runs", "docs",
               "config", "resource"}


def is_ros(name: str) -> bool:
    top = name.split(".")[0]
    return top in ROS_PACKAGES or top.endswith(("_msgs", "_srvs")) or top.startswith(("rosidl", "rclpy"))


class Edge(NamedTuple):
    module: str   # the importing module, e.g. pendulum_sim.node
    target: str   # what it names, e.g. afsmc_common.codec.JointStateLayout
    where: str    # file:line
    lazy: bool    # inside a function


def product_packages() -> list[str]:
    return sorted(p.parent.name for p in ROOT.glob("*/__init__.py")
                  if p.parent.name not in NOT_PRODUCT and not p.parent.name.startswith("."))


def module_files() -> dict[str, Path]:
    """{dotted module name: file} of every product module."""
    found = {}
    for package in product_packages():
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return found


def resolve(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    """The absolute name an ImportFrom starts from (`from ..a import b` in p.q.m -> p.a)."""
    if node.level == 0:
        return node.module or ""
    package = module.split(".") if is_package else module.split(".")[:-1]
    if node.level - 1 >= len(package):
        raise AssertionError(f"{module}:{node.lineno}: relative import above its top package")
    base = package[:len(package) - (node.level - 1)]
    return ".".join([*base, *([node.module] if node.module else [])])


def read_imports(module: str, source: str, where: str, is_package: bool = False) -> Iterator[Edge]:
    """Every import of `source` (module level, and inside functions, classes, if and try)."""
    tree = ast.parse(source)
    inside = {id(child) for function in ast.walk(tree)
              if isinstance(function, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
              for child in ast.walk(function) if child is not function}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield Edge(module, alias.name, f"{where}:{node.lineno}", id(node) in inside)
        elif isinstance(node, ast.ImportFrom):
            base = resolve(module, is_package, node)
            for alias in node.names:  # `from pkg import mod` names pkg.mod (or a name in pkg)
                target = base if alias.name == "*" else f"{base}.{alias.name}"
                yield Edge(module, target, f"{where}:{node.lineno}", id(node) in inside)


MODULES = module_files()
EDGES = [edge for name, path in MODULES.items()
         for edge in read_imports(name, path.read_text(), str(path.relative_to(ROOT)),
                                  path.name == "__init__.py")]


def package_of(name: str) -> str:
    return name.split(".")[0]


def product_target(name: str) -> str | None:
    """The product module (or package) an imported name lies in, or None (not product code)."""
    parts = name.split(".")
    while parts and ".".join(parts) not in MODULES:
        parts.pop()
    return ".".join(parts) or None


def product_edges() -> Iterator[tuple[Edge, str]]:
    """(edge, target module) of every import of one product package by another."""
    for edge in EDGES:
        target = product_target(edge.target)
        if target is not None and package_of(target) != package_of(edge.module):
            yield edge, target


def describe(edges) -> str:
    return "\n".join(f"  {e.where}: {e.module} imports {e.target}{' (inside a function)' if e.lazy else ''}"
                     for e in edges)


def test_the_layer_map_names_every_product_package():
    missing = [p for p in product_packages() if p not in LAYERS]
    assert not missing, f"put {missing} on a layer of LAYERS ({Path(__file__).name})"
    stale = sorted(m for m in ROS_MODULES if package_of(m) in product_packages() and m not in MODULES)
    assert not stale, f"ROS_MODULES names modules that do not exist: {stale}"


@pytest.mark.parametrize("package", sorted(LAYERS))
def test_imports_point_down_the_stack(package):
    if not (ROOT / package / "__init__.py").is_file():
        pytest.skip(f"no package {package} in this tree")
    upward = [edge for edge, target in product_edges() if package_of(edge.module) == package
              and LAYERS.get(package_of(target), len(LAYERS)) >= LAYERS[package]]
    assert not upward, (f"{package} sits on layer {LAYERS[package]} and may import lower layers only:\n"
                        + describe(upward))


def test_no_cycle_between_packages():
    graph: dict[str, set[str]] = {p: set() for p in product_packages()}
    for edge, target in product_edges():
        graph[package_of(edge.module)].add(package_of(target))
    done: set[str] = set()

    def cycle_from(package: str, path: list[str]) -> list[str] | None:
        if package in path:
            return path[path.index(package):] + [package]
        if package in done:
            return None
        for other in sorted(graph[package]):
            if found := cycle_from(other, [*path, package]):
                return found
        done.add(package)
        return None

    for package in sorted(graph):
        if cycle := cycle_from(package, []):
            steps = set(zip(cycle, cycle[1:]))
            evidence = [e for e, t in product_edges() if (package_of(e.module), package_of(t)) in steps]
            pytest.fail(f"packages import each other: {' -> '.join(cycle)}\n" + describe(evidence))


def test_core_modules_import_no_ros():
    """No ROS package, and no product module that talks to ROS, is imported by a core module,
    lazily or not: the core runs, and is tested, without ROS."""
    wrong = [e for e in EDGES if e.module not in ROS_MODULES
             and (is_ros(e.target) or product_target(e.target) in ROS_MODULES)]
    assert not wrong, ("core modules import ROS (move the import into an adapter, or name the "
                       "module in ROS_MODULES if it is one):\n" + describe(wrong))


def test_the_reader_finds_lazy_and_relative_imports():
    source = ("from . import sibling\nfrom ..other import thing\nimport numpy\n"
              "def f():\n    import rclpy.node\n    from .sibling import x\n")
    got = {(e.target, e.lazy) for e in read_imports("pkg.sub.mod", source, "mod.py")}
    assert got == {("pkg.sub.sibling", False), ("pkg.other.thing", False), ("numpy", False),
                   ("rclpy.node", True), ("pkg.sub.sibling.x", True)}
    package = read_imports("pkg", "from .a import b\n", "pkg/__init__.py", is_package=True)
    assert {e.target for e in package} == {"pkg.a.b"}
    assert is_ros("sensor_msgs.msg") and is_ros("rosidl_runtime_py") and is_ros("ament_index_python")
    assert not is_ros("rosbags.typesys") and not is_ros("mcap.reader")
