"""nodes/views.py writes MarkerArray and Path straight to CDR: the bytes must read back, in
rclpy and in rosbags (an independent CDR reader), as the message built the ordinary way,
and have the length rclpy's serializer gives it (the only bytes that may differ are the
alignment padding, which rclpy leaves uninitialised)."""
from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("rclpy")
from builtin_interfaces.msg import Time  # noqa: E402
from geometry_msgs.msg import Point, PoseStamped, Quaternion  # noqa: E402
from nav_msgs.msg import Path  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from std_msgs.msg import ColorRGBA  # noqa: E402
from visualization_msgs.msg import Marker, MarkerArray  # noqa: E402

from density_planner_ros.core.world.geometry import Obstacle  # noqa: E402
from density_planner_ros.nodes import views  # noqa: E402

STAMP_NS = 1_234 * 1_000_000_000 + 567_891


def _rosbags():
    typesys = pytest.importorskip("rosbags.typesys")
    return typesys.get_typestore(typesys.Stores.ROS2_JAZZY)


def _as_msg(data: views.MarkerData, frame: str) -> Marker:
    """The same marker built the ordinary way, field by field."""
    m = Marker(ns=data.ns, id=data.id, type=data.type, action=data.action)
    m.header.frame_id = frame
    m.header.stamp = Time(sec=STAMP_NS // 10**9, nanosec=STAMP_NS % 10**9)
    m.pose.position = Point(x=data.position[0], y=data.position[1], z=data.position[2])
    m.pose.orientation.w = 1.0
    m.scale.x, m.scale.y, m.scale.z = data.scale
    m.color = ColorRGBA(r=data.color[0], g=data.color[1], b=data.color[2], a=data.color[3])
    for p in ([] if data.points is None else data.points):
        m.points.append(Point(x=float(p[0]), y=float(p[1]), z=float(p[2])))
    for c in ([] if data.colors is None else data.colors):
        m.colors.append(ColorRGBA(r=float(c[0]), g=float(c[1]), b=float(c[2]), a=float(c[3])))
    return m


@pytest.mark.parametrize("hover", [False, True])
def test_marker_array_bytes_equal_rclpys(hover):
    rng = np.random.default_rng(3)
    obstacles = [Obstacle((1.0, -0.5, 0.3) if hover else (1.0, -0.5), 0.2),
                 Obstacle((2.0, 0.5, 0.1) if hover else (2.0, 0.5), 0.1)]
    pos = views.positions_3d(np.cumsum(rng.normal(size=(3 * 4 + 1, 3 if hover else 2)),
                                       axis=0))
    chunks = [(views.positions_3d(rng.normal(size=(2, 5, 3 if hover else 2))),
               np.log(rng.uniform(size=(2, 5)))) for _ in range(2)]
    chunks[1][1][0, 2] = -np.inf                       # a sample without a density
    markers = [views.clear_marker(), *views.obstacle_markers(obstacles, hover),
               *views.reference_markers(pos, 4, {0: True, 1: False}),
               views.reachable_marker(chunks)]
    frame = "map" if hover else "odom_é"               # a non-ASCII frame: UTF-8 lengths
    raw = views.marker_array_cdr(markers, frame, STAMP_NS)
    expected = MarkerArray(markers=[_as_msg(m, frame) for m in markers])
    reference = serialize_message(expected)
    assert len(raw) == len(reference)
    back = deserialize_message(raw, MarkerArray)
    assert back == deserialize_message(reference, MarkerArray)     # colours as float32
    other = _rosbags().deserialize_cdr(raw, "visualization_msgs/msg/MarkerArray")
    assert [m.ns for m in other.markers] == [m.ns for m in expected.markers]
    assert other.markers[-1].points[-1].x == expected.markers[-1].points[-1].x
    assert other.markers[1].header.frame_id == frame
    assert [m.ns for m in back.markers] == ["", "obstacles", "obstacles", "reference",
                                            "reference", "reference", "reachable"]
    assert back.markers[0].action == Marker.DELETEALL
    assert [m.color.g for m in back.markers[3:6]] == pytest.approx([0.8, 0.1, 0.3])
    reach = back.markers[-1]
    assert len(reach.points) == 2 * 2 * 5 - 1          # the -inf sample is left out
    # every drawn step has one sample at relative density 1 (yellow: r = 0.99)
    assert sum(math.isclose(c.r, 0.99, abs_tol=1e-6) for c in reach.colors) == 4


def test_empty_marker_array():
    raw = views.marker_array_cdr([], "map", 0)
    assert raw == serialize_message(MarkerArray())          # no padding to differ in


def test_path_bytes_equal_rclpys():
    xyz = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 0.5], [-3.0, 0.25, 1.0]])
    yaw = np.array([0.0, 1.0, -3.0])
    raw = views.path_cdr(xyz, yaw, "map", STAMP_NS)
    expected = Path()
    expected.header.frame_id = "map"
    expected.header.stamp = Time(sec=STAMP_NS // 10**9, nanosec=STAMP_NS % 10**9)
    for (x, y, z), th in zip(xyz, yaw):
        p = PoseStamped()
        p.header = expected.header
        p.pose.position = Point(x=x, y=y, z=z)
        p.pose.orientation = Quaternion(z=math.sin(th / 2), w=math.cos(th / 2))
        expected.poses.append(p)
    assert len(raw) == len(serialize_message(expected))
    assert deserialize_message(raw, Path) == expected
    other = _rosbags().deserialize_cdr(raw, "nav_msgs/msg/Path")
    assert [p.pose.orientation.z for p in other.poses] == pytest.approx(np.sin(yaw / 2))


def test_density_colors_map_the_ends():
    c = views.density_colors(np.array([0.0, 1.0, np.nan, 2.0]))
    assert c.shape == (4, 4)
    assert c[0] == pytest.approx([0.27, 0.0, 0.33, 0.8])
    assert c[1] == pytest.approx([0.99, 0.9, 0.13, 0.8])
    assert c[2] == pytest.approx(c[0]) and c[3] == pytest.approx(c[1])   # clipped
