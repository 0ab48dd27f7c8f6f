"""``density-planner demo``: the nodes as processes over DDS, in closed loop to the goal.

``--world`` takes a world file or a shipped name (config/worlds/: ``car_default``,
``hovercraft_default``, ``car_office``); ``--scenario`` is kept as its alias. A risk scenario
given instead is refused with the command that takes it.
"""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import yaml

from density_planner_ros.cli.common import (UsageError, add_json, did_you_mean, read_document,
                                            robot_arg, shipped_names)
from density_planner_ros.cli.risk import add_robot
from density_planner_ros.core.model.names import ESTIMATOR_NAMES as ESTIMATORS
from density_planner_ros.graph.processes import NODES as NODE_NAMES, terminate_as_interrupt
from density_planner_ros.core.model.config import ConfigError


def parse_params(items: list[str] | None, nodes: tuple[str, ...] = NODE_NAMES
                 ) -> dict[str, dict[str, object]]:
    """``-p NODE:NAME=VALUE`` items as per-node overrides (VALUE read as YAML), ``NODE``
    one of ``nodes``."""
    extra: dict[str, dict[str, object]] = {}
    for item in items or []:
        node, sep, rest = item.partition(":")
        name, eq, value = rest.partition("=")
        if not (sep and eq and node and name):
            raise UsageError(f"--param {item!r}: expected NODE:NAME=VALUE")
        if node not in nodes:
            raise UsageError(f"--param {item!r}: unknown node {node!r}"
                             f"{did_you_mean(node, nodes)} (one of "
                             f"{', '.join(nodes)})")
        extra.setdefault(node, {})[name] = yaml.safe_load(value)
    return extra


def cmd_demo(args: argparse.Namespace) -> int:
    """The closed loop: all four nodes as processes over DDS (density_planner_ros.demo)."""
    if args.timeout <= 0:
        raise UsageError("--timeout must be > 0")
    with terminate_as_interrupt():          # kill/timeout stop the nodes as Ctrl-C does
        return _office(args) if args.map else _closed_loop(args)


def _closed_loop(args: argparse.Namespace) -> int:
    """The four nodes' loop on a world (demo/closed_loop.py run_demo)."""
    robot_arg(args.system, "--robot")
    extra = parse_params(args.param)
    world = None
    if args.world:
        world, _ = read_document(args.world, "world", "--world")
    # rclpy and matplotlib: the monitor and the picture
    from density_planner_ros.demo.closed_loop import run_demo
    code, _ = run_demo(system=args.system, scenario=world, timeout=args.timeout,
                       domain_id=args.domain_id, png=args.png, estimator=args.estimator,
                       seed=args.seed, execute_segments=args.execute_segments,
                       rate=args.rate, log_dir=args.log_dir, as_json=args.json, extra=extra,
                       namespace=args.namespace, use_sim_time=args.use_sim_time == "true",
                       talk=not args.quiet, bag=None if args.bag in ("", "none") else
                       (args.bag or f"bags/{Path(args.system).stem}_last_run.mcap"))
    return code


def _office(args: argparse.Namespace) -> int:
    """``--map office``: the flags it honours passed on, the others refused with one line
    before any node starts (demo/office.py office_options)."""
    # rclpy and matplotlib: the monitor and the picture
    from density_planner_ros.demo.office import OFFICE_NODES, office_options, run_office_demo
    try:
        options = office_options(system=args.system, scenario=args.world,
                                 namespace=args.namespace,
                                 execute_segments=args.execute_segments,
                                 use_sim_time=args.use_sim_time == "true",
                                 estimator=args.estimator, seed=args.seed, rate=args.rate,
                                 params=parse_params(args.param, OFFICE_NODES))
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    code, _ = run_office_demo(timeout=args.timeout, domain_id=args.domain_id,
                              log_dir=args.log_dir, png=args.png, as_json=args.json,
                              quiet=args.quiet, extra=options,
                              bag=None if args.bag in ("", "none") else
                              (args.bag or "bags/office_last_run.mcap"))
    return code


def add_parsers(sub: Any) -> None:
    d = sub.add_parser("demo", help="run the four ROS nodes in closed loop to the goal")
    add_robot(d, "system", "car", "the robot the nodes run")
    d.add_argument("--world", "--scenario", dest="world", default=None, metavar="FILE|NAME",
                   help="world file or shipped name (" + ", ".join(shipped_names("world"))
                        + "; default: <system>_default)")
    d.add_argument("--timeout", type=float, default=120.0, help="wall-clock seconds")
    d.add_argument("--domain-id", type=int, default=None,
                   help="ROS_DOMAIN_ID of the run (default: $ROS_DOMAIN_ID or one from the pid)")
    d.add_argument("--png", default=None, help="picture of the run (default: demo_<system>.png)")
    d.add_argument("--estimator", choices=ESTIMATORS, default=None,
                   help="risk estimator (default: config/nodes/risk_estimator.yaml)")
    d.add_argument("--seed", type=int, default=0, help="seed of the true robot's draws")
    d.add_argument("--execute-segments", type=int, default=None,
                   help="segments per verified plan before re-planning (0: whole plan; "
                        "default: config/nodes/simulator.yaml)")
    d.add_argument("--rate", type=float, default=None,
                   help="simulated s per wall s (default: config/nodes/simulator.yaml)")
    d.add_argument("--use-sim-time", choices=("true", "false"), default="true",
                   help="the nodes run on the simulator's /clock (false: on the wall clock)")
    d.add_argument("--log-dir", default=None, help="node logs (default: a temporary directory)")
    d.add_argument("--namespace", default="", help="ROS namespace of the robot (r1: its "
                   "topics are /r1/scenario, ...), so several demos share one domain "
                   "(default: none)")
    d.add_argument("--bag", default=None,
                   help="record the run into this .mcap (default bags/<system>_last_run.mcap; "
                        "'none': do not record)")
    d.add_argument("--param", "-p", action="append", metavar="NODE:NAME=VALUE",
                   help="a node parameter, e.g. reference_planner:inflate=0.1 (repeatable; "
                        "default: none)")
    d.add_argument("--map", choices=("office",), default=None,
                   help="office: the path monitor's loop on the shipped office occupancy map "
                        "(simulator, path_monitor, grid_navigator; docs/nav2_monitor.md; "
                        "default: none)")
    add_json(d, "the summary")
    d.add_argument("--quiet", action="store_true",
                   help="no progress lines while the run goes on, no diagnosis: the summary "
                        "only (default: they are printed)")
    d.set_defaults(func=cmd_demo)
