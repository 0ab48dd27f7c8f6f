"""replanner: Algorithm 1 over the ROS services (a ROS adapter of core.executive.replanner).

What is planned from which hold or segment-start estimate, the attempts, retries, the
continuation budget, re-sends and the final certificate check are
:class:`density_planner_ros.core.executive.replanner.RecedingHorizon` (ROS-free, tested
without DDS in ``test/test_replanner_executive.py``); its module doc is the behaviour. This
node maps it onto the graph:

* inputs: ``/scenario`` (an unusable one -- another system or frame, a bad obstacle, too
  many -- drops the world: nothing is planned, and a run under way is not published, until
  a usable one arrives), ``/sim_events`` (density_planner_msgs/SimEvent: holds and segment
  starts carry the estimate to plan from, with its covariance and ``estimate_id``) and
  ``/reference_trajectory`` (used as the first plan when its ``planned_from`` is the
  hold's ``estimate_id``);
* the executive's risk checker calls ``/estimate_risk`` and its planner
  ``/plan_reference``: asynchronous calls awaited from the worker thread with a bounded
  timeout (``risk_timeout``, ``plan_timeout``, and on the move the continuation's
  deadline), never from a callback; a timeout or failure counts as an unsafe candidate or
  a failed plan. A reply for another request, another segment count or frame is refused;
  the reply's own flags are re-checked before a plan is published
  (``conversions.certificate_problem``);
* outputs: ``/safe_trajectory`` (latched, verified plans only, ``planned_from`` = the
  estimate it was made from) after its RiskReport on ``/safe_risk_report`` (latched, same
  plan_id; ``reason`` carries Algorithm 1's summary), and ``/replanner/status``
  (density_planner_msgs/ReplanStatus, reliable + transient local, depth 20) for every run,
  feasible or not, with the risk of the plan it started from and after the repair.

Parameters: :class:`ReplannerParameters`, i.e. every field of
:class:`~density_planner_ros.core.executive.replanner_settings.RecedingHorizonSettings`, of
its Algorithm 1 settings (``ReplannerSettings``, ``PerturbationSearch`` as ``search_*``)
and of its escalation (``HoldEscalation`` as ``escalation_*``), generated from the
dataclasses, plus :class:`ReplannerNodeSettings`. Refused inputs
(events that are not a valid SimEvent: an unknown constant, a hold without an
estimate_id, a non-finite estimate or unusable covariance, another frame; estimates older
than ``max_age`` or from the future) are ignored with a warning and counted on
``/diagnostics``, which also says whether the worker is alive and what it is doing, and
at a hold its escalation stage (``hold_stage``, ``hold_retries``, ``hold_lowest_risk``:
why the robot still holds). The worker runs each loop under a guard.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from rclpy.node import Node

from density_planner_msgs.msg import ReferenceTrajectory, Scenario, SimEvent
from density_planner_msgs.srv import EstimateRisk, PlanReference
from density_planner_ros.core.model.config import ConfigError, load_system_config
from density_planner_ros.core.executive.events import RunStatus
from density_planner_ros.core.planning.nlp_planner import PlanResult
from density_planner_ros.core.executive.run_record import UNAVAILABLE
from density_planner_ros.core.executive.replanner import (PlanOut, RecedingHorizon,
                                                       ReferenceInput)
from density_planner_ros.core.executive.replanner_settings import RecedingHorizonSettings
from density_planner_ros.core.risk import RiskResult
from density_planner_ros.core.world.scenario import RiskScenario
from density_planner_ros.core.model.settings import (RobotSettings, diagnostics_setting,
                                                     future_tolerance_setting, max_age_setting,
                                                     nested, setting, validate_settings)
from density_planner_ros.core.model.systems import TrackingSystem
from density_planner_ros.nodes import conversions as cv
from density_planner_ros.graph import interfaces as ifc
from density_planner_ros.nodes import views
from density_planner_ros.nodes.common import (Health, client, declare_settings, service_servers,
                                              follow_settings, log_at, publisher, run_node,
                                              subscription)


@dataclass(frozen=True)
class ReplannerNodeSettings:
    """The replanner's parameters that only the node uses (the executive's are
    :class:`RecedingHorizonSettings`)."""

    risk_timeout: float = setting(5.0, "Timeout of one /estimate_risk call (timeout = "
                                  "unsafe)", unit="s", range=(0.1, 3600.0))
    plan_timeout: float = setting(90.0, "Timeout of one /plan_reference call (timeout = "
                                  "plan failed). The reference planner may take 3 ipopt "
                                  "solves of max_cpu_time (10 s) CPU each; a call that timed "
                                  "out keeps the server busy and the next queues behind it, "
                                  "so this leaves room for a CPU shared 3 ways (a server that "
                                  "leaves the graph ends the wait at once)", unit="s",
                                  range=(0.1, 3600.0))
    frame_id: str = setting("map", "Frame of the published plans; the scenario, events, "
                            "references and risk reports must be in it (an empty frame_id "
                            "counts as this one)")
    max_age: float = max_age_setting("here: the estimates of /sim_events")
    future_tolerance: float = future_tolerance_setting()


def _node_horizon() -> RecedingHorizonSettings:
    """The executive's settings as the node runs them: its re-plans after a repair add
    0.3 m to the obstacles (0.4 m with the reference planner's ``inflate`` 0.1), so that a
    remainder planned to graze an obstacle is not unsafe again at the next check."""
    s = RecedingHorizonSettings()
    return replace(s, algorithm=replace(s.algorithm, replan_inflate=0.3))


@dataclass(frozen=True)
class ReplannerParameters:
    """Every parameter of the replanner: the robot, the node's own, the executive's
    (receding horizon and Algorithm 1)."""

    robot: RobotSettings = nested(RobotSettings, "the robot")
    node: ReplannerNodeSettings = nested(ReplannerNodeSettings, "the node's own")
    horizon: RecedingHorizonSettings = nested(_node_horizon, "the executive's")
    diagnostics_period: float = diagnostics_setting()

    def __post_init__(self) -> None:
        validate_settings(self)


#: the node's parameters (config/nodes/replanner.yaml: tools/node_params.py)
PARAMETERS = ReplannerParameters


class ReplannerNode(Node):
    def __init__(self) -> None:
        super().__init__("replanner")
        params = declare_settings(self, ReplannerParameters())
        self.system_name, self.node_settings = params.robot.name, params.node
        settings = params.horizon
        self.config = load_system_config(self.system_name)
        self.system_name = self.config.system
        self.tracker = TrackingSystem(self.config)

        self.stop = threading.Event()
        self.request_counter = 0                # plan ids of /estimate_risk requests
        self.heartbeat = time.monotonic()       # the worker's last loop
        # the executive's time (retry_after, reference_wait, resend_after, max_time, the
        # continuation deadline) and the service timeouts run on the node's clock:
        # simulated time with use_sim_time, so a segment's budget is in simulated seconds
        self.executive = RecedingHorizon(self.config, settings, self._check, self._plan,
                                         self._emit, clock=self._now_s,
                                         should_stop=self._stopping, log=self._log,
                                         on_refused=self._refused)
        follow_settings(self, lambda: replace(params, node=self.node_settings,
                                              horizon=self.executive.settings),
                        self._set_params)
        self.health = Health(self, "algorithm 1", params.diagnostics_period,
                             values=self._diagnostic_values,
                             worker=lambda: self.worker.is_alive(),
                             queue=self.executive.pending_jobs)

        self.pub_traj = publisher(self, ifc.SAFE_TRAJECTORY)
        self.pub_path = publisher(self, ifc.SAFE_PATH)
        self.pub_report = publisher(self, ifc.SAFE_RISK_REPORT)
        self.pub_status = publisher(self, ifc.REPLANNER_STATUS)
        subscription(self, ifc.SCENARIO, self._on_scenario)
        subscription(self, ifc.REFERENCE_TRAJECTORY, self._on_reference)
        subscription(self, ifc.SIM_EVENTS, self._on_event)
        self.risk_client = client(self, ifc.ESTIMATE_RISK)
        self.plan_client = client(self, ifc.PLAN_REFERENCE)
        self.worker = threading.Thread(target=self._work, name="algorithm1", daemon=True)
        self.worker.start()
        self.get_logger().info(f"{self.system_name} replanner ready (threshold "
                               f"{settings.threshold:g}, budget {settings.algorithm.budget})")

    def close(self) -> None:
        """Stop the worker (pending service waits end within 0.1 s) and join it."""
        self.stop.set()
        self.executive.stop()
        self.worker.join(timeout=10.0)

    # ------------------------------------------------------------------ parameters
    def _set_params(self, new: ReplannerParameters) -> None:
        self.node_settings, self.executive.settings = new.node, new.horizon

    @property
    def frame_id(self) -> str:
        return self.node_settings.frame_id

    # ------------------------------------------------------------------ callbacks
    def _on_scenario(self, msg: Scenario) -> None:
        """A usable world replaces the current one; an unusable one drops it."""
        try:
            why = cv.frame_problem({"scenario": msg.header.frame_id}, self.frame_id)
            if why:
                raise ConfigError(why)
            world = cv.world_from_msg(msg, self.config)
        except ConfigError as exc:
            self.executive.set_world(None, str(exc))
            self.health.refused("scenario", f"unusable /scenario: {exc}")
            self.get_logger().error(f"unusable scenario, nothing is planned until a usable "
                                    f"one arrives: {exc}")
            return
        self.executive.set_world(world)

    def _on_reference(self, msg: ReferenceTrajectory) -> None:
        why = cv.frame_problem({"reference": msg.header.frame_id}, self.frame_id)
        kind = "frame"
        if why is None:
            try:
                states, controls, L = cv.trajectory_from_msg(msg, self.config)
            except ConfigError as exc:
                kind, why = "input", str(exc)
        if why:
            self.health.refused(kind, f"/reference_trajectory: {why}")
            self.get_logger().warning(f"ignoring /reference_trajectory: {why}")
            return
        self.executive.on_reference(ReferenceInput(int(msg.plan_id), int(msg.planned_from),
                                                   states, controls, int(L)))

    def _on_event(self, msg: SimEvent) -> None:
        kind = "event"
        try:
            ev = cv.sim_event_from_msg(msg, self.config, self.frame_id)
            why = None
            if ev.estimate is not None:
                kind, why = "stale", cv.stamp_problem(
                    "the event's estimate", msg.estimate.header.stamp,
                    self.get_clock().now().nanoseconds, self.node_settings.max_age,
                    self.node_settings.future_tolerance)
        except ConfigError as exc:
            why = str(exc)
        except Exception as exc:  # a message that cannot even be read
            why = f"{type(exc).__name__}: {exc}"
        if why:
            self.health.refused(kind, f"/sim_events: {why}")
            self.get_logger().warning(f"ignoring /sim_events message: {why}",
                                      throttle_duration_sec=1.0)
            return
        self.executive.on_event(ev)

    # ------------------------------------------------------------------ worker
    def _work(self) -> None:
        """The worker loop; one loop never ends it (an error is reported and counted)."""
        delay = 0.0
        while not self._stopping():
            self.heartbeat = time.monotonic()
            try:
                self.executive.wait(min(delay, 0.5))
                if self._stopping():
                    break
                delay = self.executive.work_once()
            except Exception as exc:  # never let the worker die silently
                if self._stopping():
                    break
                why = f"worker loop: {type(exc).__name__}: {exc}"
                self.health.refused("input", why)
                self.get_logger().error(why)
                self._emit(RunStatus("error", reason=why))
                delay = 0.1

    def _diagnostic_values(self) -> dict:
        values = self.executive.diagnostics()
        values["worker_loop_age_s"] = time.monotonic() - self.heartbeat
        return values

    def _refused(self, kind: str, reason: str) -> None:
        self.health.refused(kind, reason)

    def _log(self, level: str, text: str) -> None:
        log_at(self, level, text)

    # ------------------------------------------------------------------ service adapters
    def _now_s(self) -> float:
        """The node's clock [s] (simulated time with use_sim_time)."""
        return self.get_clock().now().nanoseconds * 1e-9

    def _call(self, client, request, timeout: float):
        """call_async + wait from this worker thread; None on timeout, failure, stop or a
        server that left the graph (checked every 0.5 s wall); a server restarted meanwhile
        (a new process in the graph) is asked again. The timeout (and the run's
        deadline) is on the node's clock, polled every 20 ms wall."""
        deadline = self._now_s() + timeout
        if self.executive.run_deadline is not None:
            deadline = min(deadline, self.executive.run_deadline)
        while not client.service_is_ready():
            if self._stopping() or self._now_s() > deadline:
                return None
            time.sleep(0.02)
        done = threading.Event()
        futures: list[Any] = []

        def send() -> None:
            futures.append(client.call_async(request))
            futures[-1].add_done_callback(lambda _f: done.set())

        servers = service_servers(self, client.srv_name)
        send()
        next_ready = time.monotonic() + 0.5
        try:
            while not done.wait(0.02):
                gone = False
                if time.monotonic() >= next_ready:
                    next_ready = time.monotonic() + 0.5
                    now = service_servers(self, client.srv_name)
                    gone = not client.service_is_ready()      # the server left: no answer
                    if now - servers:
                        # a new server process (a restart: the request went to the old one,
                        # which will never answer): ask it too, keep waiting for either
                        servers |= now
                        send()
                if gone or self._stopping() or self._now_s() > deadline:
                    return None
            try:
                return next(f for f in futures if f.done()).result()
            except Exception:  # the service raised or was cancelled
                return None
        finally:
            for future in futures:
                if not future.done():
                    try:
                        client.remove_pending_request(future)
                    except Exception:
                        pass

    def _check(self, scenario: RiskScenario) -> RiskResult | tuple:
        """/estimate_risk for one scenario: the re-judged result and the reply's
        certificate; an unanswered, foreign or malformed reply is an invalid result."""
        thr = scenario.threshold
        if self._stopping():
            return cv.invalid_result("replanner shutting down", thr)
        L = scenario.steps_per_segment
        N = scenario.controls.shape[0]
        states = self.tracker.reference_rollout(scenario.start, scenario.controls, L)
        self.request_counter += 1
        rid = self.request_counter
        stamp = self.get_clock().now().to_msg()
        req = EstimateRisk.Request()
        req.trajectory = cv.trajectory_to_msg(self.config, states, scenario.controls, L, rid,
                                              stamp, self.frame_id)
        pose = cv.estimate_pose_for_mean(self.config, scenario.uncertainty.mean, scenario.start)
        req.initial_state = cv.state_to_odometry(self.config, pose, scenario.uncertainty,
                                                 stamp=stamp, frame_id=self.frame_id)
        req.use_initial_state = True
        req.obstacles = cv.obstacles_to_msg(scenario.obstacles)
        req.use_obstacles = True
        resp = self._call(self.risk_client, req, self.node_settings.risk_timeout)
        if resp is None:
            if not self.risk_client.service_is_ready():
                # no server: nothing was judged, the run stops (core.executive.replanner)
                return cv.invalid_result("/estimate_risk is not available", thr,
                                         kind=UNAVAILABLE)
            return cv.invalid_result("/estimate_risk timed out or failed", thr)
        report = resp.report
        # a reply for another request, another plan length or frame is no answer at all
        why = (f"the reply is for plan {report.plan_id}, the request was {rid}"
               if int(report.plan_id) != rid else
               f"the reply lists {len(report.segments)} segments for {N}"
               if len(report.segments) != N else
               cv.frame_problem({"reply": report.header.frame_id}, self.frame_id))
        if why:
            self.health.refused("certificate", f"/estimate_risk: {why}")
            return cv.invalid_result(f"/estimate_risk reply refused: {why}", thr)
        return cv.risk_result_from_msg(report, threshold=thr), cv.certificate_from_msg(report)

    def _plan(self, start, goal, obstacles, segments, warm_start, tol) -> PlanResult:
        req = PlanReference.Request()
        req.start = cv.as_float_list(start)
        req.goal = cv.as_float_list(goal)
        req.goal_tolerance = float(tol)
        req.obstacles = cv.obstacles_to_msg(obstacles)
        req.segments = int(segments)
        t0 = time.perf_counter()
        resp = self._call(self.plan_client, req, self.node_settings.plan_timeout)
        if resp is None:
            # no server at all: nothing was planned, the run stops; a busy one timed out:
            # a failed plan (Algorithm 1 goes on)
            ready = self.plan_client.service_is_ready()
            return PlanResult(False, "failed" if ready else UNAVAILABLE,
                              "/plan_reference timed out or failed" if ready else
                              "/plan_reference is not available",
                              np.zeros((1, self.config.state_dim)),
                              np.zeros((1, self.config.control_dim)), math.inf,
                              time.perf_counter() - t0, 0, False)
        return cv.plan_result_from_response(resp.success, resp.message, resp.trajectory,
                                            self.config, obstacles, time.perf_counter() - t0)

    # ------------------------------------------------------------------ output
    def _emit(self, out: object) -> bool:
        stamp = self.get_clock().now().to_msg()
        if isinstance(out, RunStatus):
            return self._publish_safely(self.pub_status,
                                        cv.run_status_to_msg(out, stamp, self.frame_id))
        if isinstance(out, PlanOut):
            report = cv.risk_result_to_msg(out.risk, out.plan_id, stamp, self.frame_id)
            report.reason = out.reason
            traj = cv.trajectory_to_msg(self.config, out.states, out.controls,
                                        out.steps_per_segment, out.plan_id, stamp,
                                        self.frame_id, planned_from=out.planned_from)
            # the certificate first, then the plan (and its nav_msgs/Path beside it)
            ok = (self._publish_safely(self.pub_report, report)
                  and self._publish_safely(self.pub_traj, traj)
                  and self._publish_safely(self.pub_path, views.trajectory_path_cdr(
                      traj, self.config.state_dim, self.config.position_dim)))
            if ok and not out.resend:
                self.health.success()
            return ok
        return False

    def _stopping(self) -> bool:
        return self.stop.is_set() or not self.context.ok()

    def _publish_safely(self, publisher, msg) -> bool:
        """Publish from the worker; False once the context is shut down (SIGINT/SIGTERM)."""
        if self._stopping():
            return False
        try:
            publisher.publish(msg)
            return True
        except Exception:  # context invalidated between the test and the call
            return False


def main(args=None) -> int:
    return run_node(ReplannerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
