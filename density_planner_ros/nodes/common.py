"""Shared node plumbing: QoS profiles, typed parameter declaration, a clean main()."""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any, Callable, Sequence

import rclpy
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType)
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)

from density_planner_ros.core.config import SYSTEMS, ConfigError

#: /scenario, /reference_trajectory, /safe_trajectory, /safe_risk_report: a late joiner
#: gets the last message (reliable, transient local, keep last 1).
LATCHED = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: /risk_report, /risk_markers: only the newest report matters.
REPORT = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                    reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)
#: /sim_events, /replanner/status: every event counts and late joiners see the recent ones.
EVENTS = QoSProfile(depth=20, history=HistoryPolicy.KEEP_LAST,
                    reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: /state_estimate, /odom: a stream, newest wins (reliable so a held estimate is not lost).
STREAM = QoSProfile(depth=5, history=HistoryPolicy.KEEP_LAST,
                    reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)

_BIG = 1e12


def declare(node: Node, name: str, default: Any, description: str, *,
            low: float | None = None, high: float | None = None,
            choices: Sequence[str] | None = None, read_only: bool = False) -> Any:
    """Declare a typed parameter with a descriptor (range for numbers, choices for strings)."""
    desc = ParameterDescriptor(name=name, description=description, read_only=read_only)
    if isinstance(default, bool):
        desc.type = ParameterType.PARAMETER_BOOL
    elif isinstance(default, int):
        desc.type = ParameterType.PARAMETER_INTEGER
        desc.integer_range = [IntegerRange(from_value=int(low if low is not None else -2**62),
                                           to_value=int(high if high is not None else 2**62),
                                           step=0)]
    elif isinstance(default, float):
        desc.type = ParameterType.PARAMETER_DOUBLE
        desc.floating_point_range = [FloatingPointRange(
            from_value=float(low if low is not None else -_BIG),
            to_value=float(high if high is not None else _BIG), step=0.0)]
    elif isinstance(default, str):
        desc.type = ParameterType.PARAMETER_STRING
        if choices:
            desc.additional_constraints = "one of: " + ", ".join(choices)
    else:
        raise TypeError(f"unsupported parameter type for {name}: {type(default).__name__}")
    value = node.declare_parameter(name, default, desc).value
    if choices and value not in choices:
        raise ConfigError(f"parameter {name} must be one of {list(choices)}, got {value!r}")
    return value


def follow_parameters(node: Node, aliases: dict[str, str] | None = None) -> None:
    """Apply accepted parameter changes at run time: a set parameter updates the node's
    attribute of the same name (or ``aliases[name]``). Ranges and read-only flags are
    enforced by the descriptors before this runs, so only valid values arrive here."""
    aliases = aliases or {}

    def apply(params) -> None:
        for p in params:
            attr = aliases.get(p.name, p.name)
            if hasattr(node, attr):
                setattr(node, attr, p.value)
                node.get_logger().info(f"parameter {p.name} = {p.value!r}")
    node.add_post_set_parameters_callback(apply)


def declare_system(node: Node) -> str:
    return declare(node, "system", "car", "Robot model: selects config/<system>.yaml, the "
                   "checkpoint and the state/control layout", choices=SYSTEMS, read_only=True)


def event_json(kind: str, **fields: Any) -> str:
    """One /sim_events or status payload (std_msgs/String holding one JSON object)."""
    def clean(v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if hasattr(v, "tolist"):
            return v.tolist()
        return v
    return json.dumps({"event": kind, **{k: clean(v) for k, v in fields.items()}})


def run_node(factory: Callable[[], Node], args: Sequence[str] | None = None) -> int:
    """rclpy.init, build the node, spin it on this thread until SIGINT/SIGTERM, clean up.

    The node may define ``close()`` (stop and join its worker threads); it runs after
    spinning ends and before ``rclpy.shutdown()``. Configuration errors exit with 2.
    """
    rclpy.init(args=list(args) if args is not None else sys.argv)
    node = None
    code = 0
    try:
        node = factory()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        try:
            executor.spin()
        finally:
            executor.shutdown(timeout_sec=1.0)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ConfigError as exc:
        name = node.get_name() if node is not None else Path(sys.argv[0]).stem or "node"
        print(f"[{name}] configuration error: {exc}", file=sys.stderr)
        code = 2
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if close is not None:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
    return code
