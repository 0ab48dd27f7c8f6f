"""Helpers of the node-process tests (test_risk_estimator_process.py,
test_simulator_process.py, test_replanner_process.py, test_reference_planner_process.py,
test_diagnostics.py): real node processes over DDS, driven and watched by a test-side node
that publishes what an outside process would. Each test's ROS domain comes from the run's
pool (the ``domain_id`` fixture, test/ros_domains.py).
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from ros_probe import Probe  # noqa: F401  (test/ros_probe.py)

#: a test-side reader/client that keeps everything (several publishers on /diagnostics,
#: many answers in flight on one client)
DEEP = QoSProfile(depth=500, history=HistoryPolicy.KEEP_LAST,
                  reliability=ReliabilityPolicy.RELIABLE)


def now_stamp(node):
    return node.get_clock().now().to_msg()


def stamp_at(node, offset_s: float):
    """A stamp ``offset_s`` seconds from now (negative: in the past)."""
    from builtin_interfaces.msg import Time
    ns = node.get_clock().now().nanoseconds + int(offset_s * 1e9)
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def epoch_stamp(sec: int = 1):
    """1970-01-01T00:00:01 (a clock that was never set)."""
    from builtin_interfaces.msg import Time
    return Time(sec=int(sec), nanosec=0)


def car_config():
    from density_planner_ros.core.model.config import load_system_config
    return load_system_config("car")


def car_plan(node, controls, start=(0.0, 0.0, 0.0), L: int = 50, plan_id: int = 1,
             frame_id: str = "map", stamp=None):
    """A car ReferenceTrajectory whose states are the rollout of ``controls``, stamped now."""
    from density_planner_ros.core.model.systems import TrackingSystem
    from density_planner_ros.nodes import conversions as cv
    cfg = car_config()
    u = np.atleast_2d(np.asarray(controls, dtype=float))
    states = TrackingSystem(cfg).reference_rollout(np.asarray(start, float), u, L)
    return cv.trajectory_to_msg(cfg, states, u, L, plan_id,
                                now_stamp(node) if stamp is None else stamp, frame_id)


def car_scenario(node, obstacles: Sequence[tuple[float, float, float]], system: str = "car",
                 frame_id: str = "map", start=(0.0, 0.0, 0.0), goal=(6.0, 0.0),
                 goal_tolerance: float = 0.3):
    """A Scenario message built field by field (so that it can carry what a World refuses)."""
    from density_planner_msgs.msg import Obstacle, Scenario
    from geometry_msgs.msg import Point
    msg = Scenario()
    msg.header.frame_id = frame_id
    msg.header.stamp = now_stamp(node)
    msg.system = system
    msg.start = [float(v) for v in start]
    msg.goal = [float(v) for v in goal]
    msg.goal_tolerance = float(goal_tolerance)
    msg.obstacles = [Obstacle(center=Point(x=float(x), y=float(y), z=0.0), radius=float(r))
                     for x, y, r in obstacles]
    return msg


def car_estimate(node, pose=(0.0, 0.0, 0.0), frame_id: str = "map", stamp=None):
    """A /state_estimate Odometry at ``pose`` with the car's default uncertainty."""
    from density_planner_ros.core.model.uncertainty import InitialUncertainty
    from density_planner_ros.nodes import conversions as cv
    cfg = car_config()
    return cv.state_to_odometry(cfg, pose, InitialUncertainty.from_config(cfg),
                                stamp=now_stamp(node) if stamp is None else stamp,
                                frame_id=frame_id)


def diagnostics_by_node(arrays) -> dict[str, dict[str, str]]:
    """The latest key/values per status name of DiagnosticArray messages."""
    out: dict[str, dict[str, str]] = {}
    for arr in arrays:
        for st in arr.status:
            out[st.name] = {"level": str(int.from_bytes(st.level, "little")
                                         if isinstance(st.level, bytes) else int(st.level)),
                            "message": st.message, **{kv.key: kv.value for kv in st.values}}
    return out


def one_line(text: str) -> bool:
    return bool(text) and "\n" not in text


def finite(v: str) -> bool:
    try:
        return math.isfinite(float(v))
    except ValueError:
        return False
