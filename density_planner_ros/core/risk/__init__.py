"""Per-segment collision risk from the learned density (paper Sec. 3.2, Eq. 3 and 4).

* :mod:`.result` -- what a check says: the Eq. 3 risk and the probability of touching
  an obstacle, per segment and per plan, with standard errors and upper bounds;
* :mod:`.base` -- the estimator interface, the chained push, the model margin, the
  prefix cache;
* :mod:`.importance` -- importance sampling (the fast default) and Monte Carlo through
  the flow model: weighted trajectories, pushed and tested by :mod:`.plan_geometry`,
  drawn from the densities of :mod:`.proposals`;
* :mod:`.stepwise` -- the paper's barycentric estimator (over the errors, and over the
  joint (error, disturbance) samples), nearest-neighbour
  interpolation and the worst-case ``reach`` baseline: one term per step;
* :mod:`.distance` -- not a risk estimator: the deterministic distance test of the
  evaluation's distance-based re-planning, in the same interface.

Estimators are selected by name (:data:`ESTIMATORS`, :func:`make_estimator`).
"""
from __future__ import annotations

from functools import lru_cache
from typing import Any

from density_planner_ros.core.model import names
from density_planner_ros.core.risk.base import (
    AUTO,
    Estimator,
    PrefixCache,
    SampleSet,
    SegmentPush,
    propagate,
    reachable_points,
    reference_states,
    relevant_obstacles,
)
from density_planner_ros.core.risk.importance import (
    ImportanceEstimator,
    MonteCarloEstimator,
)
from density_planner_ros.core.risk.result import (
    DEFAULT_CONFIDENCE,
    INVALID_KINDS,
    EstimateInvalid,
    RiskResult,
    SegmentRisk,
    clopper_pearson,
    guarded_estimate,
)
from density_planner_ros.core.risk.stepwise import (
    BarycentricEstimator,
    JointBarycentricEstimator,
    NearestEstimator,
    ReachEstimator,
    StepwiseEstimator,
)
import inspect

ESTIMATORS: dict[str, type[Estimator]] = {
    cls.name: cls for cls in (BarycentricEstimator, JointBarycentricEstimator, NearestEstimator,
                              MonteCarloEstimator, ImportanceEstimator, ReachEstimator)}
assert tuple(ESTIMATORS) == names.ESTIMATOR_NAMES, "core/model/names.py is out of date"
DEFAULT_ESTIMATOR = names.DEFAULT_ESTIMATOR


def make_estimator(name: str, **kwargs: Any) -> Estimator:
    """Estimator by name (see :data:`ESTIMATORS`); keyword arguments it does not take
    (``hull_samples`` for the trajectory estimators, say) are dropped."""
    try:
        cls = ESTIMATORS[name]
    except KeyError:
        raise ValueError(f"unknown estimator {name!r}; expected one of {sorted(ESTIMATORS)}") from None
    known = set().union(*(_parameters(c) for c in ESTIMATORS.values()))
    unknown = set(kwargs) - known
    if unknown:
        raise ValueError(f"unknown estimator settings {sorted(unknown)}")
    accepted = _parameters(cls)
    return cls(**{k: v for k, v in kwargs.items() if k in accepted})


@lru_cache(maxsize=None)
def _parameters(cls: type) -> frozenset[str]:
    """Keyword arguments the constructors of ``cls`` (and its bases) accept."""
    names: set[str] = set()
    for klass in cls.__mro__:
        if "__init__" in vars(klass):
            names |= set(inspect.signature(klass.__init__).parameters) - {"self", "kwargs"}
    return frozenset(names)


__all__ = ["AUTO", "BarycentricEstimator", "DEFAULT_CONFIDENCE", "DEFAULT_ESTIMATOR",
           "ESTIMATORS", "INVALID_KINDS", "EstimateInvalid", "Estimator", "ImportanceEstimator",
           "JointBarycentricEstimator",
           "MonteCarloEstimator", "NearestEstimator", "PrefixCache", "ReachEstimator",
           "RiskResult", "SampleSet", "SegmentPush", "SegmentRisk", "StepwiseEstimator",
           "clopper_pearson", "guarded_estimate", "make_estimator", "propagate",
           "reachable_points", "reference_states", "relevant_obstacles"]
