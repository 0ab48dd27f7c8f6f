"""simulator: owns the world and the true robot (a ROS adapter of core.sim_session).

The execution state machine -- holding / executing / finished, accepting certified plans,
segment boundaries, continuations on the move, collisions, the goal -- is
:class:`density_planner_ros.core.sim_session.SimSession` (ROS-free, tested without DDS in
``test/test_sim_session.py``); its module doc is the behaviour. This node maps it onto
the graph:

* publishes the world as ``/scenario`` (latched), then ``/odom`` (true state),
  ``/state_estimate`` (Odometry: the estimate, covariance = its uncertainty) and
  ``/sim_events`` (density_planner_msgs/SimEvent, reliable + transient local, depth 20;
  a holding or segment_start event carries the estimate plans are made from and its
  ``estimate_id``);
* feeds ``/safe_trajectory`` (ReferenceTrajectory; its ``planned_from`` must be the
  current hold's or segment's ``estimate_id``) and ``/safe_risk_report`` (RiskReport,
  re-checked as a certificate: ``conversions.certificate_problem``) into the session;
* advances it from a timer at ``rate`` simulated seconds per wall second (at most 1 s of
  simulated time at once after a stall);
* declares its parameters from :class:`~density_planner_ros.core.sim_session.
  SimulatorSettings` (and :class:`SimulatorNodeSettings` for what only the node uses),
  and publishes ``/diagnostics`` every ``diagnostics_period``: mode, hold, plan, pending
  plan, plans accepted (successes) and refused by reason.

Nothing malformed stops the node: a plan message that cannot be read is refused with its
one-line reason (``plan_rejected``), a report that cannot be read certifies nothing.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from rclpy.node import Node

from density_planner_msgs.msg import ReferenceTrajectory, RiskReport
from density_planner_ros.core.config import ConfigError, load_system_config
from density_planner_ros.core.events import SimEventData
from density_planner_ros.core.settings import setting
from density_planner_ros.core.sim_session import PlanInput, SimSession, SimulatorSettings, StateOut
from density_planner_ros.core.world import default_world_path, load_world
from density_planner_ros.nodes import conversions as cv
from density_planner_ros.nodes import interfaces as ifc
from density_planner_ros.nodes.common import (Health, declare_diagnostics_period,
                                              declare_settings, declare_system,
                                              follow_settings, publisher, run_node,
                                              subscription)


@dataclass(frozen=True)
class SimulatorNodeSettings:
    """The simulator's parameters that only the node uses (the session's are
    :class:`SimulatorSettings`)."""

    world: str = setting("", "World file (path or shipped name such as car_default); "
                         "empty: config/worlds/<system>_default.yaml", read_only=True)
    rate: float = setting(1.0, "Simulated seconds per wall-clock second (1 = real time)",
                          range=(0.05, 100.0))
    child_frame_id: str = setting("base_link", "child_frame_id of the Odometry messages")


class Simulator(Node):
    def __init__(self) -> None:
        super().__init__("simulator")
        self.system_name = declare_system(self)
        self.node_settings = declare_settings(self, SimulatorNodeSettings())
        settings = declare_settings(self, SimulatorSettings())
        self.diagnostics_period = declare_diagnostics_period(self)

        self.config = load_system_config(self.system_name)
        path = self.node_settings.world or default_world_path(self.system_name)
        self.world = load_world(path, self.config)

        self.pub_scenario = publisher(self, ifc.SCENARIO)
        self.pub_odom = publisher(self, ifc.ODOM)
        self.pub_estimate = publisher(self, ifc.STATE_ESTIMATE)
        self.pub_events = publisher(self, ifc.SIM_EVENTS)
        self.health = Health(self, "execution", self.diagnostics_period,
                             values=lambda: self.session.diagnostics(),
                             queue=lambda: 0 if self.session.pending is None else 1)
        self.session = SimSession(self.config, self.world, settings, self._now_ns, self._emit,
                                  log=self._log, on_refused=self.health.refused)
        follow_settings(self, lambda: self.node_settings, self._set_node_settings)
        follow_settings(self, lambda: self.session.settings, self._set_settings)
        subscription(self, ifc.SAFE_TRAJECTORY, self._on_plan)
        subscription(self, ifc.SAFE_RISK_REPORT, self._on_report)

        self.pub_scenario.publish(cv.world_to_msg(self.world, self.get_clock().now().to_msg(),
                                                  settings.frame_id))
        self.session.start()
        self.last_wall = time.monotonic()
        self.step_budget = 0.0
        self.create_timer(self.config.dt / max(self.node_settings.rate, 1.0), self._tick)
        s = self.session
        self.get_logger().info(
            f"{self.system_name} world {path}: start {self.world.start.tolist()}, goal "
            f"{self.world.goal.tolist()} (tol {self.world.goal_tolerance}), "
            f"{len(self.world.obstacles)} obstacles; true initial error "
            f"{s.initial_error.round(4).tolist()}, disturbance "
            f"{s.disturbance.round(4).tolist()}")

    # ------------------------------------------------------------------ parameters
    def _set_node_settings(self, new: SimulatorNodeSettings) -> None:
        self.node_settings = new

    def _set_settings(self, new: SimulatorSettings) -> None:
        self.session.settings = new

    # ------------------------------------------------------------------ inputs
    def _on_plan(self, msg: ReferenceTrajectory) -> None:
        try:
            states, controls, L = cv.trajectory_from_msg(msg, self.config)
            problem = ""
        except ConfigError as exc:
            states, controls, L, problem = np.zeros((0, 0)), np.zeros((0, 0)), 0, str(exc)
        self.session.offer_plan(PlanInput(int(msg.plan_id), int(msg.planned_from), states,
                                          controls, int(L), str(msg.header.frame_id),
                                          cv.stamp_to_ns(msg.header.stamp), problem))

    def _on_report(self, msg: RiskReport) -> None:
        self.session.offer_report(cv.certificate_from_msg(msg))

    def _tick(self) -> None:
        now = time.monotonic()
        self.step_budget += (now - self.last_wall) * self.node_settings.rate / self.config.dt
        self.last_wall = now
        steps = int(self.step_budget)
        self.step_budget -= steps
        self.session.advance(min(steps, 50))    # after a stall, do not jump more than 1 s

    # ------------------------------------------------------------------ outputs
    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _emit(self, out: object) -> None:
        stamp = self.get_clock().now().to_msg()
        frame, child = self.session.settings.frame_id, self.node_settings.child_frame_id
        if isinstance(out, StateOut):
            self.pub_odom.publish(cv.state_to_odometry(
                self.config, out.true_state, None, out.velocity, stamp, frame, child))
            self.pub_estimate.publish(cv.state_to_odometry(
                self.config, out.estimate.state, out.estimate.uncertainty, out.velocity,
                stamp, frame, child))
        elif isinstance(out, SimEventData):
            if out.kind in ("executing", "continued"):
                self.health.success()
            self.pub_events.publish(cv.sim_event_to_msg(self.config, out, stamp, frame, child))

    def _log(self, level: str, text: str) -> None:
        # one call site per severity (rclpy refuses a severity change at a call site)
        log = self.get_logger()
        if level == "debug":
            log.debug(text)
        elif level == "info":
            log.info(text)
        elif level == "warning":
            log.warning(text)
        else:
            log.error(text)


def main(args=None) -> int:
    return run_node(Simulator, args)


if __name__ == "__main__":
    raise SystemExit(main())
