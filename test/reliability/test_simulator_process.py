"""A real simulator process is sent a
plan on /safe_trajectory and a RiskReport on /safe_risk_report by this test, as an outside
process could. It must check the report's plan id, segment count (== the plan's),
``valid``, ``safe`` and every running total (``prefix_upper``) against its threshold, the
plan's frame and age, before it moves; and never crash on a malformed report.

All seven malformed cases were once executed, and the second one killed the process
(IndexError in the timer). One simulator process per case, on the test's own domain,
``execute_segments`` 0 (the whole certified plan runs); the robot holds at the default car
world's start.
"""
from __future__ import annotations

import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("density_planner_msgs")

from process_support import (DEEP, Probe, car_config, car_plan,  # noqa: E402
                             diagnostics_by_node, epoch_stamp, now_stamp, one_line)

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402

from density_planner_msgs.msg import (ReferenceTrajectory, RiskReport, SegmentRisk,  # noqa: E402
                                      SimEvent)
from density_planner_ros.graph.processes import ProcessGroup, node_command  # noqa: E402
from density_planner_ros.nodes import conversions as cv  # noqa: E402
from density_planner_ros.nodes.common import EVENTS, LATCHED  # noqa: E402

PLAN = [[0.5, 0.0]] * 2                # 1 m along x from the start; the first disc is at 2.5 m


def report(plan_id, n, *, safe=True, flags=True, prefix=None, threshold=1e-4, total=0.0):
    prefix = prefix or [0.0] * n
    return RiskReport(plan_id=plan_id, valid=True, safe=safe, threshold=threshold,
                      total_risk=total, total_risk_upper=total, invalid_segment=-1,
                      estimator="importance/network", confidence=0.95,
                      segments=[SegmentRisk(index=i, risk=0.0, risk_upper=prefix[i],
                                            prefix_upper=prefix[i], safe=flags,
                                            per_step=[0.0] * 50) for i in range(n)])


# (case, plan changes, report, expected: "executing" | "plan_rejected")
CASES = [
    ("unsafe report whose segment flags are true",
     {}, dict(n=2, safe=False), "plan_rejected"),
    ("report listing 5 segments for a 2-segment plan", {}, dict(n=5), "plan_rejected"),
    ("report listing 1 segment for a 2-segment plan", {}, dict(n=1), "plan_rejected"),
    ("report judged on a threshold of 1 (risk 0.5)",
     {}, dict(n=2, threshold=1.0, prefix=[0.25, 0.5], total=0.5), "plan_rejected"),
    ("safe report, segment 1's running total above the threshold",
     {}, dict(n=2, prefix=[0.0, 0.5]), "plan_rejected"),
    ("plan stamped in 1970", dict(stamp="1970"), dict(n=2), "plan_rejected"),
    ("plan in frame odom", dict(frame_id="odom"), dict(n=2), "plan_rejected"),
    ("a certified plan", {}, dict(n=2), "executing"),
    # planned from another estimate than the hold's (an older hold): dropped quietly
    ("a certified plan made from another estimate", dict(planned_from=1), dict(n=2), None),
]


@pytest.mark.parametrize("case,plan_kw,report_kw,expected", CASES, ids=[c[0] for c in CASES])
def test_simulator_moves_only_on_a_rechecked_certificate(tmp_path, domain_id, case, plan_kw,
                                                         report_kw, expected):
    group = ProcessGroup(domain_id, tmp_path / "logs")
    proc = group.start("simulator", node_command("simulator", {"system": "car",
                                                               "execute_segments": 0}))
    probe = Probe(domain_id, "simulator_inputs")
    n = probe.node
    events: list[dict] = []
    diags: list = []
    cfg = car_config()
    n.create_subscription(SimEvent, "/sim_events",
                          lambda m: events.append(cv.sim_event_to_dict(m, cfg)), EVENTS)
    n.create_subscription(DiagnosticArray, "/diagnostics", diags.append, DEEP)
    pub_plan = n.create_publisher(ReferenceTrajectory, "/safe_trajectory", LATCHED)
    pub_report = n.create_publisher(RiskReport, "/safe_risk_report", LATCHED)
    try:
        assert probe.spin_until(lambda: any(e["event"] == "holding" for e in events), 60,
                                group), proc.tail()
        assert probe.spin_until(lambda: pub_plan.get_subscription_count() > 0
                                and pub_report.get_subscription_count() > 0, 20, group)
        kw = dict(plan_kw)
        if kw.pop("stamp", None) == "1970":
            kw["stamp"] = epoch_stamp()
        hold = next(e for e in events if e["event"] == "holding")
        planned_from = kw.pop("planned_from", hold["estimate_id"])
        plan = car_plan(n, PLAN, plan_id=4242, **kw)
        plan.planned_from = planned_from            # made from the hold's estimate
        rep = report(4242, **report_kw)
        rep.header.stamp = now_stamp(n)
        pub_report.publish(rep)
        pub_plan.publish(plan)

        def outcome():
            return next((e for e in events if e.get("plan_id") == 4242
                         and e["event"] in ("executing", "plan_rejected")), None)
        probe.spin_until(lambda: outcome() is not None or not proc.alive(), 10)
        probe.spin_for(3.0)            # the simulator runs the plan (2 s): a crash shows here
        got = outcome()
        print(f"{case}: {None if got is None else got['event']} "
              f"{'' if got is None else got.get('reason', '')!r}; alive {proc.alive()}")
        assert proc.alive(), proc.tail(30)
        if expected is None:
            assert got is None and not any(e["event"] in ("executing", "continued")
                                           for e in events), got
        else:
            assert got is not None and got["event"] == expected, got
        if expected == "plan_rejected":
            assert one_line(got["reason"]), got
            assert not any(e["event"] in ("executing", "continued") for e in events)
            diags.clear()
            assert probe.spin_until(lambda: bool(diags), 5.0, group)
            diag = diagnostics_by_node(diags)["simulator: execution"]
            assert int(diag["refused_total"]) >= 1 and diag["last_refusal"], diag
    finally:
        probe.close()
        codes = group.stop()
    assert codes["simulator"] == 0
    assert "Traceback" not in proc.log.read_text(errors="replace")
