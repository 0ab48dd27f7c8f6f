"""grid_navigator: the office demo's stand-in for a Nav2 stack (core/executive/grid_navigator.py).

* publishes the world's occupancy grid on ``map`` (nav_msgs/OccupancyGrid, transient local,
  as map_server does) -- the path monitor checks against it;
* at every ``holding`` event of the simulator: plans a nav_msgs/Path on the grid from the
  hold's estimate to the world's goal, calls the path monitor's ``check_path`` and, while
  the monitor says unsafe, re-plans with the next clearance-cost weight (the repair);
* the first certified path is executed: the reference the monitor checked it as goes out
  on ``safe_trajectory`` (planned from the hold's estimate) with the monitor's report on
  ``safe_risk_report`` -- the simulator re-checks that certificate before it moves;
* ``grid_navigator/status`` (ReplanStatus, one per hold): how many paths it took, the
  first one's bound and the executed one's, or why none was certified.

All of it runs on the executor thread: the service is called asynchronously and its reply
continues the hold's attempts.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from rclpy.node import Node

from density_planner_msgs.msg import ReplanStatus, SimEvent
from density_planner_msgs.srv import CheckPath
from density_planner_ros.core.model.config import ConfigError, load_system_config
from density_planner_ros.core.executive.grid_navigator import GridNavigator, NavigatorSettings, Step
from density_planner_ros.core.world.demo_worlds import load_world
from density_planner_ros.nodes import conversions as cv
from density_planner_ros.graph import interfaces as ifc
from density_planner_ros.nodes import views
from density_planner_ros.core.model.settings import RobotSettings, nested, setting
from density_planner_ros.nodes.common import declare_settings, publisher, run_node, subscription
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path


#: s (wall) a hold waits for the monitor's replies before its next announcement restarts it
REPLY_WAIT = 30.0


@dataclass(frozen=True)
class GridNavigatorParameters:
    """Every parameter of the office demo's navigator: the robot, its world and the
    executive's."""

    robot: RobotSettings = nested(RobotSettings, "the robot")
    world: str = setting("", "World file with a map (start, goal, grid); empty: the shipped "
                         "car_office world", read_only=True)
    navigator: NavigatorSettings = nested(NavigatorSettings, "the executive's")


#: the node's parameters (config/nodes/grid_navigator.yaml: tools/node_params.py)
PARAMETERS = GridNavigatorParameters


class GridNavigatorNode(Node):
    def __init__(self) -> None:
        super().__init__("grid_navigator")
        params = declare_settings(self, GridNavigatorParameters())
        world_file, self.settings = params.world, params.navigator
        self.config = load_system_config(params.robot.name)
        self.world = load_world(world_file or "car_office", self.config)
        if self.world.occupancy is None:
            raise ConfigError(f"world {world_file} has no map")
        self.navigator = GridNavigator(self.world.occupancy, tuple(self.world.goal),
                                       self.settings)
        self.pub_map = publisher(self, ifc.MAP)
        self.pub_plan = publisher(self, ifc.SAFE_TRAJECTORY)
        self.pub_path = publisher(self, ifc.SAFE_PATH)
        self.pub_report = publisher(self, ifc.SAFE_RISK_REPORT)
        self.pub_status = publisher(self, ifc.NAVIGATOR_STATUS)
        self.client = self.create_client(CheckPath, ifc.CHECK_PATH.name)
        subscription(self, ifc.SIM_EVENTS, self._on_event)
        self.busy_hold = 0                 # the hold whose attempts are under way
        self.served_hold = 0               # the last hold a path was executed for
        self.busy_since = 0.0
        self.estimate_id = 0
        self.pub_map.publish(cv.occupancy_to_msg(self.world.occupancy,
                                                   self.get_clock().now().to_msg()))
        self.get_logger().info(f"office navigator: goal {self.world.goal.tolist()}, "
                               f"clearance {self.settings.clearance} m, weights "
                               f"{list(self.settings.clearance_weights)}")

    def _on_event(self, msg: SimEvent) -> None:
        try:
            ev = cv.sim_event_from_msg(msg, self.config)
        except (ConfigError, TypeError, ValueError) as exc:
            self.get_logger().warning(f"ignoring /sim_events message: {exc}")
            return
        if ev.kind != "holding" or ev.estimate is None:
            return
        if ev.hold_id == self.served_hold:
            return                        # a re-announcement of a hold already served
        if ev.hold_id == self.busy_hold and time.monotonic() - self.busy_since < REPLY_WAIT:
            return                        # its paths are being checked
        if not self.client.service_is_ready():
            return                        # the monitor is not up yet: the next announcement
        self.busy_hold, self.estimate_id = ev.hold_id, ev.estimate.id
        self.busy_since = time.monotonic()
        self._next(self.navigator.begin(ev.hold_id, ev.estimate.state[:2]))

    def _next(self, step: Step) -> None:
        if step.action == "check":
            path = Path()
            path.header.frame_id = self.world.occupancy.frame_id
            path.header.stamp = self.get_clock().now().to_msg()
            for x, y, yaw in step.poses:
                p = PoseStamped()
                p.header = path.header
                p.pose.position.x, p.pose.position.y = float(x), float(y)
                p.pose.orientation.z, p.pose.orientation.w = np.sin(yaw / 2), np.cos(yaw / 2)
                path.poses.append(p)
            future = self.client.call_async(CheckPath.Request(path=path))
            future.add_done_callback(self._on_reply)
            return
        self._status(step)
        self.busy_hold = 0

    def _on_reply(self, future) -> None:
        try:
            reply = future.result()
        except Exception as exc:  # the service failed: the hold is tried again later
            self.get_logger().warning(f"check_path failed: {exc}")
            self.busy_hold = 0
            return
        if self.navigator.attempts[-1].hold_id != self.busy_hold:
            return                        # a late reply for a hold that was restarted
        r = reply.report
        a = self.navigator.attempts[-1]            # the attempt this reply judges
        step = self.navigator.judge(bool(r.safe), float(r.total_risk_upper), r.reason,
                                    valid=bool(r.valid))
        self.get_logger().info(f"hold {a.hold_id}: path at clearance weight {a.weight:g}: "
                               f"{'SAFE' if a.safe else 'UNSAFE'} (risk bound "
                               f"{a.risk_upper:.3g}){': ' + r.reason if r.reason else ''}")
        if step.action == "execute":
            ref = reply.reference
            ref.planned_from = self.estimate_id
            self.pub_plan.publish(ref)
            self.pub_path.publish(views.trajectory_path_cdr(ref, self.config.state_dim,
                                                            self.config.position_dim))
            self.pub_report.publish(r)
            self.served_hold = a.hold_id
        self._next(step)

    def _status(self, step: Step) -> None:
        """One ReplanStatus per hold: the first path's bound, the executed one's, how many
        paths it took (the repair), or why none was certified."""
        mine = [a for a in self.navigator.attempts if a.hold_id == self.busy_hold]
        m = ReplanStatus()
        m.header.frame_id = self.world.occupancy.frame_id
        m.header.stamp = self.get_clock().now().to_msg()
        m.event = ReplanStatus.PLAN if step.action == "execute" else ReplanStatus.INFEASIBLE
        m.hold_id, m.attempt, m.planned_from = self.busy_hold, len(mine), self.estimate_id
        m.feasible = step.action == "execute"
        m.reason = " ".join((step.reason or (f"certified after {len(mine) - 1} repair(s)"
                                             if len(mine) > 1 else "certified")).split())
        if mine:
            m.initial_total_risk_upper = _finite(mine[0].risk_upper)
            m.total_risk_upper = _finite(mine[-1].risk_upper)
        m.threshold = float(self.world.threshold)
        self.pub_status.publish(m)
        if step.action == "give_up":
            self.get_logger().error(f"hold {self.busy_hold}: {step.reason}")


def _finite(v: float) -> float:
    """A bound for a message: a NaN (no verdict) or infinity is its most unsafe value, 1."""
    return float(v) if np.isfinite(v) else 1.0


def main(args=None) -> int:
    return run_node(GridNavigatorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
