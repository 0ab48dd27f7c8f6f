#!/usr/bin/env python3
"""Write config/nodes/<node>.yaml from the nodes' parameters dataclasses, so they cannot drift.

    .venv/bin/python tools/node_params.py            # rewrite config/nodes/*.yaml
    .venv/bin/python tools/node_params.py --check    # exit 1 and say which files differ

Every node module ``density_planner_ros/nodes/<node>.py`` names its parameters dataclass
``PARAMETERS`` (core/model/settings.py: each field's default, range and description); the
node declares exactly its fields (nodes/common.py ``declare_settings``). Each file holds
every parameter with its default, under ``/**/<node>: ros__parameters:`` (any namespace),
each after a comment with its description, range or choices and whether it is
read-only. A tuple setting whose default is empty is written as a comment: ROS parameter
files cannot hold an empty array. mcap_recorder has no file: its command line sets its
parameters' defaults (the output file is named after the time it starts).

Nothing here starts ROS (the node modules are imported, no node is built);
test/test_node_parameters.py runs ``--check``.
"""
from __future__ import annotations

import argparse
import importlib
import sys
import textwrap
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "nodes"
NODES_DIR = ROOT / "density_planner_ros" / "nodes"
#: nodes whose parameter defaults come from their command line: no file
COMMAND_LINE_NODES = ("mcap_recorder",)
WIDTH = 92


def node_modules() -> dict[str, Any]:
    """Node name -> module, for every node module that defines ``PARAMETERS``."""
    found = {}
    for path in sorted(NODES_DIR.glob("*.py")):
        module = importlib.import_module(f"density_planner_ros.nodes.{path.stem}")
        if hasattr(module, "PARAMETERS"):
            found[path.stem] = module
    return found


def _value(value: Any) -> str:
    """A parameter value in YAML flow style (tuples as sequences)."""
    if isinstance(value, tuple):
        value = list(value)
    text = yaml.safe_dump(value, default_flow_style=True, width=10**6).strip()
    return text[:-len("\n...")].strip() if text.endswith("\n...") else text


def _comment(f: Any) -> list[str]:
    """The comment lines above one parameter."""
    notes = []
    if f.choices:
        notes.append("one of: " + ", ".join(c if c else '""' for c in f.choices))
    elif f.low is not None and f.high is not None:
        notes.append(f"{f.low:g} .. {f.high:g}")
    if f.read_only:
        notes.append("read-only")
    text = f.description + (f" ({'; '.join(notes)})" if notes else "")
    return textwrap.wrap(text, WIDTH, initial_indent="    # ", subsequent_indent="    #   ")


def render(name: str, module: Any) -> str:
    """The text of config/nodes/<name>.yaml."""
    from density_planner_ros.core.model.settings import settings_fields
    cls = module.PARAMETERS
    title = (module.__doc__ or name).strip().splitlines()[0]
    lines = [*textwrap.wrap(f"density_planner_ros {title}", WIDTH + 4, initial_indent="# ",
                            subsequent_indent="# "),
             f"# Generated from {cls.__name__} (density_planner_ros/nodes/{name}.py) by",
             "# tools/node_params.py: change the dataclass, then run the tool; "
             "test/test_node_parameters.py",
             "# fails when this file and the dataclass differ.",
             f"/**/{name}:", "  ros__parameters:"]
    for f in settings_fields(cls()):
        lines += _comment(f)
        if f.kind is tuple and not f.default:
            lines.append(f"    # {f.name}: []    (unset)")
        else:
            lines.append(f"    {f.name}: {_value(f.default)}")
    return "\n".join(lines) + "\n"


def expected() -> dict[Path, str]:
    """Every file config/nodes should hold, with its text."""
    return {CONFIG / f"{name}.yaml": render(name, module)
            for name, module in node_modules().items() if name not in COMMAND_LINE_NODES}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--check", action="store_true",
                   help="do not write: exit 1 when a file differs from its dataclass")
    a = p.parse_args(argv)
    want = expected()
    stale = sorted(path.name for path, text in want.items()
                   if not path.exists() or path.read_text() != text)
    extra = sorted(path.name for path in CONFIG.glob("*.yaml") if path not in want)
    if a.check:
        if stale or extra:
            print(f"{CONFIG}: out of date: {stale}; not generated from any node: {extra} "
                  f"(run tools/node_params.py)", file=sys.stderr)
            return 1
        return 0
    for path, text in want.items():
        if not path.exists() or path.read_text() != text:
            path.write_text(text)
            print(f"wrote {path}")
    if extra:
        print(f"{CONFIG}: not generated from any node (left alone): {extra}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
