"""A shortest path on an occupancy grid that keeps a clearance (for demos; ROS-free).

The free cells are those whose centre is farther than the clearance, plus half a cell
(axis moves) or half a diagonal (diagonal moves), from every occupied cell (the exact
:meth:`~density_planner_ros.core.world.occupancy.OccupancyMap.collides`): then every point of a
move between two of them keeps the clearance. Dijkstra (scipy.sparse.csgraph, in C) finds
the shortest 8-connected path from the start to the goal over them, the start and goal
joined to free cells nearby by straight segments that keep the clearance. Edge costs can
grow near walls, like Nav2's inflation cost: ``1 + clearance_weight * exp(-(d - clearance) /
clearance_scale)`` for a cell at about d m from the nearest occupied cell, which pushes the
path to the middle of doorways. The cell path is then shortened by straight segments where
they keep the clearance (and, with a weight, stay as far from walls as the cells they
replace) and resampled to poses about ``spacing`` apart.
"""
from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from density_planner_ros.core.model.config import ConfigError, short_repr
from density_planner_ros.core.world.occupancy import OccupancyMap

#: (row step, column step, length [cells]) of the moves; the graph is undirected
_MOVES = ((0, 1, 1.0), (1, 0, 1.0), (1, 1, math.sqrt(2.0)), (1, -1, math.sqrt(2.0)))
#: the start and goal join free cells within this many cells of theirs
_LINK_CELLS = 3


def plan_grid_path(omap: OccupancyMap, start_xy: Any, goal_xy: Any, clearance: float, *,
                   clearance_weight: float = 0.0, clearance_scale: float = 0.5,
                   spacing: float = 0.1) -> np.ndarray:
    """(K, 3) poses [x, y, theta] in ``omap.frame_id`` from ``start_xy`` (exactly the first
    pose) to ``goal_xy`` (exactly the last) whose polyline keeps more than ``clearance`` m
    from every occupied cell (and from the outside, when it counts as occupied); headings
    point along the path, the last pose keeps the last heading. One-line
    :class:`ConfigError` when the start or goal is within the clearance of an obstacle or
    the goal cannot be reached."""
    start, goal = _point("start", start_xy), _point("goal", goal_xy)
    clearance = _number("clearance", clearance, 0.0)
    weight = _number("clearance_weight", clearance_weight, 0.0)
    scale = _number("clearance_scale", clearance_scale, 0.0, strict=True)
    spacing = _number("spacing", spacing, 0.0, strict=True)
    for name, p in (("start", start), ("goal", goal)):
        if omap.collides(p, clearance):
            where = " or the outside of the grid" if omap.outside_occupied else ""
            raise ConfigError(f"{name} ({p[0]:.3f}, {p[1]:.3f}) is inside the inflated "
                              f"obstacles: within {clearance:g} m of an occupied cell{where}")
    res = omap.resolution
    jj, ii = np.meshgrid(np.arange(omap.width) + 0.5, np.arange(omap.height) + 0.5)
    centres = omap.to_world(np.stack([jj, ii], axis=-1))                    # (H, W, 2)
    axis_ok = ~omap.collides(centres, clearance + res / 2)
    diag_ok = ~omap.collides(centres, clearance + res * math.sqrt(0.5))
    cost = _penalty(omap, centres, clearance, weight, scale)
    ids = np.full(axis_ok.shape, -1, dtype=np.int64)
    ids[axis_ok] = np.arange(np.count_nonzero(axis_ok))
    xy = np.vstack([centres[axis_ok], start, goal])
    s_node, g_node = len(xy) - 2, len(xy) - 1
    edges = [_grid_edges(ids, cost, axis_ok, diag_ok, res),
             _links(omap, ids, centres, cost, start, s_node, clearance),
             _links(omap, ids, centres, cost, goal, g_node, clearance)]
    if _segments_clear(omap, start[None], goal[None], clearance)[0]:   # in sight
        along = _penalty(omap, _samples(start[None], goal[None], res), clearance, weight, scale)
        edges.append((np.array([s_node]), np.array([g_node]),
                      np.array([np.linalg.norm(goal - start) * along.mean()])))
    a, b, w = (np.concatenate(e) for e in zip(*edges))
    graph = csr_matrix((w, (a, b)), shape=(len(xy), len(xy)))
    dist, pred = dijkstra(graph, directed=False, indices=s_node, return_predecessors=True)
    if not np.isfinite(dist[g_node]):
        raise ConfigError(f"no path from ({start[0]:.3f}, {start[1]:.3f}) to ({goal[0]:.3f}, "
                          f"{goal[1]:.3f}) keeping {clearance:g} m from the occupied cells: "
                          f"the goal is not reachable through the free cells")
    nodes = [g_node]
    while nodes[-1] != s_node:
        nodes.append(pred[nodes[-1]])
    points = xy[nodes[::-1]]
    keep = _shortcuts(omap, points, clearance, keep_away=weight > 0)
    return _poses(points[keep], spacing)


def _point(name: str, value: Any) -> np.ndarray:
    try:
        p = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        p = np.zeros(0)
    if p.shape != (2,) or not np.isfinite(p).all():
        raise ConfigError(f"{name} must be 2 finite numbers [x, y], got {short_repr(value)}")
    return p


def _number(name: str, value: Any, low: float, *, strict: bool = False) -> float:
    ok = (isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))
          and math.isfinite(value) and (value > low if strict else value >= low))
    if not ok:
        raise ConfigError(f"{name} must be a finite number {'>' if strict else '>='} {low:g}, "
                          f"got {short_repr(value)}")
    return float(value)


def _penalty(omap: OccupancyMap, points: np.ndarray, clearance: float, weight: float,
             scale: float) -> np.ndarray:
    """The cost factor of travel at ``points``: 1, plus ``weight`` at the clearance decaying
    with the distance beyond it (Nav2's inflation cost, in shape)."""
    beyond = np.maximum(omap.clearance(points) - clearance, 0.0)
    return 1.0 + weight * np.exp(-beyond / scale)


def _grid_edges(ids: np.ndarray, cost: np.ndarray, axis_ok: np.ndarray, diag_ok: np.ndarray,
                res: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(from node, to node, weight) of the moves between free cells, each pair once."""
    h, w = ids.shape
    out = []
    for di, dj, length in _MOVES:
        ok = diag_ok if di and dj else axis_ok
        src = (slice(0, h - di), slice(max(0, -dj), w - max(0, dj)))
        dst = (slice(di, h), slice(max(0, dj), w + min(0, dj)))
        both = ok[src] & ok[dst]
        out.append((ids[src][both], ids[dst][both],
                    length * res * 0.5 * (cost[src][both] + cost[dst][both])))
    a, b, wt = (np.concatenate(e) for e in zip(*out))
    return a, b, wt


def _links(omap: OccupancyMap, ids: np.ndarray, centres: np.ndarray, cost: np.ndarray,
           p: np.ndarray, node: int, clearance: float
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Edges from ``node`` at ``p`` to the free cells near it it reaches in a straight line."""
    u, v = omap.to_cells(p)
    i = int(np.clip(math.floor(v), 0, omap.height - 1))
    j = int(np.clip(math.floor(u), 0, omap.width - 1))
    win = (slice(max(i - _LINK_CELLS, 0), i + _LINK_CELLS + 1),
           slice(max(j - _LINK_CELLS, 0), j + _LINK_CELLS + 1))
    near = ids[win] >= 0
    targets, ends, c = ids[win][near], centres[win][near], cost[win][near]
    clear = _segments_clear(omap, np.broadcast_to(p, ends.shape), ends, clearance)
    return (np.full(np.count_nonzero(clear), node), targets[clear],
            np.linalg.norm(ends[clear] - p, axis=1) * c[clear])


def _samples(a: np.ndarray, b: np.ndarray, step: float) -> np.ndarray:
    """(S, n, 2) points from a to b (S, 2), both included, at most ``step`` apart."""
    n = int(np.ceil(np.linalg.norm(b - a, axis=1).max(initial=0.0) / step)) + 1
    t = np.linspace(0.0, 1.0, max(n, 2))[None, :, None]
    return a[:, None, :] + t * (b - a)[:, None, :]


def _segments_clear(omap: OccupancyMap, a: np.ndarray, b: np.ndarray,
                    clearance: float) -> np.ndarray:
    """(S,) whether every point of each segment a -> b is farther than ``clearance`` from
    the occupied cells: its samples, at most resolution/2 apart, are farther than
    ``clearance`` + resolution/4 (every point is within resolution/4 of a sample)."""
    if len(a) == 0:
        return np.zeros(0, dtype=bool)
    step = omap.resolution / 2
    return ~omap.collides(_samples(a, b, step), clearance + step / 2).any(axis=1)


def _shortcuts(omap: OccupancyMap, points: np.ndarray, clearance: float,
               keep_away: bool) -> list[int]:
    """Indices of ``points`` kept when straight segments replace runs of them: each
    segment keeps the clearance and, with ``keep_away``, passes no cell nearer to a wall
    (by more than half a cell) than the nearest of the points it replaces."""
    near = omap.clearance(points)
    tol = omap.resolution / 2

    def ok(i: int, j: int) -> bool:
        a, b = points[i][None], points[j][None]
        if not _segments_clear(omap, a, b, clearance)[0]:
            return False
        return not keep_away or bool(
            omap.clearance(_samples(a, b, tol)).min() >= near[i:j + 1].min() - tol)

    keep, i, n = [0], 0, len(points)
    while i < n - 1:
        good, step = i + 1, 1                          # the path's own step is clear
        while good + step < n and ok(i, good + step):  # gallop, then bisect
            good, step = good + step, 2 * step
        hi = min(good + step, n)
        while hi - good > 1:
            mid = (good + hi) // 2
            good, hi = (mid, hi) if ok(i, mid) else (good, mid)
        keep.append(good)
        i = good
    return keep


def _poses(points: np.ndarray, spacing: float) -> np.ndarray:
    """(K, 3) poses along the polyline through ``points`` (its vertices included), at most
    ``spacing`` apart; each heading is its segment's, the last pose keeps the last one."""
    seg = np.diff(points, axis=0)
    length = np.linalg.norm(seg, axis=1)
    points, seg, length = (np.vstack([points[:1], points[1:][length > 0]]), seg[length > 0],
                           length[length > 0])
    if len(seg) == 0:
        return np.array([[points[0, 0], points[0, 1], 0.0]])
    pieces = np.maximum(np.ceil(length / spacing).astype(np.int64), 1)
    which = np.repeat(np.arange(len(seg)), pieces)
    frac = np.concatenate([np.arange(p) / p for p in pieces])
    xy = np.vstack([points[which] + frac[:, None] * seg[which], points[-1:]])
    heading = np.arctan2(seg[:, 1], seg[:, 0])
    return np.column_stack([xy, np.append(heading[which], heading[-1])])
