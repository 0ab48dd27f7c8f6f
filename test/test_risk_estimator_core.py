"""The risk estimator's checks without ROS (core/executive/risk_estimator.py): every rule
refuses with its one-line reason and /diagnostics kind, in the documented order, never
as safe; a plan that passes is estimated on the scenario its inputs describe.

The world: the car from rest at the origin driving 4 segments x 10 steps at 0.5 m/s
along x, one disc 0.2 m in radius centred 0.3 m beside the path's midpoint. Real parts:
the shipped network flow and the importance estimator.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from density_planner_ros.core.executive.risk_estimator import (RiskChecker,
                                                               RiskEstimatorSettings,
                                                               StartInput, TrajectoryInput,
                                                               WorldInput)
from density_planner_ros.core.model.systems import TrackingSystem
from density_planner_ros.core.model.uncertainty import InitialUncertainty
from density_planner_ros.core.risk.risk_model import RiskModelSettings, make_risk_model
from density_planner_ros.core.world.geometry import Obstacle
from density_planner_ros.core.world.scenario import build_scenario

NOW = 1_700_000_000 * 10**9          # the checker's clock [ns]
L = 10
OBSTACLE = Obstacle((1.0, 0.3), 0.2)


@pytest.fixture(scope="module")
def model(car_config):
    return make_risk_model(RiskModelSettings(), car_config)


@pytest.fixture(scope="module")
def path(car_config):
    u = np.array([[0.5, 0.0]] * 4)
    states = TrackingSystem(car_config).reference_rollout(np.zeros(car_config.state_dim), u, L)
    return states, u


class Rig:
    """A checker with the node's default settings, its refusals collected."""

    def __init__(self, config, model, **settings) -> None:
        self.refused: list[tuple[str, str]] = []
        flow, estimator = model
        self.checker = RiskChecker(config, RiskEstimatorSettings(**settings),
                                   RiskModelSettings(), flow, estimator, lambda: NOW,
                                   on_refused=lambda k, r: self.refused.append((k, r)))

    def refusal(self, plan, start=None, obstacles=None) -> tuple[str, str]:
        """The one refusal ``check`` makes: (kind, reason); the result is never safe."""
        result = self.checker.check(plan, start, obstacles)
        assert not result.valid and not result.safe
        assert len(self.refused) == 1 and self.refused[0][1] == result.reason
        assert "\n" not in result.reason
        assert self.checker.last_scenario is None
        kind = self.refused.pop()[0]
        assert result.invalid_kind == ("stale" if kind == "stale" else "input")
        return kind, result.reason


def plan_of(states, controls, **kw) -> TrajectoryInput:
    return TrajectoryInput(states, controls, L, **{"frame_id": "map", "stamp_ns": NOW, **kw})


def start_at(pose, config, **kw) -> StartInput:
    return StartInput(np.asarray(pose, float), InitialUncertainty.from_config(config),
                      "state estimate", "state estimate", **{"frame_id": "map",
                                                             "stamp_ns": NOW, **kw})


def test_a_plan_that_passes_is_estimated_on_the_scenario_its_inputs_describe(
        car_config, model, path):
    """The result equals the estimator's on the scenario built directly from the same
    plan, obstacle, the start's offset as the initial mean and the default threshold."""
    states, u = path
    rig = Rig(car_config, model)
    assert rig.checker.set_world(WorldInput("car", "map", (OBSTACLE,))) is None
    pose = states[0] + np.array([0.05, -0.02, 0.0, 0.0][:car_config.state_dim])
    got = rig.checker.check(plan_of(states, u), start_at(pose, car_config))
    assert got.valid and rig.refused == []
    assert rig.checker.last_scenario is not None
    flow, estimator = model
    unc = InitialUncertainty.from_config(car_config)
    mean = TrackingSystem(car_config).error(pose, states[0])
    direct = estimator.estimate(build_scenario(
        car_config, states[0], u, L, [OBSTACLE], initial_std=list(unc.std),
        disturbance_bounds=list(unc.disturbance_bounds), initial_mean=list(mean),
        threshold=1e-4, horizon=flow.horizon), flow)
    assert got.total_risk == direct.total_risk
    assert got.total_risk_upper == direct.total_risk_upper
    assert got.safe == direct.safe
    # a request's own obstacles replace the world: none near the path, zero risk
    far = rig.checker.check(plan_of(states, u), None, (Obstacle((1.0, 3.0), 0.2),))
    assert far.valid and far.safe and far.total_risk == 0.0


def test_each_rule_refuses_with_its_kind_and_reason(car_config, model, path):
    states, u = path
    rig = Rig(car_config, model, max_segments=3, max_pairs=7)
    assert rig.refusal(plan_of(None, None, problem="trajectory dims (3, 2) do not match")) \
        == ("input", "trajectory dims (3, 2) do not match")
    ok = plan_of(states[:3 * L + 1], u[:3])
    # content: too many segments, segments longer than the flow horizon, not a rollout
    assert rig.refusal(plan_of(states, u)) == ("input", "4 segments exceed max_segments 3")
    long = TrackingSystem(car_config).reference_rollout(states[0], u[:1], 60)
    kind, why = rig.refusal(TrajectoryInput(long, u[:1], 60, "map", NOW))
    assert (kind, why) == ("input", "steps_per_segment 60 exceeds the flow horizon 50")
    bent = states[:3 * L + 1].copy()
    bent[12, 1] += 0.01
    kind, why = rig.refusal(plan_of(bent, u[:3]))
    assert kind == "input" and why.startswith("states are not the Euler rollout") \
        and "state 12: coordinate 1 off by 0.01 m" in why
    turned = states[:3 * L + 1].copy()
    turned[5, -1] += 2 * np.pi                   # the heading modulo 2 pi: the same plan
    # the world: none yet, then an unusable one (the usable one before it is dropped)
    kind, why = rig.refusal(plan_of(turned, u[:3]))
    assert (kind, why) == ("scenario", "no obstacles: no /scenario received and the request "
                           "does not carry obstacles")
    assert rig.checker.set_world(WorldInput("car", "map", (OBSTACLE,))) is None
    assert rig.checker.set_world(WorldInput("hovercraft", "map", (OBSTACLE,))) == \
        "scenario is for system 'hovercraft', this node runs 'car'"
    assert rig.refused.pop() == ("scenario", "unusable /scenario: scenario is for system "
                                 "'hovercraft', this node runs 'car'")
    assert rig.checker.world is None
    assert rig.refusal(ok) == ("scenario", "the latest /scenario is unusable: scenario is "
                               "for system 'hovercraft', this node runs 'car'")
    assert rig.checker.set_world(WorldInput("car", "odom", (OBSTACLE,))).startswith(
        "frame mismatch: scenario in 'odom'")
    rig.refused.pop()
    assert rig.checker.set_world(WorldInput("car", "", problem="obstacle 0: radius -1")) == \
        "obstacle 0: radius -1"
    rig.refused.pop()
    assert rig.refusal(ok)[1] == "the latest /scenario is unusable: obstacle 0: radius -1"
    assert rig.checker.set_world(WorldInput("car", "", (OBSTACLE, OBSTACLE, OBSTACLE))) is None
    # the size: 3 segments x 3 obstacles = 9 pairs > max_pairs 7
    assert rig.refusal(ok) == ("size", "too large a check: 3 segments x 3 obstacles = 9 "
                               "segment-obstacle pairs exceed max_pairs 7")
    obstacles = (OBSTACLE,)
    # the frames: the plan's, the start's, the world's (empty = frame_id)
    kind, why = rig.refusal(plan_of(states[:3 * L + 1], u[:3], frame_id="odom"), None,
                            obstacles)
    assert (kind, why) == ("frame", "frame mismatch: plan in 'odom', this node works in "
                           "'map' (frame_id)")
    kind, why = rig.refusal(ok, start_at(states[0], car_config, frame_id="base_link"),
                            obstacles)
    assert kind == "frame" and "state estimate in 'base_link'" in why
    # the start: 0.6 m off (start_tolerance 0.5 m)
    off = states[0] + np.array([0.0, 0.6, 0.0, 0.0][:car_config.state_dim])
    kind, why = rig.refusal(ok, start_at(off, car_config), obstacles)
    assert (kind, why) == ("start", "the plan starts 0.6 m and 0 rad from the state estimate "
                           "(start_tolerance 0.5 m, start_heading_tolerance 0.5 rad)")
    # the stamps: the start's before the plan's; an unstamped one counts from its arrival
    old = NOW - 6 * 10**9
    kind, why = rig.refusal(plan_of(states[:3 * L + 1], u[:3], stamp_ns=old),
                            start_at(states[0], car_config, stamp_ns=NOW + 10**9), obstacles)
    assert (kind, why) == ("stale", "state estimate is stamped 1 s in the future "
                           "(future_tolerance 0.5 s)")
    kind, why = rig.refusal(plan_of(states[:3 * L + 1], u[:3], stamp_ns=0, received_ns=old),
                            None, obstacles)
    assert (kind, why) == ("stale", "plan is unstamped and arrived 6 s ago (max_age 5 s)")
    # some model must follow every sample of the initial support: 10 x the default spread
    # is beyond the car's max_initial_std
    unc = InitialUncertainty.from_config(car_config)
    wide = dataclasses.replace(start_at(states[0], car_config), uncertainty=dataclasses.replace(
        unc, std=tuple(10 * s for s in unc.std)))
    kind, why = rig.refusal(ok, wide, obstacles)
    assert kind == "input" and "exceeds the car's max_initial_std" in why
    # and what passes every rule is estimated: the heading modulo 2 pi is the same plan
    passed = rig.checker.check(plan_of(turned, u[:3]), None, obstacles)
    assert passed.valid and rig.refused == []


def test_the_first_problem_is_the_one_reported(car_config, model, path):
    """A plan off its start, in another frame and stale is refused for its frame (the
    frame rule comes before the start and the stamps); content problems come first."""
    states, u = path
    rig = Rig(car_config, model)
    off = states[0] + np.array([0.0, 2.0, 0.0, 0.0][:car_config.state_dim])
    plan = plan_of(states, u, frame_id="odom", stamp_ns=NOW - 60 * 10**9)
    assert rig.refusal(plan, start_at(off, car_config), (OBSTACLE,))[0] == "frame"
    assert rig.refusal(dataclasses.replace(plan, frame_id="map"), start_at(off, car_config),
                       (OBSTACLE,))[0] == "start"
    bent = states.copy()
    bent[3, 0] += 1.0
    assert rig.refusal(dataclasses.replace(plan, states=bent), start_at(off, car_config),
                       None)[1].startswith("states are not the Euler rollout")


def test_settings_replaced_at_run_time_apply_to_the_next_check(car_config, model, path):
    states, u = path
    rig = Rig(car_config, model)
    plan = plan_of(states, u)
    assert rig.checker.check(plan, None, (OBSTACLE,)).valid
    rig.checker.settings = dataclasses.replace(rig.checker.settings, max_segments=2)
    assert rig.refusal(plan, None, (OBSTACLE,)) == ("input", "4 segments exceed "
                                                    "max_segments 2")
    rig.checker.settings = RiskEstimatorSettings()
    rig.checker.model = dataclasses.replace(rig.checker.model, threshold=0.5)
    result = rig.checker.check(plan, None, (OBSTACLE,))
    assert result.valid and result.threshold == 0.5
    assert rig.checker.invalid("x").threshold == 0.5


def test_settings_out_of_range_are_refused_with_one_line():
    from density_planner_ros.core.model.config import ConfigError
    with pytest.raises(ConfigError, match="max_pairs must be in 1..10000, got 0"):
        RiskEstimatorSettings(max_pairs=0)
    with pytest.raises(ConfigError, match="start_heading_tolerance"):
        RiskEstimatorSettings(start_heading_tolerance=4.0)
