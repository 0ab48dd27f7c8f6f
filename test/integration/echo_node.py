"""A relay for the round-trip test: every interface type in, the same message out.

Topics ``/rt/in/<Type>`` are republished unchanged on ``/rt/out/<Type>``. The two services
answer with their request, CDR-serialised and hex-encoded, in a text field, and a
response whose other fields are copied from the request, so the caller can compare both
directions.
"""
from __future__ import annotations

import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message

from density_planner_msgs.msg import (Obstacle, ReferenceTrajectory, RiskReport, Scenario,
                                      SegmentRisk)
from density_planner_msgs.srv import EstimateRisk, PlanReference

TYPES = {"Obstacle": Obstacle, "Scenario": Scenario, "ReferenceTrajectory": ReferenceTrajectory,
         "SegmentRisk": SegmentRisk, "RiskReport": RiskReport}
QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                 durability=DurabilityPolicy.TRANSIENT_LOCAL)


def main() -> int:
    rclpy.init(args=sys.argv)
    node = rclpy.create_node("echo")
    for name, cls in TYPES.items():
        pub = node.create_publisher(cls, f"/rt/out/{name}", QOS)
        node.create_subscription(cls, f"/rt/in/{name}", lambda m, p=pub: p.publish(m), QOS)

    def estimate(req, resp):
        resp.report = RiskReport(plan_id=req.trajectory.plan_id,
                                 reason=serialize_message(req).hex(), valid=True,
                                 segments=[SegmentRisk(index=7, risk=0.5)])
        return resp

    def plan(req, resp):
        resp.success = True
        resp.message = serialize_message(req).hex()
        resp.trajectory = ReferenceTrajectory(plan_id=req.segments, states=list(req.start),
                                              controls=list(req.goal))
        return resp

    node.create_service(EstimateRisk, "/rt/estimate_risk", estimate)
    node.create_service(PlanReference, "/rt/plan_reference", plan)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
