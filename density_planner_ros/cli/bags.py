"""MCAP bags: ``bag-repair`` (a cut-short file made whole), ``replay`` (publish a bag on
ROS; also ``bag play``), ``bag-eval`` (recompute a recorded run's risks) and ``bag info``
(cli/bag_info.py)."""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from density_planner_ros.cli import bag_info
from density_planner_ros.cli.common import (DATA_DIR, UsageError, add_json, add_quiet,
                                            check_out_dir, check_samples, emit)
from density_planner_ros.core.model.names import ESTIMATOR_NAMES as ESTIMATORS
from density_planner_ros.core.model.names import FLOWS
from density_planner_ros.nodes.replay_arguments import add_arguments as add_replay_arguments


def cmd_bag_repair(args: argparse.Namespace) -> int:
    """Rewrite a cut-short .mcap (recorder killed) into a complete file (bag.repair)."""
    # local: mcap_ros2 (the CLI answers argument errors before it loads)
    from density_planner_ros.bag.reader import BagError
    from density_planner_ros.bag.repair import repair
    try:
        report = repair(args.input, args.output, compression=args.compression)
    except (BagError, ValueError) as exc:
        raise UsageError(str(exc)) from exc
    except FileNotFoundError:
        raise
    except OSError as exc:            # unreadable input, output under a file, disk full
        raise UsageError(f"{exc.filename or args.input}: {exc.strerror or exc}") from exc
    emit(report.to_dict(), args.json, lambda _o: report.text())
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    """Publish a bag's messages with their recorded spacing (nodes.mcap_replay)."""
    # rclpy: the player node
    from density_planner_ros.nodes.mcap_replay import options_from_args, replay, stats_text
    opts = options_from_args(args)
    try:
        opts.validate()
        stats = replay(opts)
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    emit(stats.to_dict(), args.json, lambda _o: stats_text(stats))
    return 0


def cmd_bag_eval(args: argparse.Namespace) -> int:
    """Recompute every recorded plan's risk and compare with the online report and the run."""
    if args.samples is not None:
        check_samples(args.samples)
    for flag, v in (("--rtol", args.rtol), ("--atol", args.atol)):
        if not (math.isfinite(v) and v >= 0):
            raise UsageError(f"{flag} must be a finite number >= 0, got {v:g}")
    if not Path(args.file).exists():
        raise UsageError(f"bag {args.file} does not exist")
    check_out_dir(args.out)          # before the evaluation, not after it
    # torch (the flows and estimators), matplotlib (the figure)
    from density_planner_ros.analysis.bag_eval import bad_events_text, evaluate_bag, write_outputs
    # local: mcap_ros2 (the CLI answers argument errors before it loads)
    from density_planner_ros.bag.reader import BagError
    try:
        ev = evaluate_bag(args.file, estimator=args.estimator, samples=args.samples,
                          seed=args.seed, flow=args.flow, kinds=args.kinds, rtol=args.rtol,
                          atol=args.atol, progress=not (args.quiet or args.json),
                          namespace=args.namespace)
    except BagError as exc:
        raise UsageError(str(exc)) from exc
    if ev.bag_info.get("bad_events"):
        print(f"density-planner bag-eval: warning: {bad_events_text(ev.bag_info)}",
              file=sys.stderr)
    files = write_outputs(ev, args.out)
    out = ev.to_dict()
    out["files"] = files
    emit(out, args.json, lambda o: ev.table() + "\nwrote " + ", ".join(o["files"].values()))
    return 0 if ev.reproduced else 3


def add_parsers(sub: Any) -> None:
    br = sub.add_parser("bag-repair", help="make a cut-short .mcap (recorder killed) whole")
    br.add_argument("input", help="the .mcap file")
    br.add_argument("output", nargs="?", default=None, help="default: rewrite INPUT in place")
    br.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd",
                    help="chunk compression of the repaired file")
    add_json(br, "the repair report")
    br.set_defaults(func=cmd_bag_repair)

    rp = sub.add_parser("replay", help="publish a recorded .mcap (or rosbag2 MCAP bag) on ROS")
    add_replay_arguments(rp)
    rp.set_defaults(func=cmd_replay)

    bp = sub.add_parser("bag", help="ros2 bag stand-in: info, play")
    verbs = bp.add_subparsers(dest="bag_verb", required=True, metavar="verb")
    bag_info.add_parser(verbs)
    play = verbs.add_parser("play", help="publish a bag on ROS like ros2 bag play (the same "
                            "as density-planner replay)")
    add_replay_arguments(play)
    play.set_defaults(func=cmd_replay)

    be = sub.add_parser("bag-eval", help="recompute the risks of a recorded run and compare "
                                         "with the online reports and the outcome")
    be.add_argument("file", help="the .mcap of a run (e.g. bags/car_demo.mcap)")
    be.add_argument("--estimator", choices=ESTIMATORS, default=None,
                    help="risk estimator (default: each report's own estimator)")
    be.add_argument("--samples", type=int, default=None, help="default: each report's own")
    be.add_argument("--seed", type=int, default=0, help="estimator seed (the node's default 0)")
    be.add_argument("--flow", choices=FLOWS, default=None, help="default: each report's own")
    be.add_argument("--kinds", nargs="+", choices=("safe", "reference"),
                    default=["safe", "reference"], help="which plans: /safe_trajectory, "
                    "/reference_trajectory (default: both)")
    be.add_argument("--rtol", type=float, default=1e-3, help="relative tolerance of 'agree'")
    be.add_argument("--atol", type=float, default=1e-9, help="absolute tolerance of 'agree'")
    be.add_argument("--namespace", default=None, help="the robot's namespace in the bag "
                    "(r1: its topics are /r1/scenario, ...); default: found from the bag's "
                    ".../scenario topic (needed when a bag holds several robots)")
    be.add_argument("--out", default=str(DATA_DIR / "bag_eval"),
                    help="directory for <bag>_eval.json and <bag>_eval.png")
    add_json(be, "the comparison")
    add_quiet(be)
    be.set_defaults(func=cmd_bag_eval)
