"""The state of one Algorithm 1 run (:meth:`.algorithm1.Replanner.run`): its work budgets,
the NLP and risk calls it makes through the run's callables (each result checked: a failing
planner is a failed plan, a failing or malformed checker an unsafe plan), the verified
prefix, and the statistics of each unsafe segment's search.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Protocol, Sequence

import numpy as np

from density_planner_ros.core.world.geometry import Obstacle
from density_planner_ros.core.planning.nlp_planner import PlanResult
from density_planner_ros.core.risk.result import RiskResult, SegmentRisk
from density_planner_ros.core.world.scenario import build_scenario
from density_planner_ros.core.model.config import SystemConfig
from density_planner_ros.core.model.uncertainty import InitialUncertainty
from density_planner_ros.core.planning.replan_settings import Checker, PlanFn, ReplannerSettings


class Owner(Protocol):
    """What a run uses of its :class:`~.algorithm1.Replanner`: the system, the settings and
    the two callables (read at each call: a caller may swap ``plan`` between runs)."""

    config: SystemConfig
    settings: ReplannerSettings
    check: Checker
    plan: PlanFn


class BudgetExhausted(Exception):
    """A work limit of the settings was reached."""


@dataclass
class SegmentSearch:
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

    def reason(self, settings: ReplannerSettings) -> str:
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
class Repair:
    """Outcome of the search for one unsafe segment."""

    controls: np.ndarray | None    #: the new whole plan (None: no repair)
    plan: PlanResult | None        #: the NLP result of the re-planned remainder
    perturbed: tuple[int, ...]     #: segments whose controls were perturbed
    reason: str = ""


class RunState:
    """State of one :meth:`Replanner.run` call: budgets, counters, the verified prefix."""

    def __init__(self, owner: Owner, goal_pos: np.ndarray,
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
        self.dead_ends: list[SegmentSearch] = []       # exhausted searches that were backed out of
        self.last_invalid = ""            # why the last unusable risk result was unusable
        #: the last check broke down because of segments before this one (None: unknown):
        #: an invalid result of kind ``domain_start`` at segment k means segment k's start
        #: is already outside the flow model's domain, another kind at k points at k itself
        self.invalid_before: int | None = None

    # -- budgets -----------------------------------------------------------
    def _time_left(self) -> None:
        if time.perf_counter() - self.t0 > self.o.settings.max_time_s:
            raise BudgetExhausted(f"time budget of {self.o.settings.max_time_s:g} s exhausted")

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
            raise BudgetExhausted(f"NLP budget of {self.o.settings.max_nlp_calls} solves exhausted")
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
            raise BudgetExhausted(f"risk-check budget of {self.o.settings.max_risk_calls} calls "
                                  "exhausted")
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
