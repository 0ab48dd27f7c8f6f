"""Stand-ins for the ``ros2`` tools that PyPI lacks (no ros2cli, no rosbag2 there).

``density-planner topic echo``, ``density-planner bag info`` and ``density-planner param
get|set|list|describe`` behave and print like ``ros2 topic echo``, ``ros2 bag info`` and
``ros2 param`` of ROS 2 Jazzy (ros2cli 0.32, rosbag2 0.26), built from what is on PyPI:

* ``topic echo TOPIC [TYPE]`` finds the topic's type on the graph
  (``get_topic_names_and_types``), subscribes with a QoS every publisher is compatible with
  (ros2cli's rule: the ``--qos-profile`` preset, default ``sensor_data``, made reliable
  when every publisher is reliable and transient local when every one is; explicit
  ``--qos-*`` flags win) and prints each message as YAML followed by ``---``
  (:func:`message_to_yaml`, rosidl_runtime_py's layout: fields in ``.msg`` order, arrays
  and strings longer than ``--truncate-length`` cut with ``...``) or, with ``--json``, one
  JSON object per line (non-finite floats as the strings ``"nan"``, ``"inf"``,
  ``"-inf"``; bytes as lists of integers).
* ``bag info FILE|DIR`` reads an MCAP file of this package or a rosbag2 bag directory
  (``metadata.yaml`` + ``.mcap`` files, split bags too) with :class:`~density_planner_ros.
  bag.reader.BagReader` and prints rosbag2's ``format_bag_meta_data`` layout (local time
  like rosbag2; set ``TZ`` for another zone) or one JSON object.
* ``param`` talks to the node's standard parameter services (``/NODE/get_parameters``,
  ``set_parameters``, ``list_parameters``, ``describe_parameters``; rcl_interfaces) with
  rclpy's ``AsyncParameterClient``. ``set`` parses VALUE as YAML and converts it into the
  parameter's declared type (an integer for a double, any text for a string), so
  ``param set /simulator rate 2`` works where ``ros2 param set`` would send an integer
  and be refused.

Exit status: 0 done; 2 bad input or nothing to talk to (a topic or node absent within
``--timeout``, an unknown parameter, a damaged or non-bag file, a VALUE that is not of the
parameter's type), one line on stderr; 3 the node refused a ``param set`` (its reason on
stderr) or ``topic echo --once`` got no message within ``--timeout``. Ctrl-C ends
``topic echo`` with 0.
"""
from __future__ import annotations

import argparse
import array
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import yaml

#: Longest array or string printed whole by ``topic echo`` (rosidl_runtime_py's default).
DEFAULT_TRUNCATE_LENGTH = 128
#: How long ``topic echo`` (without ``--timeout``) and ``param`` wait for the graph [s].
DEFAULT_DISCOVERY_TIMEOUT = 5.0
#: Longest a ``topic echo`` waits for a publisher after the topic appeared (QoS choice) [s].
PUBLISHER_GRACE = 1.0
QOS_PRESETS = ("default", "system_default", "sensor_data", "services_default", "parameters",
               "parameter_events", "action_status_default", "best_available")
RELIABILITIES = ("system_default", "reliable", "best_effort", "best_available")
DURABILITIES = ("system_default", "transient_local", "volatile", "best_available")
HISTORIES = ("system_default", "keep_last", "keep_all")


class ToolError(Exception):
    """A failure reported as one line on stderr with an exit status (default 2)."""

    def __init__(self, message: str, code: int = 2):
        super().__init__(" ".join(str(message).split()))
        self.code = code


class OneLineParser(argparse.ArgumentParser):
    """argparse whose usage errors are one line on stderr (exit 2), not usage + error."""

    def error(self, message: str):  # noqa: D102 (argparse API)
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())}\n")


def one_line_errors(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Give an existing parser (one made by ``add_parser``) :class:`OneLineParser`'s errors."""
    parser.error = OneLineParser.error.__get__(parser)  # type: ignore[method-assign]
    return parser


# ======================================================================= messages -> dicts
def _is_message(value: Any) -> bool:
    return hasattr(value, "get_fields_and_field_types") and hasattr(value, "__slots__")


def _array_info(value: Any, field_type: str) -> str:
    """rosidl_runtime_py's abbreviation of an array field (``--no-arr``)."""
    if field_type.startswith("sequence<"):
        inner = field_type[len("sequence<"):-1]
        if "," in inner:
            name, bound = (s.strip() for s in inner.rsplit(",", 1))
            return f"<sequence type: {name}[{bound}], length: {len(value)}>"
        return f"<sequence type: {inner}, length: {len(value)}>"
    if field_type.endswith("]") and "[" in field_type:
        name, size = field_type[:-1].split("[", 1)
        return f"<array type: {name}[{size}]>"
    return "unknown"


def _convert(value: Any, field_type: str | None, truncate: int | None, no_arr: bool,
             no_str: bool, json_safe: bool) -> Any:
    import numpy as np
    if _is_message(value):
        return message_to_dict(value, truncate_length=truncate, no_arr=no_arr, no_str=no_str,
                               json_safe=json_safe)
    if isinstance(value, (bytes, bytearray)):
        data = bytes(value)
        cut = truncate is not None and len(data) > truncate
        if json_safe:
            out: Any = list(data[:truncate] if cut else data)
            return out + ["..."] if cut else out
        text = "".join(chr(c) for c in (data[:truncate] if cut else data))
        return text + "..." if cut else text
    if isinstance(value, str):
        if no_str:
            return f"<string length: <{len(value)}>>"
        if truncate is not None and len(value) > truncate:
            return value[:truncate] + "..."
        return value
    if isinstance(value, (list, tuple, array.array, np.ndarray)):
        if no_arr and field_type is not None:
            return _array_info(value, field_type)
        items = list(value)
        cut = truncate is not None and len(items) > truncate
        if cut:
            items = items[:truncate]
        out = [_convert(v, None, truncate, no_arr, no_str, json_safe) for v in items]
        return out + ["..."] if cut else out
    if isinstance(value, np.generic):
        value = value.item()
    if json_safe and isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    return value


def message_to_dict(msg: Any, *, truncate_length: int | None = None, no_arr: bool = False,
                    no_str: bool = False, json_safe: bool = False) -> dict[str, Any]:
    """A ROS message as a dict in ``.msg`` field order, walking
    ``get_fields_and_field_types()`` (what rosidl_runtime_py's ``message_to_ordereddict``
    does; that package is not on PyPI). ``json_safe``: bytes as integer lists, non-finite
    floats as ``"nan"``/``"inf"``/``"-inf"``."""
    out: dict[str, Any] = {}
    for name, field_type in msg.get_fields_and_field_types().items():
        out[name] = _convert(getattr(msg, name, None), field_type, truncate_length, no_arr,
                             no_str, json_safe)
    return out


def _yaml_dump(data: Any, flow_style: bool = False) -> str:
    return yaml.safe_dump(data, allow_unicode=True, width=sys.maxsize, sort_keys=False,
                          default_flow_style=flow_style)


def message_to_yaml(msg: Any, *, truncate_length: int | None = None, no_arr: bool = False,
                    no_str: bool = False, flow_style: bool = False) -> str:
    """YAML text of a message as ``ros2 topic echo`` prints it (without the ``---``)."""
    return _yaml_dump(message_to_dict(msg, truncate_length=truncate_length, no_arr=no_arr,
                                      no_str=no_str), flow_style)


# ======================================================================= the graph
class Session:
    """rclpy in this process: a hidden node (``_density_planner_cli_<pid>``, no parameter
    services of its own) on ``ROS_DOMAIN_ID``, spun by hand, closed on exit."""

    def __init__(self, verb: str):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.utilities import get_default_context
        self.rclpy = rclpy
        self.context = get_default_context() if not rclpy.ok() else rclpy.Context()
        rclpy.init(args=[sys.argv[0] if sys.argv else "density-planner"], context=self.context)
        self.node = None
        self.executor = None
        try:
            self.node = rclpy.create_node(f"_density_planner_{verb}_{os.getpid()}",
                                          context=self.context, start_parameter_services=False)
            self.executor = SingleThreadedExecutor(context=self.context)
            self.executor.add_node(self.node)
        except BaseException:
            self.close()
            raise

    def ok(self) -> bool:
        return self.context.ok()

    def spin_until(self, predicate: Callable[[], bool], timeout: float | None) -> bool:
        """Spin until ``predicate()`` (True), the timeout or a shutdown (False)."""
        from rclpy.executors import ExternalShutdownException
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.ok():
            if predicate():
                return True
            left = 0.05 if deadline is None else min(0.05, deadline - time.monotonic())
            if left <= 0:
                break
            try:
                self.executor.spin_once(timeout_sec=left)
            except ExternalShutdownException:
                break
        return predicate()

    def close(self) -> None:
        if self.executor is not None:
            self.executor.shutdown(timeout_sec=1.0)
        if self.node is not None:
            self.node.destroy_node()
        self.context.try_shutdown()

    def __enter__(self) -> "Session":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _positive(value: float | None, flag: str) -> float | None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise ToolError(f"{flag} must be a finite number > 0, got {value:g}")
    return value


# ======================================================================= topic echo
def _full_topic_name(node: Any, topic: str) -> str:
    from rclpy.exceptions import InvalidTopicNameException
    from rclpy.expand_topic_name import expand_topic_name
    from rclpy.validate_full_topic_name import validate_full_topic_name
    try:
        name = expand_topic_name(topic, node.get_name(), node.get_namespace())
        validate_full_topic_name(name)
    except (InvalidTopicNameException, ValueError) as exc:
        raise ToolError(f"invalid topic name {topic!r}: {exc}") from exc
    return name


def _message_class(type_name: str) -> Any:
    from density_planner_ros.nodes.mcap_recorder import message_class
    try:
        return message_class(type_name)
    except (ImportError, AttributeError, ValueError) as exc:
        raise ToolError(f"message type {type_name} is not installed (or not of the form "
                        f"pkg/msg/Type): {exc}") from exc


def choose_qos(node: Any, topic: str, args: argparse.Namespace) -> tuple[Any, list[str]]:
    """ros2cli's ``EchoVerb.choose_qos``: explicit ``--qos-*`` flags on the preset, else the
    preset adapted to the publishers on the graph. Returns the profile and notes."""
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
        if not _is_message(msg) or name not in msg.get_fields_and_field_types():
            raise ToolError(f"invalid field {'.'.join(path)!r}: no field {name!r}")
        msg = getattr(msg, name)
    return msg


def _format_message(value: Any, args: argparse.Namespace) -> str:
    truncate = None if args.full_length else args.truncate_length
    if args.json:
        data = (message_to_dict(value, truncate_length=truncate, no_arr=args.no_arr,
                                no_str=args.no_str, json_safe=True) if _is_message(value)
                else _convert(value, None, truncate, args.no_arr, args.no_str, True))
        return json.dumps(data, allow_nan=False)
    if _is_message(value):
        return message_to_yaml(value, truncate_length=truncate, no_arr=args.no_arr,
                               no_str=args.no_str, flow_style=args.flow_style) + "---"
    data = _convert(value, None, truncate, args.no_arr, args.no_str, False)
    if isinstance(data, list):
        return _yaml_dump(data, args.flow_style) + "---"
    return f"{data}\n---"


def topic_echo(args: argparse.Namespace) -> int:
    timeout = _positive(args.timeout, "--timeout")
    if args.truncate_length is not None and args.truncate_length < 0:
        raise ToolError(f"--truncate-length must be >= 0, got {args.truncate_length}")
    path = [p for p in (args.field or "").split(".") if p]
    if args.field is not None and not path:
        raise ToolError(f"invalid --field {args.field!r}")
    t_start = time.monotonic()
    deadline = None if timeout is None else t_start + timeout
    with Session("echo") as s:
        topic = _full_topic_name(s.node, args.topic_name)
        found: list[list[str]] = []

        def discovered() -> bool:
            found[:] = [t for n, t in s.node.get_topic_names_and_types() if n == topic]
            return bool(found)

        if args.message_type:
            cls = _message_class(args.message_type)
            s.spin_until(discovered, min(PUBLISHER_GRACE, timeout or PUBLISHER_GRACE))
        else:
            wait = timeout if timeout is not None else DEFAULT_DISCOVERY_TIMEOUT
            if not s.spin_until(discovered, wait):
                if not s.ok():
                    return 0
                raise ToolError(f"topic {topic} does not exist (not on the graph within "
                                f"{wait:g} s)")
            types = found[0]
            if len(types) > 1:
                raise ToolError(f"cannot echo topic {topic}: it has more than one type "
                                f"({', '.join(types)}); give the type")
            cls = _message_class(types[0])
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


# ======================================================================= bag info
def _is_service_event(name: str, type_name: str) -> bool:
    return name.endswith("/_service_event") and "/srv/" in type_name and \
        type_name.endswith("_Event")


def _bag_files(path: Path) -> tuple[list[Path], list[str], int, dict[str, Any]]:
    """The .mcap files of a bag (a file, or a rosbag2 directory), their names as
    ``ros2 bag info`` lists them, the bag size (rosbag2: the file, or every file of the
    directory) and the directory's ``metadata.yaml`` content ({} for a file)."""
    if path.is_file():
        return [path], [str(path)], path.stat().st_size, {}
    if not path.is_dir():
        raise ToolError(f"bag {path} does not exist")
    meta: dict[str, Any] = {}
    meta_file = path / "metadata.yaml"
    if meta_file.is_file():
        try:
            loaded = yaml.safe_load(meta_file.read_text(encoding="utf-8"))
        except (yaml.YAMLError, UnicodeDecodeError) as exc:
            raise ToolError(f"{meta_file} is not valid YAML ({type(exc).__name__})") from exc
        if not isinstance(loaded, dict):
            raise ToolError(f"{meta_file} is not a rosbag2 metadata file")
        meta = loaded.get("rosbag2_bagfile_information", loaded)
        if not isinstance(meta, dict):
            raise ToolError(f"{meta_file} is not a rosbag2 metadata file")
        storage = meta.get("storage_identifier", "mcap")
        if storage != "mcap":
            raise ToolError(f"{path}: storage {storage!r} is not supported (only mcap)")
    names = [str(n) for n in meta.get("relative_file_paths") or []]
    if names:
        missing = [n for n in names if not (path / n).is_file()]
        if missing:
            raise ToolError(f"{path}: metadata.yaml lists {', '.join(missing)}, which "
                            f"{'is' if len(missing) == 1 else 'are'} not there")
    else:
        names = sorted(f.name for f in path.glob("*.mcap"))
        if not names:
            raise ToolError(f"{path} is neither an MCAP file nor a bag directory (no "
                            "metadata.yaml with files, no .mcap file)")
    size = sum(f.stat().st_size for f in path.iterdir() if f.is_file())
    return [path / n for n in names], names, size, meta


def bag_info(path: str | Path) -> dict[str, Any]:
    """What ``ros2 bag info`` shows, from :class:`BagReader` (JSON-friendly)."""
    from density_planner_ros.bag.reader import BagError, BagReader
    p = Path(path)
    files, names, size, meta = _bag_files(p)
    readers = []
    for f in files:
        try:
            r = BagReader(f)
        except BagError as exc:
            raise ToolError(f"{exc} (not a bag)") from exc
        except OSError as exc:
            raise ToolError(f"{f}: {exc.strerror or exc}") from exc
        if not r.complete:
            problem = (r.scan_result.describe() if r.scan_result is not None else "") or \
                "no valid summary"
            raise ToolError(f"{f} is cut short or damaged ({problem}); density-planner "
                            f"bag-repair {f} FIXED.mcap recovers its {r.message_count} "
                            "readable messages")
        if r.profile != "ros2" and any(t.message_encoding != "cdr" for t in r.topics.values()):
            raise ToolError(f"{f} is an MCAP file but not a ROS 2 bag (profile "
                            f"{r.profile!r}, message encodings "
                            f"{sorted({t.message_encoding for t in r.topics.values()})})")
        readers.append(r)
    topics: dict[str, dict[str, Any]] = {}
    for r in readers:
        for t in r.topics.values():
            entry = topics.setdefault(t.topic, {
                "name": t.topic, "type": t.msgtype, "count": 0,
                "serialization_format": t.message_encoding,
                "offered_qos_profiles": t.qos})
            entry["count"] += t.message_count
    starts = [r.start_time for r in readers if r.start_time is not None]
    ends = [r.end_time for r in readers if r.end_time is not None]
    start = min(starts) if starts else 0
    end = max(ends) if ends else start
    distro = str(meta.get("ros_distro") or "")
    if not distro:
        for r in readers:
            try:
                distro = str((r.rosbag2_metadata() or {}).get("ros_distro") or "")
            except (yaml.YAMLError, AttributeError):
                distro = ""
            if distro:
                break
    services = [{"name": t["name"][:-len("/_service_event")],
                 "type": t["type"][:-len("_Event")], "event_count": t["count"],
                 "serialization_format": t["serialization_format"]}
                for t in topics.values() if _is_service_event(t["name"], t["type"])]
    plain = [t for t in topics.values() if not _is_service_event(t["name"], t["type"])]
    return {"path": str(p), "files": names, "bag_size": size, "storage_id": "mcap",
            "ros_distro": distro or "unknown", "duration_ns": int(end - start),
            "start_ns": int(start), "end_ns": int(end),
            "messages": sum(t["count"] for t in plain), "topics": plain, "services": services}


def _size_text(n: int) -> str:
    size, units, i = float(n), ("B", "KiB", "MiB", "GiB", "TiB"), 0
    while size >= 1024 and i < 4:
        size /= 1024
        i += 1
    return f"{size:.0f} {units[i]}" if i == 0 else f"{size:.1f} {units[i]}"


def _seconds_text(ns: int) -> str:
    sec, frac = divmod(int(ns), 1_000_000_000)
    return f"{sec}.{frac:09d}"


def _time_text(ns: int) -> str:
    sec, frac = divmod(int(ns), 1_000_000_000)
    t = time.localtime(sec)
    day = f"{t.tm_mday:2d}"       # strftime's %e (space padded), portable
    return (time.strftime(f"%b {day} %Y %H:%M:%S", t) + f".{frac:09d} "
            f"({_seconds_text(ns)})")


def bag_info_text(info: dict[str, Any]) -> str:
    """rosbag2's ``format_bag_meta_data`` layout (Jazzy), as ``ros2 bag info`` prints it."""
    pad = " " * 19
    lines = ["", "Files:             " + (info["files"][0] if info["files"] else "")]
    lines += [pad + f for f in info["files"][1:]]
    lines += [f"Bag size:          {_size_text(info['bag_size'])}",
              f"Storage id:        {info['storage_id']}",
              f"ROS Distro:        {info['ros_distro']}",
              f"Duration:          {_seconds_text(info['duration_ns'])}s",
              f"Start:             {_time_text(info['start_ns'])}",
              f"End:               {_time_text(info['end_ns'])}",
              f"Messages:          {info['messages']}"]
    rows = [f"Topic: {t['name']} | Type: {t['type']} | Count: {t['count']} | "
            f"Serialization Format: {t['serialization_format']}" for t in info["topics"]]
    lines.append("Topic information: " + (rows[0] if rows else ""))
    lines += [pad + r for r in rows[1:]]
    lines.append(f"Service:           {len(info['services'])}")
    srows = [f"Service: {s['name']} | Type: {s['type']} | Event Count: {s['event_count']} | "
             f"Serialization Format: {s['serialization_format']}" for s in info["services"]]
    lines.append("Service information: " + (srows[0] if srows else ""))
    lines += [" " * 21 + r for r in srows[1:]]
    return "\n".join(lines)


def cmd_bag_info(args: argparse.Namespace) -> int:
    info = bag_info(args.bag_path)
    if args.topic_name:
        print("\n".join(t["name"] for t in info["topics"]))
    elif args.json:
        print(json.dumps(info))
    else:
        print(bag_info_text(info))
    return 0


# ======================================================================= param
TYPE_NAMES = {1: "boolean", 2: "integer", 3: "double", 4: "string", 5: "byte array",
              6: "boolean array", 7: "integer array", 8: "double array", 9: "string array",
              0: "not set"}
#: ``ros2 param get``'s labels (ros2param 0.32)
_LABELS = {1: "Boolean value is:", 2: "Integer value is:", 3: "Double value is:",
           4: "String value is:", 5: "Byte values are:", 6: "Boolean values are:",
           7: "Integer values are:", 8: "Double values are:", 9: "String values are:"}


def _absolute_node_name(name: str) -> str:
    name = name.strip()
    if not name or name == "/":
        raise ToolError("a node name is required")
    return name if name.startswith("/") else "/" + name


def _node_names(node: Any) -> set[str]:
    return {(ns.rstrip("/") + "/" + n) for n, ns in node.get_node_names_and_namespaces()}


class ParamClient:
    """The parameter services of one remote node, through rclpy's AsyncParameterClient."""

    def __init__(self, session: Session, node_name: str, timeout: float):
        from rclpy.parameter_client import AsyncParameterClient
        self.s = session
        self.name = _absolute_node_name(node_name)
        self.timeout = timeout
        if not session.spin_until(lambda: self.name in _node_names(session.node), timeout):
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
    return _positive(args.timeout, "--timeout") or DEFAULT_DISCOVERY_TIMEOUT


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
                import re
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


# ======================================================================= entry point
def run(label: str, func: Callable[[argparse.Namespace], int], args: argparse.Namespace
        ) -> int:
    """Run one stand-in; every failure is one line ``density-planner LABEL: error: ...``."""
    try:
        return int(func(args) or 0)
    except ToolError as exc:
        _stderr_line(f"density-planner {label}: error: {exc}")
        return exc.code
    except KeyboardInterrupt:
        return 0
    except BrokenPipeError:            # e.g. ``topic echo /odom | head``
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return 0
    except Exception as exc:           # rclpy/DDS failures: one line, not a traceback
        from rclpy.executors import ExternalShutdownException
        if isinstance(exc, ExternalShutdownException):
            return 0
        _stderr_line(f"density-planner {label}: error: {type(exc).__name__}: {exc}")
        return 1


def _stderr_line(text: str) -> None:
    try:
        print(" ".join(text.split()), file=sys.stderr, flush=True)
    except (BrokenPipeError, OSError):
        pass


def cmd_topic_echo(args: argparse.Namespace) -> int:
    return run("topic echo", topic_echo, args)


def cmd_bag_info_main(args: argparse.Namespace) -> int:
    return run("bag info", cmd_bag_info, args)


def cmd_param_main(args: argparse.Namespace) -> int:
    return run(f"param {args.param_verb}", cmd_param, args)
