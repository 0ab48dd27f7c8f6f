"""A real reference_planner process refuses what it cannot plan for:

* ``/plan_reference`` with ``segments`` 1,000,000 is refused at once with one line naming
  ``max_segments``, and the node answers the next request (it once started building the
  NLP: > 12 s, blocking the node);
* with periodic planning (``replan_period``) an unusable /scenario stops the planning
  instead of planning on against the previous world; a usable one resumes it.
"""
from __future__ import annotations

import math
import time

import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("density_planner_msgs")

from process_support import (DEEP, Probe, car_estimate, car_scenario,  # noqa: E402
                             diagnostics_by_node, one_line)

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402

from density_planner_msgs.msg import ReferenceTrajectory, Scenario  # noqa: E402
from density_planner_msgs.srv import PlanReference  # noqa: E402
from density_planner_ros.graph.processes import ProcessGroup, node_command  # noqa: E402
from density_planner_ros.nodes.common import LATCHED, STREAM  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402

WORLD = dict(obstacles=[(1.5, 0.6, 0.2)], goal=(3.0, 0.0), goal_tolerance=0.3)


@pytest.fixture
def planner(tmp_path, request, domain_id):
    params = {"system": "car", "segments": 4, **getattr(request, "param", {})}
    group = ProcessGroup(domain_id, tmp_path / "logs")
    proc = group.start("reference_planner", node_command("reference_planner", params))
    probe = Probe(domain_id, "planner_inputs")
    try:
        yield group, proc, probe
    finally:
        probe.close()
        codes = group.stop()
        assert codes["reference_planner"] == 0, proc.tail(30)
        assert "Traceback" not in proc.log.read_text(errors="replace")


def _diag(probe, group):
    diags: list = []
    sub = probe.node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, DEEP)
    assert probe.spin_until(lambda: bool(diags), 5.0, group)
    probe.node.destroy_subscription(sub)
    return diagnostics_by_node(diags)["reference_planner: planning"]


def test_plan_reference_refuses_absurd_segment_counts_at_once(planner):
    group, proc, probe = planner
    client = probe.node.create_client(PlanReference, "/plan_reference")
    assert probe.spin_until(client.service_is_ready, 60, group), proc.tail()
    from density_planner_ros.nodes import conversions as cv
    from density_planner_ros.core.world.geometry import Obstacle
    obstacles = cv.obstacles_to_msg([Obstacle((1.5, 0.6), 0.2)])
    big = PlanReference.Request(start=[0.0, 0.0, 0.0], goal=[3.0, 0.0], goal_tolerance=0.15,
                                obstacles=obstacles, segments=1_000_000)
    t0 = time.monotonic()
    future = client.call_async(big)
    probe.spin_until(future.done, 5.0, group)
    elapsed = time.monotonic() - t0
    resp = future.result() if future.done() else None
    print(f"segments 1,000,000: {None if resp is None else (resp.success, resp.message)} "
          f"after {elapsed:.2f} s")
    assert resp is not None, "no answer within 5 s"
    assert not resp.success and one_line(resp.message) and "max_segments" in resp.message
    assert elapsed < 2.0
    ok = probe.call(client, PlanReference.Request(start=[0.0, 0.0, 0.0], goal=[3.0, 0.0],
                                                  goal_tolerance=0.15, obstacles=obstacles,
                                                  segments=4), 30.0)
    assert ok.success, ok.message
    diag = _diag(probe, group)
    assert int(diag["refused_size"]) == 1 and float(diag["last_success_age_s"]) < 30, diag


@pytest.mark.parametrize("planner", [{"replan_period": 1.0, "plan_on_scenario": True}],
                         indirect=True)
def test_unusable_scenario_stops_planning_against_the_previous_world(planner):
    group, proc, probe = planner
    n = probe.node
    refs: list[tuple[float, ReferenceTrajectory]] = []
    n.create_subscription(ReferenceTrajectory, "/reference_trajectory",
                          lambda m: refs.append((time.monotonic(), m)), DEEP)
    pub_scenario = n.create_publisher(Scenario, "/scenario", LATCHED)
    pub_estimate = n.create_publisher(Odometry, "/state_estimate", STREAM)
    n.create_timer(0.2, lambda: pub_estimate.publish(car_estimate(n)))
    assert probe.spin_until(lambda: pub_scenario.get_subscription_count() > 0, 60, group)
    pub_scenario.publish(car_scenario(n, **WORLD))
    assert probe.spin_until(lambda: len(refs) >= 2, 30, group), proc.tail()
    pub_scenario.publish(car_scenario(n, obstacles=[(1.5, 0.0, 0.3), (2.0, 2.0, math.nan)],
                                      goal=(3.0, 0.0)))
    probe.spin_for(1.5)                 # a solve that started before it may still finish
    t_bad = time.monotonic()
    probe.spin_for(3.5)
    stale = [m for t, m in refs if t > t_bad]
    print(f"references planned after the unusable scenario: {len(stale)} in 3.5 s")
    assert not stale
    diag = _diag(probe, group)
    assert diag["world"] == "unusable" and int(diag["refused_scenario"]) >= 1, diag
    pub_scenario.publish(car_scenario(n, **WORLD))
    t_good = time.monotonic()
    assert probe.spin_until(lambda: any(t > t_good for t, _ in refs), 30, group)
