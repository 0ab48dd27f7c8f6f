"""Error bars, upper bounds, the excluded tail and the calibrated margin, against
independent references (closed forms, brute force, true-system Monte Carlo)."""
from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.stats import chi2, norm

from density_planner_ros.core.density.calibration import conformal_quantile
from density_planner_ros.core.density.margins import stored_margin
from density_planner_ros.core.model.config import load_system_config
from density_planner_ros.core.density.flow import ExactFlow, make_flow
from density_planner_ros.core.risk.ground_truth import ground_truth
from density_planner_ros.core.risk import make_estimator
from density_planner_ros.core.risk.plan_geometry import PlanGeometry, support_corners
from density_planner_ros.core.risk.result import (WeightedTally, clopper_pearson,
                                                  poisson_ratio, upper_bound)
from density_planner_ros.core.world.scenario import DEFAULT_THRESHOLD, load_scenario, scenario_from_dict
from density_planner_ros.core.model.uncertainty import InitialUncertainty, excluded_gaussian_mass


@pytest.mark.parametrize("system", ["car", "hovercraft"])
def test_default_truncation_excludes_less_than_a_tenth_of_the_threshold(system):
    cfg = load_system_config(system)
    unc = InitialUncertainty.from_config(cfg)
    assert unc.cut == cfg.truncation_sigma
    # closed form beside the implementation: 1 - (1 - 2 Q(c))^k
    k = cfg.error_dim
    expected = 1.0 - (1.0 - 2.0 * norm.sf(unc.cut)) ** k
    assert unc.excluded_mass == pytest.approx(expected, rel=1e-9)
    assert unc.excluded_mass < DEFAULT_THRESHOLD / 10
    # and the 3-sigma cut the issue measured: 0.8 % (3 coordinates) .. 1 % (4)
    assert excluded_gaussian_mass(3.0, 3) == pytest.approx(0.0081, abs=2e-4)
    assert excluded_gaussian_mass(3.0, 4) == pytest.approx(0.0108, abs=2e-4)


def test_excluded_mass_matches_sampling_of_the_untruncated_gaussian():
    rng = np.random.default_rng(0)
    z = rng.standard_normal((2_000_000, 3))
    frac = np.mean(np.any(np.abs(z) > 2.5, axis=1))
    assert excluded_gaussian_mass(2.5, 3) == pytest.approx(frac, rel=0.01)


def test_unit_cube_sampler_draws_the_distribution_and_its_density_integrates_to_one():
    cfg = load_system_config("car")
    unc = InitialUncertainty.from_config(cfg, mean=[0.05, -0.02, 0.01])
    rng = np.random.default_rng(1)
    u = unc.sample_unit(400_000, rng)
    e0, d = unc.from_unit(u)
    e_ref, d_ref = unc.sample(400_000, rng)
    np.testing.assert_allclose(e0.mean(axis=0), e_ref.mean(axis=0), atol=2e-3)
    np.testing.assert_allclose(e0.std(axis=0), e_ref.std(axis=0), rtol=0.01)
    np.testing.assert_allclose(np.abs(d).mean(axis=0), np.abs(d_ref).mean(axis=0), rtol=0.01)
    assert unc.unit_density(rng.uniform(size=(400_000, u.shape[1]))).mean() == pytest.approx(
        1.0, rel=0.02)


def test_tally_matches_direct_computation():
    rng = np.random.default_rng(2)
    n, N, L = 5000, 3, 4
    w = rng.exponential(size=n)
    hits = (rng.uniform(size=(n, N, L)) < 0.05).astype(float) * rng.integers(1, 3, (n, N, L))
    tally = WeightedTally(N, L)
    tally.add(w[:1700], hits[:1700])
    tally.add(w[1700:], hits[1700:])
    segs, plan = tally.segments_out(1e-4, 0.95, 0.0, [0.0] * N)
    h = hits.sum(axis=2)
    H = np.cumsum(h, axis=1)
    for j in range(N):
        x = w * h[:, j]
        assert segs[j].risk == pytest.approx(x.mean())
        assert segs[j].std_error == pytest.approx(x.std(ddof=1) / math.sqrt(n), rel=1e-6)
        assert segs[j].collision_probability == pytest.approx(np.mean(w * (h[:, j] > 0)))
        np.testing.assert_allclose(segs[j].per_step, (w[:, None] * hits[:, j]).mean(axis=0))
    X = w * H[:, -1]
    assert plan["std_error"] == pytest.approx(X.std(ddof=1) / math.sqrt(n), rel=1e-6)
    assert plan["collision_probability"] == pytest.approx(np.mean(w * (H[:, -1] > 0)))
    assert plan["total_risk_upper"] >= X.mean() + 1.64 * X.std(ddof=1) / math.sqrt(n)


def test_poisson_and_clopper_pearson_bounds():
    # Garwood: P(Poisson(mu_up) <= k) = 1 - confidence
    for k in (1, 3, 10, 100):
        mu_up = poisson_ratio(k, 0.95) * k
        assert chi2.cdf(2 * mu_up, 2 * (k + 1)) == pytest.approx(0.95)
    assert poisson_ratio(1, 0.95) == pytest.approx(4.744, abs=1e-3)
    lo, hi = clopper_pearson(0, 100, 0.95)
    assert lo == 0.0 and hi == pytest.approx(1 - 0.025 ** (1 / 100), rel=1e-9)
    # few contributing samples: the Poisson bound, not the (too short) normal one
    assert upper_bound(1e-4, 1e-5, 2, 0.95, 0.0) == pytest.approx(1e-4 * poisson_ratio(2, 0.95))
    assert upper_bound(1e-4, 1e-5, 10_000, 0.95, 2e-6) == pytest.approx(
        1e-4 + 1.6449 * 1e-5 + 2e-6, rel=1e-4)


def test_conformal_quantile_covers_new_draws():
    rng = np.random.default_rng(3)
    scores = rng.lognormal(size=(2000, 5))
    q = conformal_quantile(scores, 0.99)
    fresh = rng.lognormal(size=(200_000, 5))
    np.testing.assert_array_less(0.985, (fresh <= q).mean(axis=0))
    assert np.all(np.isinf(conformal_quantile(scores[:50], 0.99)))    # too few draws
    assert stored_margin({"calibration": {"first_segment": [0.001] * 50,
                                          "chained_segments": [0.002] * 50}}, 10).shape == (2, 10)
    for bad in ({}, {"calibration": {"first_segment": [0.001] * 5,
                                     "chained_segments": [0.002] * 5}},
                {"calibration": {"first_segment": [math.nan] * 50,
                                 "chained_segments": [0.002] * 50}}):
        assert stored_margin(bad, 10) is None


def test_a_plan_takes_the_bound_of_the_largest_speed_floor_its_slowest_segment_reaches():
    """A calibration's per-speed records (``by_min_speed``) hold for the plans whose every
    reference speed reaches their floor: a plan gets the one of the largest floor at or
    below its lowest speed, the all-draws bound below every floor, and a malformed record
    is passed over (never a smaller bound from it)."""
    def rec(value: float, floor=None) -> dict:
        out = {"first_segment": [value] * 50, "chained_segments": [2 * value] * 50}
        return out if floor is None else {"min_speed": floor, **out}
    cal = {**rec(0.3), "by_min_speed": [rec(0.1, 0.3), rec(0.05, 0.6), rec(0.08, 1.0),
                                        {"min_speed": 1.5, "first_segment": [-1.0] * 50,
                                         "chained_segments": [0.0] * 50}]}
    meta = {"calibration": cal}
    for speed, want in ((None, 0.3), (0.2, 0.3), (0.3, 0.1), (0.9, 0.05), (1.2, 0.08),
                        (1.8, 0.08), (math.nan, 0.3)):
        m = stored_margin(meta, 10, min_speed=speed)
        assert m.shape == (2, 10) and m[0, 0] == want and m[1, 0] == 2 * want, speed


BASE = {"system": "car", "start": [0.0, 0.0, 0.0], "controls": [[1.0, 0.0], [1.0, 0.3]],
        "steps_per_segment": 50}


@pytest.fixture(scope="module")
def rare():
    """A disc 0.22 m beside a straight-then-curved car reference, met at 0.6 s: truth
    about 4e-3 (touch probability about 7e-4)."""
    sc = scenario_from_dict({**BASE, "obstacles": [{"center": [0.6, -0.32], "radius": 0.1}]})
    return sc, ground_truth(sc, 600_000, seed=11)


def test_importance_bounds_cover_the_truth_on_the_exact_flow(rare):
    """Model error excluded (exact flow, margin 0): over seeds the estimate is unbiased
    and its upper bound lies above the true risk in (nearly) every seed."""
    sc, truth = rare
    assert 1e-3 < truth.total_risk < 1e-2 and truth.standard_error() < 0.1 * truth.total_risk
    flow = ExactFlow(sc.config)
    res = [make_estimator("importance", samples=1000, seed=s).estimate(sc, flow)
           for s in range(12)]
    assert all(r.valid and r.model_margin == 0.0 for r in res)
    vals = np.array([r.total_risk for r in res])
    assert vals.mean() == pytest.approx(truth.total_risk, rel=0.2)
    assert sum(r.total_risk_upper >= truth.total_risk for r in res) >= 10
    touch = np.array([r.collision_probability for r in res])
    assert touch.mean() == pytest.approx(truth.collision_probability, rel=0.25)
    assert all(r.collision_probability <= r.total_risk for r in res)
    assert all(r.collision_probability_upper >= r.collision_probability for r in res)
    assert not any(r.safe for r in res)          # far above the threshold


@pytest.mark.parametrize("estimator", ["importance", "nearest"])
def test_margin_raises_the_bound_not_the_estimate(rare, estimator):
    """The model margin inflates the obstacles of the bound and the verdict; the point
    estimate stays the flow model's own (the obstacles as given), within its error bar."""
    sc, truth = rare
    flow = ExactFlow(sc.config)
    risks = [make_estimator(estimator, samples=2000, seed=1, model_margin=m)
             .estimate(sc, flow) for m in (0.0, 0.005, 0.02)]
    assert [r.model_margin for r in risks] == [0.0, 0.005, 0.02]
    ups = [r.total_risk_upper for r in risks]
    assert ups[0] < ups[1] < ups[2]
    for r in risks:
        assert r.total_risk <= r.total_risk_upper
        assert abs(r.total_risk - risks[0].total_risk) <= 4 * (r.std_error + risks[0].std_error)
    if estimator == "importance":
        # the inflated bound covers the inflated obstacles: with 2 cm it is far above truth
        assert ups[2] > 1.5 * truth.total_risk
        assert all(r.collision_probability <= r.collision_probability_upper for r in risks)


def test_resimulation_counts_the_inflated_samples_on_the_true_loop(rare):
    """The network screens, the true closed loop decides: a sample at some step between the
    obstacle shrunk by the margin and the inflated one gets its nominal counts from the
    exact flow; every other sample's count, the network's own, is the exact flow's too
    (what the calibrated margin promises: outside the inflated obstacle is outside, inside
    the shrunk one inside). No bound count is below its nominal one."""
    sc, _ = rare
    flow = make_flow("network", sc.config)
    margins = np.asarray(flow.margin(sc.steps_per_segment))
    geo = PlanGeometry(sc, flow, margins, resimulate=True)
    u = np.random.default_rng(3).uniform(size=(3000, sc.uncertainty.support_box()[0].size))
    geo.set_reach(u, 1.2)
    out, nominal = geo.hits(u)
    exact = PlanGeometry(sc, ExactFlow(sc.config), np.zeros_like(margins))
    exact.active = geo.active
    true_counts, _ = exact.hits(u)
    np.testing.assert_array_equal(nominal, true_counts)
    assert np.all(out >= nominal)
    plain = PlanGeometry(sc, flow, margins)
    plain.active = geo.active
    network_out, network_nominal = plain.hits(u)
    assert plain.resimulated == 0 and not plain.resimulating
    # the samples between: recomputed here from the network's distances at the active steps
    centers = np.array([o.center for o in sc.obstacles])
    r0 = np.array([o.radius for o in sc.obstacles])
    between = np.zeros(len(u), dtype=bool)
    for j, _, pos, _, followed in plain.chain(u, all_steps=True):
        dist = np.linalg.norm(pos[:, :, None, :] - centers, axis=-1)       # (L, n, M)
        m = geo.r[j][:, None, :] - r0                                       # the margin
        near = (dist < r0 + m) & (dist >= np.maximum(r0 - m, 0.0)) & geo.active[j][:, None, :]
        between |= near.any(axis=(0, 2)) & followed
    screened = network_out.any(axis=(1, 2))
    assert geo.resimulated == between.sum() and 20 < between.sum() < screened.sum() - 20
    np.testing.assert_array_equal(network_out, out)
    np.testing.assert_array_equal(network_nominal[~between], nominal[~between])
    assert network_nominal[screened & ~between].any()     # decided inside by the network


def _case(name: str):
    """A benchmark case's scenario, its recorded true-system truth and its file's mapping."""
    case = Path(__file__).resolve().parents[1] / "benchmarks" / "cases" / f"{name}.yaml"
    data = yaml.safe_load(case.read_text())
    return load_scenario(case), float(data["ground_truth"]["total_risk"]), data


def test_resimulated_point_estimate_matches_the_true_system_where_the_network_is_off():
    """A rare event decided late in a hovercraft plan (truth 2.0e-5 from 2e7 true-system
    rollouts, benchmarks/cases): millimetres of network error move the flow-model estimate
    by tens of percent; with the screened samples re-simulated the mean over seeds is
    within the accuracy band, and the bound still covers the truth."""
    sc, truth, _ = _case("hovercraft_late_rare")
    flow = make_flow("network", sc.config)
    res = [make_estimator("importance", seed=s).estimate(sc, flow) for s in range(4)]
    assert all(r.valid and r.resimulated > 0 for r in res)
    assert 0.8 <= np.mean([r.total_risk for r in res]) / truth <= 1.5
    assert all(r.total_risk <= r.total_risk_upper for r in res)
    assert sum(r.total_risk_upper >= truth for r in res) >= 3
    off = make_estimator("importance", seed=0, resimulate=False).estimate(sc, flow)
    assert off.resimulated == 0 and off.total_risk != res[0].total_risk
    with pytest.raises(ValueError, match="resimulate"):
        make_estimator("importance", resimulate="yes")


def test_a_collision_on_the_rim_of_the_support_is_not_lost_at_the_default_budget():
    """Hovercraft, a sphere met 0.12 s in: the colliding initial states lie on the rim of
    the 7-D support (truth 2.5e-5 from 2e7 true-system rollouts, benchmarks/cases). A
    proposal spanned by the pilot's first few hits kept their chance clustering in the
    coordinates that do not matter and read 0.07-0.35x the truth on a third of the seeds;
    following the distribution there it must not collapse on any."""
    sc, truth, _ = _case("hovercraft_rim_early")
    flow = make_flow("network", sc.config)
    res = [make_estimator("importance", seed=s).estimate(sc, flow) for s in range(20, 36)]
    ratios = np.array([r.total_risk for r in res]) / truth
    assert all(r.valid for r in res)
    assert 0.8 <= ratios.mean() <= 1.5, ratios
    assert np.sum(ratios < 0.35) <= 1, ratios
    assert sum(r.total_risk_upper >= truth for r in res) >= 14


def test_the_search_frees_the_coordinates_a_collision_does_not_depend_on():
    """Of the rim case's coordinates (4 error, 3 disturbance), its collision depends on
    the lateral error alone this early: moving the others to the mode keeps the heaviest
    hits inside, moving the lateral error there does not; the search's states collide,
    lie no farther from the mode and are more likely than the hits they came from."""
    from density_planner_ros.core.risk.importance import ImportanceEstimator
    sc, _, _ = _case("hovercraft_rim_early")
    flow = make_flow("network", sc.config)
    est = ImportanceEstimator(samples=1000, seed=0)
    margins = np.zeros((2, sc.steps_per_segment))        # first segment, chained ones
    geo = est._geometry(sc, flow, margins)
    rng = np.random.default_rng(0)
    u = rng.uniform(size=(20_000, 7))
    geo.set_reach(u, 1.2)
    c = geo.clearances(u)
    w = sc.uncertainty.unit_density(u)
    found: dict = {}
    est._coordinate_search(geo, u, c, w, found)
    assert list(found) == [(0, 0)]
    free, pts = found[(0, 0)]
    assert not free[1] and free[4:].all()
    assert np.all(geo.clearances(pts)[:, geo.column(0, 0)] < 0)
    hit = np.flatnonzero(c[:, geo.column(0, 0)] < 0)
    elite = u[hit[np.argsort(-w[hit])[:est.elite]]]         # where the search starts
    assert np.abs(pts[:, 1] - 0.5).min() <= np.abs(elite[:, 1] - 0.5).min()
    assert sc.uncertainty.unit_density(pts).max() > w[hit].max()


def test_the_search_finds_the_likely_collisions_at_the_disturbance_bounds():
    """Two spheres decided in the second hovercraft segment; the one below the route is
    hit where the vertical error is traded against the speed and climb disturbances, most
    likely with both disturbances at their bounds (uniform: no less likely there) and the
    errors near the mode. The pilot hits it only on the rim and at support corners; the
    joint move (disturbances to their bounds, errors towards the mode together) must find
    colliding states far more likely than any hit, and the boxes must span those, not the
    corners (a box over every hit spans nearly the whole support)."""
    from density_planner_ros.core.risk.importance import ImportanceEstimator
    sc, _, _ = _case("hovercraft_second_two")
    flow = make_flow("network", sc.config)
    est = ImportanceEstimator(samples=1000, seed=0)
    geo = est._geometry(sc, flow, np.zeros((2, sc.steps_per_segment)))
    rng = np.random.default_rng(0)
    u = np.concatenate([rng.uniform(size=(2000, 7)), support_corners(7)])
    geo.set_reach(u, 1.2)
    c = geo.clearances(u)
    density = sc.uncertainty.unit_density
    w = density(u)
    found: dict = {}
    est._coordinate_search(geo, u, c, w, found)
    hit = c[:, geo.column(1, 1)] < 0
    assert hit[-128:].any()                                 # corners are among the hits
    _, pts = found[(1, 1)]
    assert np.all(geo.clearances(pts)[:, geo.column(1, 1)] < 0)
    assert density(pts).max() > 1000 * w[hit].max()
    kept = est._dense(np.concatenate([u[hit], pts]), sc.uncertainty)
    assert not any(np.isin(k, (0.0, 1.0)).all() for k in kept)
    assert kept[:, 5].max() <= 0.05 and kept[:, 4].min() >= 0.9   # at the bounds
    assert density(kept).min() >= density(pts).max() / est.KEEP


def test_clearances_have_columns_for_the_pairs_in_reach_only():
    """The importance estimator's clearances are kept for the (segment, obstacle) pairs in
    reach only (a world of far obstacles must cost nothing), and the pilot's come from the
    pushes its reach was decided on: both must equal a fresh push's, and each column must
    be the least signed distance over the pair's active steps, computed here directly. The
    step counts that come with them (the adaptive size's plan risk) are hits()' counts."""
    from density_planner_ros.core.world.geometry import center_distances
    rng = np.random.default_rng(4)
    far = [{"center": [float(x), float(s) * y], "radius": 0.15}
           for x, y, s in zip(rng.uniform(0.0, 4.0, 30), rng.uniform(0.3, 1.0, 30),
                              rng.choice([-1, 1], 30))]
    sc = scenario_from_dict({"system": "car", "start": [0.0, 0.0, 0.0],
                             "controls": [[1.0, 0.0]] * 4, "steps_per_segment": 50,
                             "obstacles": [{"center": [0.6, -0.35], "radius": 0.1}] + far})
    flow = make_flow("network", sc.config)
    geo = PlanGeometry(sc, flow, np.full((2, 50), 0.01))
    u = rng.uniform(size=(300, 5))
    from_reach, from_reach_steps = geo.set_reach(u, 1.2, clearances=True)
    pairs = geo.pairs
    assert 0 < len(pairs) < geo.N * geo.M / 4             # the near disc, a few far ones
    assert [tuple(p) for p in pairs] == [tuple(p) for p in np.argwhere(geo.active.any(axis=1))]
    fresh, fresh_steps = geo.clearances(u, steps=True)
    assert from_reach.shape == fresh.shape == (300, len(pairs))
    np.testing.assert_array_equal(from_reach, fresh)
    np.testing.assert_array_equal(geo.clearances(u), fresh)
    # the step counts beside them are the plan risk's counts, as hits() tallies them
    counts = geo.hits(u)[0].sum(axis=(1, 2))
    assert counts.max() >= 2 and 0 < np.count_nonzero(counts) < len(u)
    np.testing.assert_array_equal(from_reach_steps, counts)
    np.testing.assert_array_equal(fresh_steps, counts)
    # brute force: every step of the plan, then the active steps of each pair
    centers = np.array([o.center for o in sc.obstacles])
    for j, steps, pos, _, followed in geo.chain(u, all_steps=True):
        dist = center_distances(pos.astype(np.float64), centers) - geo.r[j][:, None, :]
        for i in np.flatnonzero(geo.active[j].any(axis=0)):
            col = geo.column(j, i)
            rows = geo.active[j][:, i]
            want = np.where(followed, dist[rows, :, i].min(axis=0), np.inf)
            np.testing.assert_allclose(fresh[:, col], want, atol=1e-5)
    print(f"{len(pairs)} of {geo.N * geo.M} pairs in reach")


def test_the_lookahead_pushes_the_samples_only_as_far_as_the_corners_reach():
    """A 16-segment straight car plan beside far discs and one reachable disc in its first
    second: the support's corners, pushed first, show that only the first segments can
    reach anything, so the pilot is pushed no further -- and the triples in reach are
    exactly those a push of the pilot through the whole plan finds."""
    class Counted:                        # the shipped network, counting the rows it pushes
        def __init__(self, flow):
            self.flow, self.rows = flow, []

        def __getattr__(self, name):
            return getattr(self.flow, name)

        def push_at(self, e0, d, u, at):
            self.rows.append(e0.shape[0])
            return self.flow.push_at(e0, d, u, at)

    rng = np.random.default_rng(2)
    obstacles = [{"center": [0.6, -0.35], "radius": 0.1}] + [
        {"center": [float(x), float(s) * (r + g)], "radius": float(r)}
        for x, s, r, g in zip(rng.uniform(0, 16.5, 60), rng.choice([-1, 1], 60),
                              rng.uniform(0.1, 0.2, 60), rng.uniform(0.55, 1.0, 60))]
    sc = scenario_from_dict({"system": "car", "start": [0.0, 0.0, 0.0],
                             "controls": [[1.0, 0.0]] * 16, "steps_per_segment": 50,
                             "obstacles": obstacles})
    flow = Counted(make_flow("network", sc.config))
    u = np.concatenate([rng.uniform(size=(200, 5)), support_corners(5)])
    margins = np.full((2, 50), 0.01)
    geo = PlanGeometry(sc, flow, margins)
    geo.set_reach(u, 1.2)
    pilot_pushes = sum(n == len(u) for n in flow.rows)
    full = PlanGeometry(sc, flow, margins)
    full.LOOKAHEAD_WIDEN = 1e9                       # every segment within the look-ahead
    flow.rows.clear()
    full.set_reach(u, 1.2)
    assert sum(n == len(u) for n in flow.rows) == 16
    assert 1 <= pilot_pushes <= 3, pilot_pushes
    assert geo.active.any() and np.array_equal(geo.active, full.active)


def test_the_spatial_cull_of_far_circles_gives_the_dense_pre_filter_bitwise():
    """The pre-filter's gaps are computed only for the circles whose distance to a
    segment's box of reference positions comes within the reach: on seeded worlds of 200
    circles near and far, at reach radii of the support's corners and widenings that put
    single circles just inside and just outside the reach at one step, the mask is the one
    the gaps of every circle at every step give (computed here directly)."""
    from density_planner_ros.core.world.geometry import center_distances
    for seed in range(3):
        rng = np.random.default_rng(60 + seed)
        obstacles = [{"center": [float(x), float(s) * (r + g)], "radius": float(r)}
                     for x, s, r, g in zip(rng.uniform(-1, 9, 200), rng.choice([-1, 1], 200),
                                           rng.uniform(0.05, 0.3, 200),
                                           rng.uniform(0.0, 3.0, 200))]
        sc = scenario_from_dict({"system": "car", "start": [0.0, 0.0, 0.0],
                                 "controls": [[1.0, 0.0]] * 4 + [[0.8, 0.4]] * 4,
                                 "steps_per_segment": 50, "obstacles": obstacles})
        geo = PlanGeometry(sc, make_flow("network", sc.config), np.full((2, 50), 0.01))
        gaps = geo._reference_gaps()
        reach = geo._corner_reach(support_corners(5))
        centers = np.array([o.center for o in sc.obstacles])
        culled = 0
        for j in range(geo.N):
            p_ref = geo.q_ref[1 + j * 50:1 + (j + 1) * 50, :2]
            dense = center_distances(p_ref, centers) - geo.r[j]              # (L, M)
            ratio = dense / reach[j][:, None]
            edge = [float(ratio[:, i].min()) for i in rng.choice(200, 5, replace=False)]
            for widen in [0.5, 1.2, 3.0] + [w * f for w in edge for f in (1 - 1e-12, 1 + 1e-12)]:
                want = dense < widen * reach[j][:, None]
                got = gaps.within(j, reach[j], widen)
                np.testing.assert_array_equal(got, want)
                culled += int(np.count_nonzero(gaps.lower[j] >= (widen * reach[j]).max()))
        assert culled > 0                              # far circles were never computed


def _figures(r):
    """Everything an estimate reports that a cache must not change, segment by segment."""
    return ([(s.risk, s.risk_upper, s.prefix_upper) for s in r.segments],
            r.total_risk, r.total_risk_upper, r.collision_probability,
            r.collision_probability_upper, r.unknown_mass, r.excluded_mass, r.samples_used,
            r.resimulated)


def test_the_corners_look_ahead_kept_per_plan_prefix_changes_no_estimate():
    """The corners' pushes are kept per plan prefix for the network flow: a repeated check,
    a check of a plan that shares only its first segments, and a check after the weights
    changed in place give, bitwise, the figures of a check that pushes the corners through
    the whole plan (a cleared cache) -- on seeded worlds of far discs with one disc just
    inside the look-ahead's reach in a late segment, where the pilot must be pushed that
    far -- and the tail mass is accounted for in every bound. A warm check pushes no corner
    through a segment an earlier check pushed them through."""
    import torch
    from density_planner_ros.core.risk.plan_geometry import clear_corner_cache

    base = scenario_from_dict({"system": "car", "start": [0.0, 0.0, 0.0],
                               "controls": [[1.0, 0.0]] * 12, "steps_per_segment": 50,
                               "obstacles": []})
    flow = make_flow("network", base.config)
    rows = []
    push_at = flow.push_at
    flow.push_at = lambda e0, d, u, at: (rows.append(e0.shape[0]), push_at(e0, d, u, at))[1]
    corners = support_corners(5).shape[0]
    # the corners' reach at step 30 of segment 8, measured with a cleared cache: a disc
    # whose gap there is 0.95 x the look-ahead's reach is just inside it
    geo = PlanGeometry(base, flow, np.full((2, 50), 0.01))
    clear_corner_cache(flow)
    reach = geo._corner_reach(support_corners(5))[8][29]
    widen = geo.LOOKAHEAD_WIDEN
    ref = geo.q_ref[1 + 8 * 50 + 29]
    for seed in range(3):
        rng = np.random.default_rng(40 + seed)
        est = make_estimator("importance", seed=seed)
        r_in = 0.05 + est.margins(flow, 50)[1, 29]          # inflated by the margin there
        inside = {"center": [float(ref[0]), float(ref[1] + r_in + 0.95 * widen * reach)],
                  "radius": 0.05}
        far = [{"center": [float(x), float(s) * (r + g)], "radius": float(r)}
               for x, s, r, g in zip(rng.uniform(2.5, 12.0, 40), rng.choice([-1, 1], 40),
                                     rng.uniform(0.1, 0.2, 40), rng.uniform(0.55, 1.0, 40))]
        near = {"center": [0.6, -0.35], "radius": 0.1}
        plan = {"system": "car", "start": [0.0, 0.0, 0.0], "steps_per_segment": 50,
                "obstacles": [near, inside] + far}
        sc = scenario_from_dict({**plan, "controls": [[1.0, 0.0]] * 12})
        turn = scenario_from_dict({**plan, "controls": [[1.0, 0.0]] * 6 + [[0.8, 0.3]] * 6})
        g = PlanGeometry(sc, flow, est.margins(flow, 50))
        clear_corner_cache(flow)
        assert g._lookahead(g._reference_gaps(), 1.2) >= 8      # the disc just inside
        for plan_sc in (sc, turn):
            clear_corner_cache(flow)
            rows.clear()
            cold = est.estimate(plan_sc, flow)
            cold_corner_pushes = rows.count(corners)
            rows.clear()
            warm = est.estimate(plan_sc, flow)                   # the same plan again
            assert cold.valid and _figures(warm) == _figures(cold)
            assert cold_corner_pushes - rows.count(corners) == 12
            assert cold.total_risk_upper >= cold.excluded_mass > 0
            assert cold.excluded_mass == sc.uncertainty.excluded_mass
        # the turning plan after the straight one: the first 6 segments' corners are kept
        clear_corner_cache(flow)
        est.estimate(sc, flow)
        rows.clear()
        prefix = est.estimate(turn, flow)
        assert rows.count(corners) == 6 + (cold_corner_pushes - 12)
        assert _figures(prefix) == _figures(cold)
    # weights changed in place (here by adding zero): the kept corners are not used
    rows.clear()
    est.estimate(turn, flow)
    assert rows.count(corners) == cold_corner_pushes - 12      # all warm
    with torch.no_grad():
        flow.model.net.mlp[0].bias.add_(0.0)
    rows.clear()
    assert _figures(est.estimate(turn, flow)) == _figures(cold)
    assert rows.count(corners) == cold_corner_pushes             # pushed again


def test_center_distances_are_numpys_norm_bitwise():
    from density_planner_ros.core.world.geometry import center_distances
    rng = np.random.default_rng(0)
    for p in (2, 3):
        pts, centers = rng.normal(size=(7, 9, p)), rng.normal(size=(11, p))
        np.testing.assert_array_equal(center_distances(pts, centers),
                                      np.linalg.norm(pts[..., None, :] - centers, axis=-1))


def test_the_adaptive_size_is_fixed_before_the_estimate_draws():
    """The estimate's size comes from the pilot's and the rounds' samples: the budget where
    the verdict is not open (a threshold far above the risk), the cap where the target
    error cannot be met, in between otherwise."""
    sc, _, data = _case("hovercraft_turn_two")
    flow = make_flow("network", sc.config)
    corners = 2 ** 7
    closed = scenario_from_dict({**data, "threshold": 0.5})
    assert make_estimator("importance", seed=1).estimate(closed, flow).samples_used == 1000 + corners
    tight = make_estimator("importance", seed=1, target_rel_error=0.01).estimate(sc, flow)
    assert tight.samples_used == 8000
    sizes = {make_estimator("importance", seed=s).estimate(sc, flow).samples_used
             for s in range(4)}
    assert sizes <= set(range(1000 + corners, 8001)) and len(sizes) > 1


@pytest.mark.parametrize("estimator", ["importance", "monte_carlo"])
def test_a_large_estimate_counted_on_two_threads_is_one_threads_to_the_bit(rare, estimator,
                                                                          monkeypatch):
    """Beyond one chunk of samples the counting runs on every core, each thread with its
    own copy of the plan's per-call state, the chunks added in order: estimate, bounds and
    re-simulation count must be those of one thread, bitwise."""
    from density_planner_ros.core.risk import importance

    sc, _ = rare
    flow = make_flow("network", sc.config)
    # chunks of 4,096 instead of 16,384: the same several-chunk path at a quarter of the
    # cost (the sums' order, not the chunks' size, is what the threads could change)
    monkeypatch.setattr(importance.TrajectoryEstimator, "CHUNK", 4096)
    est = make_estimator(estimator, samples=5 * importance.TrajectoryEstimator.CHUNK, seed=3)
    used = []
    real = importance.tally_workers

    def workers(n: int, forced: int) -> int:
        used.append((n, forced))
        assert real(n) == min(n, len(os.sched_getaffinity(0)))
        return min(n, forced)

    runs = {}
    for forced in (1, 2, 3):
        monkeypatch.setattr(importance, "tally_workers", lambda n, f=forced: workers(n, f))
        runs[forced] = est.estimate(sc, flow)
    assert [f for n, f in used if n > 1] == [1, 2, 3]   # the final draw: several chunks
    one = runs[1]
    assert one.valid and one.total_risk > 0 and one.resimulated > 3     # summed over the threads
    for r in (runs[2], runs[3]):
        assert (r.total_risk, r.total_risk_upper, r.collision_probability,
                r.collision_probability_upper, r.std_error, r.resimulated) == (
            one.total_risk, one.total_risk_upper, one.collision_probability,
            one.collision_probability_upper, one.std_error, one.resimulated)
        assert [x.risk for x in r.segments] == [x.risk for x in one.segments]


def test_monte_carlo_error_bar_is_the_binomial_one(rare):
    sc, truth = rare
    res = make_estimator("monte_carlo", samples=200_000, seed=4).estimate(sc, ExactFlow(sc.config))
    p = res.collision_probability
    assert res.samples_used == 200_000
    # the touch probability's error bar is a binomial one
    k = round(p * 200_000)
    assert k > 50
    assert res.collision_probability_upper == pytest.approx(
        upper_bound(p, math.sqrt(p * (1 - p) / (200_000 - 1)), k, 0.95, res.excluded_mass),
        rel=1e-6)
    assert abs(res.total_risk - truth.total_risk) < 4 * math.hypot(res.std_error,
                                                                   truth.standard_error())


def test_monte_carlo_without_a_hit_is_bounded_by_the_rule_of_three(rare):
    """Plain Monte Carlo that misses a touch probability of about 7e-4 (200 samples: most
    seeds see no hit) must not certify the plan: 0 of n bounds the probability by
    -ln(0.05) / n = 0.015 only, far above gamma = 1e-4."""
    sc, truth = rare
    assert truth.collision_probability > 3e-4
    flow = ExactFlow(sc.config)
    misses = [r for r in (make_estimator("monte_carlo", samples=200, seed=s).estimate(sc, flow)
                          for s in range(8)) if r.total_risk == 0.0]
    assert len(misses) >= 3
    floor = -math.log(0.05) / 200
    for r in misses:
        assert r.valid and not r.safe
        assert r.total_risk_upper >= floor and r.collision_probability_upper >= floor
        assert r.segments[0].risk_upper >= floor       # the disc is met in segment 0
    # with a hit the usual bounds apply, and the estimate is the sample mean
    hit = make_estimator("monte_carlo", samples=20_000, seed=0).estimate(sc, flow)
    assert hit.total_risk > 0 and hit.total_risk_upper >= hit.total_risk


def test_no_calibration_means_invalid_never_safe():
    sc = scenario_from_dict({**BASE, "obstacles": [{"center": [5.0, 5.0], "radius": 0.1}]})

    class Uncalibrated(ExactFlow):
        name = "uncalibrated"

        def margin(self, steps, controls=None):
            return None

    res = make_estimator("importance", samples=200).estimate(sc, Uncalibrated(sc.config))
    assert not res.valid and not res.safe and res.invalid_kind == "no_margin"
    assert "calibrate" in res.reason
    fixed = make_estimator("importance", samples=200, model_margin=0.01).estimate(
        sc, Uncalibrated(sc.config))
    assert fixed.valid and fixed.safe and fixed.total_risk == 0.0
    assert fixed.total_risk_upper == pytest.approx(fixed.excluded_mass)


# ------------------------------------------------------------------ checkpoint identity
def test_shipped_checkpoints_match_their_manifest_and_calibration():
    from density_planner_ros.core.density.flow import make_flow
    from density_planner_ros.core.density.network import read_manifest
    manifest = read_manifest()
    for system in ("car", "hovercraft"):
        cfg = load_system_config(system)
        for kind, name in (("network", f"{system}_trajectory.pt"), ("paper-network", f"{system}.pt")):
            flow = make_flow(kind, cfg)
            assert flow.model.provenance == "shipped" and name in manifest
            assert manifest[name]["sha256"] == flow.model.sha256
            m = flow.margin(50)
            assert m is not None and m.shape == (2, 50) and 0 < m.max() < 0.02


def test_a_checkpoint_resaved_with_a_wider_box_loses_its_calibration(tmp_path):
    """Same weights, training box widened and re-saved: the stored calibration no longer
    matches the model, so an 'auto' check is invalid (never safe) instead of certifying an
    extrapolating network with the old margin."""
    from density_planner_ros.core.density.flow import NetworkFlow
    from density_planner_ros.core.density.network import load_checkpoint, save_checkpoint
    cfg = load_system_config("car")
    shipped = NetworkFlow.from_checkpoint(cfg)
    wide = dict(shipped.model.config)
    wide["training"] = {**wide["training"], "error_box": [2.0, 2.0, 1.0]}
    path = save_checkpoint(tmp_path / "wide.pt", shipped.model.net, wide, shipped.model.metadata)
    forged = NetworkFlow(load_checkpoint(path, cfg), cfg)
    assert forged.model.provenance == "foreign" and forged.margin(50) is None
    sc = scenario_from_dict({**BASE, "initial_std": [0.3, 0.3, 0.15],
                             "obstacles": [{"center": [0.6, -1.2], "radius": 0.1}]})
    res = make_estimator("importance", samples=300).estimate(sc, forged)
    assert not res.valid and not res.safe and res.invalid_kind == "no_margin"


def test_an_edited_shipped_checkpoint_is_refused(tmp_path):
    """A models directory with its manifest (a copy of the shipped one): a file changed
    after the manifest was written is refused with one line; an untouched one loads."""
    import shutil

    from density_planner_ros.core.density.network import CheckpointError, load_checkpoint, shipped_models_dir
    models = tmp_path / "models"
    shutil.copytree(shipped_models_dir(), models)
    cfg = load_system_config("car")
    assert load_checkpoint(models / "car.pt", cfg).provenance == "foreign"  # not the package's
    data = bytearray((models / "car_trajectory.pt").read_bytes())
    (models / "car_trajectory.pt").write_bytes(bytes(data) + b"\0")          # still a valid zip
    with pytest.raises(CheckpointError, match="does not match the manifest.json"):
        load_checkpoint(models / "car_trajectory.pt", cfg)
