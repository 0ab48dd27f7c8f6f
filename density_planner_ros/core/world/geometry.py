"""Obstacles (circles for the car, spheres for the hovercraft) and collision tests.

A state collides with obstacle i at a step when ``||Pi(q) - c_i|| < r_i``, where Pi
takes the position (x, y) or (x, y, z).
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from density_planner_ros.core.model.config import ConfigError, short_repr


def _is_number(v: Any) -> bool:
    """A real number (numpy scalars too), not a boolean (``float(True)`` is 1.0) nor text."""
    return isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))


def _float(v: Any) -> float:
    try:
        return float(v)
    except OverflowError:             # an integer beyond the float range
        return math.inf


@dataclass(frozen=True)
class Obstacle:
    """A disc (2-D centre) or ball (3-D centre) of radius ``radius``."""

    center: tuple[float, ...]
    radius: float

    def __post_init__(self) -> None:
        if any(isinstance(v, (bool, np.bool_)) for v in self.center):
            raise ConfigError(f"obstacle centre must be numbers, not booleans, got "
                              f"{short_repr(self.center)}")
        if isinstance(self.radius, (bool, np.bool_)):
            raise ConfigError(f"obstacle radius must be a number, not a boolean, got "
                              f"{self.radius!r}")
        c = tuple(_float(v) for v in self.center)
        r = _float(self.radius)
        if len(c) not in (2, 3) or not all(math.isfinite(v) for v in c):
            raise ConfigError(f"obstacle centre must be 2 or 3 finite numbers, got "
                              f"{short_repr(self.center)}")
        if not (math.isfinite(r) and r > 0):
            raise ConfigError(f"obstacle radius must be a finite number > 0, got "
                              f"{short_repr(self.radius)}")
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "radius", r)

    @property
    def dim(self) -> int:
        return len(self.center)

    def inflated(self, margin: float) -> "Obstacle":
        return Obstacle(self.center, self.radius + margin)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "Obstacle":
        if not isinstance(data, Mapping) or "center" not in data or "radius" not in data:
            raise ConfigError(f"obstacle must be a mapping with center and radius, got "
                              f"{short_repr(data)}")
        center, radius = data["center"], data["radius"]
        if not isinstance(center, Sequence) or isinstance(center, (str, bytes)):
            raise ConfigError(f"obstacle centre must be a list of numbers, got "
                              f"{short_repr(center)}")
        # a boolean is not a number here (float(True) would be 1.0); nor is text
        if not all(_is_number(v) for v in center):
            raise ConfigError(f"obstacle centre must be a list of numbers, got "
                              f"{short_repr(center)}")
        if not _is_number(radius):
            raise ConfigError(f"obstacle radius must be a number, got {short_repr(radius)}")
        return cls(tuple(center), radius)

    def to_dict(self) -> dict[str, Any]:
        return {"center": list(self.center), "radius": self.radius}


def check_obstacles(obstacles: Iterable[Obstacle], position_dim: int) -> tuple[Obstacle, ...]:
    """All obstacles must live in the robot's position space (2-D car, 3-D hovercraft)."""
    obs = tuple(obstacles)
    for o in obs:
        if o.dim != position_dim:
            raise ConfigError(f"obstacle centre has {o.dim} coordinates; this system needs "
                              f"{position_dim}")
    return obs


def obstacle_arrays(obstacles: Sequence[Obstacle]) -> tuple[np.ndarray, np.ndarray]:
    """Centres (M, p) and radii (M,)."""
    if not obstacles:
        return np.zeros((0, 0)), np.zeros(0)
    return (np.array([o.center for o in obstacles], dtype=float),
            np.array([o.radius for o in obstacles], dtype=float))


def inside(positions: np.ndarray, obstacles: Sequence[Obstacle]) -> np.ndarray:
    """Boolean (..., M): whether each position lies strictly inside each obstacle."""
    centers, radii = obstacle_arrays(obstacles)
    if radii.size == 0:
        return np.zeros(positions.shape[:-1] + (0,), dtype=bool)
    diff = positions[..., None, :] - centers
    return np.einsum("...k,...k->...", diff, diff) < radii**2


def center_distances(positions: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """Distance (..., M) from each position (..., p) to each centre (M, p).

    One coordinate at a time: the same sums as ``np.linalg.norm(positions[..., None, :] -
    centers, axis=-1)`` (bitwise), without its (..., M, p) temporary and the reduction
    over a short axis, which cost a risk check 3 ms on a plan of 800 steps beside 100
    obstacles."""
    positions = np.asarray(positions)
    sq = 0.0
    for k in range(centers.shape[1]):
        d = positions[..., k, None] - centers[:, k]
        sq = sq + d * d
    return np.sqrt(sq) if centers.shape[1] else np.zeros(positions.shape[:-1] + (0,))


def surface_distances(positions: np.ndarray, obstacles: Sequence[Obstacle]) -> np.ndarray:
    """Signed distance (..., M) from each position to each obstacle's surface."""
    centers, radii = obstacle_arrays(obstacles)
    return center_distances(positions, centers) - radii


def clearance(positions: np.ndarray, obstacles: Sequence[Obstacle]) -> np.ndarray:
    """Signed distance (...,) from each position to the nearest obstacle surface."""
    if not len(obstacles):
        return np.full(positions.shape[:-1], np.inf)
    return surface_distances(positions, obstacles).min(axis=-1)
