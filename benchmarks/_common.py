"""Shared helpers of the benchmark scripts: ground truth sized for the probability at hand."""
from __future__ import annotations

import math
import os
import sys

from density_planner_ros.core.ground_truth import GroundTruth, ground_truth
from density_planner_ros.core.scenario import RiskScenario

os.environ.setdefault("OMP_NUM_THREADS", "1")  # numpy/qhull and torch share 2 cores


def sized_ground_truth(scenario: RiskScenario, seed: int, minimum: int = 1_000_000,
                       maximum: int = 20_000_000, per_event: float = 200.0) -> GroundTruth:
    """Monte Carlo with at least ``per_event / p`` rollouts (DESIGN: >= 100 / p)."""
    gt = ground_truth(scenario, minimum, seed, progress=sys.stderr.isatty())
    p = gt.total_risk
    if p > 0 and per_event / p > minimum:
        n = min(maximum, int(math.ceil(per_event / p / 1e6) * 1e6))
        gt = ground_truth(scenario, n, seed, progress=sys.stderr.isatty())
    return gt
