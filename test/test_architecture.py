"""The package's layout, read from its source with ``ast`` (nothing is imported or run):
imports point down the floors of docs/architecture.md and never in a circle, no module or
function outgrows what a reader takes in at once, and every repository path a docstring or
comment names exists.

The rules, and how to pass them:

* **Floors** (:data:`FLOORS`): a module may import (at its top or inside a function) only
  from its own floor or one below. A new subpackage needs a row in :data:`FLOORS`.
* **No circle** between the package's modules through their module-level imports (the ones
  that run when the module is imported; ``if TYPE_CHECKING:`` blocks never run and are not
  counted). ``from a.b import c`` ties to the module ``a.b.c`` if there is one, else to
  ``a.b`` (the package's ``__init__``; the parent packages Python initialises on the way
  are not counted).
* **Local imports say why**: an import inside a function (kept there because a heavy
  optional dependency -- torch, rclpy, matplotlib, casadi, ... -- must not load with the
  module) carries a comment on its line or on the comment line(s) directly above it; a run
  of imports (blank lines allowed) shares the comment above its first one.
* **Size**: at most :data:`MAX_MODULE_LINES` lines per module and :data:`MAX_FUNCTION_LINES`
  per function (or method, or nested function, ``def`` to its last line), unless the
  function's docstring holds a sentence that starts with :data:`LONG_MARKER` and says why
  it is one piece.
* **Paths**: a ``dir/.../name.ext`` in a docstring or comment of density_planner_ros/,
  test/, tools/ or benchmarks/ whose first directory is one of the repository's or the
  package's (``docs/``, ``config/``, ``core/``, ``nodes/``, ...) must exist, from the
  repository root, the package, or the naming file's own directory.
"""
from __future__ import annotations

import ast
import io
import re
import tokenize
from pathlib import Path
from typing import Iterator

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG_NAME = "density_planner_ros"
PKG = ROOT / PKG_NAME

#: Floor of each top-level part of the package, from the ground up (docs/architecture.md).
FLOORS = {
    "resources": 1, "bytecode": 1,            # shipped files; the entry points' bytecode cache
    "bag": 1, "graph": 1,                     # ROS-free I/O and the graph's contract
    "core": 2,                                # ROS-free numerics and executives
    "analysis": 3,                            # applications on the core
    "nodes": 4,                               # thin rclpy adapters
    "demo": 5,                                # the closed-loop demo
    "cli": 6,                                 # the command line
}
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 80
#: A function over MAX_FUNCTION_LINES passes when its docstring has a sentence starting so.
LONG_MARKER = "Long because"
#: Directories whose docstrings and comments must name existing paths.
PATH_DIRS = (PKG_NAME, "test", "tools", "benchmarks")
_EXT = r"(?:py|md|yaml|yml|json|mcap|msg|srv|pt|png|txt|sh|xml|cfg|toml|ini|npz|csv|lock|in)"
#: ``a/b/c.ext``: not inside a longer token, an absolute path, a URL or a placeholder.
_PATH = re.compile(r"(?<![\w./:<{*~$-])((?:[\w.-]+/)+[\w.-]+\." + _EXT + r")(?![\w/])")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


MODULES: dict[str, Path] = {_module_name(p): p for p in sorted(PKG.rglob("*.py"))}
TREES: dict[str, ast.Module] = {m: ast.parse(p.read_text(encoding="utf-8"), str(p))
                                for m, p in MODULES.items()}


def _floor(module: str) -> int | None:
    parts = module.split(".")
    return FLOORS.get(parts[1]) if len(parts) > 1 else None


def _is_type_checking(node: ast.AST) -> bool:
    test = getattr(node, "test", None)
    return isinstance(node, ast.If) and (
        (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING")
        or (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"))


def _walk(node: ast.AST, module_level: bool) -> Iterator[ast.AST]:
    """Every node under ``node``; with ``module_level`` not into function bodies (they run
    later) nor ``if TYPE_CHECKING:`` blocks (they never run)."""
    for child in ast.iter_child_nodes(node):
        if module_level and (isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef,
                                                ast.Lambda)) or _is_type_checking(child)):
            continue
        yield child
        yield from _walk(child, module_level)


def _targets(module: str, node: ast.Import | ast.ImportFrom) -> Iterator[str]:
    """The package's modules an import statement ties ``module`` to."""
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        base = node.module or ""
        if node.level:
            package = module if MODULES[module].name == "__init__.py" else \
                module.rpartition(".")[0]
            for _ in range(node.level - 1):
                package = package.rpartition(".")[0]
            base = f"{package}.{base}" if base else package
        names = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base
                 for a in node.names]
    for name in names:
        while name and name not in MODULES:        # ``import a.b.c`` of a package's name
            name = name.rpartition(".")[0]
        if name.startswith(PKG_NAME + ".") or name == PKG_NAME:
            yield name


def _imports(module: str, module_level: bool) -> Iterator[tuple[int, str]]:
    for node in _walk(TREES[module], module_level):
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            for target in _targets(module, node):
                if target != module:
                    yield node.lineno, target


def test_the_floors_cover_every_part_of_the_package():
    parts = {m.split(".")[1] for m in MODULES if m.count(".") >= 1}
    assert parts <= set(FLOORS), f"parts without a floor: {sorted(parts - set(FLOORS))}"


def test_no_import_runs_up_a_floor():
    upward = []
    for module in MODULES:
        own = _floor(module)
        for line, target in _imports(module, module_level=False):
            floor = _floor(target)
            if own is not None and floor is not None and floor > own:
                upward.append(f"{MODULES[module].relative_to(ROOT)}:{line} imports {target} "
                              f"(floor {own} -> {floor})")
    assert not upward, "imports that run up a floor:\n" + "\n".join(upward)


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_import_cycle_between_modules():
    graph = {m: {t for _, t in _imports(m, module_level=True)} for m in MODULES}
    assert not _cycles(graph), f"import cycles: {_cycles(graph)}"


def test_cycle_finder_finds_a_cycle():
    """The check above can fail: a two-module loop and a three-module loop are found, a
    chain is not."""
    assert _cycles({"a": {"b"}, "b": {"a"}, "c": {"d"}}) == [["a", "b"]]
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": {"c"}}) == []


def _uncommented_local_imports(source: str) -> list[int]:
    """Lines of the imports inside functions of ``source`` with no comment on their own lines
    nor on a comment line directly above their run of imports."""
    lines = source.splitlines()
    commented = {tok.start[0] for tok in tokenize.generate_tokens(io.StringIO(source).readline)
                 if tok.type == tokenize.COMMENT}
    local = {node for fn in ast.walk(ast.parse(source))
             if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef))
             for node in ast.walk(fn) if isinstance(node, (ast.Import, ast.ImportFrom))}
    occupied = {n for node in local for n in range(node.lineno, node.end_lineno + 1)}
    missing = []
    for node in sorted(local, key=lambda node: node.lineno):
        if commented & set(range(node.lineno, node.end_lineno + 1)):
            continue
        above = node.lineno - 1
        while above >= 1 and (above in occupied or not lines[above - 1].strip()):
            above -= 1
        if not (above >= 1 and lines[above - 1].lstrip().startswith("#")):
            missing.append(node.lineno)
    return missing


@pytest.mark.parametrize("module", sorted(MODULES))
def test_every_import_inside_a_function_says_why(module):
    source = MODULES[module].read_text(encoding="utf-8")
    missing = _uncommented_local_imports(source)
    assert not missing, (f"{MODULES[module].relative_to(ROOT)}: imports inside a function "
                         f"without a comment naming the heavy dependency, lines {missing}; "
                         f"move them to the module top or say why they are local")


def test_the_local_import_check_can_fail():
    """A bare local import is found; one with a comment on its line, or in a run under a
    comment line, is not."""
    bare = "def f():\n    x = 1\n    import json\n    return json, x\n"
    assert _uncommented_local_imports(bare) == [3]
    inline = "def f():\n    import torch  # local: torch\n    return torch\n"
    assert _uncommented_local_imports(inline) == []
    grouped = ("def f():\n    # local: rclpy\n    import rclpy\n\n"
               "    from rclpy.qos import (QoSProfile,\n        HistoryPolicy)\n"
               "    return rclpy, QoSProfile, HistoryPolicy\n")
    assert _uncommented_local_imports(grouped) == []
    assert _uncommented_local_imports("import json\n\n\ndef f():\n    return json\n") == []


def _long_because(doc: str | None) -> bool:
    return bool(doc) and re.search(r"(^|[.:;]\s+|\n\s*)" + LONG_MARKER + r"\b", doc) is not None


@pytest.mark.parametrize("module", sorted(MODULES))
def test_module_and_its_functions_fit_on_a_reader(module):
    path = MODULES[module]
    too_long = []
    lines = len(path.read_text(encoding="utf-8").splitlines())
    if lines > MAX_MODULE_LINES:
        too_long.append(f"{path.relative_to(ROOT)}: {lines} lines (at most {MAX_MODULE_LINES})")
    for node in ast.walk(TREES[module]):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            n = node.end_lineno - node.lineno + 1
            if n > MAX_FUNCTION_LINES and not _long_because(ast.get_docstring(node)):
                too_long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name}: {n} "
                                f"lines (at most {MAX_FUNCTION_LINES}, or a docstring "
                                f"sentence '{LONG_MARKER} ...')")
    assert not too_long, "\n".join(too_long)


def test_the_long_marker_is_read_as_a_sentence():
    assert _long_because("Draws the plot. Long because the figure is one piece.")
    assert _long_because("Long because it is one state machine.")
    assert not _long_because("Draws the plot; not long because of anything.")
    assert not _long_because(None)


def _docs_and_comments(path: Path) -> Iterator[tuple[int, str]]:
    src = path.read_text(encoding="utf-8")
    for node in ast.walk(ast.parse(src, str(path))):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            doc = ast.get_docstring(node, clean=False)
            if doc:
                yield node.body[0].lineno, doc
    for tok in tokenize.generate_tokens(io.StringIO(src).readline):
        if tok.type == tokenize.COMMENT:
            yield tok.start[0], tok.string


#: First directories that make a named path one of this repository's.
_REPO_DIRS = {p.name for p in ROOT.iterdir() if p.is_dir() and not p.name.startswith(".")} | {
    p.name for p in PKG.iterdir() if p.is_dir() and p.name != "__pycache__"}


def named_paths(text: str) -> list[str]:
    """The repository paths a text names (first directory one of :data:`_REPO_DIRS`)."""
    return [m.group(1) for m in _PATH.finditer(text) if m.group(1).split("/")[0] in _REPO_DIRS]


def test_named_paths_are_recognised():
    assert named_paths("see docs/architecture.md and core/risk/importance.py.") == [
        "docs/architecture.md", "core/risk/importance.py"]
    assert named_paths("/tmp/x/y.py, https://a.org/b/c.md, bags/<system>_run.mcap, "
                       "share/pkg/x.json") == []


SOURCES = sorted(p for d in PATH_DIRS for p in (ROOT / d).rglob("*.py"))


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_path_a_docstring_or_comment_names_exists(path):
    missing = [f"{path.relative_to(ROOT)}:{line} names {name}"
               for line, text in _docs_and_comments(path) for name in named_paths(text)
               if not any((base / name).exists() for base in (ROOT, PKG, path.parent))]
    assert not missing, "\n".join(missing)
