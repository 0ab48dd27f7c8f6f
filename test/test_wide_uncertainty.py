"""A start spread wider than the network's training box holds (docs/robots.md,
``max_initial_std``): the samples outside are followed on the closed loop, the check
gets a number; checked against true-system Monte Carlo (benchmarks/wide_uncertainty.py
gives the full table)."""
from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from density_planner_ros.core.density.flow import make_flow
from density_planner_ros.core.model.config import load_robot
from density_planner_ros.core.risk import make_estimator
from density_planner_ros.core.risk.ground_truth import ground_truth
from density_planner_ros.core.world.scenario import load_scenario
from density_planner_ros.resources import share_path

CASES = ["car_amcl_wide", "car_amcl_widest"]


@pytest.fixture(scope="module")
def car_flow():
    return make_flow("network", load_robot("car"))


@pytest.mark.parametrize("name", CASES)
def test_a_wide_start_spread_gets_an_estimate_that_covers_the_truth(name, car_flow):
    """Five seeded checks at the default 1,000 samples against 300,000 true-system
    rollouts: every check valid with samples followed on the closed loop, the mean of the
    point estimates within 0.9-2.5x of the truth (widened by its 95 % interval), every
    upper bound above the truth's lower 95 % limit."""
    file = share_path("config", "scenarios", f"{name}.yaml")
    sc = load_scenario(file)
    truth = ground_truth(load_scenario(file, horizon=10**6), 300_000, seed=11)
    p, se = truth.total_risk, truth.standard_error()
    assert p > 0 and se < 0.15 * p
    results = [make_estimator("importance", samples=1000, seed=s).estimate(sc, car_flow)
               for s in range(5)]
    for r in results:
        assert r.valid, r.reason
        assert r.closed_loop_samples > 0 and r.unknown_mass == 0.0
        assert r.total_risk_upper >= p - 1.96 * se
    mean = float(np.mean([r.total_risk for r in results]))
    assert 0.9 * (p - 1.96 * se) <= mean <= 2.5 * (p + 1.96 * se)


def test_a_spread_the_robot_does_not_support_is_refused_with_the_reason(car_flow):
    sc = load_scenario(share_path("config", "scenarios", "car_amcl_widest.yaml"))
    wider = type(sc.uncertainty)((0.35, 0.3, 0.15), sc.uncertainty.disturbance_bounds,
                                 (), sc.uncertainty.cut)
    r = make_estimator("importance").estimate(_with(sc, wider), car_flow)
    assert not r.valid and not r.safe
    assert "initial_std e_x 0.35 exceeds the car's max_initial_std 0.3" in r.reason
    # an estimator that interpolates over the whole support cannot follow single samples
    b = make_estimator("barycentric", samples=200).estimate(sc, make_flow(
        "paper-network", sc.config))
    assert not b.valid and "importance and monte_carlo follow the rest" in b.reason


def test_the_hovercraft_without_max_initial_std_is_refused_as_before():
    from density_planner_ros.core.world.scenario import build_scenario
    cfg = load_robot("hovercraft")
    sc = build_scenario(cfg, [0, 0, 0, 0], [[1.0, 0.0, 0.0]], 50,
                        [{"center": [1.0, 0.3, 0.0], "radius": 0.1}],
                        initial_std=[0.15, 0.15, 0.1, 0.05])
    r = make_estimator("importance").estimate(sc, make_flow("network", cfg))
    assert not r.valid and "sets no max_initial_std" in r.reason


def test_the_risk_command_reports_the_samples_followed_on_the_closed_loop():
    res = subprocess.run([sys.executable, "-m", "density_planner_ros.cli", "risk",
                          "--scenario", str(share_path("config", "scenarios",
                                                       "car_amcl_wide.yaml")), "--json"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["valid"] and out["closed_loop_samples"] > 0
    assert math.isfinite(out["total_risk_upper"])


def _with(sc, uncertainty):
    import dataclasses
    return dataclasses.replace(sc, uncertainty=uncertainty)
