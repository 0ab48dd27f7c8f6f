"""risk_estimator as a managed node, over DDS with a real process: its lifecycle
transitions driven through the standard services (lifecycle_msgs), as the bringup's
lifecycle_manager drives them. Unconfigured: nothing advertised; configure -> inactive;
activate -> serves (service and topic); deactivate -> every request refused as invalid
with the reason, no topic reports; activate again -> serves, and judges the reference that
arrived while inactive; cleanup -> unconfigured, the service gone. (A failing configure:
test/reliability/test_files.py, bad checkpoints.)"""
from __future__ import annotations

import re

import numpy as np

from density_planner_msgs.msg import ReferenceTrajectory, RiskReport, Scenario
from density_planner_msgs.srv import EstimateRisk
from density_planner_ros.graph.processes import node_command
from density_planner_ros.core.model.config import load_system_config
from density_planner_ros.core.model.systems import TrackingSystem
from density_planner_ros.core.world.demo_worlds import default_world_path, load_world
from density_planner_ros.nodes import conversions as cv
from density_planner_ros.graph import interfaces as ifc
from density_planner_ros.nodes.common import qos_of
from density_planner_ros.nodes.lifecycle_manager import LifecycleClient

NODE = "risk_estimator"


def test_risk_estimator_lifecycle_transitions(processes, probe):
    cfg = load_system_config("car")
    world = load_world(default_world_path("car"), cfg)
    controls = np.array([[0.8, 0.1], [0.8, -0.1]])
    states = TrackingSystem(cfg).reference_rollout(np.asarray(world.start, float), controls, 50)
    n = probe.node
    reports: list[RiskReport] = []
    n.create_subscription(RiskReport, ifc.RISK_REPORT.name, reports.append,
                          qos_of(ifc.RISK_REPORT))
    pub_ref = n.create_publisher(ReferenceTrajectory, ifc.REFERENCE_TRAJECTORY.name,
                                 qos_of(ifc.REFERENCE_TRAJECTORY))
    pub_world = n.create_publisher(Scenario, ifc.SCENARIO.name, qos_of(ifc.SCENARIO))
    pub_world.publish(cv.world_to_msg(world, n.get_clock().now().to_msg()))
    client = n.create_client(EstimateRisk, ifc.ESTIMATE_RISK.name)
    lc = LifecycleClient(n, wait=lambda f, t: probe.spin_until(f.done, t, processes))

    def request(plan_id: int) -> RiskReport:
        req = EstimateRisk.Request(
            trajectory=cv.trajectory_to_msg(cfg, states, controls, 50, plan_id=plan_id,
                                            frame_id="map"),
            obstacles=cv.obstacles_to_msg(world.obstacles), use_obstacles=True)
        return probe.call(client, req, 30.0).report

    def reference(plan_id: int) -> None:
        pub_ref.publish(cv.trajectory_to_msg(cfg, states, controls, 50, plan_id=plan_id,
                                             stamp=n.get_clock().now().to_msg(),
                                             frame_id="map"))

    def reported(plan_id: int, timeout: float) -> RiskReport | None:
        probe.spin_until(lambda: any(r.plan_id == plan_id for r in reports), timeout,
                         processes)
        return next((r for r in reports if r.plan_id == plan_id), None)

    proc = processes.start(NODE, node_command(NODE, {"system": "car"}))
    assert lc.state(NODE, 60.0) == "unconfigured", proc.tail()
    probe.spin_for(0.5)
    assert not client.service_is_ready()           # nothing advertised before activate

    assert lc.change(NODE, "configure", 60.0) == (True, "inactive")
    probe.spin_for(0.5)
    assert not client.service_is_ready()
    assert lc.change(NODE, "activate", 10.0) == (True, "active")
    assert client.wait_for_service(timeout_sec=10.0)
    served = request(1)
    assert served.valid and served.plan_id == 1 and len(served.segments) == 2, served.reason
    reference(2)
    assert (r := reported(2, 20.0)) is not None and r.valid, r

    assert lc.change(NODE, "deactivate", 10.0) == (True, "inactive")
    refused = request(3)
    assert not refused.valid and not refused.safe and refused.plan_id == 3
    assert "not active" in refused.reason and "inactive" in refused.reason, refused.reason
    reference(4)                                   # no report while inactive
    assert reported(4, 2.0) is None, "a report was published while inactive"

    assert lc.change(NODE, "activate", 10.0) == (True, "active")
    again = request(5)
    assert again.valid and again.plan_id == 5, again.reason
    assert again.total_risk == served.total_risk     # the same model, the same answer
    # the reference that came while inactive is judged on activation
    assert (r := reported(4, 20.0)) is not None and r.valid, r

    assert lc.change(NODE, "deactivate", 10.0) == (True, "inactive")
    assert lc.change(NODE, "cleanup", 10.0) == (True, "unconfigured")
    assert probe.spin_until(lambda: not client.service_is_ready(), 5.0), "service kept"
    assert proc.alive()
    log = proc.log.read_text(errors="replace")
    assert "Traceback" not in log, log


def test_a_lost_lifecycle_reply_costs_seconds_not_the_timeout(probe, domain_id):
    """A server can lose a reply: one that answers before DDS has matched the client's
    reply reader drops it ("failed to send response (timeout)", seen in CI, where the
    manager then waited its whole 120 s transition timeout and the closed loop never came
    up). Here a real managed-node stand-in never answers the first get_state and never
    answers change_state, though it makes the transition: the client asks get_state again
    and takes the goal state as the transition's answer, within seconds."""
    import threading
    import time

    import rclpy
    from lifecycle_msgs.srv import ChangeState, GetState
    from rclpy.callback_groups import ReentrantCallbackGroup
    from rclpy.executors import MultiThreadedExecutor

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    node = rclpy.create_node("stand_in", context=ctx)
    release = threading.Event()                  # set at the end: the lost replies go out late
    label, asked = ["unconfigured"], {"get_state": 0, "change_state": 0}

    def get_state(_req, resp):
        asked["get_state"] += 1
        if asked["get_state"] == 1:
            release.wait()
        resp.current_state.label = label[0]
        return resp

    def change_state(_req, resp):
        asked["change_state"] += 1
        label[0] = "inactive"
        release.wait()
        resp.success = True
        return resp

    group = ReentrantCallbackGroup()
    node.create_service(GetState, "stand_in/get_state", get_state, callback_group=group)
    node.create_service(ChangeState, "stand_in/change_state", change_state,
                        callback_group=group)
    executor = MultiThreadedExecutor(num_threads=4, context=ctx)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        lc = LifecycleClient(probe.node, wait=lambda f, t: probe.spin_until(f.done, t))
        t0 = time.monotonic()
        assert lc.state("stand_in", 60.0) == "unconfigured"
        took = time.monotonic() - t0
        assert asked["get_state"] == 2 and took < 4 * lc.RESEND, (asked, took)
        t0 = time.monotonic()
        assert lc.change("stand_in", "configure", 60.0) == (True, "inactive")
        took = time.monotonic() - t0
        assert asked["change_state"] == 1 and took < 4 * lc.RESEND, (asked, took)
    finally:
        release.set()                            # the held callbacks return and reply
        executor.shutdown(timeout_sec=5.0)
        spinner.join(timeout=5.0)
        node.destroy_node()
        ctx.try_shutdown()


def test_a_killed_estimator_restarted_at_once_is_brought_up_within_two_checks(processes,
                                                                              probe):
    """SIGKILL, and the estimator started again within 1 s: its new process answers
    get_state before any check of the manager went unanswered (a lease keeps the old server
    in the graph). The manager tells the restart by the new server's identity and starts
    bringing the node up within 2 x check_period of its first answer, and the node is active
    again. How long its configure takes after that (torch and the network's warm-up: over
    4 s with two busy loops on the machine) is the node's, not the manager's: the test waits
    for it generously."""
    import os
    import signal
    import time

    from density_planner_ros.graph.processes import LIFECYCLE_MANAGER

    check_period = 2.0
    lc = LifecycleClient(probe.node, wait=lambda f, t: probe.spin_until(f.done, t, processes))
    command = node_command(NODE, {"system": "car"})
    proc = processes.start(NODE, command)
    manager = processes.start(LIFECYCLE_MANAGER, node_command(
        LIFECYCLE_MANAGER, {"node_names": [NODE], "check_period": check_period}))
    assert probe.spin_until(lambda: lc.state(NODE, 5.0) == "active", 120.0), proc.tail()
    # The node turns active before the manager has its activate reply: kill only once the
    # manager's bring-up is over, so what follows is the watch's restart, not the bring-up's.
    assert probe.spin_until(lambda: "managed nodes active" in manager.log.read_text(
        errors="replace"), 60.0), manager.tail()
    os.killpg(proc.popen.pid, signal.SIGKILL)
    proc.popen.wait(timeout=5)
    t_kill = time.monotonic()
    processes.procs.remove(proc)
    proc = processes.start(NODE, command)
    assert time.monotonic() - t_kill < 1.0
    assert lc.state(NODE, 60.0) is not None, proc.tail()     # the new process answers
    answered = time.time()             # the manager's log stamps are this clock's (no sim time)
    noticed = re.compile(rf"\[INFO\] \[(\d+\.\d+)\] \[lifecycle_manager\]: {NODE} restarted "
                         r"\(a new process.*bringing it up")
    assert probe.spin_until(lambda: noticed.search(manager.log.read_text(errors="replace")),
                            60.0), manager.tail()
    stamp = float(noticed.search(manager.log.read_text(errors="replace")).group(1))
    assert stamp - answered <= 2 * check_period, (stamp - answered, manager.tail())
    assert probe.spin_until(lambda: lc.state(NODE, 1.0) == "active", 60.0), (
        lc.state(NODE, 1.0), manager.tail(), proc.tail(40))
    assert manager.alive() and proc.alive()
