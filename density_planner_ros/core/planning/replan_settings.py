"""The settings and result of Algorithm 1 (:mod:`.algorithm1`): the perturbation grid of
an unsafe segment's candidates (:class:`PerturbationSearch`), the threshold, safety budget
and work limits (:class:`ReplannerSettings`), what a run returns (:class:`ReplanResult`),
and the two callables it runs on (:data:`Checker`, :data:`PlanFn`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import product
from typing import Any, Callable, Sequence

import numpy as np

from density_planner_ros.core.model.config import ConfigError, SystemConfig
from density_planner_ros.core.model.defaults import DEFAULT_THRESHOLD
from density_planner_ros.core.world.geometry import Obstacle
from density_planner_ros.core.planning.nlp_planner import PlanResult
from density_planner_ros.core.risk.result import RiskResult
from density_planner_ros.core.world.scenario import RiskScenario
from density_planner_ros.core.model.settings import nested, setting

#: Risk of a whole plan prefix (segments 0..j): ``segments[k].risk`` for k = 0..j.
Checker = Callable[[RiskScenario], RiskResult]
#: ``(start_state, goal, obstacles, segments, warm_start) -> PlanResult``.
PlanFn = Callable[[np.ndarray, Sequence[float], Sequence[Obstacle], int, "PlanResult | None"],
                  PlanResult]

BUDGETS = ("total", "per_segment")
ORDERS = ("rays", "nearest", "random")


def is_int(value: Any) -> bool:
    """An integer setting (numpy's too), not a bool."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def is_real(value: Any) -> bool:
    """A real-number setting (numpy's too), not a bool or NaN."""
    return (isinstance(value, (int, float, np.integer, np.floating))
            and not isinstance(value, bool) and not math.isnan(float(value)))


def require(cond: bool, message: str) -> None:
    """A one-line ConfigError unless ``cond``."""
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
    * ``"random"``: ``max_candidates`` offsets drawn uniformly from the admissible part
      of the box ``|du_k| <= ranges_k`` (where ``u + du`` is within the control limits)
      with the generator of ``seed`` (no grid: ``steps`` is unused), checked in
      increasing distance like ``"nearest"``. Another seed is another set of
      candidates; the replanner's escalation at a hold draws a new one per retry, so its
      retries do not repeat one search. Only the candidates are drawn: each is
      risk-checked like any other.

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
    order: str = setting("rays", "Candidate order: rays (probe and bisect the grid's rays), "
                         "nearest (every grid point by distance) or random (max_candidates "
                         "seeded uniform draws in the range, by distance)", choices=ORDERS)
    seed: int = setting(0, "Seed of the candidates of order random", range=(0, 2**31 - 1))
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
        require(is_real(self.range_fraction) and 0 < float(self.range_fraction) <= 1,
                f"search.range_fraction must be in (0, 1], got {self.range_fraction!r}")
        require(is_int(self.steps) and 1 <= self.steps <= 50,
                f"search.steps must be an integer in 1..50, got {self.steps!r}")
        require(isinstance(self.ranges, (tuple, list)),
                f"search.ranges must be a list of numbers, got {self.ranges!r}")
        r = tuple(self.ranges)
        require(all(is_real(v) and math.isfinite(float(v)) and float(v) > 0 for v in r),
                f"search.ranges entries must be finite numbers > 0, got {list(r)}")
        object.__setattr__(self, "ranges", tuple(float(v) for v in r))
        require(self.order in ORDERS, f"search.order must be one of {ORDERS}, got {self.order!r}")
        require(is_int(self.seed) and 0 <= self.seed <= 2**31 - 1,
                f"search.seed must be an integer in 0..2^31-1, got {self.seed!r}")
        require(is_int(self.max_candidates) and self.max_candidates >= 1,
                f"search.max_candidates must be an integer >= 1, got {self.max_candidates!r}")
        require(is_int(self.max_window) and 1 <= self.max_window <= 10,
                f"search.max_window must be an integer in 1..10, got {self.max_window!r}")
        require(isinstance(self.prescreen, bool), "search.prescreen must be true or false")
        require(isinstance(self.backtrack, bool), "search.backtrack must be true or false")
        require(is_int(self.max_nlp_failures) and self.max_nlp_failures >= 1,
                f"search.max_nlp_failures must be an integer >= 1, got {self.max_nlp_failures!r}")

    def ranges_for(self, config: SystemConfig) -> np.ndarray:
        """Absolute perturbation range per control coordinate for ``config``."""
        m = config.control_dim
        if self.ranges:
            require(len(self.ranges) == m, f"search.ranges needs {m} entries for the "
                                          f"{config.system}, got {len(self.ranges)}")
            return np.asarray(self.ranges)
        span = np.asarray(config.control_high) - np.asarray(config.control_low)
        return self.range_fraction * span

    def grid(self, config: SystemConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Candidate offsets of the chosen order: ``du`` (K, m), distance (K,), ray id (K,).

        ``"nearest"``: the whole grid without zero (ray id -1). ``"rays"``: the points
        on the rays, ray by ray in ascending step (ray id = index of the direction).
        ``"random"``: ``max_candidates`` seeded draws in ``[-1, 1]^m`` (ray id -1), the
        fractions of the admissible interval of each coordinate that
        :meth:`admissible` maps to offsets once the controls they perturb are known.
        """
        ranges = self.ranges_for(config)
        m = config.control_dim
        if self.order == "random":
            unit = np.random.default_rng(self.seed).uniform(-1.0, 1.0, (self.max_candidates, m))
            return unit, np.linalg.norm(unit, axis=1), np.full(len(unit), -1)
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

    def admissible(self, config: SystemConfig, unit: np.ndarray, base: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
        """Order ``"random"``: the offsets (K, m) and their distances (K,) of the draws
        ``unit`` (K, m) in ``[-1, 1]`` for the controls ``base`` (w, m) of a window: each
        coordinate spread over the part of ``[-ranges, ranges]`` that keeps every control
        of the window within the limits."""
        ranges = self.ranges_for(config)
        lo = np.maximum(-ranges, np.max(np.asarray(config.control_low) - base, axis=0))
        hi = np.minimum(ranges, np.min(np.asarray(config.control_high) - base, axis=0))
        hi = np.maximum(hi, lo)
        du = lo + (np.asarray(unit) + 1.0) / 2.0 * (hi - lo)
        return du, np.linalg.norm(du / ranges, axis=1)

    def to_dict(self) -> dict[str, Any]:
        return {"range_fraction": self.range_fraction, "steps": self.steps,
                "ranges": list(self.ranges), "order": self.order, "seed": self.seed,
                "max_candidates": self.max_candidates, "max_window": self.max_window,
                "prescreen": self.prescreen, "backtrack": self.backtrack,
                "max_nlp_failures": self.max_nlp_failures}


@dataclass(frozen=True)
class ReplannerSettings:
    """Threshold, safety budget, perturbation search and work limits of Algorithm 1."""

    threshold: float = setting(DEFAULT_THRESHOLD, "Risk threshold gamma a verified plan "
                               "must meet (on the upper bounds)", range=(0.0, 1.0))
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
        require(is_real(self.threshold) and 0 <= float(self.threshold) <= 1,
                f"threshold must be a probability in [0, 1], got {self.threshold!r}")
        require(self.budget in BUDGETS, f"budget must be one of {BUDGETS}, got {self.budget!r}")
        require(isinstance(self.search, PerturbationSearch),
                f"search must be a PerturbationSearch, got {type(self.search).__name__}")
        require(is_int(self.max_nlp_calls) and self.max_nlp_calls >= 1,
                f"max_nlp_calls must be an integer >= 1, got {self.max_nlp_calls!r}")
        require(is_int(self.max_risk_calls) and self.max_risk_calls >= 1,
                f"max_risk_calls must be an integer >= 1, got {self.max_risk_calls!r}")
        require(is_real(self.max_time_s) and float(self.max_time_s) > 0,
                f"max_time_s must be a number > 0, got {self.max_time_s!r}")
        require(is_real(self.goal_tolerance) and math.isfinite(float(self.goal_tolerance))
                and float(self.goal_tolerance) > 0,
                f"goal_tolerance must be a finite number > 0, got {self.goal_tolerance!r}")
        require(is_real(self.replan_inflate) and math.isfinite(float(self.replan_inflate))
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
