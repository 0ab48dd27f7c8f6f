"""The replanner's receding-horizon logic, without ROS (``nodes/replanner.py`` adapts it).

:class:`RecedingHorizon` decides what Algorithm 1
(:class:`~density_planner_ros.core.planning.algorithm1.Replanner`) plans from which estimate,
and what is published:

* **At a hold** (a ``holding`` event of the simulator, :mod:`core.executive.simulator`): from the
  hold's estimate, with its uncertainty. The horizon is ``segments - executed segments``
  (at least what the goal distance needs at 75 % of the top speed; ``segments`` = 0: the
  distance at ``nominal_speed``), within ``min_segments..max_segments``. A reference
  (``/reference_trajectory``) that was planned from this very estimate (its
  ``planned_from`` is the hold's ``estimate_id``) with that many segments is Algorithm 1's
  first plan (``use_reference``; at the first hold of a run it is waited for up to
  ``reference_wait``). Up to ``max_attempts`` runs, each with one segment more; then the
  hold is tried again after ``retry_after``, escalating (below). A plan published for a
  hold the robot still holds at is re-published after ``resend_after``. Holds are known by
  their source (:mod:`~density_planner_ros.core.executive.holds`); a run that ended plans
  nothing more until an event of a new simulator session starts a new run.
* **Retries at a hold escalate** (:mod:`.escalation`): the hold's estimate is fixed, so
  each retry after runs that found no safe plan goes one stage further (``configured``,
  ``widened``, ``sampled 1``, ``sampled 2``, ...) instead of repeating them; the stage
  starts each run's ``reason`` and is on :meth:`RecedingHorizon.diagnostics`.
* **On the move** (``segment_start``, ``continue_on_move``): the plan that continues the
  segment just started, from that segment's estimate -- the estimate's covariance is the
  initial uncertainty, its tracking error to the segment's reference start the mean:
  Algorithm 1 over the segment being executed (frozen: re-checked, never changed) and the
  rest of the current plan, repaired where the new estimate makes it unsafe, within
  ``continuation_time``.
* **A service that does not answer ends the run** (:mod:`.run_record`): a check whose
  result is ``unavailable`` (no risk checker advertised, or it is not yet active; a busy
  one that timed out is not) or a plan request of that status judges nothing, so the run stops at once, reports an
  ``error`` and the hold is tried again after ``retry_after``: nodes started in any order,
  one slow to come up, converge to a plan once all answer, without a restart.
* **Only verified plans leave**: a feasible run's final whole-plan check (the checker's
  reply for exactly the returned controls, re-checked with
  :func:`~density_planner_ros.core.executive.certificate.certificate_problem`) must certify it, and
  the world must not have changed during the run. Every run ends with a
  :class:`~density_planner_ros.core.executive.events.RunStatus` (plan / infeasible / error) that
  also carries the risk of the plan the run started from (before any repair).

Inputs are plain data (:class:`~density_planner_ros.core.executive.events.SimEventData`,
:class:`ReferenceInput`, a :class:`~density_planner_ros.core.world.demo_worlds.World`) and
may arrive from any thread; :meth:`RecedingHorizon.work_once` does the work on the
caller's thread (the node's worker). The risk checker and the NLP are callables (services
in the node, the core estimator and
:class:`~density_planner_ros.core.planning.nlp_planner.ReferencePlanner` in
:func:`~density_planner_ros.core.executive.replanner_services.direct_services`); outputs
(:class:`PlanOut`, ``RunStatus``) go to ``emit``. Time (``retry_after``,
``reference_wait``, ``resend_after``, the continuation deadline) is
measured on the injected ``clock`` (seconds, monotonic).
"""
from __future__ import annotations

import dataclasses
import math
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from density_planner_ros.core.executive.certificate import certificate_problem, one_line
from density_planner_ros.core.model.config import ConfigError, SystemConfig
from density_planner_ros.core.executive.escalation import EscalationBook, stage_name
from density_planner_ros.core.executive.replanner_settings import RecedingHorizonSettings
from density_planner_ros.core.executive.events import HoldKey, RunStatus, SimEventData
from density_planner_ros.core.executive.holds import HoldBook
from density_planner_ros.core.executive.run_record import RunRecord, controls_key
from density_planner_ros.core.world.geometry import Obstacle
from density_planner_ros.core.planning.nlp_planner import PlanResult
from density_planner_ros.core.planning.algorithm1 import Replanner
from density_planner_ros.core.planning.replan_settings import (PerturbationSearch, ReplanResult,
                                                               ReplannerSettings)
from density_planner_ros.core.risk.result import RiskResult
from density_planner_ros.core.world.scenario import RiskScenario
from density_planner_ros.core.model.systems import TrackingSystem
from density_planner_ros.core.model.uncertainty import InitialUncertainty
from density_planner_ros.core.world.demo_worlds import World

#: ``check(scenario) -> RiskResult`` or ``(RiskResult, Certificate)``: the certificate is
#: the reply as the checker gave it (its flags are re-checked before a plan is published);
#: with a bare RiskResult it is the result's own.
CheckFn = Callable[[RiskScenario], Any]
#: ``plan(start, goal, obstacles, segments, warm_start, goal_tolerance) -> PlanResult``
PlanFn = Callable[[np.ndarray, Sequence[float], Sequence[Obstacle], int,
                   "PlanResult | None", float], PlanResult]


@dataclass(frozen=True)
class ReferenceInput:
    """A plan on ``/reference_trajectory`` (validated arrays)."""

    plan_id: int
    planned_from: int
    states: np.ndarray
    controls: np.ndarray
    steps_per_segment: int


@dataclass(frozen=True)
class PlanOut:
    """A verified plan to publish (``/safe_trajectory`` and, first, its report on
    ``/safe_risk_report``, same ``plan_id``). ``resend``: the same plan again, restamped
    (the robot still holds for it)."""

    plan_id: int
    planned_from: int
    states: np.ndarray
    controls: np.ndarray
    steps_per_segment: int
    risk: RiskResult              #: the whole plan's check, re-judged on the threshold
    reason: str                   #: Algorithm 1's summary (the report's ``reason``)
    hold_id: int = 0              #: 0: a continuation prepared on the move
    continues: int = 0
    segment: int = -1
    resend: bool = False


def _finite_or(v: float, fallback: float) -> float:
    v = float(v)
    return v if math.isfinite(v) else fallback


class RecedingHorizon:
    """The replanner's receding-horizon executive (module doc)."""

    def __init__(self, config: SystemConfig, settings: RecedingHorizonSettings,
                 check: CheckFn, plan: PlanFn, emit: Callable[[object], Any], *,
                 clock: Callable[[], float] = time.monotonic,
                 new_plan_id: Callable[[], int] | None = None,
                 should_stop: Callable[[], bool] | None = None,
                 log: Callable[[str, str], None] | None = None,
                 on_refused: Callable[[str, str], None] | None = None) -> None:
        if not isinstance(settings, RecedingHorizonSettings):
            raise ConfigError("settings must be a RecedingHorizonSettings")
        self.config = config
        self.settings = settings
        self.check = check
        self.plan = plan
        self.emit = emit
        self.clock = clock
        self._counter = 0
        self.new_plan_id = new_plan_id or self._time_plan_id
        self.should_stop = should_stop or (lambda: False)
        self.log = log or (lambda level, text: None)
        self.on_refused = on_refused or (lambda kind, reason: None)
        self.tracker = TrackingSystem(config)
        self.lock = threading.Lock()
        self.wake = threading.Event()
        self._stop = False
        self.world: World | None = None
        self.world_problem: str | None = None
        self.reference: ReferenceInput | None = None
        self.hold: SimEventData | None = None          # latest holding event while holding
        self.moving: SimEventData | None = None        # latest segment_start while moving
        self.holds = HoldBook()                        # seen and planned holds
        self.finished: str | None = None              # how the run ended, in the session:
        self.finished_session = 0
        self.done_segment: tuple[int, int] = (0, -1)   # last (plan_id, segment) continued
        self.retry_at: dict[HoldKey, float] = {}
        self.escalation = EscalationBook()              # the stage of the hold retried
        self.plans: dict[int, tuple[np.ndarray, np.ndarray]] = {}   # published, by id
        #: (hold, when, the plan, the world it was verified for)
        self.last_published: tuple[HoldKey, float, PlanOut, World] | None = None
        self.run_world: World | None = None
        self.run_deadline: float | None = None        # clock time the run's calls end by
        self.runs = 0
        self.job = ""
        self.job_since = clock()
        self.successes = 0
        self._record = RunRecord()

    # ------------------------------------------------------------------ inputs
    def set_world(self, world: World | None, problem: str | None = None) -> None:
        """A usable world replaces the current one; None (with the ``problem``) drops it:
        nothing is planned, and a run under way is not published, until a usable one."""
        with self.lock:
            self.world, self.world_problem = world, (None if world is not None else
                                                     one_line(problem or "no world"))
        self.wake.set()

    def on_event(self, ev: SimEventData) -> None:
        with self.lock:
            if self.finished is not None and int(ev.session) != self.finished_session:
                self.finished = None       # a new simulator session: a new run
            if ev.kind == "holding":
                self.hold, self.moving = ev, None
                self.holds.see(ev.hold_key, self.clock())
            elif ev.kind == "executing":
                self.hold = None
            elif ev.kind == "segment_start":
                self.moving = ev
            elif ev.kind in ("goal_reached", "collision"):
                self.hold = self.moving = None
                self.finished, self.finished_session = ev.kind, int(ev.session)
        self.wake.set()

    def on_reference(self, ref: ReferenceInput) -> None:
        with self.lock:
            self.reference = ref
        self.wake.set()

    def stop(self) -> None:
        self._stop = True
        self.wake.set()

    def stopping(self) -> bool:
        return self._stop or bool(self.should_stop())

    def wait(self, timeout: float) -> None:
        """Sleep until an input arrives or ``timeout`` s passed (the worker's idle wait)."""
        self.wake.wait(timeout=max(0.0, timeout))
        self.wake.clear()

    # ------------------------------------------------------------------ work
    def work_once(self) -> float:
        """Do what is due now (plan a hold, continue a segment, re-send a plan); returns how
        long the caller may wait before calling again (an input wakes it earlier)."""
        if self.stopping():
            return 0.5
        with self.lock:
            hold, moving, world, finished = self.hold, self.moving, self.world, self.finished
        if finished or world is None:
            return 0.5
        s = self.settings
        if hold is None:
            if moving is not None and s.continue_on_move:
                self._job("continuation")
                self._guarded(lambda: self._continue(moving, world), "continuation")
                self.job = ""
            return 0.5
        hid, key = int(hold.hold_id), hold.hold_key
        now = self.clock()
        if self.holds.is_planned(key):
            return self._maybe_resend(key, world)
        if now < self.retry_at.get(key, -math.inf):
            return min(0.5, self.retry_at[key] - now)
        if hold.estimate is None:
            self._status(RunStatus("error", reason=f"hold {hid} carries no estimate",
                                   hold_id=hid))
            self.retry_at = {key: now + s.retry_after}
            return 0.5
        n = self._horizon(hold.estimate.state, world, int(hold.executed_segments))
        if (s.use_reference and int(hold.executed_segments) == 0
                and self._reference_for(hold, n) is None
                and now < self.holds.first_seen(key, now) + s.reference_wait):
            return min(0.1, self.holds.first_seen(key, now) + s.reference_wait - now)
        self._job(f"hold {hid}")
        self._guarded(lambda: self._plan_for_hold(hold, world, n), f"hold {hid}", hold_id=hid)
        self.job = ""
        with self.lock:
            same_world = self.world is world
        if not self.holds.is_planned(key) and same_world:   # no plan: tried again later
            self.retry_at = {key: self.clock() + s.retry_after}
        return 0.0

    def _job(self, what: str) -> None:
        self.job, self.job_since = what, self.clock()

    def _guarded(self, job: Callable[[], None], what: str, **fields: Any) -> None:
        """Run one job; an exception is reported (an ``error`` status), never fatal."""
        try:
            job()
        except Exception as exc:  # never let the worker die silently
            if self.stopping():
                return
            why = str(exc) if isinstance(exc, ConfigError) else f"{type(exc).__name__}: {exc}"
            self._status(RunStatus("error", reason=one_line(f"{what}: {why}"), **fields))
            self.log("error", f"{what}: {why}")

    def _hold_changed(self, key: HoldKey) -> bool:
        with self.lock:
            return self.finished is not None or self.hold is None or \
                self.hold.hold_key != key

    def _horizon(self, start: np.ndarray, world: World, executed: int) -> int:
        """Segments of the next plan (module doc)."""
        s, cfg = self.settings, self.config
        dist = float(np.linalg.norm(np.asarray(start)[:cfg.position_dim] - world.goal))
        seg_time = s.steps_per_segment * cfg.dt
        if s.segments > 0:
            floor = math.ceil(dist / (0.75 * cfg.control_high[0] * seg_time) - 1e-9)
            n = max(s.segments - executed, floor)
        else:
            n = math.ceil(dist / (s.nominal_speed * seg_time) - 1e-9)
        return int(min(max(n, s.min_segments), s.max_segments))

    def _reference_for(self, hold: SimEventData, segments: int
                       ) -> tuple[PlanResult, int] | None:
        """The reference planned from the hold's estimate with ``segments`` segments, and
        its plan id."""
        if not self.settings.use_reference:
            return None
        with self.lock:
            ref = self.reference
        if (ref is None or hold.estimate is None or int(ref.planned_from) != hold.estimate.id
                or ref.steps_per_segment != self.settings.steps_per_segment
                or ref.controls.shape[0] != segments):
            return None
        return PlanResult(True, "solved", f"reference {ref.plan_id}", ref.states, ref.controls,
                          0.0, 0.0, 0, True), int(ref.plan_id)

    def _plan_for_hold(self, hold: SimEventData, world: World, n: int) -> None:
        """The runs of this hold's stage (module doc); after infeasible ones the next retry
        goes one stage further."""
        hid, key, est = int(hold.hold_id), hold.hold_key, hold.estimate
        s = self.settings
        start = np.asarray(est.state, dtype=float)
        tol = s.goal_tolerance_scale * world.goal_tolerance
        stage, lowest = self.escalation.of(key)
        name = stage_name(stage)
        search, inflate = (None, 0.0) if stage == 0 else s.escalation.run(
            stage, s.algorithm.search, self.config, start, world.obstacles)
        judged = False
        for attempt in range(s.max_attempts if stage == 0 else 1):
            if self.stopping() or self._hold_changed(key):
                return
            segs = min(n + attempt, s.max_segments)
            ref = self._reference_for(hold, segs) if stage == attempt == 0 else None
            initial = ref[0] if ref is not None else None
            unc = dataclasses.replace(est.uncertainty, mean=())
            result, status = self._algorithm1(start, world, unc, segs, tol, initial,
                                              search=search, initial_inflate=inflate)
            status.hold_id = hid
            status.attempt = attempt + 1 if stage == 0 else s.max_attempts + stage
            status.planned_from = est.id
            status.used_reference = ref is not None
            status.initial_plan_id = ref[1] if ref is not None else 0
            if result.best_candidate_risk is not None:
                best = float(result.best_candidate_risk)
                lowest = best if lowest is None else min(lowest, best)
            if self._deliver(result, status, hold=key, planned_from=est.id, stage=name):
                self.holds.planned(key)
                return
            self.log("warning", f"hold {hid} attempt {status.attempt}: {status.reason}")
            if self._record.unavailable:
                break       # more attempts would wait on the same silent service
            judged = True
        # a retry after a silent service repeats this stage; after judged runs, the next
        nxt = stage + 1 if (judged and s.escalation.enabled
                            and not self._record.unavailable) else stage
        self.escalation.ended(key, nxt, lowest)
        if not self.stopping():
            self.log("error", f"hold {hid}: no verified plan ({name}); the robot keeps "
                              f"holding (trying again in {s.retry_after:g} s, "
                              f"{stage_name(nxt)})")

    def _continue(self, ev: SimEventData, world: World) -> None:
        """The plan that continues the segment just started (module doc)."""
        key = (int(ev.plan_id), int(ev.segment))
        plan = self.plans.get(key[0])
        if plan is None:
            return                  # not ours (e.g. published before a restart)
        if key <= self.done_segment:      # our plan ids grow: (plan_id, segment) orders them
            return
        self.done_segment = key
        pid, idx = key
        states, controls = plan
        N, L = controls.shape[0], self.settings.steps_per_segment
        if not 0 <= idx < N - 1:
            return                  # the last segment: nothing follows it
        if ev.estimate is None:
            raise ConfigError(f"segment_start of plan {pid} carries no estimate")
        start = states[idx * L]
        mean = self.tracker.error(np.asarray(ev.estimate.state, float), start)
        u = ev.estimate.uncertainty
        unc = dataclasses.replace(u, mean=tuple(float(v) for v in mean))
        initial = PlanResult(True, "solved", f"plan {pid} from segment {idx}",
                             states[idx * L:], controls[idx:], 0.0, 0.0, 0, True)
        tol = self.settings.goal_tolerance_scale * world.goal_tolerance
        result, status = self._algorithm1(start, world, unc, N - idx, tol, initial,
                                          max_time=self.settings.continuation_time, frozen=1)
        status.continues, status.segment, status.planned_from = pid, idx, ev.estimate.id
        status.mean_error = [float(v) for v in mean]
        if self._deliver(result, status, continues=pid, segment=idx,
                         planned_from=ev.estimate.id):
            return
        self.log("warning", f"plan {pid} segment {idx}: no continuation ({status.reason}); "
                            f"the robot will hold at its end")

    def _algorithm1(self, start: np.ndarray, world: World, uncertainty: InitialUncertainty,
                    segments: int, tol: float, initial: PlanResult | None, *,
                    max_time: float | None = None, frozen: int = 0,
                    search: PerturbationSearch | None = None, initial_inflate: float = 0.0
                    ) -> tuple[ReplanResult, RunStatus]:
        """One Algorithm 1 run: its result and its status (not yet emitted). ``search``
        replaces the configured perturbation search (an escalated stage's)."""
        alg = self.settings.algorithm
        settings = dataclasses.replace(alg, goal_tolerance=float(tol),
                                       max_time_s=alg.max_time_s if max_time is None
                                       else float(max_time),
                                       search=alg.search if search is None else search)
        rec = RunRecord()
        self._record = rec

        def check(scenario: RiskScenario) -> RiskResult:
            return rec.check(self.check, scenario)

        def plan(s, goal, obstacles, n, warm):
            return rec.plan(self.plan, self.config.state_dim, self.config.control_dim,
                            s, goal, obstacles, n, warm, float(tol))

        replanner = Replanner(self.config, check, plan, settings)
        self.run_world = world
        self.runs += 1
        t0 = time.perf_counter()
        if max_time is not None:
            self.run_deadline = self.clock() + max_time
        try:
            result = replanner.run(start, world.goal, world.obstacles, uncertainty, segments,
                                   self.settings.steps_per_segment, initial_plan=initial,
                                   frozen=frozen, initial_inflate=initial_inflate)
        finally:
            self.run_deadline = None
        status = RunStatus("infeasible", reason=result.reason, segments=int(segments),
                           feasible=bool(result.feasible), total_risk=float(result.total_risk),
                           total_risk_upper=float(result.total_risk_upper),
                           segment_risks=[float(v) for v in result.segment_risks],
                           perturbed=[int(v) for v in result.perturbed],
                           nlp_calls=int(result.nlp_calls), risk_calls=int(result.risk_calls),
                           run_time=time.perf_counter() - t0,
                           best_candidate_risk=result.best_candidate_risk,
                           threshold=float(settings.threshold))
        if rec.unavailable:
            status.kind = "error"
            status.reason = f"a service did not answer, nothing was judged: {rec.unavailable}"
        self._before(status, rec, settings)
        return result, status

    def _before(self, status: RunStatus, rec: RunRecord, settings: ReplannerSettings) -> None:
        """The first check of the run: the plan Algorithm 1 started from, before repairs."""
        if rec.first is None:
            return
        start, controls, res = rec.first
        status.initial_states = self.tracker.reference_rollout(
            start, controls, self.settings.steps_per_segment)
        thr = float(settings.threshold)
        if not res.valid:
            status.initial_total_risk = status.initial_total_risk_upper = 1.0
            status.first_unsafe_segment = int(res.invalid_segment or 0)
            return
        status.initial_total_risk = _finite_or(res.total_risk, 1.0)
        status.initial_total_risk_upper = _finite_or(res.total_risk_upper, 1.0)
        status.initial_prefix_upper = [_finite_or(s.prefix_upper, 1.0) for s in res.segments]
        decide = ([float(s.prefix_upper) for s in res.segments] if settings.budget == "total"
                  else [float(s.risk_upper) for s in res.segments])
        status.first_unsafe_segment = next((j for j, r in enumerate(decide)
                                            if not r <= thr), -1)

    # ------------------------------------------------------------------ output
    def _final(self, result: ReplanResult) -> tuple[RiskResult | None, str]:
        """The re-judged check of exactly ``result``'s controls, if its reply certifies
        them (as the simulator will check it); else (None, why)."""
        got = self._record.checks.get(controls_key(result.controls))
        if got is None:
            return None, "no risk check of these controls"
        risk, cert = got
        why = certificate_problem(cert, plan_id=cert.plan_id,
                                  segments=result.controls.shape[0],
                                  threshold=self.settings.threshold)
        if why:
            self.on_refused("certificate", f"risk check reply: {why}")
            return None, why
        if not risk.safe:
            return None, "the re-judged risk is not safe"
        return risk, ""

    def _deliver(self, result: ReplanResult, status: RunStatus, *, hold: HoldKey | None = None,
                 continues: int = 0, segment: int = -1, planned_from: int = 0,
                 stage: str = "") -> bool:
        """Publish a feasible result whose final whole-plan check confirms it (True);
        otherwise report the run as infeasible, with the reason (after its ``stage``, at
        a hold)."""
        def staged(reason: str) -> str:
            return f"stage {stage}: {reason}" if stage else reason

        if result.feasible:
            risk, why = self._final(result)
            with self.lock:
                if self.world is not self.run_world:
                    risk, why = None, ("the world changed during the run (" + (
                        f"unusable /scenario: {self.world_problem}" if self.world_problem
                        else "a new /scenario") + ")")
            if risk is not None:
                status.reason = staged(status.reason)
                return self._publish(result, risk, status, hold, continues, segment,
                                     planned_from)
            status.feasible = False
            status.reason = f"final whole-plan check did not confirm the plan: {why}"
        status.reason = staged(status.reason)
        if status.kind != "error":
            status.kind = "infeasible"
        self._status(status)
        return False

    def _publish(self, result: ReplanResult, risk: RiskResult, status: RunStatus,
                 hold: HoldKey | None, continues: int, segment: int, planned_from: int
                 ) -> bool:
        plan_id = int(self.new_plan_id())
        hold_id = hold[1] if hold is not None else 0
        where = f"hold={hold_id}" if hold_id else f"continues={continues}:{segment}"
        reason = (f"algorithm1: {result.reason}; nlp_calls={result.nlp_calls} "
                  f"risk_calls={result.risk_calls} perturbed={list(result.perturbed)} "
                  f"time={status.run_time:.2f}s {where}")
        out = PlanOut(plan_id, int(planned_from), np.asarray(result.states, float),
                      np.asarray(result.controls, float), self.settings.steps_per_segment,
                      risk, reason, hold_id, continues, segment)
        status.kind, status.plan_id = "plan", plan_id
        self._status(status)                           # the run's summary, then the plan
        if self.emit(out) is False:
            return False
        self.plans[plan_id] = (out.states, out.controls)
        while len(self.plans) > 20:
            self.plans.pop(next(iter(self.plans)))
        self.successes += 1
        if hold is not None:
            self.last_published = (hold, self.clock(), out, self.run_world)
        what = f"hold {hold_id}" if hold_id else f"segment {segment} of plan {continues}"
        self.log("info", f"{what}: verified plan {plan_id} ({result.controls.shape[0]} "
                         f"segments, risk {result.total_risk:.3g}, perturbed "
                         f"{list(result.perturbed)}, {result.nlp_calls} NLP + "
                         f"{result.risk_calls} risk calls, {status.run_time:.2f} s)")
        return True

    def _maybe_resend(self, key: HoldKey, world: World) -> float:
        """Re-publish the last plan for this hold (and world): the hold's estimate and the
        world it was verified for are unchanged, so is its certificate."""
        last = self.last_published
        if last is None or last[0] != key or last[3] is not world:
            return 0.5
        wait = last[1] + self.settings.resend_after - self.clock()
        if wait > 0:
            return min(0.5, wait)
        if self.emit(dataclasses.replace(last[2], resend=True)) is False:
            return 0.5
        self.last_published = (key, self.clock(), last[2], world)
        self.log("info", f"re-published plan {last[2].plan_id} for hold {key[1]}")
        return 0.5

    def _status(self, status: RunStatus) -> None:
        self.emit(status)

    def _time_plan_id(self) -> int:
        # unique across restarts: wall-clock milliseconds plus a counter
        self._counter += 1
        return int(time.time() * 1000) * 1000 + self._counter % 1000

    # ------------------------------------------------------------------ status
    def pending_jobs(self) -> int:
        with self.lock:
            hold, moving = self.hold, self.moving
        if hold is not None:
            return int(not self.holds.is_planned(hold.hold_key))
        return int(moving is not None and self.settings.continue_on_move
                   and (int(moving.plan_id), int(moving.segment)) > self.done_segment)

    def diagnostics(self) -> dict[str, Any]:
        """What the executive is doing; at a hold also its escalation stage (module doc),
        how many retries found no safe plan and the lowest risk any candidate reached."""
        with self.lock:
            world, problem, hold = self.world, self.world_problem, self.hold
        now = self.clock()
        return {"world": "unusable" if problem and world is None else
                "none" if world is None else "ok",
                "world_problem": problem or "", "job": self.job,
                "job_running_s": now - self.job_since if self.job else None, "runs": self.runs,
                "hold_id": "" if hold is None else hold.hold_id,
                "done_hold": self.holds.last_done, "finished": self.finished or "",
                **self.escalation.diagnostics(None if hold is None else hold.hold_key)}
