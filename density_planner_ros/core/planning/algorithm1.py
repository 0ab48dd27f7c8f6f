"""Reachability-based replanning by perturbation (the paper's Algorithm 1, Sec. 3.3).

A plan of ``N`` segments is planned with the NLP (:mod:`nlp_planner`) from the start
to the goal region and checked segment by segment with a risk estimator. The first
unsafe segment ``j`` is repaired by perturbing its constant reference control
(``u_j + du`` on a documented grid, :class:`PerturbationSearch`); the safe candidate
closest to ``u_j`` is kept and the NLP is re-solved from the candidate's end state to
the goal with the ``N - j - 1`` remaining segments (warm-started from the old
remainder, retried cold if that fails). Checking continues from there until every
segment is verified, so the plan keeps its ``N`` segments.

Beyond the paper (each documented in :class:`PerturbationSearch`, none can make a plan
less safe, all only find plans the paper's search misses): a window of the unsafe
segment and its predecessor perturbed together, a backtrack that perturbs the
predecessor and re-plans the unsafe segment with the NLP, and a depth-first return to
the previous repair's next candidate when a later segment turns out to be a dead end.

What "safe" means (:attr:`ReplannerSettings.budget`):

* ``"total"`` (default): segment ``j`` is accepted when the risk of the plan prefix
  ``0..j`` (Eq. 3 summed over its segments) is ``<= threshold``. A plan whose every
  segment is accepted therefore has a whole-plan Eq. 3 risk ``<= threshold``, the
  paper's definition of a "safe" trajectory (Sec. 3.3).
* ``"per_segment"``: the paper's literal Algorithm 1, each segment's own risk
  ``<= threshold`` (the whole plan may then carry up to ``N * threshold``).

Soundness: the result is ``"safe"`` only when one final check of the *whole*
returned plan is valid and every prefix passes, and the plan ends in the goal
region. Anything else -- an invalid risk result (which counts as unsafe), no safe
candidate, an NLP that cannot continue from any safe candidate, an exhausted budget
-- ends as ``"infeasible"`` with the reason, the verified prefix and the lowest risk
any candidate reached. The checker and the planner are plain callables, so the same
algorithm runs on the core estimator and NLP directly (:func:`direct_replanner`) or
on ROS services.

Decisions use the checker's upper bounds, never its point estimates: with ``"total"``
segment ``j`` is accepted when the upper bound of the risk of the prefix ``0..j``
(``SegmentRisk.prefix_upper``) is at most the threshold, with ``"per_segment"`` when the
bound of its own risk is. The estimators' model margin (the flow model's calibrated
error, :mod:`calibration`) is part of every check.

Risk checks always start from the plan's initial uncertainty at its first state:
the checker sees the prefix ``0..j`` as one :class:`RiskScenario`, and chained
estimators (docs/design.md) carry the density through the earlier segments.

The settings and the result are :mod:`.replan_settings`', the state of one run (its
budgets and calls) :mod:`.replan_run`'s.
"""
from __future__ import annotations

import math
import time
from typing import Any, Iterator, Sequence

import numpy as np

from density_planner_ros.core.model.config import ConfigError, SystemConfig
from density_planner_ros.core.model.defaults import DEFAULT_SAMPLES
from density_planner_ros.core.world.geometry import Obstacle, check_obstacles, clearance, inside
from density_planner_ros.core.planning.nlp_planner import PlannerSettings, PlanResult, ReferencePlanner
from density_planner_ros.core.risk.result import RiskResult, SegmentRisk
from density_planner_ros.core.world.scenario import RiskScenario
from density_planner_ros.core.model.systems import TrackingSystem
from density_planner_ros.core.model.uncertainty import InitialUncertainty
from density_planner_ros.core.planning.replan_run import (BudgetExhausted, Repair, RunState,
                                                          SegmentSearch)
from density_planner_ros.core.planning.replan_settings import (Checker, PlanFn, ReplannerSettings,
                                                               ReplanResult, is_int, is_real,
                                                               require)
from density_planner_ros.core.density.flow import make_flow
from density_planner_ros.core.risk import PrefixCache, make_estimator

#: Slack on the goal-region test of the returned plan (floating-point rounding only).
_GOAL_EPS = 1e-9



class Replanner:
    """Algorithm 1 over a risk checker and an NLP planner given as callables."""

    def __init__(self, config: SystemConfig, check: Checker, plan: PlanFn,
                 settings: ReplannerSettings = ReplannerSettings()):
        if not isinstance(settings, ReplannerSettings):
            raise ConfigError(f"settings must be a ReplannerSettings, got {type(settings).__name__}")
        require(callable(check) and callable(plan), "check and plan must be callables")
        self.config = config
        self.check = check
        self.plan = plan
        self.settings = settings
        self.system = TrackingSystem(config)
        self._low = np.asarray(config.control_low, dtype=float)
        self._high = np.asarray(config.control_high, dtype=float)
        self._du, self._dist, self._ray = settings.search.grid(config)

    # ------------------------------------------------------------------ public
    def run(self, start: Sequence[float] | np.ndarray, goal: Sequence[float] | np.ndarray,
            obstacles: Sequence[Obstacle], uncertainty: InitialUncertainty, segments: int,
            steps_per_segment: int = 50, initial_plan: PlanResult | None = None,
            frozen: int = 0, initial_inflate: float = 0.0) -> ReplanResult:
        """Plan ``segments`` segments from ``start`` into the goal region, every one verified.

        ``initial_plan`` (a plan from ``start`` with ``segments`` segments of
        ``steps_per_segment`` steps) replaces the first NLP solve, e.g. a reference
        received from elsewhere. ``frozen`` segments at its front are never changed (the
        segment a robot is already executing, when the next plan is prepared on the move):
        they are checked like the others, and the run is infeasible if one is unsafe.
        ``initial_inflate`` (m): without ``initial_plan``, the first NLP solve keeps this
        much more away from the obstacles (if it fails, one solve with the real ones), so
        that the plan Algorithm 1 starts from is not the one that just failed.
        Raises :class:`ConfigError` for malformed inputs, never for a plan that cannot be
        made safe.
        """
        cfg = self.config
        n, p = cfg.state_dim, cfg.position_dim
        q0 = np.asarray(start, dtype=float).ravel()
        require(q0.size == n and bool(np.all(np.isfinite(q0))),
                f"start must be {n} finite numbers (a full {cfg.system} state)")
        g = np.asarray(goal, dtype=float).ravel()
        require(g.size in (p, n) and bool(np.all(np.isfinite(g))),
                f"goal must be {p} (position) or {n} (state) finite numbers")
        require(is_int(segments) and segments >= 1,
                f"segments must be an integer >= 1, got {segments!r}")
        require(is_int(steps_per_segment) and 1 <= steps_per_segment <= cfg.horizon,
                f"steps_per_segment must be in 1..{cfg.horizon}, got {steps_per_segment!r}")
        require(isinstance(uncertainty, InitialUncertainty)
                and uncertainty.error_dim == cfg.error_dim
                and uncertainty.disturbance_dim == cfg.disturbance_dim,
                f"uncertainty must be an InitialUncertainty of the {cfg.system}")
        obs = tuple(obstacles)
        require(all(isinstance(o, Obstacle) for o in obs), "obstacles must be Obstacle instances")
        obs = check_obstacles(obs, p)
        require(is_int(frozen) and 0 <= frozen <= segments,
                f"frozen must be an integer in 0..segments, got {frozen!r}")
        require(frozen == 0 or initial_plan is not None, "frozen segments need an initial_plan")
        require(is_real(initial_inflate) and 0 <= float(initial_inflate) < math.inf,
                f"initial_inflate must be a finite number >= 0, got {initial_inflate!r}")
        if initial_plan is not None:
            self._check_plan(initial_plan, q0, int(segments), int(steps_per_segment))
        run = RunState(self, g[:p], obs, uncertainty, int(segments), int(steps_per_segment))
        run.frozen = int(frozen)
        try:
            return self._run(run, q0, initial_plan, float(initial_inflate))
        except BudgetExhausted as exc:
            return self._infeasible(run, q0, str(exc))

    # ------------------------------------------------------------------ algorithm
    def _check_plan(self, plan: PlanResult, q0: np.ndarray, N: int, L: int) -> None:
        m, n = self.config.control_dim, self.config.state_dim
        require(isinstance(plan, PlanResult), "a plan must be a PlanResult")
        require(np.shape(plan.controls) == (N, m),
                f"the plan has controls of shape {np.shape(plan.controls)}, expected ({N}, {m})")
        require(np.shape(plan.states) == (N * L + 1, n),
                f"the plan has states of shape {np.shape(plan.states)}, expected "
                f"({N * L + 1}, {n}) for {N} segments of {L} steps")
        require(bool(np.allclose(np.asarray(plan.states)[0], q0, atol=1e-6)),
                "the plan does not start at the start state")

    def _run(self, run: RunState, q0: np.ndarray, initial: PlanResult | None,
             initial_inflate: float) -> ReplanResult:
        N, L = run.N, run.L
        if initial is not None:
            plan, why = (initial, "") if initial.success else (None, initial.message)
        else:
            plan, why = run.plan(q0, N, None, inflate=initial_inflate)
        if plan is None:
            return self._infeasible(run, q0, f"initial NLP plan failed: {why}")
        controls = np.array(plan.controls, dtype=float)
        # Depth-first over repairs: each frame is an unsafe segment with the generator of
        # its repaired plans (closest first). A dead end later on resumes the latest
        # frame with its next repair; an exhausted first frame means infeasible.
        stack: list[tuple[int, Iterator[Repair], SegmentSearch, Repair | None]] = []
        root: tuple[int, SegmentSearch] | None = None
        while True:
            risks = run.check(q0, controls)
            if risks is None:      # invalid whole-plan check: find the culprit prefix by prefix
                j, risks = self._first_unsafe_incremental(run, q0, controls)
            else:
                j = run.first_unsafe(risks)
            if j is None:
                break
            if j < run.frozen:
                run.verified_controls, run.verified_risks = controls[:j].copy(), list(risks[:j])
                return self._infeasible(run, q0, f"segment {j} is frozen (being executed) "
                                                 f"and not safe")
            if run.t_unsafe is None:
                run.t_unsafe = time.perf_counter()
            run.verified_controls, run.verified_risks = controls[:j].copy(), list(risks[:j])
            fr = SegmentSearch(j)
            if root is None:
                root = (j, fr)
            stack.append((j, self._repairs(run, fr, q0, controls, j), fr, None))
            while stack:
                jj, gen, frame, _ = stack[-1]
                rep = next(gen, None)
                if rep is not None:
                    stack[-1] = (jj, gen, frame, rep)
                    controls = rep.controls
                    break
                stack.pop()           # dead end: resume the previous repair
                if stack:
                    run.dead_ends.append(frame)
            if not stack:
                jr, fr = root
                reason = f"segment {jr}: {fr.reason(self.settings)}"
                if run.dead_ends:
                    far = max(run.dead_ends, key=lambda f: f.j)
                    reason += (f" (after {len(run.dead_ends)} dead end(s) further on, the "
                               f"furthest at segment {far.j}: {far.reason(self.settings)})")
                run.search_best = fr.best
                return self._infeasible(run, q0, reason)
            run.perturbed = sorted({k for *_, r in stack if r is not None for k in r.perturbed})
        states = self.system.reference_rollout(q0, controls, L)
        miss = float(np.linalg.norm(states[-1, :self.config.position_dim] - run.goal))
        if miss > self.settings.goal_tolerance + _GOAL_EPS:
            run.verified_controls, run.verified_risks = controls, list(risks)
            return self._infeasible(run, q0, f"the verified plan ends {miss:.3g} m from the "
                                             f"goal (tolerance {self.settings.goal_tolerance:g} m)")
        reason = ("plan verified safe" if not run.perturbed else
                  f"plan verified safe after perturbing segment(s) {sorted(run.perturbed)}")
        return ReplanResult(True, "safe", reason, states, controls,
                            [float(r.risk) for r in risks], float(sum(r.risk for r in risks)),
                            sorted(run.perturbed), run.nlp_calls, run.risk_calls,
                            time.perf_counter() - run.t0, run.best, run.t_first_safe,
                            float(risks[-1].prefix_upper) if risks else 0.0)

    def _first_unsafe_incremental(self, run: RunState, q0: np.ndarray, controls: np.ndarray
                                  ) -> tuple[int | None, list[float]]:
        """After an invalid whole-plan check: verify prefix by prefix (invalid = unsafe)."""
        risks: list[SegmentRisk] = []
        for j in range(run.N):
            r = run.check(q0, controls[:j + 1])
            if r is None:
                return j, risks
            risks = r
            if not run.decision_risk(risks, j) <= self.settings.threshold:
                return j, risks
        return None, risks

    # ------------------------------------------------------------------ the search
    def _window_candidates(self, run: RunState, fr: SegmentSearch, states: np.ndarray,
                           controls: np.ndarray, j: int, w: int
                           ) -> list[tuple[np.ndarray, float, float, int]]:
        """Admissible candidates (window controls (w, m), distance, clearance, ray) of window
        ``j-w+1..j`` in grid order; counts the skipped ones."""
        L, p = run.L, self.config.position_dim
        first = j - w + 1
        q_s = states[first * L]
        base = controls[first:j + 1]
        du_all, dist_all = self._du, self._dist
        if self.settings.search.order == "random":      # draws spread over what is admissible
            du_all, dist_all = self.settings.search.admissible(self.config, self._du, base)
        out = []
        for du, dist, ray in zip(du_all, dist_all, self._ray):
            window = base + du
            if np.any(window < self._low - 1e-12) or np.any(window > self._high + 1e-12):
                fr.skipped_limits += 1
                continue
            clear = math.inf
            if run.obstacles:
                pos = self.system.reference_rollout(q_s, window, L)[1:, :p]
                if self.settings.search.prescreen and bool(inside(pos, run.obstacles).any()):
                    fr.skipped_geometry += 1
                    continue
                clear = float(clearance(pos, run.obstacles).min())
            out.append((window, float(dist), clear, int(ray)))
        return out

    def _decide(self, run: RunState, fr: SegmentSearch, risks: list[SegmentRisk] | None,
                first: int, j: int) -> bool | None:
        """Accept segments first..j of a checked prefix? None: no usable result (unsafe)."""
        if risks is None:
            fr.unusable += 1
            fr.last_invalid = run.last_invalid
            return None
        if self.settings.budget == "total":
            r = run.decision_risk(risks, j)
        else:
            r = max(float(x.risk_upper) for x in risks[first:j + 1])
        fr.best = r if fr.best is None else min(fr.best, r)
        run.best = r if run.best is None else min(run.best, r)
        ok = r <= self.settings.threshold
        if ok and run.t_first_safe is None and run.t_unsafe is not None:
            run.t_first_safe = time.perf_counter() - run.t_unsafe
        return ok

    def _verify(self, run: RunState, fr: SegmentSearch, q0: np.ndarray, controls: np.ndarray,
                j: int, w: int, window: np.ndarray) -> bool | None:
        """Risk-check the prefix 0..j with the window replaced (None: no usable result,
        e.g. outside the flow model's domain, which counts as unsafe)."""
        prefix = np.vstack([controls[:j - w + 1], window])
        fr.checked += 1
        return self._decide(run, fr, run.check(q0, prefix), j - w + 1, j)

    @staticmethod
    def _broken_before(run: RunState, fr: SegmentSearch, j: int, w: int) -> bool:
        """Whether the last (unusable) check broke down before window j-w+1..j (its start
        errors leave the flow model's domain): then no candidate of the window can help."""
        if run.invalid_before is None or run.invalid_before > j - w + 1:
            return False
        fr.notes.append(f"window {w}: checks break down before it ({run.last_invalid})")
        return True

    def _safe_candidates(self, run: RunState, fr: SegmentSearch, q0: np.ndarray,
                         states: np.ndarray, controls: np.ndarray, j: int, w: int
                         ) -> Iterator[np.ndarray]:
        """Safe window controls for segment j, closest first (see PerturbationSearch)."""
        cands = self._window_candidates(run, fr, states, controls, j, w)
        limit = fr.checked + self.settings.search.max_candidates
        key = (lambda i: (round(cands[i][1], 9), -cands[i][2], i))
        if self.settings.search.order != "rays":       # nearest, random: by distance
            for i in sorted(range(len(cands)), key=key):
                if fr.checked >= limit:
                    return
                ok = self._verify(run, fr, q0, controls, j, w, cands[i][0])
                if ok is None and self._broken_before(run, fr, j, w):
                    return
                if ok is True:
                    yield cands[i][0]
            return
        rays: dict[int, list[int]] = {}
        for i, c in enumerate(cands):
            rays.setdefault(c[3], []).append(i)          # ascending step along each ray
        # probe the rays whose outermost admissible candidate is clearest first
        pending = sorted(rays, key=lambda r: (-cands[rays[r][-1]][2], r))
        done: set[int] = set()
        while pending and fr.checked < limit:
            # one pass: rays that cannot beat the closest safe candidate found so far are
            # put off; the next pass (only reached if the caller wants more candidates,
            # e.g. because the NLP failed from all of these) searches them
            safe: list[int] = []
            best = math.inf
            later: list[int] = []
            for r in pending:
                members = [i for i in rays[r] if cands[i][1] < best - 1e-12]
                if not members:
                    later.append(r)
                    continue
                # the outermost probe; an unusable result (e.g. errors leaving the flow
                # model's domain on a hard turn) says nothing about the inner steps
                ok = None
                while members and ok is None and fr.checked < limit:
                    ok = self._verify(run, fr, q0, controls, j, w, cands[members[-1]][0])
                    if ok is None and self._broken_before(run, fr, j, w):
                        return
                    if ok is None:
                        members = members[:-1]
                if not ok:
                    continue
                lo, hi = 0, len(members) - 1              # members[hi] is safe
                safe.append(members[hi])
                while lo < hi and fr.checked < limit:
                    mid = (lo + hi) // 2
                    if self._verify(run, fr, q0, controls, j, w,
                                    cands[members[mid]][0]) is True:
                        hi = mid
                        safe.append(members[mid])
                    else:
                        lo = mid + 1
                best = min(best, cands[members[hi]][1])
            for i in sorted(set(safe) - done, key=key):
                done.add(i)
                yield cands[i][0]
            pending = later

    def _repairs(self, run: RunState, fr: SegmentSearch, q0: np.ndarray, controls: np.ndarray,
                 j: int) -> Iterator[Repair]:
        """Repaired whole plans for unsafe segment j, each verified safe through j, in the
        order of preference: window 1 (closest first), window 2, ..., then backtrack."""
        N, L, p = run.N, run.L, self.config.position_dim
        states = self.system.reference_rollout(q0, controls, L)
        warm = PlanResult(True, "solved", "current plan", states, controls.copy(), 0.0, 0.0, 0,
                          True)
        give_up = self.settings.search.max_nlp_failures
        for w in range(1, min(self.settings.search.max_window, j + 1 - run.frozen) + 1):
            before = fr.checked
            failures = 0
            for window in self._safe_candidates(run, fr, q0, states, controls, j, w):
                if failures >= give_up:
                    fr.notes.append(f"window {w}: given up after {failures} NLP failures")
                    break
                fr.safe_found += 1
                prefix = np.vstack([controls[:j - w + 1], window])
                end = self.system.reference_rollout(states[(j - w + 1) * L], window, L)[-1]
                touched = tuple(range(j - w + 1, j + 1))
                if j == N - 1:
                    if np.linalg.norm(end[:p] - run.goal) <= self.settings.goal_tolerance:
                        yield Repair(prefix, None, touched)
                    else:
                        fr.failure = "safe candidates of the last segment end outside the goal"
                    continue
                rest, why = run.plan(end, N - j - 1, warm)
                if rest is not None:
                    failures = 0
                    yield Repair(np.vstack([prefix, np.asarray(rest.controls, dtype=float)]),
                                 rest, touched)
                else:
                    failures += 1
                    fr.failure = f"the NLP from a safe candidate failed ({why})"
            fr.notes.append(f"window {w}: {fr.checked - before} risk-checked")
        if self.settings.search.backtrack and j - 1 >= run.frozen:
            before = fr.checked
            yield from self._backtrack(run, fr, q0, states, controls, j, warm)
            fr.notes.append(f"backtrack to segment {j - 1}: {fr.checked - before} risk-checked")

    def _backtrack(self, run: RunState, fr: SegmentSearch, q0: np.ndarray, states: np.ndarray,
                   controls: np.ndarray, j: int, warm: PlanResult) -> Iterator[Repair]:
        """Last resort for segment j: perturb segment k = j-1 and let the NLP re-plan j..N-1.

        Candidates for k in increasing distance (the "nearest" order); for each, the NLP
        from its end state, then one risk check of the new prefix 0..j. Those that make
        the plan safe through segment j are yielded (segments 0..k-1 unchanged).
        """
        N, L, k = run.N, run.L, j - 1
        cands = self._window_candidates(run, fr, states, controls, k, 1)
        order = sorted(range(len(cands)), key=lambda i: (round(cands[i][1], 9), -cands[i][2], i))
        limit = fr.checked + self.settings.search.max_candidates
        failures = 0
        for i in order:
            if fr.checked >= limit:
                return
            if failures >= self.settings.search.max_nlp_failures:
                fr.notes.append(f"backtrack given up after {failures} NLP failures")
                return
            u = cands[i][0]
            end = self.system.reference_rollout(states[k * L], u, L)[-1]
            rest, why = run.plan(end, N - k - 1, warm)
            if rest is None:
                failures += 1
                fr.failure = f"the NLP from a backtrack candidate failed ({why})"
                continue
            failures = 0
            new = np.vstack([controls[:k], u, np.asarray(rest.controls, dtype=float)])
            fr.checked += 1
            if self._decide(run, fr, run.check(q0, new[:j + 1]), k, j) is True:
                fr.safe_found += 1
                yield Repair(new, rest, (k,))

    def _infeasible(self, run: RunState, q0: np.ndarray, reason: str) -> ReplanResult:
        controls = np.asarray(run.verified_controls, dtype=float).reshape(
            -1, self.config.control_dim)
        k = controls.shape[0]
        states = self.system.reference_rollout(q0, controls, run.L) if k else q0[None].copy()
        verified = list(run.verified_risks)[:k]
        seg = [float(r.risk) for r in verified]
        best = run.search_best if run.search_best is not None else run.best
        return ReplanResult(False, "infeasible", reason, states, controls, seg,
                            float(sum(seg)), sorted(run.perturbed), run.nlp_calls,
                            run.risk_calls, time.perf_counter() - run.t0, best,
                            run.t_first_safe,
                            float(verified[-1].prefix_upper) if verified else 0.0)


class CachedChecker:
    """A :data:`Checker` over a core estimator and flow model, with a prefix cache.

    Algorithm 1 checks many plans that share a prefix; chained estimators resume from the
    longest prefix they have seen (:class:`~density_planner_ros.core.risk.PrefixCache`),
    with results bit-identical to an uncached ``estimator.estimate`` (``test_replanner``
    holds them to that). Estimators that do not chain (importance sampling over the whole
    plan) ignore the cache.
    """

    def __init__(self, estimator: Any, flow: Any, max_entries: int = 256):
        self.estimator = estimator
        self.flow = flow
        self.cache = PrefixCache(max_entries)

    def __call__(self, scenario: RiskScenario) -> RiskResult:
        return self.estimator.estimate(scenario, self.flow, cache=self.cache)


def direct_replanner(config: SystemConfig, settings: ReplannerSettings = ReplannerSettings(),
                     *, estimator: str = "barycentric", samples: int = DEFAULT_SAMPLES,
                     seed: int = 0, flow: Any = "network",
                     planner_settings: PlannerSettings | None = None
                     ) -> Replanner:
    """Algorithm 1 wired to the core estimator and :class:`ReferencePlanner` (no ROS).

    ``flow`` is ``"network"`` / ``"exact"`` or an already built flow model (to share one
    loaded network between replanners). The checker is a :class:`CachedChecker`
    (identical numbers, fewer segments computed). The NLP's goal tolerance must not
    exceed ``settings.goal_tolerance`` (the replanner checks the goal region itself);
    by default it is the same.
    """
    planner_settings = planner_settings or PlannerSettings(goal_tolerance=settings.goal_tolerance)
    require(planner_settings.goal_tolerance <= settings.goal_tolerance,
            f"the NLP's goal_tolerance ({planner_settings.goal_tolerance:g}) exceeds the "
            f"replanner's ({settings.goal_tolerance:g})")
    model = make_flow(flow, config) if isinstance(flow, str) else flow
    try:
        est = make_estimator(estimator, samples=samples, seed=seed)
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc
    planner = ReferencePlanner(config, planner_settings)

    def plan(start, goal, obstacles, segments, warm_start):
        return planner.plan(start, goal, obstacles, segments=segments, warm_start=warm_start)

    rp = Replanner(config, CachedChecker(est, model), plan, settings)
    rp.planner = planner          # the NLP behind ``plan`` (for callers that reuse it)
    return rp
