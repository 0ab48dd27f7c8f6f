"""path_monitor: the collision risk of any nav_msgs/Path on any nav_msgs/OccupancyGrid.

The probabilistic counterpart of Nav2's collision monitor, to run beside a Nav2 stack
(docs/nav2_monitor.md): instead of "is the footprint in a zone", how likely the robot is to
touch an occupied cell while it follows the path, given the localisation covariance. The
checks are :class:`~density_planner_ros.core.executive.path_monitor.PathMonitor`'s (no ROS there);
this node maps topics and parameters onto it.

* ``path_topic`` (nav_msgs/Path, Nav2's ``plan``) -> ``path_risk`` (RiskReport, per segment
  with error bars; ``plan_id`` numbers the checks), ``path_risk/reference`` (the
  ReferenceTrajectory the path was checked as) and ``path_risk/markers`` (latched);
* ``check_path`` (CheckPath): the same check for one path, for a behaviour tree or a
  controller;
* ``costmap_topic`` (nav_msgs/OccupancyGrid, transient local as Nav2 and map_server publish
  it): the grid; the path and the pose go into its frame through ``/tf`` and
  ``/tf_static`` (the latest transforms);
* ``pose_topic`` (``pose_type``: geometry_msgs/PoseWithCovarianceStamped as AMCL publishes,
  or nav_msgs/Odometry): the localisation estimate; its covariance is the initial
  uncertainty, its offset from the path's first pose the mean error. Empty: the config's
  default uncertainty around the path's first pose.
* ``/diagnostics``: checks, refusals by reason, the grid in force.

A check that cannot be made is reported ``valid: false, safe: false`` with one line
(core/executive/path_monitor.py lists the cases); the node keeps running.

A managed (lifecycle) node, as Nav2's servers and the risk_estimator are; a
lifecycle_manager (``node_names: [path_monitor]``; launch/path_monitor.launch.py starts
both) drives it:

* **configure** loads the robot, the flow model and, with ``map``, the map file (then
  published on ``map``, latched, as map_server would, and ``costmap_topic`` is not read),
  and subscribes the inputs. A bad robot, checkpoint, setting or map fails the transition
  with one logged line: the node stays unconfigured and keeps running.
* **activate** starts serving: ``check_path`` is advertised (its appearance means the node
  is ready), every path gets a report (the latest one that arrived while inactive is
  checked at once).
* **deactivate**: no reports; ``check_path`` answers ``valid: false, safe: false`` "not
  active" -- never a false safe.
* **cleanup** / **shutdown** release the model, the grid, the inputs and the interfaces.
"""
from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn

from density_planner_msgs.msg import ReferenceTrajectory
from density_planner_msgs.srv import CheckPath
from density_planner_ros.core.model.config import ConfigError, load_system_config
from density_planner_ros.core.executive.odometry import odometry_uncertainty, quaternion_yaw
from density_planner_ros.core.executive.path_monitor import (GridInput, PathCheck, PathInput,
                                                   PathMonitor, PathMonitorSettings)
from density_planner_ros.core.model.settings import (RobotSettings, diagnostics_setting,
                                                     nested, setting, validate_settings)
from density_planner_ros.core.model.uncertainty import InitialUncertainty
from density_planner_ros.core.risk.risk_model import RiskModelSettings, make_risk_model
from density_planner_ros.nodes import conversions as cv
from density_planner_ros.graph import interfaces as ifc
from density_planner_ros.nodes import views
from density_planner_ros.nodes.common import (Health, ManagedNode, declare_settings,
                                              follow_settings, publisher, qos_of, run_node)
from density_planner_ros.nodes.views import MarkerSettings
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import OccupancyGrid, Odometry, Path
from tf2_msgs.msg import TFMessage

POSE_TYPES = {"pose_with_covariance": PoseWithCovarianceStamped, "odometry": Odometry}


@dataclass(frozen=True)
class PathMonitorParameters:
    """Every parameter of the path monitor: the robot, the flow model and estimator, the monitor's
    rules (the executive's), the Nav2 topics it reads, the markers."""

    robot: RobotSettings = nested(RobotSettings, "the robot")
    model: RiskModelSettings = nested(RiskModelSettings, "flow model and estimator")
    monitor: PathMonitorSettings = nested(PathMonitorSettings, "what a check accepts")
    map: str = setting("", "map_server map (YAML file or shipped name, config/maps/) to check "
                       "against, loaded at configure and published on map; empty: the grid "
                       "on costmap_topic", read_only=True)
    path_topic: str = setting(ifc.NAV2_PLAN.name, "nav_msgs/Path topic to check (Nav2's "
                              "planner_server: plan)", read_only=True)
    costmap_topic: str = setting(ifc.NAV2_COSTMAP.name, "nav_msgs/OccupancyGrid topic (a "
                                 "Nav2 costmap or a map_server map; transient local); not "
                                 "read when map is given", read_only=True)
    pose_topic: str = setting(ifc.NAV2_POSE.name, "Localisation estimate topic; empty: the "
                              "config's default uncertainty around each path's first pose",
                              read_only=True)
    pose_type: str = setting("pose_with_covariance", "Message type of pose_topic",
                             choices=tuple(POSE_TYPES), read_only=True)
    markers: MarkerSettings = nested(MarkerSettings, "the reachable set in path_risk/markers")
    diagnostics_period: float = diagnostics_setting()

    def __post_init__(self) -> None:
        validate_settings(self)


#: the node's parameters (config/nodes/path_monitor.yaml: tools/node_params.py)
PARAMETERS = PathMonitorParameters


class PathMonitorNode(ManagedNode):
    def __init__(self) -> None:
        super().__init__("path_monitor")
        self.params = declare_settings(self, PathMonitorParameters())
        self.system_name = self.params.robot.name
        follow_settings(self, lambda: self.params, self._set_params)
        self.config = self.flow = None
        self.monitor: PathMonitor | None = None
        self.service = None
        self.checks = 0
        self._reset_inputs()
        self.health = Health(self, "path check", self.params.diagnostics_period,
                             values=self._diagnostic_values)
        self.get_logger().info("unconfigured: waiting for configure (lifecycle_manager)")

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Load the robot, the model and the map file if given, subscribe the inputs; on any
        failure log one line and stay unconfigured."""
        p = self.params
        try:
            self.config = load_system_config(p.robot.name)
            self.system_name = self.config.system
            self.flow, estimator = make_risk_model(p.model, self.config)
            self.monitor = PathMonitor(self.config, p.monitor, estimator, self.flow,
                                       p.model.threshold)
            if p.map:
                self.monitor.load_map(p.map)
        except Exception as exc:  # a bad robot, checkpoint, setting or map: unconfigured
            return self.configure_failed(exc)
        self.pub_report = publisher(self, ifc.PATH_RISK)
        self.pub_reference = publisher(self, ifc.PATH_REFERENCE)
        self.pub_markers = publisher(self, ifc.PATH_RISK_MARKERS)
        self.entities += [self.pub_report, self.pub_reference, self.pub_markers,
                          self.create_subscription(TFMessage, ifc.TF.name, self._on_tf,
                                                   qos_of(ifc.TF)),
                          self.create_subscription(TFMessage, ifc.TF_STATIC.name, self._on_tf,
                                                   qos_of(ifc.TF_STATIC)),
                          self.create_subscription(Path, p.path_topic, self._on_path,
                                                   qos_of(ifc.NAV2_PLAN))]
        if p.map:
            pub_map = publisher(self, ifc.MAP)
            pub_map.publish(cv.occupancy_to_msg(self.monitor.grid,
                                                self.get_clock().now().to_msg()))
            self.entities.append(pub_map)
            source = f"the map {p.map}"
        else:
            self.entities.append(self.create_subscription(
                OccupancyGrid, p.costmap_topic, self._on_grid, qos_of(ifc.NAV2_COSTMAP)))
            source = p.costmap_topic
        if p.pose_topic:
            self.entities.append(self.create_subscription(
                POSE_TYPES[p.pose_type], p.pose_topic, self._on_pose, qos_of(ifc.NAV2_POSE)))
        self.get_logger().info(f"inactive: checking {p.path_topic} against {source} "
                               f"({p.model.estimator_name}, {p.model.samples} samples)")
        self.lifecycle_state = "inactive"
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Serve: advertise check_path (once: it stays while inactive, to refuse) and
        check the latest path that arrived while inactive."""
        self.active = True
        self.lifecycle_state = "active"
        if self.service is None:
            self.service = self.create_service(CheckPath, ifc.CHECK_PATH.name,
                                               self._on_service,
                                               qos_profile=qos_of(ifc.CHECK_PATH))
            self.entities.append(self.service)
        self.get_logger().info(f"active: {self.resolve_service_name(ifc.CHECK_PATH.name)}")
        if self.path is not None:
            self._on_path(self.path)
        return TransitionCallbackReturn.SUCCESS

    def released(self) -> None:
        """Drop the model, the grid and the inputs (ManagedNode: the interfaces are gone)."""
        self.service = None
        self.config = self.flow = self.monitor = None
        self._reset_inputs()

    def _reset_inputs(self) -> None:
        self.frames: dict[str, tuple[str, np.ndarray]] = {}
        self.pose: tuple[np.ndarray, InitialUncertainty, str] | None = None
        self.pose_problem = ""
        self.path: Path | None = None       # the latest path on path_topic

    def _set_params(self, new: PathMonitorParameters) -> None:
        """A run-time parameter change: the monitor's rules and the threshold apply from
        the next check on (occupied_threshold and unknown from the next grid on)."""
        self.params = new
        if self.monitor is not None:
            self.monitor.settings = new.monitor
            self.monitor.threshold = float(new.model.threshold)

    def _invalid(self, reason: str, kind: str = "input") -> PathCheck:
        m = self.params.model
        return PathCheck(cv.invalid_result(reason, m.threshold, m.estimator_name, m.samples,
                                           kind))

    # ------------------------------------------------------------------ inputs
    def _on_grid(self, msg: OccupancyGrid) -> None:
        info = msg.info
        try:
            yaw = quaternion_yaw(info.origin.orientation)
        except ConfigError as exc:
            problem = self.monitor.drop_grid(f"origin {exc}")
        else:
            problem = self.monitor.set_grid(GridInput(
                msg.header.frame_id, int(info.width), int(info.height), float(info.resolution),
                (float(info.origin.position.x), float(info.origin.position.y), yaw),
                np.asarray(msg.data, dtype=np.int16)))
        if problem:
            self.health.refused("scenario", problem)
            self.get_logger().warning(problem)
        else:
            g = self.monitor.grid
            self.get_logger().info(f"grid {g.occupied.shape[1]} x {g.occupied.shape[0]} at "
                                   f"{g.resolution:g} m in {g.frame_id!r}")

    def _on_tf(self, msg: TFMessage) -> None:
        for t in msg.transforms:
            try:
                yaw = quaternion_yaw(t.transform.rotation)
            except ConfigError:
                continue                 # a malformed transform is not taken
            v = t.transform.translation
            self.frames[str(t.child_frame_id)] = (str(t.header.frame_id),
                                                  np.array([v.x, v.y, v.z, yaw]))

    def _on_pose(self, msg: Any) -> None:
        try:
            p = msg.pose.pose
            pose = np.array([p.position.x, p.position.y, quaternion_yaw(p.orientation)])
            if not np.all(np.isfinite(pose)):
                raise ConfigError("the pose is not finite")
            twist = getattr(msg, "twist", SimpleNamespace(covariance=[0.0] * 36))
            unc = odometry_uncertainty(SimpleNamespace(pose=msg.pose, twist=twist),
                                       self.config)
        except ConfigError as exc:
            self.pose, self.pose_problem = None, f"the latest pose is unusable: {exc}"
            self.health.refused("input", self.pose_problem)
            return
        self.pose, self.pose_problem = (pose, unc, str(msg.header.frame_id)), ""

    # ------------------------------------------------------------------ checks
    def _check(self, msg: Path) -> tuple[int, PathCheck]:
        """One check; whatever goes wrong inside gives an invalid result, never a crash."""
        try:
            return self._check_unguarded(msg)
        except Exception as exc:  # the node keeps running whatever the input does
            return self.checks, self._invalid(f"internal error: {type(exc).__name__}: {exc}")

    def _check_unguarded(self, msg: Path) -> tuple[int, PathCheck]:
        self.checks += 1
        topic = self.params.pose_topic
        if topic and self.pose is None:
            return self.checks, self._invalid(
                self.pose_problem or f"no localisation estimate on {topic} yet")
        try:
            poses = np.array([[p.pose.position.x, p.pose.position.y,
                               quaternion_yaw(p.pose.orientation)] for p in msg.poses],
                             dtype=float).reshape(-1, 3)
        except ConfigError as exc:
            return self.checks, self._invalid(f"path pose: {exc}")
        stamps = np.array([p.header.stamp.sec + 1e-9 * p.header.stamp.nanosec
                           for p in msg.poses], dtype=float)
        est, unc, frame = self.pose if self.pose is not None else (None, None, None)
        check = self.monitor.check(PathInput(self.checks, msg.header.frame_id, poses, stamps),
                                   self.frames, est, unc, frame)
        return self.checks, check

    def _outputs(self, plan_id: int, check: PathCheck, via: str):
        frame = self.monitor.grid.frame_id if self.monitor.grid is not None else ""
        now = self.get_clock().now().to_msg()
        report = cv.risk_result_to_msg(check.result, plan_id, now, frame)
        ref = ReferenceTrajectory()
        if check.reference is not None:
            r = check.reference
            ref = cv.trajectory_to_msg(self.config, r.states, r.controls, r.steps_per_segment,
                                       plan_id, now, frame)
        r = check.result
        if r.valid:
            self.health.success()
            self.get_logger().info(f"[{via}] path {plan_id}: risk {r.total_risk:.3g} (upper "
                                   f"{r.total_risk_upper:.3g}) {'SAFE' if r.safe else 'UNSAFE'}"
                                   f" ({len(r.segments)} segments, {r.compute_time_s:.3f} s)")
        else:
            self.health.refused("inactive" if r.invalid_kind == "unavailable" else "input",
                                r.reason)
            self.get_logger().warning(f"[{via}] path {plan_id}: invalid: {r.reason}")
        return report, ref

    def _on_path(self, msg: Path) -> None:
        """A path on path_topic: checked and reported while active, kept for activation
        while inactive."""
        self.path = msg
        if not self.active:
            return
        plan_id, check = self._check(msg)
        report, ref = self._outputs(plan_id, check, "topic")
        if check.reference is not None:     # before the report: a reader of both has both
            self.pub_reference.publish(ref)
        self.pub_report.publish(report)
        self._markers(check)

    def _on_service(self, request: CheckPath.Request, response: CheckPath.Response
                    ) -> CheckPath.Response:
        """A check_path request (refused while the node is not active)."""
        if not self.active:
            self.checks += 1
            check = self._invalid(self.not_active_reason("the path"), "unavailable")
            response.report, response.reference = self._outputs(self.checks, check,
                                                                "service")
            return response
        plan_id, check = self._check(request.path)
        response.report, response.reference = self._outputs(plan_id, check, "service")
        return response

    def _markers(self, check: PathCheck) -> None:
        if check.reference is None or self.monitor.grid is None:
            return
        ref, r = check.reference, check.result
        markers = [views.clear_marker(), *views.reference_markers(
            views.positions_3d(ref.states[:, :2]), ref.steps_per_segment,
            {s.index: s.safe for s in r.segments})]
        mk = self.params.markers
        if mk.marker_samples > 0 and r.valid and check.scenario is not None:
            try:
                markers.append(views.reachable_set(check.scenario, self.flow,
                                                   mk.marker_samples, mk.marker_stride,
                                                   self.params.model.seed))
            except Exception as exc:  # markers are best effort
                self.get_logger().debug(f"no reachable-set markers: {exc}")
        self.pub_markers.publish(views.marker_array_cdr(
            markers, self.monitor.grid.frame_id, self.get_clock().now().nanoseconds))

    def _diagnostic_values(self) -> dict:
        g = self.monitor.grid if self.monitor is not None else None
        problem = self.monitor.grid_problem if self.monitor is not None else "not configured"
        return {"lifecycle_state": self.lifecycle_state, "checks": self.checks,
                "grid": (f"{g.occupied.shape[1]}x{g.occupied.shape[0]} at {g.resolution:g} m "
                         f"in {g.frame_id}") if g is not None else problem,
                "pose": "none" if self.pose is None else "ok",
                "threshold": self.params.model.threshold,
                "start_tolerance": self.params.monitor.start_tolerance,
                "transforms": len(self.frames)}


def main(args=None) -> int:
    return run_node(PathMonitorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
