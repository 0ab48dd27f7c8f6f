#!/usr/bin/env python3
"""`make colcon-check`: build both packages the way ROS users do and check the install tree.

    .venv/bin/python tools/colcon_check.py [--workspace DIR] [--keep] [--reuse] [--domain-id N]

1. Lays out a workspace as a user's clone would be: ``ws/src/density_planner_ros`` (the
   repository's files, as ``git ls-files`` lists them) and the one-time symlink
   ``ws/src/density_planner_msgs -> density_planner_ros/msg_defs`` (colcon does not look
   inside a package folder, and the repository root is the ament_python package).
2. ``colcon build`` there against the PyPI ROS 2 wheels of this interpreter's environment
   (``--cmake-args -DDENSITY_PLANNER_MSGS_WHEEL_BUILD=ON``; in a sourced ROS install the flag
   is not needed).
3. Checks the install tree: the ament index lists both packages; ``share/density_planner_ros``
   holds package.xml, every file of config/, models/*.pt and launch/*.launch.py;
   ``lib/density_planner_ros/`` holds every console script of setup.py; with
   ``install/setup.bash`` sourced, ``get_package_share_directory`` and the package's own
   lookup (``density_planner_ros.resources.share_path``) resolve into the install tree and
   both Python packages and the interface libraries load from it; the launch files
   evaluate (against stand-ins of launch/launch_ros, which are not installable here) to
   their nodes (closed_loop: the demo's four and the lifecycle manager; path_monitor: the
   monitor and its lifecycle manager) with executables and parameter files that exist.
4. Starts every ROS node from ``lib/density_planner_ros/`` with its installed parameter
   file (the demo's four and the lifecycle_manager, which configures and activates the
   managed risk_estimator), waits until all are on the graph, gets a RiskReport from
   risk_estimator over DDS (service estimate_risk and topic risk_report), stops them with
   SIGINT and expects exit code 0; every other executable must answer ``--help``.

The functions are reused by test/test_colcon.py. Exit code 0 when everything holds.
"""
from __future__ import annotations

import argparse
import ast
import json
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path
from typing import Any, Callable

ROOT = Path(__file__).resolve().parents[1]
PKG = "density_planner_ros"
MSGS = "density_planner_msgs"
#: the launch files; each starts the nodes :func:`launch_nodes` names for it
LAUNCH_FILES = ("closed_loop.launch.py", "path_monitor.launch.py")
#: What users type (docs/workspace.md); the check runs exactly these.
CMAKE_WHEEL_ARGS = ("-DDENSITY_PLANNER_MSGS_WHEEL_BUILD=ON",)
_SKIP_DIRS = {".git", ".venv", "build", "install", "log", "__pycache__", ".pytest_cache", "data"}


class CheckFailed(AssertionError):
    pass


def _require(ok: bool, message: str) -> None:
    if not ok:
        raise CheckFailed(message)


def _log(msg: str) -> None:
    print(f"[colcon-check] {msg}", flush=True)


# ----------------------------------------------------------------- workspace
def console_scripts(setup_py: Path = ROOT / "setup.py") -> list[str]:
    """Names of the console scripts declared in setup.py (read, not run)."""
    tree = ast.parse(setup_py.read_text())
    names: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == "console_scripts":
                    names += [e.value.split("=")[0].strip() for e in value.elts
                              if isinstance(e, ast.Constant)]
    _require(bool(names), f"no console_scripts found in {setup_py}")
    return names


def ros_nodes() -> tuple[str, ...]:
    """The demo's nodes and the lifecycle manager that brings the managed ones up."""
    from density_planner_ros.graph.processes import LIFECYCLE_MANAGER, NODES
    return tuple(NODES) + (LIFECYCLE_MANAGER,)


def launch_nodes(name: str) -> tuple[str, ...]:
    """The executables launch file ``name`` starts: the closed loop's graph
    (:func:`ros_nodes`), or the path monitor and its lifecycle manager."""
    from density_planner_ros.graph.processes import LIFECYCLE_MANAGER
    return ros_nodes() if name == "closed_loop.launch.py" else ("path_monitor",
                                                                 LIFECYCLE_MANAGER)


def source_files(root: Path = ROOT) -> list[Path]:
    """The files a clone holds: tracked and untracked-not-ignored (or a filtered walk)."""
    try:
        out = subprocess.run(["git", "ls-files", "-z", "-co", "--exclude-standard"], cwd=root,
                             check=True, capture_output=True).stdout.decode()
        files = [Path(p) for p in out.split("\0") if p]
    except (OSError, subprocess.CalledProcessError):
        files = [p.relative_to(root) for p in root.rglob("*")
                 if p.is_file() and not _SKIP_DIRS & set(p.relative_to(root).parts)]
    return sorted(p for p in files if (root / p).is_file())


def make_workspace(ws: Path, root: Path = ROOT) -> Path:
    """ws/src/density_planner_ros (a copy) + ws/src/density_planner_msgs -> its msg_defs."""
    src = ws / "src"
    dest = src / PKG
    if dest.exists():
        shutil.rmtree(dest)
    for rel in source_files(root):
        (dest / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(root / rel, dest / rel)
    link = src / MSGS
    if link.is_symlink() or link.exists():
        link.unlink()
    link.symlink_to(Path(PKG) / "msg_defs", target_is_directory=True)   # what users run
    return ws


def _colcon(python: str) -> list[str]:
    exe = Path(python).parent / "colcon"
    if exe.is_file():
        return [str(exe)]
    return [python, "-c", "import sys; from colcon_core.command import main; sys.exit(main())"]


def build_env(python: str = sys.executable) -> dict[str, str]:
    """The caller's environment without foreign ROS/Python paths, with the venv activated."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH", "COLCON_PREFIX_PATH",
                        "PYTHONPATH", "LD_LIBRARY_PATH", "_ROS_WHEELS_BOOTSTRAP_COMPLETE")}
    prefix = str(Path(python).parent.parent)
    env["VIRTUAL_ENV"] = prefix
    env["PATH"] = str(Path(python).parent) + os.pathsep + env.get("PATH", "")
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return env


def colcon_list(ws: Path, *base_paths: str, python: str = sys.executable) -> dict[str, str]:
    """{package: path} that colcon discovers in ws (``colcon list``)."""
    cmd = _colcon(python) + ["list"] + (["--base-paths", *base_paths] if base_paths else [])
    out = subprocess.run(cmd, cwd=ws, env=build_env(python), capture_output=True, text=True,
                         timeout=120)
    _require(out.returncode == 0, f"colcon list failed:\n{out.stdout}\n{out.stderr}")
    return {line.split("\t")[0]: line.split("\t")[1] for line in out.stdout.splitlines()
            if "\t" in line}


def build(ws: Path, python: str = sys.executable, timeout: float = 1500.0) -> dict[str, Any]:
    """``colcon build`` in ws; returns wall seconds (total and per package)."""
    cmd = _colcon(python) + ["build", "--event-handlers", "console_direct+",
                             "--cmake-args", *CMAKE_WHEEL_ARGS]
    _log(f"cd {ws} && colcon {' '.join(cmd[len(_colcon(python)):])}")
    before = {p for p in (ws / "src" / PKG).rglob("*")}
    log = ws / "colcon_build.log"
    t0 = time.monotonic()
    with open(log, "w") as fh:
        proc = subprocess.run(cmd, cwd=ws, env=build_env(python), stdout=fh,
                              stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, timeout=timeout)
    seconds = time.monotonic() - t0
    text = log.read_text(errors="replace")
    _require(proc.returncode == 0, f"colcon build failed (exit {proc.returncode}); last lines of "
             f"{log}:\n" + "\n".join(text.splitlines()[-60:]))
    per_package = {}
    for line in text.splitlines():
        if line.startswith("Finished <<< "):
            name, _, rest = line[len("Finished <<< "):].partition(" ")
            per_package[name] = rest.strip("[]")
    written = sorted(str(p.relative_to(ws / "src")) for p in
                     set((ws / "src" / PKG).rglob("*")) - before)
    _require(not written, f"colcon build wrote into the source tree: {written[:10]}")
    return {"seconds": seconds, "packages": per_package, "log": str(log)}


# ----------------------------------------------------------------- install environment
def install_env(ws: Path, python: str = sys.executable) -> dict[str, str]:
    """The environment after ``source install/setup.bash``, with the workspace's libraries first.

    The wheels' bootstrapper rebuilds LD_LIBRARY_PATH from a set (random order). When this
    venv also holds the pip-built density_planner_msgs, its libraries would then compete with
    the workspace's; putting the workspace's first (and marking the bootstrap done) makes the
    install tree's own build load, every time.
    """
    setup = ws / "install" / "setup.bash"
    _require(setup.is_file(), f"{setup} missing (colcon-bash not installed?)")
    out = subprocess.run(["bash", "-c", f"source '{setup}' >/dev/null && env -0"],
                         env=build_env(python), capture_output=True, check=True, timeout=60)
    env = dict(item.split("=", 1) for item in out.stdout.decode().split("\0") if "=" in item)
    booted = subprocess.run([python, "-c", "import os; print(os.environ['LD_LIBRARY_PATH'])"],
                            env=env, capture_output=True, text=True, check=True, timeout=120,
                            cwd=ws)
    parts = [p for p in booted.stdout.strip().split(os.pathsep) if p]
    inside = str((ws / "install").resolve())
    ours = [p for p in parts if os.path.realpath(p).startswith(inside + os.sep)]
    env["LD_LIBRARY_PATH"] = os.pathsep.join(ours + [p for p in parts if p not in ours])
    env["_ROS_WHEELS_BOOTSTRAP_COMPLETE"] = "1"
    return env


def _run_json(code: str, env: dict[str, str], python: str = sys.executable,
              args: tuple[str, ...] = (), timeout: float = 180.0) -> Any:
    # cwd: not the checkout, whose package would shadow the installed one for `python -c`
    out = subprocess.run([python, "-c", code, *args], env=env, capture_output=True, text=True,
                         timeout=timeout, cwd=tempfile.gettempdir())
    _require(out.returncode == 0, f"probe in the install environment failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


_IMPORT_PROBE = textwrap.dedent(r"""
    import json, sys
    from importlib.metadata import distribution
    import density_planner_msgs, density_planner_ros
    from density_planner_msgs.msg import RiskReport
    from density_planner_msgs.srv import EstimateRisk  # noqa: F401
    from rclpy.serialization import serialize_message
    serialize_message(RiskReport())          # loads the C type support libraries
    from ament_index_python.packages import get_package_share_directory, get_packages_with_prefixes
    from density_planner_ros.resources import share_path
    libs = sorted({l.split()[-1] for l in open('/proc/self/maps')
                   if 'density_planner_msgs' in l and l.rstrip().endswith('.so')})
    print(json.dumps({
        'packages': get_packages_with_prefixes(),
        'share': get_package_share_directory('density_planner_ros'),
        'share_path': {name: str(share_path(*name.split('/'))) for name in sys.argv[1:]},
        'density_planner_ros': density_planner_ros.__file__,
        'density_planner_msgs': density_planner_msgs.__file__,
        'distribution': str(distribution('density_planner_ros').locate_file('')),
        'msg_libraries': libs,
    }))
""")


def check_layout(ws: Path, env: dict[str, str], root: Path = ROOT,
                 python: str = sys.executable) -> dict[str, Any]:
    """Static and import checks of the install tree (raises CheckFailed)."""
    inst = (ws / "install").resolve()
    problems: list[str] = []
    pkg_prefix, msg_prefix = inst / PKG, inst / MSGS
    share = pkg_prefix / "share" / PKG
    for prefix, name in ((pkg_prefix, PKG), (msg_prefix, MSGS)):
        marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / name
        if not marker.is_file():
            problems.append(f"ament index marker missing: {marker}")
        if not (prefix / "share" / name / "package.xml").is_file():
            problems.append(f"{name}: share/{name}/package.xml missing")
    expected_share = ([Path(p) for p in ("package.xml",)]
                      + [p for p in source_files(root) if p.parts[0] == "config"]
                      + sorted(Path("models") / p.name for p in (root / "models").glob("*.pt"))
                      + sorted(Path("bags") / p.name for p in (root / "bags").glob("*_demo.mcap"))
                      + [Path("launch") / f for f in LAUNCH_FILES])
    missing = [str(p) for p in expected_share if not (share / p).is_file()]
    if missing:
        problems.append(f"not installed to {share}: {missing}")
    lib = pkg_prefix / "lib" / PKG
    scripts = console_scripts(root / "setup.py")
    for name in scripts:
        exe = lib / name
        if not (exe.is_file() and os.access(exe, os.X_OK)):
            problems.append(f"executable missing: {exe}")
    _require(not problems, "install tree:\n  " + "\n  ".join(problems))

    wanted = ["config/nodes/risk_estimator.yaml", "config/robots/car.yaml", "models/car.pt"]
    info = _run_json(_IMPORT_PROBE, env, python, tuple(wanted))
    for name in (PKG, MSGS):
        if info["packages"].get(name) != str(inst / name):
            problems.append(f"ament index: {name} -> {info['packages'].get(name)}, "
                            f"expected {inst / name}")
    if info["share"] != str(share):
        problems.append(f"get_package_share_directory -> {info['share']}, expected {share}")
    for name, path in info["share_path"].items():
        if path != str(share / name):
            problems.append(f"share_path({name!r}) -> {path}, expected {share / name}")
    for key in ("density_planner_ros", "density_planner_msgs", "distribution"):
        if not info[key].startswith(str(inst) + os.sep):
            problems.append(f"{key} loads from {info[key]}, not from {inst}")
    outside = [p for p in info["msg_libraries"] if not p.startswith(str(inst) + os.sep)]
    if outside or not info["msg_libraries"]:
        problems.append(f"interface libraries not (only) from the install tree: "
                        f"{info['msg_libraries']}")
    _require(not problems, "install environment:\n  " + "\n  ".join(problems))
    info["launch"] = {system: check_launch_file(ws, env, python, system=system)
                      for system in ("car", "hovercraft")}
    info["executables"] = scripts
    return info


# ----------------------------------------------------------------- launch file
_LAUNCH_STUBS = {
    "launch/__init__.py": """
        class LaunchDescription:
            def __init__(self, entities=()):
                self.entities = list(entities)
    """,
    "launch/actions.py": """
        class DeclareLaunchArgument:
            def __init__(self, name, default_value=None, description='', **kw):
                self.name, self.default_value, self.description = name, default_value, description
        class OpaqueFunction:
            def __init__(self, function, args=None, kwargs=None):
                self.function, self.args, self.kwargs = function, args or [], kwargs or {}
    """,
    "launch/substitutions.py": """
        class LaunchConfiguration:
            def __init__(self, name, default=None):
                self.name, self.default = name, default
            def perform(self, context):
                return context.launch_configurations[self.name]
    """,
    "launch_ros/__init__.py": "",
    "launch_ros/actions.py": """
        class Node:
            def __init__(self, **kwargs):
                self.kwargs = kwargs
    """,
}

_LAUNCH_EVAL = textwrap.dedent(r"""
    import json, runpy, sys
    from launch.actions import DeclareLaunchArgument, OpaqueFunction
    from launch_ros.actions import Node
    file, overrides = sys.argv[1], json.loads(sys.argv[2])
    ld = runpy.run_path(file)['generate_launch_description']()
    class Context:
        launch_configurations = {}
    ctx, nodes, args = Context(), [], []
    todo = list(ld.entities)
    while todo:
        e = todo.pop(0)
        if isinstance(e, DeclareLaunchArgument):
            args.append({'name': e.name, 'default': e.default_value, 'description': e.description})
            ctx.launch_configurations[e.name] = overrides.get(e.name, e.default_value)
        elif isinstance(e, OpaqueFunction):
            todo[:0] = list(e.function(ctx, *e.args, **e.kwargs) or [])
        elif isinstance(e, Node):
            nodes.append(e.kwargs)
        else:
            raise SystemExit(f'unexpected launch entity {e!r}')
    print(json.dumps({'arguments': args, 'nodes': nodes}, default=str))
""")


def evaluate_launch_file(file: Path, env: dict[str, str], python: str = sys.executable,
                         **arguments: str) -> dict[str, Any]:
    """What a launch file declares and starts, evaluated against stand-ins of launch and
    launch_ros (not installable here): ``{"arguments": [{name, default, description}],
    "nodes": [the keyword arguments of each launch_ros Node]}`` for these ``arguments``."""
    compile(Path(file).read_text(), str(file), "exec")
    with tempfile.TemporaryDirectory(prefix="launch_stubs_") as stubs:
        for rel, text in _LAUNCH_STUBS.items():
            (Path(stubs) / rel).parent.mkdir(parents=True, exist_ok=True)
            (Path(stubs) / rel).write_text(textwrap.dedent(text))
        e = dict(env)
        e["PYTHONPATH"] = stubs + os.pathsep + e.get("PYTHONPATH", "")
        return _run_json(_LAUNCH_EVAL, e, python, (str(file), json.dumps(arguments)))


def check_launch_file(ws: Path, env: dict[str, str], python: str = sys.executable,
                      **arguments: str) -> dict[str, Any]:
    """Evaluate the installed launch files against stand-ins and check what they name;
    returns each file's evaluation by name."""
    from density_planner_ros.graph.processes import NODES
    share = (ws / "install" / PKG / "share" / PKG).resolve()
    lib = (ws / "install" / PKG / "lib" / PKG).resolve()
    problems = []
    results = {}
    for name in LAUNCH_FILES:
        result = results[name] = evaluate_launch_file(share / "launch" / name, env, python,
                                                      **arguments)
        nodes = result["nodes"]
        names = sorted(n["executable"] for n in nodes)
        if names != sorted(launch_nodes(name)):
            problems.append(f"{name} starts {names}, expected {sorted(launch_nodes(name))}")
        for n in nodes:
            if n.get("package") != PKG:
                problems.append(f"{name}: node {n} of package {n.get('package')}")
            if not (lib / n["executable"]).is_file():
                problems.append(f"{name}: executable {n['executable']} not in {lib}")
            files = [p for p in n.get("parameters", []) if isinstance(p, str)]
            if not files:
                problems.append(f"{name}: {n['executable']} gets no parameters file")
            for p in files:
                if not (Path(p).is_file() and Path(p).resolve().is_relative_to(share)):
                    problems.append(f"{name}: parameters file {p} not in {share}")
            for d in (p for p in n.get("parameters", []) if isinstance(p, dict)
                      and n["executable"] in NODES):
                if d.get("system") != arguments.get("system", "car"):
                    problems.append(f"{name}: {n['executable']} system {d.get('system')}")
                world = d.get("world")
                if world is not None and not Path(world).resolve().is_relative_to(share):
                    problems.append(f"{name}: world {world} not in {share}")
    _require(not problems, "launch file:\n  " + "\n  ".join(problems))
    return results


# ----------------------------------------------------------------- running the executables
def check_help(ws: Path, env: dict[str, str], names: list[str], timeout: float = 120.0
               ) -> dict[str, str]:
    """Every non-node executable answers --help with exit 0 and a usage line."""
    lib = ws / "install" / PKG / "lib" / PKG
    procs = {n: subprocess.Popen([str(lib / n), "--help"], env=env, stdout=subprocess.PIPE,
                                 stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True,
                                 start_new_session=True, cwd=ws) for n in names}
    out: dict[str, str] = {}
    problems = []
    for n, p in procs.items():
        try:
            text, _ = p.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            text, _ = p.communicate()
        out[n] = text
        if p.returncode != 0 or "usage" not in text.lower():
            problems.append(f"{n} --help: exit {p.returncode}\n{text[-1500:]}")
    _require(not problems, "\n".join(problems))
    return out


def run_nodes(ws: Path, env: dict[str, str], domain_id: int, log_dir: Path,
              during: Callable[[Any, Any], Any] | None = None, startup_timeout: float = 150.0
              ) -> dict[str, Any]:
    """Start every ROS node from lib/density_planner_ros/, wait for the graph, run
    ``during(probe, group)`` (default: get a RiskReport), stop with SIGINT: exit 0 expected."""
    from density_planner_ros.graph.processes import ProcessGroup, ros_env

    class Group(ProcessGroup):
        def start(self, name, cmd):  # the install environment, not this process's
            from density_planner_ros.graph.processes import NodeProcess
            log = self.log_dir / f"{name}.log"
            with open(log, "wb") as fh:
                p = subprocess.Popen(list(cmd), stdout=fh, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, env=ros_env(self.domain_id, env),
                                     start_new_session=True, cwd=ws)
            proc = NodeProcess(name, p, log)
            self.procs.append(proc)
            return proc

    lib = ws / "install" / PKG / "lib" / PKG
    share = ws / "install" / PKG / "share" / PKG
    names = ros_nodes()
    group = Group(domain_id, log_dir)
    probe = _Probe(domain_id)
    result: dict[str, Any] = {"domain_id": domain_id}
    try:
        for name in names:
            group.start(name, [str(lib / name), "--ros-args", "--params-file",
                               str(share / "config" / "nodes" / f"{name}.yaml")])
        t0 = time.monotonic()

        def up() -> bool:
            return set(names) <= {n for n, _ in probe.node.get_node_names_and_namespaces()}
        ok = probe.spin_until(up, startup_timeout, group)
        _require(ok, f"not all nodes on the graph after {startup_timeout} s: "
                 f"{probe.node.get_node_names()}\n" + "\n".join(
                     f"--- {p.name}\n{p.tail()}" for p in group.procs))
        result["startup_s"] = time.monotonic() - t0
        result["during"] = (during or risk_report_exchange)(probe, group)
        # read after the exchange: by then every node has loaded its interface libraries
        result["msg_libraries"] = _loaded_msg_libraries(group.procs)
    finally:
        probe.close()
        codes = group.stop()
    result["exit_codes"] = codes
    _require(all(c == 0 for c in codes.values()), f"nodes did not exit cleanly on SIGINT: {codes}"
             + "\n".join(f"--- {p.name}\n{p.tail()}" for p in group.procs))
    inside = str((ws / "install").resolve()) + os.sep
    stray = {n: [p for p in libs if not p.startswith(inside)]
             for n, libs in result["msg_libraries"].items()}
    _require(not any(stray.values()), f"nodes loaded interface libraries from outside the "
             f"install tree: {stray}")
    return result


def _loaded_msg_libraries(procs) -> dict[str, list[str]]:
    out = {}
    for p in procs:
        try:
            with open(f"/proc/{p.popen.pid}/maps") as fh:
                out[p.name] = sorted({line.split()[-1] for line in fh
                                      if "density_planner_msgs" in line
                                      and line.rstrip().endswith(".so")})
        except OSError:
            out[p.name] = []
    return out


class _Probe:
    """A test-side rclpy node in its own context (as test/integration/conftest.py)."""

    def __init__(self, domain_id: int):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node("colcon_check_probe", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, predicate, timeout: float, group=None) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)
            if predicate():
                return True
            if group is not None and group.dead():
                raise CheckFailed("node died: " + "; ".join(
                    f"{p.name} exit {p.popen.returncode}:\n{p.tail()}" for p in group.dead()))
        return predicate()

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.context.try_shutdown()


def risk_report_exchange(probe: _Probe, group, timeout: float = 90.0) -> dict[str, Any]:
    """A RiskReport from risk_estimator over DDS: /estimate_risk, then /risk_report."""
    import numpy as np

    from density_planner_msgs.msg import ReferenceTrajectory, RiskReport, Scenario
    from density_planner_msgs.srv import EstimateRisk
    from density_planner_ros.core.model.config import load_system_config
    from density_planner_ros.core.model.systems import TrackingSystem
    from density_planner_ros.core.world.demo_worlds import default_world_path, load_world
    from density_planner_ros.nodes import conversions as cv
    from density_planner_ros.graph import interfaces as ifc
    from density_planner_ros.nodes.common import LATCHED, REPORT, STREAM
    from nav_msgs.msg import Odometry

    cfg = load_system_config("car")
    world = load_world(default_world_path("car"), cfg)
    controls = np.array([[0.8, 0.1], [0.8, -0.1]])
    states = TrackingSystem(cfg).reference_rollout(np.asarray(world.start, float), controls, 50)
    client = probe.node.create_client(EstimateRisk, ifc.ESTIMATE_RISK.name)
    _require(probe.spin_until(client.service_is_ready, timeout, group),
             "/estimate_risk not available")
    req = EstimateRisk.Request(
        trajectory=cv.trajectory_to_msg(cfg, states, controls, 50, plan_id=9001, frame_id="map"),
        obstacles=cv.obstacles_to_msg(world.obstacles), use_obstacles=True)
    future = client.call_async(req)
    _require(probe.spin_until(future.done, timeout, group), "/estimate_risk did not answer")
    service = future.result().report
    _require(service.valid and service.plan_id == 9001 and len(service.segments) == 2,
             f"/estimate_risk report: valid {service.valid}, plan {service.plan_id}, "
             f"{len(service.segments)} segments, reason {service.reason!r}")

    # the topic path: the simulator's latched /scenario gives the obstacles; publish the
    # reference (again, under a new plan id, until risk_estimator has that scenario too)
    scenarios: list = []
    probe.node.create_subscription(Scenario, ifc.SCENARIO.name, scenarios.append, LATCHED)
    _require(probe.spin_until(lambda: bool(scenarios), timeout, group),
             "no /scenario from the simulator")
    got: list = []
    probe.node.create_subscription(RiskReport, ifc.RISK_REPORT.name, got.append, REPORT)
    # the topic path checks a plan from the latest state estimate (the robot may have moved
    # since the world's start): start each reference there, stamped now
    estimates: list = []
    probe.node.create_subscription(Odometry, ifc.STATE_ESTIMATE.name, estimates.append,
                                   STREAM)
    _require(probe.spin_until(lambda: bool(estimates), timeout, group),
             "no /state_estimate from the simulator")
    pub = probe.node.create_publisher(ReferenceTrajectory, ifc.REFERENCE_TRAJECTORY.name,
                                      LATCHED)
    deadline = time.monotonic() + timeout
    plan_id, topic = 9100, None
    t0 = time.monotonic()
    while topic is None and time.monotonic() < deadline:
        plan_id += 1
        sent = time.monotonic()
        start = cv.state_from_odometry(estimates[-1], cfg)
        states = TrackingSystem(cfg).reference_rollout(start, controls, 50)
        pub.publish(cv.trajectory_to_msg(cfg, states, controls, 50, plan_id=plan_id,
                                         stamp=probe.node.get_clock().now().to_msg(),
                                         frame_id="map"))
        probe.spin_until(lambda: any(r.plan_id == plan_id for r in got),
                         min(10.0, max(deadline - time.monotonic(), 0.0)), group)
        topic = next((r for r in got if r.plan_id == plan_id and r.valid), None)
        if topic is None:   # answered "no /scenario received" yet: try again a second later
            probe.spin_until(lambda: False, max(0.0, sent + 1.0 - time.monotonic()), group)
    _require(topic is not None, "no valid /risk_report for the published references: "
             f"{[(r.plan_id, r.valid, r.reason) for r in got]}")
    return {"service": _report_dict(service), "topic": _report_dict(topic),
            "topic_attempts": plan_id - 9100, "topic_wait_s": time.monotonic() - t0}


def _report_dict(r) -> dict[str, Any]:
    return {"plan_id": r.plan_id, "valid": r.valid, "safe": r.safe, "total_risk": r.total_risk,
            "threshold": r.threshold, "segments": len(r.segments), "reason": r.reason,
            "compute_time": r.compute_time, "collision_probability": r.collision_probability,
            "collision_probability_upper": r.collision_probability_upper}


# ----------------------------------------------------------------- main
def check_all(ws: Path, domain_id: int, python: str = sys.executable, reuse: bool = False
              ) -> dict[str, Any]:
    summary: dict[str, Any] = {"workspace": str(ws)}
    if not (reuse and (ws / "install" / "setup.bash").is_file()):
        make_workspace(ws)
        found = colcon_list(ws, python=python)
        _require(set(found) == {PKG, MSGS}, f"colcon finds {found} in {ws}/src")
        summary["build"] = build(ws, python)
        _log(f"built in {summary['build']['seconds']:.0f} s: {summary['build']['packages']}")
    env = install_env(ws, python)
    summary["layout"] = check_layout(ws, env, python=python)
    _log("install tree OK: ament index, share/, lib/, share_path, launch file")
    nodes = set(ros_nodes())
    others = [n for n in summary["layout"]["executables"] if n not in nodes]
    check_help(ws, env, others)
    _log(f"--help OK: {others}")
    summary["run"] = run_nodes(ws, env, domain_id, ws / "node_logs")
    _log(f"nodes up in {summary['run']['startup_s']:.0f} s, RiskReports "
         f"{summary['run']['during']}, exit codes {summary['run']['exit_codes']}")
    return summary


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--workspace", default=None, help="default: a temporary directory")
    p.add_argument("--keep", action="store_true", help="keep the temporary workspace")
    p.add_argument("--reuse", action="store_true",
                   help="skip layout and build when the workspace has an install/ already")
    p.add_argument("--domain-id", type=int,
                   default=int(os.environ.get("ROS_DOMAIN_ID", "") or 97))
    args = p.parse_args(argv)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    try:
        import colcon_core  # noqa: F401
    except ImportError:
        print("colcon-check: colcon is not installed in this environment "
              "(pip install -r requirements.lock)", file=sys.stderr)
        return 2
    ws = Path(args.workspace or tempfile.mkdtemp(prefix="density_colcon_ws_")).resolve()
    ws.mkdir(parents=True, exist_ok=True)
    try:
        check_all(ws, args.domain_id, reuse=args.reuse)
    except CheckFailed as exc:
        print(f"colcon-check: FAILED\n{exc}", file=sys.stderr)
        print(f"colcon-check: workspace kept in {ws}", file=sys.stderr)
        return 1
    if args.workspace or args.keep:
        _log(f"workspace: {ws}")
    else:
        shutil.rmtree(ws, ignore_errors=True)
    _log("OK")
    return 0


if __name__ == "__main__":
    sys.exit(main())
