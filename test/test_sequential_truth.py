"""The sequential true-system Monte Carlo of the evaluation (core.risk.ground_truth):
it stops once the Clopper-Pearson interval is decided against gamma, decides as the
fixed-size run on the same rollouts, counts what a brute-force check of those rollouts
counts, and is wrong no more often than its confidence allows; the interval of a mean of
rates with unequal rollouts covers it."""
from __future__ import annotations

import numpy as np
import pytest

from density_planner_ros.core.risk.ground_truth import (closed_loop_states_from, decide,
                                                        seeded_draws, sequential_decision,
                                                        sequential_truth)
from density_planner_ros.core.risk.result import clopper_pearson, mean_rate_interval
from density_planner_ros.core.world.scenario import build_scenario

GAMMA = 1e-4
LOOKS = (1000, 50_000, 100_000)     #: the evaluation's looks
#: two 1 m/s segments along x past one disc
CONTROLS = [[1.0, 0.0], [1.0, 0.0]]


def _scenario(config, center, radius):
    return build_scenario(config, [0.0, 0.0, 0.0], CONTROLS, 50,
                          [{"center": center, "radius": radius}], threshold=GAMMA)


def _brute_force_collisions(sc, seed, n):
    """Rollouts of the first n draws that come within the disc at some step t >= 1, by
    the distance to its centre (no pre-filter, no shared predicate)."""
    centre = np.asarray(sc.obstacles[0].center)
    r = sc.obstacles[0].radius
    hit = np.zeros(n, dtype=bool)
    states = closed_loop_states_from(sc, *seeded_draws(sc, seed, 0, n))
    next(states)
    for q in states:
        hit |= np.linalg.norm(q[:, :2] - centre, axis=1) < r
    return int(hit.sum())


def test_a_plan_through_a_disc_is_decided_above_gamma_at_the_first_look(car_config):
    sc = _scenario(car_config, [1.0, 0.0], 0.2)
    seq = sequential_truth(sc, GAMMA, LOOKS, seed=3)
    assert (seq.decision, seq.rollouts) == ("above", 1000)
    assert seq.collisions == _brute_force_collisions(sc, 3, 1000)
    assert seq.interval[0] > GAMMA
    fixed = sequential_truth(sc, GAMMA, (1000,), seed=3)
    assert fixed.decision == "above" and fixed.level == 0.95


def test_a_plan_far_from_every_disc_is_decided_below_gamma_at_the_looks_level(car_config):
    """No collision: the 98.3 % upper bound at 50,000 rollouts, ln(120) / 50,000 = 9.6e-5,
    is below gamma; at 1,000 rollouts it is not."""
    sc = _scenario(car_config, [1.0, 3.0], 0.2)
    seq = sequential_truth(sc, GAMMA, LOOKS, seed=4)
    assert (seq.decision, seq.rollouts, seq.collisions) == ("below", 50_000, 0)
    assert seq.interval[1] == pytest.approx(1 - (0.05 / 3 / 2) ** (1 / 50_000))
    assert seq.interval[1] < GAMMA
    fixed = sequential_truth(sc, GAMMA, (50_000,), seed=4)
    assert (fixed.decision, fixed.collisions) == ("below", 0)


def test_an_undecided_plan_runs_every_rollout_and_counts_the_fixed_size_run(car_config):
    """A grazing disc with gamma set to its own measured rate: no look can decide, so the
    sequential run is the fixed-size run, rollout for rollout."""
    sc = _scenario(car_config, [1.0, 0.33], 0.2)
    n = 4000
    reference = _brute_force_collisions(sc, 5, n)
    assert 0 < reference < n
    seq = sequential_truth(sc, reference / n, (1000, 2000, n), seed=5)
    assert (seq.decision, seq.rollouts, seq.collisions) == ("undecided", n, reference)


def test_draws_of_a_range_are_the_rows_of_the_whole_stream(car_config):
    sc = _scenario(car_config, [1.0, 0.0], 0.2)
    e_all, d_all = seeded_draws(sc, 9, 0, 2500)
    e, d = seeded_draws(sc, 9, 1200, 2100)
    np.testing.assert_array_equal(e, e_all[1200:2100])
    np.testing.assert_array_equal(d, d_all[1200:2100])


@pytest.mark.parametrize("rate, wrong", [(GAMMA / 3, "above"), (3 * GAMMA, "below"),
                                         (0.0, "above"), (0.05, "below")])
def test_sequential_decisions_agree_with_the_fixed_size_decision_on_seeded_streams(rate, wrong):
    """Binomial streams of 100,000 trials at looks 1,000 / 50,000 / 100,000: the sequential
    rule is wrong (decides the side the rate is not on) in at most 5 % of 2,000 seeded
    streams, and where both it and the fixed-size 95 % test on the whole stream decide,
    they agree (a disagreement needs one of them wrong: at most 10 %)."""
    looks = (1000, 50_000, 100_000)
    rng = np.random.default_rng(17)
    wrong_seq = disagree = decided = 0
    for _ in range(2000):
        steps = np.diff((0,) + looks)
        counts = np.cumsum(rng.binomial(steps, rate))
        by_look = dict(zip(looks, counts))
        k, n, decision, interval, level = sequential_decision(
            lambda a, b: int(by_look[b] - by_look.get(a, 0)), looks, GAMMA)
        assert k == by_look[n] and level == pytest.approx(1 - 0.05 / 3)
        assert interval == clopper_pearson(k, n, level)
        fixed, _ = decide(int(counts[-1]), looks[-1], GAMMA, 0.95)
        wrong_seq += decision == wrong
        if decision != "undecided" and fixed != "undecided":
            decided += 1
            disagree += decision != fixed
    assert wrong_seq <= 0.05 * 2000
    assert decided > 0 and disagree <= 0.10 * decided


def test_equal_rollouts_give_the_pooled_clopper_pearson_interval():
    assert mean_rate_interval([3, 0, 1], [1000, 1000, 1000]) == clopper_pearson(4, 3000)


def test_the_mean_rate_interval_covers_the_mean_of_unequal_plans():
    """Five plans at rates 0.3, 1e-3, 2e-5, 0, 1e-4 measured with 1,000 to 100,000
    rollouts: over 2,000 seeded repetitions the 95 % interval of the mean of their rates
    holds the true mean in at least 95 % (Fay-Feuer is conservative), and always holds
    the estimate."""
    rates = np.array([0.3, 1e-3, 2e-5, 0.0, 1e-4])
    trials = np.array([1000, 50_000, 50_000, 50_000, 100_000])
    rng = np.random.default_rng(23)
    covered = 0
    for _ in range(2000):
        k = rng.binomial(trials, rates)
        lo, hi = mean_rate_interval(k, trials)
        est = float(np.mean(k / trials))
        assert lo <= est <= hi
        covered += lo <= rates.mean() <= hi
    assert covered >= 0.95 * 2000


def test_sequential_truth_refuses_bad_looks(car_config):
    sc = _scenario(car_config, [1.0, 0.0], 0.2)
    for looks in ((), (1000, 1000), (0, 10)):
        with pytest.raises(ValueError, match="looks"):
            sequential_truth(sc, GAMMA, looks)


def test_a_decision_above_waits_for_the_minimum_of_collisions():
    """A rate of 5e-3 is decided above gamma after 1,000 trials (a handful of events);
    with min_events 50 the same stream stops at 50,000 instead, above, with its count."""
    looks = (1000, 50_000, 100_000)
    rng = np.random.default_rng(29)
    by_look = dict(zip(looks, np.cumsum(rng.binomial(np.diff((0,) + looks), 5e-3))))

    def count(a, b):
        return int(by_look[b] - by_look.get(a, 0))

    early = sequential_decision(count, looks, GAMMA)
    assert early[1:3] == (1000, "above") and early[0] < 50
    late = sequential_decision(count, looks, GAMMA, min_events=50)
    assert late[1:3] == (50_000, "above") and late[0] == by_look[50_000] >= 50
