"""What one Algorithm 1 run of the replanner's executive asked its services, and whether
they answered (:mod:`density_planner_ros.core.executive.replanner`).

Every risk check's reply is kept by the controls it checked (the final whole-plan check of
a result is looked up there) and the run's first check (the plan before any repair). A
check whose result is :data:`UNAVAILABLE`, or a plan request of that status, means no
service answered: nothing was judged, so every later call of the run fails at once
instead of waiting on the silent service again.
"""
from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

from density_planner_ros.core.executive.certificate import Certificate
from density_planner_ros.core.planning.nlp_planner import PlanResult
from density_planner_ros.core.risk.result import RiskResult
from density_planner_ros.core.world.scenario import RiskScenario

#: ``RiskResult.invalid_kind`` of a check no checker answered, and ``PlanResult.status`` of a
#: plan request no planner answered
UNAVAILABLE = "unavailable"


def controls_key(controls: np.ndarray) -> bytes:
    """The key of a plan's controls in :attr:`RunRecord.checks`."""
    return np.ascontiguousarray(controls, dtype=float).tobytes()


class RunRecord:
    """What one Algorithm 1 run checked: every reply by controls, the first check, and why
    a service did not answer (module doc)."""

    def __init__(self) -> None:
        self.checks: dict[bytes, tuple[RiskResult, Certificate]] = {}
        self.first: tuple[np.ndarray, np.ndarray, RiskResult] | None = None
        self.unavailable = ""

    def check(self, fn: Callable[[RiskScenario], Any], scenario: RiskScenario) -> RiskResult:
        """``fn(scenario)`` (a RiskResult, or it with the reply's certificate), recorded."""
        if self.unavailable:
            return RiskResult("", "", 0, float(scenario.threshold), valid=False,
                              reason=self.unavailable, invalid_kind=UNAVAILABLE)
        out = fn(scenario)
        result, cert = out if isinstance(out, tuple) else (out, Certificate.from_result(out))
        if not result.valid and result.invalid_kind == UNAVAILABLE:
            self.unavailable = f"risk check: {result.reason or 'no answer'}"
        self.checks[controls_key(scenario.controls)] = (result, cert)
        if self.first is None:
            self.first = (np.asarray(scenario.start, float),
                          np.asarray(scenario.controls, float), result)
        return result

    def plan(self, fn: Callable[..., PlanResult], state_dim: int, control_dim: int,
             *args: Any) -> PlanResult:
        """``fn(*args)``, or at once a failed plan once a service did not answer."""
        if self.unavailable:
            return PlanResult(False, UNAVAILABLE, self.unavailable, np.zeros((1, state_dim)),
                              np.zeros((1, control_dim)), math.inf, 0.0, 0)
        out = fn(*args)
        if isinstance(out, PlanResult) and out.status == UNAVAILABLE:
            self.unavailable = f"reference plan: {out.message or 'no answer'}"
        return out
