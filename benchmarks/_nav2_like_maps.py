"""Occupancy maps like nav2_bringup's example maps, made procedurally (no download): a
``depot`` at 0.05 m cells and a ``warehouse`` of 1006 x 1674 cells at 0.03 m, each with an
outer wall, inner walls with doorways or rows of shelves with aisles between them, and a
few pallets. They have the sizes and the geometry that matter to a check's cost (walls in
reach of a path along an aisle, on a large grid), not the nav2_bringup maps' exact cells.
Seeded: the same maps on every run.
"""
from __future__ import annotations

import numpy as np

from density_planner_ros.core.world.occupancy import OccupancyMap


def _box(occ: np.ndarray, res: float, x0: float, y0: float, x1: float, y1: float) -> None:
    """Occupy the cells of the rectangle [x0, x1] x [y0, y1] (metres from the origin)."""
    occ[int(y0 / res):int(np.ceil(y1 / res)), int(x0 / res):int(np.ceil(x1 / res))] = True


def _walls(occ: np.ndarray, res: float, thickness: float) -> None:
    h, w = occ.shape[0] * res, occ.shape[1] * res
    for box in ((0, 0, w, thickness), (0, h - thickness, w, h), (0, 0, thickness, h),
                (w - thickness, 0, w, h)):
        _box(occ, res, *box)


def depot() -> OccupancyMap:
    """30 x 20 m at 0.05 m: two rooms and a hall split by walls with doorways, pallets."""
    res = 0.05
    occ = np.zeros((400, 600), dtype=bool)
    _walls(occ, res, 0.2)
    _box(occ, res, 10.0, 0.0, 10.2, 8.0)             # wall between room 1 and the hall,
    _box(occ, res, 10.0, 9.2, 10.2, 20.0)            # a 1.2 m doorway at y 8-9.2
    _box(occ, res, 20.0, 0.0, 20.2, 12.0)
    _box(occ, res, 20.0, 13.2, 20.2, 20.0)
    _box(occ, res, 0.0, 14.0, 6.0, 14.2)             # a corridor wall in room 1
    rng = np.random.default_rng(7)
    for _ in range(12):                              # pallets in the hall
        x, y = rng.uniform(11.5, 18.0), rng.uniform(1.5, 18.0)
        _box(occ, res, x, y, x + 1.2, y + 0.8)
    return OccupancyMap(occ, res, (0.0, 0.0, 0.0))


def warehouse() -> OccupancyMap:
    """1006 x 1674 cells at 0.03 m (30.2 x 50.2 m): rows of shelves 1 m deep with aisles
    of 1.2 m between them, a cross aisle, pallets at the rows' ends."""
    res = 0.03
    occ = np.zeros((1674, 1006), dtype=bool)
    _walls(occ, res, 0.2)
    x = 2.0
    while x + 1.0 < 28.0:                            # shelf rows along y, a cross aisle
        _box(occ, res, x, 2.0, x + 1.0, 23.0)
        _box(occ, res, x, 26.0, x + 1.0, 48.0)
        x += 2.2
    rng = np.random.default_rng(11)
    for _ in range(8):
        px, py = rng.uniform(2.0, 27.0), rng.uniform(48.6, 49.4)
        _box(occ, res, px, py - 0.3, px + 0.8, py + 0.3)
    return OccupancyMap(occ, res, (0.0, 0.0, 0.0))
