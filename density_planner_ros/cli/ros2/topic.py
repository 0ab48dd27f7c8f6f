"""``topic echo``: find the topic's type on the graph, subscribe with a QoS every
publisher is compatible with (ros2cli's rule), print each message as YAML + ``---`` or as
JSON lines."""
from __future__ import annotations

import argparse
import collections
import json
import math
import sys
import time
from typing import Any, Sequence

from density_planner_ros.cli.ros2.messages import (DEFAULT_TRUNCATE_LENGTH, convert,
                                                   is_message, message_class, message_to_dict,
                                                   message_to_yaml, yaml_dump)
from density_planner_ros.cli.ros2.session import (DEFAULT_DISCOVERY_TIMEOUT, DEFAULT_SPIN_TIME,
                                                  Session, ToolError, positive, run)

#: Longest a ``topic echo`` waits for a publisher after the topic appeared (QoS choice) [s].
PUBLISHER_GRACE = 1.0
QOS_PRESETS = ("default", "system_default", "sensor_data", "services_default", "parameters",
               "parameter_events", "action_status_default", "best_available")
RELIABILITIES = ("system_default", "reliable", "best_effort", "best_available")
DURABILITIES = ("system_default", "transient_local", "volatile", "best_available")
HISTORIES = ("system_default", "keep_last", "keep_all")


def _full_topic_name(node: Any, topic: str) -> str:
    # local: rclpy (argument errors answer without ROS)
    from rclpy.exceptions import InvalidTopicNameException
    from rclpy.expand_topic_name import expand_topic_name
    from rclpy.validate_full_topic_name import validate_full_topic_name
    try:
        name = expand_topic_name(topic, node.get_name(), node.get_namespace())
        validate_full_topic_name(name)
    except (InvalidTopicNameException, ValueError) as exc:
        raise ToolError(f"invalid topic name {topic!r}: {exc}") from exc
    return name



def choose_qos(node: Any, topic: str, args: argparse.Namespace) -> tuple[Any, list[str]]:
    """ros2cli's ``EchoVerb.choose_qos``: explicit ``--qos-*`` flags on the preset, else the
    preset adapted to the publishers on the graph. Returns the profile and notes."""
    # local: rclpy (argument errors answer without ROS)
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSPresetProfiles, ReliabilityPolicy
    if args.qos_profile not in QOS_PRESETS:
        raise ToolError(f"--qos-profile must be one of {', '.join(QOS_PRESETS)}, got "
                        f"{args.qos_profile!r}")
    profile = QoSPresetProfiles.get_from_short_key(args.qos_profile)
    notes: list[str] = []
    explicit = any(v is not None for v in (args.qos_reliability, args.qos_durability,
                                           args.qos_depth, args.qos_history))
    if explicit:
        if args.qos_history:
            profile.history = HistoryPolicy.get_from_short_key(args.qos_history)
        if args.qos_reliability:
            profile.reliability = ReliabilityPolicy.get_from_short_key(args.qos_reliability)
        if args.qos_durability:
            profile.durability = DurabilityPolicy.get_from_short_key(args.qos_durability)
        if args.qos_depth is not None:
            if args.qos_depth < 0:
                raise ToolError(f"--qos-depth must be >= 0, got {args.qos_depth}")
            profile.depth = args.qos_depth
        if profile.durability == DurabilityPolicy.TRANSIENT_LOCAL and profile.depth == 0:
            profile.depth = 1
        return profile, notes
    pubs = node.get_publishers_info_by_topic(topic)
    if not pubs:
        return profile, notes
    reliable = sum(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in pubs)
    latched = sum(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in pubs)
    if reliable == len(pubs):
        profile.reliability = ReliabilityPolicy.RELIABLE
    else:
        if reliable:
            notes.append("some, but not all, publishers are reliable: subscribing best "
                         "effort (it connects to all of them)")
        profile.reliability = ReliabilityPolicy.BEST_EFFORT
    if latched == len(pubs):
        profile.durability = DurabilityPolicy.TRANSIENT_LOCAL
    else:
        if latched:
            notes.append("some, but not all, publishers are transient local: subscribing "
                         "volatile (it connects to all of them)")
        profile.durability = DurabilityPolicy.VOLATILE
    return profile, notes


def _select_field(msg: Any, path: Sequence[str]) -> Any:
    for name in path:
        if not is_message(msg) or name not in msg.get_fields_and_field_types():
            raise ToolError(f"invalid field {'.'.join(path)!r}: no field {name!r}")
        msg = getattr(msg, name)
    return msg


def _format_message(value: Any, args: argparse.Namespace) -> str:
    truncate = None if args.full_length else args.truncate_length
    if args.json:
        data = (message_to_dict(value, truncate_length=truncate, no_arr=args.no_arr,
                                no_str=args.no_str, json_safe=True) if is_message(value)
                else convert(value, None, truncate, args.no_arr, args.no_str, True))
        return json.dumps(data, allow_nan=False)
    if is_message(value):
        return message_to_yaml(value, truncate_length=truncate, no_arr=args.no_arr,
                               no_str=args.no_str, flow_style=args.flow_style) + "---"
    data = convert(value, None, truncate, args.no_arr, args.no_str, False)
    if isinstance(data, list):
        return yaml_dump(data, args.flow_style) + "---"
    return f"{data}\n---"


def topic_echo(args: argparse.Namespace) -> int:
    timeout = positive(args.timeout, "--timeout")
    if args.truncate_length is not None and args.truncate_length < 0:
        raise ToolError(f"--truncate-length must be >= 0, got {args.truncate_length}")
    path = [p for p in (args.field or "").split(".") if p]
    if args.field is not None and not path:
        raise ToolError(f"invalid --field {args.field!r}")
    t_start = time.monotonic()
    deadline = None if timeout is None else t_start + timeout
    with Session("echo") as s:
        topic = _full_topic_name(s.node, args.topic_name)
        if args.message_type:
            cls = message_class(args.message_type)
            s.wait_types(topic, min(PUBLISHER_GRACE, timeout or PUBLISHER_GRACE))
        else:
            wait = timeout if timeout is not None else DEFAULT_DISCOVERY_TIMEOUT
            types = s.wait_types(topic, wait)
            if not types:
                if not s.ok():
                    return 0
                raise ToolError(f"topic {topic} does not exist (not on the graph within "
                                f"{wait:g} s)")
            if len(types) > 1:
                raise ToolError(f"cannot echo topic {topic}: it has more than one type "
                                f"({', '.join(types)}); give the type")
            cls = message_class(types[0])
        # a topic may appear through a subscriber first: give its publishers a moment, so
        # a latched topic is subscribed transient local
        grace = PUBLISHER_GRACE if deadline is None else \
            max(0.0, min(PUBLISHER_GRACE, deadline - time.monotonic()))
        s.spin_until(lambda: bool(s.node.get_publishers_info_by_topic(topic)), grace)
        if path:
            _select_field(cls(), path)   # a bad --field fails now, not at the first message
        qos, notes = choose_qos(s.node, topic, args)
        for note in notes:
            print(f"density-planner topic echo: warning: {note}", file=sys.stderr)
        received = [0]
        done = [False]

        def on_message(msg: Any) -> None:
            if done[0]:
                return
            value = _select_field(msg, path) if path else msg
            print(_format_message(value, args), flush=True)
            received[0] += 1
            if args.once:
                done[0] = True

        s.node.create_subscription(cls, topic, on_message, qos)
        left = None if deadline is None else max(0.0, deadline - time.monotonic())
        s.spin_until(lambda: done[0], left)
        if args.once and not received[0] and s.ok():
            raise ToolError(f"no message on {topic} within {timeout:g} s", 3)
    return 0


def cmd_topic(args: argparse.Namespace) -> int:
    verbs = {"echo": topic_echo, "list": topic_list, "info": topic_info, "hz": topic_hz}
    return run(f"topic {args.topic_verb}", verbs[args.topic_verb], args)





# ======================================================================= topic list / info / hz
def hidden(name: str) -> bool:
    """ros2cli's rule: a name with a token starting with ``_`` is hidden."""
    return any(part.startswith("_") for part in name.split("/") if part)


def topic_list(args: argparse.Namespace) -> int:
    """``ros2 topic list``: the topics on the graph, sorted; ``-t`` with their types."""
    with Session("topic") as s:
        s.settle(positive(args.spin_time, "--spin-time"))
        topics = sorted((n, t) for n, t in s.node.get_topic_names_and_types()
                        if args.include_hidden_topics or not hidden(n))
    if args.count_topics:
        print(len(topics))
    elif args.json:
        print(json.dumps([{"name": n, "types": list(t)} for n, t in topics]))
    else:
        for name, types in topics:
            print(f"{name} [{', '.join(types)}]" if args.show_types else name)
    return 0


def _qos_text(q: Any) -> list[str]:
    """ros2cli's QoS block of ``topic info -v``."""
    def duration(d: Any) -> str:
        ns = d.nanoseconds
        return "Infinite" if ns >= 2**63 - 1 else f"{ns} nanoseconds"
    depth = "UNKNOWN" if q.depth == 0 else str(q.depth)
    return ["QoS profile:",
            f"  Reliability: {q.reliability.name}",
            f"  History (Depth): {q.history.name} ({depth})",
            f"  Durability: {q.durability.name}",
            f"  Lifespan: {duration(q.lifespan)}",
            f"  Deadline: {duration(q.deadline)}",
            f"  Liveliness: {q.liveliness.name}",
            f"  Liveliness lease duration: {duration(q.liveliness_lease_duration)}"]


def _endpoint_text(info: Any) -> list[str]:
    gid = ".".join(f"{b:02x}" for b in info.endpoint_gid)
    return [f"Node name: {info.node_name}", f"Node namespace: {info.node_namespace}",
            f"Topic type: {info.topic_type}", f"Endpoint type: {info.endpoint_type.name}",
            f"GID: {gid}", *_qos_text(info.qos_profile), ""]


def topic_info(args: argparse.Namespace) -> int:
    """``ros2 topic info``: type, publisher and subscription counts (``-v``: each endpoint
    with its QoS)."""
    timeout = positive(args.timeout, "--timeout") or DEFAULT_DISCOVERY_TIMEOUT
    with Session("topic") as s:
        topic = _full_topic_name(s.node, args.topic_name)
        types = s.wait_types(topic, timeout)
        if not types:
            raise ToolError(f"unknown topic {topic} (not on the graph within {timeout:g} s)")
        s.settle(min(timeout, 1.0))      # the other endpoints of the topic
        pubs = s.node.get_publishers_info_by_topic(topic)
        subs = [i for i in s.node.get_subscriptions_info_by_topic(topic)
                if i.node_name != s.node.get_name()]
    if args.json:
        print(json.dumps({"name": topic, "types": types, "publisher_count": len(pubs),
                          "subscription_count": len(subs)}))
        return 0
    lines = [f"Type: {'; '.join(types)}"]
    for label, infos in (("Publisher", pubs), ("Subscription", subs)):
        if args.verbose:
            lines += ["", f"{label} count: {len(infos)}", ""]
            for info in infos:
                lines += _endpoint_text(info)
        else:
            lines.append(f"{label} count: {len(infos)}")
    print("\n".join(lines).rstrip("\n"))
    return 0


def rate_text(periods: Sequence[float]) -> str:
    """ros2cli's ``topic hz`` block of one window of inter-arrival times [s]."""
    n = len(periods)
    mean = sum(periods) / n
    std = math.sqrt(sum((p - mean) ** 2 for p in periods) / n)
    return (f"average rate: {1.0 / mean:.3f}\n\tmin: {min(periods):.3f}s max: "
            f"{max(periods):.3f}s std dev: {std:.5f}s window: {n + 1}")


def topic_hz(args: argparse.Namespace) -> int:
    """``ros2 topic hz``: the receive rate over the last ``--window`` messages, printed
    every second (wall clock), until ``--timeout`` or Ctrl-C."""
    timeout = positive(args.timeout, "--timeout")
    if args.window < 2:
        raise ToolError(f"--window must be >= 2, got {args.window}")
    deadline = None if timeout is None else time.monotonic() + timeout
    with Session("hz") as s:
        topic = _full_topic_name(s.node, args.topic_name)
        wait = timeout if timeout is not None else DEFAULT_DISCOVERY_TIMEOUT
        types = s.wait_types(topic, wait)
        if not types or not s.spin_until(
                lambda: bool(s.node.get_publishers_info_by_topic(topic)), wait):
            raise ToolError(f"topic {topic} has no publisher (none on the graph within "
                            f"{wait:g} s)")
        qos, _ = choose_qos(s.node, topic, argparse.Namespace(
            qos_profile="sensor_data", qos_reliability=None, qos_durability=None,
            qos_depth=None, qos_history=None))    # ros2cli's hz: the echo rule
        stamps: collections.deque[float] = collections.deque(maxlen=args.window + 1)
        s.node.create_subscription(message_class(types[0]), topic,
                                   lambda _m: stamps.append(time.monotonic()), qos,
                                   raw=True)
        printed = 0
        while s.ok() and (deadline is None or time.monotonic() < deadline):
            left = 1.0 if deadline is None else min(1.0, deadline - time.monotonic())
            s.spin_until(lambda: False, max(left, 0.0))
            if len(stamps) >= 2:
                t = list(stamps)
                print(rate_text([b - a for a, b in zip(t, t[1:])]), flush=True)
                printed += 1
        if not printed and s.ok():
            raise ToolError(f"no two messages on {topic} within {timeout:g} s", 3)
    return 0


def add_parser(sub: Any) -> None:
    """``topic echo`` with ros2cli's flag names."""
    tp = sub.add_parser("topic", help="ros2 topic stand-in: list, info, hz, echo")
    verbs = tp.add_subparsers(dest="topic_verb", required=True, metavar="verb")
    te = verbs.add_parser("echo", help="print the messages of a topic (YAML like ros2 topic "
                          "echo, or JSON lines)")
    te.add_argument("topic_name", help="e.g. /scenario")
    te.add_argument("message_type", nargs="?", default=None,
                    help="e.g. std_msgs/msg/String (default: the type on the graph)")
    te.add_argument("--once", action="store_true", help="print the first message and exit")
    te.add_argument("--timeout", type=float, default=None, metavar="S",
                    help="stop after S s (and wait at most S s for the topic, default "
                         f"{DEFAULT_DISCOVERY_TIMEOUT:g} s); with --once and no message: exit 3")
    te.add_argument("--json", action="store_true", help="one JSON object per message and line")
    te.add_argument("--qos-profile", default="sensor_data",
                    help=f"preset to start from: {', '.join(QOS_PRESETS)}")
    te.add_argument("--qos-depth", type=int, default=None, metavar="N",
                    help="history depth (default: the preset's)")
    te.add_argument("--qos-history", choices=HISTORIES, default=None,
                    help="history policy (default: the preset's)")
    te.add_argument("--qos-reliability", choices=RELIABILITIES, default=None,
                    help="default: compatible with the publishers on the graph")
    te.add_argument("--qos-durability", choices=DURABILITIES, default=None,
                    help="default: compatible with the publishers on the graph")
    te.add_argument("--field", default=None,
                    help="print one field, e.g. pose.pose.position (default: the message)")
    te.add_argument("--full-length", "-f", action="store_true",
                    help="do not truncate long arrays and strings")
    te.add_argument("--truncate-length", "-l", type=int, default=DEFAULT_TRUNCATE_LENGTH,
                    help="truncate arrays and strings to this length")
    te.add_argument("--no-arr", action="store_true", help="do not print array fields")
    te.add_argument("--no-str", action="store_true", help="do not print string fields")
    te.add_argument("--flow-style", action="store_true", help="YAML flow style")
    te.set_defaults(func=cmd_topic)

    tl = verbs.add_parser("list", help="the topics on the graph (like ros2 topic list)")
    tl.add_argument("-t", "--show-types", action="store_true", help="each topic's type")
    tl.add_argument("-c", "--count-topics", action="store_true", help="only their number")
    tl.add_argument("-a", "--include-hidden-topics", action="store_true",
                    help="also hidden topics (a name token starting with _)")
    tl.add_argument("--spin-time", type=float, default=DEFAULT_SPIN_TIME, metavar="S",
                    help="longest wait for discovery; it ends once the graph is settled")
    tl.add_argument("--json", action="store_true", help="one JSON list of names and types")
    tl.set_defaults(func=cmd_topic)

    ti = verbs.add_parser("info", help="a topic's type and endpoint counts (like ros2 topic "
                          "info)")
    ti.add_argument("topic_name", help="e.g. /odom")
    ti.add_argument("-v", "--verbose", action="store_true",
                    help="each publisher and subscription with its QoS")
    ti.add_argument("--timeout", type=float, default=None, metavar="S",
                    help=f"wait up to S s for the topic (default {DEFAULT_DISCOVERY_TIMEOUT:g})")
    ti.add_argument("--json", action="store_true", help="print one JSON object")
    ti.set_defaults(func=cmd_topic)

    th = verbs.add_parser("hz", help="a topic's receive rate (like ros2 topic hz)")
    th.add_argument("topic_name", help="e.g. /odom")
    th.add_argument("-w", "--window", type=int, default=10000,
                    help="messages the statistics are over")
    th.add_argument("--timeout", type=float, default=None, metavar="S",
                    help="stop after S s (default: at Ctrl-C); no two messages by then: exit 3")
    th.set_defaults(func=cmd_topic)
