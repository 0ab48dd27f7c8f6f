"""Algorithm 1 (core.planning.algorithm1) and the planning evaluation, with real ipopt and the
shipped network.

Every claim is made on the returned plan, re-checked independently: with a fresh
estimator seed and 4x the samples, and (for the evaluation contract) through the CLI.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from density_planner_ros.core.model.config import ConfigError, load_system_config
from density_planner_ros.analysis.evaluation import load_evaluation_config, sample_environment
from density_planner_ros.core.density.flow import make_flow
from density_planner_ros.core.world.geometry import Obstacle
from density_planner_ros.core.planning.nlp_planner import PlannerSettings, ReferencePlanner
from density_planner_ros.core.risk.distance import DistanceTest
from density_planner_ros.core.planning.algorithm1 import (CachedChecker, Replanner,
                                                          direct_replanner)
from density_planner_ros.core.planning.replan_settings import (PerturbationSearch,
                                                               ReplannerSettings)
from density_planner_ros.core.risk import RiskResult, SegmentRisk, make_estimator
from density_planner_ros.core.world.scenario import build_scenario
from density_planner_ros.core.model.systems import TrackingSystem
from density_planner_ros.core.model.uncertainty import InitialUncertainty

GAMMA = 1e-4
START = np.array([0.0, 0.0, 0.0])
#: 4 one-second segments to (4, 0): the disc reaches 10 cm below the straight route, the
#: NLP plan grazes it late in segment 2 (t ~ 2.9 s), so segments 0 and 1 are safe and
#: segment 2 is not.
GOAL = np.array([4.0, 0.0])
SEGMENTS = 4
GRAZED = [Obstacle((2.7, 0.2), 0.3)]


@pytest.fixture(scope="module")
def car():
    return load_system_config("car")


@pytest.fixture(scope="module")
def flow(car):
    return make_flow("network", car)


@pytest.fixture(scope="module")
def planner(car):
    return ReferencePlanner(car, PlannerSettings(segments=SEGMENTS))


@pytest.fixture(scope="module")
def unc(car):
    return InitialUncertainty.from_config(car)


@pytest.fixture(scope="module")
def original(planner):
    plan = planner.plan(START, GOAL, GRAZED)
    assert plan.success and plan.collision_free, plan.message
    return plan


@pytest.fixture(scope="module")
def replanned(car, flow, planner, unc, original):
    rp = direct_replanner(car, ReplannerSettings(threshold=GAMMA), seed=0, flow=flow,
                          planner_settings=planner.settings)
    return rp.run(START, GOAL, GRAZED, unc, SEGMENTS, 50, initial_plan=original)


def risk_of(car, flow, controls, obstacles, *, samples, seed):
    sc = build_scenario(car, START, controls, 50, obstacles, threshold=GAMMA)
    return make_estimator("barycentric", samples=samples, seed=seed).estimate(sc, flow)


def test_original_plan_is_unsafe_first_in_segment_2(car, flow, original):
    res = risk_of(car, flow, original.controls, GRAZED, samples=1000, seed=0)
    assert res.valid, res.reason
    cum = np.cumsum([s.risk for s in res.segments])
    assert cum[1] <= GAMMA < cum[2]      # the scene is what the next tests assume


def test_replanned_plan_is_safe_when_rechecked_with_fresh_seed_and_4x_samples(
        car, flow, replanned):
    assert replanned.feasible and replanned.status == "safe", replanned.reason
    assert replanned.controls.shape == (SEGMENTS, 2)
    assert replanned.total_risk <= GAMMA
    again = risk_of(car, flow, replanned.controls, GRAZED, samples=4000, seed=12345)
    assert again.valid, again.reason
    assert again.total_risk <= GAMMA, [s.risk for s in again.segments]


def test_replanned_plan_is_executable_and_ends_in_goal_region(car, replanned):
    cfg = car
    rollout = TrackingSystem(cfg).reference_rollout(START, replanned.controls, 50)
    np.testing.assert_allclose(replanned.states, rollout, atol=1e-9)
    assert np.linalg.norm(replanned.states[-1, :2] - GOAL) <= 0.3
    assert np.all(replanned.controls >= np.asarray(cfg.control_low) - 1e-9)
    assert np.all(replanned.controls <= np.asarray(cfg.control_high) + 1e-9)


def test_replanner_changes_the_first_unsafe_segment_and_not_the_safe_ones_before(
        original, replanned):
    assert replanned.perturbed and replanned.perturbed[0] == 2, replanned.perturbed
    np.testing.assert_array_equal(replanned.controls[:2], original.controls[:2])
    assert np.abs(replanned.controls[2] - original.controls[2]).max() > 1e-3
    assert replanned.nlp_calls >= 1 and replanned.risk_calls >= 2
    assert replanned.time_to_first_safe_s is not None and replanned.time_to_first_safe_s > 0


def test_frozen_segments_are_kept_and_an_unsafe_frozen_one_is_infeasible(
        car, flow, planner, unc, original):
    """On the move the executing segment is frozen: the repair may change what follows it,
    never it; if the frozen prefix itself is unsafe the run is infeasible, not "safe"."""
    rp = direct_replanner(car, ReplannerSettings(threshold=GAMMA), seed=0, flow=flow,
                          planner_settings=planner.settings)
    res = rp.run(START, GOAL, GRAZED, unc, SEGMENTS, 50, initial_plan=original, frozen=2)
    assert res.feasible, res.reason
    np.testing.assert_array_equal(res.controls[:2], original.controls[:2])
    assert min(res.perturbed) >= 2
    stuck = rp.run(START, GOAL, GRAZED, unc, SEGMENTS, 50, initial_plan=original, frozen=3)
    assert not stuck.feasible and "segment 2 is frozen" in stuck.reason
    assert stuck.controls.shape == (2, 2)          # the verified prefix before it
    with pytest.raises(ConfigError):
        rp.run(START, GOAL, GRAZED, unc, SEGMENTS, 50, frozen=1)   # nothing to freeze


def test_impossible_scene_is_infeasible_never_safe(car, flow, planner, unc):
    # An obstacle 0.12 m beside the start: the initial uncertainty (5 sigma = 0.5 m)
    # overlaps it before any control can act, so no candidate for segment 0 is safe.
    obstacles = [Obstacle((0.3, 0.3), 0.18)]
    plan = planner.plan(START, GOAL, obstacles)
    assert plan.success, plan.message
    settings = ReplannerSettings(threshold=GAMMA, search=PerturbationSearch(max_candidates=12))
    rp = direct_replanner(car, settings, samples=300, flow=flow,
                          planner_settings=planner.settings)
    res = rp.run(START, GOAL, obstacles, unc, SEGMENTS, 50, initial_plan=plan)
    assert not res.feasible and res.status == "infeasible"
    assert "segment 0" in res.reason and "no safe perturbation" in res.reason
    assert res.best_candidate_risk is not None and res.best_candidate_risk > GAMMA
    assert res.controls.shape == (0, 2) and res.segment_risks == []


def test_start_inside_an_obstacle_is_infeasible(car, planner, unc):
    obstacles = [Obstacle((0.1, 0.0), 0.3)]
    plan = planner.plan(START, GOAL, obstacles)

    def never_called(scenario):
        raise AssertionError("every candidate enters the obstacle: no risk check needed")

    calls = []

    def check(scenario):
        calls.append(scenario.segments)
        if len(calls) > 1:
            never_called(scenario)
        return RiskResult("fake", "fake", 10, GAMMA,
                          [SegmentRisk(j, 1.0, np.zeros(50), False, 0.0, std_error=0.0,
                                       risk_upper=1.0, prefix_upper=1.0 + j)
                           for j in range(scenario.segments)])

    rp = Replanner(car, check, lambda *a: planner.plan(a[0], a[1], a[2], segments=a[3]),
                   ReplannerSettings())
    res = rp.run(START, GOAL, obstacles, unc, SEGMENTS, 50, initial_plan=plan)
    assert res.status == "infeasible" and "entering an obstacle" in res.reason


def _fake_result(scenario, risk=0.0, valid=True):
    res = RiskResult("fake", "fake", 10, scenario.threshold,
                     [SegmentRisk(j, risk, np.zeros(scenario.steps_per_segment), True, 0.0,
                                  std_error=0.0, risk_upper=risk, prefix_upper=(j + 1) * risk)
                      for j in range(scenario.segments)])
    res.valid = valid
    if not valid:
        res.reason = "fake failure"
    return res


@pytest.mark.parametrize("failure", ["invalid", "raises", "nan", "short"])
def test_invalid_risk_result_counts_as_unsafe(car, planner, unc, original, failure):
    """A checker that fails in any way (here: always, with risk 0 reported) never
    yields a safe plan, however harmless its numbers look."""
    def check(scenario):
        if failure == "raises":
            raise RuntimeError("service timed out")
        res = _fake_result(scenario, risk=0.0, valid=failure != "invalid")
        if failure == "nan":
            res.segments[-1].risk = float("nan")
        if failure == "short":
            res.segments = res.segments[:-1]
        return res

    rp = Replanner(car, check, lambda s, g, o, n, w: planner.plan(s, g, o, segments=n,
                                                                   warm_start=w),
                   ReplannerSettings(search=PerturbationSearch(max_candidates=5, max_window=1)))
    res = rp.run(START, GOAL, GRAZED, unc, SEGMENTS, 50, initial_plan=original)
    assert not res.feasible and res.status == "infeasible"
    assert res.reason.startswith("segment 0")
    assert res.best_candidate_risk is None      # no candidate produced a usable number


def test_invalid_result_for_a_late_segment_only_repairs_from_there(car, planner, unc,
                                                                   original):
    """Valid and zero for prefixes that do not reach segment 3, invalid once they do:
    segments 0..2 are verified, segment 3 can never be, and the plan is infeasible
    with the verified prefix returned."""
    def check(scenario):
        return _fake_result(scenario, 0.0, valid=scenario.segments < 4)

    rp = Replanner(car, check, lambda s, g, o, n, w: planner.plan(s, g, o, segments=n,
                                                                   warm_start=w),
                   ReplannerSettings(search=PerturbationSearch(max_candidates=3, max_window=1)))
    res = rp.run(START, GOAL, GRAZED, unc, SEGMENTS, 50, initial_plan=original)
    assert res.status == "infeasible" and res.reason.startswith("segment 3")
    np.testing.assert_array_equal(res.controls, original.controls[:3])
    assert res.states.shape == (151, 3) and res.segment_risks == [0.0, 0.0, 0.0]


def test_a_safe_plan_is_returned_unchanged(car, planner, unc, original):
    rp = Replanner(car, lambda sc: _fake_result(sc, 0.0), lambda *a: None, ReplannerSettings())
    res = rp.run(START, GOAL, GRAZED, unc, SEGMENTS, 50, initial_plan=original)
    assert res.feasible and res.status == "safe" and res.perturbed == []
    np.testing.assert_array_equal(res.controls, original.controls)
    assert res.nlp_calls == 0 and res.risk_calls == 1 and res.time_to_first_safe_s is None


def test_prefix_cache_is_bit_identical_to_the_estimator(car, flow):
    est = make_estimator("barycentric", samples=200, seed=3)
    checker = CachedChecker(est, flow)
    obstacles = [Obstacle((1.0, 0.3), 0.2), Obstacle((2.2, -0.2), 0.15)]
    plans = [[[1.0, 0.0], [1.0, 0.2]], [[1.0, 0.0], [1.0, 0.2], [1.1, -0.2]],
             [[1.0, 0.0], [1.0, 0.2], [0.9, 0.3]], [[1.0, 0.0]]]
    for controls in plans:
        sc = build_scenario(car, START, controls, 50, obstacles)
        cached, fresh = checker(sc), est.estimate(sc, flow)
        assert [s.risk for s in cached.segments] == [s.risk for s in fresh.segments]
        assert [s.prefix_upper for s in cached.segments] == [s.prefix_upper
                                                             for s in fresh.segments]
        assert cached.segments[0].risk > 0
    assert checker.cache.segments_reused >= 4


def test_settings_are_validated(car):
    with pytest.raises(ConfigError, match="budget"):
        ReplannerSettings(budget="sometimes")
    with pytest.raises(ConfigError, match="threshold"):
        ReplannerSettings(threshold=1.5)
    with pytest.raises(ConfigError, match="max_candidates"):
        PerturbationSearch(max_candidates=0)
    with pytest.raises(ConfigError, match="order"):
        PerturbationSearch(order="spiral")
    with pytest.raises(ConfigError, match="seed"):
        PerturbationSearch(seed=-1)
    with pytest.raises(ConfigError, match="ranges needs 2"):
        Replanner(car, lambda s: None, lambda *a: None,
                  ReplannerSettings(search=PerturbationSearch(ranges=(0.1, 0.1, 0.1))))


def test_search_grid_is_documented_shape(car):
    du, dist, ray = PerturbationSearch(steps=4, order="rays").grid(car)
    assert du.shape == (8 * 4, 2) and len(set(ray.tolist())) == 8
    np.testing.assert_allclose(np.abs(du).max(axis=0), [0.8, 0.8])   # 0.4 of the spans
    du, dist, _ = PerturbationSearch(steps=2, order="nearest").grid(car)
    assert du.shape == (24, 2) and dist.min() == pytest.approx(0.5)


def test_random_candidates_are_seeded_admissible_and_another_seed_draws_others(car):
    search = PerturbationSearch(order="random", max_candidates=40, range_fraction=1.0, seed=3)
    unit, _, ray = search.grid(car)
    again, _, _ = PerturbationSearch(order="random", max_candidates=40, seed=3).grid(car)
    other, _, _ = PerturbationSearch(order="random", max_candidates=40, seed=4).grid(car)
    assert unit.shape == (40, 2) and np.all(ray == -1)
    np.testing.assert_array_equal(unit, again)
    assert not np.any(np.isclose(unit, other).all(axis=1))
    # spread over what keeps every control of the window within the limits
    base = np.array([[1.9, -0.5], [1.5, 0.2]])
    du, dist = search.admissible(car, unit, base)
    for row in base:
        assert np.all(row + du >= np.asarray(car.control_low) - 1e-12)
        assert np.all(row + du <= np.asarray(car.control_high) + 1e-12)
    assert du[:, 0].min() < -1.0 and du[:, 0].max() > 0.0       # v: -1.5 .. +0.1
    np.testing.assert_allclose(dist, np.linalg.norm(du / search.ranges_for(car), axis=1))


# ------------------------------------------------------------------ evaluation CLI
#: A small world for the CLI contract: 3-segment plans past one disc beside the route, which
#: the straight plan may graze: Algorithm 1 and the distance re-plan each find a plan in a
#: few NLP solves (a disc on the route, or two, cost them tens of solves, most of the test).
SMALL_EVAL = """
car:
  start: [0.0, 0.0, 0.0]
  goal: {x: [2.6, 3.0], y: [-0.2, 0.2]}
  segments: 3
  steps_per_segment: 50
  goal_tolerance: 0.3
  obstacles: {count: [1, 1], radius: [0.2, 0.3], along: [0.4, 0.7], lateral: [0.2, 0.3],
              min_start_gap: 0.5, min_goal_gap: 0.5}
evaluation: {envs: 5, max_attempts: 50, rollouts: 100000, threshold: 1.0e-4}
"""


def test_distance_test_counts_the_steps_within_the_safety_distance(car_config):
    """Straight reference at 1 m/s along x (dt 0.02 s), a disc of radius 0.2 at (1, 0.5):
    the surface gap at step t is |(0.02 t - 1, 0.5)| - 0.2, so a step counts for d = 0.35
    exactly when |0.02 t - 1| < sqrt(0.55^2 - 0.25) = 0.229..; the distance d = 0.25 is
    never broken (closest gap 0.3)."""
    sc = build_scenario(car_config, [0.0, 0.0, 0.0], [[1.0, 0.0], [1.0, 0.0]], 50,
                        [{"center": [1.0, 0.5], "radius": 0.2}], threshold=0.0)
    flow = make_flow("exact", car_config)
    t = np.arange(1, 101)
    expected = (np.abs(0.02 * t - 1.0) < math.sqrt(0.55**2 - 0.25)).astype(float)
    res = DistanceTest(0.35).estimate(sc, flow)
    assert res.valid and not res.safe
    got = np.concatenate([seg.per_step for seg in res.segments])
    np.testing.assert_array_equal(got, expected)
    assert [seg.safe for seg in res.segments] == [False, False]
    assert res.total_risk_upper == expected.sum()
    ok = DistanceTest(0.25).estimate(sc, flow)
    assert ok.valid and ok.safe and ok.total_risk == 0.0
    with pytest.raises(ConfigError, match="distance"):
        DistanceTest(-0.1)


@pytest.mark.parametrize("patch, needle", [
    ({"report_seed": 0}, "is one of the tuning_seeds"),
    ({"tuning_seeds": 3}, "tuning_seeds must be a list of integers"),
    ({"tuning_seeds": [0, "1"]}, "tuning_seeds must be a list of integers"),
    ({"report_seed": 1.5}, "report_seed must be an integer"),
])
def test_evaluation_seed_split_is_validated(tmp_path, patch, needle):
    cfg = tmp_path / "evaluation.yaml"
    cfg.write_text(SMALL_EVAL.replace("evaluation: {envs: 5,",
                                      "evaluation: {" + ", ".join(
                                          f"{k}: {json.dumps(v)}" for k, v in patch.items())
                                      + ", envs: 5,"))
    with pytest.raises(ConfigError, match=needle):
        load_evaluation_config("car", cfg)


def test_shipped_evaluation_config_reports_a_held_out_seed():
    _, _, settings = load_evaluation_config("car")
    assert settings.report_seed not in settings.tuning_seeds
    assert settings.held_out(settings.report_seed)
    assert not any(settings.held_out(s) for s in settings.tuning_seeds)


def _route_gaps(spec, goal, obstacles):
    """Per obstacle: (distance along the start->goal line, surface gap to that line)."""
    s0 = np.asarray(spec.start[:2])
    u = (np.asarray(goal[:2]) - s0) / np.linalg.norm(np.asarray(goal[:2]) - s0)
    out = []
    for o in obstacles:
        rel = np.asarray(o.center[:2]) - s0
        out.append((float(rel @ u), abs(float(rel @ np.array([-u[1], u[0]]))) - o.radius))
    return out


@pytest.mark.parametrize("system", ["car", "hovercraft"])
def test_environment_families_differ_as_documented(system):
    """The default family puts passages of near_start.gap beside the route near the start;
    the paper family draws the route's obstacles only (config/evaluation.yaml)."""
    _, passages, _ = load_evaluation_config(system)
    _, paper, _ = load_evaluation_config(system, family="paper")
    assert passages.family == "passages" and paper.family == "paper"
    assert paper.near_count == (0, 0) and passages.near_count[1] >= 1
    assert {k: v for k, v in vars(paper).items() if not k.startswith("near") and k != "family"} \
        == {k: v for k, v in vars(passages).items() if not k.startswith("near") and k != "family"}
    near = 0
    for attempt in range(40):
        for spec in (passages, paper):
            drawn = sample_environment(spec, np.random.default_rng([1, attempt]))
            if drawn is None:
                continue
            goal, obstacles = drawn
            length = float(np.linalg.norm(np.asarray(goal[:2]) - spec.start[:2]))
            gaps = _route_gaps(spec, goal, obstacles)
            assert spec.count[0] + spec.near_count[0] <= len(obstacles) \
                <= spec.count[1] + spec.near_count[1]
            if spec is paper:   # every disc is a route obstacle: centre within `lateral`
                assert all(spec.along[0] * length - 1e-9 <= a <= spec.along[1] * length + 1e-9
                           and g + o.radius <= spec.lateral[1] + 1e-9
                           for (a, g), o in zip(gaps, obstacles))
            # a passage: a surface within near_start.gap of the route, near_start.along in
            passage = sum(passages.near_along[0] - 1e-9 <= a <= passages.near_along[1] + 1e-9
                          and 0 <= g <= passages.near_gap[1] + 1e-9 for a, g in gaps)
            if spec is paper:
                assert passage == 0
            near += passage
    assert near >= 10
    with pytest.raises(ConfigError, match="unknown environment family 'nope'"):
        load_evaluation_config(system, family="nope")


def test_evaluate_cli_json_contract(tmp_path):
    out_dir = tmp_path / "eval"
    cfg = tmp_path / "evaluation.yaml"
    cfg.write_text(SMALL_EVAL)
    res = subprocess.run(
        [sys.executable, "-m", "density_planner_ros.cli", "evaluate", "--system", "car",
         "--config", str(cfg), "--envs", "2", "--rollouts", "2000", "--methods", "original",
         "ours", "dr=0.2", "--samples", "500", "--json", "--quiet", "--out", str(out_dir)],
        capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    # without --seed: the report seed, which no setting was tuned on
    assert out["system"] == "car" and out["envs"] == 2 and out["seed"] == 1
    assert out["held_out"] is True and out["tuning_seeds"] == [0]
    assert out["family"] == "passages"    # the default family (SMALL_EVAL has no families)
    assert set(out["methods"]) == {"original", "ours", "dr=0.2"}
    for name, m in out["methods"].items():
        assert 0.0 <= m["feasibility"] <= 1.0
        assert isinstance(m["median_plan_time_s"], float) and m["median_plan_time_s"] > 0
        cp = m["collision_probability"]
        assert cp is None or (isinstance(cp, float) and 0.0 <= cp <= 1.0)
    assert out["methods"]["original"]["feasibility"] == 1.0   # kept only if feasible
    # (so that the checks of the re-plans below have plans to check)
    assert all(out["methods"][name]["feasibility"] > 0 for name in ("ours", "dr=0.2"))
    assert out["rollouts"] == 2000
    for key in ("json", "table", "plot"):
        assert (tmp_path / "eval").joinpath(out["files"][key].split("/")[-1]).is_file()
    details = json.loads((out_dir / "car_evaluation.json").read_text())
    assert len(details["environments"]) == 2
    # a feasible distance re-plan keeps 0.2 m from every surface at every step
    system = TrackingSystem(load_system_config("car"))
    for env in details["environments"]:
        o = env["outcomes"]["dr=0.2"]
        if o["feasible"]:
            ref = system.reference_rollout(np.asarray(env["start"]), np.asarray(o["controls"]),
                                           50)[:, :2]
            for ob in env["obstacles"]:
                gap = np.linalg.norm(ref - np.asarray(ob["center"])[:2], axis=1) - ob["radius"]
                assert gap.min() >= 0.2 - 1e-9
    assert math.isclose(details["methods"]["ours"]["feasibility"],
                        out["methods"]["ours"]["feasibility"])
    # collision rates come with their pooled count and exact interval
    for name, m in out["methods"].items():
        plans = [e["outcomes"][name] for e in details["environments"]
                 if e["outcomes"][name]["feasible"]]
        assert m["rollouts_pooled"] == 2000 * len(plans)
        assert m["collisions"] == sum(round(p["collision_probability"] * 2000) for p in plans)
        lo, hi = m["collision_interval_95"]
        assert lo <= m["collision_probability"] <= hi and hi > 0   # 0 collisions: hi > 0
    # a saved run renders the same table again without planning
    again = tmp_path / "again"
    res2 = subprocess.run(
        [sys.executable, "-m", "density_planner_ros.cli", "evaluate", "--system", "car",
         "--config", str(cfg), "--report", str(out_dir / "car_evaluation.json"), "--quiet",
         "--out", str(again)], capture_output=True, text=True, timeout=300)
    assert res2.returncode == 0, res2.stderr
    assert (again / "car_table.md").read_text() == (out_dir / "car_table.md").read_text()
    not_report = tmp_path / "not_report.json"
    not_report.write_text(json.dumps({"system": "car", "envs": 2}))
    bad = subprocess.run(
        [sys.executable, "-m", "density_planner_ros.cli", "evaluate", "--system", "car",
         "--report", str(not_report), "--out", str(tmp_path / "bad")],
        capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "not an evaluation report" in bad.stderr


def test_evaluate_cli_rejects_unknown_method(tmp_path):
    res = subprocess.run(
        [sys.executable, "-m", "density_planner_ros.cli", "evaluate", "--system", "car",
         "--methods", "original", "magic", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "unknown method" in res.stderr
