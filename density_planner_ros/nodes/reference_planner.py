"""reference_planner: the Appendix C NLP (CasADi + ipopt) as a ROS service and topic.

Serves ``/plan_reference`` (density_planner_msgs/srv/PlanReference). With
``plan_on_scenario`` it also plans to the scenario's goal whenever a new ``/scenario``
arrives, and with ``replan_period`` > 0 periodically, and publishes the plan on
``/reference_trajectory`` (latched). It plans from the estimate of the simulator's current
hold (the ``holding`` event on ``/sim_events``) and says so in the plan's
``planned_from`` (that estimate's ``estimate_id``: the replanner uses such a reference as
Algorithm 1's first plan for that hold); while the robot moves, or without a simulator,
from the latest state estimate (or the scenario's start before any), ``planned_from`` 0.
A new scenario is planned for once the hold is known, at most ``hold_wait`` after it
arrived. While the robot still holds at the estimate the latest reference was planned from
(same world), a hold re-announcement re-publishes that reference restamped once it is
older than ``max_age``: the plan is as current as when it was made, and a node that came
up late (a risk_estimator started after the others) judges it again, fresh, instead of
reporting it stale for good. The plan is a nominal reference: collision
avoidance uses the obstacle radii plus ``inflate``, the risk of the uncertain robot is
judged by the risk estimator.

Goal region: a request's ``goal_tolerance`` > 0 is used as is; 0 means
``goal_tolerance_scale`` times the scenario's tolerance (so that the tracked robot, not only
the reference, ends inside the scenario's goal region).

Refused: a request for more than ``max_segments`` segments (one line, at once);
an unusable /scenario (another system or frame, a bad obstacle, too many) drops the world,
so nothing is planned on the topic until a usable one arrives; state estimates in another
frame than ``frame_id`` (empty = ``frame_id``) or stale / from the future (``max_age``,
``future_tolerance``) are not planned from. ``/diagnostics`` every ``diagnostics_period``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from rclpy.node import Node

from density_planner_msgs.msg import ReferenceTrajectory, Scenario, SimEvent
from density_planner_msgs.srv import PlanReference
from density_planner_ros.core.model.config import ConfigError, load_system_config
from density_planner_ros.core.model.settings import (RobotSettings, diagnostics_setting,
                                                     future_tolerance_setting, max_age_setting,
                                                     nested, setting, validate_settings)
from density_planner_ros.core.planning.nlp_planner import PlannerSettings, PlanResult, ReferencePlanner
from density_planner_ros.core.world.demo_worlds import World
from density_planner_ros.nodes import conversions as cv
from density_planner_ros.graph import interfaces as ifc
from density_planner_ros.nodes import views
from density_planner_ros.nodes.common import (Health, declare_settings, follow_settings,
                                              publisher, qos_of, run_node, subscription)
from nav_msgs.msg import Odometry


@dataclass(frozen=True)
class ReferencePlannerParameters:
    """Every parameter of the reference planner: the NLP's shape, goal region, margin and
    solver budget (core/planning/nlp_planner.py PlannerSettings per solve), when it plans
    on its own, the frame and freshness rule of its inputs."""

    robot: RobotSettings = nested(RobotSettings, "the robot")
    segments: int = setting(8, "Segments of a plan when a request asks for 0",
                            range=(1, 1000))
    max_segments: int = setting(100, "Longest plan a request may ask for [segments]; more "
                                "are refused at once", range=(1, 1000))
    steps_per_segment: int = setting(50, "Euler steps per segment (at most the network "
                                     "horizon)", range=(1, 50), read_only=True)
    goal_tolerance_scale: float = setting(0.5, "NLP goal radius = this x the scenario's "
                                          "goal_tolerance (requests with goal_tolerance 0)",
                                          range=(0.01, 1.0))
    goal_tolerance: float = setting(0.15, "NLP goal radius [m] before any scenario is known",
                                    range=(1e-3, 100.0))
    inflate: float = setting(0.1, "Safety margin added to every obstacle radius in the NLP "
                             "[m]; the density check decides whether the plan is safe (the "
                             "replanner's re-plans add its replan_inflate)", range=(0.0, 10.0))
    effort_weight: float = setting(1e-3, "Weight of sum ||u_j||^2 in the NLP objective",
                                   range=(0.0, 1e6), read_only=True)
    max_iter: int = setting(300, "ipopt iteration limit", range=(1, 100000), read_only=True)
    max_cpu_time: float = setting(10.0, "ipopt CPU time limit per solve [s]",
                                  range=(0.01, 3600.0), read_only=True)
    plan_on_scenario: bool = setting(True, "Plan and publish /reference_trajectory when a "
                                     "new /scenario arrives")
    replan_period: float = setting(0.0, "Plan from the latest estimate and publish this "
                                   "often [s]; 0 = off", range=(0.0, 3600.0), read_only=True)
    publish_service_plans: bool = setting(False, "Also publish every /plan_reference result "
                                          "on /reference_trajectory")
    hold_wait: float = setting(1.0, "With plan_on_scenario: wait at most this long after a "
                               "new /scenario for the simulator's hold (its estimate and "
                               "estimate_id) before planning from the latest state estimate "
                               "[s]", range=(0.0, 60.0))
    frame_id: str = setting("map", "Frame of the published plans; the scenario, the "
                            "estimates and the events must be in it (an empty frame_id "
                            "counts as this one)")
    max_age: float = max_age_setting()
    future_tolerance: float = future_tolerance_setting()
    diagnostics_period: float = diagnostics_setting()

    def __post_init__(self) -> None:
        validate_settings(self)


#: the node's parameters (config/nodes/reference_planner.yaml: tools/node_params.py)
PARAMETERS = ReferencePlannerParameters


class ReferencePlannerNode(Node):
    def __init__(self) -> None:
        super().__init__("reference_planner")
        self.params = declare_settings(self, ReferencePlannerParameters())
        self.system_name = self.params.robot.name
        follow_settings(self, lambda: self.params, self._set_params)

        self.config = load_system_config(self.system_name)
        self.system_name = self.config.system
        self._planners: dict[float, ReferencePlanner] = {}
        self.world: World | None = None
        self.world_problem: str | None = None    # why the latest /scenario is unusable
        self.estimate: np.ndarray | None = None
        self.estimate_received_ns = 0
        self.hold: tuple[int, np.ndarray] | None = None   # (estimate_id, state) while holding
        self.want_plan_since: float | None = None          # a new scenario waits for its hold
        self.plan_id = 0
        #: the latest reference on the topic and the world it was planned in
        self.latest: tuple[ReferenceTrajectory, World | None] | None = None
        self.health = Health(self, "planning", self.params.diagnostics_period,
                             values=self._diagnostic_values)
        self.pub = publisher(self, ifc.REFERENCE_TRAJECTORY)
        self.pub_path = publisher(self, ifc.REFERENCE_PATH)
        subscription(self, ifc.SCENARIO, self._on_scenario)
        subscription(self, ifc.STATE_ESTIMATE, self._on_estimate)
        subscription(self, ifc.SIM_EVENTS, self._on_event)
        self.create_service(PlanReference, ifc.PLAN_REFERENCE.name, self._on_request,
                            qos_profile=qos_of(ifc.PLAN_REFERENCE))
        self.create_timer(0.1, self._plan_pending)
        if self.params.replan_period > 0:
            self.create_timer(self.params.replan_period, self._plan_and_publish)
        self.get_logger().info(f"{self.system_name} reference planner ready "
                               f"({self.params.segments} x {self.params.steps_per_segment} "
                               f"steps)")

    def _set_params(self, new: ReferencePlannerParameters) -> None:
        self.params = new

    # ------------------------------------------------------------------ core
    def _planner(self, tolerance: float) -> ReferencePlanner:
        key = round(float(tolerance), 9)
        if key not in self._planners:
            if len(self._planners) >= 4:
                self._planners.pop(next(iter(self._planners)))
            self._planners[key] = ReferencePlanner(self.config, PlannerSettings(
                segments=self.params.segments, steps_per_segment=self.params.steps_per_segment,
                goal_tolerance=key, effort_weight=self.params.effort_weight,
                max_iter=self.params.max_iter, max_cpu_time=self.params.max_cpu_time))
        return self._planners[key]

    def _tolerance(self, requested: float) -> float:
        if requested > 0:
            return float(requested)
        if self.world is not None:
            return self.params.goal_tolerance_scale * self.world.goal_tolerance
        return self.params.goal_tolerance

    def _plan(self, start, goal, obstacles, segments: int, tolerance: float) -> PlanResult:
        n = int(segments) or self.params.segments
        if n > self.params.max_segments:
            raise _TooLarge(f"{n} segments exceed max_segments {self.params.max_segments}")
        result = self._planner(self._tolerance(tolerance)).plan(
            start, goal, obstacles, segments=n, inflate=self.params.inflate)
        if result.success:
            self.health.success()
        return result

    def _message(self, result: PlanResult, planned_from: int = 0) -> ReferenceTrajectory:
        self.plan_id += 1
        return cv.trajectory_to_msg(self.config, result.states, result.controls,
                                    self.params.steps_per_segment, self._next_id(),
                                    self.get_clock().now().to_msg(), self.params.frame_id,
                                    planned_from=planned_from)

    def _now_s(self) -> float:
        """The node's clock [s]: simulated time with use_sim_time (hold_wait runs on it)."""
        return self.get_clock().now().nanoseconds * 1e-9

    def _next_id(self) -> int:
        # unique across planner restarts: wall-clock milliseconds plus a counter
        return int(time.time() * 1000) * 1000 + self.plan_id % 1000

    # ------------------------------------------------------------------ callbacks
    def _on_scenario(self, msg: Scenario) -> None:
        """A usable world replaces the current one; an unusable one drops it."""
        try:
            why = cv.frame_problem({"scenario": msg.header.frame_id}, self.params.frame_id)
            if why:
                raise ConfigError(why)
            self.world, self.world_problem = cv.world_from_msg(msg, self.config), None
        except ConfigError as exc:
            self.world, self.world_problem = None, " ".join(str(exc).split())
            self.health.refused("scenario", f"unusable /scenario: {exc}")
            self.get_logger().error(f"unusable scenario, nothing is planned on the topic until "
                                    f"a usable one arrives: {exc}")
            return
        if self.params.plan_on_scenario:
            self.want_plan_since = self._now_s()
            self._plan_pending()

    def _on_event(self, msg: SimEvent) -> None:
        """Follow the simulator's hold: its estimate is what a reference is planned from."""
        try:
            ev = cv.sim_event_from_msg(msg, self.config, self.params.frame_id)
        except ConfigError as exc:
            self.health.refused("event", f"/sim_events: {exc}")
            self.get_logger().warning(f"ignoring /sim_events message: {exc}",
                                      throttle_duration_sec=5)
            return
        if ev.kind == "holding":
            self.hold = (ev.estimate.id, np.asarray(ev.estimate.state, dtype=float))
            self._plan_pending()
            self._refresh(ev.estimate.id)
        elif ev.kind in ("executing", "segment_start", "goal_reached", "collision"):
            self.hold = None

    def _plan_pending(self) -> None:
        """Plan for a new scenario once the hold is known (or ``hold_wait`` passed)."""
        if self.want_plan_since is None or self.world is None:
            return
        now = self._now_s()
        if now <= 0.0:           # use_sim_time before the first /clock: no time has passed
            return
        if self.want_plan_since <= 0.0:     # the scenario came before the first /clock
            self.want_plan_since = now
        if self.hold is None and now - self.want_plan_since < self.params.hold_wait:
            return
        self.want_plan_since = None
        self._plan_and_publish()

    def _on_estimate(self, msg: Odometry) -> None:
        try:
            why = cv.frame_problem({"state estimate": msg.header.frame_id}, self.params.frame_id)
            if why:
                raise _Refused("frame", why)
            why = cv.stamp_problem("state estimate", msg.header.stamp,
                                   self.get_clock().now().nanoseconds, self.params.max_age,
                                   self.params.future_tolerance)
            if why:
                raise _Refused("stale", why)
            self.estimate = cv.state_from_odometry(msg, self.config)
            self.estimate_received_ns = self.get_clock().now().nanoseconds
        except ConfigError as exc:
            self.health.refused(getattr(exc, "kind", "input"), f"state estimate: {exc}")
            self.get_logger().warning(f"ignoring state estimate: {exc}", throttle_duration_sec=5)

    def _diagnostic_values(self) -> dict:
        return {"world": ("unusable" if self.world_problem else
                          "none" if self.world is None else "ok"),
                "world_problem": self.world_problem or "", "plans_published": self.plan_id,
                "max_segments": self.params.max_segments,
                "estimate_age_s": (None if self.estimate is None else
                                   (self.get_clock().now().nanoseconds
                                    - self.estimate_received_ns) * 1e-9)}

    def _plan_and_publish(self) -> None:
        if self.world is None:
            return
        start, planned_from = self.world.start, 0
        if self.hold is not None:
            planned_from, start = self.hold
        elif self.estimate is not None:
            age = (self.get_clock().now().nanoseconds - self.estimate_received_ns) * 1e-9
            if age > self.params.max_age:
                why = (f"the latest state estimate arrived {age:.3g} s ago (max_age "
                       f"{self.params.max_age:g} s): not planned from")
                self.health.refused("stale", why)
                self.get_logger().warning(why, throttle_duration_sec=5)
                return
            start = self.estimate
        try:
            result = self._plan(start, self.world.goal, self.world.obstacles, 0, 0.0)
        except Exception as exc:  # a bad world or a solver crash: no plan, the node goes on
            why = str(exc) if isinstance(exc, ConfigError) else f"{type(exc).__name__}: {exc}"
            self.health.refused(getattr(exc, "kind", "input"), f"cannot plan: {why}")
            self.get_logger().error(f"cannot plan: {why}")
            return
        if not result.success:
            self.get_logger().warning(f"no reference: {result.message}")
            return
        msg = self._message(result, planned_from)
        self._publish(msg)
        self.get_logger().info(f"published reference {msg.plan_id}: {result.controls.shape[0]} "
                               f"segments, {result.solve_time_s:.2f} s, {result.message}"
                               + (f", planned from estimate {planned_from}" if planned_from
                                  else ""))

    def _on_request(self, request: PlanReference.Request, response: PlanReference.Response
                    ) -> PlanReference.Response:
        try:
            obstacles = cv.obstacles_from_msg(request.obstacles, self.config.position_dim)
            result = self._plan(np.asarray(request.start, dtype=float),
                                np.asarray(request.goal, dtype=float), obstacles,
                                int(request.segments), float(request.goal_tolerance))
        except ConfigError as exc:
            response.success = False
            response.message = " ".join(f"invalid request: {exc}".split())
            self.health.refused("size" if isinstance(exc, _TooLarge) else "input",
                                response.message)
            return response
        except Exception as exc:  # a solver crash must not take the node down
            response.success = False
            response.message = " ".join(f"planner error: {type(exc).__name__}: {exc}".split())
            self.health.refused("input", response.message)
            self.get_logger().error(response.message)
            return response
        response.success = bool(result.success)
        response.message = f"{result.status}: {result.message} ({result.solve_time_s:.3f} s)"
        if not result.success:
            return response                 # the interface: no trajectory on failure
        response.trajectory = self._message(result)
        if self.params.publish_service_plans:
            self._publish(response.trajectory)
        return response

    def _refresh(self, estimate_id: int) -> None:
        """Re-publish the latest reference restamped if the robot still holds at the
        estimate it was planned from, in the same world, and it is older than ``max_age``
        (module doc)."""
        last = self.latest
        if (last is None or not estimate_id or int(last[0].planned_from) != int(estimate_id)
                or last[1] is not self.world):
            return
        now = self.get_clock().now()
        age = (now.nanoseconds - cv.stamp_to_ns(last[0].header.stamp)) * 1e-9
        if now.nanoseconds == 0 or age <= self.params.max_age:
            return
        last[0].header.stamp = now.to_msg()
        self._publish(last[0])
        self.get_logger().info(f"re-published reference {last[0].plan_id} restamped: the robot "
                               f"still holds at estimate {estimate_id}",
                               throttle_duration_sec=30)

    def _publish(self, msg: ReferenceTrajectory) -> None:
        """reference_trajectory and, beside it, its nav_msgs/Path (reference_path)."""
        self.latest = (msg, self.world)
        self.pub.publish(msg)
        self.pub_path.publish(views.trajectory_path_cdr(msg, self.config.state_dim,
                                                        self.config.position_dim))


class _Refused(ConfigError):
    def __init__(self, kind: str, reason: str) -> None:
        super().__init__(reason)
        self.kind = kind


class _TooLarge(ConfigError):
    """A request beyond ``max_segments``."""


def main(args=None) -> int:
    return run_node(ReferencePlannerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
