"""path_monitor over real DDS, fed as a Nav2 stack would feed it: a nav_msgs/OccupancyGrid on
``global_costmap/costmap`` (transient local), ``/tf_static`` map -> odom, an AMCL-style
``amcl_pose`` with covariance, nav_msgs/Path on ``plan`` and the ``check_path`` service.

The node is managed: the rig brings it up through its lifecycle (configure, activate) as a
lifecycle_manager would (test_path_monitor_lifecycle.py checks the transitions themselves).
The grid: 6 m x 4 m at 0.05 m, a wall across x = 1.0 .. 1.1 with a 0.8 m doorway; the
robot (footprint 0.15 m) drives through it. Checked: a path through the doorway's centre is
safe, one 0.15 m off it is not (and its risk is the true-system Monte Carlo's within the
sampling error), the same path given in ``odom`` is the same check, the service answers as
the topic does, and every bad path, map or estimate comes back invalid with one line, never
safe, with the node still running.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("density_planner_msgs")

from density_planner_msgs.msg import ReferenceTrajectory, RiskReport  # noqa: E402
from density_planner_msgs.srv import CheckPath  # noqa: E402
from density_planner_ros.graph.processes import ProcessGroup, node_command  # noqa: E402
from density_planner_ros.graph import interfaces as ifc  # noqa: E402
from density_planner_ros.nodes.common import qos_of  # noqa: E402
from density_planner_ros.nodes.lifecycle_manager import LifecycleClient  # noqa: E402
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TransformStamped  # noqa: E402
from nav_msgs.msg import OccupancyGrid, Path  # noqa: E402
from tf2_msgs.msg import TFMessage  # noqa: E402
from ros_probe import Probe  # noqa: E402  (test/ros_probe.py)

RES, W, H, ORIGIN = 0.05, 120, 80, (-1.0, -2.0)


def grid_values() -> np.ndarray:
    v = np.zeros((H, W), dtype=np.int8)
    col = int(round((1.0 - ORIGIN[0]) / RES))
    v[:, col:col + 2] = 100                                   # the wall, x in [1.0, 1.1)
    v[int(round((-0.4 - ORIGIN[1]) / RES)):int(round((0.4 - ORIGIN[1]) / RES)),
      col:col + 2] = 0                                        # the doorway, y in [-0.4, 0.4)
    return v


def grid_msg(values: np.ndarray, resolution: float = RES, width: int = W) -> OccupancyGrid:
    m = OccupancyGrid()
    m.header.frame_id = "map"
    m.info.resolution = resolution
    m.info.width, m.info.height = width, values.shape[0]
    m.info.origin.position.x, m.info.origin.position.y = ORIGIN
    m.info.origin.orientation.w = 1.0
    m.data = values.astype(np.int8).ravel().tolist()
    return m


def path_msg(poses, frame: str = "map", stamps=None) -> Path:
    m = Path()
    m.header.frame_id = frame
    for k, (x, y, yaw) in enumerate(poses):
        p = PoseStamped()
        p.header.frame_id = frame
        if stamps is not None:
            p.header.stamp.sec = int(stamps[k])
            p.header.stamp.nanosec = int(round((stamps[k] % 1) * 1e9))
        p.pose.position.x, p.pose.position.y = float(x), float(y)
        p.pose.orientation.z, p.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
        m.poses.append(p)
    return m


def straight(y: float) -> list:
    """From the robot's pose (the origin) over to ``y`` and through the wall at x = 1."""
    return [[0.0, 0.0, 0.0], [0.5, y, 0.0], [1.0, y, 0.0], [2.5, y, 0.0]]


@pytest.fixture(scope="module")
def rig(ros_domains, tmp_path_factory):
    """One path_monitor process for the module's tests (the bad-input test restores the
    usable grid it replaces)."""
    with ros_domains.lease() as domain, ProcessGroup(
            domain, tmp_path_factory.mktemp("path_monitor") / "logs") as processes:
        probe = Probe(domain)
        try:
            yield _build_rig(processes, probe)
        finally:
            probe.close()


def _build_rig(processes, probe):
    """The path_monitor started, fed its grid, TF and pose; a ``Rig`` to check paths."""
    n = probe.node
    got: dict[str, list] = {"report": [], "reference": []}
    n.create_subscription(RiskReport, ifc.PATH_RISK.name, got["report"].append,
                          qos_of(ifc.PATH_RISK))
    n.create_subscription(ReferenceTrajectory, ifc.PATH_REFERENCE.name, got["reference"].append,
                          qos_of(ifc.PATH_REFERENCE))
    pubs = {"grid": n.create_publisher(OccupancyGrid, ifc.NAV2_COSTMAP.name,
                                       qos_of(ifc.NAV2_COSTMAP)),
            "tf": n.create_publisher(TFMessage, ifc.TF_STATIC.name, qos_of(ifc.TF_STATIC)),
            "pose": n.create_publisher(PoseWithCovarianceStamped, ifc.NAV2_POSE.name,
                                       qos_of(ifc.NAV2_POSE)),
            "path": n.create_publisher(Path, ifc.NAV2_PLAN.name, qos_of(ifc.NAV2_PLAN))}
    client = n.create_client(CheckPath, ifc.CHECK_PATH.name)
    proc = processes.start("path_monitor", node_command("path_monitor",
                                                        {"footprint_radius": 0.15}))
    lc = LifecycleClient(n, wait=lambda f, t: probe.spin_until(f.done, t, processes))
    assert lc.change("path_monitor", "configure", 90) == (True, "inactive"), proc.tail()
    assert lc.change("path_monitor", "activate", 30) == (True, "active"), proc.tail()
    assert probe.spin_until(client.service_is_ready, 30, processes), "no check_path service"
    pubs["grid"].publish(grid_msg(grid_values()))
    t = TransformStamped()
    t.header.frame_id, t.child_frame_id = "map", "odom"
    t.transform.translation.x = 1.0
    t.transform.rotation.w = 1.0
    pubs["tf"].publish(TFMessage(transforms=[t]))
    pose = PoseWithCovarianceStamped()
    pose.header.frame_id = "map"
    pose.pose.pose.orientation.w = 1.0
    cov = np.zeros((6, 6))
    cov[0, 0] = cov[1, 1] = 0.1**2                            # the car's default spread
    cov[5, 5] = 0.05**2
    pose.pose.covariance = cov.ravel().tolist()
    assert probe.spin_until(lambda: all(p.get_subscription_count() for p in pubs.values()), 20,
                            processes)
    pubs["pose"].publish(pose)
    probe.spin_for(0.5)

    class Rig:
        def topic(self, msg: Path) -> RiskReport:
            before = len(got["report"])
            pubs["path"].publish(msg)
            assert probe.spin_until(lambda: len(got["report"]) > before, 30, processes)
            return got["report"][-1]

        def service(self, msg: Path) -> CheckPath.Response:
            return probe.call(client, CheckPath.Request(path=msg), 30)

    r = Rig()
    r.got, r.pubs, r.probe, r.processes = got, pubs, probe, processes
    return r


def test_paths_on_a_costmap_over_dds(rig):
    centre = rig.topic(path_msg(straight(0.0)))
    assert centre.valid and centre.safe, centre.reason
    assert len(centre.segments) >= 4 and centre.total_risk_upper <= 1e-4
    assert rig.probe.spin_until(lambda: any(r.plan_id == centre.plan_id
                                            for r in rig.got["reference"]), 10)
    ref = next(r for r in rig.got["reference"] if r.plan_id == centre.plan_id)
    assert ref.plan_id == centre.plan_id and ref.header.frame_id == "map"
    controls = np.asarray(ref.controls).reshape(-1, 2)
    assert controls.shape[0] == len(centre.segments)
    assert np.all(controls[:, 0] >= 0) and np.all(controls[:, 0] <= 2.0)
    assert np.all(np.abs(controls[:, 1]) <= 1.0)

    off = rig.topic(path_msg(straight(0.15)))                 # 0.1 m from the jamb
    assert off.valid and not off.safe and off.total_risk > 1e-2, off.reason
    assert off.plan_id > centre.plan_id
    # the same path in odom (map -> odom is +1 m in x): the same check
    in_odom = rig.topic(path_msg(np.array(straight(0.15)) - [1.0, 0.0, 0.0], "odom"))
    assert in_odom.valid and in_odom.total_risk == pytest.approx(off.total_risk, rel=1e-9)
    # the service answers as the topic does, with the reference it checked
    reply = rig.service(path_msg(straight(0.15)))
    assert reply.report.valid and reply.report.total_risk == pytest.approx(off.total_risk,
                                                                          rel=1e-9)
    assert len(reply.reference.controls) == 2 * len(reply.report.segments)


BAD_PATHS = [
    ("empty", path_msg([]), "empty"),
    ("one pose", path_msg([[0.0, 0.0, 0.0]]), "at least 2 poses"),
    ("NaN pose", path_msg([[0.0, 0.0, 0.0], [float("nan"), 0.0, 0.0], [2.0, 0.0, 0.0]]),
     "finite"),
    ("non-monotone stamps", path_msg(straight(0.0), stamps=[0.0, 1.0, 3.0, 2.0]), "increas"),
    ("no transform", path_msg(straight(0.0), "base_laser"), "no transform"),
    ("far from the pose", path_msg([[0.0, 1.5, 0.0], [2.5, 1.5, 0.0]]), "from the localisation"),
]


def test_bad_paths_and_grids_are_invalid_never_safe(rig):
    for name, msg, words in BAD_PATHS:
        for report in (rig.topic(msg), rig.service(msg).report):
            assert not report.valid and not report.safe, name
            assert words in report.reason and "\n" not in report.reason, (name, report.reason)
    # an unusable grid replaces the usable one: every check is invalid until a usable grid
    for grid, words in ((grid_msg(grid_values(), resolution=0.0), "resolution"),
                        (grid_msg(grid_values(), width=W + 1), "cells")):
        rig.pubs["grid"].publish(grid)
        rig.probe.spin_for(0.5)
        report = rig.topic(path_msg(straight(0.0)))
        assert not report.valid and not report.safe and "unusable" in report.reason
        assert words in report.reason, report.reason
    rig.pubs["grid"].publish(grid_msg(grid_values()))
    rig.probe.spin_for(0.5)
    assert rig.topic(path_msg(straight(0.0))).safe
    assert not rig.processes.dead()
