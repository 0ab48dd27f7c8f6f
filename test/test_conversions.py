"""Message <-> core conversions of the nodes, without spinning ROS.

Messages are plain Python objects; CDR serialisation needs no ROS context either, so
every message and service type is also checked to survive serialise -> deserialise.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("rclpy")
density_planner_msgs = pytest.importorskip("density_planner_msgs")

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from density_planner_msgs.msg import (Obstacle as ObstacleMsg, ReferenceTrajectory,  # noqa: E402
                                      RiskReport, Scenario, SegmentRisk as SegmentRiskMsg)
from density_planner_msgs.srv import EstimateRisk, PlanReference  # noqa: E402
from density_planner_ros.core.model.config import ConfigError  # noqa: E402
from density_planner_ros.core.world.geometry import Obstacle  # noqa: E402
from density_planner_ros.core.risk import RiskResult, SegmentRisk  # noqa: E402
from density_planner_ros.core.model.systems import TrackingSystem, wrap_angle  # noqa: E402
from density_planner_ros.core.model.uncertainty import InitialUncertainty  # noqa: E402
from density_planner_ros.core.world.demo_worlds import (build_world, default_world_path,  # noqa: E402
                                            load_world, world_from_dict)
from density_planner_ros.nodes import conversions as cv  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402


@pytest.fixture(params=["car", "hovercraft"])
def config(request, car_config, hover_config):
    return car_config if request.param == "car" else hover_config


def _plan(config, segments=3, L=50):
    controls = np.tile(np.asarray(config.control_low) + 0.3 * (
        np.asarray(config.control_high) - np.asarray(config.control_low)), (segments, 1))
    start = np.arange(config.state_dim, dtype=float) * 0.1
    return TrackingSystem(config).reference_rollout(start, controls, L), controls


# ----------------------------------------------------------------- obstacles, worlds
def test_obstacles_round_trip_in_2d_and_3d():
    o2 = Obstacle((1.0, -2.0), 0.5)
    m = cv.obstacle_to_msg(o2)
    assert (m.center.x, m.center.y, m.center.z, m.radius) == (1.0, -2.0, 0.0, 0.5)
    assert cv.obstacle_from_msg(m, 2) == o2
    o3 = Obstacle((1.0, -2.0, 0.7), 0.25)
    assert cv.obstacle_from_msg(cv.obstacle_to_msg(o3), 3) == o3


def test_obstacle_from_msg_rejects_bad_radius():
    m = ObstacleMsg(radius=-1.0)
    with pytest.raises(ConfigError, match="radius"):
        cv.obstacle_from_msg(m, 2)
    m.radius = float("nan")
    with pytest.raises(ConfigError):
        cv.obstacle_from_msg(m, 2)


@pytest.mark.parametrize("system", ["car", "hovercraft"])
def test_shipped_worlds_load_and_round_trip_through_scenario(system):
    world = load_world(default_world_path(system))
    assert world.system == system and world.obstacles and world.segments >= 1
    msg = cv.world_to_msg(world, frame_id="map")
    assert msg.header.frame_id == "map" and msg.system == system
    back = cv.world_from_msg(deserialize_message(serialize_message(msg), Scenario), world.config)
    np.testing.assert_array_equal(back.start, world.start)
    np.testing.assert_array_equal(back.goal, world.goal)
    assert back.goal_tolerance == world.goal_tolerance
    assert back.obstacles == world.obstacles


def test_world_validation_gives_one_line_reasons(car_config):
    base = {"system": "car", "start": [0, 0, 0], "goal": [1, 0], "goal_tolerance": 0.3}
    assert world_from_dict(base).segments == 8
    for bad, match in [({"goal": [1]}, "goal must have"), ({"goal_tolerance": 0}, "goal_tolerance"),
                       ({"segments": 0}, "segments"), ({"steps_per_segment": 51}, "steps_per_segment"),
                       ({"colour": "red"}, "unknown world keys"), ({"start": [0, 0]}, "start"),
                       ({"obstacles": [{"center": [1, 2, 3], "radius": 1}]}, "coordinates"),
                       ({"threshold": 2}, "threshold")]:
        with pytest.raises(ConfigError, match=match) as info:
            world_from_dict({**base, **bad})
        assert "\n" not in str(info.value)
    with pytest.raises(ConfigError, match="does not exist"):
        load_world("no_such_world")
    with pytest.raises(ConfigError, match="not 'car'"):
        world_from_dict({**base, "system": "hovercraft", "start": [0, 0, 0, 0], "goal": [1, 0, 0]},
                        car_config)


def test_scenario_for_another_system_is_refused(car_config, hover_config):
    world = build_world(car_config, [0, 0, 0], [1, 0], 0.3)
    with pytest.raises(ConfigError, match="system"):
        cv.world_from_msg(cv.world_to_msg(world), hover_config)


# ----------------------------------------------------------------- trajectories
def test_trajectory_round_trip(config):
    states, controls = _plan(config)
    msg = cv.trajectory_to_msg(config, states, controls, 50, plan_id=7, frame_id="odom")
    assert msg.plan_id == 7 and msg.state_dim == config.state_dim and msg.dt == config.dt
    assert len(msg.states) == states.size and len(msg.controls) == controls.size
    msg = deserialize_message(serialize_message(msg), ReferenceTrajectory)
    s2, c2, L = cv.trajectory_from_msg(msg, config)
    np.testing.assert_array_equal(s2, states)
    np.testing.assert_array_equal(c2, controls)
    assert L == 50


def test_trajectory_from_msg_rejects_malformed(car_config, hover_config):
    states, controls = _plan(car_config)
    good = cv.trajectory_to_msg(car_config, states, controls, 50)

    def variant(**changes):
        m = deserialize_message(serialize_message(good), ReferenceTrajectory)
        for k, v in changes.items():
            setattr(m, k, v)
        return m

    cases = [(variant(system="hovercraft"), "system"), (variant(dt=0.05), "dt"),
             (variant(state_dim=4), "dims"), (variant(controls=[1.0, 0.0, 1.0]), "multiple"),
             (variant(states=list(good.states)[:-3]), "states must hold"),
             (variant(steps_per_segment=0), "steps_per_segment"),
             (variant(states=[math.nan] + list(good.states)[1:]), "non-finite")]
    for msg, match in cases:
        with pytest.raises(ConfigError, match=match):
            cv.trajectory_from_msg(msg, car_config)
    with pytest.raises(ConfigError):
        cv.trajectory_to_msg(car_config, states[:-1], controls, 50)


# ----------------------------------------------------------------- state estimates
@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5, math.pi - 1e-3])
def test_odometry_round_trips_state_and_uncertainty(config, yaw):
    state = np.arange(config.state_dim, dtype=float) * 0.3 + 1.0
    state[-1] = yaw
    std = tuple(0.05 + 0.02 * i for i in range(config.error_dim))
    bounds = tuple(0.01 + 0.01 * i for i in range(config.disturbance_dim))
    unc = InitialUncertainty(std, bounds)
    msg = cv.state_to_odometry(config, state, unc, velocity=np.ones(config.control_dim),
                               frame_id="map", child_frame_id="base")
    msg = deserialize_message(serialize_message(msg), Odometry)
    q = cv.state_from_odometry(msg, config)
    np.testing.assert_allclose(q[:-1], state[:-1], atol=1e-12)
    assert abs(wrap_angle(q[-1] - yaw)) < 1e-9
    back = cv.uncertainty_from_odometry(msg, config)
    np.testing.assert_allclose(back.std, std, rtol=1e-9)
    np.testing.assert_allclose(back.disturbance_bounds, bounds, rtol=1e-9)
    cov = np.asarray(msg.pose.covariance).reshape(6, 6)
    np.testing.assert_allclose(cov, cov.T, atol=1e-15)
    assert cov[5, 5] == pytest.approx(std[-1] ** 2)
    # the world-frame xy block is the body-frame diagonal rotated: same trace and determinant
    assert np.trace(cov[:2, :2]) == pytest.approx(std[0] ** 2 + std[1] ** 2)
    assert msg.twist.twist.linear.x == 1.0 and msg.twist.twist.angular.z == 1.0


def test_zero_covariance_means_default_uncertainty(config):
    msg = cv.state_to_odometry(config, np.zeros(config.state_dim))
    unc = cv.uncertainty_from_odometry(msg, config)
    assert unc.std == tuple(config.initial_std)
    assert unc.disturbance_bounds == tuple(config.disturbance_bounds)


def test_degenerate_covariance_is_refused(car_config):
    msg = cv.state_to_odometry(car_config, np.zeros(3), InitialUncertainty((0.1, 0.1, 0.05),
                                                                           (0.05, 0.05)))
    cov = list(msg.pose.covariance)
    cov[35] = 0.0                                  # yaw variance zero, x/y not
    msg.pose.covariance = cov
    with pytest.raises(ConfigError, match="positive"):
        cv.uncertainty_from_odometry(msg, car_config)
    msg.pose.pose.orientation.w = 0.0              # zero quaternion
    with pytest.raises(ConfigError, match="quaternion"):
        cv.state_from_odometry(msg, car_config)


def test_noisy_estimate_error_follows_the_initial_uncertainty(config):
    """error(true, estimate) is a draw of the truncated Gaussian: planning from the
    estimate with that uncertainty is exactly the situation the risk check assumes."""
    rng = np.random.default_rng(3)
    unc = InitialUncertainty.from_config(config)
    tracker = TrackingSystem(config)
    true = np.arange(config.state_dim, dtype=float) * 0.2
    true[-1] = 1.1
    errs = np.array([tracker.error(true, cv.noisy_estimate(config, true, unc, rng))
                     for _ in range(4000)])
    std = np.asarray(unc.std)
    assert unc.cut == config.truncation_sigma == 5.0
    assert np.all(np.abs(errs) <= unc.cut * std + 1e-9)           # truncated at 5 sigma
    assert np.abs(errs / std).max() > 3.0                         # not at 3 any more
    # a Gaussian truncated at 5 sigma has std 0.99998 sigma
    np.testing.assert_allclose(errs.std(axis=0), std, rtol=0.06)
    np.testing.assert_allclose(errs.mean(axis=0), 0.0, atol=0.1 * std.max())


def test_mean_error_and_estimate_pose_are_inverse(config):
    start = np.arange(config.state_dim, dtype=float) * 0.4
    mean = np.linspace(-0.05, 0.05, config.error_dim)
    pose = cv.estimate_pose_for_mean(config, mean, start)
    np.testing.assert_allclose(cv.estimate_mean_error(config, pose, start), mean, atol=1e-12)
    np.testing.assert_array_equal(cv.estimate_pose_for_mean(config, (), start), start)


# ----------------------------------------------------------------- risk
def _risk_result(threshold=1e-4):
    segs = [SegmentRisk(0, 0.0, np.zeros(50), True, 0.01, std_error=0.0, risk_upper=2e-6,
                        prefix_upper=2e-6, collision_probability=0.0,
                        collision_probability_upper=2e-6),
            SegmentRisk(1, 2e-5, np.full(50, 4e-7), True, 0.02, std_error=5e-6,
                        risk_upper=3e-5, prefix_upper=3.1e-5, collision_probability=5e-6,
                        collision_probability_upper=9e-6)]
    return RiskResult("importance", "network", 1000, threshold, segs, True, "", 0.05,
                      confidence=0.95, model_margin=0.004, excluded_mass=1.7e-6,
                      std_error=5e-6, total_risk_upper_value=3.1e-5,
                      collision_probability=5e-6, collision_probability_upper_value=1.1e-5,
                      bound="normal bound", samples_used=1232)


def test_risk_report_round_trip():
    res = _risk_result()
    msg = cv.risk_result_to_msg(res, plan_id=42, frame_id="map")
    msg = deserialize_message(serialize_message(msg), RiskReport)
    assert msg.plan_id == 42 and msg.valid and msg.safe and msg.estimator == "importance/network"
    assert msg.total_risk == pytest.approx(2e-5) and len(msg.segments) == 2
    assert msg.total_risk_upper == pytest.approx(3.1e-5) and msg.samples_used == 1232
    assert msg.model_margin == 0.004 and msg.excluded_mass == 1.7e-6 and msg.confidence == 0.95
    assert msg.invalid_segment == -1 and msg.invalid_kind == ""
    assert len(msg.segments[1].per_step) == 50 and cv.verified_prefix(msg) == 2
    back = cv.risk_result_from_msg(msg)
    assert back.valid and back.safe and back.estimator == "importance" and back.flow == "network"
    assert back.total_risk == pytest.approx(res.total_risk)
    assert back.to_dict() == {**res.to_dict(), "compute_time_s": back.compute_time_s}
    np.testing.assert_allclose(back.segments[1].per_step, res.segments[1].per_step)


def test_risk_report_rejudged_with_the_callers_threshold():
    msg = cv.risk_result_to_msg(_risk_result(threshold=1e-3))
    strict = cv.risk_result_from_msg(msg, threshold=1e-5)
    assert strict.valid and not strict.safe and not strict.segments[1].safe


def test_safe_is_decided_on_the_bound_not_the_estimate():
    """Estimate below the threshold, bound above: unsafe, and the consumer's re-check of
    a report whose flags claim otherwise certifies nothing past the bound."""
    res = _risk_result(threshold=2.5e-5)
    assert res.total_risk < res.threshold < res.total_risk_upper and not res.safe
    msg = cv.risk_result_to_msg(res)
    assert not msg.safe and cv.verified_prefix(msg) == 1
    msg.segments[1].safe = True               # a forged flag
    assert cv.verified_prefix(msg) == 1


def test_invalid_and_non_finite_reports_are_unsafe():
    bad = cv.invalid_result("flow domain violated", 1e-4, "barycentric", 1000)
    msg = cv.risk_result_to_msg(bad)
    assert not msg.valid and not msg.safe and msg.reason == "flow domain violated"
    assert msg.total_risk == 1.0 and cv.verified_prefix(msg) == 0
    msg = cv.risk_result_to_msg(_risk_result())
    msg.segments[1].risk = float("nan")
    back = cv.risk_result_from_msg(msg)
    assert not back.valid and not back.safe
    msg = cv.risk_result_to_msg(_risk_result())
    msg.segments[0].safe = False
    assert cv.verified_prefix(msg) == 0


# ----------------------------------------------------------------- planning
def test_plan_response_to_plan_result(car_config):
    states, controls = _plan(car_config)
    traj = cv.trajectory_to_msg(car_config, states, controls, 50)
    obstacles = [Obstacle(tuple(states[60, :2]), 0.2)]            # on the path
    res = cv.plan_result_from_response(True, "solved: ok", traj, car_config, obstacles, 0.3)
    assert res.success and res.status == "solved" and not res.collision_free
    assert res.slack_sq_sum > 0 and res.solve_time_s == 0.3
    np.testing.assert_array_equal(res.controls, controls)
    free = cv.plan_result_from_response(True, "ok", traj, car_config, [Obstacle((50.0, 50.0), 1.0)])
    assert free.collision_free and free.slack_sq_sum == 0.0
    failed = cv.plan_result_from_response(False, "infeasible: goal unreachable",
                                          ReferenceTrajectory(), car_config, obstacles)
    assert not failed.success and failed.status == "infeasible"


# ----------------------------------------------------------------- every interface type
def _filled_interfaces(car_config):
    states, controls = _plan(car_config, segments=2)
    traj = cv.trajectory_to_msg(car_config, states, controls, 50, plan_id=2**40 + 3)
    report = cv.risk_result_to_msg(_risk_result(), plan_id=2**40 + 3)
    odom = cv.state_to_odometry(car_config, [1.0, 2.0, 0.3],
                                InitialUncertainty.from_config(car_config))
    world = load_world(default_world_path("car"))
    est = EstimateRisk.Request(trajectory=traj, initial_state=odom, use_initial_state=True,
                               obstacles=cv.obstacles_to_msg(world.obstacles), use_obstacles=True)
    plan_req = PlanReference.Request(start=[0.0, 0.0, 0.0], goal=[6.0, 0.0], goal_tolerance=0.3,
                                     obstacles=cv.obstacles_to_msg(world.obstacles), segments=8)
    return [cv.obstacle_to_msg(world.obstacles[0]), cv.world_to_msg(world), traj,
            SegmentRiskMsg(index=3, risk=1e-6, std_error=1e-7, risk_upper=2e-6,
                           prefix_upper=3e-6, collision_probability=5e-7,
                           collision_probability_upper=1e-6, per_step=[1e-7] * 10, safe=True,
                           compute_time=0.1),
            report, est, EstimateRisk.Response(report=report), plan_req,
            PlanReference.Response(success=True, message="solved", trajectory=traj)]


def test_every_interface_type_survives_cdr(car_config):
    for msg in _filled_interfaces(car_config):
        assert deserialize_message(serialize_message(msg), type(msg)) == msg


def test_a_sim_event_keeps_its_session_and_one_without_the_field_reads_as_session_0(
        car_config):
    """The simulator's session survives the message and CDR; an event decoded from a bag
    recorded before events stated their session (no such attribute) reads as session 0."""
    import types

    from density_planner_msgs.msg import SimEvent
    from density_planner_ros.core.executive.events import Estimate, SimEventData, event_from_msg
    est = Estimate(77, np.zeros(3), InitialUncertainty((0.1, 0.1, 0.05), (0.0, 0.0)))
    ev = SimEventData("holding", hold_id=3, session=2**63 - 5, estimate=est, reason="no plan")
    msg = deserialize_message(serialize_message(cv.sim_event_to_msg(car_config, ev)), SimEvent)
    back = cv.sim_event_from_msg(msg, car_config)
    assert back.hold_key == (2**63 - 5, 3, 77) == ev.hold_key
    old = types.SimpleNamespace(**{f: getattr(msg, f) for f in msg.get_fields_and_field_types()
                                   if f != "session"})
    assert event_from_msg(old, car_config).hold_key == (0, 3, 77)
