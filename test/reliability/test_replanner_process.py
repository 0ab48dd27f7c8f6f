"""A real replanner process whose world, state estimates, references and /sim_events come
from this test, and whose /estimate_risk and /plan_reference are served by this test (so
that a reply can be malformed on purpose and every call is counted).

* malformed /sim_events are ignored with a warning and counted; the worker stays alive and
  plans the next hold. With JSON events ``hold_id: "x"`` once killed the worker outside its
  guard; the events are typed (SimEvent) and what can still be wrong is checked: an
  unknown event constant, a hold without an estimate_id, a non-finite pose, a zero
  quaternion, an asymmetric covariance, another frame, a segment start without a plan, an
  estimate stamped in 1970.
* a reply of /estimate_risk is re-checked like the simulator re-checks a report (plan id,
  segment count, valid, safe, running totals, frame) before anything is published on
  /safe_trajectory: ``safe: false`` with bounds below the threshold, a reply for another
  plan id and a reply in another frame were once published.
* after an unusable /scenario the replanner does not plan (no service call) until a
  usable one arrives (it once planned against the previous world).

One replanner process per test, on the test's own domain.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("density_planner_msgs")

from process_support import (DEEP, Probe, car_estimate, car_plan,  # noqa: E402
                             car_scenario, diagnostics_by_node, epoch_stamp, now_stamp)

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402

from density_planner_msgs.msg import (ReferenceTrajectory, ReplanStatus, RiskReport,  # noqa: E402
                                      Scenario, SegmentRisk, SimEvent)
from density_planner_ros.core.executive.events import status_to_dict  # noqa: E402
from density_planner_msgs.srv import EstimateRisk, PlanReference  # noqa: E402
from density_planner_ros.graph.processes import ProcessGroup, node_command  # noqa: E402
from density_planner_ros.nodes.common import EVENTS, LATCHED, STREAM  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402

REFERENCE = [[1.0, 0.0]] * 2          # (0, 0) -> (2, 0): the goal
ESTIMATE_ID = 5151                     # every hold of this test is at the start
WORLD = dict(obstacles=[(5.0, 5.0, 0.2)], goal=(2.0, 0.0), goal_tolerance=0.3)
PARAMS = {"system": "car", "segments": 2, "max_attempts": 1, "reference_wait": 0.5,
          "continue_on_move": False, "retry_after": 600.0, "risk_timeout": 2.0,
          "plan_timeout": 2.0, "max_time": 10.0}


class FakeGraph:
    """The rest of the graph, in this test: world, estimates, events and both services."""

    def __init__(self, tmp, domain: int):
        self.group = ProcessGroup(domain, tmp / "logs")
        self.proc = self.group.start("replanner", node_command("replanner", PARAMS))
        self.probe = Probe(domain, "replanner_graph")
        try:
            self._connect()
        except BaseException:            # never leave the process behind
            self.close()
            raise

    def _connect(self):
        n = self.node = self.probe.node
        self.mode = "ok"
        self.risk_calls = self.plan_calls = 0
        self.plans: list[ReferenceTrajectory] = []
        self.status: list[dict] = []
        self.diags: list = []
        n.create_subscription(ReferenceTrajectory, "/safe_trajectory", self.plans.append, DEEP)
        n.create_subscription(ReplanStatus, "/replanner/status",
                              lambda m: self.status.append(status_to_dict(m)), EVENTS)
        n.create_subscription(DiagnosticArray, "/diagnostics", self.diags.append, DEEP)
        self.pub_scenario = n.create_publisher(Scenario, "/scenario", LATCHED)
        self.pub_estimate = n.create_publisher(Odometry, "/state_estimate", STREAM)
        self.pub_ref = n.create_publisher(ReferenceTrajectory, "/reference_trajectory", LATCHED)
        self.pub_events = n.create_publisher(SimEvent, "/sim_events", EVENTS)
        n.create_service(EstimateRisk, "/estimate_risk", self._estimate)
        n.create_service(PlanReference, "/plan_reference", self._plan)
        n.create_timer(0.1, lambda: self.pub_estimate.publish(car_estimate(n)))
        # (the replanner takes its estimates from the events, not from /state_estimate)
        pubs = (self.pub_scenario, self.pub_ref, self.pub_events)
        assert self.probe.spin_until(lambda: all(p.get_subscription_count() for p in pubs),
                                     60, self.group), self.proc.tail()
        self.pub_scenario.publish(car_scenario(n, **WORLD))
        ref = car_plan(n, REFERENCE, plan_id=77)
        ref.planned_from = ESTIMATE_ID                  # planned from the holds' estimate
        self.pub_ref.publish(ref)
        self.probe.spin_for(0.5)

    # -------------------------------------------------------------- the fake services
    def _estimate(self, req, resp):
        self.risk_calls += 1
        t = req.trajectory
        N = len(t.controls) // 2
        m = self.mode
        rep = RiskReport(plan_id=t.plan_id + (1 if m == "other plan id" else 0), valid=True,
                         safe=m != "safe false", threshold=1e-4, total_risk=0.0,
                         total_risk_upper=0.0, invalid_segment=-1, confidence=0.95,
                         estimator="importance/network", samples=1000, samples_used=1000)
        rep.header.stamp = now_stamp(self.node)
        rep.header.frame_id = "odom" if m == "frame odom" else t.header.frame_id
        rep.segments = [SegmentRisk(index=i, per_step=[0.0] * t.steps_per_segment, safe=True)
                        for i in range(N + (1 if m == "one segment more" else 0))]
        resp.report = rep
        return resp

    def _plan(self, req, resp):
        self.plan_calls += 1
        resp.success = False
        resp.message = "failed: not in this test"
        return resp

    # -------------------------------------------------------------- driving
    def hold(self, hid: int) -> None:
        self.send(holding(self.node, hid))

    def send(self, msg: SimEvent) -> None:
        self.pub_events.publish(msg)

    def run_of(self, hid: int):
        return next((s for s in self.status if s.get("hold_id") == hid
                     and s.get("event") in ("plan", "infeasible")), None)

    def wait_run(self, hid: int, timeout: float = 20.0):
        self.probe.spin_until(lambda: self.run_of(hid) is not None, timeout, self.group)
        return self.run_of(hid)

    def diagnostics(self) -> dict[str, str]:
        self.diags.clear()
        assert self.probe.spin_until(lambda: bool(self.diags), 5.0, self.group)
        return diagnostics_by_node(self.diags)["replanner: algorithm 1"]

    def close(self):
        self.probe.close()
        codes = self.group.stop()
        log = self.proc.log.read_text(errors="replace")
        return codes, log


@pytest.fixture
def graph(tmp_path, domain_id):
    g = FakeGraph(tmp_path, domain_id)
    try:
        yield g
    finally:
        codes, log = g.close()
        assert codes["replanner"] == 0, log[-3000:]
        assert "Traceback" not in log, log[-3000:]


# ----------------------------------------------------------------- malformed events
def holding(node, hid: int, **over) -> SimEvent:
    """A holding event at the start, its estimate the car's default uncertainty."""
    msg = SimEvent(event=SimEvent.HOLDING, hold_id=hid, estimate_id=ESTIMATE_ID,
                   reason="no plan")
    msg.header.stamp = now_stamp(node)
    msg.header.frame_id = "map"
    msg.estimate = car_estimate(node)
    for k, v in over.items():
        setattr(msg, k, v)
    return msg


def _malformed(node) -> list[SimEvent]:
    out = [SimEvent(), SimEvent(event=200, hold_id=3), holding(node, 3, estimate_id=0)]
    m = holding(node, 3)
    m.estimate.pose.pose.position.x = math.nan
    out.append(m)
    m = holding(node, 3)
    m.estimate.pose.pose.orientation.w = 0.0
    out.append(m)
    m = holding(node, 3)
    cov = list(m.estimate.pose.covariance)
    cov[1] = 0.5                         # (x, y) but not (y, x)
    m.estimate.pose.covariance = cov
    out.append(m)
    m = holding(node, 3)
    m.header.frame_id = "odom"
    out.append(m)
    m = holding(node, 3)
    m.estimate.header.frame_id = "odom"
    out.append(m)
    out.append(holding(node, 3, event=SimEvent.SEGMENT_START, plan_id=0))
    return out


def test_malformed_sim_events_are_ignored_and_the_worker_plans_on(graph):
    malformed = _malformed(graph.node)
    for msg in malformed:
        graph.send(msg)
    stale = holding(graph.node, 4)
    stale.estimate.header.stamp = epoch_stamp()
    graph.send(stale)
    graph.probe.spin_for(1.5)
    assert graph.run_of(3) is None and graph.run_of(4) is None
    graph.hold(5)
    run = graph.wait_run(5)
    print(f"{len(malformed)} malformed events, 1 stale; then hold 5: "
          f"{None if run is None else run['event']}; replanner alive {graph.proc.alive()}")
    assert run is not None and run["event"] == "plan", graph.status
    diag = graph.diagnostics()
    print(f"worker_alive {diag.get('worker_alive')}, events ignored {diag.get('refused_event')}")
    assert diag["worker_alive"] == "true"
    assert int(diag["refused_event"]) == len(malformed), diag
    assert int(diag["stale_inputs"]) >= 1, diag
    assert graph.proc.alive()
    warned = [ln for ln in graph.proc.log.read_text(errors="replace").splitlines()
              if "ignoring /sim_events" in ln]
    assert warned, "no warning logged"


# ----------------------------------------------------------------- replies re-checked
REPLIES = ["safe false", "other plan id", "frame odom", "one segment more"]


def test_replies_of_estimate_risk_are_rechecked_before_publishing(graph):
    outcomes = {}
    for hid, mode in enumerate(REPLIES + ["ok"], start=1):
        graph.mode = mode
        before = len(graph.plans)
        graph.hold(hid)
        run = graph.wait_run(hid)
        graph.probe.spin_for(0.3)
        outcomes[mode] = (None if run is None else run["event"], len(graph.plans) - before,
                          None if run is None else run.get("reason"))
    print("replies:", outcomes)
    for mode in REPLIES:
        assert outcomes[mode][:2] == ("infeasible", 0), (mode, outcomes[mode])
    assert outcomes["ok"][:2] == ("plan", 1), outcomes["ok"]
    assert int(graph.diagnostics()["refused_certificate"]) >= 3


# ----------------------------------------------------------------- an unusable world
def test_no_planning_against_a_stale_world_after_an_unusable_scenario(graph):
    graph.hold(1)
    assert graph.wait_run(1)["event"] == "plan"
    graph.pub_scenario.publish(car_scenario(graph.node, obstacles=[(1.0, 0.0, 0.3),
                                                                   (4.0, 4.0, math.nan)],
                                            goal=(2.0, 0.0)))
    graph.probe.spin_for(1.0)
    calls = graph.risk_calls + graph.plan_calls
    graph.hold(2)
    graph.probe.spin_for(4.0)
    stale_calls = graph.risk_calls + graph.plan_calls - calls
    stale_run = graph.run_of(2)
    print(f"after an unusable scenario: {stale_calls} service calls, run "
          f"{None if stale_run is None else stale_run['event']}")
    assert stale_calls == 0 and stale_run is None
    diag = graph.diagnostics()
    assert int(diag["refused_scenario"]) >= 1 and diag["world"] == "unusable", diag
    graph.pub_scenario.publish(car_scenario(graph.node, **WORLD))   # usable again
    run = graph.wait_run(2)
    assert run is not None and run["event"] == "plan"
    assert np.isfinite(run["total_risk"])
