"""The launch file's arguments: it declares ``namespace``,
``use_sim_time``, ``log_level`` and ``record`` with descriptions, and every node action
gets them (its namespace and the TF / clock remappings, use_sim_time as a parameter, the
log level as a ROS argument; record adds the recorder). Evaluated against stand-ins of
launch / launch_ros (tools/colcon_check.py; they are not installable here), on the
repository's launch file; test_colcon.py does the same on the installed one."""
from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("colcon_check", ROOT / "tools" / "colcon_check.py")
check = importlib.util.module_from_spec(_spec)
sys.modules.setdefault("colcon_check", check)
_spec.loader.exec_module(check)

LAUNCH = ROOT / "launch" / "closed_loop.launch.py"
PARAMS = str(ROOT / "config" / "nodes")


def _launch(**arguments: str) -> dict:
    return check.evaluate_launch_file(LAUNCH, dict(os.environ), sys.executable,
                                      params_dir=PARAMS, **arguments)


def test_declares_the_ros_arguments_with_descriptions():
    declared = {a["name"]: a for a in _launch()["arguments"]}
    for name, default in (("namespace", ""), ("use_sim_time", "true"), ("log_level", "info"),
                          ("record", "false")):
        assert declared[name]["default"] == default, declared[name]
        assert len(declared[name]["description"]) > 20, declared[name]


def test_defaults_start_the_demo_graph_at_the_root_without_recording():
    nodes = _launch()["nodes"]
    assert sorted(n["executable"] for n in nodes) == sorted(check.ros_nodes())
    for n in nodes:
        assert n["namespace"] == "" and n["remappings"] == []
        assert n["ros_arguments"] == ["--log-level", "info"]
        params = [p for p in n["parameters"] if isinstance(p, dict)]
        assert params and all(p["use_sim_time"] is True for p in params)
    manager = next(n for n in nodes if n["executable"] == "lifecycle_manager")
    assert {"node_names": ["risk_estimator"]}.items() <= manager["parameters"][1].items()


def test_every_node_gets_namespace_sim_time_log_level_and_record(tmp_path):
    bag = str(tmp_path / "r1.mcap")
    nodes = _launch(namespace="/r1/", use_sim_time="false", log_level="debug", record=bag)[
        "nodes"]
    assert sorted(n["executable"] for n in nodes) == sorted(
        check.ros_nodes() + ("mcap_recorder",))
    for n in nodes:
        assert n["namespace"] == "r1", n
        assert sorted(map(tuple, n["remappings"])) == [
            ("/clock", "clock"), ("/tf", "tf"), ("/tf_static", "tf_static")], n
        assert n["ros_arguments"] == ["--log-level", "debug"]
        assert all(p["use_sim_time"] is False
                   for p in n["parameters"] if isinstance(p, dict)), n
    recorder = next(n for n in nodes if n["executable"] == "mcap_recorder")
    assert recorder["arguments"] == ["-o", bag]
    default = next(n for n in _launch(record="true")["nodes"]
                   if n["executable"] == "mcap_recorder")
    assert default["arguments"] == []          # the recorder's own default file name


@pytest.mark.parametrize("name,value", [("use_sim_time", "maybe"), ("log_level", "loud")])
def test_a_bad_value_is_refused_with_one_line(name, value):
    with pytest.raises(Exception, match=f"{name} must be"):
        _launch(**{name: value})


MONITOR_LAUNCH = ROOT / "launch" / "path_monitor.launch.py"


def _monitor(**arguments: str) -> dict:
    return check.evaluate_launch_file(MONITOR_LAUNCH, dict(os.environ), sys.executable,
                                      params_dir=PARAMS, **arguments)


def _given(node: dict) -> dict:
    return {k: v for p in node["parameters"] if isinstance(p, dict) for k, v in p.items()}


def test_path_monitor_launch_starts_the_monitor_and_its_lifecycle_manager():
    declared = {a["name"]: a for a in _monitor()["arguments"]}
    for name in ("map", "path_topic", "robot", "footprint", "namespace", "use_sim_time"):
        assert len(declared[name]["description"]) > 20, declared[name]
    nodes = {n["executable"]: n for n in _monitor()["nodes"]}
    assert sorted(nodes) == ["lifecycle_manager", "path_monitor"]
    assert _given(nodes["lifecycle_manager"])["node_names"] == ["path_monitor"]
    for n in nodes.values():
        assert [p for p in n["parameters"] if isinstance(p, str)] == [
            f"{PARAMS}/{n['executable']}.yaml"]
        assert n["namespace"] == "" and _given(n)["use_sim_time"] is False
    # empty arguments keep the YAML's values: no override but use_sim_time
    assert _given(nodes["path_monitor"]) == {"use_sim_time": False}


def test_path_monitor_launch_arguments_become_the_monitor_parameters(tmp_path):
    nodes = {n["executable"]: n for n in _monitor(
        map="office", path_topic="planner/path", robot="rpp_diffdrive", footprint="0.2",
        pose_topic="none", namespace="/robot1", use_sim_time="true")["nodes"]}
    assert _given(nodes["path_monitor"]) == {
        "map": "office", "path_topic": "planner/path", "robot": "rpp_diffdrive",
        "footprint_radius": 0.2, "pose_topic": "", "use_sim_time": True}
    for n in nodes.values():
        assert n["namespace"] == "robot1"
        assert ("/tf", "tf") in map(tuple, n["remappings"])


@pytest.mark.parametrize("name,value", [("footprint", "wide"), ("use_sim_time", "maybe"),
                                        ("log_level", "loud")])
def test_a_bad_path_monitor_launch_value_is_refused_with_one_line(name, value):
    with pytest.raises(Exception, match=f"{name} must be"):
        _monitor(**{name: value})
