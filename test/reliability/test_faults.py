"""Faults: a node of the closed loop is killed mid-run with a real SIGKILL.

The loop must fail towards "do not move": nothing unverified is published as safe, the
simulator holds the robot at the end of its last verified segment, and when the node is
started again the loop resumes and reaches the goal. Killing the recorder must not
disturb the loop at all. Each run is a car world of this module in real time on its own
ROS domain, bounded in time: the default world's discs moved off the route. (The default
world's first disc sits beside the line on purpose, to exercise repairs; a hold right
beside it, where the estimate's own spread reaches the disc, leaves no plan below the
threshold, and the robot waits there -- visible on /diagnostics, but not what a fault test
tests.) The lifecycle variant: risk_estimator deactivated mid-run (not
killed) holds the robot the same way, and activate resumes the loop.
"""
from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("density_planner_msgs")

from density_planner_ros.graph.recorder_process import recorder_command  # noqa: E402
from density_planner_ros.graph.processes import NODES, ProcessGroup, manager_command, node_command
from density_planner_ros.demo.closed_loop import demo_overrides
from density_planner_ros.core.model.config import load_system_config  # noqa: E402
from density_planner_ros.core.world.demo_worlds import load_world  # noqa: E402
from ros_watch import Watch  # noqa: E402  (test/reliability/ros_watch.py)

def _world_file(tmp_path) -> str:
    """The module's world: 6 m ahead past two discs the route passes with room."""
    import yaml
    path = tmp_path / "fault_world.yaml"
    path.write_text(yaml.safe_dump({
        "system": "car", "start": [0.0, 0.0, 0.0], "goal": [6.0, 0.0], "goal_tolerance": 0.3,
        "segments": 8, "steps_per_segment": 50, "threshold": 1.0e-4,
        "obstacles": [{"center": [1.5, 0.75], "radius": 0.25},
                      {"center": [4.5, -0.85], "radius": 0.35}]}))
    return str(path)


def _finished(watch: Watch) -> str | None:
    for _, e in watch.events:
        if e.get("event") in ("goal_reached", "collision"):
            return e["event"]
    return None


def _executed(watch: Watch) -> list[int]:
    """The plan ids of every executing / continued event so far."""
    return [e["plan_id"] for _, e in watch.events if e.get("event") in ("executing", "continued")]


@pytest.mark.parametrize("victim", ["risk_estimator", "replanner", "reference_planner",
                                    "mcap_recorder"])
def test_killed_node_holds_the_robot_and_the_loop_recovers(victim, tmp_path, domain_id):
    config = load_system_config("car")
    wfile = _world_file(tmp_path)
    world = load_world(wfile, config)
    extra = {}
    if victim == "reference_planner":
        # on the move a plan only needs the NLP when it must be repaired: plan at holds
        # (every segment), so that each next plan needs /plan_reference
        extra = {"replanner": {"continue_on_move": False}}
    overrides = demo_overrides(world, wfile, extra=extra)
    group = ProcessGroup(domain_id, tmp_path / "logs")
    commands = {name: node_command(name, overrides[name]) for name in NODES}
    commands["mcap_recorder"] = recorder_command(tmp_path / "run.mcap")
    # the manager brings the estimator up, and again after its restart (its watch)
    commands["lifecycle_manager"] = manager_command()
    watch = Watch(domain_id)
    try:
        for name in ("mcap_recorder",) + NODES + ("lifecycle_manager",):
            group.start(name, commands[name])
        assert watch.spin_until(lambda: len(watch.named("segment_done")) >= 1, 60), \
            "the loop never started moving"
        # the watch's evidence first: every plan executed so far, with its report (a new
        # publisher's first samples reached this reader 0.8-1.5 s after the simulator's
        # executing event in 3 of 3 instrumented runs, late in DDS delivery, not in this
        # executor); a victim killed before then takes them with it
        assert watch.spin_until(lambda: all(p in watch.reports for p in _executed(watch)), 30), \
            "the watch never received the reports of the plans executed so far"
        proc = next(p for p in group.procs if p.name == victim)
        wall_kill_ms = int(time.time() * 1000)
        os.killpg(proc.popen.pid, signal.SIGKILL)
        t_kill = time.monotonic()
        proc.popen.wait(timeout=5)

        if victim == "mcap_recorder":
            assert watch.spin_until(lambda: _finished(watch) is not None, 60)
            assert _finished(watch) == "goal_reached"
            # the loop went on without its recorder: a hold after the kill is a continuation
            # verified late (a loaded machine holds at a segment's end), never a fault hold
            after = [e for t, e in watch.named("holding") if t > t_kill]
            assert all(e.get("reason") in ("end of verified segments", "end of plan")
                       for e in after), after
            assert all(p.alive() for p in group.procs if p.name != victim)
            return

        # the robot stops at the end of what was verified before the kill ...
        assert watch.spin_until(lambda: any(t > t_kill for t, _ in watch.named("holding")), 15), \
            "the robot did not stop"
        t_hold = min(t for t, _ in watch.named("holding") if t > t_kill)
        watch.spin_for(3.0)
        held = np.array([p for t, p in watch.odom if t > t_hold + 0.2])
        assert len(held) > 20 and np.ptp(held, axis=0).max() < 1e-9, "the robot moved while held"
        # ... and nothing new was verified or executed while the node was down
        late = [pid for pid, t in watch.plans.items() if t > t_kill + 1.0]
        assert not late, f"plans published during the outage: {late}"
        assert not [e for t, e in watch.events if t > t_hold
                    and e.get("event") in ("executing", "continued")]

        group.start(victim, commands[victim])            # the node comes back
        assert watch.spin_until(lambda: _finished(watch) is not None, 90), \
            "the loop did not resume after the restart"
        assert _finished(watch) == "goal_reached"
        ran = _executed(watch)
        assert any(t > t_hold for t, e in watch.events if e.get("event") == "executing")
        if victim == "replanner":
            unseen = [pid for pid in ran if pid not in watch.reports]
            # a plan the replanner published between the wait above and the SIGKILL may be
            # in flight: one reader (the simulator) has it, another (this watch) never
            # will -- the writer died. Only a plan made before the kill (its id: wall ms x
            # 1000 + counter) may be such a one; the simulator's own re-check accepted it.
            assert len(unseen) <= 1 and all(pid // 1000 <= wall_kill_ms for pid in unseen), \
                (unseen, wall_kill_ms)
            ran = [pid for pid in ran if pid not in unseen]
        for pid in ran:                                  # every executed plan was verified
            rep = watch.reports.get(pid)
            assert rep is not None and rep.valid and rep.safe and rep.total_risk <= 1e-4, pid
    finally:
        watch.close()
        group.stop()


def test_deactivated_estimator_holds_the_robot_and_activate_resumes(tmp_path, domain_id):
    """The lifecycle instead of a kill: risk_estimator deactivated mid-run refuses every
    request as "not active", the replanner has no certificate, so the robot holds and no
    plan is verified; the lifecycle manager leaves a deliberate deactivation alone (the
    node still answers); activate again and the loop resumes to the goal."""
    from density_planner_ros.nodes.lifecycle_manager import LifecycleClient
    wfile = _world_file(tmp_path)
    overrides = demo_overrides(load_world(wfile, load_system_config("car")), wfile)
    group = ProcessGroup(domain_id, tmp_path / "logs")
    watch = Watch(domain_id)
    lc = LifecycleClient(watch.node, wait=lambda f, t: watch.spin_until(f.done, t, group))
    try:
        for name in NODES:
            group.start(name, node_command(name, overrides[name]))
        group.start("lifecycle_manager", manager_command())
        assert watch.spin_until(lambda: len(watch.named("segment_done")) >= 1, 60, group), \
            "the loop never started moving"
        assert lc.change("risk_estimator", "deactivate", 10.0) == (True, "inactive")
        t_off = time.monotonic()
        assert watch.spin_until(lambda: any(t > t_off for t, _ in watch.named("holding")),
                                15, group), "the robot did not stop"
        t_hold = min(t for t, _ in watch.named("holding") if t > t_off)
        watch.spin_for(3.0)
        held = np.array([p for t, p in watch.odom if t > t_hold + 0.2])
        assert len(held) > 20 and np.ptp(held, axis=0).max() < 1e-9, "the robot moved"
        assert not [pid for pid, t in watch.plans.items() if t > t_off + 1.0], \
            "plans verified while the estimator was inactive"
        assert lc.state("risk_estimator", 5.0) == "inactive"     # the manager left it so
        assert lc.change("risk_estimator", "activate", 10.0) == (True, "active")
        assert watch.spin_until(lambda: _finished(watch) is not None, 90, group), \
            "the loop did not resume after activate"
        assert _finished(watch) == "goal_reached"
        for _, e in watch.events:                        # every executed plan was verified
            if e.get("event") in ("executing", "continued"):
                rep = watch.reports.get(e["plan_id"])
                assert rep is not None and rep.valid and rep.safe, e["plan_id"]
    finally:
        watch.close()
        codes = group.stop()
    assert all(c == 0 for c in codes.values()), codes
    log = (tmp_path / "logs" / "risk_estimator.log").read_text(errors="replace")
    assert "not active" in log          # the refused requests were answered, and said why
