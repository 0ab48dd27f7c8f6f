"""``lifecycle nodes|get|set``: managed nodes through their standard lifecycle services
(``<node>/get_state``, ``change_state``, ``get_available_transitions``; lifecycle_msgs),
printed as ``ros2 lifecycle`` prints them: ``inactive [2]``, ``Transitioning successful``."""
from __future__ import annotations

import argparse
import json
from typing import Any

from density_planner_ros.cli.common import did_you_mean
from density_planner_ros.cli.ros2.session import (DEFAULT_DISCOVERY_TIMEOUT, DEFAULT_SPIN_TIME,
                                                  Session, ToolError, absolute_node_name,
                                                  positive, run)
from density_planner_ros.cli.ros2.topic import hidden

GET_STATE = "lifecycle_msgs/srv/GetState"


def _lifecycle_nodes(s: Session) -> list[str]:
    """Nodes that offer ``<node>/get_state`` of type lifecycle_msgs/srv/GetState."""
    return sorted(name[:-len("/get_state")] for name, types in
                  s.node.get_service_names_and_types()
                  if name.endswith("/get_state") and GET_STATE in types)


def _wait_for_node(s: Session, node: str, timeout: float) -> None:
    if not s.spin_until(lambda: node in _lifecycle_nodes(s), timeout):
        raise ToolError(f"node {node} is not a managed (lifecycle) node on the graph (no "
                        f"{node}/get_state within {timeout:g} s)")


def _state(s: Session, node: str, timeout: float) -> Any:
    from lifecycle_msgs.srv import GetState    # rclpy's interface packages
    client = s.node.create_client(GetState, f"{node}/get_state")
    return s.call(client, GetState.Request(), timeout, f"{node}/get_state").current_state


def _transitions(s: Session, node: str, timeout: float) -> list[Any]:
    # local: ROS message packages (argument errors answer without ROS)
    from lifecycle_msgs.srv import GetAvailableTransitions
    client = s.node.create_client(GetAvailableTransitions, f"{node}/get_available_transitions")
    res = s.call(client, GetAvailableTransitions.Request(), timeout,
                 f"{node}/get_available_transitions")
    return [t.transition for t in res.available_transitions]


def lifecycle(args: argparse.Namespace) -> int:
    timeout = positive(args.timeout, "--timeout") or DEFAULT_DISCOVERY_TIMEOUT
    with Session("lifecycle") as s:
        if args.lifecycle_verb == "nodes":
            s.settle(positive(args.spin_time, "--spin-time"))
            names = [n for n in _lifecycle_nodes(s) if args.all or not hidden(n)]
            if args.json:
                print(json.dumps(names))
            elif names:
                print("\n".join(names))
            return 0
        node = absolute_node_name(args.node_name)
        _wait_for_node(s, node, timeout)
        if args.lifecycle_verb == "get":
            st = _state(s, node, timeout)
            print(json.dumps({"node": node, "state": st.label, "id": st.id}) if args.json
                  else f"{st.label} [{st.id}]")
            return 0
        return _set(s, node, args, timeout)


def _set(s: Session, node: str, args: argparse.Namespace, timeout: float) -> int:
    """``lifecycle set``: a transition by label or id among the available ones."""
    # local: ROS message packages (argument errors answer without ROS)
    from lifecycle_msgs.srv import ChangeState
    available = _transitions(s, node, timeout)
    chosen = next((t for t in available if args.transition in (t.label, str(t.id))), None)
    if chosen is None:
        listed = ", ".join(f"{t.label} [{t.id}]" for t in available)
        raise ToolError(f"unknown transition {args.transition!r} for {node}"
                        f"{did_you_mean(args.transition, [t.label for t in available])} "
                        f"(available in state {_state(s, node, timeout).label}: {listed})")
    client = s.node.create_client(ChangeState, f"{node}/change_state")
    request = ChangeState.Request()
    request.transition.id = chosen.id
    request.transition.label = chosen.label
    ok = s.call(client, request, timeout, f"{node}/change_state").success
    if args.json:
        print(json.dumps({"node": node, "transition": chosen.label, "successful": bool(ok)}))
    elif ok:
        print("Transitioning successful")
    if not ok:
        raise ToolError(f"Transitioning failed: {node} refused {chosen.label}", 1)
    return 0


def cmd_lifecycle(args: argparse.Namespace) -> int:
    return run(f"lifecycle {args.lifecycle_verb}", lifecycle, args)


def add_parser(sub: Any) -> None:
    lp = sub.add_parser("lifecycle", help="ros2 lifecycle stand-in: nodes, get, set")
    verbs = lp.add_subparsers(dest="lifecycle_verb", required=True, metavar="verb")
    n = verbs.add_parser("nodes", help="the managed nodes on the graph")
    n.add_argument("-a", "--all", action="store_true", help="also hidden nodes")
    n.add_argument("--spin-time", type=float, default=DEFAULT_SPIN_TIME, metavar="S",
                   help="longest wait for discovery; it ends once the graph is settled")
    g = verbs.add_parser("get", help="a managed node's state, e.g. active [3]")
    g.add_argument("node_name", help="e.g. risk_estimator or /r1/risk_estimator")
    st = verbs.add_parser("set", help="trigger a transition (label or id), e.g. deactivate")
    st.add_argument("node_name", help="e.g. risk_estimator or /r1/risk_estimator")
    st.add_argument("transition", help="e.g. configure, activate, deactivate, cleanup, shutdown")
    for verb in (n, g, st):
        verb.add_argument("--timeout", type=float, default=None, metavar="S",
                          help=f"wait up to S s for the node and each answer (default "
                               f"{DEFAULT_DISCOVERY_TIMEOUT:g})")
        verb.add_argument("--json", action="store_true", help="print JSON")
        verb.set_defaults(func=cmd_lifecycle)
