"""A reference through an obstacle is reported unsafe; Algorithm 1 over the services
then publishes a trajectory whose report is safe (all nodes in separate processes)."""
from __future__ import annotations

import numpy as np
import yaml
from visualization_msgs.msg import MarkerArray

from density_planner_msgs.msg import (ReferenceTrajectory, ReplanStatus, RiskReport, Scenario,
                                      SimEvent)
from density_planner_msgs.srv import EstimateRisk
from density_planner_ros.graph.processes import manager_command, node_command
from density_planner_ros.core.model.config import load_system_config
from density_planner_ros.core.executive.events import status_to_dict
from density_planner_ros.core.world.geometry import clearance
from density_planner_ros.core.model.systems import TrackingSystem
from density_planner_ros.nodes import conversions as cv
from density_planner_ros.nodes.common import EVENTS, LATCHED, REPORT

# One disc right on the straight line to the goal, reached in segment 1.
WORLD = {"description": "integration: a disc on the straight line", "system": "car",
         "start": [0.0, 0.0, 0.0], "goal": [5.0, 0.0], "goal_tolerance": 0.3, "segments": 6,
         "obstacles": [{"center": [2.0, 0.0], "radius": 0.3}]}


def test_unsafe_reference_is_repaired_into_a_verified_plan(processes, probe, tmp_path):
    cfg = load_system_config("car")
    world_file = tmp_path / "world.yaml"
    world_file.write_text(yaml.safe_dump(WORLD))
    common = {"system": "car"}
    processes.start("simulator", node_command("simulator", {**common, "world": str(world_file)}))
    processes.start("risk_estimator", node_command("risk_estimator", common))
    processes.start("lifecycle_manager", manager_command())     # configure, activate
    processes.start("reference_planner", node_command(
        "reference_planner", {**common, "plan_on_scenario": False, "segments": 6}))

    got: dict[str, list] = {"risk": [], "safe_report": [], "safe_traj": [], "status": [],
                            "scenario": [], "markers": [], "events": []}
    n = probe.node
    n.create_subscription(RiskReport, "/risk_report", got["risk"].append, REPORT)
    n.create_subscription(RiskReport, "/safe_risk_report", got["safe_report"].append, LATCHED)
    n.create_subscription(ReferenceTrajectory, "/safe_trajectory", got["safe_traj"].append, LATCHED)
    n.create_subscription(ReplanStatus, "/replanner/status", lambda m: got["status"].append(
        status_to_dict(m, cfg.state_dim)), EVENTS)
    n.create_subscription(SimEvent, "/sim_events", lambda m: got["events"].append(
        cv.sim_event_to_dict(m, cfg)), EVENTS)
    n.create_subscription(Scenario, "/scenario", got["scenario"].append, LATCHED)
    n.create_subscription(MarkerArray, "/risk_markers", got["markers"].append, REPORT)
    risk_client = n.create_client(EstimateRisk, "/estimate_risk")
    def hold():
        return next((e for e in got["events"] if e and e["event"] == "holding"), None)
    assert probe.spin_until(lambda: risk_client.service_is_ready() and got["scenario"]
                            and hold(), 60.0, processes), \
        "risk_estimator or simulator did not come up"

    # the naive reference: straight at constant speed, through the disc
    N, L = 6, 50
    controls = np.tile([5.0 / (N * L * cfg.dt), 0.0], (N, 1))
    states = TrackingSystem(cfg).reference_rollout(np.zeros(3), controls, L)
    assert clearance(states[:, :2], cv.world_from_msg(got["scenario"][0], cfg).obstacles).min() < 0
    # planned from the hold's estimate (the robot holds at the start): its estimate_id
    np.testing.assert_allclose(hold()["estimate"], states[0], atol=1e-12)
    ref = cv.trajectory_to_msg(cfg, states, controls, L, plan_id=123456, frame_id="map",
                               planned_from=hold()["estimate_id"])
    pub = n.create_publisher(ReferenceTrajectory, "/reference_trajectory", LATCHED)
    pub.publish(ref)

    def unsafe_report():
        return next((r for r in got["risk"] if r.plan_id == 123456 and r.valid), None)
    assert probe.spin_until(lambda: unsafe_report() is not None, 60.0, processes), \
        f"no valid /risk_report for the reference: {[(r.valid, r.reason) for r in got['risk']]}"
    rep = unsafe_report()
    assert not rep.safe and rep.total_risk > rep.threshold
    unsafe_segments = [s.index for s in rep.segments if not s.safe]
    assert unsafe_segments and min(unsafe_segments) >= 1      # segment 0 is clear of the disc

    # the markers of that report: obstacles, the reference by segment, the reachable set
    def full_markers():
        return any({"obstacles", "reference", "reachable"} <= {m.ns for m in ma.markers}
                   for ma in got["markers"])
    assert probe.spin_until(full_markers, 20.0, processes), \
        f"/risk_markers: {[sorted({m.ns for m in ma.markers}) for ma in got['markers']]}"
    # latched: a viewer that subscribes only now still gets that check's markers, the
    # reference red exactly where the report's running total is not certified
    late: list = []
    n.create_subscription(MarkerArray, "/risk_markers", late.append, LATCHED)
    assert probe.spin_until(lambda: bool(late), 10.0, processes), "risk_markers not latched"
    ref_markers = sorted((m for m in late[-1].markers if m.ns == "reference"),
                         key=lambda m: m.id)
    assert [m.color.r > 0.5 for m in ref_markers] == [not s.safe for s in rep.segments]
    # bad input is answered with an invalid report, and the node keeps serving
    bad = cv.trajectory_to_msg(cfg, states, controls, L, plan_id=99)
    bad.states = list(bad.states)[:-1]
    answer = probe.call(risk_client, EstimateRisk.Request(trajectory=bad), 30.0).report
    assert not answer.valid and not answer.safe and answer.plan_id == 99 and answer.reason

    # now Algorithm 1 runs over /estimate_risk and /plan_reference, from that reference
    # reference_wait: at its first hold the replanner waits this long for our latched
    # reference; the default 2 s was once too short for DDS to deliver it to a node started
    # this late (it then planned from scratch, and there was nothing to repair)
    processes.start("replanner", node_command("replanner", {**common, "segments": 6,
                                                            "reference_wait": 10.0}))
    def settled():
        gave_up = sum(s.get("event") == "infeasible" for s in got["status"]) >= 3
        planned = any(s.get("event") == "plan" for s in got["status"])
        return bool(got["safe_traj"] and got["safe_report"] and planned) or gave_up
    probe.spin_until(settled, 150.0, processes)
    assert got["safe_traj"] and got["safe_report"], \
        f"no verified plan; replanner status: {got['status']}"
    traj, report = got["safe_traj"][-1], got["safe_report"][-1]
    assert report.plan_id == traj.plan_id
    assert report.valid and report.safe and report.total_risk <= report.threshold == 1e-4
    assert len(report.segments) == N and all(s.safe for s in report.segments)
    status = next(s for s in got["status"] if s.get("plan_id") == traj.plan_id)
    assert status["used_reference"] and status["perturbed"], status   # it repaired our plan
    assert status["initial_plan_id"] == 123456 and traj.planned_from == ref.planned_from
    # the risk before the repair (our reference) and after
    assert status["first_unsafe_segment"] == min(unsafe_segments)
    assert status["initial_total_risk_upper"] > 1e-4 >= status["total_risk_upper"]
    s2, c2, _ = cv.trajectory_from_msg(traj, cfg)
    np.testing.assert_allclose(s2[0], states[0], atol=1e-6)            # from the robot's estimate
    # Algorithm 1 keeps the verified prefix of our reference and repairs from there on
    first = min(status["perturbed"])
    assert first <= min(unsafe_segments)
    np.testing.assert_array_equal(c2[:first], controls[:first])
    assert not np.allclose(c2[first], controls[first])
    assert clearance(s2[:, :2], cv.world_from_msg(got["scenario"][0], cfg).obstacles).min() > 0.1
    # an independent check through the service agrees
    again = probe.call(risk_client, EstimateRisk.Request(trajectory=traj), 60.0).report
    assert again.valid and again.safe, again.reason
