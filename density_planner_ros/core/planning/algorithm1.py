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
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from itertools import product
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from density_planner_ros.core.model.config import ConfigError, SystemConfig
from density_planner_ros.core.world.geometry import Obstacle, check_obstacles, clearance, inside
from density_planner_ros.core.planning.nlp_planner import PlannerSettings, PlanResult, ReferencePlanner
from density_planner_ros.core.risk.result import RiskResult, SegmentRisk
from density_planner_ros.core.world.scenario import RiskScenario, build_scenario
from density_planner_ros.core.model.settings import nested, setting
from density_planner_ros.core.model.systems import TrackingSystem
from density_planner_ros.core.model.uncertainty import InitialUncertainty

#: Risk of a whole plan prefix (segments 0..j): ``segments[k].risk`` for k = 0..j.
Checker = Callable[[RiskScenario], RiskResult]
#: ``(start_state, goal, obstacles, segments, warm_start) -> PlanResult``.
PlanFn = Callable[[np.ndarray, Sequence[float], Sequence[Obstacle], int, "PlanResult | None"],
                  PlanResult]

BUDGETS = ("total", "per_segment")
ORDERS = ("rays", "nearest")
#: Slack on the goal-region test of the returned plan (floating-point rounding only).
_GOAL_EPS = 1e-9


def _is_int(value: Any) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def _is_real(value: Any) -> bool:
    return (isinstance(value, (int, float, np.integer, np.floating))
            and not isinstance(value, bool) and not math.isnan(float(value)))


def _check(cond: bool, message: str) -> None:
    if not cond:
        raise ConfigError(message)


@dataclass(frozen=True)
class PerturbationSearch:
    """The candidates ``u + du`` tried for an unsafe segment ``j``.

    Grid: per control coordinate ``k``, ``du_k = i * ranges_k / steps`` for
    ``i = -steps..steps`` (resolution ``ranges_k / steps``). ``ranges`` is absolute per
    control (v[, v_z], w); left empty it is ``range_fraction`` of each control's span
    ``control_high - control_low``. The distance of a candidate from the original is
    the normalised ``||du / ranges||``.

    Window: the same ``du`` is added to the controls of the ``w`` segments
    ``j-w+1..j`` (their verified predecessors are kept), for ``w = 1`` (the paper's
    perturbation of the unsafe segment alone) and then, only if no single-segment
    candidate is safe, ``w = 2..max_window``: a segment whose risk comes from an
    obstacle met early in it cannot be repaired by itself, because a constant control
    change moves the path by ``~ du t^2 / 2`` after ``t`` seconds.

    Order:

    * ``"rays"`` (default): the candidates on the ``3^m - 1`` rays of the grid through
      the original (axes and diagonals, ``du = dir * i / steps * ranges``). Each ray is
      probed at its largest admissible step and, if that is safe, bisected inward for
      its smallest safe step (this assumes the risk falls monotonically along a ray);
      rays whose remaining steps are not closer than the closest safe candidate found
      are skipped. About ``3^m - 1 + log2(steps)`` checks per safe ray instead of up to
      ``(2 steps + 1)^m``.
    * ``"nearest"``: every grid point in increasing distance; the first safe one wins
      (the exact closest safe grid candidate, at up to ``max_candidates`` checks).

    The safe candidates are tried in increasing distance (ties: larger minimum
    clearance of the candidate's reference to the obstacles, then grid order), and the
    first from which the NLP reaches the goal is kept.

    Backtrack (``backtrack``, last resort, after every window failed): the unsafe
    segment's predecessor ``k = j-1`` is perturbed instead (candidates in increasing
    distance), the NLP re-plans ``k+1..N-1`` from the candidate's end, and the first
    candidate whose new plan is safe through segment ``j`` is kept. This is what repairs
    an unsafe *last* segment, whose own perturbations leave the goal region.

    Skipped without a risk check (not counted): candidates outside the control limits,
    and -- with ``prescreen`` -- candidates whose reference enters an obstacle (its
    density is centred inside it, far above any threshold). At most
    ``max_candidates`` candidates are risk-checked per window.

    NLP failures: after ``max_nlp_failures`` safe candidates in a row from which the NLP
    cannot reach the goal, the window (or the backtrack) is given up and the search moves
    on. The closest safe candidates of one window are close to each other, so when the
    remaining segments cannot get around the next obstacles from the first few, the rest
    rarely can; a larger window or the backtrack gives the NLP more room.
    """

    range_fraction: float = setting(0.4, "Perturbation range per control as a fraction of "
                                    "its span (control_high - control_low), in (0, 1]",
                                    range=(1e-6, 1.0))
    steps: int = setting(4, "Perturbation grid steps per side and control", range=(1, 50))
    ranges: tuple[float, ...] = setting((), "Absolute perturbation range per control (v[, "
                                        "v_z], w); empty = range_fraction of each span")
    order: str = setting("rays", "Candidate order: rays (probe and bisect the grid's rays) "
                         "or nearest (every grid point by distance)", choices=ORDERS)
    max_candidates: int = setting(64, "Candidates risk-checked per unsafe segment and "
                                  "window", range=(1, 100000))
    max_window: int = setting(2, "Most consecutive segments perturbed together",
                              range=(1, 10))
    prescreen: bool = setting(True, "Skip candidates whose reference enters an obstacle "
                              "without a risk check")
    backtrack: bool = setting(True, "Last resort: perturb the unsafe segment's predecessor "
                              "and re-plan the unsafe segment with the NLP")
    max_nlp_failures: int = setting(3, "Safe candidates in a row from which the NLP cannot "
                                    "reach the goal before a window is given up",
                                    range=(1, 1000))

    def __post_init__(self) -> None:
        _check(_is_real(self.range_fraction) and 0 < float(self.range_fraction) <= 1,
               f"search.range_fraction must be in (0, 1], got {self.range_fraction!r}")
        _check(_is_int(self.steps) and 1 <= self.steps <= 50,
               f"search.steps must be an integer in 1..50, got {self.steps!r}")
        _check(isinstance(self.ranges, (tuple, list)),
               f"search.ranges must be a list of numbers, got {self.ranges!r}")
        r = tuple(self.ranges)
        _check(all(_is_real(v) and math.isfinite(float(v)) and float(v) > 0 for v in r),
               f"search.ranges entries must be finite numbers > 0, got {list(r)}")
        object.__setattr__(self, "ranges", tuple(float(v) for v in r))
        _check(self.order in ORDERS, f"search.order must be one of {ORDERS}, got {self.order!r}")
        _check(_is_int(self.max_candidates) and self.max_candidates >= 1,
               f"search.max_candidates must be an integer >= 1, got {self.max_candidates!r}")
        _check(_is_int(self.max_window) and 1 <= self.max_window <= 10,
               f"search.max_window must be an integer in 1..10, got {self.max_window!r}")
        _check(isinstance(self.prescreen, bool), "search.prescreen must be true or false")
        _check(isinstance(self.backtrack, bool), "search.backtrack must be true or false")
        _check(_is_int(self.max_nlp_failures) and self.max_nlp_failures >= 1,
               f"search.max_nlp_failures must be an integer >= 1, got {self.max_nlp_failures!r}")

    def ranges_for(self, config: SystemConfig) -> np.ndarray:
        """Absolute perturbation range per control coordinate for ``config``."""
        m = config.control_dim
        if self.ranges:
            _check(len(self.ranges) == m, f"search.ranges needs {m} entries for the "
                                          f"{config.system}, got {len(self.ranges)}")
            return np.asarray(self.ranges)
        span = np.asarray(config.control_high) - np.asarray(config.control_low)
        return self.range_fraction * span

    def grid(self, config: SystemConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Candidate offsets of the chosen order: ``du`` (K, m), distance (K,), ray id (K,).

        ``"nearest"``: the whole grid without zero (ray id -1). ``"rays"``: the points
        on the rays, ray by ray in ascending step (ray id = index of the direction).
        """
        ranges = self.ranges_for(config)
        m = config.control_dim
        if self.order == "nearest":
            idx = np.array([i for i in product(range(-self.steps, self.steps + 1), repeat=m)
                            if any(i)], dtype=float)
            ray = np.full(len(idx), -1)
        else:
            dirs = [d for d in product((-1, 0, 1), repeat=m) if any(d)]
            idx = np.array([np.asarray(d) * i for d in dirs
                            for i in range(1, self.steps + 1)], dtype=float)
            ray = np.repeat(np.arange(len(dirs)), self.steps)
        return idx / self.steps * ranges, np.linalg.norm(idx / self.steps, axis=1), ray

    def to_dict(self) -> dict[str, Any]:
        return {"range_fraction": self.range_fraction, "steps": self.steps,
                "ranges": list(self.ranges), "order": self.order,
                "max_candidates": self.max_candidates, "max_window": self.max_window,
                "prescreen": self.prescreen, "backtrack": self.backtrack,
                "max_nlp_failures": self.max_nlp_failures}


@dataclass(frozen=True)
class ReplannerSettings:
    """Threshold, safety budget, perturbation search and work limits of Algorithm 1."""

    threshold: float = setting(1e-4, "Risk threshold gamma a verified plan must meet (on "
                               "the upper bounds)", range=(0.0, 1.0))
    #: ``"total"``: accept segment j if the risk of the plan prefix 0..j is <= threshold
    #: (so the whole plan's Eq. 3 risk is <= threshold); ``"per_segment"``: the paper's
    #: literal per-segment check.
    budget: str = setting("total", "total: the prefix 0..j must have risk <= gamma; "
                          "per_segment: each segment (paper's literal rule)", choices=BUDGETS)
    search: PerturbationSearch = nested(PerturbationSearch, "perturbation search",
                                        prefix="search_")
    #: NLP solves per run, the initial one included
    max_nlp_calls: int = setting(40, "NLP solves per run, the initial one included",
                                 range=(1, 100000))
    #: risk checks per run
    max_risk_calls: int = setting(400, "Risk checks per run", range=(1, 1000000))
    #: wall-time budget of one run (checked between calls)
    max_time_s: float = setting(600.0, "Wall-time budget of one run", unit="s",
                                range=(0.1, 86400.0), param="max_time")
    #: m, radius of the goal region the returned plan must end in (the NLP's own
    #: tolerance must not be larger). Not a node parameter: the replanner node sets it
    #: to goal_tolerance_scale x the scenario's goal_tolerance.
    goal_tolerance: float = 0.3
    #: m, obstacles are inflated by this much in the NLP re-plans of the remainder after
    #: a repair (first try, warm-started; if that fails, one cold solve with the real
    #: obstacles). A remainder planned to touch the obstacles is unsafe again at the next
    #: check, and each further repair leaves the NLP less room; 0 is the paper's re-plan.
    replan_inflate: float = setting(0.0, "Obstacles are inflated by this much in the NLP "
                                    "re-plans of the remainder after a repair (then one "
                                    "cold retry with the real obstacles); 0 = the paper's "
                                    "re-plan", unit="m", range=(0.0, 10.0))

    def __post_init__(self) -> None:
        _check(_is_real(self.threshold) and 0 <= float(self.threshold) <= 1,
               f"threshold must be a probability in [0, 1], got {self.threshold!r}")
        _check(self.budget in BUDGETS, f"budget must be one of {BUDGETS}, got {self.budget!r}")
        _check(isinstance(self.search, PerturbationSearch),
               f"search must be a PerturbationSearch, got {type(self.search).__name__}")
        _check(_is_int(self.max_nlp_calls) and self.max_nlp_calls >= 1,
               f"max_nlp_calls must be an integer >= 1, got {self.max_nlp_calls!r}")
        _check(_is_int(self.max_risk_calls) and self.max_risk_calls >= 1,
               f"max_risk_calls must be an integer >= 1, got {self.max_risk_calls!r}")
        _check(_is_real(self.max_time_s) and float(self.max_time_s) > 0,
               f"max_time_s must be a number > 0, got {self.max_time_s!r}")
        _check(_is_real(self.goal_tolerance) and math.isfinite(float(self.goal_tolerance))
               and float(self.goal_tolerance) > 0,
               f"goal_tolerance must be a finite number > 0, got {self.goal_tolerance!r}")
        _check(_is_real(self.replan_inflate) and math.isfinite(float(self.replan_inflate))
               and float(self.replan_inflate) >= 0,
               f"replan_inflate must be a finite number >= 0, got {self.replan_inflate!r}")

    def to_dict(self) -> dict[str, Any]:
        return {"threshold": self.threshold, "budget": self.budget,
                "search": self.search.to_dict(), "max_nlp_calls": self.max_nlp_calls,
                "max_risk_calls": self.max_risk_calls, "max_time_s": self.max_time_s,
                "goal_tolerance": self.goal_tolerance,
                "replan_inflate": self.replan_inflate}


@dataclass
class ReplanResult:
    """Outcome of :meth:`Replanner.run`."""

    feasible: bool             #: a plan reaching the goal region whose every segment is verified
    status: str                #: "safe" | "infeasible"
    reason: str
    states: np.ndarray         #: (N*L+1, n) reference states (the verified prefix when infeasible)
    controls: np.ndarray       #: (N, m) (the verified prefix when infeasible)
    segment_risks: list[float]  #: point estimates (Eq. 3 per segment)
    total_risk: float           #: their sum
    perturbed: list[int]       #: indices of segments replaced by a perturbation
    nlp_calls: int
    risk_calls: int
    time_s: float
    best_candidate_risk: float | None   #: when infeasible: the lowest risk any candidate reached
    #: time from detecting the first unsafe segment to having it verified safe
    time_to_first_safe_s: float | None
    #: upper bound of the verified plan's (prefix's) risk, what acceptance was decided on
    total_risk_upper: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return {"feasible": self.feasible, "status": self.status, "reason": self.reason,
                "controls": self.controls.tolist(), "segment_risks": list(self.segment_risks),
                "total_risk": self.total_risk, "perturbed": list(self.perturbed),
                "nlp_calls": self.nlp_calls, "risk_calls": self.risk_calls,
                "time_s": self.time_s, "best_candidate_risk": self.best_candidate_risk,
                "time_to_first_safe_s": self.time_to_first_safe_s,
                "total_risk_upper": self.total_risk_upper}


class _Budget(Exception):
    """A work limit of the settings was reached."""


@dataclass
class _Search:
    """Statistics of the search for one unsafe segment (for the infeasible reason)."""

    j: int
    checked: int = 0
    skipped_limits: int = 0
    skipped_geometry: int = 0
    safe_found: int = 0
    best: float | None = None     #: lowest decision risk of its candidates
    failure: str = ""             #: why the last safe candidate could not be continued
    unusable: int = 0             #: risk results that were invalid (counted as unsafe)
    last_invalid: str = ""
    notes: list[str] = field(default_factory=list)

    def reason(self, settings: "ReplannerSettings") -> str:
        summary = ((", ".join(self.notes) + "; ") if self.notes else "") + (
            f"{self.skipped_limits} outside the control limits, {self.skipped_geometry} "
            f"entering an obstacle")
        if self.safe_found:
            return (f"{self.safe_found} safe candidate(s), none continues to the goal: "
                    f"{self.failure}; {summary}")
        out = f"no safe perturbation ({summary})"
        if self.unusable:
            out += f"; {self.unusable} unusable risk result(s), last: {self.last_invalid}"
        if self.best is not None:
            out += f"; lowest candidate risk {self.best:.3g} > threshold {settings.threshold:g}"
        return out


@dataclass
class _Repair:
    """Outcome of the search for one unsafe segment."""

    controls: np.ndarray | None    #: the new whole plan (None: no repair)
    plan: PlanResult | None        #: the NLP result of the re-planned remainder
    perturbed: tuple[int, ...]     #: segments whose controls were perturbed
    reason: str = ""


class _Run:
    """State of one :meth:`Replanner.run` call: budgets, counters, the verified prefix."""

    def __init__(self, owner: "Replanner", goal_pos: np.ndarray,
                 obstacles: tuple[Obstacle, ...], unc: InitialUncertainty, n_seg: int, L: int):
        self.o = owner
        self.goal = goal_pos
        self.obstacles = obstacles
        self.unc = unc
        self.N = n_seg
        self.L = L
        self.frozen = 0                   # leading segments that must not change
        self.t0 = time.perf_counter()
        self.nlp_calls = 0
        self.risk_calls = 0
        self.best: float | None = None
        self.perturbed: list[int] = []
        self.verified_controls = np.zeros((0, owner.config.control_dim))
        self.verified_risks: list[SegmentRisk] = []
        self.t_unsafe: float | None = None
        self.t_first_safe: float | None = None
        self.search_best: float | None = None   # best candidate risk of the failed search
        self.dead_ends: list[_Search] = []       # exhausted searches that were backed out of
        self.last_invalid = ""            # why the last unusable risk result was unusable
        #: the last check broke down because of segments before this one (None: unknown):
        #: an invalid result of kind ``domain_start`` at segment k means segment k's start
        #: is already outside the flow model's domain, another kind at k points at k itself
        self.invalid_before: int | None = None

    # -- budgets -----------------------------------------------------------
    def _time_left(self) -> None:
        if time.perf_counter() - self.t0 > self.o.settings.max_time_s:
            raise _Budget(f"time budget of {self.o.settings.max_time_s:g} s exhausted")

    def plan(self, start: np.ndarray, segments: int, warm: PlanResult | None,
             inflate: float | None = None) -> tuple[PlanResult | None, str]:
        """A successful plan of ``segments`` segments from ``start``, or (None, why not).

        A warm-started solve that fails is retried once cold: from a perturbed state the
        old remainder can be a poor guess (ipopt then wanders until its CPU limit while a
        cold start converges in a second). ``inflate`` (m): the obstacles' inflation of the
        first try, by default ``replan_inflate`` (a re-plan after a repair); the initial
        plan uses 0, the real obstacles.
        """
        inflate = float(self.o.settings.replan_inflate if inflate is None else inflate)
        result, why = self._plan_once(start, segments, warm, inflate)
        if result is None and (warm is not None or inflate > 0):
            result, why_cold = self._plan_once(start, segments, None, 0.0)
            why = f"{why}; cold retry with the real obstacles: {why_cold}"
        return result, why

    def _plan_once(self, start: np.ndarray, segments: int, warm: PlanResult | None,
                   inflate: float = 0.0) -> tuple[PlanResult | None, str]:
        self._time_left()
        if self.nlp_calls >= self.o.settings.max_nlp_calls:
            raise _Budget(f"NLP budget of {self.o.settings.max_nlp_calls} solves exhausted")
        self.nlp_calls += 1
        try:
            obstacles = [o.inflated(inflate) for o in self.obstacles] if inflate else \
                self.obstacles
            result = self.o.plan(np.array(start, dtype=float), self.goal.tolist(),
                                 obstacles, segments, warm)
        except Exception as exc:  # noqa: BLE001 - a failing planner (service) = failed plan
            return None, f"the planner raised {type(exc).__name__}: {exc}"
        if not isinstance(result, PlanResult):
            return None, f"the planner returned {type(result).__name__}, not a PlanResult"
        m = self.o.config.control_dim
        if result.success and np.shape(result.controls) != (segments, m):
            return None, (f"the planner returned controls of shape {np.shape(result.controls)}, "
                          f"expected ({segments}, {m})")
        if not result.success:
            return None, result.message
        return result, ""

    def check(self, start: np.ndarray, controls: np.ndarray) -> list[SegmentRisk] | None:
        """Per-segment results of the plan ``controls`` from ``start``, or None: unsafe.

        None when the checker raises, returns an invalid result, fewer segments than
        asked, or a risk or bound that is not a finite number >= 0.
        """
        self._time_left()
        if self.risk_calls >= self.o.settings.max_risk_calls:
            raise _Budget(f"risk-check budget of {self.o.settings.max_risk_calls} calls exhausted")
        self.risk_calls += 1
        self.invalid_before = None
        sc = build_scenario(self.o.config, start, controls, self.L, self.obstacles,
                            initial_std=list(self.unc.std),
                            disturbance_bounds=list(self.unc.disturbance_bounds),
                            initial_mean=list(self.unc.mean),
                            threshold=float(self.o.settings.threshold), horizon=self.L)
        try:
            res = self.o.check(sc)
        except Exception as exc:  # noqa: BLE001 - a failing checker (service) = unsafe
            self.last_invalid = f"the checker raised {type(exc).__name__}: {exc}"
            return None
        if not isinstance(res, RiskResult):
            self.last_invalid = f"the checker returned {type(res).__name__}"
            return None
        if not res.valid:
            self.last_invalid = f"invalid risk result: {res.reason or 'no reason given'}"
            k = res.invalid_segment
            self.invalid_before = None if k is None else (
                k + (0 if res.invalid_kind == "domain_start" else 1))
            return None
        segs = list(res.segments)
        if len(segs) != len(controls):
            self.last_invalid = f"{len(segs)} segment risks for {len(controls)} segments"
            return None
        try:
            values = [(float(x.risk), float(x.risk_upper), float(x.prefix_upper)) for x in segs]
        except (TypeError, ValueError, AttributeError):
            self.last_invalid = "malformed segment risks"
            return None
        if not all(math.isfinite(v) and v >= 0 for row in values for v in row):
            self.last_invalid = "a segment risk or bound is not a finite number >= 0"
            return None
        return segs

    def decision_risk(self, risks: Sequence[SegmentRisk], j: int) -> float:
        """The number compared with the threshold to accept segment j: the upper bound of
        the prefix 0..j (``total``) or of segment j alone (``per_segment``)."""
        if self.o.settings.budget == "total":
            return float(risks[j].prefix_upper)
        return float(risks[j].risk_upper)

    def first_unsafe(self, risks: Sequence[SegmentRisk]) -> int | None:
        thr = self.o.settings.threshold
        for j in range(len(risks)):
            if not self.decision_risk(risks, j) <= thr:
                return j
        return None


class Replanner:
    """Algorithm 1 over a risk checker and an NLP planner given as callables."""

    def __init__(self, config: SystemConfig, check: Checker, plan: PlanFn,
                 settings: ReplannerSettings = ReplannerSettings()):
        if not isinstance(settings, ReplannerSettings):
            raise ConfigError(f"settings must be a ReplannerSettings, got {type(settings).__name__}")
        _check(callable(check) and callable(plan), "check and plan must be callables")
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
            frozen: int = 0) -> ReplanResult:
        """Plan ``segments`` segments from ``start`` into the goal region, every one verified.

        ``initial_plan`` (a plan from ``start`` with ``segments`` segments of
        ``steps_per_segment`` steps) replaces the first NLP solve, e.g. a reference
        received from elsewhere. ``frozen`` segments at its front are never changed (the
        segment a robot is already executing, when the next plan is prepared on the move):
        they are checked like the others, and the run is infeasible if one is unsafe.
        Raises :class:`ConfigError` for malformed inputs, never for a plan that cannot be
        made safe.
        """
        cfg = self.config
        n, p = cfg.state_dim, cfg.position_dim
        q0 = np.asarray(start, dtype=float).ravel()
        _check(q0.size == n and bool(np.all(np.isfinite(q0))),
               f"start must be {n} finite numbers (a full {cfg.system} state)")
        g = np.asarray(goal, dtype=float).ravel()
        _check(g.size in (p, n) and bool(np.all(np.isfinite(g))),
               f"goal must be {p} (position) or {n} (state) finite numbers")
        _check(_is_int(segments) and segments >= 1,
               f"segments must be an integer >= 1, got {segments!r}")
        _check(_is_int(steps_per_segment) and 1 <= steps_per_segment <= cfg.horizon,
               f"steps_per_segment must be in 1..{cfg.horizon}, got {steps_per_segment!r}")
        _check(isinstance(uncertainty, InitialUncertainty)
               and uncertainty.error_dim == cfg.error_dim
               and uncertainty.disturbance_dim == cfg.disturbance_dim,
               f"uncertainty must be an InitialUncertainty of the {cfg.system}")
        obs = tuple(obstacles)
        _check(all(isinstance(o, Obstacle) for o in obs), "obstacles must be Obstacle instances")
        obs = check_obstacles(obs, p)
        _check(_is_int(frozen) and 0 <= frozen <= segments,
               f"frozen must be an integer in 0..segments, got {frozen!r}")
        _check(frozen == 0 or initial_plan is not None, "frozen segments need an initial_plan")
        if initial_plan is not None:
            self._check_plan(initial_plan, q0, int(segments), int(steps_per_segment))
        run = _Run(self, g[:p], obs, uncertainty, int(segments), int(steps_per_segment))
        run.frozen = int(frozen)
        try:
            return self._run(run, q0, initial_plan)
        except _Budget as exc:
            return self._infeasible(run, q0, str(exc))

    # ------------------------------------------------------------------ algorithm
    def _check_plan(self, plan: PlanResult, q0: np.ndarray, N: int, L: int) -> None:
        m, n = self.config.control_dim, self.config.state_dim
        _check(isinstance(plan, PlanResult), "a plan must be a PlanResult")
        _check(np.shape(plan.controls) == (N, m),
               f"the plan has controls of shape {np.shape(plan.controls)}, expected ({N}, {m})")
        _check(np.shape(plan.states) == (N * L + 1, n),
               f"the plan has states of shape {np.shape(plan.states)}, expected "
               f"({N * L + 1}, {n}) for {N} segments of {L} steps")
        _check(bool(np.allclose(np.asarray(plan.states)[0], q0, atol=1e-6)),
               "the plan does not start at the start state")

    def _run(self, run: _Run, q0: np.ndarray, initial: PlanResult | None) -> ReplanResult:
        N, L = run.N, run.L
        if initial is not None:
            plan, why = (initial, "") if initial.success else (None, initial.message)
        else:
            plan, why = run.plan(q0, N, None, inflate=0.0)
        if plan is None:
            return self._infeasible(run, q0, f"initial NLP plan failed: {why}")
        controls = np.array(plan.controls, dtype=float)
        # Depth-first over repairs: each frame is an unsafe segment with the generator of
        # its repaired plans (closest first). A dead end later on resumes the latest
        # frame with its next repair; an exhausted first frame means infeasible.
        stack: list[tuple[int, Iterator[_Repair], _Search, _Repair | None]] = []
        root: tuple[int, _Search] | None = None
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
            fr = _Search(j)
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

    def _first_unsafe_incremental(self, run: _Run, q0: np.ndarray, controls: np.ndarray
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
    def _window_candidates(self, run: _Run, fr: "_Search", states: np.ndarray,
                           controls: np.ndarray, j: int, w: int
                           ) -> list[tuple[np.ndarray, float, float, int]]:
        """Admissible candidates (window controls (w, m), distance, clearance, ray) of window
        ``j-w+1..j`` in grid order; counts the skipped ones."""
        L, p = run.L, self.config.position_dim
        first = j - w + 1
        q_s = states[first * L]
        base = controls[first:j + 1]
        out = []
        for du, dist, ray in zip(self._du, self._dist, self._ray):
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

    def _decide(self, run: _Run, fr: "_Search", risks: list[SegmentRisk] | None, first: int,
                j: int) -> bool | None:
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

    def _verify(self, run: _Run, fr: "_Search", q0: np.ndarray, controls: np.ndarray, j: int,
                w: int, window: np.ndarray) -> bool | None:
        """Risk-check the prefix 0..j with the window replaced (None: no usable result,
        e.g. outside the flow model's domain, which counts as unsafe)."""
        prefix = np.vstack([controls[:j - w + 1], window])
        fr.checked += 1
        return self._decide(run, fr, run.check(q0, prefix), j - w + 1, j)

    @staticmethod
    def _broken_before(run: _Run, fr: "_Search", j: int, w: int) -> bool:
        """Whether the last (unusable) check broke down before window j-w+1..j (its start
        errors leave the flow model's domain): then no candidate of the window can help."""
        if run.invalid_before is None or run.invalid_before > j - w + 1:
            return False
        fr.notes.append(f"window {w}: checks break down before it ({run.last_invalid})")
        return True

    def _safe_candidates(self, run: _Run, fr: "_Search", q0: np.ndarray, states: np.ndarray,
                         controls: np.ndarray, j: int, w: int) -> Iterator[np.ndarray]:
        """Safe window controls for segment j, closest first (see PerturbationSearch)."""
        cands = self._window_candidates(run, fr, states, controls, j, w)
        limit = fr.checked + self.settings.search.max_candidates
        key = (lambda i: (round(cands[i][1], 9), -cands[i][2], i))
        if self.settings.search.order == "nearest":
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

    def _repairs(self, run: _Run, fr: "_Search", q0: np.ndarray, controls: np.ndarray,
                 j: int) -> Iterator[_Repair]:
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
                        yield _Repair(prefix, None, touched)
                    else:
                        fr.failure = "safe candidates of the last segment end outside the goal"
                    continue
                rest, why = run.plan(end, N - j - 1, warm)
                if rest is not None:
                    failures = 0
                    yield _Repair(np.vstack([prefix, np.asarray(rest.controls, dtype=float)]),
                                  rest, touched)
                else:
                    failures += 1
                    fr.failure = f"the NLP from a safe candidate failed ({why})"
            fr.notes.append(f"window {w}: {fr.checked - before} risk-checked")
        if self.settings.search.backtrack and j - 1 >= run.frozen:
            before = fr.checked
            yield from self._backtrack(run, fr, q0, states, controls, j, warm)
            fr.notes.append(f"backtrack to segment {j - 1}: {fr.checked - before} risk-checked")

    def _backtrack(self, run: _Run, fr: "_Search", q0: np.ndarray, states: np.ndarray,
                   controls: np.ndarray, j: int, warm: PlanResult) -> Iterator[_Repair]:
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
                yield _Repair(new, rest, (k,))

    def _infeasible(self, run: _Run, q0: np.ndarray, reason: str) -> ReplanResult:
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
        from density_planner_ros.core.risk import PrefixCache
        self.estimator = estimator
        self.flow = flow
        self.cache = PrefixCache(max_entries)

    def __call__(self, scenario: RiskScenario) -> RiskResult:
        return self.estimator.estimate(scenario, self.flow, cache=self.cache)


def direct_replanner(config: SystemConfig, settings: ReplannerSettings = ReplannerSettings(),
                     *, estimator: str = "barycentric", samples: int = 1000, seed: int = 0,
                     flow: Any = "network", planner_settings: PlannerSettings | None = None
                     ) -> Replanner:
    """Algorithm 1 wired to the core estimator and :class:`ReferencePlanner` (no ROS).

    ``flow`` is ``"network"`` / ``"exact"`` or an already built flow model (to share one
    loaded network between replanners). The checker is a :class:`CachedChecker`
    (identical numbers, fewer segments computed). The NLP's goal tolerance must not
    exceed ``settings.goal_tolerance`` (the replanner checks the goal region itself);
    by default it is the same.
    """
    from density_planner_ros.core.density.flow import make_flow
    from density_planner_ros.core.risk import make_estimator
    planner_settings = planner_settings or PlannerSettings(goal_tolerance=settings.goal_tolerance)
    _check(planner_settings.goal_tolerance <= settings.goal_tolerance,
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
