"""The test of distance-based re-planning (the evaluation's ``dr=<m>`` methods), in the
estimator interface so Algorithm 1 can run it in place of a risk estimate: no uncertainty,
no flow, only the reference's own distance to the obstacles. Not one of the risk
estimators (:data:`~density_planner_ros.core.risk.ESTIMATORS`): it estimates no probability.
"""
from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from density_planner_ros.core.model.config import ConfigError
from density_planner_ros.core.risk.base import Estimator, PrefixCache, reference_states
from density_planner_ros.core.risk.result import RiskResult, stepwise_segments
from density_planner_ros.core.world.geometry import surface_distances
from density_planner_ros.core.world.scenario import RiskScenario


class DistanceTest(Estimator):
    """The test of distance-based re-planning (``dr=<m>``): each step counts the obstacles
    whose surface the reference itself comes within ``distance`` of -- no uncertainty, no
    flow. With threshold 0 a segment is unsafe exactly when it breaks the safety distance,
    so Algorithm 1 repairs the plan until every segment keeps it."""

    name = "distance"
    bound_method = "deterministic: the reference's own distance to the obstacles"

    def __init__(self, distance: float):
        super().__init__(samples=10, seed=0, model_margin=0.0)
        if not (isinstance(distance, (int, float)) and math.isfinite(distance)
                and distance >= 0):
            raise ConfigError(f"distance must be a number of metres >= 0, got {distance!r}")
        self.distance = float(distance)

    def identity(self) -> tuple:
        return super().identity() + (self.distance,)

    def _run(self, sc: RiskScenario, flow: Any, result: RiskResult, margins: np.ndarray,
             cache: PrefixCache | None) -> None:
        t0 = time.perf_counter()
        N, L, pdim = sc.segments, sc.steps_per_segment, sc.config.position_dim
        pos = reference_states(sc)[1:, :pdim].reshape(N, L, pdim)
        count = (surface_distances(pos, sc.obstacles) < self.distance).sum(axis=-1)
        count = count.astype(float)
        per_segment = (time.perf_counter() - t0) / max(N, 1)
        segments, plan = stepwise_segments(list(count), [np.zeros(L)] * N, sc.threshold,
                                           self.confidence, 0.0, [per_segment] * N)
        result.segments = segments
        result.excluded_mass = 0.0
        result.std_error = 0.0
        result.total_risk_upper_value = plan["total_risk_upper"]
        result.collision_probability_upper_value = plan["collision_probability_upper"]
        result.samples_used = 0
