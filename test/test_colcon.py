"""Both packages build in a colcon workspace and the install tree is what
``ros2 run`` / ``ros2 launch`` expect; risk_estimator started from
``install/density_planner_ros/lib/density_planner_ros/`` answers with a RiskReport over DDS.

The workspace is laid out as a user's clone (docs/workspace.md) and built against this
environment's ROS 2 wheels by tools/colcon_check.py (`make colcon-check`), whose functions
this test calls. One build for the module: about 1-2 minutes on 2 cores.
"""
from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

import pytest

pytest.importorskip("colcon_core", reason="colcon is not installed in this environment "
                    "(requirements.lock pins colcon-core, colcon-ros, colcon-cmake, "
                    "colcon-python-setup-py, colcon-bash)")
pytest.importorskip("colcon_ros", reason="colcon-ros is not installed in this environment")
pytest.importorskip("rclpy")
pytest.importorskip("density_planner_msgs")

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("colcon_check", ROOT / "tools" / "colcon_check.py")
check = importlib.util.module_from_spec(_spec)
sys.modules["colcon_check"] = check
_spec.loader.exec_module(check)

PKG, MSGS = check.PKG, check.MSGS


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    ws = check.make_workspace(tmp_path_factory.mktemp("colcon_ws"))
    build = check.build(ws)
    print(f"colcon build: {build['seconds']:.0f} s {build['packages']}")
    return ws, build, check.install_env(ws)


def test_colcon_finds_both_packages_in_the_documented_layouts(tmp_path):
    ws = check.make_workspace(tmp_path / "ws")
    # the clone plus the one-time symlink src/density_planner_msgs -> density_planner_ros/msg_defs
    assert check.colcon_list(ws) == {PKG: f"src/{PKG}", MSGS: f"src/{MSGS}"}
    # a bare clone: colcon stops at the root package.xml and misses msg_defs/ ...
    (ws / "src" / MSGS).unlink()
    assert set(check.colcon_list(ws)) == {PKG}
    # ... unless --base-paths names it
    assert check.colcon_list(ws, "src", f"src/{PKG}/msg_defs") == {
        PKG: f"src/{PKG}", MSGS: f"src/{PKG}/msg_defs"}


def test_install_tree_is_laid_out_for_ros2_run_and_launch(workspace):
    ws, build, env = workspace
    assert set(build["packages"]) == {PKG, MSGS}
    info = check.check_layout(ws, env)
    inst = (ws / "install").resolve()
    share = inst / PKG / "share" / PKG
    lib = inst / PKG / "lib" / PKG
    assert info["packages"][PKG] == str(inst / PKG)
    assert info["packages"][MSGS] == str(inst / MSGS)
    assert (inst / PKG / "share/ament_index/resource_index/packages" / PKG).is_file()
    assert (inst / MSGS / "share/ament_index/resource_index/packages" / MSGS).is_file()
    assert info["share"] == str(share)
    assert (share / "package.xml").is_file()
    for name in ("simulator", "reference_planner", "risk_estimator", "replanner"):
        assert (share / "config" / "nodes" / f"{name}.yaml").is_file()
    assert sorted(p.name for p in (share / "models").glob("*.pt")) == \
        sorted(p.name for p in (ROOT / "models").glob("*.pt"))
    assert (share / "launch" / "closed_loop.launch.py").is_file()
    # every console script of setup.py, including all four nodes, is where ros2 run looks
    assert set(check.ros_nodes()) <= set(info["executables"])
    for name in info["executables"]:
        assert os.access(lib / name, os.X_OK), name
    # the package's one lookup resolves into the share directory, not into the checkout
    assert info["share_path"]["config/nodes/risk_estimator.yaml"] == \
        str(share / "config/nodes/risk_estimator.yaml")
    assert info["density_planner_ros"].startswith(str(inst / PKG))
    assert info["density_planner_msgs"].startswith(str(inst / MSGS))
    assert info["msg_libraries"] and all(p.startswith(str(inst / MSGS)) for p in
                                         info["msg_libraries"])
    assert (share / "launch" / "path_monitor.launch.py").is_file()
    # the launch files name their nodes with installed executables and parameter files
    for system, launches in info["launch"].items():
        monitor = launches["path_monitor.launch.py"]
        assert sorted(n["executable"] for n in monitor["nodes"]) == [
            "lifecycle_manager", "path_monitor"]
        for n in monitor["nodes"]:
            assert [p for p in n["parameters"] if isinstance(p, str)] == [
                str(share / "config" / "nodes" / f"{n['executable']}.yaml")]
        launch = launches["closed_loop.launch.py"]
        assert sorted(n["executable"] for n in launch["nodes"]) == sorted(check.ros_nodes())
        for n in launch["nodes"]:
            files = [p for p in n["parameters"] if isinstance(p, str)]
            assert files == [str(share / "config" / "nodes" / f"{n['executable']}.yaml")]
            given = {k: v for p in n["parameters"] if isinstance(p, dict) for k, v in p.items()}
            if n["executable"] != "lifecycle_manager":
                assert given["system"] == system, n
        assert {a["name"] for a in launch["arguments"]} >= {
            "system", "world", "estimator", "seed", "execute_segments", "rate"}
    helps = check.check_help(ws, env, [n for n in info["executables"]
                                       if n not in check.ros_nodes()])
    assert all("usage" in text.lower() for text in helps.values())


def test_nodes_from_the_install_tree_answer_over_dds(workspace, tmp_path, domain_id):
    ws, _, env = workspace
    run = check.run_nodes(ws, env, domain_id, tmp_path / "logs")
    inst = str((ws / "install").resolve())
    # risk_estimator (and the others) ran from install/density_planner_ros/lib/density_planner_ros
    assert run["exit_codes"] == {name: 0 for name in check.ros_nodes()}
    libraries = run["msg_libraries"]
    assert any(libraries.values()), libraries                    # seen loaded, and ...
    assert all(p.startswith(inst) for libs in libraries.values() for p in libs), libraries
    # ... only ever from the install tree
    service, topic = run["during"]["service"], run["during"]["topic"]
    assert service["valid"] and service["plan_id"] == 9001 and service["segments"] == 2
    # Eq. 3's total is an expected number of steps inside (the default world's first disc
    # is on this plan's line: many), the touch probability a probability
    assert service["total_risk"] >= 0.0 and service["threshold"] == pytest.approx(1e-4)
    assert 0.0 <= service["collision_probability"] <= service["collision_probability_upper"] <= 1
    assert service["collision_probability"] <= max(service["total_risk"], 0.0) + 1e-12
    assert topic["valid"] and topic["plan_id"] > 9100 and topic["segments"] == 2
