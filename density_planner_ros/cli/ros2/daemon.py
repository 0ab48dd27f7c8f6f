"""``daemon start|stop|status``: the stand-ins' graph daemon (cli/ros2/graph_daemon.py), as
``ros2 daemon`` manages ros2cli's. The stand-ins start it themselves; these verbs are for
looking at it, stopping it (e.g. before a change of the network set-up) and for starting it
ahead of a first call."""
from __future__ import annotations

import argparse
from typing import Any

from density_planner_ros.cli.ros2 import graph_daemon
from density_planner_ros.cli.ros2.session import ToolError, run

#: The stand-in commands a daemon may serve (``daemon`` itself never goes through one).
STANDINS = ("topic", "node", "service", "lifecycle", "param")


def use_daemon(args: argparse.Namespace) -> bool:
    """Whether this parsed command goes through the graph daemon (never inside one)."""
    return (args.command in STANDINS and not getattr(args, "no_daemon", False)
            and not graph_daemon.disabled() and graph_daemon.shared_context() is None)


def add_no_daemon(parser: argparse.ArgumentParser) -> None:
    """``--no-daemon`` on every verb of a stand-in group (ros2cli's flag name)."""
    for action in parser._actions:            # argparse has no public list of sub-parsers
        if isinstance(action, argparse._SubParsersAction):
            for verb in action.choices.values():
                verb.add_argument("--no-daemon", action="store_true",
                                  help="run in this process, not in the graph daemon "
                                       "(a new participant: 1-3 s of discovery)")


def daemon(args: argparse.Namespace) -> int:
    verb = args.daemon_verb
    if verb == "start":
        if graph_daemon.control("status", start=True) is None:
            raise ToolError("the graph daemon did not start (see "
                            f"{graph_daemon.socket_path().with_suffix('.log')})", 1)
        print("The daemon is running")
        return 0
    if verb == "stop" and args.all:
        print(f"Stopped {graph_daemon.stop_all()} daemon(s)")
        return 0
    answer = graph_daemon.control(verb)
    if answer is None:
        print("The daemon is not running")
        return 0
    if verb == "stop":
        print("The daemon has been stopped")
    else:
        print(f"The daemon is running (pid {answer['pid']}, up {answer['since_s']:g} s, "
              f"{answer['served']} calls, socket {answer['socket']})")
    return 0


def cmd_daemon(args: argparse.Namespace) -> int:
    return run(f"daemon {args.daemon_verb}", daemon, args)


def add_parser(sub: Any) -> None:
    dp = sub.add_parser("daemon", help="the stand-ins' graph daemon: start, stop, status")
    verbs = dp.add_subparsers(dest="daemon_verb", required=True, metavar="verb")
    verbs.add_parser("start", help="start it now (the stand-ins start it when first run)")
    stop = verbs.add_parser("stop", help="stop it (the next stand-in call starts a new one)")
    stop.add_argument("--all", action="store_true",
                      help="stop the daemons of every environment (domain, RMW, ...)")
    verbs.add_parser("status", help="whether it runs, since when, how many calls it served")
    # ``serve`` runs the whole command line for its callers: cli/main.py dispatches it.
    serve = verbs.add_parser("serve", help=argparse.SUPPRESS)
    serve.add_argument("--socket", required=True, help="the Unix socket to listen on")
    for verb in verbs.choices.values():
        verb.set_defaults(func=cmd_daemon)
