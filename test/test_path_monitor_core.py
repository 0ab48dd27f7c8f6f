"""Path checks on occupancy maps without ROS: occupancy grids in the estimators and the ground truth, path
scenarios (the `risk --scenario` contract), and core.executive.path_monitor's checks and refusals.

The grid: 6 m x 4 m at 0.05 m, a wall across x = 1.0 .. 1.1 with a 0.8 m doorway in
y = -0.4 .. 0.4; the car (footprint 0.15 m) drives through it from rest (speed profile).
"""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

from density_planner_ros.core.density.flow import make_flow
from density_planner_ros.core.model.config import ConfigError
from density_planner_ros.core.risk.ground_truth import ground_truth
from density_planner_ros.core.world.occupancy import occupancy_from_values, write_map_yaml
from density_planner_ros.core.executive.path_monitor import (GridInput, PathInput, PathMonitor,
                                                   PathMonitorSettings)
from density_planner_ros.core.world.path_reference import reference_from_path
from density_planner_ros.core.risk import make_estimator
from density_planner_ros.core.world.scenario import build_scenario, load_scenario

RES, ORIGIN = 0.05, (-1.0, -2.0, 0.0)


def door_values() -> np.ndarray:
    v = np.zeros((80, 120), dtype=np.int16)
    col = int(round((1.0 - ORIGIN[0]) / RES))
    v[:, col:col + 2] = 100
    v[int(round((-0.4 - ORIGIN[1]) / RES)):int(round((0.4 - ORIGIN[1]) / RES)), col:col + 2] = 0
    return v


def door_path(y: float) -> np.ndarray:
    return np.array([[0.0, y, 0.0], [1.0, y, 0.0], [2.5, y, 0.0]])


@pytest.fixture(scope="module")
def flow(car_config):
    return make_flow("network", car_config)


@pytest.fixture(scope="module")
def grid():
    return occupancy_from_values(door_values(), RES, ORIGIN)


def door_scenario(config, grid, y: float):
    ref = reference_from_path(config, door_path(y), None, steps_per_segment=config.horizon)
    return build_scenario(config, ref.start, ref.controls, ref.steps_per_segment, [],
                          occupancy=grid, footprint_radius=0.15, path=ref)


def test_grid_risk_matches_true_system_monte_carlo(car_config, flow, grid):
    """0.15 m off the doorway's centre (0.1 m from the jamb with the footprint): the
    importance and Monte Carlo estimates on the learned flow against 10^5 true-system
    rollouts checked against the same grid; the bounds cover the truth."""
    sc = door_scenario(car_config, grid, 0.15)
    truth = ground_truth(sc, 100_000, seed=7)
    assert 0.05 < truth.total_risk < 0.5 and truth.collisions > 300
    est = [make_estimator("importance", seed=s).estimate(sc, flow) for s in range(3)]
    assert all(r.valid for r in est)
    ratio = np.mean([r.total_risk for r in est]) / truth.total_risk
    assert 0.8 <= ratio <= 1.6, ratio
    assert all(r.total_risk_upper >= truth.total_risk for r in est)
    cp = np.mean([r.collision_probability for r in est]) / truth.collision_probability
    assert 0.7 <= cp <= 1.6, cp
    mc = make_estimator("monte_carlo", samples=20_000, seed=1).estimate(sc, flow)
    assert mc.total_risk == pytest.approx(truth.total_risk, rel=0.35)
    # through the centre: not one of the rollouts touches, and the estimate is safe
    centre = door_scenario(car_config, grid, 0.0)
    assert ground_truth(centre, 20_000, seed=7).collisions == 0
    assert make_estimator("importance").estimate(centre, flow).safe


def test_stepwise_estimators_refuse_a_grid(car_config, flow, grid):
    sc = door_scenario(car_config, grid, 0.0)
    r = make_estimator("nearest", samples=200).estimate(sc, flow)
    assert not r.valid and not r.safe and "importance or monte_carlo" in r.reason


def test_scenario_file_with_map_and_path(tmp_path, car_config):
    """The `risk --scenario` contract: map (relative to the scenario), path, stamps; the
    JSON holds the reference controls and steps actually used."""
    maps = tmp_path / "maps"
    maps.mkdir()
    write_map_yaml(occupancy_from_values(door_values(), RES, ORIGIN), maps / "door.yaml",
                   "door.pgm")
    doc = {"system": "car", "map": "maps/door.yaml", "footprint_radius": 0.15,
           "path": door_path(0.1).tolist(), "stamps": [0.0, 2.0, 5.0]}
    (tmp_path / "timed.yaml").write_text(yaml.safe_dump(doc))
    sc = load_scenario(tmp_path / "timed.yaml")
    assert sc.path.timed and sc.occupancy is not None and sc.footprint_radius == 0.15
    assert sc.segments == 5                                  # 5 s of stamps, 1 s segments
    np.testing.assert_allclose(sc.controls[:2, 0], 0.5, atol=0.02)   # 1 m in 2 s
    out = subprocess.run([sys.executable, "-m", "density_planner_ros.cli", "risk",
                          "--scenario", str(tmp_path / "timed.yaml"), "--json"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    assert d["valid"] and not d["safe"] and d["steps_per_segment"] == 50
    np.testing.assert_allclose(d["reference_controls"], sc.controls)
    assert d["path_reference"]["timed"] and d["map"]["footprint_radius"] == 0.15
    for bad, words in (({"stamps": [0.0, 1.0]}, "stamps"),
                       ({"controls": [[1.0, 0.0]]}, "either path"),
                       ({"occupied_threshold": 50, "map": None}, "needs a map"),
                       ({"speed_profile": {"top_speed": 1.0}}, "unknown keys"),
                       ({"map": "maps/none.yaml"}, "none.yaml")):
        d2 = {k: v for k, v in {**doc, **bad}.items() if v is not None}
        (tmp_path / "bad.yaml").write_text(yaml.safe_dump(d2))
        with pytest.raises(Exception, match=words):
            load_scenario(tmp_path / "bad.yaml")


@pytest.fixture
def monitor(car_config, flow):
    m = PathMonitor(car_config, PathMonitorSettings(footprint_radius=0.15),
                    make_estimator("importance"), flow, 1e-4)
    v = door_values()
    assert m.set_grid(GridInput("map", v.shape[1], v.shape[0], RES, ORIGIN, v.ravel())) == ""
    return m


FRAMES = {"odom": ("map", np.array([1.0, 0.0, 0.0, 0.0]))}


def test_monitor_checks_paths_in_any_connected_frame(monitor):
    safe = monitor.check(PathInput(1, "map", door_path(0.0)), FRAMES)
    assert safe.result.valid and safe.result.safe
    off = monitor.check(PathInput(2, "map", door_path(0.15)), FRAMES)
    assert off.result.valid and not off.result.safe
    shifted = door_path(0.15) - [1.0, 0.0, 0.0]
    same = monitor.check(PathInput(3, "odom", shifted), FRAMES)
    assert same.result.total_risk == off.result.total_risk
    # equal stamps (Nav2 stamps every pose alike) time by the speed profile; rising ones
    # by themselves
    untimed = monitor.check(PathInput(4, "map", door_path(0.0), np.full(3, 17.5)), FRAMES)
    assert not untimed.reference.timed and untimed.reference.controls.shape == \
        safe.reference.controls.shape
    timed = monitor.check(PathInput(5, "map", door_path(0.0), np.array([3.0, 5.0, 8.0])),
                          FRAMES)
    assert timed.reference.timed and timed.reference.controls.shape[0] == 5
    # from an estimate 0.05 m off the start, heading 0.2 rad off the path
    est = monitor.check(PathInput(6, "map", door_path(0.0)), FRAMES,
                        estimate=np.array([0.0, 0.05, 0.2]))
    assert est.result.valid and est.reference.start[2] == pytest.approx(0.2)
    assert est.scenario.uncertainty.mean[1] != 0


@pytest.mark.parametrize("case,poses,stamps,frame,words", [
    ("empty", np.zeros((0, 3)), None, "map", "empty"),
    ("one pose", np.zeros((1, 3)), None, "map", "2 poses"),
    ("NaN pose", np.array([[0, 0, 0], [np.nan, 0, 0], [2, 0, 0]]), None, "map", "finite"),
    ("NaN stamps", door_path(0.0), np.array([0.0, np.nan, 2.0]), "map", "finite"),
    ("non-monotone stamps", door_path(0.0), np.array([0.0, 2.0, 1.0]), "map", "increas"),
    ("no transform", door_path(0.0), None, "base_laser", "no transform"),
    ("too fast by its stamps", door_path(0.0), np.array([0.0, 0.2, 0.4]), "map", "limit"),
])
def test_monitor_refuses_bad_paths_with_one_line(monitor, case, poses, stamps, frame, words):
    r = monitor.check(PathInput(9, frame, poses, stamps), FRAMES).result
    assert not r.valid and not r.safe, case
    assert words in r.reason and "\n" not in r.reason, (case, r.reason)


@pytest.mark.parametrize("grid,words", [
    (GridInput("map", 120, 80, 0.0, ORIGIN, door_values().ravel()), "resolution"),
    (GridInput("map", 121, 80, RES, ORIGIN, door_values().ravel()), "cells"),
    (GridInput("map", 120, 80, RES, ORIGIN, np.full(9600, 120)), "value"),
])
def test_an_unusable_grid_invalidates_every_check(monitor, grid, words):
    assert words in monitor.set_grid(grid)
    r = monitor.check(PathInput(1, "map", door_path(0.0)), FRAMES).result
    assert not r.valid and not r.safe and "unusable" in r.reason and words in r.reason


def test_no_grid_yet_is_invalid(car_config, flow):
    m = PathMonitor(car_config, PathMonitorSettings(), make_estimator("importance"), flow, 1e-4)
    r = m.check(PathInput(1, "map", door_path(0.0)), {}).result
    assert not r.valid and not r.safe and "no occupancy grid" in r.reason


def test_a_map_file_checks_as_the_same_grid_on_a_message(tmp_path, car_config, flow, monitor):
    """load_map (the node's ``map`` parameter) and set_grid (a grid message) give the same
    check; a missing file is a one-line ConfigError naming it."""
    write_map_yaml(occupancy_from_values(door_values(), RES, ORIGIN), tmp_path / "door.yaml",
                   "door.pgm")
    from_file = PathMonitor(car_config, PathMonitorSettings(footprint_radius=0.15),
                            make_estimator("importance"), flow, 1e-4)
    grid = from_file.load_map(str(tmp_path / "door.yaml"))
    assert np.array_equal(grid.occupied, monitor.grid.occupied) and from_file.grid is grid
    for y in (0.0, 0.25):
        a = from_file.check(PathInput(1, "map", door_path(y)), {}).result
        b = monitor.check(PathInput(1, "map", door_path(y)), {}).result
        assert a.valid and (a.total_risk, a.safe) == (b.total_risk, b.safe), a.reason
    with pytest.raises(ConfigError, match="nowhere.yaml does not exist"):
        from_file.load_map(str(tmp_path / "nowhere.yaml"))
    office = from_file.load_map("office")                  # a shipped map by name
    assert (office.width, office.height) == (400, 400)
