"""`evaluate --jobs N` and `--scheduler`: environments evaluated by worker
processes or on a Dask cluster give the report one process gives -- every method's
feasibility, plan, estimated risk and true-system collision probability -- whatever the
number of workers (only wall times differ)."""
from __future__ import annotations

import pytest

from density_planner_ros.core.model.config import ConfigError
from density_planner_ros.analysis.evaluation import evaluate, without_times

SMALL = dict(envs=2, rollouts=2000, samples=200, methods=("original", "d=0.1", "ours"))


@pytest.fixture(scope="module")
def one():
    return evaluate("car", seed=5, jobs=1, **SMALL)


def test_two_workers_give_the_report_of_one(one):
    two = evaluate("car", seed=5, jobs=2, **SMALL)
    assert len(one.environments) == 2
    assert any(o.collision_probability is not None for outs in one.outcomes
               for o in outs.values())
    assert without_times(one.to_dict()) == without_times(two.to_dict())


def test_a_dask_cluster_gives_the_report_of_one(one):
    """A real LocalCluster: a scheduler and two worker processes talking TCP on
    127.0.0.1."""
    cluster = evaluate("car", seed=5, scheduler="local:2", **SMALL)
    assert without_times(one.to_dict()) == without_times(cluster.to_dict())


@pytest.mark.parametrize("scheduler, needle", [
    ("local:0", "N >= 1"), ("local:x", "N >= 1"), ("somehost:8786", "expected local:N"),
    ("", "scheduler must be")])
def test_bad_schedulers_are_refused_before_any_work(scheduler, needle):
    with pytest.raises(ConfigError, match=needle):
        evaluate("car", seed=5, scheduler=scheduler, **SMALL)


def test_jobs_and_a_scheduler_exclude_each_other():
    with pytest.raises(ConfigError, match="exclude each other"):
        evaluate("car", seed=5, jobs=2, scheduler="local:2", **SMALL)


def test_jobs_must_be_a_positive_integer():
    with pytest.raises(ConfigError, match="jobs"):
        evaluate("car", seed=5, jobs=0, **SMALL)
