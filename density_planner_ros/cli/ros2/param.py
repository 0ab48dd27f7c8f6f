"""``param get|set|list|describe`` through the node's standard parameter services
(rcl_interfaces) with rclpy's ``AsyncParameterClient``. ``set`` parses VALUE as YAML and
converts it into the parameter's declared type (an integer for a double, any text for a
string), so ``param set /simulator rate 2`` works where ``ros2 param set`` would send an
integer and be refused."""
from __future__ import annotations

import argparse
import json
import math
import re
import sys
import time
from typing import Any, Sequence

import yaml

from density_planner_ros.cli.ros2.session import (DEFAULT_DISCOVERY_TIMEOUT, Session,
                                                  ToolError, absolute_node_name, node_names,
                                                  positive, run)


TYPE_NAMES = {1: "boolean", 2: "integer", 3: "double", 4: "string", 5: "byte array",
              6: "boolean array", 7: "integer array", 8: "double array", 9: "string array",
              0: "not set"}
#: ``ros2 param get``'s labels (ros2param 0.32)
_LABELS = {1: "Boolean value is:", 2: "Integer value is:", 3: "Double value is:",
           4: "String value is:", 5: "Byte values are:", 6: "Boolean values are:",
           7: "Integer values are:", 8: "Double values are:", 9: "String values are:"}


class ParamClient:
    """The parameter services of one remote node, through rclpy's AsyncParameterClient."""

    def __init__(self, session: Session, node_name: str, timeout: float):
        # local: rclpy (argument errors answer without ROS)
        from rclpy.parameter_client import AsyncParameterClient
        self.s = session
        self.name = absolute_node_name(node_name)
        self.timeout = timeout
        if not session.spin_until(lambda: self.name in node_names(session.node), timeout):
            raise ToolError(f"node {self.name} not found (not on the graph within "
                            f"{timeout:g} s)")
        self.client = AsyncParameterClient(session.node, self.name)
        deadline = time.monotonic() + timeout
        while not self.client.services_are_ready():
            if time.monotonic() >= deadline or not session.ok():
                raise ToolError(f"node {self.name} offers no parameter services (none "
                                f"answered within {timeout:g} s)")
            session.spin_until(lambda: False, 0.05)

    def call(self, what: str, future: Any) -> Any:
        if not self.s.spin_until(future.done, self.timeout):
            future.cancel()
            raise ToolError(f"{self.name}/{what} did not answer within {self.timeout:g} s")
        if future.exception() is not None:
            raise ToolError(f"{self.name}/{what} failed: {future.exception()}")
        return future.result()

    def describe(self, names: Sequence[str]) -> list[Any]:
        res = self.call("describe_parameters", self.client.describe_parameters(list(names)))
        if len(res.descriptors) != len(names):
            known = set(self.list_names())
            missing = [n for n in names if n not in known] or list(names)
            raise ToolError(f"node {self.name} has no parameter {', '.join(missing)}")
        return list(res.descriptors)

    def get(self, name: str) -> Any:
        res = self.call("get_parameters", self.client.get_parameters([name]))
        if not res.values:
            raise ToolError(f"node {self.name} has no parameter {name}")
        return res.values[0]

    def list_names(self, prefixes: Sequence[str] = ()) -> list[str]:
        res = self.call("list_parameters", self.client.list_parameters(list(prefixes)))
        return sorted(res.result.names)

    def set(self, name: str, value: Any) -> Any:
        # local: ROS message packages (argument errors answer without ROS)
        from rcl_interfaces.msg import Parameter as ParameterMsg
        res = self.call("set_parameters",
                        self.client.set_parameters([ParameterMsg(name=name, value=value)]))
        return res.results[0]


def python_value(pv: Any) -> Any:
    """The Python value of an rcl_interfaces/ParameterValue (lists for arrays)."""
    t = pv.type
    if t == 1:
        return bool(pv.bool_value)
    if t == 2:
        return int(pv.integer_value)
    if t == 3:
        return float(pv.double_value)
    if t == 4:
        return str(pv.string_value)
    if t == 5:
        return [b[0] if isinstance(b, (bytes, bytearray)) else int(b)
                for b in pv.byte_array_value]
    if t == 6:
        return [bool(v) for v in pv.bool_array_value]
    if t == 7:
        return [int(v) for v in pv.integer_array_value]
    if t == 8:
        return [float(v) for v in pv.double_array_value]
    if t == 9:
        return [str(v) for v in pv.string_array_value]
    return None


def parameter_value(text: str, descriptor: Any) -> Any:
    """VALUE parsed as YAML (rclpy's ``get_parameter_value``, as ``ros2 param set`` does)
    and converted into the declared type of the parameter (``descriptor.type``) where that
    loses nothing: an integer for a double, any text for a string, integer lists for double
    arrays, an integral double for an integer; anything else is a :class:`ToolError`."""
    # local: rclpy and ROS message packages (argument errors answer without ROS)
    from rcl_interfaces.msg import ParameterValue
    from rclpy.parameter import get_parameter_value
    raw = yaml_value = None
    try:
        yaml_value = yaml.safe_load(text)
    except yaml.YAMLError:          # not YAML: the text itself, as a string
        raw = text
    guess = ParameterValue(type=4, string_value=text) if raw is not None else \
        get_parameter_value(text)
    want = int(descriptor.type)
    if getattr(descriptor, "dynamic_typing", False) or want == 0 or guess.type == want:
        return guess
    out = ParameterValue(type=want)

    def bad() -> ToolError:
        return ToolError(f"VALUE {text!r} is not {'an' if want in (2, 7) else 'a'} "
                         f"{TYPE_NAMES.get(want, want)} (the type of parameter "
                         f"{descriptor.name})")

    def integral(v: Any) -> int:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or \
                (isinstance(v, float) and not (math.isfinite(v) and v.is_integer())):
            raise bad()
        return int(v)

    def real(v: Any) -> float:
        if isinstance(v, str):          # YAML 1.1 reads 1e-3 (no dot) as a string
            try:
                return float(v)
            except ValueError:
                raise bad() from None
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise bad()
        return float(v)

    if want == 4:                                # string: the text itself
        out.string_value = text if raw is not None or not isinstance(yaml_value, str) \
            else yaml_value
    elif want == 3:
        out.double_value = real(yaml_value)
    elif want == 2:
        out.integer_value = integral(yaml_value)
    elif want == 1:
        if not isinstance(yaml_value, bool):
            raise bad()
        out.bool_value = yaml_value
    elif want in (6, 7, 8, 9):
        if not isinstance(yaml_value, list):
            raise bad()
        if want == 6:
            if not all(isinstance(v, bool) for v in yaml_value):
                raise bad()
            out.bool_array_value = yaml_value
        elif want == 7:
            out.integer_array_value = [integral(v) for v in yaml_value]
        elif want == 8:
            out.double_array_value = [real(v) for v in yaml_value]
        else:
            out.string_array_value = [v if isinstance(v, str) else
                                      yaml.safe_dump(v, default_flow_style=True).strip()
                                      .removesuffix("...").strip() for v in yaml_value]
    else:
        raise bad()
    return out


def _descriptor_dict(d: Any) -> dict[str, Any]:
    ranges = list(d.floating_point_range) + list(d.integer_range)
    out: dict[str, Any] = {"name": d.name, "type": TYPE_NAMES.get(int(d.type), str(d.type)),
                           "description": d.description, "read_only": bool(d.read_only),
                           "dynamic_typing": bool(getattr(d, "dynamic_typing", False)),
                           "additional_constraints": d.additional_constraints}
    if ranges:
        out.update({"min": ranges[0].from_value, "max": ranges[0].to_value,
                    "step": ranges[0].step})
    return out


def _descriptor_text(d: Any) -> str:
    """``ros2 param describe``'s layout."""
    lines = [f"Parameter name: {d.name}", f"  Type: {TYPE_NAMES.get(int(d.type), d.type)}"]
    if d.description:
        lines.append(f"  Description: {d.description}")
    lines.append("  Constraints:")
    if d.read_only:
        lines.append("    Read only: true")
    ranges = list(d.floating_point_range) + list(d.integer_range)
    if ranges:
        lines += [f"    Min value: {ranges[0].from_value}", f"    Max value: {ranges[0].to_value}"]
        if ranges[0].step:
            lines.append(f"    Step: {ranges[0].step}")
    if d.additional_constraints:
        lines.append(f"    Additional constraints: {d.additional_constraints}")
    return "\n".join(lines)


def _param_timeout(args: argparse.Namespace) -> float:
    return positive(args.timeout, "--timeout") or DEFAULT_DISCOVERY_TIMEOUT


def cmd_param(args: argparse.Namespace) -> int:
    verb = args.param_verb
    with Session("param") as s:
        pc = ParamClient(s, args.node_name, _param_timeout(args))
        if verb == "get":
            pv = pc.get(args.parameter_name)
            value = python_value(pv)
            if args.json:
                print(json.dumps({"node": pc.name, "name": args.parameter_name,
                                  "type": TYPE_NAMES.get(int(pv.type), str(pv.type)),
                                  "value": value}))
            elif int(pv.type) == 0:
                print("Parameter not set.")
            elif args.hide_type:
                print(value)
            else:
                print(_LABELS[int(pv.type)], value)
            return 0
        if verb == "set":
            (desc,) = pc.describe([args.parameter_name])
            pv = parameter_value(args.value, desc)
            result = pc.set(args.parameter_name, pv)
            reason = " ".join(result.reason.split())
            if args.json:
                print(json.dumps({"node": pc.name, "name": args.parameter_name,
                                  "type": TYPE_NAMES.get(int(pv.type), str(pv.type)),
                                  "value": python_value(pv),
                                  "successful": bool(result.successful), "reason": reason}))
            if result.successful:
                if not args.json:
                    print("Set parameter successful" + (f": {reason}" if reason else ""))
                return 0
            print("Setting parameter failed" + (f": {reason}" if reason else ""),
                  file=sys.stderr)
            return 3
        if verb == "list":
            names = pc.list_names(args.param_prefixes or ())
            if args.filter:
                try:
                    rx = re.compile(args.filter)
                except re.error as exc:
                    raise ToolError(f"--filter {args.filter!r} is not a regular expression: "
                                    f"{exc}") from exc
                names = [n for n in names if rx.match(n)]
            types: dict[str, str] = {}
            if args.param_type and names:
                types = {d.name: TYPE_NAMES.get(int(d.type), str(d.type))
                         for d in pc.describe(names)}
            if args.json:
                print(json.dumps({"node": pc.name, "parameters": [
                    {"name": n, **({"type": types[n]} if n in types else {})} for n in names]}))
            else:
                for n in names:
                    print(f"  {n} (type: {types[n]})" if n in types else f"  {n}")
            return 0
        if verb == "describe":
            descs = pc.describe(args.parameter_names)
            if args.json:
                print(json.dumps({"node": pc.name,
                                  "parameters": [_descriptor_dict(d) for d in descs]}))
            else:
                print("\n".join(_descriptor_text(d) for d in descs))
            return 0
    raise ToolError(f"unknown param verb {verb!r}")


def cmd_param_main(args: argparse.Namespace) -> int:
    return run(f"param {args.param_verb}", cmd_param, args)


def add_parser(sub: Any) -> None:
    """``param get|set|list|describe`` with ros2param's arguments."""
    pp = sub.add_parser("param", help="ros2 param stand-in: get, set, list, describe")
    pv = pp.add_subparsers(dest="param_verb", required=True, metavar="verb")
    node_help = "node name, e.g. simulator or /ns/simulator"
    g = pv.add_parser("get", help="print a parameter's value")
    g.add_argument("node_name", help=node_help)
    g.add_argument("parameter_name", help="e.g. rate")
    g.add_argument("--hide-type", action="store_true", help="print the value only")
    s = pv.add_parser("set", help="set a parameter (VALUE as YAML, in the parameter's type); "
                      "a refusal prints the node's reason and exits 3")
    s.add_argument("node_name", help=node_help)
    s.add_argument("parameter_name", help="e.g. rate")
    s.add_argument("value", help="e.g. 2.0, true, '[1, 2]', text")
    ls = pv.add_parser("list", help="the names of a node's parameters")
    ls.add_argument("node_name", help=node_help)
    ls.add_argument("--param-prefixes", nargs="+", default=[], metavar="PREFIX",
                    help="only names with these prefixes (default: all)")
    ls.add_argument("--param-type", action="store_true", help="print each parameter's type")
    ls.add_argument("--filter", default=None,
                    help="only names matching this regex (default: all)")
    de = pv.add_parser("describe", help="type, description and constraints of parameters")
    de.add_argument("node_name", help=node_help)
    de.add_argument("parameter_names", nargs="+", help="one or more parameter names")
    for verb in (g, s, ls, de):
        verb.add_argument("--timeout", type=float, default=None, metavar="S",
                          help="wait up to S s for the node and each answer (default "
                               f"{DEFAULT_DISCOVERY_TIMEOUT:g})")
        verb.add_argument("--json", action="store_true", help="print one JSON object")
        verb.set_defaults(func=cmd_param_main)
