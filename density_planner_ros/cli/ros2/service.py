"""``service call``: one request to a service, printed as ``ros2 service call`` prints it
(``requester: making request: <repr>`` then ``response:`` and the response's repr). The
request's fields come from a YAML mapping (rosidl_runtime_py's ``set_message_fields``,
which PyPI lacks, in :func:`set_message_fields`); the type, if not given, from the graph."""
from __future__ import annotations

import argparse
import importlib
import json
from typing import Any

import yaml

from density_planner_ros.cli.ros2.messages import is_message, message_to_dict
from density_planner_ros.cli.ros2.session import (DEFAULT_DISCOVERY_TIMEOUT, Session,
                                                  ToolError, positive, run)
from density_planner_ros.cli.ros2.topic import _full_topic_name


def service_class(type_name: str) -> Any:
    """The class of a service type ``pkg/srv/Type``."""
    parts = type_name.split("/")
    if len(parts) != 3 or parts[1] != "srv" or not all(parts):
        raise ToolError(f"service type {type_name!r} is not of the form pkg/srv/Type")
    try:
        return getattr(importlib.import_module(f"{parts[0]}.srv"), parts[2])
    except (ImportError, AttributeError) as exc:
        raise ToolError(f"service type {type_name} is not installed: {exc}") from exc


def _element_class(msg: Any, name: str) -> Any | None:
    """The message class of the elements of a sequence-of-messages field, else None."""
    slot = dict(zip(msg.get_fields_and_field_types(), msg.SLOT_TYPES)).get(name)
    value_type = getattr(slot, "value_type", None)
    namespaces = getattr(value_type, "namespaces", None)
    if not namespaces:
        return None
    return getattr(importlib.import_module(".".join(namespaces)), value_type.name)


def _primitive(current: Any, value: Any) -> Any:
    """``value`` for a field now holding ``current``, in its type (an integer for a float);
    a value of another type is refused here, since rclpy checks field types only when
    ``ROS_PYTHON_CHECK_FIELDS`` is set."""
    if is_message(current):
        raise TypeError("expected a mapping of its fields")
    if hasattr(current, "__len__") and not isinstance(current, (str, bytes)):
        if not isinstance(value, list):
            raise TypeError("expected a list")
        return value
    for kind in (bool, str, bytes):
        if isinstance(current, kind) != isinstance(value, kind):
            raise TypeError(f"expected {type(current).__name__}")
    if isinstance(current, int) and not isinstance(current, bool) and \
            not isinstance(value, int):
        raise TypeError("expected an integer")
    if isinstance(current, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise TypeError("expected a number")
        return float(value)
    return value


def set_message_fields(msg: Any, values: dict[str, Any]) -> Any:
    """Fill ``msg`` from a mapping, recursively (nested messages from mappings, sequences
    of messages from lists of mappings, an integer where a float is declared)."""
    fields = msg.get_fields_and_field_types()
    for name, value in values.items():
        if name not in fields:
            raise ToolError(f"{type(msg).__name__} has no field {name!r} (fields: "
                            f"{', '.join(fields)})")
        current = getattr(msg, name)
        try:
            if is_message(current) and isinstance(value, dict):
                set_message_fields(current, value)
                continue
            element = _element_class(msg, name) if isinstance(value, list) else None
            if element is not None:
                value = [set_message_fields(element(), v) if isinstance(v, dict) else v
                         for v in value]
            else:
                value = _primitive(current, value)
            setattr(msg, name, value)
        except (AssertionError, TypeError, ValueError) as exc:
            raise ToolError(f"field {name!r} of {type(msg).__name__} cannot take "
                            f"{value!r}: {exc}") from exc
    return msg


def service_call(args: argparse.Namespace) -> int:
    timeout = positive(args.timeout, "--timeout") or DEFAULT_DISCOVERY_TIMEOUT
    if args.service_type is not None and "/" not in args.service_type:
        args.values, args.service_type = args.service_type, None    # NAME VALUES
    try:
        values = yaml.safe_load(args.values) if args.values else {}
    except yaml.YAMLError as exc:
        raise ToolError(f"the request {args.values!r} is not YAML: {exc}") from exc
    if values is None:
        values = {}
    if not isinstance(values, dict):
        raise ToolError(f"the request must be a YAML mapping, got {args.values!r}")
    with Session("service") as s:
        name = _full_topic_name(s.node, args.service_name)
        type_name = args.service_type
        if type_name is None:
            types = s.wait_types(name, timeout, service=True)
            if not types:
                raise ToolError(f"service {name} not found (not on the graph within "
                                f"{timeout:g} s); give its type to wait for it")
            type_name = types[0]
        cls = service_class(type_name)
        request = set_message_fields(cls.Request(), values)
        client = s.node.create_client(cls, name)
        if not client.service_is_ready():
            print("waiting for service to become available...", flush=True)
        response = s.call(client, request, timeout, f"service {name}")
        if args.json:
            print(json.dumps({"service": name, "type": type_name,
                              "request": message_to_dict(request, json_safe=True),
                              "response": message_to_dict(response, json_safe=True)}))
        else:
            print(f"requester: making request: {request!r}\n\nresponse:\n{response!r}\n")
    return 0


def cmd_service(args: argparse.Namespace) -> int:
    return run(f"service {args.service_verb}", service_call, args)


def add_parser(sub: Any) -> None:
    sp = sub.add_parser("service", help="ros2 service stand-in: call")
    verbs = sp.add_subparsers(dest="service_verb", required=True, metavar="verb")
    c = verbs.add_parser("call", help="call a service once (like ros2 service call)")
    c.add_argument("service_name", help="e.g. /estimate_risk")
    c.add_argument("service_type", nargs="?", default=None,
                   help="e.g. std_srvs/srv/Trigger (default: the type on the graph)")
    c.add_argument("values", nargs="?", default="{}",
                   help="the request's fields as a YAML mapping, e.g. \"{a: 1}\"")
    c.add_argument("--timeout", type=float, default=None, metavar="S",
                   help=f"wait up to S s for the service and its answer (default "
                        f"{DEFAULT_DISCOVERY_TIMEOUT:g})")
    c.add_argument("--json", action="store_true", help="request and response as JSON")
    c.set_defaults(func=cmd_service)
