"""graph/interfaces.py is the one table of names: relative names everywhere except the
globals ROS keeps global, every entry usable (type installed, QoS known), the code names no
topic or service by a literal, and a bag's namespace is found or refused with one line."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

from density_planner_ros.graph import interfaces as ifc
from density_planner_ros.nodes.common import QOS_PROFILES
from density_planner_ros.nodes.replay_options import namespace_mover

ROOT = Path(__file__).resolve().parents[1]
#: absolute by ROS convention (helper topics such as /clock and /tf may join them)
GLOBAL = {"/diagnostics", "/clock", "/tf", "/tf_static", "/rosout", "/parameter_events"}


def test_names_are_relative_except_the_ros_globals():
    names = [i.name for i in ifc.INTERFACES]
    assert len(names) == len(set(names))
    for i in ifc.INTERFACES:
        assert not i.name.startswith("/") or i.name in GLOBAL, i.name
        assert i.kind in ("topic", "service")
        assert i.qos in QOS_PROFILES and i.qos in ifc.QOS_TEXT, i.name
        assert i.publishers and i.subscribers and i.description, i.name
        assert i.msg_class().__name__ == i.type.rsplit("/", 1)[1]
        assert ("/srv/" in i.type) == (i.kind == "service"), i.name
    assert ifc.SCENARIO.resolved("r1") == "/r1/scenario"
    assert ifc.REPLANNER_STATUS.resolved("/r2/") == "/r2/replanner/status"
    assert ifc.DIAGNOSTICS.resolved("r1") == "/diagnostics"
    assert ifc.SCENARIO.resolved("") == "/scenario"
    assert ifc.TF.resolved("r1") == "/r1/tf" and ifc.TF.resolved("") == "/tf"
    assert ifc.SCENARIO.latched and not ifc.RISK_REPORT.latched


def _literal_names(path: Path) -> list[tuple[int, str]]:
    """String literals given as the name argument of create_publisher / _subscription /
    _service / _client (the second positional argument) in one source file."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and \
                node.func.attr in ("create_publisher", "create_subscription",
                                   "create_service", "create_client") and \
                len(node.args) >= 2 and isinstance(node.args[1], ast.Constant):
            out.append((node.lineno, node.args[1].value))
    return out


def test_no_topic_or_service_literal_in_the_code():
    files = sorted((ROOT / "density_planner_ros").rglob("*.py")) + [
        ROOT / "tools" / "colcon_check.py"]
    found = {f"{p.relative_to(ROOT)}:{line}: {name}" for p in files
             for line, name in _literal_names(p) if name not in GLOBAL}
    assert not found, "name these in graph/interfaces.py: " + ", ".join(sorted(found))


def test_bag_namespace_is_found_from_the_scenario_topic():
    assert ifc.bag_namespace(["/scenario", "/odom", "/diagnostics"]) == ""
    assert ifc.bag_namespace(["/r1/scenario", "/r1/odom", "/diagnostics"]) == "/r1"
    assert ifc.bag_namespace(["/a/b/scenario"]) == "/a/b"
    assert ifc.bag_namespace(["/r1/scenario", "/r2/scenario"], "r2") == "/r2"
    with pytest.raises(ValueError, match=r"several namespaces \(/r1, /r2\).*--namespace"):
        ifc.bag_namespace(["/r1/scenario", "/r2/scenario"])


def test_replay_namespace_moves_the_robot_and_keeps_the_globals():
    move = namespace_mover(["/r1/scenario", "/r1/replanner/status", "/diagnostics"], "r2")
    assert move("/r1/scenario") == "/r2/scenario"
    assert move("/r1/replanner/status") == "/r2/replanner/status"
    assert move("/diagnostics") == "/diagnostics"
    root = namespace_mover(["/scenario", "/odom", "/tf", "/other", "/diagnostics"], "/r3")
    assert root("/odom") == "/r3/odom" and root("/other") == "/other"
    assert root("/tf") == "/r3/tf"
    assert root("/diagnostics") == "/diagnostics"
    back = namespace_mover(["/r1/scenario"], "/")
    assert back("/r1/scenario") == "/scenario"
    assert namespace_mover(["/r1/scenario"], None)("/r1/scenario") == "/r1/scenario"
