"""Offline evaluation of a recorded run (``density-planner bag-eval``).

For every plan in a bag -- ``/safe_trajectory`` with its ``/safe_risk_report`` (the
replanner's verified plans) and ``/reference_trajectory`` with its ``/risk_report`` (the
NLP's nominal plans) -- the risk is recomputed with the core (``build_scenario``,
``make_flow``, ``make_estimator``) from what the bag holds:

* the plan's start, controls and steps per segment (the message);
* the obstacles of the latest ``/scenario`` received before the plan's (last) report --
  the risk estimator reports a plan again when the world changes, the last report counts;
* the initial uncertainty of the estimate the plan was made from: the ``/sim_events``
  event (``holding`` or ``segment_start``) whose ``estimate_id`` is the plan's
  ``planned_from`` carries it (what the replanner used: its covariance; for a segment start
  its tracking error to the plan's first state is the mean, a hold's plan starts at the
  estimate), else the latest ``/state_estimate`` before the plan's stamp with its offset
  from the plan's start as the mean error (how risk_estimator judges a
  /reference_trajectory), else the config defaults. A bag recorded before plans carried
  ``planned_from`` (``/sim_events`` as JSON in std_msgs/String) is matched as it was then:
  the latest estimate before the plan's stamp whose pose is the plan's start, or the
  latest segment-start estimate;
* the threshold of the online report; by default the online report's estimator, flow and
  sample count (``RiskReport.estimator`` = "name/flow"), seed 0 (the node's default).

The recomputed total risk is compared with the online one (``rtol``/``atol``; with the
online estimator settings the two are the same computation; a plan the node refused for
when it arrived, ``invalid_kind`` ``stale``, is not compared), and both with what happened:
the executed path (``/odom``, the true robot), its minimum clearance to the obstacles,
collision, goal, time (``/sim_events``). Outputs: a table, a JSON report and a PNG (the
run with the obstacles, the plans coloured by risk, and the risk over time).

The steps are modules of their own: :mod:`.reading` (the topics, decoded from the file's
own schemas: no ROS installation needed; a cut-short or damaged bag is read as far as it is
readable, and the report's ``bag_info`` says what was wrong), :mod:`.outcome` (what the
true robot did), :mod:`.reconstruction` (each plan's inputs and its recomputed risk),
:mod:`.comparison` (recomputed against online, and the report) and :mod:`.report` (JSON and
PNG).
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Iterable

import numpy as np

from density_planner_ros.analysis.bag_eval.comparison import BagEvaluation, PlanEval, compare
from density_planner_ros.analysis.bag_eval.outcome import run_outcome
from density_planner_ros.analysis.bag_eval.reading import (PLAN_TOPICS, bad_events_text,
                                                           odom_in_frame, parse_event,
                                                           parse_sim_event, read_bag)
from density_planner_ros.analysis.bag_eval.reconstruction import Recomputer
from density_planner_ros.analysis.bag_eval.report import plot_evaluation, write_outputs
from density_planner_ros.core.model.config import ConfigError
from density_planner_ros.core.world.geometry import clearance


def evaluate_bag(path: str | Path, *, estimator: str | None = None, samples: int | None = None,
                 seed: int = 0, flow: str | None = None,
                 kinds: Iterable[str] = ("safe", "reference"), rtol: float = 1e-3,
                 atol: float = 1e-9, max_plans: int | None = None, progress: bool = False,
                 namespace: str | None = None) -> BagEvaluation:
    """Recompute and compare every plan's risk (see the module docstring).

    ``namespace``: the robot's namespace in the bag (``r1``); None: found from the bag's
    ``.../scenario`` topic (a bag of several robots needs it)."""
    t_wall = time.perf_counter()
    kinds = tuple(kinds)
    for k in kinds:
        if k not in PLAN_TOPICS:
            raise ConfigError(f"unknown plan kind {k!r}; expected one of {list(PLAN_TOPICS)}")
    contents = read_bag(path, kinds, namespace)
    config, t0 = contents.config, contents.t0
    p = config.position_dim
    outcome = run_outcome(contents)
    recompute = Recomputer(contents, estimator, samples, flow, seed)
    todo = sorted(((t, kind, pid, msg) for kind in kinds
                   for pid, (t, msg) in contents.plans[kind].items()), key=lambda x: x[0])
    if max_plans is not None:
        todo = todo[:max_plans]
    out: list[PlanEval] = []
    for n, (t, kind, pid, msg) in enumerate(todo):
        rep_t, rep = contents.reports[kind].get(pid, (None, None))
        r = recompute(t, msg, (rep_t, rep))
        abs_diff, rel_diff, agree, same = compare(rep, r.valid, r.risk, r.safe, rtol, atol)
        executed, segs, exec_clear, exec_hit = (outcome.executed(contents, pid)
                                                if kind == "safe" else (False, 0, None, False))
        out.append(PlanEval(
            kind=kind, plan_id=pid, t_s=(t - t0) * 1e-9,
            segments=int(len(np.asarray(msg.controls)) // config.control_dim),
            online_valid=bool(rep.valid) if rep is not None else None,
            online_risk=float(rep.total_risk) if rep is not None else None,
            online_safe=bool(rep.safe) if rep is not None else None,
            online_estimator=rep.estimator if rep is not None else "",
            online_samples=int(rep.samples) if rep is not None else 0,
            threshold=r.threshold, risk=r.risk, valid=r.valid,
            safe=r.safe,
            reason=r.reason, estimator=r.estimator, flow=r.flow, samples=r.samples, seed=seed,
            compute_time_s=r.compute_time_s, uncertainty_source=r.uncertainty_source,
            initial_std=list(r.uncertainty.std),
            disturbance_bounds=list(r.uncertainty.disturbance_bounds),
            abs_diff=abs_diff, rel_diff=rel_diff, agree=agree, same_decision=same,
            executed=executed, executed_segments=segs, executed_min_clearance_m=exec_clear,
            executed_collision=exec_hit,
            plan_min_clearance_m=float(np.min(clearance(r.states[:, :p], outcome.obstacles)))
            if len(r.states) and outcome.obstacles else None,
            online_reports=contents.n_reports.get(pid, 0), segment_risks=r.segment_risks,
            online_segment_risks=[float(s.risk) for s in rep.segments] if rep is not None
            else [],
            states=r.states.tolist()))
        if progress:
            print(f"  plan {n + 1}/{len(todo)} ({kind} {pid}): online "
                  f"{out[-1].online_risk if rep is not None else 'n/a'}, recomputed "
                  f"{r.risk if r.risk is not None else r.reason}", flush=True)
    settings = {"estimator": estimator, "samples": samples, "seed": seed, "flow": flow,
                "kinds": list(kinds), "rtol": rtol, "atol": atol}
    return BagEvaluation(str(path), contents.system, out, outcome.run, settings,
                         time.perf_counter() - t_wall, outcome.path, outcome.path_t,
                         outcome.obstacles, outcome.goal.tolist(), outcome.goal_tolerance,
                         contents.bag_info)


__all__ = ["BagEvaluation", "PlanEval", "bad_events_text", "evaluate_bag", "odom_in_frame",
           "parse_event", "parse_sim_event", "plot_evaluation", "write_outputs"]
