"""Property: no input, however malformed, makes an exception escape or a report say
safe = true when its input was invalid (README "Fail-safe behaviour").

Hypothesis (derandomized: the same examples every run) generates well-formed inputs and
breaks each field with some probability: NaN / inf / huge / negative values, wrong
lengths, random system strings, random (and broken) covariances, zero and out-of-range
steps, too many obstacles. They go through

* the core: ``build_scenario`` (a ``ConfigError`` is the only allowed refusal) and the
  default (importance) estimator on the shipped network, 200 samples;
* the real risk_estimator node in this process (domain 62): ``_on_request`` (the
  /estimate_risk callback) and ``_on_scenario`` / ``_on_estimate`` / ``_on_reference``
  (the topics, whose reports are captured from the /risk_report publisher).

"Valid" is decided by predicates written in the test from the message definitions,
config/robots/*.yaml and the documented limits (bad_input_support.py), not by the code under
test. Without any obstacle the risk is exactly 0 whatever the uncertainty, so the
network's domain (control limits, training box) only matters when there are obstacles.
"""
from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("density_planner_msgs")
from hypothesis import HealthCheck, example, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from bad_input_support import (CAR_MAX_STD, CUT, LIMIT_COORD, LIMIT_OBSTACLES,  # noqa: E402
                               LIMIT_PAIRS, LIMIT_SEGMENTS, car_rollout, obstacle_msg, obstacles_problem,
                               odometry_msg, report_ok, request_msg, request_problem,
                               trajectory_msg, uncertainty_problem)

from density_planner_ros.core.model.config import ConfigError, load_system_config  # noqa: E402

CORE_EXAMPLES, NODE_EXAMPLES = 150, 100
SETTINGS = dict(derandomize=True, deadline=None, database=None, print_blob=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.filter_too_much])

WILD = st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300, 1e308, 3.5e38, 1e10,
                        1e5, -1e5, -1.0, 0.0, 5e-324])
ANY_FLOAT = st.one_of(WILD, WILD, st.floats(allow_nan=True, allow_infinity=True))


_BREAK: set[str] = set()    # the fields broken in the current example


def choose_breaks(draw, fields: list[str]) -> None:
    """About 40% of the examples stay well-formed (the valid path is exercised); the others
    break one or two fields and leave everything else valid, so a check that is missing
    shows up as a report that is safe although its input was not valid."""
    _BREAK.clear()
    if draw(st.integers(0, 4)) >= 2:
        _BREAK.update(draw(st.sets(st.sampled_from(sorted(fields)), min_size=1, max_size=2)))


def broken(name: str) -> bool:
    return name in _BREAK


def wild_one(draw, values: list, name: str) -> list:
    """``values`` with one entry replaced by NaN / inf / huge / any float if ``name`` breaks."""
    values = list(values)
    if broken(name) and values:
        values[draw(st.integers(0, len(values) - 1))] = draw(ANY_FLOAT)
    return values


# ======================================================================= core
CONFIGS = {s: load_system_config(s) for s in ("car", "hovercraft")}


CORE_FIELDS = ["start length", "start value", "no segments", "short control row",
               "control outside the limits", "control value", "steps", "obstacle dims",
               "obstacle value", "radius", "obstacle type", "too many obstacles", "std",
               "std value", "bounds", "bounds value", "mean", "threshold"]


@st.composite
def core_inputs(draw):
    choose_breaks(draw, CORE_FIELDS)
    system = draw(st.sampled_from(sorted(CONFIGS)))
    cfg = CONFIGS[system]
    n, m, p, de, dd = (cfg.state_dim, cfg.control_dim, cfg.position_dim, cfg.error_dim,
                       cfg.disturbance_dim)
    box = np.asarray(cfg.training.error_box)
    start = [draw(st.floats(-5, 5)) for _ in range(n)]
    if broken("start length"):
        start = start[:-1] if draw(st.booleans()) else start + [0.0]
    start = wild_one(draw, start, "start value")
    lo, hi = np.asarray(cfg.control_low), np.asarray(cfg.control_high)
    N = 0 if broken("no segments") else draw(st.integers(1, 3))
    controls = [[draw(st.floats(float(lo[i]), float(hi[i]))) for i in range(m)] for _ in range(N)]
    if controls and broken("short control row"):
        controls[draw(st.integers(0, N - 1))] = controls[0][:-1]
    if controls and broken("control outside the limits"):
        controls[-1][0] = draw(st.floats(2.0, 50.0)) * draw(st.sampled_from([-1, 1]))
    if controls and broken("control value"):
        j = draw(st.integers(0, N - 1))
        controls[j] = wild_one(draw, controls[j], "control value")
    L = draw(st.one_of(st.integers(1, 50))) if not broken("steps") else \
        draw(st.sampled_from([0, -1, 51, 10**6, 2.5, True, "10"]))
    # obstacles near the reference (so the estimator has work), some broken
    obstacles = []
    try:
        good_ref = car_rollout(start[:2] + [start[-1]], np.asarray(controls, float)[:, [0, -1]],
                               L) if system == "car" else None
    except Exception:
        good_ref = None
    count = draw(st.integers(0, 3))
    bad = draw(st.integers(0, max(count - 1, 0)))      # which obstacle breaks
    for i in range(count):
        if good_ref is not None and np.all(np.isfinite(good_ref)):
            k = draw(st.integers(0, len(good_ref) - 1))
            c = list(good_ref[k, :2] + [draw(st.floats(-1, 1)), draw(st.floats(-1, 1))])
        else:
            c = [draw(st.floats(-5, 5)) for _ in range(2)]
        if p == 3:
            c.append(draw(st.floats(-1, 1)))
        r = draw(st.floats(0.02, 0.6))
        if i == bad:
            if broken("obstacle dims"):
                c = c[:-1] if len(c) == 3 or draw(st.booleans()) else c + [0.0]
            c = wild_one(draw, c, "obstacle value")
            if broken("radius"):
                r = draw(st.one_of(ANY_FLOAT, st.sampled_from([0.0, -0.1, -1e-12])))
        o = {"center": c, "radius": r}
        if i == bad and broken("obstacle type"):
            o = draw(st.sampled_from(["circle", 3.0, {"center": 1.0, "radius": 0.1},
                                      {"center": [0, 0]}, {"center": [0, 0], "radius": "r"}]))
        obstacles.append(o)
    if broken("too many obstacles"):
        obstacles = [{"center": [1.0] * p, "radius": 0.1}] * (LIMIT_OBSTACLES + 1)
    std = None
    if draw(st.booleans()) or broken("std") or broken("std value"):
        std = [draw(st.floats(0.005, float(b) / 3.2)) for b in box]
        if broken("std"):
            std[draw(st.integers(0, de - 1))] = draw(st.sampled_from([0.0, -0.1, 5.0, 1e6]))
        std = wild_one(draw, std, "std value")
    bounds = None
    if draw(st.booleans()) or broken("bounds") or broken("bounds value"):
        bounds = [draw(st.floats(0.0, 0.1)) for _ in range(dd)]
        if broken("bounds"):
            bounds[0] = draw(st.sampled_from([-0.01, 0.5, 1e9]))
        bounds = wild_one(draw, bounds, "bounds value")
    mean = None
    if draw(st.booleans()) or broken("mean"):
        mean = wild_one(draw, [draw(st.floats(-0.2, 0.2)) for _ in range(de)], "mean")
    threshold = draw(st.one_of(st.floats(0, 1), WILD, st.floats(1.0001, 10))) \
        if broken("threshold") else 1e-4
    return cfg, start, controls, L, obstacles, std, bounds, mean, threshold


def _vector_ok(v, length, positive=False, nonneg=False) -> bool:
    if not isinstance(v, list) or len(v) != length:
        return False
    for x in v:
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            return False
        if (positive and x <= 0) or (nonneg and x < 0):
            return False
    return True


def core_problem(cfg, start, controls, L, obstacles, std, bounds, mean, threshold):
    """Independent: why these raw inputs are not a valid risk problem (None: valid)."""
    n, m, p = cfg.state_dim, cfg.control_dim, cfg.position_dim
    if not _vector_ok(start, n) or max(abs(v) for v in start) > LIMIT_COORD:
        return "start"
    if not (1 <= len(controls) <= LIMIT_SEGMENTS) or not all(_vector_ok(r, m) for r in controls):
        return "controls"
    if max(abs(v) for r in controls for v in r) > LIMIT_COORD:
        return "control magnitude"
    if isinstance(L, bool) or not isinstance(L, int) or not 1 <= L <= cfg.horizon:
        return "steps"
    if len(obstacles) > LIMIT_OBSTACLES or len(obstacles) * len(controls) > LIMIT_PAIRS:
        return "size"
    for o in obstacles:
        if not (isinstance(o, dict) and _vector_ok(o.get("center"), p)
                and isinstance(o.get("radius"), (int, float)) and math.isfinite(o["radius"])
                and 0 < o["radius"] <= LIMIT_COORD
                and max(abs(v) for v in o["center"]) <= LIMIT_COORD):
            return "obstacle"
    if std is not None and not _vector_ok(std, cfg.error_dim, positive=True):
        return "std"
    if bounds is not None and not _vector_ok(bounds, cfg.disturbance_dim, nonneg=True):
        return "bounds"
    if mean is not None and not _vector_ok(mean, cfg.error_dim):
        return "mean"
    if isinstance(threshold, bool) or not (isinstance(threshold, (int, float))
                                           and 0 <= threshold <= 1):
        return "threshold"
    if obstacles:     # the network's domain
        u = np.asarray(controls, dtype=float)
        if np.any(u < np.asarray(cfg.control_low) - 1e-9) or \
                np.any(u > np.asarray(cfg.control_high) + 1e-9):
            return "controls outside the limits"
        s = np.asarray(std if std is not None else cfg.initial_std)
        mu = np.abs(np.asarray(mean)) if mean is not None else 0.0
        if cfg.system == "car":   # beyond its box the car's samples follow the closed loop
            if np.any(s > np.asarray(CAR_MAX_STD) + 1e-9):
                return "initial spread beyond the car's max_initial_std"
        elif np.any(mu + CUT * s > np.asarray(cfg.training.error_box) + 1e-9):
            return "initial errors outside the training box"
        b = np.asarray(bounds if bounds is not None else cfg.disturbance_bounds)
        if np.any(b > np.asarray(cfg.training.disturbance_box) + 1e-9):
            return "disturbances outside the training box"
    return None


@pytest.fixture(scope="module")
def flows():
    from density_planner_ros.core.density.flow import make_flow
    return {s: make_flow("network", c) for s, c in CONFIGS.items()}


def test_core_never_raises_and_never_calls_invalid_input_safe(flows):
    from density_planner_ros.core.risk import make_estimator
    from density_planner_ros.core.world.scenario import build_scenario
    estimator = make_estimator("importance", samples=200, seed=0)
    seen = Counter()

    far = {"center": [1e300, 0.0], "radius": 0.5}

    @settings(max_examples=CORE_EXAMPLES, **SETTINGS)
    @given(core_inputs())
    # regressions: float32 positions overflowed and a robot on the obstacle was "safe"
    @example((CONFIGS["car"], [1e300, 0.0, 0.0], [[0.8, 0.0]], 50, [far], None, None, None, 1e-4))
    @example((CONFIGS["car"], [0.0, 0.0, 1e300], [[0.8, 0.0]], 50,
              [{"center": [0.5, 0.0], "radius": 0.3}], None, None, None, 1e-4))
    def check(inputs):
        cfg, start, controls, L, obstacles, std, bounds, mean, threshold = inputs
        why = core_problem(*inputs)
        try:
            scenario = build_scenario(cfg, start, controls, L, obstacles, initial_std=std,
                                      disturbance_bounds=bounds, initial_mean=mean,
                                      threshold=threshold)
        except ConfigError as exc:
            assert str(exc) and "\n" not in str(exc)
            seen["rejected by build_scenario"] += 1
            return
        result = estimator.estimate(scenario, flows[cfg.system])
        if result.safe:
            assert why is None, f"safe = true for invalid input ({why})"
            assert result.valid and result.total_risk <= scenario.threshold
            seen["safe"] += 1
        elif not result.valid:
            assert result.reason and "\n" not in result.reason
            seen["invalid estimate"] += 1
        else:
            seen["unsafe"] += 1
        seen["invalid input, not safe" if why else "valid input"] += 1

    check()
    print(dict(seen))
    assert seen["rejected by build_scenario"] >= 20 and seen["safe"] >= 10, dict(seen)


# ======================================================================= node
NODE_FIELDS = ["system", "state_dim", "control_dim", "dt", "steps", "states length",
               "controls length", "state value", "control value", "state off its rollout",
               "control outside the limits", "obstacle value", "radius", "too many obstacles",
               "pose", "quaternion", "pose covariance", "twist covariance", "wide covariance"]


@st.composite
def trajectories(draw):
    N = draw(st.integers(1, 3))
    L = draw(st.sampled_from([1, 7, 20, 50]))
    u = [(draw(st.floats(0.0, 2.0)), draw(st.floats(-1.0, 1.0))) for _ in range(N)]
    start = (draw(st.floats(-3, 3)), draw(st.floats(-3, 3)), draw(st.floats(-math.pi, math.pi)))
    msg = trajectory_msg(u, L, start, plan_id=draw(st.integers(0, 2**64 - 1)))
    if broken("system"):
        msg.system = draw(st.one_of(st.text(max_size=12),
                                    st.sampled_from(["hovercraft", "", "Car", "car "])))
    if broken("state_dim"):
        msg.state_dim = draw(st.integers(0, 2**32 - 1))
    if broken("control_dim"):
        msg.control_dim = draw(st.integers(0, 12))
    if broken("dt"):
        msg.dt = draw(st.one_of(ANY_FLOAT, st.sampled_from([0.0, -0.02, 0.01, 0.0200001])))
    if broken("steps"):
        msg.steps_per_segment = draw(st.sampled_from([0, 51, 2**32 - 1])
                                     | st.integers(0, 2**32 - 1))
    states, controls = list(msg.states), list(msg.controls)
    if broken("states length"):
        k = draw(st.integers(0, len(states)))
        states = states[:k] if draw(st.booleans()) else states + [0.0] * draw(st.integers(1, 9))
    if broken("controls length"):
        controls = controls[:draw(st.integers(0, len(controls) - 1))]
    states = wild_one(draw, states, "state value")
    controls = wild_one(draw, controls, "control value")
    if broken("state off its rollout") and len(states) > 3:
        states[draw(st.integers(3, len(states) - 1))] += draw(st.floats(0.01, 1e3))
    if broken("control outside the limits") and controls:
        controls[0] = draw(st.floats(2.01, 1e3)) * draw(st.sampled_from([-1, 1]))
    msg.states, msg.controls = [float(v) for v in states], [float(v) for v in controls]
    return msg


@st.composite
def obstacle_lists(draw, traj):
    q = np.asarray(traj.states, dtype=float)
    q = q[: len(q) // 3 * 3].reshape(-1, 3) if len(q) >= 3 else np.zeros((1, 3))
    out = []
    count = draw(st.integers(0, 3))
    bad = draw(st.integers(0, max(count - 1, 0)))
    for i in range(count):
        k = draw(st.integers(0, len(q) - 1))
        base = q[k] if np.all(np.isfinite(q[k])) and np.max(np.abs(q[k])) < 1e3 else np.zeros(3)
        x, y = base[0] + draw(st.floats(-1, 1)), base[1] + draw(st.floats(-1, 1))
        r = draw(st.floats(0.02, 0.6))
        if i == bad:
            x, y = wild_one(draw, [x, y], "obstacle value")
            if broken("radius"):
                r = draw(st.one_of(ANY_FLOAT, st.sampled_from([0.0, -0.1, -1e-12])))
        out.append(obstacle_msg(x, y, r, z=draw(ANY_FLOAT)))    # z: ignored by the car
    if broken("too many obstacles"):
        out = out + [obstacle_msg(50.0, 50.0, 0.1)] * (LIMIT_OBSTACLES + 1 - len(out))
    return out


def _random_covariance(draw, scale: float, name: str):
    if not broken(name):
        kind = draw(st.sampled_from(["default", "zero", "psd", "psd"]))
    else:
        kind = draw(st.sampled_from(["junk", "asym", "asym", "neg", "neg"]))
    if kind == "default":
        return None
    if kind == "zero":
        return np.zeros(36)
    if kind == "junk":
        return np.asarray([draw(ANY_FLOAT) if draw(st.integers(0, 2)) == 0 else
                           draw(st.floats(-1, 1)) * scale for _ in range(36)])
    A = np.asarray([draw(st.floats(-1, 1)) for _ in range(36)]).reshape(6, 6) * scale
    P = A @ A.T + np.eye(6) * scale ** 2 * 0.1
    if kind == "asym":
        i, j = draw(st.sampled_from([(0, 1), (1, 0), (0, 5), (2, 3), (4, 5)]))
        P[i, j] += draw(st.floats(0.01, 1.0)) * scale ** 2
    elif kind == "neg":              # symmetric, positive diagonal, one negative eigenvalue
        w, V = np.linalg.eigh(P)
        w[draw(st.integers(0, 5))] = -draw(st.floats(0.05, 1.0)) * scale ** 2
        P = (V * w) @ V.T
        P = (P + P.T) / 2
    return P.ravel()


@st.composite
def odometries(draw, near):
    x, y, yaw = (float(v) for v in near) if near is not None else (0.0, 0.0, 0.0)
    if draw(st.booleans()):           # not exactly at the plan's start
        x += draw(st.floats(-0.05, 0.05))
        y += draw(st.floats(-0.05, 0.05))
        yaw += draw(st.floats(-0.05, 0.05))
    x, y = wild_one(draw, [x, y], "pose")
    quat = None
    if broken("quaternion"):
        quat = draw(st.sampled_from([(0.0, 0.0, 0.0, 0.0), (math.nan, 0, 0, 1), (0, 0, math.inf, 1),
                                     (1e-12, 0, 0, 0)]))
    scale = draw(st.sampled_from([0.1, 1.0, 10.0] if broken("wide covariance") else
                                 [0.003, 0.01, 0.02]))
    return odometry_msg((x, y, yaw), _random_covariance(draw, scale, "pose covariance"),
                        _random_covariance(draw, scale / 3, "twist covariance"), quat)


@st.composite
def requests(draw):
    from density_planner_msgs.srv import EstimateRisk
    choose_breaks(draw, NODE_FIELDS)
    traj = draw(trajectories())
    r = EstimateRisk.Request()
    r.trajectory = traj
    r.use_obstacles = draw(st.integers(0, 5)) > 0
    r.obstacles = draw(obstacle_lists(traj))
    if draw(st.booleans()) or any(broken(f) for f in ("pose", "quaternion", "pose covariance",
                                                      "twist covariance", "wide covariance")):
        r.use_initial_state = True
        start = traj.states[:3] if len(traj.states) >= 3 and all(
            math.isfinite(v) and abs(v) < 1e3 for v in traj.states[:3]) else None
        r.initial_state = draw(odometries(start))
    return r


SCENARIO_OBSTACLES = [obstacle_msg(1.0, 0.8, 0.2), obstacle_msg(-2.0, 1.0, 0.3)]


def _count(seen, report, why):
    seen["safe" if report.safe else "valid, unsafe" if report.valid else "invalid"] += 1
    seen["invalid input" if why else "valid input"] += 1


def test_node_request_path_never_raises_and_never_calls_invalid_input_safe(est):
    from density_planner_msgs.msg import Scenario
    est.node._on_scenario(Scenario(system="car", obstacles=SCENARIO_OBSTACLES))
    assert est.node.checker.world is not None
    seen = Counter()

    @settings(max_examples=NODE_EXAMPLES, **SETTINGS)
    @given(requests())
    @example(request_msg(trajectory_msg(((0.8, 0.0),), 50, (1e300, 0.0, 0.0)),
                         [obstacle_msg(1e300, 0.0, 0.5)]))
    def check(request):
        why = request_problem(request, SCENARIO_OBSTACLES)
        report = est.request(request)
        problem = report_ok(report, why)
        assert problem is None, problem
        assert report.plan_id == request.trajectory.plan_id
        _count(seen, report, why)

    check()
    print(dict(seen))
    assert seen["safe"] >= 5 and seen["invalid"] >= 20, dict(seen)


@st.composite
def topic_sequences(draw):
    """1-4 callbacks in a row: /scenario, /state_estimate and /reference_trajectory."""
    from density_planner_msgs.msg import Scenario
    choose_breaks(draw, NODE_FIELDS + ["scenario system"])
    out = []
    if draw(st.booleans()):           # a world is known before the first reference
        out.append(("scenario", Scenario(system="car", obstacles=SCENARIO_OBSTACLES)))
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["scenario", "estimate", "reference", "reference"]))
        if kind == "scenario":
            traj = trajectory_msg()
            sc = Scenario(system=draw(st.text(max_size=10)) if broken("scenario system")
                          else "car",
                          obstacles=draw(obstacle_lists(traj)))
            out.append(("scenario", sc))
        elif kind == "estimate":
            out.append(("estimate", draw(odometries(None))))
        else:
            out.append(("reference", draw(trajectories())))
    if out[-1][0] != "reference":
        out.append(("reference", draw(trajectories())))
    return out


def test_node_topic_path_never_raises_and_never_calls_invalid_input_safe(est):
    seen = Counter()

    @settings(max_examples=NODE_EXAMPLES, **SETTINGS)
    @given(topic_sequences())
    def check(sequence):
        node = est.node
        node.checker.world = node.estimate = node.reference = node.checker.world_problem = None
        obstacles = estimate = reference = None     # the test's own model of the node
        for kind, msg in sequence:
            n = len(est.reports)
            if kind == "scenario":
                node._on_scenario(msg)
                accepted = msg.system == "car" and obstacles_problem(msg.obstacles) is None
                # an unusable world drops the previous one: nothing is judged on it
                obstacles = list(msg.obstacles) if accepted else None
                if reference is None:
                    assert len(est.reports) == n    # nothing to judge again
                    continue
                msg = reference                     # the stored reference is judged again
            elif kind == "estimate":
                node._on_estimate(msg)
                estimate = msg
                continue
            else:
                node._on_reference(msg)
                reference = msg
            assert len(est.reports) == n + 1
            report = est.reports[-1]
            why = ("no obstacles" if obstacles is None else
                   trajectory_problem_or_estimate(msg, estimate, bool(obstacles)))
            problem = report_ok(report, why)
            assert problem is None, problem
            assert report.plan_id == msg.plan_id
            _count(seen, report, why)

    check()
    print(dict(seen))
    assert seen["safe"] >= 5 and seen["invalid"] >= 20, dict(seen)


def trajectory_problem_or_estimate(traj, estimate, has_obstacles: bool):
    from bad_input_support import start_problem, trajectory_problem
    why = trajectory_problem(traj, domain=has_obstacles)
    if why or estimate is None:
        return why
    # the topic path: the reference must start near the estimate, the offset is
    # the initial error's mean
    return (start_problem(estimate, traj.states[:3])
            or uncertainty_problem(estimate, traj.states[:3], domain=has_obstacles))
