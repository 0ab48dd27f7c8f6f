"""risk_estimator: collision risk of reference trajectories from the learned density.

A managed (lifecycle) node, as Nav2's servers are; the bringup's lifecycle_manager
(nodes/lifecycle_manager.py) drives it:

* **configure** checks the configuration, loads the flow model (the shipped checkpoint by
  default) and warms it up, then subscribes its inputs. A bad checkpoint, flow or
  estimator setting fails the transition with one logged line: the node stays
  unconfigured and keeps running (configure may be tried again).
* **activate** starts serving: ``/estimate_risk`` is advertised (its appearance means the
  node is ready) and every reference gets a ``/risk_report`` (the latest one that arrived
  while inactive is judged at once).
* **deactivate** stops: no reports are published, and a request is answered at once
  ``valid: false, safe: false`` with the reason "not active" -- never a false safe.
* **cleanup** / **shutdown** release the model, the inputs and the interfaces.

* ``/estimate_risk`` (EstimateRisk): the risk of the request's trajectory, from the
  request's initial state and covariance (or the default uncertainty) and the request's
  obstacles (or those of the latest ``/scenario``).
* ``/reference_trajectory`` -> ``/risk_report`` (RiskReport) and ``/risk_markers``
  (MarkerArray: obstacles, the reference coloured by segment safety, the reachable set
  coloured by density) against the latest ``/scenario`` and the latest ``/state_estimate``:
  the reference must start within ``start_tolerance`` / ``start_heading_tolerance`` of the
  estimate (the same rule as a request's ``initial_state``), and the offset is the mean of
  the initial error, the estimate's covariance its spread.

* ``/diagnostics`` (diagnostic_msgs/DiagnosticArray, every ``diagnostics_period``, see
  :class:`~density_planner_ros.nodes.common.Health`): model status, processing latency, how
  many references were processed and how many were skipped (keep-last 1: under load only
  the newest reference is checked; the gaps in the publisher's sequence numbers are
  counted), the age of the plan last reported on, the service's queue, refusals by reason,
  RSS.

What every check refuses (valid = false, safe = false, a one-line reason; the node keeps
running): malformed input (a message that cannot be read; the rest is checked by
:class:`~density_planner_ros.core.executive.risk_estimator.RiskChecker`, no ROS there, its
module doc lists the rules in order); states that are not the Euler rollout of the
controls; a check that needs the node's world while the latest /scenario was unusable
(NaN, too many obstacles, another system or frame: the previous obstacles are dropped, not
kept); inputs whose frame_id is not ``frame_id`` (empty = ``frame_id``); a plan that
starts off its estimate; more than ``max_pairs`` segments x obstacles; stale or future
stamps (``max_age``, ``future_tolerance``). ``/estimate_risk``
keeps ``service_queue_depth`` requests: the node takes every waiting request off the DDS
queue between two checks and answers them in turn (roughly in arrival order), answering a
request at once as busy when that many already wait.

All model work runs on the executor's single thread (the main thread that also loaded and
warmed the model).
"""
from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass

from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from density_planner_msgs.msg import ReferenceTrajectory, RiskReport, Scenario
from density_planner_msgs.srv import EstimateRisk
from density_planner_ros.core.executive.risk_estimator import (RiskChecker,
                                                               RiskEstimatorSettings,
                                                               StartInput, TrajectoryInput,
                                                               WorldInput)
from density_planner_ros.core.model.config import ConfigError, load_system_config
from density_planner_ros.core.model.settings import (RobotSettings, diagnostics_setting,
                                                     nested, setting, validate_settings)
from density_planner_ros.core.risk import RiskResult
from density_planner_ros.core.risk.risk_model import RiskModelSettings, make_risk_model
from density_planner_ros.graph import interfaces as ifc
from density_planner_ros.nodes import conversions as cv
from density_planner_ros.nodes import views
from density_planner_ros.nodes.common import (Health, ManagedNode, MemoryRelease,
                                              declare_settings, follow_settings, publisher,
                                              run_node, subscription, when_clock_starts)
from density_planner_ros.nodes.views import MarkerSettings
from nav_msgs.msg import Odometry


@dataclass(frozen=True)
class RiskEstimatorParameters:
    """Every parameter of the risk estimator: the robot, the flow model and estimator, the
    checks' rules (the executive's), what is published, the service's queue."""

    robot: RobotSettings = nested(RobotSettings, "the robot")
    model: RiskModelSettings = nested(RiskModelSettings, "flow model and estimator")
    report_on_topic: bool = setting(True, "Check every /reference_trajectory and publish "
                                    "/risk_report")
    markers: MarkerSettings = nested(MarkerSettings, "the reachable set in /risk_markers")
    markers_on_service: bool = setting(False, "Also publish /risk_markers for /estimate_risk "
                                       "requests")
    check: RiskEstimatorSettings = nested(RiskEstimatorSettings, "what a check accepts")
    service_queue_depth: int = setting(200, "/estimate_risk requests that may wait (DDS "
                                       "history depth of the service and the node's own "
                                       "backlog); beyond it a request is answered at once as "
                                       "busy", range=(1, 10000), read_only=True)
    diagnostics_period: float = diagnostics_setting()

    def __post_init__(self) -> None:
        validate_settings(self)


#: the node's parameters (config/nodes/risk_estimator.yaml: tools/node_params.py)
PARAMETERS = RiskEstimatorParameters


class RiskEstimatorNode(ManagedNode):
    def __init__(self) -> None:
        super().__init__("risk_estimator")
        self.params = declare_settings(self, RiskEstimatorParameters())
        self.robot = self.system_name = self.params.robot.name
        follow_settings(self, lambda: self.params, self._set_params)

        self._judging_at_clock_start = False
        self.config = self.flow = None
        self.checker: RiskChecker | None = None
        self.service = None
        self._backlog: deque = deque()
        self._reset_inputs()
        self.stats = _Stats()
        self.memory = MemoryRelease()
        self.health = Health(self, "risk check", self.params.diagnostics_period,
                             values=self._diagnostic_values, queue=lambda: len(self._backlog),
                             warn=self._slow)
        self.get_logger().info("unconfigured: waiting for configure (lifecycle_manager)")

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Check the configuration, load and warm the model, subscribe the inputs; on any
        failure log one line and stay unconfigured."""
        t0 = time.perf_counter()
        try:
            self.config = load_system_config(self.robot)
            self.system_name = self.config.system
            self.flow, estimator = make_risk_model(self.params.model, self.config)
            self.checker = RiskChecker(self.config, self.params.check, self.params.model,
                                       self.flow, estimator, self._now_ns,
                                       on_refused=self.health.refused)
            self.checker.warm_up()
        except Exception as exc:  # a bad checkpoint, flow or setting: stay unconfigured
            return self.configure_failed(exc)
        m = self.params.model
        self.get_logger().info(f"{m.estimator_name} estimator on the {m.flow} flow "
                               f"({m.samples} samples) warm in "
                               f"{time.perf_counter() - t0:.2f} s")
        self.pub_report = publisher(self, ifc.RISK_REPORT)
        self.pub_markers = publisher(self, ifc.RISK_MARKERS)
        self.entities += [self.pub_report, self.pub_markers,
                          subscription(self, ifc.SCENARIO, self._on_scenario),
                          subscription(self, ifc.STATE_ESTIMATE, self._on_estimate),
                          subscription(self, ifc.REFERENCE_TRAJECTORY,
                                       self._on_reference_message)]
        self.lifecycle_state = "inactive"
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Serve: advertise /estimate_risk (once: it stays while inactive, to refuse) and
        judge the latest reference that arrived while inactive. With ``use_sim_time`` and
        no /clock processed yet the service is advertised when the clock starts: until
        then every stamped request would look "from the future" and be refused, and a
        caller waits for the service rather than taking refusals for unsafe plans."""
        self.active = True
        self.lifecycle_state = "active"
        if self.service is None:
            when_clock_starts(self, self._advertise)
        else:
            self._advertised()
        if self.reference is not None:
            self._on_reference(self.reference, self.reference_received_ns)
        return TransitionCallbackReturn.SUCCESS

    def _advertise(self) -> None:
        """Create /estimate_risk: a deep queue, drained into the node's own backlog between
        checks."""
        if self.service is not None or self.config is None:   # cleaned up meanwhile
            return
        self._backlog_gc = self.create_guard_condition(self._serve_backlog)
        qos = QoSProfile(depth=self.params.service_queue_depth, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        self.service = self.create_service(EstimateRisk, ifc.ESTIMATE_RISK.name,
                                           self._on_service, qos_profile=qos)
        self.entities += [self._backlog_gc, self.service]
        self._advertised()

    def _advertised(self) -> None:
        self.get_logger().info(f"active: {self.resolve_service_name(ifc.ESTIMATE_RISK.name)}")

    def released(self) -> None:
        """Drop the model and the inputs (ManagedNode: the interfaces are gone)."""
        self.service = None
        self._backlog.clear()
        self.config = self.flow = self.checker = None
        self._reset_inputs()

    def _reset_inputs(self) -> None:
        self.estimate: Odometry | None = None
        self.estimate_received_ns: int | None = None
        self.reference: ReferenceTrajectory | None = None
        self.reference_received_ns: int | None = None

    def _set_params(self, new: RiskEstimatorParameters) -> None:
        """A run-time parameter change: the checks' rules and the threshold apply from the
        next check on."""
        self.params = new
        if self.checker is not None:
            self.checker.settings, self.checker.model = new.check, new.model

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    # ------------------------------------------------------------------ core
    def _plan_input(self, msg: ReferenceTrajectory, received_ns: int | None = None
                    ) -> TrajectoryInput:
        """A reference as the checker's input (``problem``: why it cannot be read)."""
        stamp = cv.stamp_to_ns(msg.header.stamp)
        try:
            states, controls, L = cv.trajectory_from_msg(msg, self.config)
        except ConfigError as exc:
            return TrajectoryInput(None, None, 0, msg.header.frame_id, stamp, received_ns,
                                   problem=str(exc))
        return TrajectoryInput(states, controls, L, msg.header.frame_id, stamp, received_ns)

    def _report(self, result: RiskResult, plan_id: int) -> RiskReport:
        return cv.risk_result_to_msg(result, plan_id, self.get_clock().now().to_msg(),
                                     self.params.check.frame_id)

    # ------------------------------------------------------------------ callbacks
    def _on_scenario(self, msg: Scenario) -> None:
        """A usable world replaces the obstacles; an unusable one drops them
        (:meth:`RiskChecker.set_world`); either way the latest reference is judged again."""
        try:
            world = WorldInput(msg.system, msg.header.frame_id,
                               cv.obstacles_from_msg(msg.obstacles, self.config.position_dim))
        except ConfigError as exc:
            world = WorldInput(msg.system, msg.header.frame_id, problem=str(exc))
        why = self.checker.set_world(world)
        if why:
            self.get_logger().error(f"unusable scenario, every check on the node's world is "
                                    f"refused until a usable one arrives: {why}")
        if self.reference is not None:      # the world changed: judge the reference again
            self._on_reference(self.reference, self.reference_received_ns)

    def _on_estimate(self, msg: Odometry) -> None:
        self.estimate = msg
        self.estimate_received_ns = self.get_clock().now().nanoseconds

    def _judge_latest(self) -> None:
        self._judging_at_clock_start = False
        if self.reference is not None:
            self._on_reference(self.reference)

    def _on_reference(self, msg: ReferenceTrajectory, received_ns: int | None = None) -> None:
        """Judge a reference (``received_ns``: when it arrived; None: now)."""
        self.reference = msg
        self.reference_received_ns = (self.get_clock().now().nanoseconds if received_ns is None
                                      else received_ns)
        if not self.params.report_on_topic or not self.active:
            return
        if self.get_clock().now().nanoseconds == 0:
            # use_sim_time and no /clock processed yet (e.g. right after the model load):
            # judge the latest reference when the clock starts, never with a zero "now"
            if not self._judging_at_clock_start:
                self._judging_at_clock_start = True
                when_clock_starts(self, self._judge_latest)
            return
        start = None
        if self.estimate is not None:
            try:
                start = StartInput(cv.state_from_odometry(self.estimate, self.config),
                                   cv.uncertainty_from_odometry(self.estimate, self.config),
                                   "state estimate", "state estimate",
                                   self.estimate.header.frame_id,
                                   cv.stamp_to_ns(self.estimate.header.stamp),
                                   self.estimate_received_ns)
            except ConfigError as exc:
                report = self._report(self.checker.refuse("input", f"state estimate: {exc}"),
                                      msg.plan_id)
                self.pub_report.publish(report)
                self._log(report, "topic")
                return
        result = self.checker.check(self._plan_input(msg, self.reference_received_ns), start)
        report = self._report(result, msg.plan_id)
        self.pub_report.publish(report)
        self._log(report, "topic")
        self._markers(msg, result)

    def _on_reference_message(self, msg: ReferenceTrajectory, info: dict) -> None:
        """Topic entry: count the references DDS dropped (keep-last 1), then check this one."""
        self.stats.received(info.get("publication_sequence_number"))
        t0 = time.perf_counter()
        self._on_reference(msg)
        self.stats.processed(time.perf_counter() - t0, self._age(msg.header.stamp))
        self.memory.after_work()

    def _age(self, stamp) -> float | None:
        """Seconds since a header stamp (None for an unset stamp)."""
        ns = cv.stamp_to_ns(stamp)
        return None if ns == 0 else (self.get_clock().now().nanoseconds - ns) * 1e-9

    def _slow(self) -> str | None:
        lat = sorted(self.stats.latencies)
        median = lat[len(lat) // 2] if lat else None
        return f"slow: median check {median:.2f} s" if median is not None and median > 1.0 \
            else None

    def _diagnostic_values(self) -> dict:
        st = self.stats
        lat = sorted(st.latencies)
        median = lat[len(lat) // 2] if lat else None
        m, checker = self.params.model, self.checker
        model = getattr(getattr(self.flow, "model", None), "sha256", "") or m.flow
        problem = checker.world_problem if checker is not None else None
        return {"lifecycle_state": self.lifecycle_state, "system": self.system_name,
                "flow": m.flow,
                "estimator": m.estimator_name, "samples": m.samples,
                "model": model, "references_received": st.n_received,
                "references_processed": st.n_processed, "references_skipped": st.n_skipped,
                "service_requests": st.n_service, "invalid_reports": st.n_invalid,
                "service_queue_depth": self.params.service_queue_depth,
                "service_backlog": len(self._backlog), "service_backlog_max": st.backlog_max,
                "max_pairs": self.params.check.max_pairs,
                "world": ("unusable" if problem else
                          "none" if checker is None or checker.world is None else "ok"),
                "world_problem": problem or "",
                "latency_last_s": st.last_latency, "latency_median_s": median,
                "latency_max_s": lat[-1] if lat else None,
                "plan_age_last_s": st.last_age, "plan_age_max_s": st.max_age}

    # ------------------------------------------------------------------ /estimate_risk
    def _on_service(self, request: EstimateRisk.Request, response: EstimateRisk.Response
                    ) -> EstimateRisk.Response:
        """The service callback: take the waiting requests into the backlog, answer this
        one, and let the backlog be served one request per executor turn."""
        self._drain()
        response = self._on_request(request, response)
        if self._backlog:
            self._backlog_gc.trigger()
        return response

    def _drain(self) -> None:
        """Move every request waiting in the DDS queue to the backlog (at most
        ``service_queue_depth``; beyond it a request is answered at once as busy)."""
        while True:
            try:
                with self.service.handle:
                    taken = self.service.handle.service_take_request(EstimateRisk.Request)
            except Exception:  # the service is being destroyed (shutdown)
                return
            request, header = taken if taken is not None else (None, None)
            if header is None or request is None:
                break
            depth = self.params.service_queue_depth
            if len(self._backlog) >= depth:
                reason = (f"busy: {len(self._backlog)} requests are waiting "
                          f"(service_queue_depth {depth}); try again")
                response = EstimateRisk.Response()
                response.report = self._report(self.checker.refuse("busy", reason),
                                               request.trajectory.plan_id)
                self._log(response.report, "service")
                self._send(response, header)
                continue
            self._backlog.append((request, header))
        self.stats.backlog_max = max(self.stats.backlog_max, len(self._backlog))

    def _serve_backlog(self) -> None:
        self._drain()
        if not self._backlog:
            return
        request, header = self._backlog.popleft()
        self._send(self._on_request(request, EstimateRisk.Response()), header)
        if self._backlog:
            self._backlog_gc.trigger()

    def _send(self, response: EstimateRisk.Response, header) -> None:
        try:
            self.service.send_response(response, header)
        except Exception as exc:  # the client is gone or the context is shutting down
            self.get_logger().warning(f"/estimate_risk answer not sent: {exc}")

    def _on_request(self, request: EstimateRisk.Request, response: EstimateRisk.Response
                    ) -> EstimateRisk.Response:
        """One request: its obstacles or the node's world, its initial state or the
        default uncertainty (``initial_state`` must be fresh, in ``frame_id``, at the
        plan's start within the tolerances). Refused while the node is not active."""
        if not self.active:
            response.report = self._report(self.checker.refuse("inactive",
                                                               self.not_active_reason()),
                                           request.trajectory.plan_id)
            self._log(response.report, "service")
            return response
        start, obstacles = None, None       # the initial state's default, the node's world
        try:
            if request.use_obstacles:
                obstacles = cv.obstacles_from_msg(request.obstacles, self.config.position_dim)
            if request.use_initial_state:
                init = request.initial_state
                start = StartInput(cv.state_from_odometry(init, self.config),
                                   cv.uncertainty_from_odometry(init, self.config),
                                   "initial state", "request's initial state",
                                   init.header.frame_id, cv.stamp_to_ns(init.header.stamp))
        except ConfigError as exc:
            response.report = self._report(self.checker.refuse(
                "input", f"invalid request: {exc}"), request.trajectory.plan_id)
            self._log(response.report, "service")
            return response
        result = self.checker.check(self._plan_input(request.trajectory), start, obstacles)
        response.report = self._report(result, request.trajectory.plan_id)
        self._log(response.report, "service")
        if self.params.markers_on_service:
            self._markers(request.trajectory, result)
        self.memory.after_work()
        return response

    def _log(self, report: RiskReport, via: str) -> None:
        if via == "service":
            self.stats.n_service += 1
        if not report.valid:
            self.stats.n_invalid += 1
        if report.valid:
            self.health.success()
            self.get_logger().info(
                f"[{via}] plan {report.plan_id}: risk {report.total_risk:.3g} "
                f"{'SAFE' if report.safe else 'UNSAFE'} ({len(report.segments)} segments, "
                f"{report.compute_time:.2f} s)")
        else:
            self.get_logger().warning(f"[{via}] plan {report.plan_id}: invalid: {report.reason}")

    # ------------------------------------------------------------------ markers
    def _markers(self, msg: ReferenceTrajectory, result: RiskResult) -> None:
        """risk_markers (latched) for the plan just checked, serialized by nodes/views.py
        (its module doc: what is drawn, and why straight to CDR)."""
        hover = self.config.state_dim == 4
        markers = [views.clear_marker(), *views.obstacle_markers(self.checker.world or (),
                                                                 hover)]
        try:
            states, _, L = cv.trajectory_from_msg(msg, self.config)
        except ConfigError:
            states = None
        if states is not None:
            p = self.config.position_dim
            markers += views.reference_markers(views.positions_3d(states[:, :p]), L,
                                               {s.index: s.safe for s in result.segments})
            scenario, mk = self.checker.last_scenario, self.params.markers
            if mk.marker_samples > 0 and scenario is not None and result.valid:
                try:
                    markers.append(views.reachable_set(scenario, self.flow, mk.marker_samples,
                                                       mk.marker_stride,
                                                       self.params.model.seed))
                except Exception as exc:  # markers are best effort
                    self.get_logger().debug(f"no reachable-set markers: {exc}")
        self.pub_markers.publish(views.marker_array_cdr(
            markers, self.params.check.frame_id, self.get_clock().now().nanoseconds))


class _Stats:
    """Counters behind /diagnostics."""

    def __init__(self) -> None:
        self.n_received = self.n_processed = self.n_skipped = 0
        self.n_service = self.n_invalid = 0
        self.backlog_max = 0
        self.last_seq: int | None = None
        self.latencies: deque[float] = deque(maxlen=200)
        self.last_latency: float | None = None
        self.last_age: float | None = None
        self.max_age: float | None = None

    def received(self, seq: int | None) -> None:
        self.n_received += 1
        if seq is not None and self.last_seq is not None and seq > self.last_seq:
            self.n_skipped += seq - self.last_seq - 1    # a new publisher restarts at 1
        self.last_seq = seq

    def processed(self, latency: float, age: float | None) -> None:
        self.n_processed += 1
        self.last_latency = latency
        self.latencies.append(latency)
        if age is not None:
            self.last_age = age
            self.max_age = age if self.max_age is None else max(self.max_age, age)


def main(args=None) -> int:
    return run_node(RiskEstimatorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
