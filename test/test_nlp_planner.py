"""The Appendix C NLP reference planner, with real ipopt solves.

Every check is made on the returned plan (controls and their Euler rollout), the
thing a tracker would follow, not on solver internals.
"""
from __future__ import annotations

import numpy as np
import pytest

from density_planner_ros.core.model.config import ConfigError, load_system_config
from density_planner_ros.core.world.geometry import Obstacle, clearance
from density_planner_ros.core.planning.nlp_planner import PlannerSettings, PlanResult, ReferencePlanner
from density_planner_ros.core.model.systems import TrackingSystem

CAR_START = np.array([0.0, 0.0, 0.0])
CAR_GOAL = np.array([8.0, 0.0])
CAR_OBSTACLE = Obstacle((4.0, 0.3), 0.5)
HOV_START = np.array([0.0, 0.0, 0.0, 0.0])
HOV_GOAL = np.array([6.0, 1.0, 1.5])
HOV_OBSTACLE = Obstacle((3.0, 0.3, 0.8), 0.6)   # sphere on the straight line to the goal


@pytest.fixture(scope="module")
def car() -> ReferencePlanner:
    return ReferencePlanner(load_system_config("car"))


@pytest.fixture(scope="module")
def hovercraft() -> ReferencePlanner:
    return ReferencePlanner(load_system_config("hovercraft"))


@pytest.fixture(scope="module")
def car_plan(car: ReferencePlanner) -> PlanResult:
    return car.plan(CAR_START, CAR_GOAL, [CAR_OBSTACLE])


def assert_valid_plan(planner: ReferencePlanner, result: PlanResult, start: np.ndarray,
                      goal: np.ndarray, obstacles: list[Obstacle]) -> None:
    """A successful plan: executable, dynamically exact, in the goal region, collision-free."""
    cfg, st = planner.config, planner.settings
    n_seg = result.controls.shape[0]
    assert result.success, result.message
    assert result.status == "solved"
    assert result.controls.shape == (n_seg, cfg.control_dim)
    assert result.states.shape == (n_seg * st.steps_per_segment + 1, cfg.state_dim)
    rollout = TrackingSystem(cfg).reference_rollout(start, result.controls,
                                                    st.steps_per_segment)
    np.testing.assert_allclose(result.states, rollout, atol=1e-6, rtol=0)
    assert np.all(result.controls >= np.asarray(cfg.control_low))
    assert np.all(result.controls <= np.asarray(cfg.control_high))
    p = cfg.position_dim
    assert np.linalg.norm(result.states[-1, :p] - goal[:p]) <= st.goal_tolerance
    assert clearance(result.states[:, :p], obstacles).min() >= -1e-6
    assert result.slack_sq_sum <= st.slack_tolerance
    assert result.collision_free
    assert result.iterations > 0 and result.solve_time_s > 0


def test_car_plan_avoids_circle_and_reaches_goal(car: ReferencePlanner,
                                                  car_plan: PlanResult) -> None:
    assert_valid_plan(car, car_plan, CAR_START, CAR_GOAL, [CAR_OBSTACLE])
    # The obstacle sits on the straight line, so the plan must actually swerve.
    assert np.abs(car_plan.states[:, 1]).max() > 0.1


def test_hovercraft_plan_avoids_sphere_and_reaches_goal(hovercraft: ReferencePlanner) -> None:
    result = hovercraft.plan(HOV_START, HOV_GOAL, [HOV_OBSTACLE])
    assert_valid_plan(hovercraft, result, HOV_START, HOV_GOAL, [HOV_OBSTACLE])
    assert result.states[-1, 2] > 1.0   # it climbed: the z dynamics are in the NLP


def test_goal_may_be_a_full_state_of_which_only_the_position_counts(
        car: ReferencePlanner, car_plan: PlanResult) -> None:
    result = car.plan(CAR_START, [8.0, 0.0, 2.5], [CAR_OBSTACLE])
    np.testing.assert_allclose(result.controls, car_plan.controls, atol=1e-9)


def test_goal_beyond_speed_limit_is_infeasible_without_solving(car: ReferencePlanner) -> None:
    # 10 s at 2 m/s covers at most 20 m.
    result = car.plan(CAR_START, [25.0, 0.0], [CAR_OBSTACLE])
    assert not result.success
    assert result.status == "infeasible"
    assert "unreachable" in result.message
    assert result.iterations == 0
    assert result.states.shape == (501, 3) and result.controls.shape == (10, 2)


def test_goal_behind_the_car_within_one_segment_is_infeasible(car: ReferencePlanner) -> None:
    # Close enough for the speed check, but turning around needs pi rad at 1 rad/s > 1 s.
    result = car.plan(CAR_START, [-1.0, 0.0], [], segments=1)
    assert not result.success
    assert result.status == "infeasible"
    assert "Infeasible_Problem_Detected" in result.message


def test_unconverged_solve_returns_last_iterate_as_executable_plan() -> None:
    planner = ReferencePlanner(load_system_config("car"), PlannerSettings(max_iter=3))
    result = planner.plan(CAR_START, CAR_GOAL, [CAR_OBSTACLE])
    assert not result.success
    assert result.status == "failed"
    assert "Maximum_Iterations_Exceeded" in result.message
    assert result.iterations == 3
    cfg = planner.config
    assert np.all((result.controls >= cfg.control_low) & (result.controls <= cfg.control_high))
    rollout = TrackingSystem(cfg).reference_rollout(CAR_START, result.controls, 50)
    np.testing.assert_allclose(result.states, rollout, atol=1e-12, rtol=0)


@pytest.mark.parametrize("start", [[1.0, 0.0, 0.0], [1.4, 0.0, 0.0], [1.2974, 0.0094, -0.095],
                                   [1.6019, 0.0495, -0.0246], [1.6298, -0.0054, -0.1206]])
def test_a_disc_on_the_straight_line_is_passed_from_a_detour_guess(car: ReferencePlanner,
                                                                   start) -> None:
    """A cold start 0.1-0.7 m before a disc right on the line to the goal (a re-plan from
    a state the replanner reached): ipopt, started from the straight pursuit guess, sits on
    the ridge between passing left and right and runs out of iterations; the planner then
    starts it from a guess that passes the disc on one side, and the plan is solved and
    collision-free."""
    planner = ReferencePlanner(car.config, PlannerSettings(segments=4, goal_tolerance=0.15))
    disc = Obstacle((2.0, 0.0), 0.3)
    result = planner.plan(start, [5.0, 0.0], [disc])
    assert result.success and result.collision_free, result.message
    assert "from a guess passing the first obstacle" in result.message
    assert "straight guess gave ipopt: Maximum_Iterations_Exceeded" in result.message
    assert clearance(result.states[:, :2], [disc]).min() >= -1e-6
    assert np.linalg.norm(result.states[-1, :2] - [5.0, 0.0]) <= 0.15 + 1e-6


def test_goal_inside_obstacle_converges_but_is_not_collision_free(
        car: ReferencePlanner) -> None:
    # Decision: slacks make collision avoidance soft (the paper's Appendix C), so the
    # NLP converges and reaches the goal region (success=True), but the plan reports
    # positive slack and collision_free=False instead of claiming safety.
    obstacle = Obstacle((8.0, 0.0), 0.6)
    result = car.plan(CAR_START, CAR_GOAL, [obstacle])
    assert result.success and result.status == "solved", result.message
    # The final state is within 0.3 m of the centre, so at least r^2 - 0.3^2 of slack.
    assert result.slack_sq_sum >= 0.6 ** 2 - 0.3 ** 2
    assert result.slack_sq_sum > car.settings.slack_tolerance
    assert not result.collision_free
    assert "not collision-free" in result.message
    assert clearance(result.states[:, :2], [obstacle]).min() < 0


def test_inflate_keeps_safety_distance(car: ReferencePlanner, car_plan: PlanResult) -> None:
    result = car.plan(CAR_START, CAR_GOAL, [CAR_OBSTACLE], inflate=0.5)
    assert result.success and result.collision_free, result.message
    dist = np.linalg.norm(result.states[:, :2] - np.array(CAR_OBSTACLE.center), axis=1)
    assert dist.min() >= CAR_OBSTACLE.radius + 0.5 - 1e-4
    # Without inflation the plan grazes the obstacle, so the margin really came from d.
    plain = np.linalg.norm(car_plan.states[:, :2] - np.array(CAR_OBSTACLE.center), axis=1)
    assert plain.min() < CAR_OBSTACLE.radius + 0.1


def test_warm_start_needs_fewer_iterations_than_cold(car: ReferencePlanner,
                                                     car_plan: PlanResult,
                                                     hovercraft: ReferencePlanner) -> None:
    # Strictly fewer (30 -> 26 car, 35 -> 10 hovercraft here), so an ignored warm
    # start, which would repeat the cold iterations exactly, fails this test.
    warm = car.plan(CAR_START, CAR_GOAL, [CAR_OBSTACLE], warm_start=car_plan)
    assert warm.success, warm.message
    assert warm.iterations < car_plan.iterations
    cold = hovercraft.plan(HOV_START, HOV_GOAL, [HOV_OBSTACLE])
    warm = hovercraft.plan(HOV_START, HOV_GOAL, [HOV_OBSTACLE], warm_start=cold)
    assert warm.success, warm.message
    assert warm.iterations < cold.iterations


def test_warm_start_for_the_remainder_of_a_plan(car: ReferencePlanner,
                                                car_plan: PlanResult) -> None:
    # The replanner's use: re-plan the last 7 segments from the end of segment 3,
    # seeded with the old plan's last 7 controls. (No iteration claim here: ipopt
    # restarts its barrier from scratch, so seeding with an optimum does not always
    # beat a cold start on an easy remainder.)
    L = car.settings.steps_per_segment
    mid = car_plan.states[3 * L]
    warm = car.plan(mid, CAR_GOAL, [CAR_OBSTACLE], segments=7, warm_start=car_plan)
    assert_valid_plan(car, warm, mid, CAR_GOAL, [CAR_OBSTACLE])
    assert warm.controls.shape == (7, 2)
    # The remainder of an optimal plan is (nearly) optimal for the remaining problem.
    np.testing.assert_allclose(warm.controls, car_plan.controls[3:], atol=1e-3)


def test_warm_start_control_array_with_fewer_segments(car: ReferencePlanner) -> None:
    coarse = np.tile([1.6, 0.0], (5, 1))   # 5 segments at 1.6 m/s ~ 10 segments at 0.8 m/s
    result = car.plan(CAR_START, CAR_GOAL, [CAR_OBSTACLE], warm_start=coarse)
    assert_valid_plan(car, result, CAR_START, CAR_GOAL, [CAR_OBSTACLE])


def test_cached_problems_do_not_leak_between_calls(car: ReferencePlanner,
                                                   car_plan: PlanResult) -> None:
    other = car.plan([1.0, 1.0, 0.5], [5.0, -1.0], [Obstacle((3.0, 0.0), 0.4)])
    assert other.success, other.message
    again = car.plan(CAR_START, CAR_GOAL, [CAR_OBSTACLE])
    np.testing.assert_array_equal(again.controls, car_plan.controls)
    assert again.iterations == car_plan.iterations


@pytest.mark.parametrize("start, goal, obstacles, match", [
    ([0.0, float("nan"), 0.0], [8.0, 0.0], [CAR_OBSTACLE], "start must be finite"),
    ([0.0, 0.0], [8.0, 0.0], [CAR_OBSTACLE], "start must be a full car state"),
    ([0.0, 0.0, 0.0], [8.0, 0.0, 0.0, 0.0], [CAR_OBSTACLE], "goal must have 2"),
    ([0.0, 0.0, 0.0], [8.0], [CAR_OBSTACLE], "goal must have 2"),
    ([0.0, 0.0, 0.0], [8.0, 0.0], [Obstacle((4.0, 0.3, 0.0), 0.5)], "3 coordinates"),
])
def test_bad_inputs_raise_config_error(car: ReferencePlanner, start, goal, obstacles,
                                       match) -> None:
    with pytest.raises(ConfigError, match=match):
        car.plan(start, goal, obstacles)


def test_bad_options_raise_config_error(car: ReferencePlanner) -> None:
    with pytest.raises(ConfigError, match="inflate"):
        car.plan(CAR_START, CAR_GOAL, [CAR_OBSTACLE], inflate=-0.1)
    with pytest.raises(ConfigError, match="segments"):
        car.plan(CAR_START, CAR_GOAL, [CAR_OBSTACLE], segments=0)
    with pytest.raises(ConfigError, match="warm_start"):
        car.plan(CAR_START, CAR_GOAL, [CAR_OBSTACLE], warm_start=np.zeros((10, 3)))


@pytest.mark.parametrize("field, value", [
    ("segments", 0), ("steps_per_segment", 2.5), ("goal_tolerance", 0.0),
    ("effort_weight", float("nan")), ("max_iter", True), ("max_cpu_time", -1.0),
    ("slack_tolerance", -1e-9),
])
def test_planner_settings_are_validated(field: str, value) -> None:
    with pytest.raises(ValueError, match=field):
        PlannerSettings(**{field: value})


def test_segments_longer_than_the_model_horizon_are_rejected() -> None:
    with pytest.raises(ConfigError, match="horizon"):
        ReferencePlanner(load_system_config("car"), PlannerSettings(steps_per_segment=60))
