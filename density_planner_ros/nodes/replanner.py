"""replanner: Algorithm 1 (perturb, re-verify, re-plan) over the ROS services.

Runs :class:`density_planner_ros.core.replanner.Replanner` with a risk checker that calls
``/estimate_risk`` and a planner that calls ``/plan_reference``. Both are asynchronous
calls awaited from a worker thread with a bounded timeout (never from a callback); a
timeout or failure counts as an unsafe candidate or a failed plan.

Receding horizon, on the move: when a segment starts (``/sim_events`` ``segment_start``,
with the estimate at that instant) the plan is prepared again from that estimate, with the
estimate's covariance as the initial uncertainty (its mean: the estimate's tracking error
to the segment's reference start): Algorithm 1 over the segment being executed (frozen:
it can no longer change, it is re-checked) followed by the rest of the current plan, which
is perturbed and re-planned where the new estimate makes it unsafe. The result arrives
while the segment runs (``continuation_time`` bounds the work), so the robot moves on
without stopping; if it does not, the robot holds at the end of its verified segments.
Whenever the simulator holds the robot (``holding``: after start-up, or when a
continuation came too late or was infeasible), the loop plans from that hold's estimate. A
reference on ``/reference_trajectory`` that starts at that estimate and has the planned
number of segments is used as the first plan (``use_reference``). Only verified plans are published:
``/safe_trajectory`` (latched) and its RiskReport on ``/safe_risk_report`` (latched, same
plan_id; ``reason`` carries Algorithm 1's summary). ``/replanner/status`` (std_msgs/String
with one JSON object, reliable + transient local, depth 20) reports every run, feasible or not.

What it refuses (issue 15): an unusable /scenario (another system or frame, a bad
obstacle, too many) drops the world: nothing is planned, and a run that was under way is
not published, until a usable one arrives. State estimates and references in another frame
than ``frame_id`` (empty = ``frame_id``), and stale or future estimates (``max_age``,
``future_tolerance``), are not used. A /sim_events message that is not a JSON object with
the fields its event needs (an integer ``hold_id``, a finite ``estimate`` of the state's
length, ...) is ignored with a warning and counted. Every /estimate_risk reply is
re-checked before a plan is published (``conversions.certificate_problem``: its plan id,
segment count, valid, safe, total and running totals against ``threshold``, frame). The
worker runs each loop under a guard, and ``/diagnostics`` (every ``diagnostics_period``)
says whether it is alive, what it is doing and what was refused.
"""
from __future__ import annotations

import json
import math
import threading
import time
from collections import deque
from typing import TYPE_CHECKING

import numpy as np
from rclpy.node import Node
from std_msgs.msg import String

from density_planner_msgs.msg import ReferenceTrajectory, RiskReport, Scenario
from density_planner_msgs.srv import EstimateRisk, PlanReference
from density_planner_ros.core.config import ConfigError, load_system_config
from density_planner_ros.core.nlp_planner import PlanResult
from density_planner_ros.core.risk import RiskResult
from density_planner_ros.core.scenario import RiskScenario
from density_planner_ros.core.systems import TrackingSystem, same_state
from density_planner_ros.core.world import World
from density_planner_ros.nodes import conversions as cv
from density_planner_ros.nodes.common import (EVENTS, LATCHED, STREAM, Health, declare,
                                              declare_diagnostics_period, declare_freshness,
                                              declare_system, event_json, follow_parameters,
                                              run_node)
from nav_msgs.msg import Odometry

if TYPE_CHECKING:
    from density_planner_ros.core.replanner import ReplanResult


class ReplannerNode(Node):
    def __init__(self) -> None:
        super().__init__("replanner")
        self.system_name = declare_system(self)
        self.threshold = declare(self, "threshold", 1e-4, "Risk threshold gamma a verified "
                                 "plan must meet", low=0.0, high=1.0)
        self.budget = declare(self, "budget", "total", "total: the prefix 0..j must have risk "
                              "<= gamma; per_segment: each segment (paper's literal rule)",
                              choices=("total", "per_segment"))
        self.segments = declare(self, "segments", 8, "Horizon of the first plan [segments]; "
                                "later plans use segments - executed segments (at least "
                                "what the goal distance needs at 75% of the top speed); "
                                "0: from the distance at nominal_speed", low=0, high=1000)
        self.min_segments = declare(self, "min_segments", 1, "Shortest plan [segments]",
                                    low=1, high=1000)
        self.max_segments = declare(self, "max_segments", 20, "Longest plan [segments]",
                                    low=1, high=1000)
        self.nominal_speed = declare(self, "nominal_speed", 0.75, "Speed that sizes the "
                                     "horizon from the distance to the goal when segments = 0 "
                                     "[m/s]", low=0.01, high=100.0)
        self.steps = declare(self, "steps_per_segment", 50, "Euler steps per segment",
                             low=1, high=50, read_only=True)
        self.goal_tolerance_scale = declare(self, "goal_tolerance_scale", 0.5, "Plans must end "
                                            "within this x the scenario's goal_tolerance "
                                            "(also sent to the NLP)", low=0.01, high=1.0)
        # perturbation search: 0 / "" = the core's default (PerturbationSearch)
        self.search_range_fraction = declare(self, "search_range_fraction", 0.0, "Perturbation "
                                             "range per control as a fraction of its span; "
                                             "0 = core default", low=0.0, high=1.0)
        self.search_steps = declare(self, "search_steps", 0, "Perturbation grid steps per "
                                    "side and control; 0 = core default", low=0, high=50)
        self.search_order = declare(self, "search_order", "", "Candidate order (rays | "
                                    "nearest); empty = core default")
        self.search_max_candidates = declare(self, "search_max_candidates", 0, "Candidates "
                                             "risk-checked per unsafe segment and window; "
                                             "0 = core default", low=0, high=100000)
        self.search_max_window = declare(self, "search_max_window", 0, "Most consecutive "
                                         "segments perturbed together; 0 = core default",
                                         low=0, high=10)
        self.max_nlp_calls = declare(self, "max_nlp_calls", 20, "NLP solves per run", low=1,
                                     high=100000)
        self.max_risk_calls = declare(self, "max_risk_calls", 400, "Risk checks per run",
                                      low=1, high=1000000)
        self.max_time = declare(self, "max_time", 120.0, "Wall-time budget of one run [s]",
                                low=0.1, high=86400.0)
        self.risk_timeout = declare(self, "risk_timeout", 5.0, "Timeout of one "
                                    "/estimate_risk call [s] (timeout = unsafe)", low=0.1,
                                    high=3600.0)
        self.plan_timeout = declare(self, "plan_timeout", 15.0, "Timeout of one "
                                    "/plan_reference call [s] (timeout = plan failed)",
                                    low=0.1, high=3600.0)
        self.use_reference = declare(self, "use_reference", True, "Start Algorithm 1 from a "
                                     "/reference_trajectory that starts at the hold's estimate")
        self.reference_wait = declare(self, "reference_wait", 2.0, "At the first hold, wait this "
                                      "long for such a reference before planning one [s]", low=0.0, high=60.0)
        self.max_attempts = declare(self, "max_attempts", 3, "Runs per hold (each with one "
                                    "segment more) before pausing", low=1, high=100)
        self.retry_after = declare(self, "retry_after", 3.0, "After a hold's runs found no "
                                   "verified plan (e.g. a service was down), try that hold "
                                   "again after this long [s]", low=0.1, high=3600.0)
        self.continue_on_move = declare(self, "continue_on_move", True, "At each segment start, "
                                        "prepare the next plan from the new estimate while "
                                        "the segment runs (false: plan only at holds)")
        self.continuation_time = declare(self, "continuation_time", 0.6, "Wall-time budget of "
                                         "one on-the-move run [s]; keep it below the segment "
                                         "duration", low=0.05, high=3600.0)
        self.resend_after = declare(self, "resend_after", 5.0, "Re-publish the last verified "
                                    "plan if the robot still holds for it after this long [s]",
                                    low=0.1, high=3600.0)
        self.frame_id = declare(self, "frame_id", "map", "Frame of the published plans; the "
                                "scenario, estimates, references and risk reports must be in "
                                "it (an empty frame_id counts as this one)")
        declare_freshness(self)
        self.diagnostics_period = declare_diagnostics_period(self)
        follow_parameters(self)

        from density_planner_ros.core.replanner import (PerturbationSearch, Replanner,
                                                        ReplannerSettings)
        self.config = load_system_config(self.system_name)
        self.tracker = TrackingSystem(self.config)
        self._settings_cls, self._search_cls, self._replanner_cls = (
            ReplannerSettings, PerturbationSearch, Replanner)
        self._settings_for(0.3)  # validate the parameters now, not at the first hold

        self.lock = threading.Lock()
        self.wake = threading.Event()
        self.stop = threading.Event()
        self.world: World | None = None
        self.estimates: deque[Odometry] = deque(maxlen=100)    # the latest ~4 s
        self.reference: ReferenceTrajectory | None = None
        self.hold: dict | None = None           # latest holding event while the robot holds
        self.moving: dict | None = None         # latest segment_start event while it moves
        self.done_segment: tuple[int, int] = (0, -1)   # last (plan_id, index) continued
        self.plans: dict[int, tuple[np.ndarray, np.ndarray]] = {}   # published, by plan_id
        self.finished: str | None = None
        self.done_hold = 0                      # last hold id a plan was published for
        self.retry_at: dict[int, float] = {}    # hold id -> when to try it again
        self.deadline = math.inf                # of the current run's service calls
        #: (hold id, when, plan, report, the world it was verified for)
        self.last_published: tuple[int, float, ReferenceTrajectory, RiskReport, World] | None \
            = None
        self.plan_counter = 0
        self.checks: dict[bytes, tuple[RiskResult, RiskReport, int]] = {}
        self.request_counter = 0                # plan ids of /estimate_risk requests
        self.world_problem: str | None = None   # why the latest /scenario is unusable
        self.run_world: World | None = None     # the world of the run under way
        self.heartbeat = time.monotonic()       # the worker's last loop
        self.job = ""                           # what the worker is doing
        self.job_since = time.monotonic()
        self.runs = 0
        self.health = Health(self, "algorithm 1", self.diagnostics_period,
                             values=self._diagnostic_values,
                             worker=lambda: self.worker.is_alive(), queue=self._pending_jobs)

        self.pub_traj = self.create_publisher(ReferenceTrajectory, "/safe_trajectory", LATCHED)
        self.pub_report = self.create_publisher(RiskReport, "/safe_risk_report", LATCHED)
        self.pub_status = self.create_publisher(String, "/replanner/status", EVENTS)
        self.create_subscription(Scenario, "/scenario", self._on_scenario, LATCHED)
        self.create_subscription(Odometry, "/state_estimate", self._on_estimate, STREAM)
        self.create_subscription(ReferenceTrajectory, "/reference_trajectory",
                                 self._on_reference, LATCHED)
        self.create_subscription(String, "/sim_events", self._on_event, EVENTS)
        self.risk_client = self.create_client(EstimateRisk, "/estimate_risk")
        self.plan_client = self.create_client(PlanReference, "/plan_reference")
        self.worker = threading.Thread(target=self._work, name="algorithm1", daemon=True)
        self.worker.start()
        self.get_logger().info(f"{self.system_name} replanner ready (threshold "
                               f"{self.threshold:g}, budget {self.budget})")

    def close(self) -> None:
        """Stop the worker (pending service waits end within 0.1 s) and join it."""
        self.stop.set()
        self.wake.set()
        self.worker.join(timeout=10.0)

    # ------------------------------------------------------------------ callbacks
    def _on_scenario(self, msg: Scenario) -> None:
        """A usable world replaces the current one; an unusable one drops it (nothing is
        planned against the previous world)."""
        try:
            why = cv.frame_problem({"scenario": msg.header.frame_id}, self.frame_id)
            if why:
                raise ConfigError(why)
            world = cv.world_from_msg(msg, self.config)
        except ConfigError as exc:
            with self.lock:
                self.world, self.world_problem = None, " ".join(str(exc).split())
            self.health.refused("scenario", f"unusable /scenario: {exc}")
            self.get_logger().error(f"unusable scenario, nothing is planned until a usable "
                                    f"one arrives: {exc}")
            return
        with self.lock:
            self.world, self.world_problem = world, None
        self.wake.set()

    def _on_estimate(self, msg: Odometry) -> None:
        why = cv.frame_problem({"state estimate": msg.header.frame_id}, self.frame_id)
        kind = "frame"
        if why is None:
            kind, why = "stale", cv.stamp_problem(
                "state estimate", msg.header.stamp, self.get_clock().now().nanoseconds,
                self.max_age, self.future_tolerance)
        if why:
            self.health.refused(kind, why)
            self.get_logger().warning(f"ignoring /state_estimate: {why}",
                                      throttle_duration_sec=5.0)
            return
        with self.lock:
            self.estimates.append(msg)

    def _on_reference(self, msg: ReferenceTrajectory) -> None:
        why = cv.frame_problem({"reference": msg.header.frame_id}, self.frame_id)
        if why:
            self.health.refused("frame", why)
            self.get_logger().warning(f"ignoring /reference_trajectory: {why}")
            return
        with self.lock:
            self.reference = msg
        self.wake.set()

    def _on_event(self, msg: String) -> None:
        ev, why = self._parse_event(msg.data)
        if ev is None:
            self.health.refused("event", f"/sim_events: {why}")
            self.get_logger().warning(f"ignoring /sim_events message: {why}",
                                      throttle_duration_sec=1.0)
            return
        kind = ev["event"]
        with self.lock:
            if kind == "holding":
                self.hold, self.moving = ev, None
            elif kind == "executing":
                self.hold = None
            elif kind == "segment_start":
                self.moving = ev
            elif kind in ("goal_reached", "collision"):
                self.hold = self.moving = None
                self.finished = kind
        self.wake.set()

    def _parse_event(self, data: str) -> tuple[dict | None, str]:
        """A /sim_events payload as a dict with the fields its event needs, or (None, why)."""
        try:
            ev = json.loads(data)
        except Exception as exc:  # not JSON, too deep, ...
            return None, f"not JSON ({type(exc).__name__})"
        if not isinstance(ev, dict):
            return None, f"not a JSON object but a {type(ev).__name__}"
        kind = ev.get("event")
        if not isinstance(kind, str):
            return None, "no string 'event' field"
        need = {"holding": ("hold_id",), "segment_start": ("plan_id", "index")}.get(kind, ())
        for name in need:
            v = ev.get(name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 0):
                return None, f"{kind} event: {name} must be an integer >= 0, got {v!r:.40}"
        v = ev.get("executed_segments", 0)
        if kind == "holding" and not (isinstance(v, int) and not isinstance(v, bool) and v >= 0):
            return None, f"holding event: executed_segments must be an integer >= 0, got {v!r:.40}"
        if need:
            est = ev.get("estimate")
            ok = (isinstance(est, list) and len(est) == self.config.state_dim
                  and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                          and math.isfinite(x) for x in est))
            if not ok:
                return None, (f"{kind} event: estimate must be {self.config.state_dim} finite "
                              f"numbers, got {est!r:.60}")
        return ev, ""

    # ------------------------------------------------------------------ worker
    def _work(self) -> None:
        """The worker loop; one loop never ends it (an error is reported and counted)."""
        while not self._stopping():
            self.heartbeat = time.monotonic()
            try:
                self._work_once()
            except Exception as exc:  # never let the worker die silently
                if self._stopping():
                    break
                why = f"worker loop: {type(exc).__name__}: {exc}"
                self.health.refused("input", why)
                self.get_logger().error(why)
                self._status("error", reason=why)
                time.sleep(0.1)
            finally:
                self.job = ""

    def _work_once(self) -> None:
        self.wake.wait(timeout=0.5)
        self.wake.clear()
        if self._stopping():
            return
        with self.lock:
            hold, moving, world, finished = self.hold, self.moving, self.world, self.finished
        if finished or world is None:
            return
        if hold is None:
            if moving is not None and self.continue_on_move:
                self._job("continuation")
                self._guarded(lambda: self._continue(moving, world), "continuation")
            return
        hid = int(hold["hold_id"])
        if hid <= self.done_hold:
            self._maybe_resend(hid, world)
            return
        if time.monotonic() < self.retry_at.get(hid, 0.0):
            return
        self._job(f"hold {hid}")
        self._guarded(lambda: self._plan_for_hold(hold, world), f"hold {hid}", hold_id=hid)
        with self.lock:
            same_world = self.world is world
        if hid > self.done_hold and same_world:   # no plan: the hold is tried again later
            self.retry_at = {hid: time.monotonic() + self.retry_after}

    def _job(self, what: str) -> None:
        self.job, self.job_since = what, time.monotonic()

    def _pending_jobs(self) -> int:
        with self.lock:
            hold, moving = self.hold, self.moving
        if hold is not None:
            return int(int(hold["hold_id"]) > self.done_hold)
        return int(moving is not None and self.continue_on_move
                   and (int(moving["plan_id"]), int(moving["index"])) > self.done_segment)

    def _diagnostic_values(self) -> dict:
        with self.lock:
            world, problem, hold = self.world, self.world_problem, self.hold
        now = time.monotonic()
        return {"world": "unusable" if problem else "none" if world is None else "ok",
                "world_problem": problem or "", "job": self.job,
                "job_running_s": now - self.job_since if self.job else None,
                "worker_loop_age_s": now - self.heartbeat, "runs": self.runs,
                "hold_id": "" if hold is None else hold["hold_id"],
                "done_hold": self.done_hold, "finished": self.finished or ""}

    def _guarded(self, job, what: str, **fields) -> None:
        """Run one job of the worker; an exception is reported, never fatal."""
        try:
            job()
        except Exception as exc:  # never let the worker die silently
            if self._stopping():
                return
            why = str(exc) if isinstance(exc, ConfigError) else f"{type(exc).__name__}: {exc}"
            self._status("error", reason=f"{what}: {why}", **fields)
            self.get_logger().error(f"{what}: {why}")

    def _maybe_resend(self, hid: int, world: World) -> None:
        """Re-publish the last plan for this hold (and world), stamped now: the hold's
        estimate and the world it was verified for are unchanged, so is its certificate."""
        last = self.last_published
        if last is None or last[0] != hid or time.monotonic() - last[1] < self.resend_after:
            return
        if last[4] is not world:
            return
        stamp = self.get_clock().now().to_msg()
        last[2].header.stamp = last[3].header.stamp = stamp
        if not (self._publish_safely(self.pub_report, last[3])
                and self._publish_safely(self.pub_traj, last[2])):
            return
        self.last_published = (hid, time.monotonic(), last[2], last[3], world)
        self.get_logger().info(f"re-published plan {last[2].plan_id} for hold {hid}")

    def _plan_for_hold(self, hold: dict, world: World) -> None:
        hid = int(hold["hold_id"])
        start = np.asarray(hold["estimate"], dtype=float)
        if start.shape != (self.config.state_dim,) or not np.all(np.isfinite(start)):
            raise ConfigError(f"hold {hid} carries a malformed estimate")
        est = self._estimate_at(start, timeout=3.0)
        if est is None:
            raise ConfigError(f"no /state_estimate at the hold's state for hold {hid}")
        uncertainty = cv.uncertainty_from_odometry(est, self.config)
        executed = int(hold.get("executed_segments", 0))
        n = self._horizon(start, world, executed)
        tol = self.goal_tolerance_scale * world.goal_tolerance
        for attempt in range(self.max_attempts):
            if self._stopping() or self._hold_changed(hid):
                return
            segs = min(n + attempt, self.max_segments)
            # a reference is published for a new scenario: wait for it only at the start
            initial = (self._initial_plan(start, segs, wait=executed == 0) if attempt == 0
                       else None)
            result, summary = self._algorithm1(start, world, uncertainty, segs, tol, initial)
            summary.update(hold_id=hid, attempt=attempt + 1, used_reference=initial is not None)
            if self._deliver(hid, result, summary):
                self.done_hold = max(self.done_hold, hid)
                return
            self.get_logger().warning(f"hold {hid} attempt {attempt + 1}: {summary['reason']}")
        if not self._stopping():
            self.get_logger().error(f"hold {hid}: no verified plan; the robot keeps holding "
                                    f"(trying again in {self.retry_after:g} s)")

    def _continue(self, ev: dict, world: World) -> None:
        """The plan that continues the segment just started (see the module doc)."""
        key = (int(ev.get("plan_id", 0)), int(ev.get("index", -1)))
        if key <= self.done_segment:      # plan ids grow: (plan_id, index) orders the events
            return
        self.done_segment = key
        pid, idx = key
        plan = self.plans.get(pid)
        if plan is None:
            return                  # not ours (e.g. published before a restart)
        states, controls = plan
        N, L = controls.shape[0], self.steps
        if not 0 <= idx < N - 1:
            return                  # the last segment: nothing follows it
        start = states[idx * L]
        est_state = np.asarray(ev.get("estimate", ()), dtype=float)
        if est_state.shape != (self.config.state_dim,) or not np.all(np.isfinite(est_state)):
            raise ConfigError(f"segment_start of plan {pid} carries a malformed estimate")
        est = self._estimate_at(est_state, timeout=0.2)
        if est is None:
            raise ConfigError(f"no /state_estimate at the start of segment {idx} of plan {pid}")
        mean = cv.estimate_mean_error(self.config, est_state, start)
        uncertainty = cv.uncertainty_from_odometry(est, self.config, mean=mean)
        initial = PlanResult(True, "solved", f"plan {pid} from segment {idx}",
                             states[idx * L:], controls[idx:], 0.0, 0.0, 0, True)
        tol = self.goal_tolerance_scale * world.goal_tolerance
        result, summary = self._algorithm1(start, world, uncertainty, N - idx, tol, initial,
                                           max_time=self.continuation_time, frozen=1)
        summary.update(continues=pid, segment=idx, mean_error=mean.tolist())
        if self._deliver(None, result, summary):
            return
        self.get_logger().warning(f"plan {pid} segment {idx}: no continuation "
                                  f"({summary['reason']}); the robot will hold at its end")

    def _algorithm1(self, start: np.ndarray, world: World, uncertainty, segments: int,
                    tol: float, initial: PlanResult | None, *, max_time: float | None = None,
                    frozen: int = 0) -> tuple["ReplanResult", dict]:
        """One Algorithm 1 run through the services: its result and the fields every status
        of it carries. ``max_time`` also bounds each service call of the run."""
        replanner = self._replanner_cls(self.config, self._check, self._planner(tol, world),
                                        self._settings_for(tol, max_time))
        self.checks.clear()
        self.run_world = world
        self.runs += 1
        t0 = time.perf_counter()
        if max_time is not None:
            self.deadline = time.monotonic() + max_time
        try:
            result = replanner.run(start, world.goal, world.obstacles, uncertainty, segments,
                                   self.steps, initial_plan=initial, frozen=frozen)
        finally:
            self.deadline = math.inf
        return result, dict(segments=segments, feasible=result.feasible, reason=result.reason,
                            total_risk=result.total_risk, segment_risks=result.segment_risks,
                            perturbed=result.perturbed, nlp_calls=result.nlp_calls,
                            risk_calls=result.risk_calls, time_s=time.perf_counter() - t0,
                            best_candidate_risk=result.best_candidate_risk)

    def _deliver(self, hid: int | None, result: "ReplanResult", summary: dict) -> bool:
        """Publish a feasible result whose final whole-plan check confirms it (True);
        otherwise report the run as infeasible, with the reason in ``summary``."""
        if result.feasible:
            report, why = self._final_report(result)
            with self.lock:
                if self.world is not self.run_world:
                    report, why = None, ("the world changed during the run (" + (
                        f"unusable /scenario: {self.world_problem}" if self.world_problem
                        else "a new /scenario") + ")")
            if report is not None and report.safe:
                self._publish(hid, result, report, summary)
                return True
            summary.update(feasible=False,
                           reason=f"final whole-plan check did not confirm the plan: {why}")
        self._status("infeasible", **summary)
        return False

    def _horizon(self, start: np.ndarray, world: World, executed: int) -> int:
        """Segments of the next plan.

        ``segments`` > 0: a shrinking horizon, ``segments - executed`` but never fewer than
        the goal needs at 75 % of the top speed; ``segments`` = 0: the distance to the goal
        at ``nominal_speed``. Always within ``min_segments..max_segments``.
        """
        dist = float(np.linalg.norm(start[:self.config.position_dim] - world.goal))
        seg_time = self.steps * self.config.dt
        if self.segments > 0:
            floor = math.ceil(dist / (0.75 * self.config.control_high[0] * seg_time) - 1e-9)
            n = max(self.segments - executed, floor)
        else:
            n = math.ceil(dist / (self.nominal_speed * seg_time) - 1e-9)
        return int(min(max(n, self.min_segments), self.max_segments))

    def _hold_changed(self, hid: int) -> bool:
        with self.lock:
            return self.finished is not None or self.hold is None or \
                int(self.hold["hold_id"]) != hid

    def _estimate_at(self, state: np.ndarray, timeout: float) -> Odometry | None:
        """The recent /state_estimate at exactly ``state`` (its covariance is what counts)."""
        deadline = time.monotonic() + timeout
        while not self._stopping():
            with self.lock:
                recent = list(self.estimates)
            for msg in reversed(recent):
                try:
                    q = cv.state_from_odometry(msg, self.config)
                except ConfigError:
                    continue
                if same_state(q, state):
                    return msg
            if time.monotonic() > deadline:
                return None
            time.sleep(0.02)
        return None

    def _initial_plan(self, start: np.ndarray, segments: int, wait: bool) -> PlanResult | None:
        if not self.use_reference:
            return None
        deadline = time.monotonic() + (self.reference_wait if wait else 0.0)
        while not self._stopping():
            with self.lock:
                msg = self.reference
            if msg is not None:
                try:
                    states, controls, L = cv.trajectory_from_msg(msg, self.config)
                    if (L == self.steps and controls.shape[0] == segments
                            and same_state(states[0], start)):
                        return PlanResult(True, "solved", f"reference {msg.plan_id}",
                                          states, controls, 0.0, 0.0, 0, True)
                except ConfigError:
                    pass
            if time.monotonic() >= deadline:
                return None
            time.sleep(0.05)
        return None

    def _settings_for(self, tol: float, max_time: float | None = None):
        given = {"range_fraction": self.search_range_fraction, "steps": self.search_steps,
                 "order": self.search_order, "max_candidates": self.search_max_candidates,
                 "max_window": self.search_max_window}
        fields = getattr(self._search_cls, "__dataclass_fields__", {})
        search = self._search_cls(**{k: v for k, v in given.items() if v and k in fields})
        return self._settings_cls(threshold=self.threshold, budget=self.budget, search=search,
                                  max_nlp_calls=self.max_nlp_calls,
                                  max_risk_calls=self.max_risk_calls,
                                  max_time_s=self.max_time if max_time is None else max_time,
                                  goal_tolerance=tol)

    # ------------------------------------------------------------------ service adapters
    def _call(self, client, request, timeout: float):
        """call_async + wait from this worker thread; None on timeout, failure or stop."""
        deadline = min(time.monotonic() + timeout, self.deadline)
        while not client.service_is_ready():
            if self._stopping() or time.monotonic() > deadline:
                return None
            time.sleep(0.05)
        future = client.call_async(request)
        done = threading.Event()
        future.add_done_callback(lambda _f: done.set())
        while not done.wait(0.1):
            if self._stopping() or time.monotonic() > deadline:
                try:
                    client.remove_pending_request(future)
                except Exception:
                    pass
                return None
        try:
            return future.result()
        except Exception:  # the service raised or was cancelled
            return None

    def _check(self, scenario: RiskScenario) -> RiskResult:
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
        resp = self._call(self.risk_client, req, self.risk_timeout)
        if resp is None:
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
        result = cv.risk_result_from_msg(report, threshold=thr)
        self.checks[np.ascontiguousarray(scenario.controls, dtype=float).tobytes()] = (
            result, report, rid)
        return result

    def _planner(self, tol: float, world: World):
        def plan(start, goal, obstacles, segments, warm_start):
            req = PlanReference.Request()
            req.start = cv.as_float_list(start)
            req.goal = cv.as_float_list(goal)
            req.goal_tolerance = float(tol)
            req.obstacles = cv.obstacles_to_msg(obstacles)
            req.segments = int(segments)
            t0 = time.perf_counter()
            resp = self._call(self.plan_client, req, self.plan_timeout)
            if resp is None:
                return PlanResult(False, "failed", "/plan_reference timed out or failed",
                                  np.zeros((1, self.config.state_dim)),
                                  np.zeros((1, self.config.control_dim)), math.inf,
                                  time.perf_counter() - t0, 0, False)
            return cv.plan_result_from_response(resp.success, resp.message, resp.trajectory,
                                                self.config, obstacles,
                                                time.perf_counter() - t0)
        return plan

    # ------------------------------------------------------------------ output
    def _final_report(self, result) -> tuple[RiskReport | None, str]:
        """The report to publish with ``result``'s plan (None, why: not certified). The
        /estimate_risk reply for exactly these controls is re-checked as the simulator
        will check it (``cv.certificate_problem``), then re-judged on ``threshold``."""
        key = np.ascontiguousarray(result.controls, dtype=float).tobytes()
        got = self.checks.get(key)
        if got is None:
            return None, "no risk check of these controls"
        risk, reply, rid = got
        why = cv.certificate_problem(reply, plan_id=rid, segments=result.controls.shape[0],
                                     threshold=self.threshold, frame_id=self.frame_id)
        if why:
            self.health.refused("certificate", f"/estimate_risk reply: {why}")
            return None, why
        if not risk.safe:
            return None, "the re-judged risk is not safe"
        return cv.risk_result_to_msg(risk, 0, self.get_clock().now().to_msg(),
                                     self.frame_id), ""

    def _publish(self, hid: int | None, result, report: RiskReport, summary: dict) -> None:
        """Report, then plan; ``hid`` None: a continuation prepared on the move."""
        self.plan_counter += 1
        plan_id = int(time.time() * 1000) * 1000 + self.plan_counter % 1000
        stamp = self.get_clock().now().to_msg()
        traj = cv.trajectory_to_msg(self.config, result.states, result.controls, self.steps,
                                    plan_id, stamp, self.frame_id)
        report.plan_id = plan_id
        report.header.stamp = stamp
        report.reason = (f"algorithm1: {result.reason}; nlp_calls={result.nlp_calls} "
                         f"risk_calls={result.risk_calls} perturbed={result.perturbed} "
                         f"time={summary['time_s']:.2f}s "
                         + (f"hold={hid}" if hid is not None else
                            f"continues={summary['continues']}:{summary['segment']}"))
        # the run's summary, the certificate, then the plan
        self._status("plan", plan_id=plan_id, **summary)
        if not (self._publish_safely(self.pub_report, report)
                and self._publish_safely(self.pub_traj, traj)):
            return
        self.plans[plan_id] = (np.asarray(result.states, float), np.asarray(result.controls, float))
        while len(self.plans) > 20:
            self.plans.pop(next(iter(self.plans)))
        self.health.success()
        if hid is not None:
            self.last_published = (hid, time.monotonic(), traj, report, self.run_world)
        what = (f"hold {hid}" if hid is not None else
                f"segment {summary['segment']} of plan {summary['continues']}")
        self.get_logger().info(
            f"{what}: verified plan {plan_id} ({result.controls.shape[0]} segments, risk "
            f"{result.total_risk:.3g}, perturbed {result.perturbed}, {result.nlp_calls} NLP + "
            f"{result.risk_calls} risk calls, {summary['time_s']:.2f} s)")

    def _status(self, kind: str, **fields) -> None:
        self._publish_safely(self.pub_status, String(data=event_json(kind, **fields)))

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
