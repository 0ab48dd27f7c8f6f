"""ROS messages as plain data, as ``ros2 topic echo`` prints them (rosidl_runtime_py's
layout: fields in ``.msg`` order, arrays and strings longer than ``--truncate-length`` cut
with ``...``), and message classes by type name."""
from __future__ import annotations

import array
import math
import sys
from typing import Any

import yaml

from density_planner_ros.cli.ros2.session import ToolError

#: Longest array or string printed whole by ``topic echo`` (rosidl_runtime_py's default).
DEFAULT_TRUNCATE_LENGTH = 128


def is_message(value: Any) -> bool:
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


def convert(value: Any, field_type: str | None, truncate: int | None, no_arr: bool,
             no_str: bool, json_safe: bool) -> Any:
    if is_message(value):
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
    # local: numpy (0.1-0.2 s: the CLI answers argument errors before it; rclpy has loaded
    # it by the time a message is converted)
    import numpy as np
    if isinstance(value, (list, tuple, array.array, np.ndarray)):
        if no_arr and field_type is not None:
            return _array_info(value, field_type)
        items = list(value)
        cut = truncate is not None and len(items) > truncate
        if cut:
            items = items[:truncate]
        out = [convert(v, None, truncate, no_arr, no_str, json_safe) for v in items]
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
        out[name] = convert(getattr(msg, name, None), field_type, truncate_length, no_arr,
                             no_str, json_safe)
    return out


def yaml_dump(data: Any, flow_style: bool = False) -> str:
    return yaml.safe_dump(data, allow_unicode=True, width=sys.maxsize, sort_keys=False,
                          default_flow_style=flow_style)


def message_to_yaml(msg: Any, *, truncate_length: int | None = None, no_arr: bool = False,
                    no_str: bool = False, flow_style: bool = False) -> str:
    """YAML text of a message as ``ros2 topic echo`` prints it (without the ``---``)."""
    return yaml_dump(message_to_dict(msg, truncate_length=truncate_length, no_arr=no_arr,
                                      no_str=no_str), flow_style)


def message_class(type_name: str) -> Any:
    """The class of a message type (``pkg/msg/Type``), or a :class:`ToolError`."""
    # rclpy (the message packages): only a command that talks to the graph needs it
    from density_planner_ros.nodes.mcap_recorder import message_class as lookup
    try:
        return lookup(type_name)
    except (ImportError, AttributeError, ValueError) as exc:
        raise ToolError(f"message type {type_name} is not installed (or not of the form "
                        f"pkg/msg/Type): {exc}") from exc

