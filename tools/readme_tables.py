#!/usr/bin/env python3
"""Write the documentation's generated sections from the code, so they cannot drift.

    .venv/bin/python tools/readme_tables.py            # rewrite the pages in place
    .venv/bin/python tools/readme_tables.py --check    # exit 1 and say what differs

Each section sits between ``<!-- BEGIN readme_tables: NAME -->`` and
``<!-- END readme_tables: NAME -->`` in the page ``PAGES`` names for it (docs/nodes.md:
graph, interfaces, parameters; docs/workspace.md: launch_arguments; docs/nav2_monitor.md:
monitor_launch_arguments):

* ``graph``: the node graph (a mermaid flowchart) from graph/interfaces.py: an edge per
  topic from each publisher to each subscriber, per service from each client to its server;
* ``interfaces``: the topic and service table from graph/interfaces.py (name, type, QoS,
  who publishes / subscribes, description);
* ``parameters``: one table per node of the bringup (bringup.NODES and the lifecycle
  manager), the path monitor and the office demo's grid navigator from the parameters the node really declares: each node class is constructed
  (rclpy, no parameter file, nothing spun) and asked for its parameters and descriptors
  (type, default, range or choices, read-only, description);
* ``launch_arguments``, ``monitor_launch_arguments``: the ``ARGUMENTS`` of
  launch/closed_loop.launch.py and launch/path_monitor.launch.py (read with ast: launch is
  not installable here).

test/test_readme_tables.py runs ``--check``. Run it with its own ``ROS_DOMAIN_ID``: the
nodes are created (the simulator publishes its world once) but not spun.
"""
from __future__ import annotations

import argparse
import ast
import importlib
import inspect
import re
import sys
from pathlib import Path
from typing import Any, Callable

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / "launch" / "closed_loop.launch.py"
MONITOR_LAUNCH = ROOT / "launch" / "path_monitor.launch.py"
#: parameters rclpy declares on every node itself
RCLPY_PARAMETERS = ("use_sim_time", "start_type_description_service")
#: declare()'s stand-ins for "no bound" (nodes/common.py)
UNBOUNDED = 1e11
_MARK = re.compile(r"(<!-- BEGIN readme_tables: (?P<name>[a-z_]+) -->\n)(?P<body>.*?)"
                   r"(<!-- END readme_tables: (?P=name) -->)", re.S)


# ----------------------------------------------------------------- graph and interfaces
def _participants() -> tuple[str, ...]:
    """The bringup's nodes, its lifecycle manager, the path monitor (run beside Nav2) and
    the office demo's navigator."""
    from density_planner_ros.graph.processes import LIFECYCLE_MANAGER, NODES
    return tuple(NODES) + (LIFECYCLE_MANAGER, "path_monitor", "grid_navigator")


def graph() -> str:
    """A mermaid flowchart of the bringup's nodes and their topics and services."""
    from density_planner_ros.graph.interfaces import INTERFACES
    nodes = _participants()
    lines = ["```mermaid", "flowchart LR"]
    for n in nodes:
        lines.append(f"  {n}([{n}])")
    for i in INTERFACES:
        for src in i.publishers:
            for dst in i.subscribers:
                if src not in nodes or dst not in nodes:
                    continue
                if i.kind == "topic":
                    lines.append(f"  {src} -- \"{i.name}\" --> {dst}")
                else:       # the client calls the server
                    lines.append(f"  {dst} -. \"srv {i.name}\" .-> {src}")
    lines.append("```")
    return "\n".join(lines)


def interfaces_table() -> str:
    """The topic and service table of graph/interfaces.py."""
    from density_planner_ros.graph.interfaces import INTERFACES, QOS_TEXT
    rows = ["| name | type | from | to | QoS | what |", "|---|---|---|---|---|---|"]
    for i in INTERFACES:
        name = ("srv " if i.kind == "service" else "") + f"`{i.name}`"
        rows.append(f"| {name} | {i.type} | {', '.join(i.publishers)} | "
                    f"{', '.join(i.subscribers)} | {QOS_TEXT[i.qos]} | "
                    f"{_cell(i.description)} |")
    return "\n".join(rows)


# ----------------------------------------------------------------- parameters
def _node_class(module_name: str) -> type:
    """The rclpy node class defined in ``density_planner_ros.nodes.<module_name>``."""
    from rclpy.node import Node
    module = importlib.import_module(f"density_planner_ros.nodes.{module_name}")
    found = [c for _, c in inspect.getmembers(module, inspect.isclass)
             if issubclass(c, Node) and c.__module__ == module.__name__]
    if len(found) != 1:
        raise SystemExit(f"nodes/{module_name}.py defines {len(found)} node classes")
    return found[0]


def _range(d: Any) -> str:
    if d.additional_constraints:
        return d.additional_constraints
    r = (d.floating_point_range or d.integer_range or [None])[0]
    if r is None:
        return ""
    fmt = "d" if d.integer_range else "g"
    lo = format(r.from_value, fmt) if abs(r.from_value) < UNBOUNDED else None
    hi = format(r.to_value, fmt) if abs(r.to_value) < UNBOUNDED else None
    if lo is not None and hi is not None:
        return f"{lo} .. {hi}"
    return f">= {lo}" if lo is not None else f"<= {hi}" if hi is not None else ""


def _cell(text: str) -> str:
    """Text for a markdown table cell (one line, ``|`` escaped)."""
    return " ".join(str(text).split()).replace("|", "\\|")


_TYPES = {1: "bool", 2: "integer", 3: "double", 4: "string", 5: "byte[]", 6: "bool[]",
          7: "integer[]", 8: "double[]", 9: "string[]"}


def _default(value: Any) -> str:
    if value is None:           # a statically typed parameter declared without a value
        return "unset"
    if isinstance(value, (list, tuple)) or type(value).__name__ == "array":
        value = list(value)
    return f"`{value!r}`"


def parameter_rows(node: Any) -> list[dict[str, str]]:
    """Every parameter ``node`` declared (not rclpy's own), with its descriptor."""
    names = [n for n in node._parameters if n not in RCLPY_PARAMETERS]
    rows = []
    for name, d in zip(names, node.describe_parameters(names)):
        text = d.description + (" (read-only)" if d.read_only else "")
        rows.append({"name": name, "type": _TYPES.get(d.type, str(d.type)),
                     "default": _cell(_default(node._parameters[name].value)),
                     "range": _cell(_range(d)), "description": _cell(text)})
    return rows


def parameter_tables() -> str:
    """One table per node of the bringup, from the nodes themselves."""
    import rclpy
    rclpy.init(args=["readme_tables"])
    out = ["Every parameter is declared with a default and a descriptor (ranges are enforced",
           "at set time; read-only ones can only be given at start-up); every node also has",
           "rclpy's `use_sim_time`. Each node's parameters come from one settings dataclass",
           "(`PARAMETERS` in its module, nesting its executive's settings and the groups",
           "nodes share); the per-node YAML files in `config/nodes/` are generated from them",
           "(`tools/node_params.py`) and use the `/**/<node>: ros__parameters:` layout (any",
           "namespace)."]
    try:
        for name in _participants():
            node = _node_class(name)()
            try:
                rows = parameter_rows(node)
            finally:
                close: Callable[[], None] | None = getattr(node, "close", None)
                if close is not None:
                    close()
                node.destroy_node()
            out += ["", f"### `{name}`", "",
                    "| parameter | type | default | range / choices | description |",
                    "|---|---|---|---|---|"]
            out += [f"| `{r['name']}` | {r['type']} | {r['default']} | {r['range']} | "
                    f"{r['description']} |" for r in rows]
    finally:
        rclpy.try_shutdown()
    return "\n".join(out)


# ----------------------------------------------------------------- launch arguments
def launch_arguments(file: Path = LAUNCH) -> str:
    """A launch file's ARGUMENTS, read from its source."""
    tree = ast.parse(file.read_text())
    args = next(ast.literal_eval(n.value) for n in tree.body if isinstance(n, ast.Assign)
                and any(getattr(t, "id", "") == "ARGUMENTS" for t in n.targets))
    rows = ["| argument | default | meaning |", "| --- | --- | --- |"]
    rows += [f"| `{name}` | {f'`{default}`' if default else 'empty'} | {_cell(text)} |"
             for name, default, text in args]
    return "\n".join(rows)


#: the page (relative to the repository) that holds each generated section
PAGES: dict[str, dict[str, Callable[[], str]]] = {
    "docs/nodes.md": {"graph": graph, "interfaces": interfaces_table,
                      "parameters": parameter_tables},
    "docs/workspace.md": {"launch_arguments": launch_arguments},
    "docs/nav2_monitor.md": {"monitor_launch_arguments": lambda: launch_arguments(MONITOR_LAUNCH)},
}


def render(text: str, sections: dict[str, Callable[[], str]], page: str = "the page") -> str:
    """``text`` (a page) with every marked section of ``sections`` regenerated; each
    must be marked exactly once, and no other section."""
    found = [m.group("name") for m in _MARK.finditer(text)]
    if sorted(found) != sorted(sections):
        raise SystemExit(f"{page} marks the sections {sorted(found)}, expected "
                         f"{sorted(sections)} once each")
    done = {name: sections[name]() for name in found}
    return _MARK.sub(lambda m: m.group(1) + done[m.group("name")] + "\n" + m.group(4), text)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--check", action="store_true",
                   help="do not write: exit 1 when a page differs from the code")
    a = p.parse_args(argv)
    status = 0
    for page, sections in PAGES.items():
        path = ROOT / page
        old = path.read_text()
        new = render(old, sections, page)
        if new == old:
            continue
        if a.check:
            stale = [m.group("name") for m, n in zip(_MARK.finditer(old), _MARK.finditer(new))
                     if m.group("body") != n.group("body")]
            print(f"{page} is out of date in {stale}: run tools/readme_tables.py",
                  file=sys.stderr)
            status = 1
        else:
            path.write_text(new)
            print(f"{page} updated")
    return status


if __name__ == "__main__":
    raise SystemExit(main())
