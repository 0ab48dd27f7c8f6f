"""core.executive.grid_navigator without ROS: the office demo's repair loop on the shipped map."""
from __future__ import annotations

import numpy as np
import pytest

from density_planner_ros.core.model.config import ConfigError
from density_planner_ros.core.executive.grid_navigator import GridNavigator, NavigatorSettings
from density_planner_ros.core.world.occupancy import load_map_yaml
from density_planner_ros.resources import share_path


@pytest.fixture(scope="module")
def office():
    return load_map_yaml(share_path("config", "maps", "office.yaml"))


def test_unsafe_paths_are_replanned_with_more_clearance_cost(office):
    nav = GridNavigator(office, (9.0, 12.5))
    step = nav.begin(1, (5.4, 7.2))
    assert step.action == "check" and np.allclose(step.poses[0, :2], (5.4, 7.2))
    shortest = step.poses
    step = nav.judge(False, 2.2)                       # the monitor: unsafe
    assert step.action == "check" and nav.attempts[-1].weight == 2.0
    assert not np.array_equal(step.poses, shortest)   # another path, not the same one
    step = nav.judge(True, 3e-5)
    assert step.action == "execute" and nav.repaired
    assert [a.safe for a in nav.attempts] == [False, True]


def test_an_invalid_check_ends_the_round_and_exhausted_weights_give_up(office):
    nav = GridNavigator(office, (9.0, 12.5), NavigatorSettings(clearance_weights=(0.0, 5.0)))
    nav.begin(1, (5.4, 7.2))
    step = nav.judge(False, 1.0, "no localisation estimate yet", valid=False)
    assert step.action == "give_up" and "could not check" in step.reason
    nav.begin(1, (5.4, 7.2))
    nav.judge(False, 2.0)
    step = nav.judge(False, 1e-3)
    assert step.action == "give_up" and "weight 0" in step.reason and "weight 5" in step.reason


def test_settings_are_validated():
    with pytest.raises(ConfigError):
        NavigatorSettings(clearance_weights=(0.0, -1.0))
    with pytest.raises(ConfigError):
        NavigatorSettings(clearance=-0.1)
