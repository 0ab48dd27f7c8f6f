"""``node list``: the nodes on the graph, as ``ros2 node list`` prints them (full names,
sorted, hidden ones with ``-a``)."""
from __future__ import annotations

import argparse
import json
from typing import Any

from density_planner_ros.cli.ros2.session import DEFAULT_SPIN_TIME, Session, node_names, positive, run
from density_planner_ros.cli.ros2.topic import hidden


def node_list(args: argparse.Namespace) -> int:
    with Session("node") as s:
        s.settle(positive(args.spin_time, "--spin-time"))
        names = sorted(n for n in node_names(s.node) if args.all or not hidden(n))
    if args.count_nodes:
        print(len(names))
    elif args.json:
        print(json.dumps(names))
    elif names:
        print("\n".join(names))
    return 0


def cmd_node(args: argparse.Namespace) -> int:
    return run(f"node {args.node_verb}", node_list, args)


def add_parser(sub: Any) -> None:
    np_ = sub.add_parser("node", help="ros2 node stand-in: list")
    verbs = np_.add_subparsers(dest="node_verb", required=True, metavar="verb")
    nl = verbs.add_parser("list", help="the nodes on the graph (like ros2 node list)")
    nl.add_argument("-a", "--all", action="store_true", help="also hidden nodes")
    nl.add_argument("-c", "--count-nodes", action="store_true", help="only their number")
    nl.add_argument("--spin-time", type=float, default=DEFAULT_SPIN_TIME, metavar="S",
                    help="longest wait for discovery; it ends once the graph is settled")
    nl.add_argument("--json", action="store_true", help="one JSON list of names")
    nl.set_defaults(func=cmd_node)
