"""The 20-environment planning evaluation of the paper's Sec. 5.2 (its Fig. 8), ROS-free.

Seeded random environments (``config/evaluation.yaml``) of one family -- ``passages``, the
default, with discs beside the route near the start where the worst-case tube is wide and
the likely one narrow, or ``paper``, the route discs only -- every method on every
environment, and per method:

* feasibility -- the fraction of environments where the method returns a plan that
  reaches the goal region (and satisfies the method's own acceptance rule, below);
* safety -- the mean true-system collision probability of its feasible plans, each
  measured by up to ``rollouts`` (10^5 by default) world-frame Monte Carlo rollouts,
  stopped at the first of ``truth_looks`` where its Clopper-Pearson interval is decided
  against gamma (:func:`ground_truth.sequential_truth`): a rollout collides if it
  touches any obstacle at any step;
* the median planning time, and for the Algorithm 1 methods the median time from
  detecting an unsafe segment to having it verified safe.

Methods (the same NLP, :class:`ReferencePlanner`, on the same environments):

* ``original`` -- the NLP plan as it is. An environment is kept only if this plan
  is feasible (converged, in the goal region, zero slack w.r.t. the real obstacles),
  so its feasibility is 1 by construction, as in the paper.
* ``d=<m>`` -- the NLP with every obstacle inflated by ``d``. Decision: the plan is
  feasible only if it converges into the goal region *and* keeps the safety distance,
  i.e. has no slack w.r.t. the inflated obstacles; a distance-based planner that has
  to cut into its own margin has failed its specification (its slack-relaxed plan
  would often still be collision-free w.r.t. the real obstacles, but it is not the
  plan the method promises).
* ``reach`` -- Algorithm 1 (:class:`replanner.Replanner`) with threshold 0 and the
  :class:`~density_planner_ros.core.risk.ReachEstimator`: a segment is unsafe if the
  sampled reachable set (the convex hull of the pushed samples, through the same learned
  flow map) touches an obstacle at all -- the paper's "traditional reachability-based
  planning is just a special case when we set this threshold to 0", decided on the hull
  itself rather than on a density estimate.
* ``dr=<m>`` -- distance-based re-planning: Algorithm 1 with threshold 0 and
  :class:`~density_planner_ros.core.risk.distance.DistanceTest` in place of the risk (a
  segment is unsafe when its reference comes within ``m`` of an obstacle's surface; no
  uncertainty), its NLP re-plans inflating the obstacles by ``m``. Where ``d=<m>`` asks one NLP for the whole plan with the distance,
  this repairs the original plan segment by segment as ``reach`` and ``ours`` do, so the
  three differ only in the test.
* ``ours`` -- Algorithm 1 with the default estimator's risk (initial-density weights
  through the flow map: the density risk by Liouville) and threshold gamma (1e-4).

Both Algorithm 1 methods start from the environment's ``original`` plan (so they pay
its NLP time once, counted in their planning time) and use the same estimator.

The package: :mod:`.config` (the methods, environment spec and settings of
``config/evaluation.yaml``), :mod:`.environments` (drawing them), :mod:`.runner` (the
evaluator, its worker processes and Dask dispatch), :mod:`.report` (outcomes, summary,
table, plot, JSON).
"""
from density_planner_ros.analysis.evaluation.config import (METHODS, EnvironmentSpec,
                                                            EvaluationSettings,
                                                            load_evaluation_config,
                                                            parse_methods)
from density_planner_ros.analysis.evaluation.environments import (Environment, environments,
                                                                  sample_environment)
from density_planner_ros.analysis.evaluation.report import (EvaluationReport, MethodOutcome,
                                                            without_times, write_outputs)
from density_planner_ros.analysis.evaluation.runner import Evaluator, evaluate

__all__ = ["METHODS", "Environment", "EnvironmentSpec", "EvaluationReport", "EvaluationSettings",
           "Evaluator", "MethodOutcome", "environments", "evaluate", "load_evaluation_config",
           "parse_methods", "sample_environment", "without_times", "write_outputs"]
