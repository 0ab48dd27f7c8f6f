"""Robots from recordings: ``record-runs`` (a robot simulated along seeded references,
each run written as rosbag2 MCAP) and ``identify`` (a robot's closed loop fitted from such
runs, written as a robot file with an identified controller)."""
from __future__ import annotations

import argparse
from typing import Any

from density_planner_ros.cli.common import UsageError, add_json, add_quiet, check_out_dir, emit
from density_planner_ros.core.model.config import ConfigError, load_robot


def _robot(arg: str) -> tuple[Any, Any]:
    """(config, closed loop) of ``--robot``: a robot's name or a robot file (one written by
    ``identify`` included)."""
    # numpy and the closed-loop models: loaded only by a command that runs, so the parser
    # answers a bad flag at once
    from density_planner_ros.core.model.systems import TrackingSystem
    cfg = load_robot(arg)
    return cfg, TrackingSystem(cfg)


def cmd_record_runs(args: argparse.Namespace) -> int:
    """Simulate a robot along random seeded references and write one MCAP per run."""
    if args.runs < 1:
        raise UsageError("--runs must be >= 1")
    check_out_dir(args.out)
    # numpy and the MCAP writer: after the flags are checked
    from density_planner_ros.analysis.recorded_runs import RunSettings, record_runs
    cfg, system = _robot(args.robot)
    if cfg.kinematics != "unicycle":
        raise UsageError(f"record-runs drives unicycle robots (a nav_msgs/Path is planar), "
                         f"not {cfg.kinematics} kinematics")
    try:
        settings = RunSettings(duration_s=args.duration, equal_stamps=args.equal_stamps,
                               initial_spread=args.initial_spread)
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    files = record_runs(system, args.runs, args.out, args.seed, settings,
                        progress=not args.quiet)
    emit({"files": [str(f) for f in files], "robot": args.robot, "seed": args.seed,
          "duration_s": args.duration}, args.json,
         lambda o: f"wrote {len(o['files'])} runs of {args.duration:g} s to {args.out}")
    return 0


def cmd_identify(args: argparse.Namespace) -> int:
    """Fit a robot's closed loop from its recorded runs; write a robot file (identified)."""
    if args.min_runs < 2:
        raise UsageError("--min-runs must be >= 2 (one run to fit, one held out)")
    # torch (the calibration's network flow, the fitted controller)
    from density_planner_ros.analysis.identification import fitting, recordings, report
    from density_planner_ros.core.world.path_reference import SpeedProfile  # local: numpy
    base, _ = _robot(args.base)
    try:
        settings = fitting.FitSettings(epochs=args.epochs, hidden=args.hidden,
                                       layers=args.layers, held_out=args.held_out,
                                       seed=args.seed, threads=args.threads,
                                       actuator_lag=not args.no_actuator_lag)
        profile = SpeedProfile(nominal_speed=args.nominal_speed)
    except ConfigError as exc:
        raise UsageError(str(exc)) from exc
    topics = recordings.Topics(odom=args.odom_topic, plan=args.plan_topic,
                               cmd_vel=args.cmd_vel_topic, tf=args.tf_topic,
                               tf_static=args.tf_static_topic)
    out = report.identify(args.bags, args.out, base=base, topics=topics, profile=profile,
                          min_runs=args.min_runs, settings=settings,
                          progress=not (args.quiet or args.json))
    emit(out, args.json, lambda o: report.table(o) + "\nwrote " + ", ".join(
        o["files"].values()))
    return 0


def add_parsers(sub: Any) -> None:
    rr = sub.add_parser("record-runs", help="simulate a robot along random seeded references "
                        "and record each run as rosbag2 MCAP (/odom, /plan, /cmd_vel, /tf)")
    rr.add_argument("--robot", required=True, help="a robot's name (config/robots/) or "
                    "robot file, e.g. rpp_diffdrive or one written by identify")
    rr.add_argument("--runs", type=int, required=True, help="how many runs")
    rr.add_argument("--out", required=True, help="directory for run_000.mcap, ...")
    rr.add_argument("--duration", type=float, default=20.0, help="seconds per run")
    rr.add_argument("--seed", type=int, default=0, help="seed of the references")
    rr.add_argument("--initial-spread", type=float, default=1.0,
                    help="the starts' kinematic error std in the robot's initial std (above 1: "
                         "more large-error transients to fit)")
    rr.add_argument("--equal-stamps", action="store_true",
                    help="stamp every /plan pose with the path's time, as Nav2 does")
    add_json(rr, "the files written")
    add_quiet(rr)
    rr.set_defaults(func=cmd_record_runs)

    idf = sub.add_parser("identify", help="fit a robot's closed loop from recorded runs and "
                         "write a robot file with an identified controller")
    idf.add_argument("bags", nargs="+", metavar="BAG", help="rosbag2 .mcap files")
    idf.add_argument("--out", required=True, help="the robot file (.yaml); the checkpoint "
                     "and the plot are written beside it")
    idf.add_argument("--base", default="car", help="robot whose kinematics, limits, time "
                     "step and boxes the identified one keeps")
    idf.add_argument("--odom-topic", default="/odom", help="nav_msgs/Odometry")
    idf.add_argument("--plan-topic", default="/plan", help="the reference: nav_msgs/Path "
                     "(stamped, or timed by the speed profile) or ReferenceTrajectory")
    idf.add_argument("--cmd-vel-topic", default="/cmd_vel", help="geometry_msgs/Twist")
    idf.add_argument("--tf-topic", default="/tf", help="tf2_msgs/TFMessage")
    idf.add_argument("--tf-static-topic", default="/tf_static", help="tf2_msgs/TFMessage")
    idf.add_argument("--nominal-speed", type=float, default=0.5,
                     help="speed profile of Paths without stamps [m/s]")
    idf.add_argument("--min-runs", type=int, default=4, help="fewest runs to fit from")
    idf.add_argument("--held-out", type=float, default=0.25, help="fraction of runs held out")
    idf.add_argument("--epochs", type=int, default=40, help="training epochs of the fit")
    idf.add_argument("--hidden", type=int, default=32, help="units per hidden layer")
    idf.add_argument("--layers", type=int, default=2, help="hidden layers")
    idf.add_argument("--seed", type=int, default=0, help="seed of the fit")
    idf.add_argument("--threads", type=int, default=1, help="torch threads")
    idf.add_argument("--no-actuator-lag", action="store_true",
                     help="fit the kinematic error only, without the actuator state the "
                     "odometry's twist measures")
    add_json(idf, "the identification report")
    add_quiet(idf)
    idf.set_defaults(func=cmd_identify)
