"""Test-side rclpy node for the reliability tests: events, verified plans, reports, poses."""
from __future__ import annotations

import time

import numpy as np

from density_planner_msgs.msg import ReferenceTrajectory, RiskReport, SimEvent
from density_planner_ros.core.model.config import load_system_config
from density_planner_ros.nodes import conversions as cv
from density_planner_ros.nodes.common import EVENTS, LATCHED, STREAM, every_message
from nav_msgs.msg import Odometry
from ros_probe import Probe

#: the latched topics with a deep history on this side: the watch must see every plan and
#: report, also when two arrive while the test process is not scheduled (2 loaded cores)
EVERY = every_message(LATCHED)


class Watch(Probe):
    """Test-side node: every event, verified plan, its report and the true pose, timed."""

    def __init__(self, domain_id: int, system: str = "car"):
        super().__init__(domain_id, "fault_watch")
        self.config = load_system_config(system)
        self.events: list[tuple[float, dict]] = []
        self.plans: dict[int, float] = {}          # plan_id -> first seen
        self.reports: dict[int, RiskReport] = {}
        self.odom: list[tuple[float, np.ndarray]] = []
        n = self.node
        n.create_subscription(SimEvent, "/sim_events", self._event, EVENTS)
        n.create_subscription(ReferenceTrajectory, "/safe_trajectory",
                              lambda m: self.plans.setdefault(m.plan_id, time.monotonic()), EVERY)
        n.create_subscription(RiskReport, "/safe_risk_report",
                              lambda m: self.reports.__setitem__(m.plan_id, m), EVERY)
        n.create_subscription(Odometry, "/odom", self._odom, STREAM)

    def _event(self, msg: SimEvent) -> None:
        self.events.append((time.monotonic(), cv.sim_event_to_dict(msg, self.config)))

    def _odom(self, msg: Odometry) -> None:
        p = msg.pose.pose.position
        self.odom.append((time.monotonic(), np.array([p.x, p.y])))

    def named(self, kind: str) -> list[tuple[float, dict]]:
        return [(t, e) for t, e in self.events if e.get("event") == kind]
