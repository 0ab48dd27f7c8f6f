"""simulator: owns the world and the true robot.

Publishes the world as ``/scenario`` (latched), simulates the true robot (an initial
tracking error drawn from the truncated-Gaussian initial uncertainty and one constant
disturbance drawn uniformly within its bounds, both from ``seed``) tracking the latest
verified ``/safe_trajectory`` with the core tracking controller at dt = 0.02 s in real
time (scaled by ``rate``), and publishes ``/odom`` (true state), ``/state_estimate``
(Odometry: the true state seen through the initial uncertainty, covariance = that
uncertainty) and ``/sim_events`` (std_msgs/String, one JSON object each).

Receding horizon on the move: at the start of every segment the simulator publishes a
fresh estimate (``segment_start`` event). A plan whose first segment *is* the segment being
executed (same reference states and control: a continuation prepared from that estimate,
see the replanner) and whose report certifies it replaces the current plan without a stop;
it may then be executed ``execute_segments`` segments beyond the current one. The robot
HOLDS (zero velocity, stays where it is) when it has no verified plan, and when it reaches
the end of the segments it may execute (``execute_segments`` of a plan accepted at a hold;
all if 0) before a continuation arrived. A plan is accepted at a hold only when (a) it
starts at the estimate published for the current hold (it was made for this hold, not an
older one) and (b) with ``require_safe_report`` a RiskReport on ``/safe_risk_report`` with
its plan_id certifies the whole plan, re-checked here (``conversions.certificate_problem``:
the same plan id, exactly the plan's segments, valid, safe, the total and every running
total ``prefix_upper`` at most the smaller of the report's and this node's ``threshold``).
Plan and report must be in ``frame_id`` (empty = ``frame_id``) and fresh (``max_age``,
``future_tolerance``); anything else is rejected with a one-line reason
(``plan_rejected``) and the robot keeps holding. A malformed input never stops the node:
an error while accepting or executing a plan holds the robot. While holding the estimate
stays fixed, so the planner and the estimator see one consistent start.

``/diagnostics`` (every ``diagnostics_period``): mode, plans accepted (successes) and
rejected by reason, the pending plan.

State estimate: at start-up the robot's true state is drawn around the world's start with
the world's initial uncertainty (the estimate is the start). Afterwards the estimate is the
true state seen through ``estimate_std_scale`` x that error std (a localisation that has
converged), and the covariance of ``/state_estimate`` says exactly that.

Events (``event`` key): ``holding`` {hold_id, reason, estimate, executed_segments},
``executing`` {plan_id, segments}, ``segment_start`` {plan_id, index, estimate,
verified_segments}, ``continued`` {plan_id, from_plan, segment, segments, lead_time_s},
``segment_done`` {plan_id, index, executed_segments}, ``goal_reached`` {position,
distance}, ``collision`` {obstacle, position}, ``plan_rejected`` {plan_id, reason}.
"""
from __future__ import annotations

import math
import time

import numpy as np
from rclpy.node import Node
from std_msgs.msg import String

from density_planner_msgs.msg import ReferenceTrajectory, RiskReport, Scenario
from density_planner_ros.core.config import ConfigError, load_system_config
from density_planner_ros.core.geometry import clearance, inside
from density_planner_ros.core.systems import TrackingSystem, same_state, wrap_angle
from density_planner_ros.core.uncertainty import InitialUncertainty
from density_planner_ros.core.world import default_world_path, load_world
from density_planner_ros.nodes import conversions as cv
from density_planner_ros.nodes.common import (EVENTS, LATCHED, STREAM, Health, declare,
                                              declare_diagnostics_period, declare_freshness,
                                              declare_system, event_json, follow_parameters,
                                              run_node)
from nav_msgs.msg import Odometry


class Simulator(Node):
    def __init__(self) -> None:
        super().__init__("simulator")
        self.system_name = declare_system(self)
        world_file = declare(self, "world", "", "World file (path or shipped name such as "
                             "car_default); empty: config/worlds/<system>_default.yaml",
                             read_only=True)
        self.seed = declare(self, "seed", 0, "Seed of the true initial error, the disturbance "
                            "and the estimate noise", low=0, high=2**31 - 1, read_only=True)
        self.rate = declare(self, "rate", 1.0, "Simulated seconds per wall-clock second "
                            "(1 = real time)", low=0.05, high=100.0)
        self.publish_rate = declare(self, "publish_rate", 25.0, "Rate of /odom and "
                                    "/state_estimate [Hz of simulated time]", low=0.1, high=500.0)
        self.execute_segments = declare(self, "execute_segments", 1, "Segments of a verified "
                                        "plan executed beyond the current one before the next "
                                        "plan must have arrived (receding horizon); 0 = the "
                                        "whole plan", low=0, high=1000)
        self.require_safe_report = declare(self, "require_safe_report", True, "Execute a "
                                           "plan only after a safe RiskReport with its plan_id "
                                           "arrives on /safe_risk_report")
        self.threshold = declare(self, "threshold", 1e-4, "Risk threshold gamma a report must "
                                 "certify the plan for (every running total prefix_upper <= "
                                 "min(the report's threshold, this))", low=0.0, high=1.0)
        self.estimate_noise = declare(self, "estimate_noise", True, "Estimate = true state + "
                                      "a draw of the estimate uncertainty (false: exact)")
        self.estimate_std_scale = declare(self, "estimate_std_scale", 0.5, "Error std of the "
                                          "state estimate after start-up, as a fraction of "
                                          "the world's initial error std (also its published "
                                          "covariance)", low=0.01, high=1.0, read_only=True)
        self.hold_period = declare(self, "hold_event_period", 2.0, "Re-publish the holding "
                                   "event this often while holding [s wall]", low=0.1, high=3600.0)
        self.start_delay = declare(self, "start_delay", 0.0, "Hold at least this long after "
                                   "start-up before executing any plan [s wall]", low=0.0,
                                   high=3600.0)
        self.frame_id = declare(self, "frame_id", "map", "Frame of all published poses")
        self.child_frame_id = declare(self, "child_frame_id", "base_link",
                                      "child_frame_id of the Odometry messages")
        declare_freshness(self)
        self.diagnostics_period = declare_diagnostics_period(self)
        follow_parameters(self, {"hold_event_period": "hold_period"})

        self.config = load_system_config(self.system_name)
        path = world_file or default_world_path(self.system_name)
        self.world = load_world(path, self.config)
        self.tracker = TrackingSystem(self.config)
        self.uncertainty = self.world.uncertainty           # at start-up
        self.estimate_uncertainty = InitialUncertainty(
            tuple(self.estimate_std_scale * v for v in self.uncertainty.std),
            self.uncertainty.disturbance_bounds, cut=self.uncertainty.cut)
        self.published_uncertainty = self.uncertainty
        self.rng = np.random.default_rng(self.seed)          # world draws and hold estimates
        self.rng_stream = np.random.default_rng([self.seed, 1])  # estimates while moving
        e0, d = self.uncertainty.sample(1, self.rng)
        self.disturbance = d[0]
        self.estimate = self.world.start.copy()              # what everyone believes at t=0
        self.true_state = self.tracker.state_from_error(e0[0], self.estimate)
        self.velocity = np.zeros(self.config.control_dim)
        self.path: list[np.ndarray] = [self.true_state.copy()]
        self.min_clearance = float(clearance(self.true_state[:self.config.position_dim],
                                             self.world.obstacles))

        self.pub_scenario = self.create_publisher(Scenario, "/scenario", LATCHED)
        self.pub_odom = self.create_publisher(Odometry, "/odom", STREAM)
        self.pub_estimate = self.create_publisher(Odometry, "/state_estimate", STREAM)
        self.pub_events = self.create_publisher(String, "/sim_events", EVENTS)
        self.create_subscription(ReferenceTrajectory, "/safe_trajectory", self._on_plan, LATCHED)
        self.create_subscription(RiskReport, "/safe_risk_report", self._on_report, LATCHED)

        # state machine: "holding" | "executing" | "finished"
        self.mode = "holding"
        self.hold_id = 0
        self.hold_reason = "no plan"
        self.executed_segments = 0
        self.plan_states: np.ndarray | None = None
        self.plan_controls: np.ndarray | None = None
        self.plan_L = 0
        self.plan_id = 0
        self.step = 0
        self.end_step = 0
        self.pending: ReferenceTrajectory | None = None
        self.pending_received_ns = 0
        self.reports: dict[int, RiskReport] = {}
        self.report_received_ns: dict[int, int] = {}
        self.sim_time = 0.0
        self.t_wall0 = time.monotonic()
        self.last_wall = self.t_wall0
        self.step_budget = 0.0
        self.next_publish = 0.0
        self.last_hold_event = -math.inf

        self.health = Health(self, "execution", self.diagnostics_period,
                             values=self._diagnostic_values,
                             queue=lambda: 0 if self.pending is None else 1)
        self.pub_scenario.publish(cv.world_to_msg(self.world, self.get_clock().now().to_msg(),
                                                  self.frame_id))
        self._publish_state()
        self._enter_hold("no plan")
        self.create_timer(self.config.dt / max(self.rate, 1.0), self._tick)
        self.get_logger().info(
            f"{self.system_name} world {path}: start {self.world.start.tolist()}, goal "
            f"{self.world.goal.tolist()} (tol {self.world.goal_tolerance}), "
            f"{len(self.world.obstacles)} obstacles; true initial error {e0[0].round(4).tolist()}, "
            f"disturbance {self.disturbance.round(4).tolist()}")

    # ------------------------------------------------------------------ inputs
    def _on_plan(self, msg: ReferenceTrajectory) -> None:
        self.pending = msg
        self.pending_received_ns = self.get_clock().now().nanoseconds
        self._accept_safely()

    def _on_report(self, msg: RiskReport) -> None:
        pid = int(msg.plan_id)
        self.reports[pid] = msg
        self.report_received_ns[pid] = self.get_clock().now().nanoseconds
        while len(self.reports) > 10:
            old = next(iter(self.reports))
            self.reports.pop(old)
            self.report_received_ns.pop(old, None)
        self._accept_safely()

    def _accept_safely(self) -> None:
        """Accept the pending plan if it may run; an error rejects it (the robot holds)."""
        try:
            self._try_accept()
        except Exception as exc:  # never let a malformed input stop the simulator
            msg = self.pending
            why = f"internal error while accepting it: {type(exc).__name__}: {exc}"
            if msg is not None:
                self._reject(msg, why)
            else:
                self.get_logger().error(why)

    def _try_accept(self) -> None:
        msg = self.pending
        if msg is None or self.mode == "finished":
            return
        if self.mode == "executing":
            return self._try_continue(msg)
        if time.monotonic() - self.t_wall0 < self.start_delay:
            return
        try:
            states, controls, L = cv.trajectory_from_msg(msg, self.config)
        except ConfigError as exc:
            return self._reject(msg, str(exc))
        if not same_state(states[0], self.estimate):
            # made for another hold (an older estimate): ignore quietly, keep holding
            self.pending = None
            self.get_logger().debug(f"plan {msg.plan_id} does not start at the current estimate")
            return
        allowed = self._certified(msg, controls.shape[0], self.execute_segments)
        if allowed is None:
            return
        self.plan_states, self.plan_controls, self.plan_L = states, controls, L
        self.plan_id = int(msg.plan_id)
        self.step = 0
        self.end_step = allowed * L
        self.mode = "executing"
        self._event("executing", plan_id=self.plan_id, segments=allowed,
                    plan_segments=int(controls.shape[0]))
        self._segment_start()

    def _try_continue(self, msg: ReferenceTrajectory) -> None:
        """Accept a plan that continues the segment being executed (see module doc)."""
        try:
            states, controls, L = cv.trajectory_from_msg(msg, self.config)
        except ConfigError as exc:
            return self._reject(msg, str(exc))
        seg = self.step // self.plan_L
        k0 = seg * self.plan_L
        same = (L == self.plan_L and seg < self.plan_controls.shape[0]
                and np.allclose(states[:L + 1], self.plan_states[k0:k0 + L + 1], atol=1e-6)
                and np.allclose(controls[0], self.plan_controls[seg], atol=1e-9))
        if not same:
            # made for another segment (it arrived too late) or a hold: not this one
            self.pending = None
            self.get_logger().debug(f"plan {msg.plan_id} does not continue segment {seg}")
            return
        allowed = self._certified(msg, controls.shape[0], 1 + self.execute_segments)
        if allowed is None:
            return
        from_plan = self.plan_id
        lead = (self.plan_L - (self.step - k0)) * self.config.dt
        self.plan_states, self.plan_controls = states, controls
        self.plan_id = int(msg.plan_id)
        self.step -= k0
        self.end_step = allowed * L
        self._event("continued", plan_id=self.plan_id, from_plan=from_plan, segment=seg,
                    segments=allowed, plan_segments=int(controls.shape[0]), lead_time_s=lead)

    def _certified(self, msg: ReferenceTrajectory, segments: int, limit: int) -> int | None:
        """Segments of ``msg`` that may run (all of them, at most ``limit`` when
        ``execute_segments`` > 0), taking it off ``pending``; None: not (yet) executable.
        The plan's frame and age, and with ``require_safe_report`` its report, re-checked
        (module doc); a failed check rejects the plan."""
        why = cv.frame_problem({"plan": msg.header.frame_id}, self.frame_id)
        if why:
            return self._reject(msg, why, "frame")
        now = self.get_clock().now().nanoseconds
        why = cv.stamp_problem("plan", msg.header.stamp, now, self.max_age,
                               self.future_tolerance, self.pending_received_ns)
        if why:
            return self._reject(msg, why, "stale")
        if self.require_safe_report:
            pid = int(msg.plan_id)
            report = self.reports.get(pid)
            if report is None:
                return None                 # wait for its certificate
            why = cv.certificate_problem(report, plan_id=pid, segments=segments,
                                         threshold=self.threshold, frame_id=self.frame_id)
            if why:
                return self._reject(msg, f"report does not certify it: {why}", "certificate")
            why = cv.stamp_problem("its report", report.header.stamp, now, self.max_age,
                                   self.future_tolerance, self.report_received_ns.get(pid))
            if why:
                return self._reject(msg, why, "stale")
        self.pending = None
        self.health.success()
        return min(segments, limit) if self.execute_segments > 0 else segments

    def _segment_start(self) -> None:
        """A segment begins: a fresh estimate for the plan that continues it."""
        if self.step > 0:
            self.published_uncertainty = self.estimate_uncertainty
            self.estimate = self._draw_estimate(self.rng_stream)
        self._publish_state(self.estimate)
        self._event("segment_start", plan_id=self.plan_id, index=self.step // self.plan_L,
                    estimate=self.estimate, verified_segments=self.end_step // self.plan_L,
                    executed_segments=self.executed_segments, sim_time=self.sim_time)

    def _reject(self, msg: ReferenceTrajectory, reason: str, kind: str = "input") -> None:
        self.pending = None
        reason = " ".join(str(reason).split())
        self.health.refused(kind, f"plan {msg.plan_id}: {reason}")
        self.get_logger().warning(f"plan {msg.plan_id} rejected: {reason}")
        self._event("plan_rejected", plan_id=int(msg.plan_id), reason=reason)

    def _diagnostic_values(self) -> dict:
        return {"mode": self.mode, "hold_id": self.hold_id, "plan_id": self.plan_id,
                "executed_segments": self.executed_segments, "sim_time_s": self.sim_time,
                "pending_plan": "" if self.pending is None else self.pending.plan_id,
                "threshold": self.threshold, "min_clearance_m": self.min_clearance}

    # ------------------------------------------------------------------ simulation
    def _tick(self) -> None:
        now = time.monotonic()
        self.step_budget += (now - self.last_wall) * self.rate / self.config.dt
        self.last_wall = now
        steps = int(self.step_budget)
        self.step_budget -= steps
        steps = min(steps, 50)      # after a stall, do not jump more than 1 s at once
        for _ in range(steps):
            self.sim_time += self.config.dt
            if self.mode == "executing":
                try:
                    self._advance()
                except Exception as exc:  # a plan that cannot be followed: stop, never crash
                    self.get_logger().error(f"plan {self.plan_id}: {type(exc).__name__}: {exc}")
                    self.health.refused("input", f"plan {self.plan_id} could not be executed: "
                                        f"{type(exc).__name__}: {exc}")
                    self._enter_hold("execution error")
        if self.sim_time >= self.next_publish:
            self.next_publish = self.sim_time + 1.0 / self.publish_rate
            self._publish_state()
        if self.mode == "holding" and now - self.last_hold_event >= self.hold_period:
            self._hold_event()
        if self.pending is not None:
            self._accept_safely()

    def _advance(self) -> None:
        k, L = self.step, self.plan_L
        seg = min(k // L, self.plan_controls.shape[0] - 1)
        u = self.tracker.controller(self.true_state, self.plan_states[k],
                                    self.plan_controls[seg], self.disturbance)
        self.true_state = self.tracker.euler_step(self.true_state, u)
        self.true_state[-1] = wrap_angle(self.true_state[-1])
        self.velocity = u
        self.step += 1
        self.path.append(self.true_state.copy())
        p = self.config.position_dim
        pos = self.true_state[:p]
        if self.world.obstacles:
            self.min_clearance = min(self.min_clearance,
                                     float(clearance(pos, self.world.obstacles)))
            hit = inside(pos, self.world.obstacles)
            if np.any(hit):
                i = int(np.flatnonzero(hit)[0])
                return self._finish("collision", obstacle=i, position=pos)
        dist = float(np.linalg.norm(pos - self.world.goal))
        if dist <= self.world.goal_tolerance:
            return self._finish("goal_reached", position=pos, distance=dist)
        if self.step % L == 0:
            self.executed_segments += 1
            self._event("segment_done", plan_id=self.plan_id, index=self.step // L - 1,
                        executed_segments=self.executed_segments,
                        min_clearance=self.min_clearance)
        if self.step >= self.end_step:
            reason = ("end of plan" if self.step >= self.plan_controls.shape[0] * L
                      else "end of verified segments")
            self._enter_hold(reason)
        elif self.step % L == 0:
            self._segment_start()

    def _enter_hold(self, reason: str) -> None:
        self.mode = "holding"
        self.velocity = np.zeros(self.config.control_dim)
        self.hold_id += 1
        self.hold_reason = reason
        if self.hold_id > 1:
            self.published_uncertainty = self.estimate_uncertainty
            self.estimate = self._draw_estimate(self.rng)
        self._publish_state()
        self._hold_event()

    def _hold_event(self) -> None:
        self.last_hold_event = time.monotonic()
        self._event("holding", hold_id=self.hold_id, reason=self.hold_reason,
                    estimate=self.estimate, executed_segments=self.executed_segments,
                    sim_time=self.sim_time)

    def _finish(self, kind: str, **fields) -> None:
        self.mode = "finished"
        self.velocity = np.zeros(self.config.control_dim)
        self.estimate = self._draw_estimate(self.rng)
        self._publish_state()
        self._event(kind, sim_time=self.sim_time, executed_segments=self.executed_segments,
                    min_clearance=self.min_clearance,
                    path_length=float(np.sum(np.linalg.norm(
                        np.diff(np.asarray(self.path)[:, :self.config.position_dim], axis=0),
                        axis=1))), **fields)
        self.get_logger().info(f"{kind} at t = {self.sim_time:.2f} s: {fields}")

    # ------------------------------------------------------------------ outputs
    def _publish_state(self, estimate: np.ndarray | None = None) -> None:
        """/odom and /state_estimate: ``estimate``, the hold's fixed one, or a fresh draw."""
        stamp = self.get_clock().now().to_msg()
        self.pub_odom.publish(cv.state_to_odometry(
            self.config, self.true_state, None, self.velocity, stamp, self.frame_id,
            self.child_frame_id))
        if estimate is not None:
            est = estimate
        elif self.mode == "executing":
            est = self._draw_estimate(self.rng_stream)
        else:
            est = self.estimate
        self.pub_estimate.publish(cv.state_to_odometry(
            self.config, est, self.published_uncertainty, self.velocity, stamp, self.frame_id,
            self.child_frame_id))

    def _draw_estimate(self, rng: np.random.Generator) -> np.ndarray:
        """The true state seen through the estimate uncertainty (exact without noise)."""
        if not self.estimate_noise:
            return self.true_state.copy()
        return cv.noisy_estimate(self.config, self.true_state, self.estimate_uncertainty, rng)

    def _event(self, kind: str, **fields) -> None:
        self.pub_events.publish(String(data=event_json(kind, **fields)))


def main(args=None) -> int:
    return run_node(Simulator, args)


if __name__ == "__main__":
    raise SystemExit(main())
