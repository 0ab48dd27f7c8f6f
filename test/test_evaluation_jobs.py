"""`evaluate --jobs N` (issue 18, item 4): environments evaluated by worker processes give the
report one process gives -- every method's feasibility, plan, estimated risk and true-system
collision probability -- whatever the number of workers (only wall times differ)."""
from __future__ import annotations

import pytest

from density_planner_ros.core.config import ConfigError
from density_planner_ros.core.evaluation import evaluate, without_times

SMALL = dict(envs=2, rollouts=2000, samples=200, methods=("original", "d=0.1", "ours"))


def test_two_workers_give_the_report_of_one():
    one = evaluate("car", seed=5, jobs=1, **SMALL)
    two = evaluate("car", seed=5, jobs=2, **SMALL)
    assert len(one.environments) == 2
    assert any(o.collision_probability is not None for outs in one.outcomes
               for o in outs.values())
    assert without_times(one.to_dict()) == without_times(two.to_dict())


def test_jobs_must_be_a_positive_integer():
    with pytest.raises(ConfigError, match="jobs"):
        evaluate("car", seed=5, jobs=0, **SMALL)
