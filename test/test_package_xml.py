"""package.xml declares what the code needs, so ``rosdep install``
gives a stack that runs: every top-level import of the package (and the launch files) and
every message package of graph/interfaces.py is an ``exec_depend``, every third-party
import of the tests an ``exec_depend`` or ``test_depend``, each by its rosdep key."""
from __future__ import annotations

import ast
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from density_planner_ros.graph.interfaces import INTERFACES

ROOT = Path(__file__).resolve().parents[1]
#: import name -> rosdep key, where they differ (rosdistro rosdep/python.yaml: a system
#: package where one exists, else the ``-pip`` key; README "rosdep" lists them)
ROSDEP_KEYS = {
    "numpy": "python3-numpy", "scipy": "python3-scipy", "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib", "tqdm": "python3-tqdm", "torch": "python3-torch",
    "casadi": "casadi-pip",
    "mcap": "mcap-ros2-support",           # the key's pip package depends on mcap
    "mcap_ros2": "mcap-ros2-support",
    "pytest": "python3-pytest", "hypothesis": "python3-hypothesis",
    "xdist": "python3-pytest-xdist",        # the suite's scheduler (test/xdist_groups.py)
    "rosbags": "python3-rosbags-pip",
    "dask": "python3-distributed",          # evaluate --scheduler (dask.distributed)
}
#: ROS packages: the import name is the package name (and the key)
ROS_PACKAGES = {
    "rclpy", "launch", "launch_ros", "ament_index_python", "rcl_interfaces",
    "builtin_interfaces", "lifecycle_msgs", "rosgraph_msgs", "std_msgs", "geometry_msgs",
    "nav_msgs", "visualization_msgs", "diagnostic_msgs", "tf2_msgs", "density_planner_msgs",
}


def _imports(files: list[Path]) -> dict[str, str]:
    """Top-level imported distributions of ``files`` (not the stdlib, not this package,
    not one of the files themselves, e.g. the tests' helpers) -> one file importing it."""
    out: dict[str, str] = {}
    local = {p.stem for p in files}
    for path in files:
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split(".")[0]
                if top in sys.stdlib_module_names or top == "density_planner_ros" or \
                        top in local or top == "__future__":
                    continue
                out.setdefault(top, path.name)
    return out


def _key(name: str) -> str:
    assert name in ROSDEP_KEYS or name in ROS_PACKAGES, \
        f"import {name!r}: add its rosdep key to ROSDEP_KEYS (or ROS_PACKAGES) and package.xml"
    return ROSDEP_KEYS.get(name, name)


def _depends(*tags: str) -> set[str]:
    root = ET.parse(ROOT / "package.xml").getroot()
    return {e.text.strip() for t in tags for e in root.iter(t) if e.text}


def test_every_import_of_the_code_is_an_exec_depend():
    files = sorted((ROOT / "density_planner_ros").rglob("*.py")) + sorted(
        (ROOT / "launch").glob("*.py"))
    imports = _imports(files)
    assert {"rclpy", "torch", "casadi", "launch", "launch_ros", "lifecycle_msgs"} <= set(imports)
    exec_depends = _depends("exec_depend", "depend")
    missing = {f"{_key(m)} (import {m} in {where})" for m, where in imports.items()
               if _key(m) not in exec_depends}
    # the message packages of every topic and service (imported by name at run time)
    missing |= {f"{i.type.split('/')[0]} ({i.name})" for i in INTERFACES
                if i.type.split("/")[0] not in exec_depends}
    assert not missing, "package.xml lacks exec_depend: " + ", ".join(sorted(missing))


def test_every_import_of_the_tests_is_declared():
    imports = _imports(sorted((ROOT / "test").rglob("*.py")))
    declared = _depends("exec_depend", "depend", "test_depend")
    missing = {f"{_key(m)} (import {m} in {where})" for m, where in imports.items()
               if _key(m) not in declared}
    assert not missing, "package.xml lacks test_depend: " + ", ".join(sorted(missing))


def test_an_unknown_import_is_caught(tmp_path):
    f = tmp_path / "mod.py"
    f.write_text("import numpy, os\nfrom made_up_lib.sub import x\nfrom . import y\n")
    assert set(_imports([f])) == {"numpy", "made_up_lib"}
    with pytest.raises(AssertionError, match="ROSDEP_KEYS"):
        _key("made_up_lib")
