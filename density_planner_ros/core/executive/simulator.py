"""The simulator's execution state machine, without ROS (``nodes/simulator.py`` adapts it).

A :class:`SimSession` owns the world and the true robot: an initial tracking error drawn
from the world's truncated-Gaussian initial uncertainty and one constant disturbance drawn
uniformly within its bounds (both from ``seed``), tracking the latest accepted plan with
the core tracking controller at dt. Time passes only when :meth:`SimSession.advance` is
called (the node calls it from a timer, ``rate`` x wall time); freshness, start delay and
the hold re-announcement are measured on the injected ``clock`` (nanoseconds, the node's
ROS clock). Inputs are plain data (:class:`PlanInput`, a
:class:`~density_planner_ros.core.executive.certificate.Certificate`); outputs go to ``emit`` in
order: :class:`StateOut` (``/odom`` and ``/state_estimate``) and
:class:`~density_planner_ros.core.executive.events.SimEventData` (``/sim_events``).

States: ``holding`` (zero velocity, the estimate fixed, waiting for a verified plan made
from it), ``executing``, ``finished`` (goal or collision).

* **Estimates and their ids.** Every estimate that plans are made from -- the one of a
  hold, the one published when a segment starts -- has a unique ``estimate_id``, published
  with its event (``holding``, ``segment_start``). A plan says which one it was made from
  (``PlanInput.planned_from``): that id, not the plan's first state, decides whether it is
  for the current hold or segment. Their noise comes from a generator keyed by (``seed``,
  the estimate's index), so it does not depend on the wall-clock timing of the streamed
  ``/state_estimate`` draws in between: a seed gives the same run under any load.
* **At a hold** a plan is accepted when it was planned from the hold's estimate and (with
  ``require_safe_report``) a certificate with its plan_id certifies the whole plan,
  re-checked here (:func:`~density_planner_ros.core.executive.certificate.certificate_problem`: the
  same plan id, exactly the plan's segments, valid, safe, the total and every running
  total at most the smaller of the report's and this ``threshold``, its frame); plan and
  report must be in ``frame_id`` and fresh (``max_age``, ``future_tolerance``). It then
  runs ``execute_segments`` segments (all if 0) -- ``executing``, then ``segment_start``.
  A plan planned from another estimate is dropped quietly (made for an older hold); one
  that fails a check is refused with a one-line reason (``plan_rejected``); the robot
  keeps holding.
* **On the move** a plan planned from the estimate of the segment being executed, whose
  first segment *is* that segment (same reference states and control: it cannot change
  mid-segment), and that passes the same checks replaces the current plan without a stop
  (``continued``); it may then run ``execute_segments`` segments beyond the current one.
* The robot **holds** when it reaches the end of the segments it may execute before a
  continuation arrived (a new hold with a new estimate), and after an execution error; it
  **finishes** on entering an obstacle (``collision``) or the goal region
  (``goal_reached``).

State estimate: at start-up the true state is drawn around the world's start with the
world's initial uncertainty and the estimate is the start. Afterwards the estimate is the
true state seen through ``estimate_std_scale`` x that error std (a localisation that has
converged), and its published uncertainty says exactly that. While holding the estimate
stays fixed, so the planner and the estimator see one consistent start -- until the robot
at rest is localised again, at doubling times of the hold (not the start-up one): after
``T = relocalize_after x 2^(k-1)`` the ``k``-th new estimate (new ``estimate_id``,
``holding`` re-announced; its noise a draw of its published std) has fused one batch of
measurements per ``relocalize_after`` so far, std ``estimate_std_scale / sqrt(1 + 2^(k-1))``
x the world's initial std, down to ``relocalize_floor``; a planner thus gets ever longer
with each estimate. A hold whose estimate's spread reaches into an obstacle may admit no
safe motion at all: such a new estimate, not a retried search, ends it.

Every event states the session (``session``: random, drawn at start-up unless given): hold
ids count from 1 in each session, so a restarted simulator's holds are told from the old
ones by it.

Nothing malformed stops the session: an error while accepting a plan rejects it, an
error while executing one holds the robot.
"""
from __future__ import annotations

import math
import secrets
from dataclasses import dataclass
from typing import Callable

import numpy as np

from density_planner_ros.core.executive.certificate import (Certificate, certificate_problem,
                                                  frame_problem, one_line, stamp_problem_ns)
from density_planner_ros.core.model.config import ConfigError, SystemConfig
from density_planner_ros.core.executive.events import (NO_OBSTACLE_CLEARANCE, Estimate,
                                             SimEventData)
from density_planner_ros.core.world.geometry import clearance, inside
from density_planner_ros.core.model.defaults import DEFAULT_THRESHOLD
from density_planner_ros.core.model.settings import (future_tolerance_setting, max_age_setting,
                                                     setting, validate_settings)
from density_planner_ros.core.model.systems import TrackingSystem, wrap_angle
from density_planner_ros.core.model.uncertainty import InitialUncertainty
from density_planner_ros.core.world.demo_worlds import World


@dataclass(frozen=True)
class SimulatorSettings:
    """The settings of :class:`SimSession` (the simulator node's parameters)."""

    seed: int = setting(0, "Seed of the true initial error, the disturbance and the "
                        "estimate noise", range=(0, 2**31 - 1), read_only=True)
    publish_rate: float = setting(25.0, "Rate of /odom and /state_estimate",
                                  unit="Hz of simulated time", range=(0.1, 500.0))
    execute_segments: int = setting(1, "Segments of a verified plan executed beyond the "
                                    "current one before the next plan must have arrived "
                                    "(receding horizon); 0 = the whole plan",
                                    range=(0, 1000))
    require_safe_report: bool = setting(True, "Execute a plan only after a safe RiskReport "
                                        "with its plan_id arrives on /safe_risk_report")
    threshold: float = setting(DEFAULT_THRESHOLD, "Risk threshold gamma a report must "
                               "certify the plan for (every running total prefix_upper <= "
                               "min(the report's threshold, this))", range=(0.0, 1.0))
    estimate_noise: bool = setting(True, "Estimate = true state + a draw of the estimate "
                                   "uncertainty (false: exact)")
    estimate_std_scale: float = setting(0.5, "Error std of the state estimate after "
                                        "start-up, as a fraction of the world's initial "
                                        "error std (also its published covariance)",
                                        range=(0.01, 1.0), read_only=True)
    hold_event_period: float = setting(2.0, "Re-publish the holding event this often while "
                                       "holding", unit="s", range=(0.1, 3600.0))
    relocalize_after: float = setting(10.0, "While holding (after start-up), localise the "
                                      "robot at rest again after this long, then after "
                                      "twice, four times, ... as long: a new hold estimate "
                                      "with one batch of measurements per this long "
                                      "(std estimate_std_scale / sqrt(1 + 2^(k-1)) after "
                                      "the k-th); 0 = never", unit="s", range=(0.0, 3600.0))
    relocalize_floor: float = setting(0.1, "Smallest error std of a hold's estimate after "
                                      "re-localising, as a fraction of the world's initial "
                                      "error std", range=(0.01, 1.0), read_only=True)
    start_delay: float = setting(0.0, "Hold at least this long after start-up before "
                                 "executing any plan", unit="s", range=(0.0, 3600.0))
    frame_id: str = setting("map", "Frame of all published poses; plans and reports must "
                            "be in it (an empty frame_id counts as this one)")
    max_age: float = max_age_setting()
    future_tolerance: float = future_tolerance_setting()

    def __post_init__(self) -> None:
        validate_settings(self)


@dataclass(frozen=True)
class PlanInput:
    """A plan offered for execution (``/safe_trajectory``).

    ``problem`` is set when the message could not be read (the plan is then refused with
    that reason); ``states`` (N*L+1, n) and ``controls`` (N, m) are otherwise the
    validated arrays of ``nodes/conversions.trajectory_from_msg``."""

    plan_id: int
    planned_from: int
    states: np.ndarray
    controls: np.ndarray
    steps_per_segment: int
    frame_id: str = ""
    stamp_ns: int = 0
    problem: str = ""


@dataclass(frozen=True)
class StateOut:
    """One publication of ``/odom`` (the true state and the applied control) and
    ``/state_estimate`` (``estimate``: its id is 0 for a stream estimate)."""

    true_state: np.ndarray
    velocity: np.ndarray
    estimate: Estimate


class StepClock:
    """How many simulation steps the wall clock owes: ``rate`` simulated seconds per wall
    second, the fraction of a step carried to the next call, and at most
    ``max_steps`` per call (after a stall the simulation does not jump: 50 steps of the
    car's 0.02 s are 1 s). The simulator node calls :meth:`owed` from a steady-time timer
    and advances its session by the result; simulated time is steps x ``dt``."""

    def __init__(self, dt: float, start_wall: float, max_steps: int = 50):
        self.dt = float(dt)
        self.max_steps = int(max_steps)
        self.last_wall = float(start_wall)
        self.budget = 0.0

    def owed(self, now_wall: float, rate: float) -> int:
        """Steps to advance at wall time ``now_wall`` [s] (``rate`` may change between
        calls: it applies to the wall time since the previous call)."""
        self.budget += (now_wall - self.last_wall) * rate / self.dt
        self.last_wall = now_wall
        steps = int(self.budget)
        self.budget -= steps
        return min(steps, self.max_steps)


class SimSession:
    """The simulator's execution state machine (module doc)."""

    def __init__(self, config: SystemConfig, world: World, settings: SimulatorSettings,
                 clock: Callable[[], int], emit: Callable[[object], None],
                 log: Callable[[str, str], None] | None = None,
                 on_refused: Callable[[str, str], None] | None = None,
                 session: int | None = None) -> None:
        if world.system != config.system:
            raise ConfigError(f"world is for {world.system}, the session runs {config.system}")
        self.config = config
        self.world = world
        self.settings = settings
        self.clock = clock
        self.emit = emit
        self.log = log or (lambda level, text: None)
        self.on_refused = on_refused or (lambda kind, reason: None)
        self.tracker = TrackingSystem(config)
        self.uncertainty = world.uncertainty                 # at start-up
        self.estimate_uncertainty = InitialUncertainty(
            tuple(settings.estimate_std_scale * v for v in self.uncertainty.std),
            self.uncertainty.disturbance_bounds, cut=self.uncertainty.cut,
            disturbance_model=self.uncertainty.disturbance_model)
        self.published_uncertainty = self.uncertainty
        self.rng = np.random.default_rng(settings.seed)            # world, final estimate
        self.rng_stream = np.random.default_rng([settings.seed, 1])  # streamed estimates
        e0, d = self.uncertainty.sample(1, self.rng)
        self.initial_error = e0[0]
        self.disturbance = d[0]
        self.t_start_ns = int(clock())
        #: stated in every event: hold ids count from 1 again in a new session (a restart)
        self.session = int(session) if session is not None else secrets.randbits(63) + 1
        self._id_base = ((self.t_start_ns // 1_000_000) % 2**40) << 20
        self._estimates = 0
        self.estimate = Estimate(self._new_estimate_id(), world.start.copy(),
                                 self.uncertainty)                 # what everyone believes
        self.true_state = self.tracker.state_from_error(e0[0], world.start)
        #: the controller's own state (None without one; set when the first plan starts)
        self.controller_state: np.ndarray | None = None
        self.velocity = np.zeros(config.control_dim)
        self.path: list[np.ndarray] = [self.true_state.copy()]
        self.min_clearance = self._clearance(self.true_state)
        self.mode = "holding"                 # holding | executing | finished
        self.hold_id = 0
        self.hold_reason = "no plan"
        self.executed_segments = 0
        self.plan: PlanInput | None = None     # the plan being executed
        self.plan_id = 0
        self.step = 0
        self.end_step = 0
        self.segment_estimate_id = 0          # estimate_id of the segment being executed
        self.pending: PlanInput | None = None
        self.pending_received_ns = 0
        self.reports: dict[int, Certificate] = {}
        self.report_received_ns: dict[int, int] = {}
        self.sim_time = 0.0
        self.next_publish = 0.0
        self.last_hold_event_ns: int | None = None
        self.hold_since_ns, self.relocalized = 0, 0   # the current hold's start, re-localisations
        self.accepted = 0
        self.outcome: str | None = None

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Publish the start-up state and enter the first hold."""
        self._publish_state()
        self._enter_hold("no plan")

    # ------------------------------------------------------------------ inputs
    def offer_plan(self, plan: PlanInput) -> None:
        """A plan on ``/safe_trajectory``: it replaces any pending one."""
        self.pending = plan
        self.pending_received_ns = int(self.clock())
        self._accept_safely()

    def offer_report(self, cert: Certificate) -> None:
        """A report on ``/safe_risk_report`` (the ten newest are kept, by plan id)."""
        pid = int(cert.plan_id)
        self.reports.pop(pid, None)
        self.reports[pid] = cert
        self.report_received_ns[pid] = int(self.clock())
        while len(self.reports) > 10:
            old = next(iter(self.reports))
            self.reports.pop(old)
            self.report_received_ns.pop(old, None)
        self._accept_safely()

    def advance(self, steps: int) -> None:
        """Let ``steps`` Euler steps of simulated time pass (the robot moves only while
        executing), publish the state at ``publish_rate``, re-announce a hold every
        ``hold_event_period`` and retry a pending plan."""
        for _ in range(max(int(steps), 0)):
            self.sim_time += self.config.dt
            if self.mode == "executing":
                try:
                    self._advance()
                except Exception as exc:  # a plan that cannot be followed: stop, never crash
                    why = f"plan {self.plan_id} could not be executed: {type(exc).__name__}: {exc}"
                    self.log("error", why)
                    self.on_refused("input", why)
                    self._enter_hold("execution error")
        if self.sim_time >= self.next_publish:
            self.next_publish = self.sim_time + 1.0 / self.settings.publish_rate
            self._publish_state()
        now = int(self.clock())
        if self.mode == "holding" and (self.last_hold_event_ns is None or
                                       (now - self.last_hold_event_ns) * 1e-9
                                       >= self.settings.hold_event_period):
            self._hold_event()
        if self.mode == "holding":
            self._maybe_relocalize(now)
        if self.pending is not None:
            self._accept_safely()

    # ------------------------------------------------------------------ acceptance
    def _accept_safely(self) -> None:
        """Accept the pending plan if it may run; an error rejects it (the robot holds)."""
        try:
            self._try_accept()
        except Exception as exc:  # never let a malformed input stop the simulator
            plan = self.pending
            why = f"internal error while accepting it: {type(exc).__name__}: {exc}"
            if plan is not None:
                self._reject(plan, why)
            else:
                self.log("error", why)

    def _try_accept(self) -> None:
        plan = self.pending
        if plan is None or self.mode == "finished":
            return
        if self.mode == "executing":
            return self._try_continue(plan)
        if (int(self.clock()) - self.t_start_ns) * 1e-9 < self.settings.start_delay:
            return
        if plan.problem:
            return self._reject(plan, plan.problem)
        if int(plan.planned_from) != self.estimate.id:
            # made for another hold (an older estimate): ignore quietly, keep holding
            self.pending = None
            self.log("debug", f"plan {plan.plan_id} was planned from estimate "
                              f"{plan.planned_from}, the hold's is {self.estimate.id}")
            return
        allowed = self._certified(plan, self.settings.execute_segments)
        if allowed is None:
            return
        self.plan, self.plan_id = plan, int(plan.plan_id)
        self.step = 0
        self.end_step = allowed * plan.steps_per_segment
        self.mode = "executing"
        self._event("executing", plan_id=self.plan_id, planned_from=int(plan.planned_from),
                    segments=allowed, plan_segments=int(plan.controls.shape[0]))
        self._segment_start()

    def _try_continue(self, plan: PlanInput) -> None:
        """Accept a plan that continues the segment being executed (module doc)."""
        if plan.problem:
            return self._reject(plan, plan.problem)
        if int(plan.planned_from) != self.segment_estimate_id:
            # made for another segment (it arrived too late) or a hold: not this one
            self.pending = None
            self.log("debug", f"plan {plan.plan_id} was planned from estimate "
                              f"{plan.planned_from}, not this segment's "
                              f"{self.segment_estimate_id}")
            return
        cur = self.plan
        L = cur.steps_per_segment
        seg = self.step // L
        k0 = seg * L
        same = (plan.steps_per_segment == L and seg < cur.controls.shape[0]
                and plan.states.shape[0] >= L + 1
                and np.allclose(plan.states[:L + 1], cur.states[k0:k0 + L + 1], atol=1e-6)
                and np.allclose(plan.controls[0], cur.controls[seg], atol=1e-9))
        if not same:
            return self._reject(plan, f"it was planned from segment {seg}'s estimate but its "
                                      f"first segment is not that segment", "input")
        allowed = self._certified(plan, 1 + self.settings.execute_segments)
        if allowed is None:
            return
        from_plan = self.plan_id
        lead = (L - (self.step - k0)) * self.config.dt
        self.plan, self.plan_id = plan, int(plan.plan_id)
        self.step -= k0
        self.end_step = allowed * L
        self._event("continued", plan_id=self.plan_id, from_plan=from_plan,
                    planned_from=int(plan.planned_from), segment=seg, segments=allowed,
                    plan_segments=int(plan.controls.shape[0]), lead_time=lead)

    def _certified(self, plan: PlanInput, limit: int) -> int | None:
        """Segments of ``plan`` that may run (all of them, at most ``limit`` when
        ``execute_segments`` > 0), taking it off ``pending``; None: not (yet) executable.
        The plan's frame and age, and with ``require_safe_report`` its report, re-checked
        (module doc); a failed check rejects the plan."""
        s = self.settings
        segments = int(plan.controls.shape[0])
        why = frame_problem({"plan": plan.frame_id}, s.frame_id)
        if why:
            return self._reject(plan, why, "frame")
        now = int(self.clock())
        why = stamp_problem_ns("plan", plan.stamp_ns, now, s.max_age, s.future_tolerance,
                               self.pending_received_ns)
        if why:
            return self._reject(plan, why, "stale")
        if s.require_safe_report:
            pid = int(plan.plan_id)
            cert = self.reports.get(pid)
            if cert is None:
                return None                 # wait for its certificate
            why = certificate_problem(cert, plan_id=pid, segments=segments,
                                      threshold=s.threshold, frame_id=s.frame_id)
            if why:
                return self._reject(plan, f"report does not certify it: {why}", "certificate")
            why = stamp_problem_ns("its report", cert.stamp_ns, now, s.max_age,
                                   s.future_tolerance, self.report_received_ns.get(pid))
            if why:
                return self._reject(plan, why, "stale")
        self.pending = None
        self.accepted += 1
        return min(segments, limit) if s.execute_segments > 0 else segments

    def _reject(self, plan: PlanInput, reason: str, kind: str = "input") -> None:
        self.pending = None
        reason = one_line(reason)
        self.log("warning", f"plan {plan.plan_id} rejected: {reason}")
        self.on_refused(kind, f"plan {plan.plan_id}: {reason}")
        self._event("plan_rejected", plan_id=int(plan.plan_id), reason=reason, refusal=kind)

    # ------------------------------------------------------------------ execution
    def _segment_start(self) -> None:
        """A segment begins: a fresh estimate (with a new id) for the plan that continues
        it; at the first segment of a plan accepted at a hold it is the hold's estimate."""
        if self.step > 0:
            self.published_uncertainty = self.estimate_uncertainty
            self.estimate = self._planning_estimate()
        else:
            self.estimate = Estimate(self._new_estimate_id(), self.estimate.state,
                                     self.published_uncertainty)
        self.segment_estimate_id = self.estimate.id
        self._publish_state(self.estimate)
        L = self.plan.steps_per_segment
        self._event("segment_start", plan_id=self.plan_id, segment=self.step // L,
                    estimate=self.estimate, verified_segments=self.end_step // L,
                    executed_segments=self.executed_segments)

    def _advance(self) -> None:
        plan = self.plan
        k, L = self.step, plan.steps_per_segment
        seg = min(k // L, plan.controls.shape[0] - 1)
        if self.controller_state is None:        # the actuators of a lagged controller
            self.controller_state = self.tracker.controller_state(self.initial_error,
                                                                  plan.controls[seg])
        self.true_state, self.controller_state, u = self.tracker.closed_loop_step(
            self.true_state, self.controller_state, plan.states[k], plan.controls[seg],
            self.disturbance)
        self.true_state[-1] = wrap_angle(self.true_state[-1])
        self.velocity = u
        self.step += 1
        self.path.append(self.true_state.copy())
        pos = self.true_state[:self.config.position_dim]
        if self.world.obstacles or self.world.occupancy is not None:
            self.min_clearance = min(self.min_clearance, self._clearance(self.true_state))
            hit = inside(pos, self.world.obstacles)
            if np.any(hit):
                i = int(np.flatnonzero(hit)[0])
                return self._finish("collision", obstacle=i, position=tuple(pos.tolist()))
            grid = self.world.occupancy
            if grid is not None and grid.collides(pos, self.world.footprint_radius):
                # the grid is the obstacle after the circles, as in the estimators
                return self._finish("collision", obstacle=len(self.world.obstacles),
                                    position=tuple(pos.tolist()))
        dist = float(np.linalg.norm(pos - self.world.goal))
        if dist <= self.world.goal_tolerance:
            return self._finish("goal_reached", position=tuple(pos.tolist()), distance=dist)
        if self.step % L == 0:
            self.executed_segments += 1
            self._event("segment_done", plan_id=self.plan_id, segment=self.step // L - 1,
                        executed_segments=self.executed_segments,
                        min_clearance=self.min_clearance)
        if self.step >= self.end_step:
            reason = ("end of plan" if self.step >= plan.controls.shape[0] * L
                      else "end of verified segments")
            self._enter_hold(reason)
        elif self.step % L == 0:
            self._segment_start()

    def _enter_hold(self, reason: str) -> None:
        self.mode = "holding"
        self.velocity = np.zeros(self.config.control_dim)
        self.hold_id += 1
        self.hold_reason = reason
        self.hold_since_ns, self.relocalized = int(self.clock()), 0
        self.segment_estimate_id = 0
        if self.hold_id > 1:
            self.published_uncertainty = self.estimate_uncertainty
            self.estimate = self._planning_estimate()
        self._publish_state()
        self._hold_event()

    def _maybe_relocalize(self, now: int) -> None:
        """The hold's next estimate at ``relocalize_after x 2^k`` at rest (module doc),
        until its std reaches ``relocalize_floor``."""
        s, k = self.settings, self.relocalized + 1
        if (s.relocalize_after <= 0 or self.hold_id <= 1
                or (now - self.hold_since_ns) * 1e-9 < s.relocalize_after * 2 ** (k - 1)):
            return
        scale = max(s.relocalize_floor, s.estimate_std_scale / math.sqrt(1 + 2 ** (k - 1)))
        last = max(s.relocalize_floor, s.estimate_std_scale / math.sqrt(1 + 2 ** (k - 2))
                   if k > 1 else s.estimate_std_scale)
        if scale >= last:
            return                      # at the floor: the estimate stays
        self.relocalized = k
        self.published_uncertainty = InitialUncertainty(
            tuple(scale * v for v in self.uncertainty.std), self.uncertainty.disturbance_bounds,
            cut=self.uncertainty.cut, disturbance_model=self.uncertainty.disturbance_model)
        self.estimate = self._planning_estimate(self.published_uncertainty)
        self.log("info", f"hold {self.hold_id}: re-localised at rest ({k}), a new estimate "
                         f"with {scale:g} x the initial error std")
        self._publish_state()
        self._hold_event()

    def _hold_event(self) -> None:
        self.last_hold_event_ns = int(self.clock())
        self._event("holding", reason=self.hold_reason, estimate=self.estimate,
                    executed_segments=self.executed_segments)

    def _finish(self, kind: str, **fields) -> None:
        self.mode = "finished"
        self.outcome = kind
        self.velocity = np.zeros(self.config.control_dim)
        self.estimate = Estimate(0, self._draw_estimate(self.rng), self.published_uncertainty)
        self._publish_state()
        self._event(kind, executed_segments=self.executed_segments,
                    min_clearance=self.min_clearance, path_length=self.path_length(),
                    **fields)
        self.log("info", f"{kind} at t = {self.sim_time:.2f} s: {fields}")

    # ------------------------------------------------------------------ outputs
    def _publish_state(self, estimate: Estimate | None = None) -> None:
        """/odom and /state_estimate: ``estimate``, the hold's fixed one, or a fresh draw."""
        if estimate is None:
            if self.mode == "executing":
                estimate = Estimate(0, self._draw_estimate(self.rng_stream),
                                    self.published_uncertainty)
            else:
                estimate = self.estimate
        self.emit(StateOut(self.true_state.copy(), np.asarray(self.velocity, float).copy(),
                           estimate))

    def _draw_estimate(self, rng: np.random.Generator,
                       uncertainty: InitialUncertainty | None = None) -> np.ndarray:
        """The true state seen through ``uncertainty`` (by default the estimate
        uncertainty; exact without noise)."""
        if not self.settings.estimate_noise:
            return self.true_state.copy()
        return noisy_estimate(self.config, self.true_state,
                              uncertainty or self.estimate_uncertainty, rng)

    def _event(self, kind: str, **fields) -> None:
        self.emit(SimEventData(kind, hold_id=self.hold_id, session=self.session,
                               sim_time=self.sim_time, **fields))

    def _planning_estimate(self, uncertainty: InitialUncertainty | None = None) -> Estimate:
        """A new estimate that plans are made from (a hold's, a segment start's), with
        ``uncertainty`` (by default the estimate uncertainty). Its noise is drawn from a
        generator of its own, keyed by (seed, its index), so a run's estimates do not
        depend on how many streamed ones the timing put in between: the same seed and
        plans give the same estimates under any load."""
        eid = self._new_estimate_id()
        rng = np.random.default_rng([self.settings.seed, 2, self._estimates])
        unc = uncertainty or self.estimate_uncertainty
        return Estimate(eid, self._draw_estimate(rng, unc), unc)

    def _new_estimate_id(self) -> int:
        self._estimates += 1
        return self._id_base + self._estimates

    def _clearance(self, state: np.ndarray) -> float:
        """Distance to the nearest circle or (with the footprint) grid cell; the grid's is
        :meth:`OccupancyMap.clearance`, accurate to about a cell."""
        pos = state[:self.config.position_dim]
        out = NO_OBSTACLE_CLEARANCE
        if self.world.obstacles:
            out = float(clearance(pos, self.world.obstacles))
        if self.world.occupancy is not None:
            out = min(out, float(self.world.occupancy.clearance(pos[None])[0])
                      - self.world.footprint_radius)
        return out

    def path_length(self) -> float:
        p = self.config.position_dim
        pts = np.asarray(self.path)[:, :p]
        return float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1))) if len(pts) > 1 \
            else 0.0

    def diagnostics(self) -> dict:
        return {"mode": self.mode, "session": self.session, "hold_id": self.hold_id,
                "plan_id": self.plan_id,
                "estimate_id": self.estimate.id, "relocalized": self.relocalized,
                "executed_segments": self.executed_segments, "sim_time_s": self.sim_time,
                "pending_plan": "" if self.pending is None else self.pending.plan_id,
                "threshold": self.settings.threshold, "min_clearance_m": self.min_clearance}


def noisy_estimate(config: SystemConfig, true_state: np.ndarray,
                   uncertainty: InitialUncertainty, rng: np.random.Generator) -> np.ndarray:
    """An estimate x_hat of ``true_state`` whose tracking error error(true, x_hat) is a draw
    of ``uncertainty``'s error distribution: planning from x_hat with that uncertainty is
    exact."""
    e, _ = uncertainty.sample(1, rng)
    q = np.asarray(true_state, dtype=float)
    th = q[-1]
    c, s = math.cos(th), math.sin(th)
    est = q.copy()
    est[0] = q[0] + c * e[0, 0] - s * e[0, 1]
    est[1] = q[1] + s * e[0, 0] + c * e[0, 1]
    if config.state_dim == 4:
        est[2] = q[2] + e[0, 2]
    est[-1] = wrap_angle(th + e[0, config.state_dim - 1])   # the heading error
    return est
