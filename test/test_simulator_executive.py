"""The simulator's execution state machine (core.executive.simulator) without ROS or DDS.

A fake clock (nanoseconds) drives freshness, the start delay and the hold re-announcement;
simulated time passes only through ``advance``. Plans are Euler rollouts of their controls,
certificates either built field by field (to be wrong on purpose) or computed by the real
importance estimator on the shipped network for a real NLP plan.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from density_planner_ros.core.executive.certificate import Certificate, SegmentBound
from density_planner_ros.core.model.config import load_system_config
from density_planner_ros.core.executive.events import EVENT_FIELDS, SimEventData
from density_planner_ros.core.executive.simulator import (PlanInput, SimSession, SimulatorSettings,
                                                  StateOut, StepClock)
from density_planner_ros.core.model.systems import TrackingSystem
from density_planner_ros.core.world.demo_worlds import build_world

L = 50


class FakeClock:
    def __init__(self, t_ns: int = 1_700_000_000_000_000_000):
        self.t = t_ns

    def __call__(self) -> int:
        return self.t

    def sleep(self, s: float) -> None:
        self.t += int(s * 1e9)


@pytest.fixture(scope="module")
def car():
    return load_system_config("car")


class Rig:
    """A session with its outputs collected."""

    def __init__(self, config, world=None, **settings):
        self.config = config
        # the state machine's tests drive hand-made plans along the x axis: a world of their
        # own (discs clear of those plans), not the shipped demo world that may change
        self.world = world or build_world(config, [0, 0, 0], [6.0, 0.0], 0.3,
                                          [{"center": [2.5, 1.0], "radius": 0.4},
                                           {"center": [4.5, -0.8], "radius": 0.35}])
        self.clock = FakeClock()
        self.out: list = []
        self.refused: list[tuple[str, str]] = []
        self.settings = SimulatorSettings(**settings)
        self.s = SimSession(config, self.world, self.settings, self.clock, self.out.append,
                            on_refused=lambda k, r: self.refused.append((k, r)))
        self.s.start()

    def events(self, kind: str | None = None) -> list[SimEventData]:
        return [o for o in self.out if isinstance(o, SimEventData)
                and (kind is None or o.kind == kind)]

    def last(self, kind: str) -> SimEventData:
        return self.events(kind)[-1]

    def plan(self, controls, *, planned_from=None, start=None, plan_id=7, stamp_ns=None,
             frame_id="map", problem="") -> PlanInput:
        u = np.atleast_2d(np.asarray(controls, dtype=float))
        q0 = self.s.estimate.state if start is None else np.asarray(start, float)
        states = TrackingSystem(self.config).reference_rollout(q0, u, L)
        pf = self.s.estimate.id if planned_from is None else planned_from
        return PlanInput(plan_id, pf, states, u, L, frame_id,
                         self.clock() if stamp_ns is None else stamp_ns, problem)

    def certificate(self, plan_id=7, n=2, *, safe=True, prefix=None, threshold=1e-4,
                    total=0.0, valid=True, frame_id="map") -> Certificate:
        prefix = prefix or [0.0] * n
        return Certificate(plan_id, valid, safe, threshold, total,
                           tuple(SegmentBound(i, True, prefix[i]) for i in range(n)),
                           frame_id, self.clock())

    def offer(self, plan: PlanInput, cert: Certificate | None = None) -> None:
        if cert is not None:
            self.s.offer_report(cert)
        self.s.offer_plan(plan)


def test_start_up_holds_with_an_identified_estimate_at_the_start(car):
    r = Rig(car)
    assert isinstance(r.out[0], StateOut)
    hold = r.last("holding")
    assert hold.hold_id == 1 and hold.reason == "no plan" and hold.estimate_id > 0
    np.testing.assert_array_equal(hold.estimate.state, r.world.start)
    assert hold.estimate.uncertainty.std == r.world.uncertainty.std
    assert r.s.mode == "holding"
    # the true robot starts off the estimate by a draw of the initial uncertainty
    err = TrackingSystem(car).error(r.s.true_state, r.world.start)
    assert 0 < np.max(np.abs(err)) < 5 * max(r.world.uncertainty.std)
    # while holding nothing moves, time passes, the estimate stays the hold's
    for _ in range(100):
        r.s.advance(1)                                       # the node's timer: one step
    states = [o for o in r.out if isinstance(o, StateOut)]
    assert len(states) >= 5
    assert all(np.array_equal(o.true_state, states[0].true_state) for o in states)
    assert all(o.estimate.id == hold.estimate_id for o in states)
    assert r.s.sim_time == pytest.approx(100 * car.dt)


def test_a_certified_plan_from_the_hold_runs_its_verified_segments_then_holds(car):
    r = Rig(car, execute_segments=1)
    hold1 = r.last("holding")
    r.offer(r.plan([[0.5, 0.0]] * 2), r.certificate(n=2))
    ex = r.last("executing")
    assert (ex.plan_id, ex.planned_from, ex.segments, ex.plan_segments) == \
        (7, hold1.estimate_id, 1, 2)
    start = r.last("segment_start")
    assert start.segment == 0 and start.estimate_id not in (0, hold1.estimate_id)
    np.testing.assert_array_equal(start.estimate.state, hold1.estimate.state)
    x0 = r.s.true_state.copy()
    r.s.advance(L)
    done = r.last("segment_done")
    assert done.segment == 0 and done.executed_segments == 1
    assert r.s.true_state[0] > x0[0] + 0.3                  # it moved along x
    hold2 = r.last("holding")
    assert hold2.hold_id == 2 and hold2.reason == "end of verified segments"
    assert hold2.estimate_id not in (hold1.estimate_id, start.estimate_id)
    assert r.s.mode == "holding" and np.all(r.s.velocity == 0)
    # every event carries exactly the fields its kind sets, and the session
    for ev in r.events():
        assert set(ev.to_dict()) >= {"event", "hold_id", "session", "sim_time"}
        assert len(ev.to_dict()) <= 4 + len(EVENT_FIELDS[ev.kind]) + 1
        assert ev.session == r.s.session > 0


def test_every_event_states_its_session_and_a_restart_is_a_new_one(car):
    """A restarted simulator counts holds from 1 again: its session (drawn at start-up,
    stated in every event) is what tells its hold 1 from the old one."""
    a, b = Rig(car), Rig(car)
    assert a.s.session != b.s.session and a.s.session > 0 and b.s.session > 0
    assert a.last("holding").hold_id == b.last("holding").hold_id == 1
    assert a.last("holding").hold_key != b.last("holding").hold_key
    given = SimSession(car, a.world, a.settings, a.clock, a.out.append, session=42)
    given.start()
    assert a.out[-1].session == 42 and a.out[-1].kind == "holding"


def test_a_plan_made_from_another_estimate_is_dropped_quietly(car):
    r = Rig(car)
    r.offer(r.plan([[0.5, 0.0]] * 2, planned_from=r.s.estimate.id + 1), r.certificate(n=2))
    r.s.advance(10)
    assert not r.events("executing") and not r.events("plan_rejected")
    assert r.s.pending is None and r.s.mode == "holding"


def test_the_plan_waits_for_its_certificate(car):
    r = Rig(car)
    r.s.offer_plan(r.plan([[0.5, 0.0]] * 2))
    r.s.advance(5)
    assert r.s.mode == "holding" and r.s.pending is not None
    r.s.offer_report(r.certificate(n=2))
    assert r.s.mode == "executing" and r.last("executing").plan_id == 7


@pytest.mark.parametrize("case,cert_kw,plan_kw,why", [
    ("unsafe report", dict(safe=False), {}, "the report is not safe"),
    ("5 segments for 2", dict(n=5), {}, "lists 5 segments, the plan has 2"),
    ("threshold 1", dict(threshold=1.0, prefix=[0.25, 0.5], total=0.5), {}, "exceeds"),
    ("running total above", dict(prefix=[0.0, 0.5]), {}, "segment 1 is not certified"),
    ("invalid report", dict(valid=False), {}, "the report is invalid"),
    ("report in odom", dict(frame_id="odom"), {}, "frame mismatch"),
    ("plan in odom", {}, dict(frame_id="odom"), "frame mismatch: plan in 'odom'"),
    ("plan of 1970", {}, dict(stamp_ns=1_000_000_000), "plan is stale"),
    ("plan from the future", {}, dict(future=3.0), "in the future"),
    ("unreadable plan", {}, dict(problem="states must hold 303 numbers"), "states must hold"),
])
def test_uncertified_or_malformed_plans_are_refused_with_one_line(car, case, cert_kw,
                                                                  plan_kw, why):
    r = Rig(car)
    future = plan_kw.pop("future", None)
    if future:
        plan_kw["stamp_ns"] = r.clock() + int(future * 1e9)
    r.offer(r.plan([[0.5, 0.0]] * 2, **plan_kw), r.certificate(**cert_kw))
    rej = r.events("plan_rejected")
    assert len(rej) == 1 and why in rej[0].reason and "\n" not in rej[0].reason, rej
    assert not r.events("executing") and r.s.mode == "holding"
    assert r.refused and r.refused[-1][0] in ("certificate", "frame", "stale", "input")


def test_start_delay_and_hold_reannouncement_follow_the_clock(car):
    r = Rig(car, start_delay=1.0, hold_event_period=2.0)
    r.offer(r.plan([[0.5, 0.0]] * 2), r.certificate(n=2))
    assert r.s.mode == "holding"
    r.clock.sleep(0.5)
    r.s.advance(1)
    assert r.s.mode == "holding" and len(r.events("holding")) == 1
    r.clock.sleep(1.6)                                       # 2.1 s: delay over, re-announce
    r.s.advance(1)
    holds = r.events("holding")
    assert len(holds) == 2 and holds[0].estimate_id == holds[1].estimate_id
    assert r.s.mode == "executing"


def test_a_long_hold_is_relocalised_at_rest_down_to_the_floor_then_stays(car):
    """At rest the localisation fuses more measurements: after relocalize_after x 2^(k-1)
    of a hold its k-th new estimate (new id, re-announced) with the std of one batch per
    relocalize_after, estimate_std_scale / sqrt(1 + 2^(k-1)), down to relocalize_floor;
    never at start-up."""
    r = Rig(car, execute_segments=1, relocalize_after=10.0, relocalize_floor=0.25,
            hold_event_period=100.0)
    init = np.asarray(r.world.uncertainty.std)
    r.clock.sleep(25.0)                                      # the start-up hold: never
    r.s.advance(1)
    assert len(r.events("holding")) == 1 and r.s.relocalized == 0
    r.offer(r.plan([[0.5, 0.0]]), r.certificate(n=1))
    r.s.advance(L)
    hold2 = r.last("holding")
    assert hold2.hold_id == 2
    np.testing.assert_allclose(hold2.estimate.uncertainty.std, 0.5 * init)
    seen = [hold2.estimate]
    t0 = r.clock()
    for k, expected in enumerate((0.5 / np.sqrt(2), 0.5 / np.sqrt(3), 0.25), start=1):
        r.clock.t = t0 + int((10 * 2 ** (k - 1) - 0.1) * 1e9)
        r.s.advance(1)
        assert r.last("holding").estimate.id == seen[-1].id          # not before its time
        r.clock.t = t0 + int((10 * 2 ** (k - 1) + 0.1) * 1e9)
        r.s.advance(1)
        ev = r.last("holding")
        assert ev.hold_id == 2 and ev.estimate.id not in [e.id for e in seen]
        np.testing.assert_allclose(ev.estimate.uncertainty.std, expected * init)
        # its noise is a draw of that std around the true state: within 5 sigma
        err = TrackingSystem(car).error(r.s.true_state, ev.estimate.state)
        assert np.all(np.abs(err) <= 5 * expected * init + 1e-12)
        assert r.s.diagnostics()["estimate_id"] == ev.estimate.id
        seen.append(ev.estimate)
    r.clock.sleep(80.0)                                      # at the floor: it stays
    r.s.advance(1)
    assert r.last("holding").estimate.id == seen[-1].id and r.s.relocalized == 3
    # a plan from an estimate it replaced is dropped quietly, one from the latest runs
    r.offer(r.plan([[0.5, 0.0]], planned_from=seen[0].id, plan_id=8), r.certificate(8, n=1))
    assert r.s.mode == "holding" and not r.events("plan_rejected")
    r.offer(r.plan([[0.5, 0.0]], plan_id=9), r.certificate(9, n=1))
    assert r.s.mode == "executing" and r.last("executing").planned_from == seen[-1].id


def test_a_continuation_replaces_the_plan_without_a_stop(car):
    r = Rig(car, execute_segments=1)
    r.offer(r.plan([[0.5, 0.0]] * 3, plan_id=1), r.certificate(1, n=3))
    seg0 = r.last("segment_start")
    r.s.advance(20)
    cur = r.s.plan
    # the continuation of segment 0: the same first segment, then a different rest
    cont = PlanInput(2, seg0.estimate_id, TrackingSystem(car).reference_rollout(
        cur.states[0], np.array([[0.5, 0.0], [0.6, 0.1], [0.6, -0.1]]), L),
        np.array([[0.5, 0.0], [0.6, 0.1], [0.6, -0.1]]), L, "map", r.clock())
    r.offer(cont, r.certificate(2, n=3))
    c = r.last("continued")
    assert (c.plan_id, c.from_plan, c.planned_from, c.segment, c.segments) == \
        (2, 1, seg0.estimate_id, 0, 2)
    assert c.lead_time == pytest.approx((L - 20) * car.dt)
    r.s.advance(L - 20)
    seg1 = r.last("segment_start")
    assert seg1.plan_id == 2 and seg1.segment == 1 and seg1.estimate_id != seg0.estimate_id
    assert r.s.mode == "executing"                           # no stop at the boundary
    # a plan for the new segment whose first segment is not it is refused; a plan made
    # from the previous segment's estimate (too late) is dropped quietly
    bad = dataclasses.replace(cont, plan_id=3, planned_from=seg1.estimate_id)
    r.offer(bad, r.certificate(3, n=3))
    assert r.last("plan_rejected").plan_id == 3
    late = dataclasses.replace(cont, plan_id=4)
    r.offer(late, r.certificate(4, n=3))
    assert r.last("plan_rejected").plan_id == 3 and r.s.plan_id == 2
    r.s.advance(L)
    assert r.last("holding").reason == "end of verified segments"


def test_planning_estimates_do_not_depend_on_the_timing(car):
    """The same seed and plan give the same segment-start and hold estimates whether the
    node's timer advances one step at a time or in bursts (a loaded machine), although the
    streamed /state_estimate draws in between differ in number."""
    runs = []
    for chunk in (1, 13):
        r = Rig(car, execute_segments=0)
        r.offer(r.plan([[0.5, 0.0]] * 3), r.certificate(n=3))
        for _ in range(-(-3 * L // chunk)):
            r.s.advance(chunk)
        starts = [e.estimate.state for e in r.events("segment_start")]
        streamed = sum(isinstance(o, StateOut) for o in r.out)
        runs.append((starts, r.last("holding").estimate.state, streamed, r.s.true_state))
    (s1, h1, n1, x1), (s2, h2, n2, x2) = runs
    assert len(s1) == len(s2) == 3 and n1 > n2
    np.testing.assert_array_equal(x1, x2)
    for a, b in zip(s1[1:] + [h1], s2[1:] + [h2]):
        np.testing.assert_array_equal(a, b)
    assert not np.allclose(s1[1], x1) and not np.array_equal(s1[1], s1[2])  # real noise


def test_collision_and_goal_end_the_run(car):
    world = build_world(car, [0, 0, 0], [2.0, 0.0], 0.3, [{"center": [1.0, 0.0], "radius": 0.2}])
    r = Rig(car, world, require_safe_report=False, execute_segments=0)
    r.offer(r.plan([[1.0, 0.0]] * 2))
    r.s.advance(200)
    hit = r.last("collision")
    assert hit.obstacle == 0 and r.s.mode == "finished" and hit.min_clearance < 0
    assert abs(hit.position[0] - 0.8) < 0.2
    r.offer(r.plan([[1.0, 0.0]] * 2, plan_id=8))             # a finished run takes no plan
    assert not any(e.plan_id == 8 for e in r.events())

    world = build_world(car, [0, 0, 0], [2.0, 0.0], 0.3, [])
    r = Rig(car, world, require_safe_report=False, execute_segments=0)
    r.offer(r.plan([[1.0, 0.0]] * 2))
    r.s.advance(200)
    goal = r.last("goal_reached")
    assert goal.distance <= 0.3 and r.s.outcome == "goal_reached"
    assert goal.path_length == pytest.approx(r.s.path_length()) and goal.path_length > 1.4


def test_an_execution_error_holds_the_robot(car):
    r = Rig(car, require_safe_report=False, execute_segments=0)
    p = r.plan([[0.5, 0.0]] * 2)
    r.offer(dataclasses.replace(p, states=p.states[:30]))    # too short to follow
    r.s.advance(60)
    assert r.last("holding").reason == "execution error" and r.s.mode == "holding"
    assert r.refused and "could not be executed" in r.refused[-1][1]


def test_a_real_nlp_plan_certified_by_the_real_estimator_reaches_the_goal(car):
    """Core end to end without ROS: the NLP plans from the hold's estimate, the importance
    estimator on the shipped network certifies it, the session executes it to the goal."""
    from density_planner_ros.core.density.flow import make_flow
    from density_planner_ros.core.planning.nlp_planner import PlannerSettings, ReferencePlanner
    from density_planner_ros.core.risk import make_estimator
    from density_planner_ros.core.world.scenario import build_scenario
    world = build_world(car, [0, 0, 0], [3.0, 0.5], 0.3,
                        [{"center": [1.5, 0.0], "radius": 0.3}], segments=4)
    r = Rig(car, world, execute_segments=0)
    hold = r.last("holding")
    nlp = ReferencePlanner(car, PlannerSettings(segments=4, goal_tolerance=0.15))
    plan = nlp.plan(hold.estimate.state, world.goal, world.obstacles, inflate=0.4)
    assert plan.success
    flow = make_flow("network", car)
    unc = hold.estimate.uncertainty
    sc = build_scenario(car, plan.states[0], plan.controls, L, list(world.obstacles),
                        initial_std=list(unc.std), disturbance_bounds=list(unc.disturbance_bounds),
                        threshold=1e-4, horizon=flow.horizon)
    res = make_estimator("importance", samples=1000, seed=0).estimate(sc, flow)
    assert res.valid and res.safe
    r.offer(PlanInput(11, hold.estimate_id, plan.states, plan.controls, L, "map", r.clock()),
            Certificate.from_result(res, 11, "map", r.clock()))
    assert r.last("executing").segments == 4
    r.s.advance(4 * L + 10)
    assert r.s.outcome == "goal_reached", [e.kind for e in r.events()]
    assert r.s.min_clearance > 0.1


# ----------------------------------------------------------------- pacing on the wall clock
def _paced_steps(rate: float, ticks: np.ndarray, dt: float = 0.02) -> int:
    clock = StepClock(dt, start_wall=float(ticks[0]))
    return sum(clock.owed(float(t), rate) for t in ticks[1:])


def test_step_clock_owes_rate_simulated_seconds_per_wall_second():
    """The simulator node's pacing (it advances its session by ``StepClock.owed`` from a
    steady-time timer): over 10 wall seconds of uneven ticks, rate 1 owes 10 simulated
    seconds and rate 4 owes 40 -- a quarter of the wall time per simulated second --
    each to within one step, the fraction of a step carried from tick to tick. (How fast a
    real demo runs at each rate on this machine: benchmarks/sim_time_rate.py.)"""
    dt = 0.02
    ticks = 1000.0 + np.concatenate([[0.0], np.cumsum(
        np.random.default_rng(3).uniform(0.001, 0.009, 2000))])
    wall = ticks[-1] - ticks[0]
    assert wall == pytest.approx(10.0, rel=0.01)
    sim = {rate: _paced_steps(rate, ticks, dt) * dt for rate in (1.0, 4.0)}
    for rate, seconds in sim.items():
        assert abs(seconds - rate * wall) < dt, (rate, seconds, wall)
    assert (wall / sim[4.0]) / (wall / sim[1.0]) == pytest.approx(0.25, abs=0.25 * dt / 10)


def test_step_clock_does_not_jump_after_a_stall_and_applies_a_new_rate_from_then_on():
    clock = StepClock(0.02, start_wall=0.0)
    assert clock.owed(3.0, 1.0) == 50                # 3 s stalled: 1 s of steps, not 3 s
    assert clock.owed(3.02, 1.0) == 1                # and no catching up afterwards
    assert clock.owed(3.0400001, 4.0) == 4           # rate 4 from the previous tick on
    assert clock.owed(3.0400001, 4.0) == 0           # no wall time, no step
