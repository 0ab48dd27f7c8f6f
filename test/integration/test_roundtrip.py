"""Every density_planner_msgs type crosses a process boundary over DDS unchanged."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from rclpy.serialization import deserialize_message

from density_planner_msgs.msg import (Obstacle, ReferenceTrajectory, RiskReport, Scenario,
                                      SegmentRisk)
from density_planner_msgs.srv import EstimateRisk, PlanReference
from density_planner_ros.core.model.config import load_system_config
from density_planner_ros.core.risk import RiskResult, SegmentRisk as CoreSegmentRisk
from density_planner_ros.core.model.systems import TrackingSystem
from density_planner_ros.core.model.uncertainty import InitialUncertainty
from density_planner_ros.core.world.demo_worlds import default_world_path, load_world
from density_planner_ros.nodes import conversions as cv

ECHO = Path(__file__).with_name("echo_node.py")


def filled_messages():
    cfg = load_system_config("car")
    world = load_world(default_world_path("car"))
    controls = np.array([[1.0, 0.2], [0.5, -0.3]])
    states = TrackingSystem(cfg).reference_rollout(np.array([0.1, -0.2, 0.3]), controls, 50)
    traj = cv.trajectory_to_msg(cfg, states, controls, 50, plan_id=2**50 + 11, frame_id="map")
    # every field finite (a NaN "unknown" bound would not compare equal to itself)
    result = RiskResult("barycentric", "network", 1000, 1e-4,
                        [CoreSegmentRisk(0, 1e-6, np.linspace(0, 1e-7, 50), True, 0.01,
                                         std_error=1e-7, risk_upper=2e-6, prefix_upper=2e-6,
                                         collision_probability=5e-7,
                                         collision_probability_upper=1e-6),
                         CoreSegmentRisk(1, 3e-3, np.linspace(0, 1e-4, 50), False, 0.02,
                                         std_error=1e-4, risk_upper=4e-3, prefix_upper=4e-3,
                                         collision_probability=2e-3,
                                         collision_probability_upper=3e-3)],
                        True, "note", 0.03, std_error=1e-4, total_risk_upper_value=4e-3,
                        collision_probability=2e-3, collision_probability_upper_value=3e-3)
    report = cv.risk_result_to_msg(result, plan_id=traj.plan_id, frame_id="map")
    odom = cv.state_to_odometry(cfg, states[0], InitialUncertainty.from_config(cfg),
                                velocity=[1.0, 0.2])
    return {
        "Obstacle": cv.obstacle_to_msg(world.obstacles[0]),
        "Scenario": cv.world_to_msg(world, frame_id="map"),
        "ReferenceTrajectory": traj,
        "SegmentRisk": report.segments[1],
        "RiskReport": report,
    }, traj, odom, world


def test_every_message_type_round_trips_between_processes(processes, probe):
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    processes.start("echo", [sys.executable, str(ECHO)])
    msgs, traj, odom, world = filled_messages()
    types = {"Obstacle": Obstacle, "Scenario": Scenario, "ReferenceTrajectory": ReferenceTrajectory,
             "SegmentRisk": SegmentRisk, "RiskReport": RiskReport}
    received: dict[str, object] = {}
    pubs = {}
    for name, cls in types.items():
        probe.node.create_subscription(cls, f"/rt/out/{name}",
                                       lambda m, n=name: received.setdefault(n, m), qos)
        pubs[name] = probe.node.create_publisher(cls, f"/rt/in/{name}", qos)
    # wait until the relay subscribed to every input, then publish
    assert probe.spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()),
                            30.0, processes), "echo node did not come up"
    for name, pub in pubs.items():
        pub.publish(msgs[name])
    assert probe.spin_until(lambda: len(received) == len(types), 15.0, processes), \
        f"missing: {set(types) - set(received)}"
    for name in types:
        assert received[name] == msgs[name], name

    est_req = EstimateRisk.Request(trajectory=traj, initial_state=odom, use_initial_state=True,
                                   obstacles=cv.obstacles_to_msg(world.obstacles),
                                   use_obstacles=True)
    resp = probe.call(probe.node.create_client(EstimateRisk, "/rt/estimate_risk"), est_req, 15.0)
    assert deserialize_message(bytes.fromhex(resp.report.reason), EstimateRisk.Request) == est_req
    assert resp.report.plan_id == traj.plan_id and resp.report.segments[0].index == 7

    plan_req = PlanReference.Request(start=[0.0, 0.5, 1.0], goal=[6.0, 0.0], goal_tolerance=0.3,
                                     obstacles=cv.obstacles_to_msg(world.obstacles), segments=9)
    resp = probe.call(probe.node.create_client(PlanReference, "/rt/plan_reference"), plan_req, 15.0)
    assert deserialize_message(bytes.fromhex(resp.message), PlanReference.Request) == plan_req
    assert resp.success and resp.trajectory.plan_id == 9
    assert list(resp.trajectory.states) == [0.0, 0.5, 1.0]
