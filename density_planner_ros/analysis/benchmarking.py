"""What the benchmark scripts share: ground truth sized for the probability at hand."""
from __future__ import annotations

import math
import sys

from density_planner_ros.core.risk.ground_truth import GroundTruth, ground_truth
from density_planner_ros.core.world.scenario import RiskScenario


def sized_ground_truth(scenario: RiskScenario, seed: int, minimum: int = 1_000_000,
                       maximum: int = 20_000_000, per_event: float = 200.0,
                       rel_se: float | None = None) -> GroundTruth:
    """Monte Carlo with at least ``per_event / p`` rollouts (docs/design.md: >= 100 / p) and, with
    ``rel_se``, enough for a standard error of at most ``rel_se * p``.

    The per-event rule alone undersizes the truth of a long contact: the total risk sums
    the steps a rollout spends inside, so one collision counts several times and the
    error is larger than a binomial one (``GroundTruth.standard_error``); a benchmark that
    compares estimators at the 10 % level needs the truth well inside that.
    """
    gt = ground_truth(scenario, minimum, seed, progress=sys.stderr.isatty())
    p = gt.total_risk
    if p <= 0:
        return gt
    need = per_event / p
    if rel_se is not None:
        need = max(need, gt.rollouts * (gt.standard_error() / (rel_se * p)) ** 2)
    if need > minimum:
        n = min(maximum, int(math.ceil(need / 1e6) * 1e6))
        gt = ground_truth(scenario, n, seed, progress=sys.stderr.isatty())
    return gt
