"""The replanner executive's two services on the core, without ROS
(:func:`direct_services`): what ``/estimate_risk`` and ``/plan_reference`` compute, for
:class:`~density_planner_ros.core.executive.replanner.RecedingHorizon` in tests, benchmarks
and offline runs.
"""
from __future__ import annotations

from typing import Any

from density_planner_ros.core.density.flow import make_flow
from density_planner_ros.core.executive.replanner import CheckFn, PlanFn
from density_planner_ros.core.model.config import SystemConfig
from density_planner_ros.core.model.defaults import DEFAULT_SAMPLES
from density_planner_ros.core.planning.nlp_planner import PlannerSettings, ReferencePlanner
from density_planner_ros.core.risk import make_estimator
from density_planner_ros.core.risk.result import RiskResult
from density_planner_ros.core.world.scenario import RiskScenario


def direct_services(config: SystemConfig, *, estimator: str = "importance",
                    samples: int = DEFAULT_SAMPLES, seed: int = 0, flow: Any = "network",
                    inflate: float = 0.0, max_cpu_time: float = 10.0
                    ) -> tuple[CheckFn, PlanFn]:
    """The checker and planner of :class:`RecedingHorizon` on the core, without ROS: the
    estimator over the flow model (what ``/estimate_risk`` computes) and the NLP with
    ``inflate`` added to every obstacle (what ``/plan_reference`` does), one
    :class:`~density_planner_ros.core.planning.nlp_planner.ReferencePlanner` per goal
    tolerance."""
    model = make_flow(flow, config) if isinstance(flow, str) else flow
    est = make_estimator(estimator, samples=samples, seed=seed)
    planners: dict[float, ReferencePlanner] = {}

    def check(scenario: RiskScenario) -> RiskResult:
        return est.estimate(scenario, model)

    def plan(start, goal, obstacles, segments, warm, goal_tolerance):
        key = round(float(goal_tolerance), 9)
        if key not in planners:
            planners[key] = ReferencePlanner(config, PlannerSettings(
                goal_tolerance=key, max_cpu_time=max_cpu_time))
        return planners[key].plan(start, goal, obstacles, segments=segments,
                                  inflate=inflate, warm_start=warm)
    return check, plan
