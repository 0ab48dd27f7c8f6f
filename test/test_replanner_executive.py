"""The replanner's receding-horizon logic (core.executive.replanner) without ROS or DDS.

The risk checker is the importance estimator on the shipped network and the planner the
CasADi NLP (``direct_services``: what /estimate_risk and /plan_reference compute); a fake
clock drives the reference wait, retries and re-sends. Events are what the simulator
session emits.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from density_planner_ros.core.executive.certificate import Certificate
from density_planner_ros.core.executive.escalation import HoldEscalation
from density_planner_ros.core.model.config import ConfigError, load_system_config
from density_planner_ros.core.executive.events import Estimate, RunStatus, SimEventData
from density_planner_ros.core.planning.nlp_planner import (PlannerSettings, PlanResult,
                                                         ReferencePlanner)
from density_planner_ros.core.risk import RiskResult
from density_planner_ros.core.executive.run_record import UNAVAILABLE
from density_planner_ros.core.executive.replanner import PlanOut, RecedingHorizon, ReferenceInput
from density_planner_ros.core.executive.replanner_settings import RecedingHorizonSettings
from density_planner_ros.core.executive.replanner_services import direct_services
from density_planner_ros.core.planning.replan_settings import PerturbationSearch, ReplannerSettings
from density_planner_ros.core.model.settings import settings_fields, settings_from_values
from density_planner_ros.core.model.systems import TrackingSystem
from density_planner_ros.core.world.demo_worlds import build_world, default_world_path, load_world
from density_planner_ros.core.world.scenario import build_scenario

L = 50
GAMMA = 1e-4


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.t += s


@pytest.fixture(scope="module")
def car():
    return load_system_config("car")


@pytest.fixture(scope="module")
def services(car):
    return direct_services(car, inflate=0.3)


@pytest.fixture(scope="module")
def demo_services(car):
    """As the demo runs them: the reference planner's inflate 0.1 m."""
    return direct_services(car, inflate=0.1)


@pytest.fixture(scope="module")
def world(car):
    # one disc 0.2 m beside the straight line, passed in segment 2
    return build_world(car, [0, 0, 0], [4.0, 0.0], 0.3, [{"center": [2.7, 0.2], "radius": 0.3}],
                       segments=4)


class Rig:
    def __init__(self, car, world, services, **settings):
        self.car = car
        self.clock = FakeClock()
        self.out: list = []
        self.refused: list = []
        base = dict(segments=4, continuation_time=5.0)
        base.update(settings)
        check, plan = services
        self.rh = RecedingHorizon(car, RecedingHorizonSettings(**base), check, plan,
                                  self.out.append, clock=self.clock,
                                  on_refused=lambda k, r: self.refused.append((k, r)))
        self.rh.set_world(world)
        self.world = world
        self.uncertainty = world.uncertainty
        self.ids = 1000

    def estimate(self, state) -> Estimate:
        self.ids += 1
        return Estimate(self.ids, np.asarray(state, float), self.uncertainty)

    def hold(self, hold_id=1, state=None, estimate=None, executed=0, session=7
             ) -> SimEventData:
        est = estimate or self.estimate(self.world.start if state is None else state)
        ev = SimEventData("holding", hold_id=hold_id, session=session, estimate=est,
                          executed_segments=executed, reason="no plan")
        self.rh.on_event(ev)
        return ev

    def hold_with_grazing_reference(self) -> tuple[Estimate, ReferenceInput]:
        """A hold whose reference (planned from its estimate) grazes the disc, worked once."""
        est = self.estimate(self.world.start)
        ref = grazing_reference(self.car, self.world, est)
        self.rh.on_reference(ref)
        self.hold(estimate=est)
        self.work()
        return est, ref

    def plans(self) -> list[PlanOut]:
        return [o for o in self.out if isinstance(o, PlanOut)]

    def statuses(self, kind=None) -> list[RunStatus]:
        return [o for o in self.out if isinstance(o, RunStatus) and kind in (None, o.kind)]

    def work(self, seconds: float = 0.0) -> float:
        self.clock.sleep(seconds)
        return self.rh.work_once()


def grazing_reference(car, world, estimate: Estimate) -> ReferenceInput:
    """The NLP without any safety distance: its plan grazes the disc (segment 2)."""
    nlp = ReferencePlanner(car, PlannerSettings(segments=4, goal_tolerance=0.15))
    p = nlp.plan(estimate.state, world.goal, world.obstacles)
    assert p.success
    return ReferenceInput(555, estimate.id, p.states, p.controls, L)


def test_a_hold_is_planned_from_its_estimate_after_the_reference_wait(car, world, services):
    r = Rig(car, world, services)
    hold = r.hold()
    assert 0 < r.work() <= 0.1 and not r.out           # waiting for a reference
    r.work(2.1)                                          # reference_wait (2 s) is over
    (plan,) = r.plans()
    (status,) = r.statuses()
    assert status.kind == "plan" and status.plan_id == plan.plan_id and status.hold_id == 1
    assert plan.planned_from == hold.estimate_id == status.planned_from
    assert not status.used_reference and status.attempt == 1
    np.testing.assert_allclose(plan.states[0], hold.estimate.state)
    assert np.linalg.norm(plan.states[-1, :2] - world.goal) <= 0.15 + 1e-9
    assert plan.risk.valid and plan.risk.safe and plan.risk.total_risk_upper <= GAMMA
    assert status.first_unsafe_segment == -1             # the NLP's plan was already safe
    assert status.initial_states.shape == (4 * L + 1, 3)
    assert r.rh.holds.last_done == 1
    # the same hold re-announced: nothing new; after resend_after the same plan again
    r.hold(1, estimate=hold.estimate)
    r.work(1.0)
    assert len(r.plans()) == 1
    r.work(5.0)
    assert len(r.plans()) == 2 and r.plans()[1].resend and r.plans()[1].plan_id == plan.plan_id


def test_a_hold_after_an_absurd_hold_id_is_planned_too(car, world, services):
    """Holds are fresh by source, not by size: hold 2^32-1 planned, then hold 6 (a new
    estimate) is planned as well; each re-announced is not planned again."""
    r = Rig(car, world, services, use_reference=False)
    huge = r.hold(2**32 - 1)
    r.work()
    six = r.hold(6)
    r.work()
    r.hold(6, estimate=six.estimate)
    r.work(1.0)
    assert [s.hold_id for s in r.statuses("plan")] == [2**32 - 1, 6]
    assert [p.hold_id for p in r.plans()] == [2**32 - 1, 6]
    assert r.plans()[0].planned_from == huge.estimate_id
    assert r.rh.pending_jobs() == 0


def test_the_hold_book_knows_holds_by_source_and_forgets_the_oldest():
    from density_planner_ros.core.executive.holds import HoldBook
    book = HoldBook(keep=3)
    book.planned((1, 2**32 - 1, 10))
    assert not book.is_planned((1, 6, 11)) and book.is_planned((1, 2**32 - 1, 10))
    assert not book.is_planned((2, 2**32 - 1, 10))       # another session's hold
    for i in range(3):
        book.planned((1, 7 + i, 20 + i))
    assert not book.is_planned((1, 2**32 - 1, 10)) and book.last_done == 9
    book.see((1, 6, 11), 5.0)
    book.see((1, 6, 11), 9.0)
    assert book.first_seen((1, 6, 11), 0.0) == 5.0 and book.first_seen((3, 1, 1), 1.5) == 1.5


def test_a_new_simulator_session_starting_at_hold_1_is_planned(car, world, services):
    """A restarted simulator sends hold 1 again, from a new session and estimate: it is
    planned although holds 1 and 2 of the old session were; the new session's hold 1
    re-announced is not planned twice. A publisher that states no session (0) is told
    apart by the estimate's identity."""
    r = Rig(car, world, services, use_reference=False)
    for hold_id in (1, 2):
        r.hold(hold_id, session=11)
        r.work()
    new = r.hold(1, session=12)
    r.work()
    r.hold(1, session=12, estimate=new.estimate)
    r.work(1.0)
    legacy = r.hold(1, session=0)
    r.work()
    plans = r.statuses("plan")
    assert [s.hold_id for s in plans] == [1, 2, 1, 1]
    assert [s.planned_from for s in plans[2:]] == [new.estimate_id, legacy.estimate_id]
    assert len(r.plans()) == 4
    # the run of session 13 ends at the goal: its later holds are not planned; a simulator
    # started again afterwards (session 14: a new run) is served
    r.hold(1, session=13)
    r.work()
    r.rh.on_event(SimEventData("goal_reached", hold_id=1, session=13))
    r.hold(2, session=13)
    r.work()
    assert len(r.plans()) == 5 and r.rh.finished == "goal_reached"
    again = r.hold(1, session=14)
    r.work()
    assert len(r.plans()) == 6 and r.plans()[-1].planned_from == again.estimate_id
    assert r.rh.finished is None


def test_an_unsafe_reference_from_the_hold_is_repaired_with_before_and_after(car, world,
                                                                              services):
    r = Rig(car, world, services)
    est = r.estimate(world.start)
    other = r.estimate(world.start)
    # a reference planned from another estimate (an older hold) is not used ...
    r.rh.on_reference(dataclasses.replace(grazing_reference(car, world, other), plan_id=1))
    r.hold(estimate=est)
    assert r.work() > 0 and not r.out
    # ... the one planned from this hold's estimate is, at once
    ref = grazing_reference(car, world, est)
    r.rh.on_reference(ref)
    r.work()
    (status,) = r.statuses()
    assert status.kind == "plan" and status.used_reference and status.initial_plan_id == 555
    np.testing.assert_allclose(status.initial_states, ref.states)
    assert status.first_unsafe_segment == 2, status.initial_prefix_upper
    assert status.initial_total_risk_upper > GAMMA
    assert status.initial_prefix_upper[1] <= GAMMA < status.initial_prefix_upper[2]
    assert status.perturbed and min(status.perturbed) <= 2
    assert status.total_risk_upper <= GAMMA and status.feasible
    (plan,) = r.plans()
    np.testing.assert_array_equal(plan.controls[:min(status.perturbed)],
                                  ref.controls[:min(status.perturbed)])
    print(f"repair: segment {status.first_unsafe_segment} bound "
          f"{status.initial_total_risk_upper:.2e} -> {status.total_risk_upper:.2e}, "
          f"perturbed {status.perturbed}, {status.nlp_calls} NLP + {status.risk_calls} risk")


def test_a_retry_does_not_repeat_the_failed_search_and_finds_what_it_missed(car, world,
                                                                           services):
    """The configured search (here a tiny one) cannot repair the grazing reference; the
    hold's estimate is fixed, so repeating it would fail for ever. The retry goes one stage
    further: a fresh plan with the obstacles inflated, searched over the whole control
    range -- and finds a verified plan."""
    tiny = PerturbationSearch(range_fraction=0.01, steps=1, max_window=1, backtrack=False)
    r = Rig(car, world, services, max_attempts=1, retry_after=3.0,
            algorithm=ReplannerSettings(search=tiny, max_nlp_calls=20, max_time_s=120.0))
    est, ref = r.hold_with_grazing_reference()
    (first,) = r.statuses()
    assert first.kind == "infeasible" and first.used_reference and not r.plans()
    assert first.reason.startswith("stage configured: segment 2: no safe perturbation")
    assert r.rh.diagnostics()["hold_stage"] == "widened"       # what the retry will be
    r.work(3.1)
    second = r.statuses()[-1]
    assert second.kind == "plan" and second.reason.startswith("stage widened: ")
    assert not second.used_reference and second.attempt == 2
    (plan,) = r.plans()
    assert plan.planned_from == est.id and plan.risk.safe and plan.risk.total_risk_upper <= GAMMA
    assert not np.allclose(plan.controls, ref.controls)


def test_retries_at_a_hold_with_no_safe_motion_escalate_hold_and_say_why(car, demo_services):
    """The demo's hold just past its first disc (0.14 m clearance, estimate std 0.05 m):
    its spread reaches into the disc, so every control of the first segment is above the
    threshold (checked here at the top speed). Every retry checks other controls
    (configured, widened, sampled 1, sampled 2), none is published, and the diagnostics
    name the stage and the lowest risk any candidate reached. A new estimate of the hold
    starts again at the configured search."""
    world = load_world(default_world_path("car"), car)
    check, _ = demo_services
    r = Rig(car, world, demo_services, segments=8, use_reference=False, max_attempts=1,
            retry_after=3.0, escalation=HoldEscalation(candidates=8))
    unc = dataclasses.replace(world.uncertainty, std=(0.05, 0.05, 0.025))
    state = np.array([0.981, -0.186, -0.405])
    top = check(build_scenario(car, state, np.array([[car.control_high[0], 0.0]]), L,
                               world.obstacles, initial_std=list(unc.std),
                               disturbance_bounds=list(unc.disturbance_bounds),
                               threshold=GAMMA))
    assert top.valid and top.segments[0].prefix_upper > GAMMA      # no escape at full speed
    r.ids += 1
    r.hold(hold_id=3, estimate=Estimate(r.ids, state, unc), executed=2)
    stages = ["configured", "widened", "sampled 1", "sampled 2"]
    for k, stage in enumerate(stages):
        r.work(3.1 if k else 0.0)
        st = r.statuses()[-1]
        assert st.kind == "infeasible" and st.attempt == k + 1, st.reason
        assert st.reason.startswith(f"stage {stage}: segment 0: no safe perturbation")
        assert st.best_candidate_risk > GAMMA
    assert len(r.statuses()) == len(stages) and not r.plans()
    best = [st.best_candidate_risk for st in r.statuses()]
    assert len(set(best)) == len(best)                  # each retry checked other controls
    diag = r.rh.diagnostics()
    assert diag["hold_stage"] == "sampled 3" and diag["hold_retries"] == 4
    assert diag["hold_lowest_risk"] == min(best)
    r.ids += 1
    r.hold(hold_id=3, estimate=Estimate(r.ids, state + [0.0, -0.1, 0.0], unc), executed=2)
    assert r.rh.diagnostics()["hold_stage"] == "configured"


def test_continuations_keep_the_segment_being_executed(car, world, services):
    r = Rig(car, world, services, use_reference=False)
    r.hold()
    r.work()
    (plan,) = r.plans()
    r.rh.on_event(SimEventData("executing", hold_id=1, plan_id=plan.plan_id,
                               planned_from=plan.planned_from, segments=1, plan_segments=4))
    for seg, offset in ((0, 0.0), (1, 0.03)):
        cur = r.plans()[-1]
        start = cur.states[seg * L] if seg == 0 else r.plans()[-1].states[L]
        est_state = start + np.array([0.0, offset, 0.0])
        est = Estimate(9000 + seg, est_state, r.uncertainty)
        idx = 0 if seg == 0 else 1
        r.rh.on_event(SimEventData("segment_start", hold_id=1, plan_id=cur.plan_id,
                                   segment=idx, estimate=est))
        r.work()
        new = r.plans()[-1]
        st = r.statuses()[-1]
        assert new.plan_id != cur.plan_id and st.kind == "plan", st.reason
        assert new.planned_from == est.id and (st.continues, st.segment) == (cur.plan_id, idx)
        # the frozen first segment is the one being executed
        np.testing.assert_allclose(new.states[:L + 1], cur.states[idx * L:idx * L + L + 1])
        np.testing.assert_allclose(new.controls[0], cur.controls[idx])
        err = TrackingSystem(car).error(est_state, cur.states[idx * L])
        np.testing.assert_allclose(st.mean_error, err, atol=1e-12)
        assert new.controls.shape[0] == cur.controls.shape[0] - idx
    # the same segment start again is not planned twice
    n = len(r.out)
    r.work()
    assert len(r.out) == n


def test_no_verified_plan_waits_retry_after(car, services):
    # the goal region lies inside a disc: no plan can be safe
    world = build_world(car, [0, 0, 0], [2.0, 0.0], 0.3, [{"center": [2.0, 0.0], "radius": 0.5}],
                        segments=2)
    alg = ReplannerSettings(max_nlp_calls=2, max_risk_calls=6)
    r = Rig(car, world, services, segments=2, use_reference=False, max_attempts=1,
            retry_after=3.0, algorithm=alg)
    r.hold()
    r.work()
    (st,) = r.statuses()
    assert st.kind == "infeasible" and st.reason and not r.plans()
    assert 0 < r.work(1.0) <= 2.0 and len(r.statuses()) == 1    # not before retry_after
    r.work(2.5)
    assert len(r.statuses()) == 2 and not r.plans()


def test_a_reference_from_before_the_checker_was_up_is_planned_once_it_answers(car, world,
                                                                                services):
    """The risk checker comes up after the simulator, the reference planner and the
    replanner (a node started late, or slow under load): its silence ends the hold's run at
    once, and the same hold's reference is planned and verified once it answers, with no
    new hold (no restart) -- never a run that waits on the silent service call by call."""
    check, plan = services
    calls = {"risk": 0, "plan": 0}
    up = {"risk": False}

    def late_check(scenario):
        calls["risk"] += 1
        if not up["risk"]:
            return RiskResult("", "", 0, scenario.threshold, valid=False, reason="/estimate_risk "
                              "not available, timed out or failed", invalid_kind=UNAVAILABLE)
        return check(scenario)

    def counted_plan(*a):
        calls["plan"] += 1
        return plan(*a)

    r = Rig(car, world, (late_check, counted_plan), retry_after=3.0)
    est, ref = r.hold_with_grazing_reference()
    (st,) = r.statuses()
    assert st.kind == "error" and "did not answer" in st.reason and not r.plans()
    assert calls == {"risk": 1, "plan": 0}      # one unanswered check, no NLP, no more attempts
    assert 0 < r.work(1.0) <= 2.0 and calls["risk"] == 1       # not before retry_after
    up["risk"] = True
    r.work(2.5)
    (plan_out,) = r.plans()
    done = r.statuses()[-1]
    assert done.kind == "plan" and done.hold_id == 1 and done.used_reference
    assert done.initial_plan_id == ref.plan_id and plan_out.planned_from == est.id
    assert plan_out.risk.valid and plan_out.risk.safe and plan_out.risk.total_risk_upper <= GAMMA


def test_a_silent_planner_ends_the_run_at_once(car, world, services):
    check, _ = services
    calls = {"plan": 0}

    def silent_plan(start, goal, obstacles, segments, warm, tol):
        calls["plan"] += 1
        return PlanResult(False, UNAVAILABLE, "/plan_reference not available", np.zeros((1, 4)),
                          np.zeros((1, 2)), float("inf"), 0.0, 0)

    r = Rig(car, world, (check, silent_plan), use_reference=False)
    r.hold()
    r.work()
    (st,) = r.statuses()
    assert st.kind == "error" and "reference plan" in st.reason and calls["plan"] == 1


def test_a_reply_whose_certificate_does_not_certify_is_never_published(car, world, services):
    check, plan = services

    def flag_unsafe(scenario):          # the numbers are safe, the reply's flag is not
        res = check(scenario)
        return res, dataclasses.replace(Certificate.from_result(res), safe=False)
    r = Rig(car, world, (flag_unsafe, plan), use_reference=False)
    r.hold()
    r.work()
    assert not r.plans()
    sts = r.statuses()
    assert len(sts) == 3                                 # max_attempts, each refused
    for st in sts:
        assert st.kind == "infeasible" and "final whole-plan check did not confirm" in st.reason
        assert "not safe" in st.reason
    assert r.refused[-1][0] == "certificate"


def test_no_world_or_a_finished_run_plans_nothing(car, world, services):
    r = Rig(car, world, services, use_reference=False)
    r.rh.set_world(None, "obstacle radius must be a finite number > 0, got nan")
    r.hold()
    r.work(5.0)
    assert not r.out and r.rh.diagnostics()["world"] == "unusable"
    r.rh.set_world(world)
    r.rh.on_event(SimEventData("goal_reached", hold_id=1))
    r.work()
    assert not r.out


def test_every_algorithm_setting_is_a_parameter():
    fields = {f.name: f for f in settings_fields(RecedingHorizonSettings())}
    assert len(fields) == len(list(settings_fields(RecedingHorizonSettings())))   # unique
    for cls, prefix in ((ReplannerSettings, ""), (PerturbationSearch, "search_")):
        for f in dataclasses.fields(cls):
            if f.name in ("search", "goal_tolerance"):   # nested; set per world
                continue
            name = f.metadata.get("param") or prefix + f.name
            assert name in fields, name
            assert fields[name].description
    for name in ("replan_inflate", "max_nlp_calls", "max_time", "search_ranges",
                 "search_max_nlp_failures", "continuation_time", "reference_wait"):
        assert name in fields
    # the node's defaults for a waiting robot, the dataclass's everywhere else
    assert fields["max_nlp_calls"].default == 20 and fields["max_time"].default == 120.0
    s = settings_from_values(RecedingHorizonSettings(),
                             {"search_steps": 6, "replan_inflate": 0.2, "max_time": 30})
    assert s.algorithm.search.steps == 6 and s.algorithm.replan_inflate == 0.2
    assert s.algorithm.max_time_s == 30.0
    for bad in ({"search_order": "spiral"}, {"min_segments": 30}, {"threshold": 2.0},
                {"search_ranges": (0.1,)}, {"search_range_fraction": 0.0}):
        with pytest.raises(ConfigError):
            s2 = settings_from_values(RecedingHorizonSettings(), bad)
            # ranges are checked against the system when the grid is built
            s2.algorithm.search.ranges_for(load_system_config("car"))
