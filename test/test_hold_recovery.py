"""A hold whose estimate admits no safe motion ends, without ROS or DDS.

The closed loop of the simulator's and the replanner's executives on the shipped car world,
seed 0 (the demo's), with the demo's planner inflation (0.1 m) and the replanner node's
defaults, but no plans prepared on the move: every segment end is a hold, as when a loaded
machine misses every continuation. The third hold lies 0.14 m past the first disc with an
estimate std of 0.05 m: every control of its first segment is above the threshold
(test_replanner_executive checks that at the top speed), so a replanner retrying one search
from that fixed estimate held the robot there for ever. Now its retries escalate
(configured, widened, sampled ...: none publishes an unsafe plan) and the simulator
re-localises the robot at rest (a new estimate with a smaller spread), from which a plan is
verified; the car reaches the goal, every executed plan certified.
"""
from __future__ import annotations

import numpy as np
import pytest

from density_planner_ros.core.executive.certificate import Certificate
from density_planner_ros.core.executive.events import RunStatus, SimEventData
from density_planner_ros.core.executive.replanner import PlanOut, RecedingHorizon
from density_planner_ros.core.executive.replanner_settings import RecedingHorizonSettings
from density_planner_ros.core.executive.replanner_services import direct_services
from density_planner_ros.core.executive.simulator import PlanInput, SimSession, SimulatorSettings
from density_planner_ros.core.model.config import load_system_config
from density_planner_ros.core.planning.replan_settings import ReplannerSettings
from density_planner_ros.core.world.demo_worlds import default_world_path, load_world

GAMMA = 1e-4
#: fake seconds per loop: the replanner's retry_after (3 s) passes every second loop
TICK = 2.5


class Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture(scope="module")
def car():
    return load_system_config("car")


def test_a_hold_with_no_safe_motion_is_relocalised_and_the_car_reaches_the_goal(car):
    world = load_world(default_world_path("car"), car)
    check, plan = direct_services(car, inflate=0.1)
    clock = Clock()
    sim_out: list = []
    rh_out: list = []
    sim = SimSession(car, world, SimulatorSettings(seed=0, execute_segments=1),
                     lambda: int(clock.t * 1e9), sim_out.append, session=5)
    settings = RecedingHorizonSettings(
        segments=world.segments, continue_on_move=False,
        algorithm=ReplannerSettings(max_nlp_calls=20, max_time_s=120.0, replan_inflate=0.3))
    rh = RecedingHorizon(car, settings, check, plan, rh_out.append, clock=clock)
    rh.set_world(world)
    sim.start()
    holds: dict[int, list] = {}            # hold_id -> the estimates it was announced with
    statuses: list[RunStatus] = []
    plans: list[PlanOut] = []
    for _ in range(80):
        if sim.mode == "finished":
            break
        for ev in [o for o in sim_out if isinstance(o, SimEventData)]:
            rh.on_event(ev)
            if ev.kind == "holding":
                seen = holds.setdefault(ev.hold_id, [])
                if not seen or seen[-1].id != ev.estimate.id:
                    seen.append(ev.estimate)
        sim_out.clear()
        clock.t += TICK
        rh.work_once()
        for o in rh_out:
            if isinstance(o, RunStatus):
                statuses.append(o)
            elif isinstance(o, PlanOut):
                plans.append(o)
                sim.offer_report(Certificate.from_result(o.risk, plan_id=o.plan_id,
                                                         frame_id="map"))
                sim.offer_plan(PlanInput(o.plan_id, o.planned_from, o.states, o.controls,
                                         o.steps_per_segment, "map", int(clock.t * 1e9)))
        rh_out.clear()
        sim.advance(world.steps_per_segment)
    assert sim.outcome == "goal_reached", [s.reason for s in statuses[-4:]]
    assert sim.min_clearance > 0
    # every plan the robot executed was verified for the estimate it was planned from
    assert sim.accepted >= len(holds) - 1
    for p in plans:
        assert p.risk.valid and p.risk.safe and p.risk.total_risk_upper <= GAMMA
    # the hold past the first disc: its first estimate admitted nothing; the retries
    # escalated, and a re-localised estimate (smaller spread) was planned from
    stuck = next(h for h, ests in holds.items() if len(ests) > 1)
    first, *later = holds[stuck]
    tried = [s for s in statuses if s.hold_id == stuck and s.planned_from == first.id]
    assert tried and all(s.kind == "infeasible" for s in tried)
    assert any(s.reason.startswith("stage widened: ") for s in tried)
    done = next(p for p in plans if p.hold_id == stuck)
    est = next(e for e in later if e.id == done.planned_from)
    assert max(est.uncertainty.std) < max(first.uncertainty.std)
    assert np.linalg.norm(est.state[:2] - first.state[:2]) < 0.2     # the same robot at rest
