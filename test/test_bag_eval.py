"""density-planner bag-eval: recomputing recorded plans' risks offline, and the shipped bags.

A synthetic run is written with the nodes' own message conversions (what the simulator,
the risk estimator and the replanner publish) around plans with a non-zero risk, so the
comparison is not trivially 0 == 0; the shipped demo runs in bags/ must reproduce their
online reports and be small, complete, decodable ROS 2 MCAP files.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from density_planner_ros.bag import BagReader, BagWriter
from density_planner_ros.bag import qos as qosmod
from density_planner_ros.analysis.bag_eval import evaluate_bag, write_outputs
from density_planner_ros.core.executive.odometry import odometry_uncertainty
from density_planner_ros.core.model.config import load_system_config

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted((ROOT / "bags").glob("*_demo.mcap"))  # the shipped runs, not a demo's last run


def _online_report(cv, config, flow, estimator, traj, estimate, obstacles, threshold):
    """What risk_estimator publishes on /risk_report for a /reference_trajectory."""
    from density_planner_ros.core.world.scenario import build_scenario
    states, controls, L = cv.trajectory_from_msg(traj, config)
    unc = cv.uncertainty_from_odometry(estimate, config)
    scen = build_scenario(config, states[0], controls, L, list(obstacles),
                          initial_std=list(unc.std),
                          disturbance_bounds=list(unc.disturbance_bounds),
                          threshold=threshold, horizon=flow.horizon)
    return cv.risk_result_to_msg(estimator.estimate(scen, flow), traj.plan_id, traj.header.stamp)


@pytest.fixture(scope="module")
def synthetic_bag(tmp_path_factory):
    pytest.importorskip("rclpy")
    pytest.importorskip("density_planner_msgs")
    from rclpy.serialization import serialize_message

    from density_planner_msgs.msg import SimEvent
    from density_planner_ros.core.density.flow import make_flow
    from density_planner_ros.core.risk import DEFAULT_ESTIMATOR, make_estimator
    from density_planner_ros.core.world.scenario import load_scenario
    from density_planner_ros.core.model.systems import TrackingSystem
    from density_planner_ros.core.world.demo_worlds import build_world
    from density_planner_ros.nodes import conversions as cv

    sc = load_scenario(ROOT / "config" / "scenarios" / "car_curve_two.yaml")
    config = sc.config
    flow = make_flow("network", config)
    est = make_estimator(DEFAULT_ESTIMATOR, samples=1000, seed=0)
    world = build_world(config, sc.start, [3.0, 0.0], 0.3, list(sc.obstacles))
    tracker = TrackingSystem(config)
    path = tmp_path_factory.mktemp("bag_eval") / "synthetic.mcap"
    latched = [qosmod.profile(durability="transient_local", depth=1)]
    t = 1_700_000_000_000_000_000
    online = []
    with BagWriter(path) as w:
        for topic, typ, q in (("/scenario", "density_planner_msgs/msg/Scenario", latched),
                              ("/state_estimate", "nav_msgs/msg/Odometry", None),
                              ("/odom", "nav_msgs/msg/Odometry", None),
                              ("/reference_trajectory",
                               "density_planner_msgs/msg/ReferenceTrajectory", latched),
                              ("/risk_report", "density_planner_msgs/msg/RiskReport", None),
                              ("/safe_trajectory", "density_planner_msgs/msg/ReferenceTrajectory",
                               latched),
                              ("/safe_risk_report", "density_planner_msgs/msg/RiskReport", latched),
                              ("/sim_events", "density_planner_msgs/msg/SimEvent", latched)):
            w.add_topic(topic, typ, qos=q or [qosmod.profile()])
        w.write("/scenario", serialize_message(cv.world_to_msg(world, cv.ns_to_stamp(t))), t)
        for k, (scale, kind) in enumerate(((1.0, "reference"), (0.9, "safe"), (1.2, "safe"))):
            t += 500_000_000
            start = np.asarray(sc.start, dtype=float)
            std = np.asarray(config.initial_std) * scale
            from density_planner_ros.core.model.uncertainty import InitialUncertainty
            unc = InitialUncertainty(tuple(std), tuple(config.disturbance_bounds))
            estimate = cv.state_to_odometry(config, start, unc, stamp=cv.ns_to_stamp(t))
            w.write("/state_estimate", serialize_message(estimate), t)
            # the hold the plan is made for: its estimate, identified
            hold = SimEvent(event=SimEvent.HOLDING, hold_id=k + 1, estimate_id=100 + k,
                            estimate=estimate, reason="no plan")
            hold.header = estimate.header
            w.write("/sim_events", serialize_message(hold), t + 1)
            w.write("/odom", serialize_message(cv.state_to_odometry(config, start,
                                                                    stamp=cv.ns_to_stamp(t))), t)
            # the plan: the scenario's controls from the estimate, rotated with it
            states = tracker.reference_rollout(start, sc.controls, sc.steps_per_segment)
            traj = cv.trajectory_to_msg(config, states, sc.controls, sc.steps_per_segment,
                                        1000 + k, cv.ns_to_stamp(t + 1000),
                                        planned_from=100 + k)
            rep = _online_report(cv, config, flow, est, traj, estimate, sc.obstacles, 1e-4)
            assert rep.valid and rep.total_risk > 0
            online.append(rep.total_risk)
            plan_topic, rep_topic = ("/reference_trajectory", "/risk_report") if \
                kind == "reference" else ("/safe_trajectory", "/safe_risk_report")
            w.write(plan_topic, serialize_message(traj), t + 2000)
            w.write(rep_topic, serialize_message(rep), t + 3000)
            if kind == "safe":
                w.write("/sim_events", serialize_message(SimEvent(
                    event=SimEvent.EXECUTING, hold_id=k + 1, plan_id=1000 + k,
                    planned_from=100 + k, segments=1, plan_segments=1)), t + 4000)
    return path, online


def test_bag_eval_reproduces_nonzero_online_risks(synthetic_bag, tmp_path):
    path, online = synthetic_bag
    ev = evaluate_bag(path)
    assert [p.kind for p in ev.plans] == ["reference", "safe", "safe"]
    assert [p.online_risk for p in ev.plans] == online
    for p in ev.plans:
        assert p.valid and p.risk > 0 and p.uncertainty_source == "estimate at plan start"
        assert p.agree and p.same_decision, (p.risk, p.online_risk)
        assert p.rel_diff < 1e-6          # same estimator, samples, seed: the same computation
    assert [p.executed for p in ev.plans] == [False, True, True]
    # the uncertainty came from the covariance (scaled per plan), not from the defaults
    cfg = load_system_config("car")
    assert ev.plans[1].initial_std == pytest.approx(list(np.asarray(cfg.initial_std) * 0.9))
    # another estimator: a statistical comparison (plain Monte Carlo through the same flow):
    # the same decisions, and the same magnitude where Monte Carlo can see the risk at all
    # (40,000 samples: without a hit Monte Carlo bounds the risk by 3 / n only, under
    # gamma = 1e-4 from 30,000 on; its verdict is decided on that bound as online)
    ev2 = evaluate_bag(path, estimator="monte_carlo", samples=40000, rtol=0.5, kinds=["safe"])
    assert all(p.valid and p.same_decision for p in ev2.plans), ev2.table()
    big = max(ev2.plans, key=lambda p: p.online_risk)
    assert big.online_risk > 1e-2 and big.agree, ev2.table()
    files = write_outputs(ev, tmp_path)
    assert Path(files["png"]).stat().st_size > 10_000
    data = json.loads(Path(files["json"]).read_text())
    assert data["summary"]["all_agree"] and len(data["plans"]) == 3


def test_duck_typed_uncertainty_matches_the_nodes_conversion():
    pytest.importorskip("density_planner_msgs")
    from density_planner_ros.core.model.uncertainty import InitialUncertainty
    from density_planner_ros.nodes import conversions as cv
    rng = np.random.default_rng(0)
    for system in ("car", "hovercraft"):
        cfg = load_system_config(system)
        for _ in range(5):
            q = rng.normal(size=cfg.state_dim)
            unc = InitialUncertainty(tuple(rng.uniform(0.01, 0.2, cfg.error_dim)),
                                     tuple(rng.uniform(0.0, 0.1, cfg.disturbance_dim)))
            msg = cv.state_to_odometry(cfg, q, unc)
            mine, theirs = odometry_uncertainty(msg, cfg), cv.uncertainty_from_odometry(msg, cfg)
            assert mine.std == pytest.approx(theirs.std, rel=1e-9)
            assert mine.disturbance_bounds == pytest.approx(theirs.disturbance_bounds, rel=1e-9)


@pytest.mark.skipif(not SHIPPED, reason="no shipped bags in bags/")
@pytest.mark.parametrize("bag", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_bag_is_small_complete_and_reproduces_its_online_risks(bag, tmp_path):
    assert bag.stat().st_size <= 5 * 1024 * 1024
    r = BagReader(bag)
    assert r.complete and r.profile == "ros2"
    for t in ("/scenario", "/odom", "/state_estimate", "/safe_trajectory", "/safe_risk_report",
              "/sim_events"):
        assert r.topics[t].message_count > 0, t
    n = sum(1 for _ in r.decoded())          # every message, from the file's schema text
    assert n == r.message_count
    rosbags = pytest.importorskip("rosbags")  # noqa: F841 - and with rosbags' rosbag2 reader
    from rosbags.rosbag2.storage_mcap import McapReader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    mr = McapReader(bag)
    mr.open()
    try:
        ts = get_typestore(Stores.EMPTY)
        for c in mr.connections:
            ts.register(get_types_from_msg(c.msgdef.data, c.msgtype))
        assert sum(1 for c, _, d in mr.messages(mr.connections)
                   if ts.deserialize_cdr(d, c.msgtype) is not None) == n
    finally:
        mr.close()
    ev = evaluate_bag(bag)
    assert ev.run["goal_reached"] and not ev.run["collision"]
    safe = [p for p in ev.plans if p.kind == "safe"]
    assert safe and all(p.valid and p.agree and p.same_decision for p in safe)
    assert all(p.online_risk <= p.threshold for p in safe if p.executed)
    # the certified plans are reproduced exactly (above); a /reference_trajectory judged on
    # the topic path used whichever estimate the node held when it arrived, which the bag's
    # order pins down only to a message or two: the same verdict, the number within 5 %
    compared = [p for p in ev.plans if p.agree is not None]
    assert compared and all(p.same_decision for p in compared), ev.table()
    assert all(p.agree or (p.rel_diff is not None and p.rel_diff < 0.05) for p in compared), \
        ev.table()
    assert math.isfinite(ev.run["min_clearance_m"]) and ev.run["min_clearance_m"] > 0


def test_bag_eval_cli_writes_json_and_png(tmp_path, capsys):
    if not SHIPPED:
        pytest.skip("no shipped bags in bags/")
    from density_planner_ros.cli import main
    bag = SHIPPED[0]
    assert main(["bag-eval", str(bag), "--json", "--out", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    summ = out["summary"]
    assert summ["reproduced"] and summ["same_decision"] == summ["compared"] > 0
    assert Path(out["files"]["png"]).is_file()
    assert Path(out["files"]["json"]).is_file()
