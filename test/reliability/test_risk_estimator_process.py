"""A real risk_estimator process over DDS, fed by this test the way an outside process
would feed it (/scenario, /state_estimate, /reference_trajectory, /estimate_risk): an
unusable world, a plan far from the estimate, headings off the rollout, frames that
disagree, stale and future stamps, malformed requests, bursts of concurrent requests and a
request too heavy to compute are each refused (``valid: false, safe: false``, one line) or
answered, and the process keeps serving. Each of these cases once came back
``valid: true, safe: true`` (or a request was never answered).

One process for the module, on a domain of its own from the run's pool; every test first
publishes the world and estimate it needs.
"""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("density_planner_msgs")

from bad_input_support import (GOOD_OBSTACLES, obstacle_msg, odometry_msg,  # noqa: E402
                               pose_covariance, replaced, request_msg, trajectory_msg,
                               trajectory_with)
from process_support import (DEEP, Probe, car_config, car_estimate, car_plan,  # noqa: E402
                             car_scenario, diagnostics_by_node, epoch_stamp, one_line,
                             stamp_at)

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402

from density_planner_msgs.msg import ReferenceTrajectory, RiskReport, Scenario  # noqa: E402
from density_planner_msgs.srv import EstimateRisk  # noqa: E402
from density_planner_ros.graph.processes import (ProcessGroup, manager_command, node_command)  # noqa: E402
from density_planner_ros.nodes import conversions as cv  # noqa: E402
from density_planner_ros.nodes.common import LATCHED, STREAM  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402

FAR = [(9.0, 9.0, 0.2)]                     # a world whose only obstacle is far away
STRAIGHT = [[0.8, 0.0]] * 3                 # 2.4 m along the x axis in 3 s
NAME = "risk_estimator: risk check"         # its status on /diagnostics


class Rig:
    """The estimator process and this test's publishers, reader and clients."""

    def __init__(self, tmp, domain: int):
        self.group = ProcessGroup(domain, tmp / "logs")
        self.proc = self.group.start("risk_estimator", node_command("risk_estimator"))
        self.group.start("lifecycle_manager", manager_command())   # configure, activate
        self.probe = Probe(domain, "estimator_inputs")
        n = self.node = self.probe.node
        self.reports: list[RiskReport] = []
        self.diags: list[DiagnosticArray] = []
        n.create_subscription(RiskReport, "/risk_report", self.reports.append, DEEP)
        n.create_subscription(DiagnosticArray, "/diagnostics", self.diags.append, DEEP)
        self.pub_scenario = n.create_publisher(Scenario, "/scenario", LATCHED)
        self.pub_estimate = n.create_publisher(Odometry, "/state_estimate", STREAM)
        self.pub_ref = n.create_publisher(ReferenceTrajectory, "/reference_trajectory", LATCHED)
        self.client = n.create_client(EstimateRisk, "/estimate_risk", qos_profile=DEEP)
        assert self.probe.spin_until(self.client.service_is_ready, 90, self.group), \
            self.proc.tail()
        pubs = (self.pub_scenario, self.pub_estimate, self.pub_ref)
        assert self.probe.spin_until(lambda: all(p.get_subscription_count() for p in pubs),
                                     20, self.group)
        self.next_id = 1000

    def plan_id(self) -> int:
        self.next_id += 1
        return self.next_id

    def world(self, obstacles, **kw) -> None:
        self.pub_scenario.publish(car_scenario(self.node, obstacles, **kw))
        self.probe.spin_for(0.4)

    def estimate(self, pose=(0.0, 0.0, 0.0), **kw) -> None:
        self.pub_estimate.publish(car_estimate(self.node, pose, **kw))
        self.probe.spin_for(0.3)

    def topic(self, plan, timeout: float = 20.0) -> RiskReport:
        """Publish a reference, return the /risk_report with its plan id."""
        self.pub_ref.publish(plan)
        pid = plan.plan_id

        def got():
            return next((r for r in self.reports if r.plan_id == pid), None)
        assert self.probe.spin_until(lambda: got() is not None, timeout, self.group), \
            f"no /risk_report for plan {pid}"
        return got()

    def service(self, plan, obstacles=None, initial_state=None, timeout: float = 20.0):
        req = EstimateRisk.Request(trajectory=plan)
        if obstacles is not None:
            req.use_obstacles = True
            req.obstacles = [cv.obstacle_to_msg(_obstacle(*o)) for o in obstacles]
        if initial_state is not None:
            req.use_initial_state = True
            req.initial_state = initial_state
        return self.probe.call(self.client, req, timeout).report

    def diagnostics(self) -> dict[str, str]:
        """The risk_estimator's latest status after this call (the lifecycle manager also
        publishes on /diagnostics, so wait for this node's own status by name)."""
        self.diags.clear()
        assert self.probe.spin_until(lambda: NAME in diagnostics_by_node(self.diags), 10.0,
                                     self.group), "no risk_estimator status on /diagnostics"
        return diagnostics_by_node(self.diags)[NAME]

    def close(self) -> dict:
        self.probe.close()
        return self.group.stop()


def _obstacle(x, y, r):
    from density_planner_ros.core.world.geometry import Obstacle
    return Obstacle((x, y), r)


@pytest.fixture(scope="module")
def rig(tmp_path_factory, ros_domains):
    with ros_domains.lease() as domain:
        r = Rig(tmp_path_factory.mktemp("risk_estimator_process"), domain)
        try:
            yield r
        finally:
            codes = r.close()
            assert codes["risk_estimator"] == 0, r.proc.tail(40)
            log = r.proc.log.read_text(errors="replace")
            assert "Traceback" not in log, log[-3000:]


def _refused(report, *words) -> None:
    assert not report.valid and not report.safe, (report.valid, report.safe, report.reason)
    assert one_line(report.reason), report.reason
    for w in words:
        assert w.lower() in report.reason.lower(), report.reason


def _good(rig) -> None:
    """The node keeps serving: a plain plan in a far-away world is certified."""
    rig.world(FAR)
    rig.estimate()
    rep = rig.topic(car_plan(rig.node, STRAIGHT, plan_id=rig.plan_id()))
    assert rep.valid and rep.safe, rep.reason
    assert rig.service(car_plan(rig.node, STRAIGHT, plan_id=rig.plan_id())).valid


# ----------------------------------------------------------------- an unusable world
UNUSABLE = [
    ("NaN radius", dict(obstacles=[(1.6, 0.0, 0.3), (5.0, 5.0, math.nan)])),
    ("1001 obstacles", dict(obstacles=[(1.6, 0.0, 0.3)] + [(9.0, 9.0, 0.1)] * 1000)),
    ("other system", dict(obstacles=[(1.6, 0.0, 0.3)], system="hovercraft")),
]


def test_unusable_scenario_invalidates_every_report_until_a_usable_one(rig):
    """An unusable /scenario must not leave the previous (far-away) obstacles in force:
    a plan straight through the new obstacle at (1.6, 0) was certified before."""
    verdicts = []
    for name, kw in UNUSABLE:
        rig.world(FAR)
        rig.estimate()
        plan = car_plan(rig.node, STRAIGHT, plan_id=rig.plan_id())
        assert rig.topic(plan).safe                      # safe in the far-away world
        rig.world(**kw)
        # the stored reference is judged again, and so is every new one
        after = rig.topic(car_plan(rig.node, STRAIGHT, plan_id=rig.plan_id()))
        served = rig.service(car_plan(rig.node, STRAIGHT, plan_id=rig.plan_id()))
        verdicts.append((name, after.valid, after.safe, served.valid, served.safe))
        print("unusable scenario:", verdicts[-1], after.reason, "|", served.reason)
        _refused(after, "scenario")
        _refused(served, "scenario")
        # a request that brings its own obstacles does not use the node's world
        own = rig.service(car_plan(rig.node, STRAIGHT, plan_id=rig.plan_id()), obstacles=FAR)
        assert own.valid and own.safe, own.reason
    # a usable world again: the plan through the disc is judged against it (unsafe)
    rig.world([(1.6, 0.0, 0.3)])
    rep = rig.topic(car_plan(rig.node, STRAIGHT, plan_id=rig.plan_id()))
    assert rep.valid and not rep.safe
    diag = rig.diagnostics()
    assert int(diag["refused_scenario"]) >= 2 * len(UNUSABLE), diag


# ----------------------------------------------------------------- a plan far from the estimate
def test_topic_plan_far_from_the_estimate_is_refused_like_the_service(rig):
    rig.world(FAR)
    rig.estimate((0.0, 0.0, 0.0))
    far = car_plan(rig.node, STRAIGHT, start=(3.0, 0.0, 0.0), plan_id=rig.plan_id())
    topic = rig.topic(far)
    served = rig.service(far, initial_state=car_estimate(rig.node, (0.0, 0.0, 0.0)))
    print("3 m from the estimate: topic", (topic.valid, topic.safe, topic.reason),
          "service", (served.valid, served.safe, served.reason))
    _refused(served)
    _refused(topic, "estimate")
    # within the tolerance the offset is the initial error's mean (both paths)
    near = car_plan(rig.node, STRAIGHT, start=(0.02, -0.01, 0.01), plan_id=rig.plan_id())
    assert rig.topic(near).valid
    assert rig.service(near, initial_state=car_estimate(rig.node, (0.0, 0.0, 0.0))).valid
    _good(rig)


# ----------------------------------------------------------------- headings off the rollout
def test_states_whose_headings_are_off_their_rollout_are_refused(rig):
    rig.world(FAR)
    rig.estimate()
    # why it matters: the tracking controller follows the headings too
    from density_planner_ros.core.model.systems import TrackingSystem
    tracker = TrackingSystem(car_config())
    plan = car_plan(rig.node, STRAIGHT)
    wrong = np.asarray(plan.states).reshape(-1, 3)
    wrong[1:, 2] += 0.8
    q, off = np.zeros(3), 0.0
    for k in range(len(wrong) - 1):
        q = tracker.euler_step(q, tracker.controller(q, wrong[k], np.asarray(STRAIGHT[k // 50]),
                                                     np.zeros(2)))
        off = max(off, abs(q[1]))
    print(f"tracking states 0.8 rad off leaves the line by {off:.2f} m")
    assert off > 0.5
    verdicts = []
    for via in ("topic", "service"):
        plan = car_plan(rig.node, STRAIGHT, plan_id=rig.plan_id())
        states = np.asarray(plan.states).reshape(-1, 3)
        states[1:, 2] += 0.8                 # positions exact, headings 0.8 rad off
        plan.states = states.ravel().tolist()
        rep = rig.topic(plan) if via == "topic" else rig.service(plan)
        verdicts.append((via, rep.valid, rep.safe, rep.reason))
        print("headings 0.8 rad off:", verdicts[-1])
        _refused(rep, "rollout")
    # a heading written modulo 2 pi (a full turn, wrapped into [-pi, pi)) is the same state
    turn = car_plan(rig.node, [[0.5, 1.0]] * 4, plan_id=rig.plan_id())
    states = np.asarray(turn.states).reshape(-1, 3)
    states[:, 2] = (states[:, 2] + math.pi) % (2 * math.pi) - math.pi
    assert np.ptp(states[:, 2]) > 6.0
    turn.states = states.ravel().tolist()
    assert rig.topic(turn).valid and rig.service(turn).valid


# ----------------------------------------------------------------- frames
def test_frames_that_disagree_make_the_report_invalid(rig):
    cases = []

    def topic_case(name, scenario="map", estimate="map", plan="map"):
        rig.world(FAR, frame_id=scenario)
        rig.estimate(frame_id=estimate)
        rep = rig.topic(car_plan(rig.node, STRAIGHT, plan_id=rig.plan_id(), frame_id=plan))
        cases.append((name, rep.valid, rep.safe, rep.reason))
        print("frames:", cases[-1])
        return rep

    _refused(topic_case("plan in odom", plan="odom"), "frame")
    _refused(topic_case("scenario in odom", scenario="odom"), "frame")
    _refused(topic_case("estimate in odom", estimate="odom"), "frame")
    # empty frame_id = the node's frame_id ('map')
    assert topic_case("all empty", scenario="", estimate="", plan="").valid
    rig.world(FAR)
    rep = rig.service(car_plan(rig.node, STRAIGHT, plan_id=rig.plan_id(), frame_id="odom"))
    cases.append(("service plan in odom", rep.valid, rep.safe, rep.reason))
    print("frames:", cases[-1])
    _refused(rep, "frame")
    rep = rig.service(car_plan(rig.node, STRAIGHT, plan_id=rig.plan_id()), obstacles=FAR,
                      initial_state=car_estimate(rig.node, frame_id="odom"))
    cases.append(("service initial state in odom", rep.valid, rep.safe, rep.reason))
    print("frames:", cases[-1])
    _refused(rep, "frame")
    _good(rig)


# ----------------------------------------------------------------- freshness
def test_stale_and_future_stamps_are_refused(rig):
    cases = []
    rig.world(FAR)
    for name, stamp in (("estimate of 1970", epoch_stamp()),
                        ("estimate 1 year ahead", stamp_at(rig.node, 3.2e7)),
                        ("estimate 60 s old", stamp_at(rig.node, -60.0))):
        rig.estimate(stamp=stamp)
        rep = rig.topic(car_plan(rig.node, STRAIGHT, plan_id=rig.plan_id()))
        cases.append((name, rep.valid, rep.safe, rep.reason))
        print("stamps:", cases[-1])
        _refused(rep, "estimate")
        assert rep.invalid_kind == "stale"     # refused for when, not for what
    rig.estimate()
    for name, stamp in (("plan of 1970", epoch_stamp()),
                        ("plan 1 year ahead", stamp_at(rig.node, 3.2e7))):
        for via in ("topic", "service"):
            plan = car_plan(rig.node, STRAIGHT, plan_id=rig.plan_id(), stamp=stamp)
            rep = rig.topic(plan) if via == "topic" else rig.service(plan)
            cases.append((f"{name} ({via})", rep.valid, rep.safe, rep.reason))
            print("stamps:", cases[-1])
            _refused(rep, "plan")
            assert rep.invalid_kind == "stale"
    rep = rig.service(car_plan(rig.node, STRAIGHT, plan_id=rig.plan_id()), obstacles=FAR,
                      initial_state=car_estimate(rig.node, stamp=epoch_stamp()))
    cases.append(("initial state of 1970 (service)", rep.valid, rep.safe, rep.reason))
    print("stamps:", cases[-1])
    _refused(rep, "initial state")
    # a small skew into the future is allowed, and unstamped messages are judged on arrival
    rig.estimate(stamp=stamp_at(rig.node, 0.2))
    assert rig.topic(car_plan(rig.node, STRAIGHT, plan_id=rig.plan_id())).valid
    unstamped = car_plan(rig.node, STRAIGHT, plan_id=rig.plan_id())
    unstamped.header.stamp = epoch_stamp(0)
    assert rig.topic(unstamped).valid and rig.service(unstamped).valid
    _good(rig)
    assert int(rig.diagnostics()["refused_stale"]) >= 4


# ----------------------------------------------------------------- concurrent requests
def _burst(rig, clients: int, per_client: int, timeout: float) -> tuple[int, int, float]:
    """``clients`` x ``per_client`` requests sent at once; (answered, valid, seconds)."""
    cl = [rig.node.create_client(EstimateRisk, "/estimate_risk", qos_profile=DEEP)
          for _ in range(clients)]
    for c in cl:
        assert rig.probe.spin_until(c.service_is_ready, 10.0)
    futures = []
    t0 = time.monotonic()
    for k in range(per_client):
        for c in cl:
            req = EstimateRisk.Request(trajectory=car_plan(rig.node, STRAIGHT[:2],
                                                           plan_id=rig.plan_id(), L=20),
                                       use_obstacles=True,
                                       obstacles=[cv.obstacle_to_msg(_obstacle(1.0, 0.6, 0.1))])
            futures.append(c.call_async(req))
    rig.probe.spin_until(lambda: all(f.done() for f in futures), timeout, rig.group)
    elapsed = time.monotonic() - t0
    done = [f for f in futures if f.done()]
    valid = sum(1 for f in done if f.result().report.valid)
    for c in cl:
        rig.node.destroy_client(c)
    return len(done), valid, elapsed


def test_concurrent_requests_are_all_answered(rig):
    one = _burst(rig, 1, 30, 30.0)
    five = _burst(rig, 5, 30, 60.0)
    print(f"1 x 30: {one[0]} answered ({one[1]} valid) in {one[2]:.1f} s; "
          f"5 x 30: {five[0]} answered ({five[1]} valid) in {five[2]:.1f} s")
    assert one[:2] == (30, 30) and five[:2] == (150, 150), (one, five)
    diag = rig.diagnostics()
    assert int(diag["service_queue_depth"]) >= 100
    assert int(diag["service_backlog_max"]) >= 1 and int(diag["refused_busy"]) == 0, diag


# ----------------------------------------------------------------- a request too heavy to compute
def test_heavy_request_is_refused_for_its_size_and_light_ones_stay_fast(rig):
    """10 segments x 1000 obstacles on and beside the line, then 20 light requests from
    another client while it is (or would be) computed."""
    rng = np.random.default_rng(0)
    plan = car_plan(rig.node, [[0.8, 0.0]] * 10, plan_id=rig.plan_id())
    ref = np.asarray(plan.states).reshape(-1, 3)
    idx = rng.integers(0, len(ref), 1000)
    heavy_obstacles = [(ref[i, 0], ref[i, 1] + rng.uniform(-0.4, 0.4), 0.1) for i in idx]
    heavy = EstimateRisk.Request(trajectory=plan, use_obstacles=True, obstacles=[
        cv.obstacle_to_msg(_obstacle(*o)) for o in heavy_obstacles])
    light_client = rig.node.create_client(EstimateRisk, "/estimate_risk", qos_profile=DEEP)
    assert rig.probe.spin_until(light_client.service_is_ready, 10.0)
    t0 = time.monotonic()
    f_heavy = rig.client.call_async(heavy)
    rig.probe.spin_for(0.05)
    light, sent = [], []
    for _ in range(20):
        req = EstimateRisk.Request(trajectory=car_plan(rig.node, STRAIGHT, plan_id=rig.plan_id()),
                                   use_obstacles=True,
                                   obstacles=[cv.obstacle_to_msg(_obstacle(1.0, 0.6, 0.1))])
        sent.append(time.monotonic())
        light.append(light_client.call_async(req))
    answered: dict[int, float] = {}
    heavy_s = [math.inf]

    def all_done():
        for i, f in enumerate(light):
            if f.done() and i not in answered:
                answered[i] = time.monotonic() - sent[i]
        if f_heavy.done() and heavy_s[0] == math.inf:
            heavy_s[0] = time.monotonic() - t0
        return f_heavy.done() and len(answered) == len(light)
    rig.probe.spin_until(all_done, 30.0, rig.group)
    heavy_s = heavy_s[0]
    rep = f_heavy.result().report if f_heavy.done() else None
    worst = max(answered.values()) if answered else math.inf
    print(f"heavy: {None if rep is None else (rep.valid, rep.safe, rep.reason)} after "
          f"{heavy_s:.2f} s; light: {len(answered)}/20 answered, slowest {worst:.2f} s")
    assert rep is not None
    _refused(rep, "max_pairs")
    assert len(answered) == 20 and worst < 2.0, answered
    assert all(f.result().report.valid for f in light)
    assert int(rig.diagnostics()["refused_size"]) >= 1


# ----------------------------------------------------------------- malformed requests
MALFORMED = [
    ("nan state", lambda: request_msg(trajectory_with(states=replaced(trajectory_msg().states,
                                                                      4, math.nan)),
                                      GOOD_OBSTACLES), "non-finite"),
    ("unknown system", lambda: request_msg(trajectory_with(system="boat"), GOOD_OBSTACLES),
     "system"),
    ("zero steps", lambda: request_msg(trajectory_with(steps_per_segment=0), GOOD_OBSTACLES),
     "steps_per_segment"),
    ("negative radius", lambda: request_msg(obstacles=[obstacle_msg(1.0, 0.5, -1.0)]),
     "radius"),
    ("indefinite covariance",
     lambda: request_msg(obstacles=GOOD_OBSTACLES, odometry=odometry_msg(
         pose_cov=pose_covariance(p01=0.05, p10=0.05))), "semi-definite"),
    ("1001 obstacles", lambda: request_msg(obstacles=[obstacle_msg(1.0, 0.5, 0.1)] * 1001),
     "limit"),
    ("60,000 states", lambda: request_msg(trajectory_with(states=[0.0] * 180_000),
                                          GOOD_OBSTACLES), "limit"),
]


def _service_refusals(rig, offset: int) -> list[str]:
    """The process's "[service] ... invalid:" log lines written after byte ``offset``."""
    with open(rig.proc.log, "rb") as fh:
        fh.seek(offset)
        text = fh.read().decode(errors="replace")
    return [ln for ln in text.splitlines() if "[service]" in ln and "invalid:" in ln]


def test_risk_estimator_process_answers_malformed_requests_and_stays_up(rig):
    """The in-process cases of test_bad_input.py, sent over DDS: each one is refused with
    its reason, logged once on one line, and the process answers the next good request
    (that it exits 0 without a traceback is the ``rig`` fixture's check)."""
    rig.world(FAR)
    rig.estimate()
    offset = rig.proc.log.stat().st_size
    for name, make, keyword in MALFORMED:
        report = rig.probe.call(rig.client, make(), 30.0).report
        assert not report.valid and not report.safe, name
        assert keyword in report.reason and "\n" not in report.reason, (name, report.reason)
        assert rig.proc.alive(), rig.proc.tail()
    good = rig.probe.call(rig.client, request_msg(obstacles=GOOD_OBSTACLES), 30.0).report
    assert good.valid and not good.reason, good.reason
    assert rig.proc.alive(), rig.proc.tail()
    # every refusal was logged, one line each, with its reason
    rig.probe.spin_until(lambda: len(_service_refusals(rig, offset)) >= len(MALFORMED), 10.0)
    logged = _service_refusals(rig, offset)
    assert len(logged) == len(MALFORMED), logged
    for (name, _, keyword), line in zip(MALFORMED, logged):
        assert keyword in line, (name, line)
