"""core/executive/odometry.py's planar frames and bag-eval's reading of /odom in `odom` (REP 105):
the true path goes into the scenario's frame through /tf_static, and a bag whose /odom
frame has no transform to it is refused with one line."""
from __future__ import annotations

import math
from types import SimpleNamespace as NS

import numpy as np
import pytest

from density_planner_ros.analysis.bag_eval import odom_in_frame
from density_planner_ros.core.model.config import ConfigError
from density_planner_ros.core.executive.odometry import frame_pose, states_in_frame, static_frames


def _tf(parent: str, child: str, x: float, y: float, yaw: float) -> NS:
    q = NS(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
    return NS(header=NS(frame_id=parent), child_frame_id=child,
              transform=NS(translation=NS(x=x, y=y, z=0.0), rotation=q))


def _odom(frame: str, x: float, y: float, yaw: float) -> NS:
    q = NS(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
    return NS(header=NS(frame_id=frame), pose=NS(pose=NS(position=NS(x=x, y=y, z=0.0),
                                                           orientation=q)))


def test_a_chain_of_static_frames():
    frames = static_frames([NS(transforms=[_tf("map", "odom", 1.0, 2.0, math.pi / 2)]),
                            NS(transforms=[_tf("odom", "base", 1.0, 0.0, 0.0)])])
    assert frame_pose(frames, "map", "map") == pytest.approx([0, 0, 0, 0])
    # base sits 1 m along odom's x axis, which points along map's y axis
    assert frame_pose(frames, "map", "base") == pytest.approx([1.0, 3.0, 0.0, math.pi / 2])
    assert frame_pose(frames, "odom", "map") is None           # not an ancestor
    q = states_in_frame(np.array([[1.0, 0.0, math.pi]]), frame_pose(frames, "map", "odom"), 3)
    assert q[0] == pytest.approx([1.0, 3.0, -math.pi / 2])


def test_bag_eval_reads_odom_through_tf_static(car_config):
    tf = [NS(transforms=[_tf("map", "odom", 0.5, 0.0, 0.0)])]
    odom = [(1, _odom("odom", 1.0, 1.0, 0.25)), (2, _odom("map", 3.0, 0.0, 0.0))]
    path = odom_in_frame(odom, tf, "map", car_config)
    assert path == pytest.approx(np.array([[1.5, 1.0, 0.25], [3.0, 0.0, 0.0]]))
    with pytest.raises(ConfigError, match="no transform map -> odom"):
        odom_in_frame(odom, [], "map", car_config)
