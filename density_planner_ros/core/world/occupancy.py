"""Occupancy grids (nav_msgs/OccupancyGrid, map_server maps) and an exact disc test (ROS-free).

Geometry, as in nav_msgs/OccupancyGrid and map_server: cell (row i, column j) is the
closed square ``[j, j+1] x [i, i+1] * resolution`` of the grid frame, whose origin is the
lower-left corner of cell (0, 0) at ``origin = (x, y, yaw)`` in ``frame_id``; columns run
along the grid's x axis, rows along its y axis (row 0 is the lowest y). The message's
``data`` is row-major from cell (0, 0).

:meth:`OccupancyMap.collides` is the exact predicate "the closed disc of radius r around
the position meets a closed occupied cell" (a position on an edge shared by a free and an
occupied cell touches the occupied one), answered in O(1) for most positions by tables
computed once per map (the exact distance from each point of the half-cell lattice to the
occupied cells, or the cell-centre distance transform for a grid too large for it, and a
summed-area table); only positions in a band about a third of a cell wide (two cells with
the cell-centre table) around the disc's reach compare against the nearest occupied cell
of each row of their window. Distances within :data:`TOUCH_TOLERANCE` of r count as
touching, so rounding (the origin's rotation, float32 positions) never turns a touching
disc into a free one.

Outside the grid: with ``outside_occupied`` (the default, a safety checker's choice, the
same as for unknown cells) the plane outside the grid's rectangle is one more obstacle,
touched by a disc that reaches the rectangle's border; otherwise it is free.
"""
from __future__ import annotations

import math
import numbers
import re
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, NamedTuple, Sequence

import numpy as np
import yaml

from density_planner_ros.core.model.config import (ConfigError, read_bounded, read_yaml_file,
                                             short_repr, validated_probability)
from density_planner_ros.resources import share_path

#: Largest side of a grid [cells] (query tables of at most about 230 MB).
MAX_CELLS_PER_SIDE = 4096
#: Coarsest resolution accepted [m/cell].
MAX_RESOLUTION = 100.0
#: A disc whose distance to an occupied cell exceeds its radius by at most this touches it [m].
TOUCH_TOLERANCE = 1e-9
#: What unknown cells (OccupancyGrid value -1) count as.
UNKNOWN_CHOICES = ("occupied", "free")
#: map_server's ways of turning pixels into cell values
MAP_MODES = ("trinary", "scale", "raw")
#: Largest map image read [bytes]: a 4096 x 4096 plain (P2) PGM of 3-digit values.
MAX_IMAGE_BYTES = 4 * MAX_CELLS_PER_SIDE**2 + 4096

_SQRT2 = math.sqrt(2.0)
#: float32 rounding of the stored distance transform (values < 6000 cells) [cells]
_TABLE_SLACK = 1e-3
#: Most points of the half-cell lattice table of exact distances (:attr:`OccupancyMap._lattice_distance`,
#: float32: 128 MB, a 2828 x 2828 grid); a larger grid is bounded by its cell-centre table
MAX_LATTICE_POINTS = 1 << 25
#: window cells compared at once in the exact test (bounds the temporary arrays)
_WINDOW_CHUNK = 1 << 21
_PGM_HEADER = re.compile(rb"(P[25])(?:\s|#[^\r\n]*[\r\n])+(\d+)(?:\s|#[^\r\n]*[\r\n])+(\d+)"
                         rb"(?:\s|#[^\r\n]*[\r\n])+(\d+)\s")


def _finite_number(v: Any) -> bool:
    """A finite real number (numpy scalars too), not a boolean nor text."""
    if not isinstance(v, numbers.Real) or isinstance(v, (bool, np.bool_)):
        return False
    try:
        return math.isfinite(float(v))
    except OverflowError:             # an integer beyond the float range
        return False


def _positive_resolution(value: Any, what: str = "grid resolution") -> float:
    if not _finite_number(value) or not (0 < float(value) <= MAX_RESOLUTION):
        raise ConfigError(f"{what} must be a finite number in (0, {MAX_RESOLUTION:g}] m/cell, "
                          f"got {short_repr(value)}")
    return float(value)


def _origin(value: Any, what: str = "grid origin") -> tuple[float, float, float]:
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if (not isinstance(value, Sequence) or isinstance(value, (str, bytes)) or len(value) != 3
            or not all(_finite_number(v) for v in value)):
        raise ConfigError(f"{what} must be 3 finite numbers [x, y, yaw], got "
                          f"{short_repr(value)}")
    return tuple(float(v) for v in value)


@dataclass(frozen=True, eq=False)
class OccupancyMap:
    """A validated boolean grid and where it lies; its query tables are built on first use.

    ``eq=False``: two maps compare by identity (the array has no single truth value)."""

    occupied: np.ndarray                    #: (H, W) bool, row i = y cell i (read-only copy)
    resolution: float                       #: m/cell
    origin: tuple[float, float, float]      #: x, y, yaw of cell (0, 0)'s lower-left corner
    frame_id: str = "map"
    outside_occupied: bool = True           #: positions beyond the grid count as occupied

    def __post_init__(self) -> None:
        occ = self.occupied
        if not isinstance(occ, np.ndarray) or occ.dtype != bool or occ.ndim != 2:
            got = (f"{occ.ndim}-D {occ.dtype}" if isinstance(occ, np.ndarray)
                   else type(occ).__name__)
            raise ConfigError(f"occupied must be a 2-D boolean array, got {got}")
        h, w = occ.shape
        if not (1 <= h <= MAX_CELLS_PER_SIDE and 1 <= w <= MAX_CELLS_PER_SIDE):
            raise ConfigError(f"grid of {w} x {h} cells (width x height): each side must be "
                              f"1..{MAX_CELLS_PER_SIDE}")
        if not isinstance(self.frame_id, str):
            raise ConfigError(f"grid frame_id must be text, got {short_repr(self.frame_id)}")
        occ = occ.copy()
        occ.setflags(write=False)           # the cached tables describe this very array
        object.__setattr__(self, "occupied", occ)
        object.__setattr__(self, "resolution", _positive_resolution(self.resolution))
        object.__setattr__(self, "origin", _origin(self.origin))
        object.__setattr__(self, "outside_occupied", bool(self.outside_occupied))

    @property
    def height(self) -> int:
        return self.occupied.shape[0]

    @property
    def width(self) -> int:
        return self.occupied.shape[1]

    def summary(self) -> dict[str, Any]:
        """What a result records about the grid it was checked against."""
        return {"frame_id": self.frame_id, "width": self.width, "height": self.height,
                "resolution": self.resolution, "origin": list(self.origin),
                "occupied_cells": int(np.count_nonzero(self.occupied)),
                "outside_occupied": self.outside_occupied}

    # ------------------------------------------------------------------ frames
    def to_cells(self, positions: Any) -> np.ndarray:
        """(..., 2) positions in ``frame_id`` -> continuous (column, row) cell coordinates:
        cell (i, j) spans [j, j+1] x [i, i+1]."""
        p = _positions(positions)
        c, s = math.cos(self.origin[2]), math.sin(self.origin[2])
        dx, dy = p[..., 0] - self.origin[0], p[..., 1] - self.origin[1]
        return np.stack([c * dx + s * dy, c * dy - s * dx], axis=-1) / self.resolution

    def to_world(self, cells: Any) -> np.ndarray:
        """Inverse of :meth:`to_cells` (cell (i, j)'s centre is (j + 0.5, i + 0.5))."""
        g = np.asarray(cells, dtype=np.float64) * self.resolution
        c, s = math.cos(self.origin[2]), math.sin(self.origin[2])
        return np.stack([self.origin[0] + c * g[..., 0] - s * g[..., 1],
                         self.origin[1] + s * g[..., 0] + c * g[..., 1]], axis=-1)

    # ------------------------------------------------------------------ tables
    @cached_property
    def _centre_distance(self) -> np.ndarray:
        """(H, W) float32: distance [cells] from each cell centre to the nearest occupied
        cell centre (0 in occupied cells, inf when none is)."""
        if not self.occupied.any():
            return np.full(self.occupied.shape, np.inf, dtype=np.float32)
        # scipy.ndimage (about 0.3 s to import): only a check against a grid needs it, not
        # every command that reads a scenario or a world
        from scipy.ndimage import distance_transform_edt
        return distance_transform_edt(~self.occupied).astype(np.float32)

    @cached_property
    def _lattice_distance(self) -> np.ndarray | None:
        """(2H+1, 2W+1) float32: the exact distance [cells] from each point (b/2, a/2) of the
        half-cell lattice (cell corners, edge midpoints and centres; row b, column a) to the
        union of the closed occupied cells, inf when none is; None for a grid of more than
        :data:`MAX_LATTICE_POINTS` points (:meth:`collides` then bounds by the cell-centre
        table alone).

        Exact because the nearest point of a closed cell [j, j+1] x [i, i+1] to a lattice
        point is the point clamped to it, whose coordinates are the point's own or integers:
        a lattice point. So the distance to the occupied set is the Euclidean distance
        transform of the lattice points that lie in an occupied cell. A position within
        delta of its nearest lattice point is within delta of that distance (1-Lipschitz),
        delta <= sqrt(2)/4 cells: only positions whose disc's reach is within a third of a
        cell of that distance need :meth:`_window_hits` (about a third of the band the
        cell-centre bounds leave)."""
        h, w = self.occupied.shape
        if (2 * h + 1) * (2 * w + 1) > MAX_LATTICE_POINTS:
            return None
        if not self.occupied.any():
            return np.full((2 * h + 1, 2 * w + 1), np.inf, dtype=np.float32)
        inside = np.zeros((2 * h + 1, 2 * w + 1), dtype=bool)
        for di in range(3):                 # cell (i, j) holds points 2i..2i+2 x 2j..2j+2
            for dj in range(3):
                inside[di:di + 2 * h:2, dj:dj + 2 * w:2] |= self.occupied
        # scipy.ndimage: imported with the grid's first check, as for _centre_distance
        from scipy.ndimage import distance_transform_edt
        return distance_transform_edt(~inside, sampling=0.5).astype(np.float32)

    @cached_property
    def _summed_area(self) -> np.ndarray:
        """(H+1, W+1) int32: occupied cells in rows < a and columns < b at [a, b]."""
        sat = np.zeros((self.height + 1, self.width + 1), dtype=np.int32)
        np.cumsum(np.cumsum(self.occupied, axis=0, dtype=np.int32), axis=1, out=sat[1:, 1:])
        return sat

    def _window_count(self, i: np.ndarray, j: np.ndarray, k: np.ndarray) -> np.ndarray:
        """Occupied cells within ``k`` cells (Chebyshev) of cells (i, j), clipped to the grid."""
        sat = self._summed_area
        i0, i1 = np.clip(i - k, 0, self.height), np.clip(i + k + 1, 0, self.height)
        j0, j1 = np.clip(j - k, 0, self.width), np.clip(j + k + 1, 0, self.width)
        return sat[i1, j1] - sat[i0, j1] - sat[i1, j0] + sat[i0, j0]

    def locate(self, positions: Any) -> "Located":
        """Where the (..., 2) positions lie on the grid and bounds of their distances to the
        occupied set, for several queries of the same positions (:meth:`collides`,
        :meth:`clearance` with ``located``): computed once."""
        u, v, bad, i, j, gap = self._locate(positions)
        return Located(np.shape(positions)[:-1], u, v, bad, i, j, gap,
                       *self._distance_bounds(u, v, i, j, gap))

    def _locate(self, positions: Any) -> tuple[np.ndarray, ...]:
        """Flat cell coordinates u (column), v (row) of the positions, the non-finite mask
        (u = v = 0 there), the clamped cell (i, j) and the distance ``gap`` [cells] from each
        position to the grid's rectangle (0 inside), all (N,)."""
        with np.errstate(invalid="ignore", over="ignore"):   # inf, nan: collide
            cells = self.to_cells(positions).reshape(-1, 2)
        bad = ~np.isfinite(cells).all(axis=1)
        cells[bad] = 0.0
        u, v = cells[:, 0], cells[:, 1]
        uc, vc = np.clip(u, 0.0, self.width), np.clip(v, 0.0, self.height)
        j = np.minimum(uc.astype(np.int64), self.width - 1)
        i = np.minimum(vc.astype(np.int64), self.height - 1)
        return u, v, bad, i, j, np.hypot(u - uc, v - vc)

    def _distance_bounds(self, u: np.ndarray, v: np.ndarray, i: np.ndarray, j: np.ndarray,
                         gap: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) [cells] bounds of each position's distance to the occupied cells,
        the upper one also to the outside where it counts as occupied: a disc of radius
        r >= upper collides, one of r < lower meets no occupied cell (:meth:`collides`)."""
        lattice = self._lattice_distance
        if lattice is not None:
            # the nearest lattice point (clamped to the lattice) is delta away: the position's
            # distance to the occupied set is the point's, exact, within delta
            a = np.clip(np.rint(2.0 * u), 0, 2 * self.width).astype(np.int64)
            b = np.clip(np.rint(2.0 * v), 0, 2 * self.height).astype(np.int64)
            d_q = lattice[b, a].astype(np.float64)
            delta = np.hypot(u - 0.5 * a, v - 0.5 * b) + _TABLE_SLACK
            lower, upper = d_q - delta, d_q + delta
        else:
            d_c = self._centre_distance[i, j].astype(np.float64)
            # within reach of the occupied cell whose centre is nearest to the position's
            # cell's centre (a position at distance D >= 0.5 from a cell's centre is within
            # D - 0.5 of the cell); 0 in an occupied cell
            upper = np.hypot(u - j - 0.5, v - i - 0.5) + d_c - 0.5 + _TABLE_SLACK
            upper[self.occupied[i, j] & (gap == 0)] = 0.0
            # the cell's centre is within sqrt(2)/2 of the position, every occupied cell
            # within sqrt(2)/2 of its centre
            lower = np.maximum(d_c - _SQRT2 - _TABLE_SLACK, gap)
        if self.outside_occupied:
            upper = np.minimum(upper, self._border(u, v))
        return lower, upper

    def _located(self, positions: Any, located: "Located | None"
                 ) -> tuple[tuple[int, ...], tuple[np.ndarray, ...]]:
        """(shape, :meth:`_locate`'s arrays) of the positions, or of ``located``."""
        if located is None:
            return np.shape(positions)[:-1], self._locate(positions)
        return located.shape, located[1:7]

    def _border(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Distance [cells] to the plane outside the grid's open rectangle (0 outside)."""
        return np.maximum(np.minimum(np.minimum(u, self.width - u),
                                     np.minimum(v, self.height - v)), 0.0)

    # ------------------------------------------------------------------ queries
    def collides(self, positions: Any, radius: Any = 0.0, *,
                 located: "Located | None" = None) -> np.ndarray:
        """Bool ``positions.shape[:-1]``: whether the closed disc of ``radius`` [m] (a number
        or an array broadcastable to ``positions.shape[:-1]``) around each (x, y) position
        meets a closed occupied cell (or the outside, see :attr:`outside_occupied`).
        Non-finite positions collide (never a false free). ``located``: the positions'
        :meth:`locate` (then ``positions`` is not read; several radii share its bounds)."""
        at = self.locate(positions) if located is None else located
        r = self._radius_cells(radius, at.shape)
        # accept: within the upper bound (or not finite); reject: beyond the lower bound
        hit = at.bad | (at.upper <= r)
        maybe = np.flatnonzero(~hit & (at.lower <= r))
        i, j, r = at.i[maybe], at.j[maybe], r[maybe]
        # reject: no occupied cell in the window of the disc's reach (k = floor(r) + 1, not
        # ceil(r): a position on its cell's lower edge reaches r + 1 cells down)
        k = np.minimum(np.floor(r).astype(np.int64) + 1, max(self.height, self.width))
        some = self._window_count(i, j, k) > 0
        # the rest (a band about a third of a cell wide at the disc's reach): row by row
        rest = maybe[some]
        hit[rest] = self._window_hits(at.u[rest], at.v[rest], r[some], i[some], j[some],
                                      k[some])
        return hit.reshape(at.shape)

    def _radius_cells(self, radius: Any, shape: tuple[int, ...]) -> np.ndarray:
        """Flat (N,) radii in cells, widened by :data:`TOUCH_TOLERANCE`."""
        try:
            r = np.broadcast_to(np.asarray(radius, dtype=np.float64), shape)
        except (TypeError, ValueError):
            raise ConfigError(f"radius must be a number or an array broadcastable to the "
                              f"positions' shape {shape}, got {short_repr(radius)}") from None
        if r.size and not (np.isfinite(r).all() and r.min() >= 0):
            raise ConfigError("radius must be finite and >= 0")
        return ((r + TOUCH_TOLERANCE) / self.resolution).reshape(-1)

    def _window_hits(self, u: np.ndarray, v: np.ndarray, r: np.ndarray, i: np.ndarray,
                     j: np.ndarray, k: np.ndarray) -> np.ndarray:
        """The exact test against the occupied cells within ``k`` cells of (i, j): the reach
        of a disc of r < k cells around a position whose clamped cell is (i, j).

        Row by row: in a row of the window the occupied cell nearest to the position along
        the row is the nearest to the left of column j or to its right (:attr:`_row_nearest`),
        and the distance to a row's cells grows with their distance along it, so a disc
        meets an occupied cell of the row exactly when it meets one of those two -- the
        same float comparison as cell by cell, for two cells a row instead of 2k + 1. A
        row's nearest occupied cell beyond the window is beyond the disc's reach (k > r)."""
        out = np.zeros(u.shape, dtype=bool)
        left, right = self._row_nearest
        for kk in np.unique(k):
            sel = np.flatnonzero(k == kk)
            rows = _window(i[sel], kk, self.height)
            step = max(1, _WINDOW_CHUNK // rows.shape[1])
            for s in range(0, sel.size, step):
                idx, w = sel[s:s + step], slice(s, s + step)
                vv, uu = v[idx, None], u[idx, None]
                dy = np.maximum(np.maximum(rows[w] - vv, vv - rows[w] - 1), 0.0)
                dy2, r2 = dy ** 2, r[idx, None] ** 2
                hit = np.zeros(idx.size, dtype=bool)
                for nearest in (left, right):
                    col = nearest[rows[w], j[idx, None]]
                    dx = np.maximum(np.maximum(col - uu, uu - col - 1), 0.0)
                    # a column outside the grid: the row has no occupied cell on that side
                    hit |= ((dy2 + dx ** 2 <= r2) & (col >= 0) & (col < self.width)).any(axis=1)
                out[idx] = hit
        return out

    @cached_property
    def _row_nearest(self) -> tuple[np.ndarray, np.ndarray]:
        """(left, right), (H, W) int16 each (W <= MAX_CELLS_PER_SIDE): the column of the
        nearest occupied cell at or left of each cell in its row (-1: none), and at or right
        of it (W: none)."""
        cols = np.arange(self.width, dtype=np.int16)
        none_left, none_right = np.int16(-1), np.int16(self.width)
        left = np.maximum.accumulate(np.where(self.occupied, cols, none_left), axis=1)
        right = np.minimum.accumulate(np.where(self.occupied, cols, none_right)[:, ::-1],
                                      axis=1)[:, ::-1]
        return left, np.ascontiguousarray(right)

    def distance_lower_bound(self, positions: Any) -> np.ndarray:
        """Float ``positions.shape[:-1]`` [m]: at most the Euclidean distance from each
        position to the occupied set (the outside included when it counts as occupied), in
        O(1) from the cell-centre distance transform less sqrt(2) cells; 0 for non-finite
        positions. Where it exceeds r, ``collides(p, r)`` is False."""
        shape = np.shape(positions)[:-1]
        u, v, bad, i, j, gap = self._locate(positions)
        d_c = self._centre_distance[i, j].astype(np.float64)
        lb = np.maximum(d_c - (_SQRT2 + _TABLE_SLACK), gap)
        if self.outside_occupied:
            lb = np.minimum(lb, self._border(u, v))
        out = np.maximum(lb * self.resolution - TOUCH_TOLERANCE, 0.0)
        out[bad] = 0.0
        return out.reshape(shape)

    def clearance(self, positions: Any, *, located: "Located | None" = None) -> np.ndarray:
        """Float ``positions.shape[:-1]`` [m]: the approximate distance (within about one cell)
        from each position to the occupied set, 0 in occupied cells, outside the grid when it
        counts as occupied and for non-finite positions; to rank near misses. ``located``:
        as for :meth:`collides`."""
        shape, (u, v, bad, i, j, gap) = self._located(positions, located)
        d = np.maximum(np.maximum(self._centre_distance[i, j] - 0.5, 0.0), gap)
        if self.outside_occupied:
            d = np.minimum(d, self._border(u, v))
        out = d * self.resolution
        out[bad] = 0.0
        return out.reshape(shape)


class Located(NamedTuple):
    """Positions located on a grid (:meth:`OccupancyMap.locate`): their shape, the flat
    (N,) arrays of :meth:`OccupancyMap._locate` and the bounds of their distances."""

    shape: tuple[int, ...]
    u: np.ndarray
    v: np.ndarray
    bad: np.ndarray
    i: np.ndarray
    j: np.ndarray
    gap: np.ndarray
    #: bounds [cells] of the distance to the occupied set (:meth:`OccupancyMap._distance_bounds`)
    lower: np.ndarray
    upper: np.ndarray


def _window(c: np.ndarray, k: int, size: int) -> np.ndarray:
    """(M, n) indices of windows of n = min(2k + 1, size) cells along one axis, inside the
    grid, each holding the cells within k of its c (shifted inward at the grid's edges)."""
    n = min(2 * int(k) + 1, size)
    return np.clip(c - k, 0, size - n)[:, None] + np.arange(n)


def _positions(positions: Any) -> np.ndarray:
    try:
        p = np.array(positions, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(f"positions must be numbers, got {short_repr(positions)}") from None
    if p.ndim == 0 or p.shape[-1] != 2:
        raise ConfigError(f"positions must have shape (..., 2), got {p.shape}")
    return p


# ---------------------------------------------------------------------- values and messages
def occupancy_from_values(values: Any, resolution: Any, origin: Any, frame_id: str = "map", *,
                          occupied_threshold: Any = 99, unknown: Any = "occupied",
                          outside_occupied: bool | None = None) -> OccupancyMap:
    """An :class:`OccupancyMap` from (H, W) OccupancyGrid values (-1 unknown, 0..100).

    A cell is occupied when its value is >= ``occupied_threshold``, or -1 and ``unknown`` is
    "occupied" ("free": unknown cells are free). Positions outside the grid count as
    unknown cells do unless ``outside_occupied`` says otherwise.

    Values of the publishers: nav2_costmap_2d publishes its costmap as an OccupancyGrid with
    100 = LETHAL_OBSTACLE (cost 254), 99 = INSCRIBED_INFLATED_OBSTACLE (253: a circular
    robot's centre there means collision), 1..98 the scaled inflation cost, 0 free and -1
    NO_INFORMATION (255). map_server publishes 100 / 0 / -1 (trinary maps). So the default
    threshold 99 with footprint radius 0 is right for a Nav2 costmap (already inflated by
    the robot's radius), while a map_server map is not inflated: check it with the robot's
    footprint radius."""
    grid = np.asarray(values)
    if grid.ndim != 2 or grid.dtype.kind not in "iu":
        raise ConfigError(f"grid values must be a 2-D integer array, got {grid.ndim}-D "
                          f"{grid.dtype}")
    if grid.size and (grid.min() < -1 or grid.max() > 100):
        row, col = np.argwhere((grid < -1) | (grid > 100))[0]
        raise ConfigError(f"grid value {grid[row, col]} at row {row}, column {col} is outside "
                          f"-1..100")
    if not isinstance(occupied_threshold, (int, np.integer)) or isinstance(
            occupied_threshold, (bool, np.bool_)) or not 1 <= occupied_threshold <= 100:
        raise ConfigError(f"occupied_threshold must be an integer in 1..100, got "
                          f"{short_repr(occupied_threshold)}")
    if unknown not in UNKNOWN_CHOICES:
        raise ConfigError(f"unknown must be one of {list(UNKNOWN_CHOICES)}, got "
                          f"{short_repr(unknown)}")
    occupied = grid >= occupied_threshold
    if unknown == "occupied":
        occupied |= grid == -1
    outside = unknown == "occupied" if outside_occupied is None else outside_occupied
    return OccupancyMap(occupied, resolution, origin, frame_id, outside)


def occupancy_from_message_fields(width: Any, height: Any, resolution: Any, origin: Any,
                                  data: Sequence[int] | np.ndarray, frame_id: str = "map",
                                  **thresholds: Any) -> OccupancyMap:
    """An :class:`OccupancyMap` from a nav_msgs/OccupancyGrid's fields: ``info.width``,
    ``info.height``, ``info.resolution``, the origin (x, y, yaw of ``info.origin``), the
    row-major ``data`` and ``header.frame_id``; ``thresholds`` are
    :func:`occupancy_from_values`' keywords."""
    for name, n in (("width", width), ("height", height)):
        if not isinstance(n, (int, np.integer)) or isinstance(n, (bool, np.bool_)) or n < 1:
            raise ConfigError(f"grid {name} must be an integer >= 1, got {short_repr(n)}")
    cells = np.asarray(data)
    if cells.ndim != 1 or cells.size != width * height:
        raise ConfigError(f"grid data has {cells.size} cells, width x height = {width} x "
                          f"{height} = {width * height}")
    resolution = _positive_resolution(resolution)
    return occupancy_from_values(cells.reshape(height, width), resolution, origin, frame_id,
                                 **thresholds)


# ---------------------------------------------------------------------- map_server files
def map_path(name_or_path: str | Path) -> Path:
    """A map_server YAML file: an existing path, or the name of a shipped map (``office``:
    config/maps/office.yaml)."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    if path.suffix == "" and path.parent == Path(".") and path.name:
        try:
            return share_path("config", "maps", f"{path.name}.yaml")
        except FileNotFoundError:
            pass
    raise ConfigError(f"map file {name_or_path} does not exist (a map_server YAML file or a "
                      f"shipped map name: config/maps/)")


def load_map_yaml(path: str | Path, *, frame_id: str = "map", **thresholds: Any) -> OccupancyMap:
    """A map_server map (YAML + PGM image) as an :class:`OccupancyMap`.

    Keys (nav2_map_server): ``image`` (relative to the YAML's directory), ``resolution``,
    ``origin`` [x, y, yaw], ``occupied_thresh``, ``free_thresh``, ``negate`` (0/1), optional
    ``mode`` (trinary, the default; scale; raw); other keys are ignored, as map_server does.
    For a pixel of brightness s in [0, 1], p = 1 - s (negate: s); trinary: p >
    occupied_thresh -> 100, p < free_thresh -> 0, else -1; scale: the same but in between
    the thresholds rint(100 (p - free) / (occupied - free)); raw: round(255 s) if <= 100,
    else -1. The image's top row is the highest y. Then ``thresholds``
    (:func:`occupancy_from_values`' keywords) make the cells boolean. Only PGM images (P5,
    P2, maxval <= 255) are read."""
    path = Path(path)
    doc = read_yaml_file(path, "map")
    if not isinstance(doc, dict):
        raise ConfigError(f"map file {path} must be a YAML mapping, got {type(doc).__name__}")
    try:
        params = _map_parameters(doc)
    except ConfigError as exc:
        raise ConfigError(f"map file {path}: {exc}") from None
    image = Path(params["image"])
    pixels, maxval = read_pgm(image if image.is_absolute() else path.parent / image)
    values = _map_values(pixels / maxval, params)[::-1]
    return occupancy_from_values(values, params["resolution"], params["origin"], frame_id,
                                 **thresholds)


def _map_parameters(doc: dict) -> dict[str, Any]:
    for key in ("image", "resolution", "origin", "occupied_thresh", "free_thresh", "negate"):
        if key not in doc:
            raise ConfigError(f"missing {key!r}")
    if not isinstance(doc["image"], str) or not doc["image"]:
        raise ConfigError(f"image must be a file name, got {short_repr(doc['image'])}")
    occ = validated_probability("occupied_thresh", doc["occupied_thresh"])
    free = validated_probability("free_thresh", doc["free_thresh"])
    if not free < occ:
        raise ConfigError(f"free_thresh ({free:g}) must be below occupied_thresh ({occ:g})")
    if doc["negate"] not in (0, 1) or isinstance(doc["negate"], float):
        raise ConfigError(f"negate must be 0 or 1, got {short_repr(doc['negate'])}")
    mode = doc.get("mode", "trinary")
    if not isinstance(mode, str) or mode.lower() not in MAP_MODES:
        raise ConfigError(f"mode must be one of {list(MAP_MODES)}, got {short_repr(mode)}")
    return {"image": doc["image"], "occupied": occ, "free": free, "negate": bool(doc["negate"]),
            "mode": mode.lower(),
            "resolution": _positive_resolution(doc["resolution"], "resolution"),
            "origin": _origin(doc["origin"], "origin")}


def _map_values(shade: np.ndarray, params: dict[str, Any]) -> np.ndarray:
    """OccupancyGrid values of pixels of brightness ``shade`` in [0, 1] (map_server's rules)."""
    if params["mode"] == "raw":
        raw = np.floor(shade * 255 + 0.5)
        return np.where(raw <= 100, raw, -1).astype(np.int16)
    p = shade if params["negate"] else 1.0 - shade
    occ, free = params["occupied"], params["free"]
    between = -1 if params["mode"] == "trinary" else np.rint((p - free) / (occ - free) * 100)
    return np.where(p > occ, 100, np.where(p < free, 0, between)).astype(np.int16)


def read_pgm(path: str | Path) -> tuple[np.ndarray, int]:
    """A PGM image (binary P5 or plain P2, maxval 1..255; the first image of the file):
    (H, W) uint8 pixels, top row first, and maxval. One-line :class:`ConfigError` otherwise."""
    path = Path(path)
    raw = read_bounded(path, MAX_IMAGE_BYTES, "map image")
    m = _PGM_HEADER.match(raw)
    if m is None:
        # the path and the reason only: the file may be anything (never quote its bytes)
        what = " (it is a PNG image)" if raw.startswith(b"\x89PNG") else ""
        raise ConfigError(f"map image {path} has no PGM (P5 or P2) header{what}; only PGM "
                          f"images are read (convert others to PGM)")
    width, height, maxval = (int(g) for g in m.groups()[1:])
    if not (1 <= width <= MAX_CELLS_PER_SIDE and 1 <= height <= MAX_CELLS_PER_SIDE):
        raise ConfigError(f"map image {path} is {width} x {height} pixels: each side must be "
                          f"1..{MAX_CELLS_PER_SIDE}")
    if not 1 <= maxval <= 255:
        raise ConfigError(f"map image {path} has maxval {maxval}: only 8-bit PGM (maxval 1..255) "
                          f"is read")
    n, body = width * height, raw[m.end():]
    if m.group(1) == b"P5":
        if len(body) < n:
            raise ConfigError(f"map image {path} has {len(body)} bytes of pixels, {width} x "
                              f"{height} needs {n}")
        pixels = np.frombuffer(body, dtype=np.uint8, count=n)
    else:
        tokens = body.split(maxsplit=n)[:n]
        if len(tokens) < n or not all(t.isdigit() and len(t) <= 6 for t in tokens):
            raise ConfigError(f"map image {path} (plain PGM) needs {n} decimal pixel values "
                              f"of at most {maxval}")
        pixels = np.array([int(t) for t in tokens], dtype=np.int64)
    if pixels.max() > maxval:
        raise ConfigError(f"map image {path} has a pixel of {pixels.max()} above its maxval "
                          f"{maxval}")
    return pixels.astype(np.uint8).reshape(height, width), maxval


def write_map_yaml(omap: OccupancyMap, yaml_path: str | Path, image_name: str) -> None:
    """Write ``omap`` as a map_server map: a P5 PGM ``image_name`` beside ``yaml_path``
    (occupied 0, free 254, top row the highest y) and the YAML (trinary, thresholds 0.65 /
    0.25, as nav2_map_server's saver writes). :func:`load_map_yaml` reads it back."""
    yaml_path = Path(yaml_path)
    pixels = np.where(omap.occupied[::-1], 0, 254).astype(np.uint8)
    header = (f"P5\n# density_planner_ros occupancy map: occupied 0, free 254\n"
              f"{omap.width} {omap.height}\n255\n").encode()
    doc = {"image": image_name, "mode": "trinary", "resolution": omap.resolution,
           "origin": list(omap.origin), "negate": 0, "occupied_thresh": 0.65,
           "free_thresh": 0.25}
    image_path = yaml_path.parent / image_name
    try:
        image_path.write_bytes(header + pixels.tobytes())
        yaml_path.write_text(yaml.safe_dump(doc, sort_keys=False, default_flow_style=None))
    except OSError as exc:
        raise ConfigError(f"cannot write map {yaml_path}: {exc.strerror or exc}") from None
