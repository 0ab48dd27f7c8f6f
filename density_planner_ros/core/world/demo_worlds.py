"""Demo worlds: where the robot starts, where it must go and what it must avoid (ROS-free).

A world file is what the simulator owns and publishes as ``/scenario``; the nodes
plan and check against it. YAML contract (``config/worlds/*.yaml``)::

    description: free text                      # optional
    system: car                                 # car | hovercraft
    start: [0.0, 0.0, 0.0]                      # full start state (x, y[, z], theta)
    goal: [6.0, 0.0]                            # goal position (x, y[, z]) or full state
    goal_tolerance: 0.3                         # m, the goal region's radius
    segments: 8                                 # planning horizon of the first plan
    steps_per_segment: 50                       # optional, default 50 (<= network horizon)
    obstacles:                                  # circles (car) / spheres (hovercraft)
      - {center: [2.5, 0.1], radius: 0.4}
    initial_std: [0.1, 0.1, 0.05]               # optional, default from config/<system>.yaml
    disturbance_bounds: [0.05, 0.05]            # optional, default from config/<system>.yaml
    threshold: 1.0e-4                           # optional, per-plan risk threshold
    map: ../maps/office.yaml                    # optional (car): an occupancy grid, map_server
                                                # YAML relative to the world file
    footprint_radius: 0.15                      # m, the robot's radius against the grid

A world with a ``map`` is checked and simulated against the grid as well (the path monitor
demo, ``density-planner demo --map office``). Validation raises :class:`ConfigError` with
a one-line reason.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from density_planner_ros.core.model.config import (SYSTEMS, ConfigError, SystemConfig, as_list,
                                             check_document, load_system_config,
                                             read_yaml_file, short_repr,
                                             validated_probability, validated_vector)
from density_planner_ros.core.world.geometry import Obstacle, check_obstacles
from density_planner_ros.core.world.occupancy import OccupancyMap
from density_planner_ros.core.model.defaults import DEFAULT_THRESHOLD
from density_planner_ros.core.world.scenario import (MAX_OBSTACLES, MAX_SEGMENTS, checked_grid,
                                                     document_map)
from density_planner_ros.core.model.uncertainty import InitialUncertainty
from density_planner_ros.resources import share_path

_KNOWN_KEYS = {"description", "system", "start", "goal", "goal_tolerance", "segments",
               "steps_per_segment", "obstacles", "initial_std", "disturbance_bounds",
               "threshold", "map", "footprint_radius"}


@dataclass(frozen=True)
class World:
    """A validated planning world for one robot model."""

    config: SystemConfig
    start: np.ndarray
    goal: np.ndarray              #: goal position (position_dim entries)
    goal_tolerance: float
    obstacles: tuple[Obstacle, ...]
    segments: int = 8
    steps_per_segment: int = 50
    initial_std: tuple[float, ...] = ()
    disturbance_bounds: tuple[float, ...] = ()
    threshold: float = DEFAULT_THRESHOLD
    description: str = ""
    extra: Mapping[str, Any] = field(default_factory=dict)
    #: an occupancy grid the robot must not touch with its footprint disc (or None)
    occupancy: OccupancyMap | None = None
    footprint_radius: float = 0.0

    @property
    def system(self) -> str:
        return self.config.system

    @property
    def uncertainty(self) -> InitialUncertainty:
        return InitialUncertainty(self.initial_std, self.disturbance_bounds,
                                  cut=self.config.truncation_sigma,
                                  disturbance_model=self.config.disturbance_model)

    def to_dict(self) -> dict[str, Any]:
        return {"description": self.description, "system": self.system,
                "start": self.start.tolist(), "goal": self.goal.tolist(),
                "goal_tolerance": self.goal_tolerance, "segments": self.segments,
                "steps_per_segment": self.steps_per_segment,
                "obstacles": [o.to_dict() for o in self.obstacles],
                "initial_std": list(self.initial_std),
                "disturbance_bounds": list(self.disturbance_bounds),
                "threshold": self.threshold}


def build_world(config: SystemConfig, start: Any, goal: Any, goal_tolerance: Any,
                obstacles: Any = (), *, segments: Any = 8, steps_per_segment: Any = 50,
                initial_std: Any = None, disturbance_bounds: Any = None,
                threshold: Any = DEFAULT_THRESHOLD, description: str = "") -> World:
    """Validate raw values into a :class:`World` (one-line :class:`ConfigError` otherwise)."""
    n, p = config.state_dim, config.position_dim
    start_v = np.array(validated_vector("start", as_list(start, "start"), n))
    goal_l = as_list(goal, "goal")
    if len(goal_l) not in (p, n):
        raise ConfigError(f"goal must have {p} (position) or {n} (state) numbers, got {len(goal_l)}")
    goal_v = np.array(validated_vector("goal", goal_l, len(goal_l)))[:p]
    tol = _positive_real("goal_tolerance", goal_tolerance)
    seg = _int_in("segments", segments, 1, MAX_SEGMENTS)
    L = _int_in("steps_per_segment", steps_per_segment, 1, config.horizon)
    obs_raw = as_list(obstacles if obstacles is not None else [], "obstacles")
    if len(obs_raw) > MAX_OBSTACLES:
        raise ConfigError(f"{len(obs_raw)} obstacles exceed the limit of {MAX_OBSTACLES}")
    obs = check_obstacles([o if isinstance(o, Obstacle) else Obstacle.from_dict(o)
                           for o in obs_raw], p)
    std = config.initial_std_of(initial_std)
    bounds = tuple(config.disturbance_bounds) if disturbance_bounds is None else validated_vector(
        "disturbance_bounds", as_list(disturbance_bounds, "disturbance_bounds"),
        config.disturbance_dim, nonnegative=True)
    return World(config, start_v, goal_v, tol, obs, seg, L, std, bounds,
                 validated_probability("threshold", threshold), str(description or ""))


def world_from_dict(data: Any, config: SystemConfig | None = None,
                    base_dir: str | Path | None = None) -> World:
    """A world from its YAML mapping (``map`` relative to ``base_dir``)."""
    system = check_document(data, "world", _KNOWN_KEYS, ("start", "goal", "goal_tolerance"))
    if config is None:
        config = load_system_config(system)
    elif config.system != system and load_system_config(system).kinematics != config.kinematics:
        raise ConfigError(f"world describes system {system!r}, not {config.system!r} (a "
                          f"world of another robot is run only with the same kinematics)")
    world = _world_fields(config, data)
    occupancy = document_map(data, base_dir)
    if occupancy is None:
        if "footprint_radius" in data:
            raise ConfigError("footprint_radius needs a map")
        return world
    radius = checked_grid(config, occupancy, data.get("footprint_radius", 0.0))
    return dataclasses.replace(world, occupancy=occupancy, footprint_radius=radius)


def _world_fields(config: SystemConfig, data: Mapping[str, Any]) -> World:
    return build_world(config, data["start"], data["goal"], data["goal_tolerance"],
                       data.get("obstacles", []), segments=data.get("segments", 8),
                       steps_per_segment=data.get("steps_per_segment", 50),
                       initial_std=data.get("initial_std"),
                       disturbance_bounds=data.get("disturbance_bounds"),
                       threshold=data.get("threshold", DEFAULT_THRESHOLD),
                       description=data.get("description", ""))


def world_path(name_or_path: str | Path) -> Path:
    """A world file: an existing path, or the name of a shipped world (``car_default``)."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    if path.suffix == "" and path.parent == Path("."):
        try:
            return share_path("config", "worlds", f"{path.name}.yaml")
        except FileNotFoundError:
            pass
    raise ConfigError(f"world file {name_or_path} does not exist")


def default_world_path(robot: str) -> Path:
    """The shipped world of a robot (name or robot file): ``<name>_default``, else that of
    the shipped robot with the same kinematics (a pure-pursuit unicycle runs the car's)."""
    if robot in SYSTEMS:
        return world_path(f"{robot}_default")
    config = load_system_config(robot)
    for name in SYSTEMS:
        if load_system_config(name).kinematics == config.kinematics:
            return world_path(f"{name}_default")
    raise ConfigError(f"no shipped world for {config.kinematics} kinematics (give a world)")


def load_world(name_or_path: str | Path, config: SystemConfig | None = None) -> World:
    """Read and validate a world file (path or shipped name)."""
    path = world_path(name_or_path)
    return world_from_dict(read_yaml_file(path, "world"), config, path.parent)


def _positive_real(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigError(f"{name} must be a number, got {short_repr(value)}")
    try:
        v = float(value)
    except OverflowError:          # an integer beyond the float range
        v = math.inf
    if not (math.isfinite(v) and v > 0):
        raise ConfigError(f"{name} must be a finite number > 0, got {short_repr(value)}")
    return v


def _int_in(name: str, value: Any, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ConfigError(f"{name} must be an integer, got {short_repr(value)}")
    if not lo <= int(value) <= hi:
        raise ConfigError(f"{name} must be in {lo}..{hi}, got {value}")
    return int(value)
