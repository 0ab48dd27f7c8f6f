"""Every node parameter has one source: the node's parameters dataclass. The shipped
config/nodes/*.yaml are what tools/node_params.py generates from them, nodes declare
parameters only through them, and the defaults several layers share (samples,
threshold, sample limits, marker settings) are written out once in the package.

No ROS is started: the node modules are imported, no node is built (test_readme_tables
builds them and compares what they declare with the README).
"""
from __future__ import annotations

import ast
import importlib.util
from pathlib import Path

import yaml

from density_planner_ros.core.model import defaults
from density_planner_ros.core.model.settings import settings_fields

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "density_planner_ros"
_spec = importlib.util.spec_from_file_location("node_params", ROOT / "tools" / "node_params.py")
node_params = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(node_params)


def test_shipped_node_files_are_what_the_dataclasses_generate():
    want = node_params.expected()
    shipped = sorted((ROOT / "config" / "nodes").glob("*.yaml"))
    assert sorted(want) == shipped
    for path, text in want.items():
        assert path.read_text() == text, f"{path.name}: run tools/node_params.py"
    assert node_params.main(["--check"]) == 0


def test_each_file_holds_every_default_with_its_type():
    """Read back by an independent YAML reader: every parameter the dataclass has (but an
    unset array) with its default, an integer as an integer, a double as a double."""
    for name, module in node_params.node_modules().items():
        if name in node_params.COMMAND_LINE_NODES:
            continue
        data = yaml.safe_load((ROOT / "config" / "nodes" / f"{name}.yaml").read_text())
        values = data[f"/**/{name}"]["ros__parameters"]
        fields = [f for f in settings_fields(module.PARAMETERS())
                  if not (f.kind is tuple and not f.default)]
        assert list(values) == [f.name for f in fields], name
        for f in fields:
            got = values[f.name]
            want = list(f.default) if f.kind is tuple else f.default
            assert got == want and type(got) is type(want), (name, f.name, got, want)


def test_a_stale_file_is_reported_and_rewritten(tmp_path, monkeypatch):
    monkeypatch.setattr(node_params, "CONFIG", tmp_path)
    assert node_params.main(["--check"]) == 1
    (tmp_path / "old_node.yaml").write_text("/**/old_node: {}\n")
    assert node_params.main([]) == 1            # written, but a file without a node remains
    (tmp_path / "old_node.yaml").unlink()
    assert node_params.main(["--check"]) == 0
    assert (tmp_path / "risk_estimator.yaml").read_text() == \
        (ROOT / "config" / "nodes" / "risk_estimator.yaml").read_text()


def _sources() -> dict[str, ast.Module]:
    return {str(p.relative_to(ROOT)): ast.parse(p.read_text(), str(p))
            for p in sorted(PACKAGE.rglob("*.py"))}


def test_nodes_declare_parameters_only_through_their_dataclass():
    """No node module declares a parameter by hand: rclpy's declare_parameter is called
    only by nodes/common.py (declare_settings); every node with a parameters dataclass
    names it PARAMETERS."""
    for name, tree in _sources().items():
        if not name.startswith("density_planner_ros/nodes/") or name.endswith("common.py"):
            continue
        calls = [n.lineno for n in ast.walk(tree) if isinstance(n, ast.Call)
                 and isinstance(n.func, ast.Attribute)
                 and n.func.attr in ("declare_parameter", "declare_parameters")]
        assert calls == [], f"{name}:{calls} declares parameters by hand"
    modules = node_params.node_modules()
    for name in ("risk_estimator", "reference_planner", "replanner", "simulator",
                 "lifecycle_manager", "path_monitor", "grid_navigator", "mcap_recorder"):
        assert name in modules, f"nodes/{name}.py has no PARAMETERS"


def _default_literals(tree: ast.Module) -> list[tuple[int, str]]:
    """(line, what) of every shared default written out as a literal in ``tree``."""
    found = []
    shared = {defaults.DEFAULT_SAMPLES: "samples", defaults.MAX_SAMPLES: "samples"}

    def literal_in(node: ast.AST | None, value: object) -> bool:
        return node is not None and any(
            isinstance(n, ast.Constant) and type(n.value) is int and n.value == value
            for n in ast.walk(node))

    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and type(node.value) is float \
                and node.value == defaults.DEFAULT_THRESHOLD:
            found.append((node.lineno, f"threshold {node.value!r}"))
        if isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for t in targets:
                name = getattr(t, "id", getattr(t, "attr", ""))
                if name in ("DEFAULT_SAMPLES", "MIN_SAMPLES", "MAX_SAMPLES",
                            "DEFAULT_THRESHOLD", "marker_samples", "marker_stride"):
                    found.append((node.lineno, f"{name} defined again"))
                if name == "samples" and literal_in(node.value, defaults.DEFAULT_SAMPLES):
                    found.append((node.lineno, "samples = 1000"))
        if isinstance(node, ast.keyword) and node.arg == "samples" \
                and literal_in(node.value, defaults.DEFAULT_SAMPLES):
            found.append((node.value.lineno, "samples=1000"))
        if isinstance(node, ast.arguments):
            args = node.posonlyargs + node.args
            pairs = list(zip(args[len(args) - len(node.defaults):], node.defaults))
            pairs += [(a, d) for a, d in zip(node.kwonlyargs, node.kw_defaults) if d is not None]
            for arg, default in pairs:
                if arg.arg.endswith("samples") and any(
                        literal_in(default, v) for v in shared):
                    found.append((default.lineno, f"{arg.arg}={ast.unparse(default)}"))
        if isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant) \
                and node.args[0].value == "--samples":
            for kw in node.keywords:
                if kw.arg == "default" and literal_in(kw.value, defaults.DEFAULT_SAMPLES):
                    found.append((kw.value.lineno, "--samples default 1000"))
    return found


def test_shared_defaults_are_written_out_once():
    """samples = 1000, threshold 1e-4, the sample limits: only in core/model/defaults.py;
    marker_samples / marker_stride: only in nodes/views.py MarkerSettings."""
    bad = []
    for name, tree in _sources().items():
        allowed = {"density_planner_ros/core/model/defaults.py": "all",
                   "density_planner_ros/nodes/views.py": "marker"}.get(name)
        for line, what in _default_literals(tree):
            if allowed == "all" or (allowed == "marker" and what.startswith("marker")):
                continue
            bad.append(f"{name}:{line}: {what}")
    assert bad == []


def test_the_literal_finder_finds_what_it_looks_for():
    """The check above would see each kind of repetition it is meant to catch."""
    text = ("THRESHOLD = 1e-4\n"
            "def f(samples: int = 1000, max_samples=10_000_000): pass\n"
            "g(samples=1000)\n"
            "p.add_argument('--samples', type=int, default=1000)\n"
            "class S:\n    samples: int = 1000\n    marker_stride: int = 5\n"
            "MAX_SAMPLES = 10\n"
            "h(n_samples=1000, threshold=0.5, segments=1000)\n")
    found = [what for _, what in _default_literals(ast.parse(text))]
    assert sorted(found) == sorted(["threshold 0.0001", "samples=1000", "max_samples=10000000",
                                    "samples=1000", "--samples default 1000", "samples = 1000",
                                    "marker_stride defined again", "MAX_SAMPLES defined again"])


def test_the_replanners_plan_timeout_outlasts_the_reference_planners_cpu_budget():
    """A /plan_reference call that times out is a failed plan, while its server goes on
    solving it and the next call queues behind: the timeout must not assume a fast
    machine. One call is at most 3 ipopt solves (the straight guess, then one past each
    side of the first obstacle) of ``max_cpu_time`` CPU each; the timeout leaves room for
    a CPU shared three ways (busy loops on every core beside the demo)."""
    def params(name: str) -> dict:
        data = yaml.safe_load((ROOT / "config" / "nodes" / f"{name}.yaml").read_text())
        return data[f"/**/{name}"]["ros__parameters"]
    solves_per_call, share = 3, 3
    assert params("replanner")["plan_timeout"] >= \
        solves_per_call * share * params("reference_planner")["max_cpu_time"]
