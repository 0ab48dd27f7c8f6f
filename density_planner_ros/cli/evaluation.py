"""``density-planner evaluate``: the paper's Fig. 8, every method on seeded random
environments (density_planner_ros.analysis.evaluation)."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from density_planner_ros.cli.common import (DATA_DIR, MAX_ROLLOUTS, UsageError, add_json,
                                            add_quiet, check_out_dir, check_samples, emit)
from density_planner_ros.core.model.config import SYSTEMS, ConfigError
from density_planner_ros.core.model.defaults import DEFAULT_SAMPLES
from density_planner_ros.core.model.names import ESTIMATOR_NAMES as ESTIMATORS


def _saved_report(args: argparse.Namespace) -> Any:
    """A saved ``<system>_evaluation.json`` rendered again: no planning, no rollouts."""
    from density_planner_ros.analysis.evaluation import EvaluationReport   # torch, casadi
    try:                          # JSON, not YAML: YAML 1.1 reads 1e-05 as a string
        data = json.loads(Path(args.report).read_text(encoding="utf-8"))
        report = EvaluationReport.from_dict(data, args.config)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise UsageError(f"{args.report}: not readable as JSON: {exc}") from exc
    except ConfigError as exc:
        raise UsageError(f"{args.report}: {exc}") from exc
    if report.system != args.system:
        raise UsageError(f"{args.report} is a {report.system} evaluation, not {args.system}")
    return report


def cmd_evaluate(args: argparse.Namespace) -> int:
    if args.envs is not None and args.envs < 1:
        raise UsageError("--envs must be >= 1")
    if args.rollouts is not None and not 1 <= args.rollouts <= MAX_ROLLOUTS:
        raise UsageError(f"--rollouts must be in 1..{MAX_ROLLOUTS:_}")
    if args.samples is not None:
        check_samples(args.samples)
    if args.jobs < 1:
        raise UsageError("--jobs must be >= 1")
    check_out_dir(args.out)          # before the evaluation (minutes), not after it
    # torch and casadi: the planners, the estimators and the figures
    from density_planner_ros.analysis.evaluation import evaluate, write_outputs
    if args.report:
        report = _saved_report(args)
    else:
        report = evaluate(args.system, seed=args.seed, config_path=args.config,
                          family=args.family, progress=not args.quiet, jobs=args.jobs,
                          scheduler=args.scheduler, envs=args.envs, rollouts=args.rollouts,
                          methods=tuple(args.methods) if args.methods else None,
                          estimator=args.estimator, samples=args.samples, flow=args.flow)
    files = write_outputs(report, args.out)
    out = report.to_dict(details=False)
    out["files"] = files
    if out["envs"] < out["requested_envs"]:
        print(f"density-planner evaluate: warning: only {out['envs']} of "
              f"{out['requested_envs']} environments had a feasible original plan in "
              f"{out['attempts']} draws", file=sys.stderr)
    emit(out, args.json, lambda o: "\n".join(
        [report.table(), "", f"wall time {o['wall_time_s']:.0f} s; wrote "
         + ", ".join(o["files"].values())]))
    return 0


def add_parsers(sub: Any) -> None:
    ev = sub.add_parser("evaluate", help="planning evaluation on random environments "
                                         "(paper Fig. 8)")
    ev.add_argument("--system", choices=SYSTEMS, required=True,
                    help="robot model: car or hovercraft")
    ev.add_argument("--envs", type=int, default=None, help="environments (default: "
                    "config/evaluation.yaml, 20)")
    ev.add_argument("--seed", type=int, default=None,
                    help="environment seed (default: report_seed of the config, 1; a tuning "
                         "seed, 0, is marked as not held out)")
    ev.add_argument("--family", default=None,
                    help="environment family of the config's `families` (default passages: "
                         "obstacles beside the route near the start; paper: the paper's "
                         "random discs only)")
    ev.add_argument("--methods", nargs="+", default=None,
                    help="subset of: original d=0.1 d=0.2 d=1.0 dr=0.1 dr=0.2 reach ours "
                         "(any d=<m>, dr=<m>; default: all of the config)")
    ev.add_argument("--rollouts", type=int, default=None,
                    help="true-system Monte Carlo rollouts per feasible plan (default 100000)")
    ev.add_argument("--estimator", choices=ESTIMATORS, default=None,
                    help="risk estimator of reach/ours (default: config/evaluation.yaml)")
    ev.add_argument("--samples", type=int, default=None,
                    help=f"estimator samples (default {DEFAULT_SAMPLES})")
    ev.add_argument("--flow", choices=("network", "exact"), default=None,
                    help="flow of the estimators (default: config/evaluation.yaml)")
    ev.add_argument("--config", default=None, help="the evaluation settings (default: "
                    "config/evaluation.yaml)")
    ev.add_argument("--out", default=str(DATA_DIR / "evaluation"),
                    help="directory for <system>_evaluation.json, _table.md, _fig8.png")
    ev.add_argument("--report", default=None, metavar="JSON",
                    help="render the table and plot of a saved <system>_evaluation.json "
                         "again (after a change of the report's format) instead of running "
                         "(default: run)")
    ev.add_argument("--jobs", type=int, default=1,
                    help="worker processes on this machine (the report is the same for any "
                         "number; each worker loads its own model and NLP)")
    ev.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="run the environments on a Dask cluster: local:N (N workers on "
                         "this machine) or a scheduler's address, tcp://host:8786 (the same "
                         "report as --jobs 1; default: no cluster)")
    add_json(ev, "the summary")
    add_quiet(ev)
    ev.set_defaults(func=cmd_evaluate)
