"""path_monitor as a managed node, over DDS with real processes, on the shipped office map
given as its ``map`` parameter (as launch/path_monitor.launch.py gives it).

Unconfigured: no ``check_path``, no map; configure -> inactive, the map published latched
on ``map``, paths on ``plan`` kept but not reported; activate -> ``check_path`` served and
the path that came while inactive reported; deactivate -> every request refused as invalid
"not active", never safe, no topic reports; activate again -> the same answers; cleanup ->
unconfigured, the service gone. A map that does not exist fails configure with one line and
the node stays unconfigured and alive; the lifecycle_manager brings a good one up.
"""
from __future__ import annotations

import math

import pytest

from density_planner_msgs.msg import RiskReport
from density_planner_msgs.srv import CheckPath
from density_planner_ros.core.world.occupancy import load_map_yaml, map_path
from density_planner_ros.graph import interfaces as ifc
from density_planner_ros.graph.processes import LIFECYCLE_MANAGER, manager_command, node_command
from density_planner_ros.nodes.common import qos_of
from density_planner_ros.nodes.lifecycle_manager import LifecycleClient
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid, Path

NODE = "path_monitor"
#: the office world's start, 2 m along the room (free) and 2 m into its wall
SAFE = [(5.4, 7.2), (6.4, 7.2), (7.4, 7.2)]
INTO_WALL = [(5.4, 7.2), (5.4, 8.2), (5.4, 9.2)]
PARAMS = {"map": "office", "footprint_radius": 0.15, "pose_topic": ""}


def path_msg(points) -> Path:
    m = Path()
    m.header.frame_id = "map"
    for x, y in points:
        p = PoseStamped()
        p.header.frame_id = "map"
        p.pose.position.x, p.pose.position.y = float(x), float(y)
        p.pose.orientation.w = 1.0
        m.poses.append(p)
    return m


def test_path_monitor_lifecycle_transitions(processes, probe):
    n = probe.node
    reports: list[RiskReport] = []
    maps: list[OccupancyGrid] = []
    n.create_subscription(RiskReport, ifc.PATH_RISK.name, reports.append,
                          qos_of(ifc.PATH_RISK))
    n.create_subscription(OccupancyGrid, ifc.MAP.name, maps.append, qos_of(ifc.MAP))
    pub_path = n.create_publisher(Path, ifc.NAV2_PLAN.name, qos_of(ifc.NAV2_PLAN))
    client = n.create_client(CheckPath, ifc.CHECK_PATH.name)
    lc = LifecycleClient(n, wait=lambda f, t: probe.spin_until(f.done, t, processes))

    def ask(points) -> RiskReport:
        return probe.call(client, CheckPath.Request(path=path_msg(points)), 30.0).report

    def reported(count: int, timeout: float) -> bool:
        return probe.spin_until(lambda: len(reports) >= count, timeout, processes)

    proc = processes.start(NODE, node_command(NODE, PARAMS))
    assert lc.state(NODE, 60.0) == "unconfigured", proc.tail()
    probe.spin_for(0.5)
    assert not client.service_is_ready() and not maps      # nothing before configure

    assert lc.change(NODE, "configure", 90.0) == (True, "inactive"), proc.tail()
    assert probe.spin_until(lambda: maps, 10.0, processes), "no latched map after configure"
    office = load_map_yaml(map_path("office"))
    grid = maps[-1]
    assert (grid.info.width, grid.info.height) == (office.width, office.height)
    assert grid.header.frame_id == "map"
    assert math.isclose(grid.info.resolution, office.resolution, rel_tol=1e-6)   # float32
    assert sum(v == 100 for v in grid.data) == int(office.occupied.sum())
    assert not client.service_is_ready()
    assert probe.spin_until(lambda: pub_path.get_subscription_count() > 0, 10.0, processes)
    pub_path.publish(path_msg(INTO_WALL))
    assert not reported(1, 2.0), "a report was published while inactive"

    assert lc.change(NODE, "activate", 10.0) == (True, "active")
    assert client.wait_for_service(timeout_sec=10.0)
    # the path that came while inactive is checked on activation
    assert reported(1, 30.0), proc.tail()
    assert reports[0].valid and not reports[0].safe, reports[0].reason
    safe, wall = ask(SAFE), ask(INTO_WALL)
    assert safe.valid and safe.safe and safe.total_risk_upper <= 1e-4, safe.reason
    assert wall.valid and not wall.safe and wall.total_risk > 1.0, wall.reason
    assert wall.total_risk == reports[0].total_risk       # one model, one map, one answer

    assert lc.change(NODE, "deactivate", 10.0) == (True, "inactive")
    for points in (SAFE, INTO_WALL):
        refused = ask(points)
        assert not refused.valid and not refused.safe, refused
        assert "not active" in refused.reason and "inactive" in refused.reason, refused.reason
        assert "\n" not in refused.reason
    before = len(reports)
    pub_path.publish(path_msg(SAFE))
    assert not reported(before + 1, 2.0), "a report was published while inactive"

    assert lc.change(NODE, "activate", 10.0) == (True, "active")
    again = ask(SAFE)
    assert again.valid and again.safe and again.total_risk == safe.total_risk, again.reason
    assert reported(before + 1, 30.0) and reports[-1].safe     # the path kept while inactive

    assert lc.change(NODE, "deactivate", 10.0) == (True, "inactive")
    assert lc.change(NODE, "cleanup", 10.0) == (True, "unconfigured")
    assert probe.spin_until(lambda: not client.service_is_ready(), 5.0), "service kept"
    assert lc.state(NODE, 10.0) == "unconfigured" and proc.alive()
    log = proc.log.read_text(errors="replace")
    assert "Traceback" not in log, log


@pytest.mark.parametrize("params,words", [
    ({"map": "/nonexistent/office.yaml"}, "does not exist"),
    ({"checkpoint": "/nonexistent/car.pt"}, "car.pt"),
])
def test_bad_config_fails_configure_and_the_node_stays_unconfigured(processes, probe, params,
                                                                     words):
    lc = LifecycleClient(probe.node, wait=lambda f, t: probe.spin_until(f.done, t, processes))
    proc = processes.start(NODE, node_command(NODE, {**PARAMS, **params}))
    ok, state = lc.change(NODE, "configure", 90.0)
    assert not ok and "configure failed" in state, state
    assert lc.state(NODE, 10.0) == "unconfigured" and proc.alive()
    log = proc.log.read_text(errors="replace")
    failed = [line for line in log.splitlines() if "configure failed" in line]
    assert len(failed) == 1 and words in failed[0], log
    assert "Traceback" not in log, log
    # configure may be tried again: it fails the same way, the node still up
    assert lc.change(NODE, "configure", 90.0)[0] is False and proc.alive()


def test_the_lifecycle_manager_brings_the_path_monitor_up(processes, probe):
    """The pair launch/path_monitor.launch.py starts: the monitor and a manager of it."""
    n = probe.node
    client = n.create_client(CheckPath, ifc.CHECK_PATH.name)
    lc = LifecycleClient(n, wait=lambda f, t: probe.spin_until(f.done, t, processes))
    proc = processes.start(NODE, node_command(NODE, PARAMS))
    manager = processes.start(LIFECYCLE_MANAGER, manager_command(managed=(NODE,)))
    assert probe.spin_until(lambda: lc.state(NODE, 5.0) == "active", 120.0, processes), \
        (proc.tail(), manager.tail())
    assert client.wait_for_service(timeout_sec=30.0)
    report = probe.call(client, CheckPath.Request(path=path_msg(SAFE)), 30.0).report
    assert report.valid and report.safe, report.reason
    assert probe.spin_until(lambda: "managed nodes active" in manager.log.read_text(
        errors="replace"), 30.0, processes), manager.tail()
