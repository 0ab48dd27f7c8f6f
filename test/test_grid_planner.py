"""The demo grid planner (core.planning.grid_planner): its paths keep the clearance everywhere,
checked densely against the exact distance to every occupied square."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from density_planner_ros.core.model.config import ConfigError
from density_planner_ros.core.planning.grid_planner import plan_grid_path
from density_planner_ros.core.world.occupancy import OccupancyMap, load_map_yaml

OFFICE = Path(__file__).resolve().parents[1] / "config" / "maps" / "office.yaml"
#: the office's first lower doorway: x 1.0..2.0 in the corridor wall y 7.85..8.0
DOOR_X, DOOR_Y = (1.0, 2.0), (7.85, 8.0)


@pytest.fixture(scope="module")
def office() -> OccupancyMap:
    return load_map_yaml(OFFICE)


def exact_distance(omap: OccupancyMap, points: np.ndarray, cap: float = 1.0) -> np.ndarray:
    """Distance from each point to the nearest occupied square, exact up to ``cap`` (every
    square within ``cap`` of a chunk of points' bounding box is compared; farther: cap)."""
    ox, oy, yaw = omap.origin
    d = points - [ox, oy]
    g = np.stack([math.cos(yaw) * d[:, 0] + math.sin(yaw) * d[:, 1],
                  -math.sin(yaw) * d[:, 0] + math.cos(yaw) * d[:, 1]], axis=1)
    lo = np.argwhere(omap.occupied)[:, ::-1] * omap.resolution      # (x0, y0) per cell
    best = np.full(len(points), cap)
    for s in range(0, len(g), 256):
        q = g[s:s + 256]
        near = ((lo + omap.resolution >= q.min(axis=0) - cap)
                & (lo <= q.max(axis=0) + cap)).all(axis=1)
        e = np.maximum(np.maximum(lo[near] - q[:, None], q[:, None] - (lo[near] + omap.resolution)),
                       0.0)
        best[s:s + 256] = np.sqrt((e ** 2).sum(axis=-1)).min(axis=1, initial=cap)
    return best


def dense(path: np.ndarray, step: float = 0.005) -> np.ndarray:
    """Points along the path's polyline at most ``step`` apart, its vertices included."""
    out = [path[:1, :2]]
    for a, b in zip(path[:-1, :2], path[1:, :2]):
        n = max(1, math.ceil(np.linalg.norm(b - a) / step))
        out.append(a + (b - a) * (np.arange(1, n + 1) / n)[:, None])
    return np.vstack(out)


def check_path(omap, path, start, goal, clearance, spacing=0.1):
    assert path.ndim == 2 and path.shape[1] == 3 and len(path) >= 2
    np.testing.assert_array_equal(path[0, :2], start)
    np.testing.assert_array_equal(path[-1, :2], goal)
    step = np.diff(path[:, :2], axis=0)
    assert (np.linalg.norm(step, axis=1) <= spacing + 1e-9).all()
    np.testing.assert_allclose(np.cos(path[:-1, 2]), step[:, 0] / np.linalg.norm(step, axis=1),
                               atol=1e-9)
    np.testing.assert_allclose(np.sin(path[:-1, 2]), step[:, 1] / np.linalg.norm(step, axis=1),
                               atol=1e-9)
    assert path[-1, 2] == path[-2, 2]
    pts = dense(path)
    assert exact_distance(omap, pts).min() > clearance
    return pts


def test_office_path_keeps_the_clearance_and_uses_the_doorway(office):
    start, goal = np.array([3.0, 3.0]), np.array([8.0, 9.0])       # lower-left room -> corridor
    path = plan_grid_path(office, start, goal, 0.25)
    check_path(office, path, start, goal, 0.25)
    # it leaves the room through the doorway: it crosses the wall's mid-line there only
    y = path[:, 1] - sum(DOOR_Y) / 2
    cross = np.flatnonzero(np.sign(y[:-1]) != np.sign(y[1:]))
    assert cross.size == 1
    k = cross[0]
    x = path[k, 0] + (path[k + 1, 0] - path[k, 0]) * y[k] / (y[k] - y[k + 1])
    assert DOOR_X[0] + 0.25 < x < DOOR_X[1] - 0.25
    # and is not much longer than the straight distance to the doorway and on
    length = np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1).sum()
    assert length < 1.05 * (np.linalg.norm([x - 3.0, 7.925 - 3.0])
                            + np.linalg.norm([8.0 - x, 9.0 - 7.925]))


def test_clearance_weight_keeps_the_path_in_the_middle_of_the_doorway(office):
    start, goal = np.array([3.0, 3.0]), np.array([8.0, 9.0])

    def doorway_clearance(weight):
        path = plan_grid_path(office, start, goal, 0.25, clearance_weight=weight)
        pts = check_path(office, path, start, goal, 0.25)
        near = (np.abs(pts[:, 1] - 7.925) < 0.4) & (pts[:, 0] < 3.0)
        return exact_distance(office, pts[near]).min()

    plain, weighted = doorway_clearance(0.0), doorway_clearance(5.0)
    assert plain < 0.25 + 0.1                 # the shortest path grazes the jamb
    assert weighted > plain + 0.1             # the weighted one keeps to the middle
    assert weighted > 0.4                     # the middle of a 1 m door: 0.5 m


def test_long_office_path_through_two_doorways(office):
    start, goal = np.array([1.5, 3.0]), np.array([16.0, 15.0])     # lower-left -> upper-right
    for weight in (0.0, 2.0):
        path = plan_grid_path(office, start, goal, 0.3, clearance_weight=weight, spacing=0.2)
        check_path(office, path, start, goal, 0.3, spacing=0.2)
        assert (path[:, 1] > 8.0).any() and (path[:, 1] < 8.0).any()


def test_rotated_grid_around_an_obstacle():
    occ = np.zeros((40, 60), dtype=bool)
    occ[10:30, 28:32] = True                                  # a wall across the middle
    omap = OccupancyMap(occ, 0.1, (2.0, -1.0, 0.6), outside_occupied=True)
    start, goal = omap.to_world([10.0, 20.0]), omap.to_world([50.0, 20.0])
    path = plan_grid_path(omap, start, goal, 0.35)
    pts = check_path(omap, path, start, goal, 0.35)
    cells = omap.to_cells(pts)                                # around the wall's end
    assert cells[:, 1].max() > 30 + 3.5 or cells[:, 1].min() < 10 - 3.5
    # the outside counts as occupied: the path keeps the clearance from the border too
    assert np.minimum(cells, [60, 40] - cells).min() * 0.1 > 0.35


def test_start_goal_and_unreachable_goal_are_refused_with_one_line(office):
    with pytest.raises(ConfigError) as exc:
        plan_grid_path(office, (0.5, 7.9), (8.0, 9.0), 0.25)  # in the wall beside the door
    assert "start" in str(exc.value) and "inflated obstacles" in str(exc.value)
    with pytest.raises(ConfigError) as exc:
        plan_grid_path(office, (3.0, 3.0), (1.5, 7.925), 0.55)   # the door is 1 m wide
    assert "goal" in str(exc.value) and "\n" not in str(exc.value)
    with pytest.raises(ConfigError) as exc:                   # wider than the doorways
        plan_grid_path(office, (3.0, 3.0), (8.0, 9.0), 0.55)
    assert "not reachable" in str(exc.value) and "\n" not in str(exc.value)
    boxed = np.zeros((30, 30), dtype=bool)
    boxed[10:20, 10] = boxed[10:20, 19] = boxed[10, 10:20] = boxed[19, 10:20] = True
    omap = OccupancyMap(boxed, 0.1, (0.0, 0.0, 0.0))
    with pytest.raises(ConfigError) as exc:
        plan_grid_path(omap, (0.5, 0.5), (1.5, 1.5), 0.1)     # the goal is walled in
    assert "not reachable" in str(exc.value)
    with pytest.raises(ConfigError):
        plan_grid_path(omap, (0.5, 0.5), (2.5, 2.5), -0.1)
    with pytest.raises(ConfigError):
        plan_grid_path(omap, (0.5, math.nan), (2.5, 2.5), 0.1)


def test_start_equal_to_goal_and_a_straight_run():
    omap = OccupancyMap(np.zeros((20, 20), dtype=bool), 0.1, (0.0, 0.0, 0.0))
    one = plan_grid_path(omap, (1.0, 1.0), (1.0, 1.0), 0.2)
    np.testing.assert_array_equal(one, [[1.0, 1.0, 0.0]])
    run = plan_grid_path(omap, (0.5, 0.5), (1.5, 1.5), 0.2)   # one straight segment
    np.testing.assert_allclose(run[:, 2], math.pi / 4)
    np.testing.assert_allclose(run[:, 0], run[:, 1])
