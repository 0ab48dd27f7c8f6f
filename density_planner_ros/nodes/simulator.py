"""simulator: owns the world and the true robot (a ROS adapter of core.executive.simulator).

The execution state machine -- holding / executing / finished, accepting certified plans,
segment boundaries, continuations on the move, collisions, the goal -- is
:class:`density_planner_ros.core.executive.simulator.SimSession` (ROS-free, tested without DDS in
``test/test_simulator_executive.py``); its module doc is the behaviour. This node maps it onto
the graph:

* publishes the world as ``/scenario`` (latched), then ``/odom`` (true state),
  ``/state_estimate`` (Odometry: the estimate, covariance = its uncertainty) and
  ``/sim_events`` (density_planner_msgs/SimEvent, reliable + transient local, depth 20;
  a holding or segment_start event carries the estimate plans are made from and its
  ``estimate_id``);
* feeds ``/safe_trajectory`` (ReferenceTrajectory; its ``planned_from`` must be the
  current hold's or segment's ``estimate_id``) and ``/safe_risk_report`` (RiskReport,
  re-checked as a certificate: ``conversions.certificate_problem``) into the session;
* advances it from a timer on the wall clock (steady time) at ``rate`` simulated seconds
  per wall second (at most 1 s of simulated time at once after a stall), and owns
  **simulated time**: it starts at the wall-clock time of the node's start-up and runs
  only as the session advances. It is published on ``/clock`` (rosgraph_msgs/Clock) after
  every advance and stamps everything the node publishes and everything the session
  measures (freshness, start delay, hold re-announcements), whatever ``use_sim_time``
  says: the other nodes run on it with ``use_sim_time:=true`` (the bringup sets it); this
  node's own ROS clock (``use_sim_time``, its diagnostics timer) follows ``/clock`` too;
* publishes TF as REP 105 has it: ``map -> odom`` once on ``/tf_static`` (latched; the
  identity: the simulated localisation is absolute, ``/state_estimate`` is already in
  ``map``, so the odom frame does not drift from it) and ``odom -> base_link`` on ``/tf``
  with every state publication (``publish_rate``): the state estimate, where the robot
  believes it is. ``/odom`` is the true state (the simulator's ground truth) in frame
  ``odom`` with child ``base_link``; read it in ``map`` through ``map -> odom``;
* declares its parameters from :class:`SimulatorParameters` (the session's
  :class:`~density_planner_ros.core.executive.simulator.SimulatorSettings` and
  :class:`SimulatorNodeSettings` for what only the node uses), and publishes
  ``/diagnostics`` every ``diagnostics_period``: mode, hold, plan, pending plan, plans
  accepted (successes) and refused by reason.

Nothing malformed stops the node: a plan message that cannot be read is refused with its
one-line reason (``plan_rejected``), a report that cannot be read certifies nothing.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, replace

from rclpy.clock import Clock, ClockType
from rosgraph_msgs.msg import Clock as ClockMsg
from tf2_msgs.msg import TFMessage

import numpy as np
from rclpy.node import Node

from density_planner_msgs.msg import ReferenceTrajectory, RiskReport
from density_planner_ros.core.model.config import ConfigError, load_system_config
from density_planner_ros.core.executive.events import SimEventData
from density_planner_ros.core.model.settings import (RobotSettings, diagnostics_setting,
                                                     nested, setting, validate_settings)
from density_planner_ros.core.executive.simulator import (PlanInput, SimSession, SimulatorSettings,
                                                          StateOut, StepClock)
from density_planner_ros.core.world.demo_worlds import default_world_path, load_world
from density_planner_ros.nodes import conversions as cv
from density_planner_ros.graph import interfaces as ifc
from density_planner_ros.nodes.common import (Health, declare_settings, follow_settings,
                                              log_at, publisher, run_node, subscription)


@dataclass(frozen=True)
class SimulatorNodeSettings:
    """The simulator's parameters that only the node uses (the session's are
    :class:`SimulatorSettings`)."""

    world: str = setting("", "World file (path or shipped name such as car_default); "
                         "empty: config/worlds/<system>_default.yaml", read_only=True)
    rate: float = setting(1.0, "Simulated seconds per wall-clock second (1 = real time)",
                          range=(0.05, 100.0))
    child_frame_id: str = setting("base_link", "child_frame_id of the Odometry messages "
                                  "and the robot's TF frame")
    odom_frame_id: str = setting("odom", "Frame of /odom and the parent of child_frame_id in "
                                 "TF (map -> odom is the identity on /tf_static)")


@dataclass(frozen=True)
class SimulatorParameters:
    """Every parameter of the simulator: the robot, the node's own, the session's."""

    robot: RobotSettings = nested(RobotSettings, "the robot")
    node: SimulatorNodeSettings = nested(SimulatorNodeSettings, "the node's own")
    session: SimulatorSettings = nested(SimulatorSettings, "the session's")
    diagnostics_period: float = diagnostics_setting()

    def __post_init__(self) -> None:
        validate_settings(self)


#: the node's parameters (config/nodes/simulator.yaml: tools/node_params.py)
PARAMETERS = SimulatorParameters


class Simulator(Node):
    def __init__(self) -> None:
        super().__init__("simulator")
        params = declare_settings(self, SimulatorParameters())
        self.system_name, self.node_settings = params.robot.name, params.node
        settings = params.session

        self.config = load_system_config(self.system_name)
        path = self.node_settings.world or default_world_path(self.system_name)
        self.system_name = self.config.system
        self.world = load_world(path, self.config)

        # simulated time [ns]: the wall clock at start-up + the session's simulated seconds
        self.sim_epoch_ns = time.time_ns()
        self.pub_clock = publisher(self, ifc.CLOCK)
        self.clock_published_ns = -1
        self._publish_clock()
        self.pub_tf = publisher(self, ifc.TF)
        self.pub_tf_static = publisher(self, ifc.TF_STATIC)
        self.pub_scenario = publisher(self, ifc.SCENARIO)
        self.pub_odom = publisher(self, ifc.ODOM)
        self.pub_estimate = publisher(self, ifc.STATE_ESTIMATE)
        self.pub_events = publisher(self, ifc.SIM_EVENTS)
        self.health = Health(self, "execution", params.diagnostics_period,
                             values=lambda: self.session.diagnostics(),
                             queue=lambda: 0 if self.session.pending is None else 1)
        self.session = SimSession(self.config, self.world, settings, self._now_ns, self._emit,
                                  log=self._log, on_refused=self.health.refused)
        follow_settings(self, lambda: replace(params, node=self.node_settings,
                                              session=self.session.settings), self._set_params)
        subscription(self, ifc.SAFE_TRAJECTORY, self._on_plan)
        subscription(self, ifc.SAFE_RISK_REPORT, self._on_report)

        stamp = cv.ns_to_stamp(self._now_ns())
        self.pub_tf_static.publish(TFMessage(transforms=[cv.transform_msg(
            settings.frame_id, self.node_settings.odom_frame_id, stamp)]))
        self.pub_scenario.publish(cv.world_to_msg(self.world, stamp, settings.frame_id))
        self.session.start()
        self.step_clock = StepClock(self.config.dt, time.monotonic())
        # simulated time advances on the wall clock, never on the ROS clock it drives
        self.create_timer(self.config.dt / max(self.node_settings.rate, 1.0), self._tick,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        s = self.session
        self.get_logger().info(
            f"{self.system_name} world {path}: start {self.world.start.tolist()}, goal "
            f"{self.world.goal.tolist()} (tol {self.world.goal_tolerance}), "
            f"{len(self.world.obstacles)} obstacles; true initial error "
            f"{s.initial_error.round(4).tolist()}, disturbance "
            f"{s.disturbance.round(4).tolist()}")

    # ------------------------------------------------------------------ parameters
    def _set_params(self, new: SimulatorParameters) -> None:
        self.node_settings, self.session.settings = new.node, new.session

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
        self.session.advance(self.step_clock.owed(time.monotonic(), self.node_settings.rate))
        self._publish_clock()

    # ------------------------------------------------------------------ outputs
    def _now_ns(self) -> int:
        """Simulated time [ns] (the session's clock and every stamp of this node)."""
        session = getattr(self, "session", None)           # None while it is being built
        sim_s = 0.0 if session is None else session.sim_time
        return self.sim_epoch_ns + int(round(sim_s * 1e9))

    def _publish_clock(self) -> None:
        """/clock at the current simulated time, once per value: after every tick and
        before anything stamped later (so no stamp is ever ahead of /clock)."""
        now = self._now_ns()
        if now > self.clock_published_ns:
            self.clock_published_ns = now
            self.pub_clock.publish(ClockMsg(clock=cv.ns_to_stamp(now)))

    def _emit(self, out: object) -> None:
        self._publish_clock()
        stamp = cv.ns_to_stamp(self._now_ns())
        frame, child = self.session.settings.frame_id, self.node_settings.child_frame_id
        odom = self.node_settings.odom_frame_id
        if isinstance(out, StateOut):
            self.pub_odom.publish(cv.state_to_odometry(
                self.config, out.true_state, None, out.velocity, stamp, odom, child))
            self.pub_estimate.publish(cv.state_to_odometry(
                self.config, out.estimate.state, out.estimate.uncertainty, out.velocity,
                stamp, frame, child))
            self.pub_tf.publish(TFMessage(transforms=[cv.transform_msg(
                odom, child, stamp, self.config, out.estimate.state)]))
        elif isinstance(out, SimEventData):
            if out.kind in ("executing", "continued"):
                self.health.success()
            self.pub_events.publish(cv.sim_event_to_msg(self.config, out, stamp, frame, child))

    def _log(self, level: str, text: str) -> None:
        log_at(self, level, text)


def main(args=None) -> int:
    return run_node(Simulator, args)


if __name__ == "__main__":
    raise SystemExit(main())
