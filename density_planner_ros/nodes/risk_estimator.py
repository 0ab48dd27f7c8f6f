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
running): malformed input; states that are not the Euler rollout of the controls (every
coordinate, the heading modulo 2 pi); a check that needs the node's world while the latest
/scenario was unusable (NaN, too many obstacles, another system or frame: the previous
obstacles are dropped, not kept); inputs whose frame_id is not ``frame_id`` (empty =
``frame_id``); a plan that starts off its estimate; more than ``max_pairs`` segments x
obstacles; stale or future stamps (``max_age``, ``future_tolerance``). ``/estimate_risk``
keeps ``service_queue_depth`` requests: the node takes every waiting request off the DDS
queue between two checks and answers them in turn (roughly in arrival order), answering a
request at once as busy when that many already wait.

All model work runs on the executor's single thread (the main thread that also loaded and
warmed the model).
"""
from __future__ import annotations

import math
import time
from collections import deque

import numpy as np
from rclpy.guard_condition import GuardCondition
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.publisher import Publisher
from rclpy.service import Service
from rclpy.subscription import Subscription
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from density_planner_msgs.msg import ReferenceTrajectory, RiskReport, Scenario
from density_planner_msgs.srv import EstimateRisk
from density_planner_ros.core.executive.certificate import start_problem
from density_planner_ros.core.model.config import ConfigError, load_system_config
from density_planner_ros.core.world.geometry import Obstacle
from density_planner_ros.core.risk import EstimateInvalid, RiskResult
from density_planner_ros.core.risk.base import check_support
from density_planner_ros.core.world.scenario import (MAX_SEGMENT_OBSTACLES, RiskScenario,
                                               build_scenario)
from density_planner_ros.core.model.systems import TrackingSystem, wrap_angle
from density_planner_ros.core.model.uncertainty import InitialUncertainty
from density_planner_ros.nodes import conversions as cv
from density_planner_ros.graph import interfaces as ifc
from density_planner_ros.nodes import views
from density_planner_ros.nodes.risk_model import declare_risk_model, make_risk_model
from density_planner_ros.nodes.common import (Health, MemoryRelease, declare,
                                              declare_diagnostics_period,
                                              declare_freshness, declare_system,
                                              follow_parameters, publisher, run_node,
                                              subscription, when_clock_starts)
from nav_msgs.msg import Odometry


class RiskEstimatorNode(LifecycleNode):
    def __init__(self) -> None:
        super().__init__("risk_estimator")
        self.robot = self.system_name = declare_system(self)
        declare_risk_model(self)
        self.report_on_topic = declare(self, "report_on_topic", True, "Check every "
                                       "/reference_trajectory and publish /risk_report")
        # 150 samples every 5th step: as many points as 300 every 10th, at half the push
        # (benchmarks/marker_latency.py)
        self.marker_samples = declare(self, "marker_samples", 150, "Samples drawn in "
                                      "/risk_markers' reachable set; 0 = no reachable set",
                                      low=0, high=100000)
        self.marker_stride = declare(self, "marker_stride", 5, "Draw the reachable set every "
                                     "this many steps", low=1, high=1000)
        self.markers_on_service = declare(self, "markers_on_service", False, "Also publish "
                                          "/risk_markers for /estimate_risk requests")
        self.max_segments = declare(self, "max_segments", 200, "Longest trajectory accepted "
                                    "[segments]", low=1, high=1000)
        self.frame_id = declare(self, "frame_id", "map", "Frame of reports and markers; every "
                                "input (plan, scenario, state estimate, initial state) must "
                                "be in it (an empty frame_id counts as this one)")
        self.max_pairs = declare(self, "max_pairs", 2000, "Most segments x obstacles of one "
                                 "check (service and topic); more are refused at once with "
                                 "one line: it bounds the time one check holds the node",
                                 low=1, high=MAX_SEGMENT_OBSTACLES)
        self.start_tolerance = declare(self, "start_tolerance", 0.5, "A plan must start within "
                                       "this distance of the state it is judged from (the "
                                       "latest /state_estimate; a request's initial_state) [m]",
                                       low=0.0, high=1e4)
        self.start_heading_tolerance = declare(self, "start_heading_tolerance", 0.5, "... and "
                                               "within this heading of it [rad]", low=0.0,
                                               high=math.pi)
        self.service_queue_depth = declare(self, "service_queue_depth", 200, "/estimate_risk "
                                           "requests that may wait (DDS history depth of the "
                                           "service and the node's own backlog); beyond it a "
                                           "request is answered at once as busy", low=1,
                                           high=10000, read_only=True)
        declare_freshness(self)
        self.diagnostics_period = declare_diagnostics_period(self)
        follow_parameters(self)

        self.lifecycle_state = "unconfigured"
        self.active = False
        self._judging_at_clock_start = False
        self.config = self.system = self.flow = self.estimator = None
        self.service = None
        self._entities: list = []       # what on_configure / on_activate create
        self._backlog: deque = deque()
        self._reset_inputs()
        self.stats = _Stats()
        self.memory = MemoryRelease()
        self.health = Health(self, "risk check", self.diagnostics_period,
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
            self.system = TrackingSystem(self.config)
            self.flow, self.estimator = make_risk_model(self, self.config)
            self._warm_up()
        except Exception as exc:  # a bad checkpoint, flow or setting: stay unconfigured
            self._release()
            self.get_logger().error("configure failed, staying unconfigured: " + " ".join(
                f"{type(exc).__name__}: {exc}".split()))
            return TransitionCallbackReturn.FAILURE
        self.get_logger().info(f"{self.estimator_name} estimator on the {self.flow_kind} flow "
                               f"({self.samples} samples) warm in "
                               f"{time.perf_counter() - t0:.2f} s")
        self.pub_report = publisher(self, ifc.RISK_REPORT)
        self.pub_markers = publisher(self, ifc.RISK_MARKERS)
        self._entities += [self.pub_report, self.pub_markers,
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
        qos = QoSProfile(depth=self.service_queue_depth, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        self.service = self.create_service(EstimateRisk, ifc.ESTIMATE_RISK.name,
                                           self._on_service, qos_profile=qos)
        self._entities += [self._backlog_gc, self.service]
        self._advertised()

    def _advertised(self) -> None:
        self.get_logger().info(f"active: {self.resolve_service_name(ifc.ESTIMATE_RISK.name)}")

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        self.lifecycle_state = "inactive"
        self.get_logger().info("inactive: requests are refused, no reports")
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        self.get_logger().info("cleaned up: unconfigured")
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        self.lifecycle_state = "finalized"
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def close(self) -> None:
        """run_node's end (SIGINT): release as on_shutdown does."""
        self._release()

    def _release(self) -> None:
        """Drop the model, the inputs and every interface on_configure / on_activate made."""
        self.active = False
        self.lifecycle_state = "unconfigured"
        destroy = {Publisher: self.destroy_publisher, Subscription: self.destroy_subscription,
                   Service: self.destroy_service, GuardCondition: self.destroy_guard_condition}
        for entity in self._entities:
            try:
                destroy[next(k for k in destroy if isinstance(entity, k))](entity)
            except Exception:  # the context is already gone (SIGINT)
                pass
        self._entities = []
        self.service = None
        self._backlog.clear()
        self.config = self.system = self.flow = self.estimator = None
        self._reset_inputs()

    def _reset_inputs(self) -> None:
        self.obstacles: tuple[Obstacle, ...] | None = None
        self.scenario_frame = ""
        self.scenario_problem: str | None = None    # why the latest /scenario is unusable
        self.estimate: Odometry | None = None
        self.estimate_received_ns: int | None = None
        self.reference: ReferenceTrajectory | None = None
        self.reference_received_ns: int | None = None
        self._last_scenario: RiskScenario | None = None

    # ------------------------------------------------------------------ core
    def _warm_up(self) -> None:
        """One estimate of a short plan beside an obstacle: loads, traces and caches it all."""
        cfg = self.config
        start = np.zeros(cfg.state_dim)
        u = np.asarray(cfg.control_low) + 0.5 * (np.asarray(cfg.control_high)
                                                 - np.asarray(cfg.control_low))
        ref = self.system.reference_rollout(start, u[None], 10)
        p = cfg.position_dim
        center = ref[-1, :p].copy()
        center[1] += 0.25
        scenario = build_scenario(cfg, start, u[None], 10, [Obstacle(tuple(center), 0.1)],
                                  threshold=self.threshold)
        result = self.estimator.estimate(scenario, self.flow)
        if not result.valid:   # e.g. no calibrated margin: every report would be invalid
            raise ConfigError(f"the warm-up estimate is invalid: {result.reason}")

    def _estimate(self, msg: ReferenceTrajectory, uncertainty: InitialUncertainty | None,
                  estimate_pose: np.ndarray | None, obstacles, *,
                  frames: dict[str, str] | None = None, late=(),
                  received_ns: int | None = None, pose_name: str = "state estimate"
                  ) -> RiskResult:
        """The checks in the order a reason names the first problem: the plan's content,
        then the world, the size, the frames, the start, the stamps (``late``: (kind,
        problem) pairs of the caller's inputs), then the estimate itself."""
        try:
            states, controls, L = cv.trajectory_from_msg(msg, self.config)
            if controls.shape[0] > self.max_segments:
                raise ConfigError(f"{controls.shape[0]} segments exceed max_segments "
                                  f"{self.max_segments}")
            if L > self.flow.horizon:
                raise ConfigError(f"steps_per_segment {L} exceeds the flow horizon "
                                  f"{self.flow.horizon}")
            rollout = self.system.reference_rollout(states[0], controls, L)
            diff = rollout - states
            diff[:, -1] = wrap_angle(diff[:, -1])           # the heading modulo 2 pi
            gap = float(np.max(np.abs(diff)))
            if not gap <= 1e-3:  # also a NaN gap (an overflowing rollout)
                k, c = np.unravel_index(int(np.nanargmax(np.abs(diff))) if np.any(
                    np.isfinite(diff)) else 0, diff.shape)
                what = "heading" if c == diff.shape[1] - 1 else f"coordinate {c}"
                unit = "rad" if c == diff.shape[1] - 1 else "m"
                raise ConfigError(f"states are not the Euler rollout of the controls (state "
                                  f"{k}: {what} off by {gap:.3g} {unit})")
            if obstacles is None:
                raise _Refusal("scenario", f"the latest /scenario is unusable: "
                               f"{self.scenario_problem}" if self.scenario_problem else
                               "no obstacles: no /scenario received and the request does not "
                               "carry obstacles")
            pairs = controls.shape[0] * len(obstacles)
            if pairs > self.max_pairs:
                raise _Refusal("size", f"too large a check: {controls.shape[0]} segments x "
                               f"{len(obstacles)} obstacles = {pairs} segment-obstacle pairs "
                               f"exceed max_pairs {self.max_pairs}")
            why = cv.frame_problem({"plan": msg.header.frame_id, **(frames or {})},
                                   self.frame_id)
            if why:
                raise _Refusal("frame", why)
            mean = None
            if estimate_pose is not None:
                why = start_problem("plan", states[0], estimate_pose, self.config.position_dim,
                                    self.start_tolerance, self.start_heading_tolerance,
                                    pose_name)
                if why:
                    raise _Refusal("start", why)
                mean = cv.estimate_mean_error(self.config, estimate_pose, states[0])
            now = self.get_clock().now().nanoseconds
            late = list(late) + [("stale", cv.stamp_problem(
                "plan", msg.header.stamp, now, self.max_age, self.future_tolerance,
                received_ns))]
            for kind, why in late:
                if why:
                    raise _Refusal(kind, why)
            unc = uncertainty or InitialUncertainty.from_config(self.config)
            scenario = build_scenario(self.config, states[0], controls, L, list(obstacles),
                                      initial_std=list(unc.std),
                                      disturbance_bounds=list(unc.disturbance_bounds),
                                      initial_mean=None if mean is None else list(mean),
                                      threshold=self.threshold, horizon=self.flow.horizon)
            if obstacles:
                self._check_initial_domain(scenario)
        except ConfigError as exc:
            kind = getattr(exc, "kind", "input")
            self.health.refused(kind, str(exc))
            # a stamp refused for its age says when the check ran, not what the plan holds
            return cv.invalid_result(str(exc), self.threshold, self.estimator_name,
                                     self.samples, kind="stale" if kind == "stale" else "input")
        try:
            result = self.estimator.estimate(scenario, self.flow)
        except Exception as exc:  # the node keeps running whatever the estimator does
            result = cv.invalid_result(f"estimator error: {type(exc).__name__}: {exc}",
                                       self.threshold, self.estimator_name, self.samples)
        self._last_scenario = scenario
        return result

    def _check_initial_domain(self, scenario: RiskScenario) -> None:
        """Some model must follow every sample of the initial support (mean +- cut x std,
        the disturbance bounds): the network inside its training box, the robot's closed
        loop beyond it up to its max_initial_std (core.risk.base.check_support). Checked
        here too, so that no estimator can skip samples as unknown and call the plan safe
        (with an obstacle in the world), and the refusal is the input's."""
        try:
            check_support(scenario, self.flow, self.estimator.follows_outside)
        except EstimateInvalid as exc:
            raise ConfigError(str(exc)) from None
        why = self.flow.domain_violation(
            np.zeros((0, scenario.config.error_dim)),
            np.asarray(scenario.uncertainty.disturbance_bounds, dtype=float)[None],
            scenario.controls[0])
        if why:
            raise ConfigError(why[1])

    def _report(self, result: RiskResult, plan_id: int) -> RiskReport:
        return cv.risk_result_to_msg(result, plan_id, self.get_clock().now().to_msg(),
                                     self.frame_id)

    # ------------------------------------------------------------------ callbacks
    def _on_scenario(self, msg: Scenario) -> None:
        """A usable world replaces the obstacles; an unusable one (another system or frame,
        a bad obstacle, too many) drops them: until a usable one arrives every check that
        needs the node's world is refused with the reason (never judged on the old world)."""
        try:
            if msg.system != self.system_name:
                raise ConfigError(f"scenario is for system {msg.system!r}, this node runs "
                                  f"{self.system_name!r}")
            why = cv.frame_problem({"scenario": msg.header.frame_id}, self.frame_id)
            if why:
                raise ConfigError(why)
            obstacles = cv.obstacles_from_msg(msg.obstacles, self.config.position_dim)
        except ConfigError as exc:
            self.obstacles, self.scenario_problem = None, " ".join(str(exc).split())
            self.health.refused("scenario", f"unusable /scenario: {exc}")
            self.get_logger().error(f"unusable scenario, every check on the node's world is "
                                    f"refused until a usable one arrives: {exc}")
        else:
            self.obstacles, self.scenario_problem = obstacles, None
            self.scenario_frame = msg.header.frame_id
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
        if not self.report_on_topic or not self.active:
            return
        if self.get_clock().now().nanoseconds == 0:
            # use_sim_time and no /clock processed yet (e.g. right after the model load):
            # judge the latest reference when the clock starts, never with a zero "now"
            if not self._judging_at_clock_start:
                self._judging_at_clock_start = True
                when_clock_starts(self, self._judge_latest)
            return
        unc, pose, frames, late = None, None, {}, []
        if self.estimate is not None:
            try:
                pose = cv.state_from_odometry(self.estimate, self.config)  # a finite pose too
                unc = cv.uncertainty_from_odometry(self.estimate, self.config)
            except ConfigError as exc:
                self.health.refused("input", f"state estimate: {exc}")
                result = cv.invalid_result(f"state estimate: {exc}", self.threshold,
                                           self.estimator_name, self.samples)
                report = self._report(result, msg.plan_id)
                self.pub_report.publish(report)
                self._log(report, "topic")
                return
            frames["state estimate"] = self.estimate.header.frame_id
            late.append(("stale", cv.stamp_problem(
                "state estimate", self.estimate.header.stamp,
                self.get_clock().now().nanoseconds, self.max_age, self.future_tolerance,
                self.estimate_received_ns)))
        if self.obstacles is not None:
            frames["scenario"] = self.scenario_frame
        self._last_scenario = None
        result = self._estimate(msg, unc, pose, self.obstacles, frames=frames, late=late,
                                received_ns=self.reference_received_ns)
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
        model = getattr(getattr(self.flow, "model", None), "sha256", "") or self.flow_kind
        return {"lifecycle_state": self.lifecycle_state, "system": self.system_name,
                "flow": self.flow_kind,
                "estimator": self.estimator_name, "samples": self.samples,
                "model": model, "references_received": st.n_received,
                "references_processed": st.n_processed, "references_skipped": st.n_skipped,
                "service_requests": st.n_service, "invalid_reports": st.n_invalid,
                "service_queue_depth": self.service_queue_depth,
                "service_backlog": len(self._backlog), "service_backlog_max": st.backlog_max,
                "max_pairs": self.max_pairs,
                "world": ("unusable" if self.scenario_problem else
                          "none" if self.obstacles is None else "ok"),
                "world_problem": self.scenario_problem or "",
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
            if len(self._backlog) >= self.service_queue_depth:
                reason = (f"busy: {len(self._backlog)} requests are waiting "
                          f"(service_queue_depth {self.service_queue_depth}); try again")
                self.health.refused("busy", reason)
                response = EstimateRisk.Response()
                response.report = self._report(cv.invalid_result(
                    reason, self.threshold, self.estimator_name, self.samples),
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
            why = (f"{self.get_fully_qualified_name()} is not active (lifecycle state "
                   f"{self.lifecycle_state}): the plan was not checked")
            self.health.refused("inactive", why)
            response.report = self._report(cv.invalid_result(
                why, self.threshold, self.estimator_name, self.samples),
                request.trajectory.plan_id)
            self._log(response.report, "service")
            return response
        unc, pose, frames, late = None, None, {}, []
        try:
            if request.use_obstacles:
                obstacles = cv.obstacles_from_msg(request.obstacles, self.config.position_dim)
            else:
                obstacles = self.obstacles
                if obstacles is not None:
                    frames["scenario"] = self.scenario_frame
            if request.use_initial_state:
                pose = cv.state_from_odometry(request.initial_state, self.config)
                unc = cv.uncertainty_from_odometry(request.initial_state, self.config)
                frames["initial state"] = request.initial_state.header.frame_id
                late.append(("stale", cv.stamp_problem(
                    "initial state", request.initial_state.header.stamp,
                    self.get_clock().now().nanoseconds, self.max_age, self.future_tolerance)))
        except ConfigError as exc:
            self.health.refused("input", f"invalid request: {exc}")
            result = cv.invalid_result(f"invalid request: {exc}", self.threshold,
                                       self.estimator_name, self.samples)
            response.report = self._report(result, request.trajectory.plan_id)
            self._log(response.report, "service")
            return response
        self._last_scenario = None
        result = self._estimate(request.trajectory, unc, pose, obstacles, frames=frames,
                                late=late, pose_name="request's initial state")
        response.report = self._report(result, request.trajectory.plan_id)
        self._log(response.report, "service")
        if self.markers_on_service:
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
        markers = [views.clear_marker(), *views.obstacle_markers(self.obstacles or (), hover)]
        try:
            states, _, L = cv.trajectory_from_msg(msg, self.config)
        except ConfigError:
            states = None
        if states is not None:
            p = self.config.position_dim
            markers += views.reference_markers(views.positions_3d(states[:, :p]), L,
                                               {s.index: s.safe for s in result.segments})
            scenario = self._last_scenario
            if self.marker_samples > 0 and scenario is not None and result.valid:
                try:
                    markers.append(views.reachable_set(scenario, self.flow,
                                                       self.marker_samples,
                                                       self.marker_stride, self.seed))
                except Exception as exc:  # markers are best effort
                    self.get_logger().debug(f"no reachable-set markers: {exc}")
        self.pub_markers.publish(views.marker_array_cdr(
            markers, self.frame_id, self.get_clock().now().nanoseconds))


class _Refusal(ConfigError):
    """A refused check, with its /diagnostics kind (common.REFUSAL_KINDS)."""

    def __init__(self, kind: str, reason: str) -> None:
        super().__init__(reason)
        self.kind = kind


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
