"""A real simulator process is sent a
plan on /safe_trajectory and a RiskReport on /safe_risk_report by this test, as an outside
process could. It must check the report's plan id, segment count (== the plan's),
``valid``, ``safe`` and every running total (``prefix_upper``) against its threshold, the
plan's frame and age, before it moves; and never crash on a malformed report.

All seven malformed cases were once executed, and the second one killed the process
(IndexError in the timer). The cases whose plan must not run share one simulator process
of the module (each with a plan id of its own: a simulator that refused plans still
refuses the next, and has executed nothing when the module ends); the certified plan gets
a process of its own. ``execute_segments`` 0 (the whole certified plan runs), no
re-localisation (the hold's estimate stays the one a plan is made from); the robot holds
at the default car world's start.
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


class Simulator:
    """A simulator process holding at the car world's start, and the test side that sends
    it plans and reports and watches its events and diagnostics."""

    def __init__(self, domain_id: int, logs):
        self.group = ProcessGroup(domain_id, logs)
        self.proc = self.group.start("simulator", node_command("simulator", {
            "system": "car", "execute_segments": 0, "relocalize_after": 0.0}))
        self.probe = Probe(domain_id, "simulator_inputs")
        n = self.probe.node
        self.events: list[dict] = []
        self.diags: list = []
        self.refused = 0
        cfg = car_config()
        n.create_subscription(SimEvent, "/sim_events",
                              lambda m: self.events.append(cv.sim_event_to_dict(m, cfg)), EVENTS)
        n.create_subscription(DiagnosticArray, "/diagnostics", self.diags.append, DEEP)
        self.pub_plan = n.create_publisher(ReferenceTrajectory, "/safe_trajectory", LATCHED)
        self.pub_report = n.create_publisher(RiskReport, "/safe_risk_report", LATCHED)
        assert self.probe.spin_until(lambda: any(e["event"] == "holding" for e in self.events),
                                     60, self.group), self.proc.tail()
        assert self.probe.spin_until(lambda: self.pub_plan.get_subscription_count() > 0
                                     and self.pub_report.get_subscription_count() > 0, 20,
                                     self.group)

    def send(self, plan_id: int, plan_kw: dict, report_kw: dict, answered: bool = True
             ) -> dict | None:
        """Publish a plan and its report; the simulator's executing / plan_rejected event
        for it (None if it ignored the plan), after 3 s more in which a crash would show
        (and, for a plan that is not ``answered``, an answer would: the others come within
        a second)."""
        n = self.probe.node
        kw = dict(plan_kw)
        if kw.pop("stamp", None) == "1970":
            kw["stamp"] = epoch_stamp()
        hold = next(e for e in self.events if e["event"] == "holding")
        planned_from = kw.pop("planned_from", hold["estimate_id"])
        plan = car_plan(n, PLAN, plan_id=plan_id, **kw)
        plan.planned_from = planned_from            # made from the hold's estimate
        rep = report(plan_id, **report_kw)
        rep.header.stamp = now_stamp(n)
        self.pub_report.publish(rep)
        self.pub_plan.publish(plan)

        def outcome():
            return next((e for e in self.events if e.get("plan_id") == plan_id
                         and e["event"] in ("executing", "plan_rejected")), None)
        self.probe.spin_until(lambda: outcome() is not None or not self.proc.alive(),
                              10 if answered else 0)
        self.probe.spin_for(3.0)       # the simulator runs the plan (2 s): a crash shows here
        return outcome()

    def close(self) -> int:
        self.probe.close()
        return self.group.stop()["simulator"]


@pytest.fixture(scope="module")
def refusing(ros_domains, tmp_path_factory):
    """The module's simulator for the plans that must not run (module doc)."""
    with ros_domains.lease() as domain:
        sim = Simulator(domain, tmp_path_factory.mktemp("refusing") / "logs")
        try:
            yield sim
        finally:
            code = sim.close()
        assert not any(e["event"] in ("executing", "continued") for e in sim.events)
        assert code == 0
        assert "Traceback" not in sim.proc.log.read_text(errors="replace")


REFUSED = [c for c in CASES if c[3] != "executing"]


@pytest.mark.parametrize("case,plan_kw,report_kw,expected", REFUSED,
                         ids=[c[0] for c in REFUSED])
def test_simulator_refuses_or_ignores_a_plan_without_a_valid_certificate(
        refusing, case, plan_kw, report_kw, expected):
    sim = refusing
    plan_id = 4242 + [c[0] for c in CASES].index(case)
    got = sim.send(plan_id, plan_kw, report_kw, answered=expected is not None)
    print(f"{case}: {None if got is None else got['event']} "
          f"{'' if got is None else got.get('reason', '')!r}; alive {sim.proc.alive()}")
    assert sim.proc.alive(), sim.proc.tail(30)
    assert not any(e["event"] in ("executing", "continued") for e in sim.events)
    if expected is None:
        assert got is None, got
        return
    assert got is not None and got["event"] == expected, got
    assert one_line(got["reason"]), got
    sim.refused += 1
    sim.diags.clear()
    assert sim.probe.spin_until(lambda: bool(sim.diags), 5.0, sim.group)
    diag = diagnostics_by_node(sim.diags)["simulator: execution"]
    # every refusal so far is counted (the diagnostics of the next period at the latest)
    assert sim.probe.spin_until(lambda: int(diagnostics_by_node(sim.diags)[
        "simulator: execution"]["refused_total"]) >= sim.refused, 5.0, sim.group), diag
    assert diag["last_refusal"], diag


def test_simulator_executes_a_certified_plan(tmp_path, domain_id):
    _, plan_kw, report_kw, _ = next(c for c in CASES if c[3] == "executing")
    sim = Simulator(domain_id, tmp_path / "logs")
    try:
        got = sim.send(4242, plan_kw, report_kw)
        assert sim.proc.alive(), sim.proc.tail(30)
        assert got is not None and got["event"] == "executing", got
    finally:
        code = sim.close()
    assert code == 0
    assert "Traceback" not in sim.proc.log.read_text(errors="replace")
