"""``ros2msg`` schema text of a message type with every nested dependency (no ROS runtime).

rosbag2's MCAP storage plugin stores, per message type, the type's ``.msg`` text followed,
for each dependency (depth first, each once, in sorted order per level), by a line of 80
``=``, a line ``MSG: pkg/Type`` and that type's text. The same text is built here from the
installed ``.msg`` files, found as ``<prefix>/share/<pkg>/msg/<Type>.msg`` under

1. the prefixes of ``AMENT_PREFIX_PATH`` (a sourced ROS install or colcon workspace),
2. the prefix of this Python environment (``sys.prefix``, where the ROS wheels install),
3. the prefix a package's Python module was installed into
   (``<prefix>/lib/pythonX.Y/site-packages``),
4. this repository's ``msg_defs/`` for ``density_planner_msgs`` (a source checkout).

The result is byte-for-byte what rosbag2 (``MessageDefinitionCache::get_full_text``) writes
for the same files, so ``mcap_ros2``, ``rosbags`` and Foxglove decode it.
"""
from __future__ import annotations

import importlib.util
import os
import re
import sys
from functools import lru_cache
from pathlib import Path
from typing import Iterable, Sequence

SEPARATOR = "=" * 80
#: Field types that are not messages (rosbag2's list plus ``wstring``).
PRIMITIVE_TYPES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring"})
#: ``foo_msgs/Bar`` or ``foo_msgs/msg/Bar`` (rosbag2's PACKAGE_TYPENAME_REGEX).
_TYPENAME = re.compile(r"^([a-zA-Z][a-zA-Z0-9_]*)/(?:(msg|srv)/)?([a-zA-Z][a-zA-Z0-9_]*)$")
#: The type of a field at the start of a line: ``foo_msgs/Bar[] bar`` -> ``foo_msgs/Bar``.
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_SOURCE_MSG_DEFS = {"density_planner_msgs": Path(__file__).resolve().parents[2] / "msg_defs"}


class SchemaNotFound(LookupError):
    """No ``.msg`` file for a type (or one of its dependencies) in any search path."""


def split_type(name: str) -> tuple[str, str, str]:
    """``pkg/Type`` or ``pkg/msg/Type`` -> (pkg, "msg", Type)."""
    m = _TYPENAME.match(name.strip())
    if not m:
        raise SchemaNotFound(f"message type name {name!r} is not of the form pkg/msg/Type")
    return m.group(1), m.group(2) or "msg", m.group(3)


def normalize_type(name: str) -> str:
    """The ROS 2 spelling ``pkg/msg/Type`` (what rosbag2 writes as schema name)."""
    pkg, ns, typ = split_type(name)
    return f"{pkg}/{ns}/{typ}"


def short_type(name: str) -> str:
    """``pkg/Type`` (the spelling used on ``MSG:`` lines)."""
    pkg, _, typ = split_type(name)
    return f"{pkg}/{typ}"


def _module_prefix(package: str) -> Path | None:
    try:
        spec = importlib.util.find_spec(package)
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.origin or spec.origin in ("built-in", "frozen"):
        locations = list(spec.submodule_search_locations or []) if spec else []
        if not locations:
            return None
        origin = Path(locations[0]) / "__init__.py"
    else:
        origin = Path(spec.origin)
    # <prefix>/lib/pythonX.Y/site-packages/<package>/__init__.py
    parts = origin.resolve().parents
    return parts[4] if len(parts) > 4 else None


def search_prefixes(extra: Iterable[str | Path] = ()) -> list[Path]:
    """Install prefixes searched for ``share/<pkg>/msg/*.msg``, most specific first."""
    prefixes = [Path(p) for p in extra]
    prefixes += [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(Path(sys.prefix))
    return list(dict.fromkeys(prefixes))


@lru_cache(maxsize=None)
def _find_file(package: str, namespace: str, typ: str, extra: tuple[str, ...]) -> Path:
    candidates = [p / "share" / package / namespace / f"{typ}.msg" for p in search_prefixes(extra)]
    prefix = _module_prefix(package)
    if prefix is not None:
        candidates.append(prefix / "share" / package / namespace / f"{typ}.msg")
    if package in _SOURCE_MSG_DEFS:
        candidates.append(_SOURCE_MSG_DEFS[package] / namespace / f"{typ}.msg")
    for c in candidates:
        if c.is_file():
            return c
    raise SchemaNotFound(f"no {namespace}/{typ}.msg of package {package} (looked in "
                         + ", ".join(str(c) for c in dict.fromkeys(candidates)) + ")")


def msg_file(name: str, extra_prefixes: Sequence[str | Path] = ()) -> Path:
    """Path of the installed ``.msg`` file of ``pkg/msg/Type``."""
    pkg, ns, typ = split_type(name)
    return _find_file(pkg, ns, typ, tuple(str(p) for p in extra_prefixes))


def dependencies(text: str, package: str) -> list[str]:
    """Message types a ``.msg`` text refers to, as ``pkg/Type``, sorted (rosbag2's order)."""
    deps: set[str] = set()
    for m in _FIELD_TYPE.finditer(text):
        typ = m.group(1)
        if typ in PRIMITIVE_TYPES:
            continue
        deps.add(typ if "/" in typ else f"{package}/{typ}")
    return sorted(deps)


def message_definition(name: str, extra_prefixes: Sequence[str | Path] = ()) -> str:
    """Full ``ros2msg`` schema text of ``name`` (``pkg/msg/Type``) with all dependencies."""
    seen: set[str] = set()
    extra = tuple(str(p) for p in extra_prefixes)

    def text_of(type_name: str, depth: int) -> str:
        if depth <= 0:
            raise SchemaNotFound(f"dependency chain of {name} is deeper than 50 levels")
        pkg, ns, typ = split_type(type_name)
        text = _find_file(pkg, ns, typ, extra).read_text(encoding="utf-8")
        out = text
        for dep in dependencies(text, pkg):
            key = short_type(dep)
            if key in seen:
                continue
            seen.add(key)
            out += "\n" + SEPARATOR + "\nMSG: " + dep + "\n" + text_of(dep, depth - 1)
        return out

    return text_of(name, 50)


def split_definition(text: str, name: str) -> dict[str, str]:
    """Inverse of :func:`message_definition`: ``{pkg/msg/Type: its own text}``."""
    out: dict[str, str] = {}
    current = normalize_type(name)
    lines: list[str] = []
    it = iter(text.split("\n"))
    for line in it:
        if line == SEPARATOR:
            out[current] = "\n".join(lines)
            header = next(it, "")
            if not header.startswith("MSG: "):
                raise ValueError(f"expected 'MSG: pkg/Type' after the separator, got {header!r}")
            current = normalize_type(header[5:].strip())
            lines = []
        else:
            lines.append(line)
    out[current] = "\n".join(lines)
    return out
