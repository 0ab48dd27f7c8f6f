"""Bad input: every malformed request, reference, scenario or estimate gets a report with
valid = false, safe = false and a one-line reason naming the problem, and the node keeps
serving (README "Fail-safe behaviour").

One parametrized test per kind of bad input (non-finite numbers, lengths, empty plans and
steps, systems, radii and covariances, sizes), through the real risk_estimator's message
path (a RiskEstimatorNode with the shipped model in this process, its callbacks called
directly: ``_on_request`` for /estimate_risk and ``_on_reference`` / ``_on_scenario`` /
``_on_estimate`` for the topics), then a good request must still get a valid answer.
Parameters out of range are refused at set time; the CLI refuses bad scenario files with
one line. The same malformed requests sent to a risk_estimator process over DDS:
test_risk_estimator_process.py.
"""
from __future__ import annotations

import array
import math
import time
import tracemalloc

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("density_planner_msgs")

from bad_input_support import (GOOD_OBSTACLES, covariance, edited, obstacle_msg,  # noqa: E402
                               odometry_msg, pose_covariance, replaced, request_msg,
                               trajectory_msg, trajectory_with)

NAN, INF = math.nan, math.inf


def _assert_rejected(report, keyword: str) -> None:
    assert not report.valid and not report.safe, (report.valid, report.safe, report.reason)
    assert keyword.lower() in report.reason.lower(), report.reason
    assert report.reason and "\n" not in report.reason


def _assert_still_serving(est) -> None:
    good = est.request(request_msg(obstacles=GOOD_OBSTACLES))
    assert good.valid and good.reason == "", good.reason


def _check_trajectory(est, traj, keyword):
    """Both paths: /estimate_risk and /reference_trajectory -> /risk_report."""
    _assert_rejected(est.request(request_msg(traj, GOOD_OBSTACLES)), keyword)
    est.node.checker.world = tuple()            # a scenario without obstacles is known
    est.node.estimate = None
    n = len(est.reports)
    est.node._on_reference(traj)
    assert len(est.reports) == n + 1
    _assert_rejected(est.reports[-1], keyword)
    assert est.reports[-1].plan_id == traj.plan_id
    _assert_still_serving(est)


def _check_obstacles(est, obstacles, keyword):
    from density_planner_msgs.msg import Scenario
    _assert_rejected(est.request(request_msg(obstacles=obstacles)), keyword)
    # a /scenario carrying them is unusable: the previous obstacles are dropped,
    # and a report on the node's world says why until a usable one arrives
    est.node.checker.world = (est.node.checker.world or ())
    est.node.reference = None
    est.node._on_scenario(Scenario(system="car", obstacles=obstacles))
    assert est.node.checker.world is None
    est.node.estimate = None
    est.node._on_reference(trajectory_msg())
    _assert_rejected(est.reports[-1], keyword)
    _assert_rejected(est.reports[-1], "scenario is unusable")
    _assert_still_serving(est)


def _check_odometry(est, odom, keyword):
    _assert_rejected(est.request(request_msg(obstacles=GOOD_OBSTACLES, odometry=odom)), keyword)
    # the same estimate on /state_estimate: the next /reference_trajectory's report says so
    from density_planner_ros.core.world.geometry import Obstacle
    est.node.checker.world = (Obstacle((1.0, 0.6), 0.1),)
    est.node._on_estimate(odom)
    try:
        est.node._on_reference(trajectory_msg())
        _assert_rejected(est.reports[-1], keyword)
    finally:
        est.node.estimate = None
    _assert_still_serving(est)


# ----------------------------------------------------------------- NaN / inf
NON_FINITE = [
    ("nan state", "trajectory", trajectory_with(states=replaced(trajectory_msg().states, 4, NAN)), "non-finite"),
    ("inf state", "trajectory", trajectory_with(states=replaced(trajectory_msg().states, 0, INF)), "non-finite"),
    ("nan control", "trajectory", trajectory_with(controls=[0.8, NAN, 0.8, -0.1]), "non-finite"),
    ("-inf control", "trajectory", trajectory_with(controls=[-INF, 0.1, 0.8, -0.1]), "non-finite"),
    ("nan pose covariance", "odometry", odometry_msg(pose_cov=replaced(covariance(), 0, NAN)), "not finite"),
    ("inf twist covariance", "odometry", odometry_msg(twist_cov=replaced(np.zeros(36), 35, INF)),
     "not finite"),
    ("nan pose", "odometry", odometry_msg(pose=(NAN, 0.0, 0.0)), "not finite"),
    ("nan orientation", "odometry", odometry_msg(quat=(0.0, 0.0, NAN, 1.0)), "quaternion"),
    ("nan obstacle centre", "obstacles", [obstacle_msg(NAN, 0.5, 0.1)], "centre"),
    ("inf obstacle centre", "obstacles", [obstacle_msg(1.0, -INF, 0.1)], "centre"),
    ("nan radius", "obstacles", [obstacle_msg(1.0, 0.5, NAN)], "radius"),
    ("inf radius", "obstacles", [obstacle_msg(1.0, 0.5, INF)], "radius"),
]


@pytest.mark.parametrize("case,kind,payload,keyword", NON_FINITE, ids=[c[0] for c in NON_FINITE])
def test_nan_or_inf_anywhere_is_rejected(est, case, kind, payload, keyword):
    {"trajectory": _check_trajectory, "odometry": _check_odometry,
     "obstacles": _check_obstacles}[kind](est, payload, keyword)


# ----------------------------------------------------------------- lengths
LENGTHS = [
    ("state_dim 4", trajectory_with(state_dim=4), "dims"),
    ("control_dim 3", trajectory_with(control_dim=3), "dims"),
    ("one state missing", trajectory_with(states=list(trajectory_msg().states)[:-1]), "states must hold"),
    ("one state too many", trajectory_with(states=list(trajectory_msg().states) + [0.0, 0.0, 0.0]),
     "states must hold"),
    ("odd number of controls", trajectory_with(controls=[0.8, 0.1, 0.8]), "multiple of 2"),
    ("states of 1 segment, controls of 2", trajectory_with(states=list(trajectory_msg().states)[:63]),
     "states must hold"),
    ("states of 3 segments, controls of 2",
     trajectory_with(states=trajectory_msg(((0.8, 0.1),) * 3).states), "states must hold"),
]


@pytest.mark.parametrize("case,traj,keyword", LENGTHS, ids=[c[0] for c in LENGTHS])
def test_lengths_that_do_not_match_the_dims_or_segments_are_rejected(est, case, traj, keyword):
    _check_trajectory(est, traj, keyword)


# ----------------------------------------------------------------- empty, steps, dt
EMPTY_STEPS_DT = [
    ("empty plan", trajectory_with(states=[], controls=[]), "empty plan"),
    ("zero segments (start state only)", trajectory_with(states=[0.0, 0.0, 0.0], controls=[]),
     "no segments"),
    ("steps_per_segment 0", trajectory_with(steps_per_segment=0), "steps_per_segment"),
    ("steps_per_segment above the horizon", trajectory_msg(((0.8, 0.1),), L=51), "horizon"),
    ("steps_per_segment 2^32-1", trajectory_with(steps_per_segment=2**32 - 1), "states must hold"),
    ("dt 0", trajectory_with(dt=0.0), "positive"),
    ("dt negative", trajectory_with(dt=-0.02), "positive"),
    ("dt nan", trajectory_with(dt=NAN), "positive"),
    ("dt mismatched", trajectory_with(dt=0.01), "differs"),
]


@pytest.mark.parametrize("case,traj,keyword", EMPTY_STEPS_DT, ids=[c[0] for c in EMPTY_STEPS_DT])
def test_empty_plans_bad_steps_and_dt_are_rejected(est, case, traj, keyword):
    _check_trajectory(est, traj, keyword)


# ----------------------------------------------------------------- system
SYSTEMS = [
    ("unknown system", trajectory_with(system="boat"), "system 'boat'"),
    ("empty system", trajectory_with(system=""), "system ''"),
    ("hovercraft plan to the car node",
     edited(trajectory_msg(), system="hovercraft", state_dim=4, control_dim=3,
           states=[0.0] * (2 * 20 + 1) * 4, controls=[0.8, 0.0, 0.1] * 2), "hovercraft"),
    ("car name, hovercraft layout", trajectory_with(state_dim=4, control_dim=3), "dims"),
]


@pytest.mark.parametrize("case,traj,keyword", SYSTEMS, ids=[c[0] for c in SYSTEMS])
def test_unknown_or_other_system_is_rejected(est, case, traj, keyword):
    _check_trajectory(est, traj, keyword)


def test_scenario_of_the_other_system_is_unusable(est):
    from density_planner_msgs.msg import Scenario
    est.node.checker.world = (est.node.checker.world or ())
    est.node.reference = None
    est.node._on_scenario(Scenario(system="hovercraft", obstacles=[obstacle_msg(1, 0, 0.2)]))
    assert est.node.checker.world is None
    est.node.estimate = None
    est.node._on_reference(trajectory_msg())
    _assert_rejected(est.reports[-1], "system 'hovercraft'")
    _assert_still_serving(est)


# ----------------------------------------------------------------- radii, covariance, sizes
RADII_COVARIANCE = [
    ("zero radius", "obstacles", [obstacle_msg(1.0, 0.5, 0.0)], "radius"),
    ("negative radius", "obstacles", [obstacle_msg(1.0, 0.5, -0.3)], "radius"),
    ("one bad obstacle of three", "obstacles",
     [obstacle_msg(1.0, 0.5, 0.1), obstacle_msg(2.0, 0.5, -1e-9), obstacle_msg(3, 0, 0.1)],
     "radius"),
    ("asymmetric pose covariance", "odometry", odometry_msg(pose_cov=pose_covariance(p01=0.005)),
     "not symmetric"),
    ("indefinite pose covariance", "odometry",
     odometry_msg(pose_cov=pose_covariance(p01=0.05, p10=0.05)), "positive semi-definite"),
    ("negative variance (roll)", "odometry", odometry_msg(pose_cov=pose_covariance(p33=-1.0)),
     "positive semi-definite"),
    ("negative yaw variance", "odometry", odometry_msg(pose_cov=pose_covariance(p55=-0.01)),
     "positive semi-definite"),
    ("asymmetric twist covariance", "odometry",
     odometry_msg(twist_cov=replaced(np.zeros(36), 5, 0.001)), "twist covariance"),
    ("negative twist variance", "odometry",
     odometry_msg(twist_cov=replaced(np.zeros(36), 0, -0.001)), "twist covariance"),
    ("zero-length quaternion", "odometry", odometry_msg(quat=(0.0, 0.0, 0.0, 0.0)), "quaternion"),
    ("covariance too wide for the network", "odometry",
     odometry_msg(pose_cov=pose_covariance(p00=100.0, p11=100.0)), "training box"),
]


@pytest.mark.parametrize("case,kind,payload,keyword", RADII_COVARIANCE,
                         ids=[c[0] for c in RADII_COVARIANCE])
def test_bad_radii_and_covariances_are_rejected(est, case, kind, payload, keyword):
    {"odometry": _check_odometry, "obstacles": _check_obstacles}[kind](est, payload, keyword)


def _huge_states():
    return trajectory_with(states=array.array("d", bytes(8 * 10**7)))       # 10^7 numbers


SIZES = [  # what, request, reason keyword, the documented limit
    ("10^6 obstacles", lambda: request_msg(obstacles=[obstacle_msg(1.0, 0.5, 0.1)] * 10**6),
     "limit of 1000"),
    ("1001 obstacles", lambda: request_msg(obstacles=[obstacle_msg(1.0, 0.5, 0.1)] * 1001),
     "limit of 1000"),
    ("10^7 state numbers", lambda: request_msg(_huge_states(), GOOD_OBSTACLES), "limit of 50001"),
    ("10^6 segments", lambda: request_msg(trajectory_with(controls=array.array("d", bytes(16 * 10**6))),
                                          GOOD_OBSTACLES), "limit of 1000"),
    ("201 segments (max_segments)",
     lambda: request_msg(trajectory_msg(((0.5, 0.0),) * 201, L=1), GOOD_OBSTACLES),
     "max_segments"),
    ("200 segments x 51 obstacles",
     lambda: request_msg(trajectory_msg(((0.5, 0.0),) * 200, L=1),
                         [obstacle_msg(50.0, 50.0, 0.1)] * 51), "segment-obstacle pairs"),
    ("start at 1e300 m", lambda: request_msg(trajectory_msg(start=(1e300, 0.0, 0.0)),
                                             GOOD_OBSTACLES), "limit of 10000"),
    ("heading 1e300 rad", lambda: request_msg(trajectory_msg(start=(0.0, 0.0, 1e300)),
                                              GOOD_OBSTACLES), "limit of 10000"),
    ("obstacle at 1e300 m", lambda: request_msg(obstacles=[obstacle_msg(1e300, 0.0, 0.1)]),
     "limit of 10000"),
]


@pytest.mark.parametrize("case,make,keyword", SIZES, ids=[c[0] for c in SIZES])
def test_absurd_sizes_are_rejected_by_a_documented_limit_before_allocation(est, case, make,
                                                                           keyword):
    request = make()
    tracemalloc.start()
    try:
        t0 = time.perf_counter()
        report = est.request(request)
        elapsed = time.perf_counter() - t0
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    _assert_rejected(report, keyword)
    assert elapsed < 2.0, elapsed
    assert peak < 8 * 2**20, f"{peak / 2**20:.1f} MB allocated to reject it"
    _assert_still_serving(est)


def test_far_away_plan_and_obstacle_is_never_reported_safe(est):
    """The estimators work in float32: at 1e300 m positions overflow and a robot on top of
    an obstacle looked collision-free (safe = true) before the coordinate limit."""
    traj = trajectory_msg(((0.8, 0.0),), L=50, start=(1e300, 0.0, 0.0))
    report = est.request(request_msg(traj, [obstacle_msg(1e300, 0.0, 0.5)]))
    _assert_rejected(report, "limit")


# ----------------------------------------------------------------- parameters
@pytest.mark.parametrize("name,value", [
    ("threshold", 2.0), ("threshold", -0.1), ("threshold", math.nan), ("threshold", "high"),
    ("samples", 5), ("samples", 10**9), ("marker_stride", 0), ("marker_samples", -1),
    ("max_segments", 0), ("max_segments", 5000), ("estimator", "bogus"), ("system", "boat"),
])
def test_parameters_out_of_range_are_rejected_at_set_time(est, name, value):
    from rclpy.parameter import Parameter
    before = est.node.get_parameter(name).value
    [result] = est.node.set_parameters([Parameter(name, value=value)])
    assert not result.successful and result.reason
    assert est.node.get_parameter(name).value == before
    _assert_still_serving(est)


def test_parameter_changes_in_range_take_effect(est):
    """A threshold set at run time is the one the next report is judged against."""
    from rclpy.parameter import Parameter
    try:
        [ok] = est.node.set_parameters([Parameter("threshold", value=0.5)])
        assert ok.successful
        report = est.request(request_msg(obstacles=GOOD_OBSTACLES))
        assert report.valid and report.threshold == 0.5
    finally:
        est.node.set_parameters([Parameter("threshold", value=1e-4)])
    assert est.request(request_msg(obstacles=GOOD_OBSTACLES)).threshold == 1e-4


# ----------------------------------------------------------------- CLI
def _scenario_file(tmp_path, **changes):
    import yaml
    data = {"system": "car", "start": [0.0, 0.0, 0.0], "controls": [[1.0, 0.0]],
            "steps_per_segment": 50, "obstacles": [{"center": [0.5, -0.35], "radius": 0.1}]}
    data.update(changes)
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize("changes,keyword", [
    ({"start": [float("nan"), 0.0, 0.0]}, "finite"),
    ({"system": "boat"}, "unknown system"),
    ({"steps_per_segment": 0}, "steps_per_segment"),
    ({"controls": []}, "at least one segment"),
    ({"obstacles": [{"center": [0.5, 0.0], "radius": -1.0}]}, "radius"),
    ({"obstacles": [{"center": [0.5, 0.0], "radius": 0.1}] * 1001}, "limit of 1000"),
    ({"initial_std": [0.1, -0.1, 0.05]}, "> 0"),
    ({"obstacles": [{"center": [0.5, 0.0], "radius": True}]}, "radius must be a number"),
    ({"obstacles": [{"center": [0.5, False], "radius": 0.1}]}, "centre must be a list"),
    ({"start": [10**400, 0.0, 0.0]}, "finite"),
], ids=["nan start", "unknown system", "zero steps", "no segments", "negative radius",
        "1001 obstacles", "negative std", "boolean radius", "boolean centre", "huge integer"])
def test_cli_refuses_bad_scenarios_with_one_line(tmp_path, capsys, changes, keyword):
    from density_planner_ros.cli import main as cli_main
    code = cli_main(["risk", "--scenario", str(_scenario_file(tmp_path, **changes))])
    err = capsys.readouterr().err.strip()
    assert code == 2 and keyword in err and "\n" not in err, err


_WORLD = ("system: car\nstart: [0.0, 0.0, 0.0]\ngoal: [3.0, 0.0]\ngoal_tolerance: 0.3\n"
          "obstacles:\n  - {center: [1.5, 0.1], radius: 0.3}\n")


@pytest.mark.parametrize("content,keyword", [
    (_WORLD.encode() + b"description: \xff\xfe\n", "is not UTF-8 text"),
    ((_WORLD + "description: " + "{a: " * 20_000 + "1" + "}" * 20_000 + "\n").encode(),
     "nested too deeply"),
    ((_WORLD + "7: x\nzz: y\n").encode(), "unknown world keys: ['zz', 7]"),
    (_WORLD.replace("radius: 0.3", "radius: yes").encode(), "radius must be a number"),
    (_WORLD.replace("goal_tolerance: 0.3", "goal_tolerance: true").encode(),
     "goal_tolerance must be a number"),
    (_WORLD.replace("goal: [3.0, 0.0]", "goal: [3.0, on]").encode(), "goal entries must be"),
], ids=["not UTF-8", "nested 20000 deep", "int and str unknown keys", "radius yes",
        "boolean goal_tolerance", "boolean goal"])
def test_world_loader_refuses_bad_files_with_one_line(tmp_path, content, keyword):
    """The world files (demo --scenario, the simulator) go through the same YAML reader."""
    from density_planner_ros.core.model.config import ConfigError
    from density_planner_ros.core.world.demo_worlds import load_world
    path = tmp_path / "world.yaml"
    path.write_bytes(content)
    with pytest.raises(ConfigError) as exc:
        load_world(path)
    msg = str(exc.value)
    assert keyword in msg and "\n" not in msg, msg
    assert load_world(_write(tmp_path / "ok.yaml", _WORLD)).goal_tolerance == 0.3


def _write(path, text):
    path.write_text(text)
    return path
