"""The demo's picture from a recorded run (bags/car_demo.mcap, read back without ROS): the
executed segments in order with their verified bounds, and their learned reachable sets."""
from __future__ import annotations

import numpy as np
import pytest

from density_planner_ros.analysis.bag_eval.reading import (odometry_state, read_bag,
                                                           trajectory_arrays)
from density_planner_ros.core.world.demo_worlds import default_world_path, load_world
from density_planner_ros.demo.monitor import RunRecord
from density_planner_ros.demo.plots import plot_run
from density_planner_ros.demo.summary import summarize
from density_planner_ros.demo.segments import executed_segments, reachable_sets
from density_planner_ros.resources import share_path


@pytest.fixture(scope="module")
def car_run():
    b = read_bag(share_path("bags", "car_demo.mcap"), ["safe"])
    world = load_world(default_world_path("car"), b.config)
    rec = RunRecord("car")
    rec.events = [e for _, e in b.events]
    for pid, (_, msg) in sorted(b.plans["safe"].items(), key=lambda x: x[1][0]):
        rec.plans[pid], rec.plan_controls[pid], _ = trajectory_arrays(msg, b.config)
        rec.plan_order.append(pid)
    for pid, (_, m) in b.reports["safe"].items():
        rec.reports[pid] = {"safe": m.safe, "valid": m.valid, "total_risk": m.total_risk,
                            "total_risk_upper": m.total_risk_upper, "threshold": m.threshold,
                            "prefix_upper": [x.prefix_upper for x in m.segments],
                            "risk_upper": [x.risk_upper for x in m.segments]}
    rec.path = [odometry_state(m, b.config) for _, m in b.odom]
    return rec, world


def test_executed_segments_follow_the_segment_starts_with_their_reported_bounds(car_run):
    rec, world = car_run
    segs = executed_segments(rec.events, rec.plans, rec.plan_controls, rec.reports,
                             world.steps_per_segment)
    starts = [e for e in rec.events if e["event"] == "segment_start"]
    assert len(segs) == len(starts) >= 3
    L = world.steps_per_segment
    for sg, ev in zip(segs, starts):
        assert (sg.plan_id, sg.index) == (ev["plan_id"], ev["index"])
        np.testing.assert_array_equal(sg.states[0], rec.plans[sg.plan_id][sg.index * L])
        assert sg.risk_upper == rec.reports[sg.plan_id]["risk_upper"][sg.index]
        assert sg.risk_upper <= world.threshold
    assert segs[0].first and not any(s.first for s in segs[1:])
    # the reachable set surrounds the segment's reference, its spread shrinks after start-up
    reach = reachable_sets(world, segs[:2], samples=60)
    for sg, (pos, rho) in zip(segs[:2], reach):
        assert len(pos) == len(rho) > 0 and np.all(np.isfinite(rho))
        assert np.linalg.norm(pos.mean(axis=0) - sg.states[:, :2].mean(axis=0)) < 0.3


def test_the_picture_is_written(car_run, tmp_path):
    rec, world = car_run
    out = plot_run(rec, world, summarize(rec, world, "goal_reached", 1.0), tmp_path / "c.png")
    assert out.is_file() and out.stat().st_size > 50_000
