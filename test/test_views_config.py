"""The shipped views (config/views/): the RViz config and the Foxglove layout name only
topics of graph/interfaces.py, subscribe latched ones as transient local (else a viewer
opened after the check sees nothing) and show the world, the plans, the reachable set and
the robot; every panel of the Foxglove layout is placed and every placed panel exists."""
from __future__ import annotations

import json
import re
from pathlib import Path

import yaml

from density_planner_ros.graph import interfaces as ifc

VIEWS = Path(__file__).resolve().parents[1] / "config" / "views"
TOPICS = {i.resolved(): i for i in ifc.TOPICS}


def test_rviz_config_uses_the_interfaces_and_their_qos():
    cfg = yaml.safe_load((VIEWS / "density_planner.rviz").read_text())
    vm = cfg["Visualization Manager"]
    assert vm["Global Options"]["Fixed Frame"] == "map"
    displays = vm["Displays"]
    classes = [d["Class"] for d in displays]
    assert {"rviz_default_plugins/TF", "rviz_default_plugins/MarkerArray",
            "rviz_default_plugins/Path", "rviz_default_plugins/Odometry"} <= set(classes)
    shown = set()
    for d in displays:
        if "Topic" not in d:
            continue
        topic = d["Topic"]
        iface = TOPICS[topic["Value"]]                     # a known topic
        # RViz's display of a nav_msgs/OccupancyGrid is its Map display
        display = {"OccupancyGrid": "Map"}.get(iface.type.rsplit("/", 1)[1],
                                               iface.type.rsplit("/", 1)[1])
        assert d["Class"].rsplit("/", 1)[1] == display, d["Name"]
        want = "Transient Local" if iface.latched else "Volatile"
        assert topic["Durability Policy"] == want, d["Name"]
        assert topic["Reliability Policy"] == "Reliable" and topic["Depth"] >= 1
        shown.add(topic["Value"])
    assert {"/risk_markers", "/safe_path", "/reference_path", "/odom"} <= shown
    assert {"/map", "/plan", "/path_risk/markers"} <= shown        # the path monitor's view
    markers = next(d for d in displays if d["Class"].endswith("/MarkerArray"))
    assert set(markers["Namespaces"]) == {"obstacles", "reference", "reachable"}


def _leaves(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    return _leaves(node["first"]) + _leaves(node["second"])


def test_foxglove_layout_uses_the_interfaces():
    layout = json.loads((VIEWS / "density_planner.foxglove.json").read_text())
    panels = layout["configById"]
    assert sorted(_leaves(layout["layout"])) == sorted(panels)
    world = panels["3D!dp_world"]
    assert world["followTf"] == "map"
    assert {"/risk_markers", "/safe_path", "/reference_path", "/odom", "/map", "/plan",
            "/path_risk/markers"} <= set(world["topics"])
    named = set(world["topics"])
    for key, cfg in panels.items():
        if "topicPath" in cfg:
            named.add(cfg["topicPath"])
        if "topicToRender" in cfg:
            named.add(cfg["topicToRender"])
        for p in cfg.get("paths", []):
            topic, field = re.match(r"^(/[\w/]+)\.(\w+)", p["value"]).groups()
            named.add(topic)
            # the plotted field exists in the topic's message type
            assert field in TOPICS[topic].msg_class().get_fields_and_field_types(), p
    assert named <= set(TOPICS), named - set(TOPICS)
