"""Load: /reference_trajectory at 50 Hz for 20 s into a real risk_estimator process.

The estimator checks latest-first (keep-last 1: what it cannot keep up with is dropped by
DDS and counted from the publisher's sequence numbers), its memory stays flat, the plan it
reports on is never old, and /diagnostics says so. The test is bounded: 1,000 messages,
then it stops by itself (memory may grow by 40 MB in all, 40 kB per message).
"""
from __future__ import annotations

import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("density_planner_msgs")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402

from density_planner_msgs.msg import ReferenceTrajectory, RiskReport, Scenario  # noqa: E402
from density_planner_msgs.srv import EstimateRisk  # noqa: E402
from density_planner_ros.graph.processes import (ProcessGroup, manager_command, node_command)  # noqa: E402
from density_planner_ros.core.model.config import load_system_config  # noqa: E402
from density_planner_ros.core.model.systems import TrackingSystem  # noqa: E402
from density_planner_ros.core.world.demo_worlds import default_world_path, load_world  # noqa: E402
from density_planner_ros.nodes import conversions as cv  # noqa: E402
from density_planner_ros.nodes.common import LATCHED, REPORT  # noqa: E402

from ros_watch import Watch  # noqa: E402  (test/reliability/ros_watch.py)

RATE_HZ, DURATION_S = 50.0, 20.0


def _rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise AssertionError("no VmRSS")


def test_fifty_hertz_references_are_checked_latest_first_with_flat_memory(tmp_path, domain_id):
    config = load_system_config("car")
    world = load_world(default_world_path("car"), config)
    tracker = TrackingSystem(config)
    group = ProcessGroup(domain_id, tmp_path / "logs")
    watch = Watch(domain_id)
    n = watch.node
    reports: list[tuple[float, RiskReport]] = []
    diags: list[dict[str, str]] = []
    n.create_subscription(RiskReport, "/risk_report",
                          lambda m: reports.append((time.monotonic(), m)), REPORT)
    # the risk_estimator's statuses only (the lifecycle manager reports on /diagnostics too)
    n.create_subscription(DiagnosticArray, "/diagnostics",
                          lambda m: diags.extend({kv.key: kv.value for kv in s.values}
                                                 for s in m.status
                                                 if "risk_estimator" in s.name), REPORT)
    pub_scenario = n.create_publisher(Scenario, "/scenario", LATCHED)
    pub_ref = n.create_publisher(ReferenceTrajectory, "/reference_trajectory", LATCHED)
    try:
        proc = group.start("risk_estimator", node_command(
            "risk_estimator", {"system": "car", "marker_samples": 300}))
        group.start("lifecycle_manager", manager_command())     # configure, activate
        client = n.create_client(EstimateRisk, "/estimate_risk")
        assert watch.spin_until(client.service_is_ready, 60), "estimator never became ready"
        pub_scenario.publish(cv.world_to_msg(world, n.get_clock().now().to_msg()))
        watch.spin_for(1.0)
        rss_start = _rss_mb(proc.popen.pid)
        rng = np.random.default_rng(0)
        sent: dict[int, float] = {}
        period = 1.0 / RATE_HZ
        t0 = time.monotonic()
        k = 0
        while k < int(RATE_HZ * DURATION_S):
            if time.monotonic() < t0 + k * period:
                watch.executor.spin_once(timeout_sec=max(0.0, t0 + k * period - time.monotonic()))
                continue
            k += 1
            controls = np.column_stack([rng.uniform(0.8, 1.0, 8), rng.uniform(-0.05, 0.05, 8)])
            states = tracker.reference_rollout(world.start, controls, 50)
            msg = cv.trajectory_to_msg(config, states, controls, 50, k,
                                       n.get_clock().now().to_msg(), "map")
            pub_ref.publish(msg)
            sent[k] = time.monotonic()
            assert proc.alive(), proc.tail()
        t_end = time.monotonic()
        watch.spin_for(3.0)                                  # the last one and a diagnostics
        rss_end = _rss_mb(proc.popen.pid)
    finally:
        watch.close()
        codes = group.stop()

    elapsed = t_end - t0
    assert elapsed < DURATION_S * 1.3, f"publishing fell behind: {elapsed:.1f} s"
    ids = [r.plan_id for _, r in reports]
    # it answers all along (how many it checks is its speed on this machine: a benchmark's)
    t_reports = np.array([t for t, _ in reports]) - t0
    windows = np.histogram(t_reports, bins=6, range=(0.0, elapsed))[0]
    assert len(ids) >= 20 and windows.min() > 0, (len(ids), windows)
    assert ids == sorted(ids) and len(set(ids)) == len(ids), "not latest-first"
    assert all(r.valid for _, r in reports), {r.reason for _, r in reports if not r.valid}
    last = diags[-1]
    # latest-first: a report is on a plan at most about two checks old (one being checked
    # when it arrived, then its own), whatever a check costs on this machine
    check_s = float(last["latency_median_s"])
    ages = np.array([t - sent[r.plan_id] for t, r in reports])
    assert np.median(ages) < 2.5 * check_s + 0.3 and ages.max() < 6.0 * check_s + 1.0, (
        np.median(ages), ages.max(), check_s)
    processed, skipped = int(last["references_processed"]), int(last["references_skipped"])
    received = int(last["references_received"])
    # nothing lost from the accounting: every reference was either checked or counted as
    # skipped (this test's own keep-last-1 /risk_report subscription may miss a few reports)
    assert received == processed and 0.8 * processed <= len(ids) <= processed, (last, len(ids))
    assert processed + skipped == len(sent), (processed, skipped, len(sent))
    assert skipped > 0                                     # 50 Hz is more than it can check
    assert float(last["plan_age_max_s"]) < 6.0 * check_s + 1.0 and check_s > 0
    assert last["model"] and float(last["rss_mb"]) > 0
    assert rss_end - rss_start < 40.0, (rss_start, rss_end)   # flat, not growing per message
    assert codes["risk_estimator"] == 0                    # clean SIGINT after the load
    print(f"load: {len(sent)} references in {elapsed:.1f} s, {processed} checked, {skipped} "
          f"skipped, plan age median {np.median(ages) * 1e3:.0f} ms max {ages.max() * 1e3:.0f} "
          f"ms, check latency median {float(last['latency_median_s']) * 1e3:.0f} ms, RSS "
          f"{rss_start:.0f} -> {rss_end:.0f} MB")
