"""Risk scenarios: a reference plan, its uncertainty and the obstacles (YAML contract).

```yaml
system: car                        # car | hovercraft
start: [0.0, 0.0, 0.0]             # reference start state
controls: [[1.0, 0.0], [1.0, 0.3]] # reference controls per segment
steps_per_segment: 50
initial_std: [0.1, 0.1, 0.05]      # optional (default from config)
disturbance_bounds: [0.05, 0.05]   # optional (default from config)
obstacles:
  - {center: [1.0, -0.4], radius: 0.1}
threshold: 1.0e-4                  # optional
```
Optional informational keys: ``description``, ``ground_truth`` (recorded reference
values), ``goal``/``goal_tolerance`` (used by the planning tools).

**Grids and paths** (car; docs/nav2_monitor.md):

```yaml
map: maps/office.yaml              # map_server YAML, relative to this file; beside or
                                   # instead of obstacles
footprint_radius: 0.15             # m, the robot's radius against the grid (default 0)
occupied_threshold: 99             # cell value >= this is occupied (Nav2: 99 inscribed)
unknown: occupied                  # unknown cells (-1): occupied | free
path: [[0, 0, 0], [1, 0, 0], ...]  # poses [x, y, theta] instead of start/controls
stamps: [0.0, 1.5, ...]            # optional, s: the path's timing (else the speed profile)
speed_profile: {nominal_speed: 0.5}  # optional, core.world.path_reference.SpeedProfile
```
With ``path`` the reference is :func:`~density_planner_ros.core.world.path_reference.
reference_from_path` of the poses: ``start`` is the first pose, ``controls`` and
``steps_per_segment`` (the network horizon unless given) are what it derives.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from density_planner_ros.core.model.config import (ConfigError, SystemConfig, as_list, check_document,
                                             load_system_config, read_yaml_file, short_repr,
                                             validated_probability, validated_vector)
from density_planner_ros.core.model.defaults import DEFAULT_THRESHOLD
from density_planner_ros.core.world.geometry import Obstacle, check_obstacles
from density_planner_ros.core.world.occupancy import OccupancyMap, load_map_yaml
from density_planner_ros.core.world.path_reference import (PathReference, SpeedProfile,
                                                     reference_from_path)
from density_planner_ros.core.model.settings import settings_fields, settings_from_values
from density_planner_ros.core.model.uncertainty import InitialUncertainty

#: Documented size limits (docs/fail_safe.md, "Limits of the inputs"): larger inputs are refused with a
#: one-line reason before anything that size is allocated.
#: Segments of one plan.
MAX_SEGMENTS = 1000
#: Obstacles of one scenario or request (1 segment x 1000 obstacles: about 2.5 s, 0.7 GB
#: with the default 1000 samples; 10^4 obstacles would take 25 s and 4 GB).
MAX_OBSTACLES = 1000
#: Segments x obstacles of one risk check (the estimators' work grows with the product:
#: 10 segments x 1000 obstacles or 200 x 50 take 10-20 s with 1000 samples).
MAX_SEGMENT_OBSTACLES = 10_000
#: State rows of one reference trajectory message: MAX_SEGMENTS x the 50-step horizon + 1.
MAX_STATES = MAX_SEGMENTS * 50 + 1
#: Largest |value| of a start coordinate or angle, an obstacle centre or radius [m, rad]
#: and a reference control: the estimators compute positions in float32, whose resolution
#: at 10^4 m is 1 mm (farther out collisions would be missed, at 10^38 they overflow).
MAX_ABS_COORDINATE = 1e4

#: Largest footprint radius against a grid [m]
MAX_FOOTPRINT_RADIUS = 5.0

_KNOWN_KEYS = {"system", "start", "controls", "steps_per_segment", "initial_std",
               "disturbance_bounds", "obstacles", "threshold", "description", "ground_truth",
               "goal", "goal_tolerance", "map", "footprint_radius", "occupied_threshold",
               "unknown", "path", "stamps", "speed_profile"}


@dataclass(frozen=True)
class RiskScenario:
    """A validated risk-check problem: everything an estimator needs."""

    config: SystemConfig
    start: np.ndarray
    controls: np.ndarray
    steps_per_segment: int
    obstacles: tuple[Obstacle, ...]
    uncertainty: InitialUncertainty
    threshold: float = DEFAULT_THRESHOLD
    extra: Mapping[str, Any] = field(default_factory=dict)
    #: an occupancy grid: one more obstacle, touched when the disc of ``footprint_radius``
    #: around the position touches an occupied cell (the circles' radii are their own)
    occupancy: OccupancyMap | None = None
    footprint_radius: float = 0.0
    #: the path the reference was derived from, when it came from one
    path: PathReference | None = None

    @property
    def system(self) -> str:
        return self.config.system

    @property
    def segments(self) -> int:
        return self.controls.shape[0]

    @property
    def total_steps(self) -> int:
        return self.segments * self.steps_per_segment


def build_scenario(config: SystemConfig, start: Any, controls: Any, steps_per_segment: Any,
                   obstacles: Any, *, initial_std: Any = None, disturbance_bounds: Any = None,
                   initial_mean: Any = None, threshold: Any = DEFAULT_THRESHOLD,
                   horizon: int | None = None, extra: Mapping[str, Any] | None = None,
                   occupancy: OccupancyMap | None = None, footprint_radius: Any = 0.0,
                   path: PathReference | None = None) -> RiskScenario:
    """Validate raw values into a :class:`RiskScenario` (one-line :class:`ConfigError` otherwise).

    ``horizon`` is the flow model's longest segment (the network's training horizon).
    Refused before anything that size is built: more than :data:`MAX_SEGMENTS` segments,
    :data:`MAX_OBSTACLES` obstacles or :data:`MAX_SEGMENT_OBSTACLES` segment-obstacle pairs,
    and start values, controls, obstacle centres or radii beyond :data:`MAX_ABS_COORDINATE`.
    """
    n, m = config.state_dim, config.control_dim
    start_v = np.array(validated_vector("start", as_list(start, "start"), n))
    _check_magnitude("start", start_v)
    ctrl = as_list(controls, "controls")
    if len(ctrl) == 0:
        raise ConfigError("controls must hold at least one segment")
    if len(ctrl) > MAX_SEGMENTS:
        raise ConfigError(f"{len(ctrl)} segments exceed the limit of {MAX_SEGMENTS}")
    ctrl_v = np.array([validated_vector(f"controls[{i}]", as_list(c, f"controls[{i}]"), m)
                       for i, c in enumerate(ctrl)])
    _check_magnitude("controls", ctrl_v)
    if isinstance(steps_per_segment, bool) or not isinstance(steps_per_segment, (int, np.integer)):
        raise ConfigError(f"steps_per_segment must be an integer, got "
                          f"{short_repr(steps_per_segment)}")
    L = int(steps_per_segment)
    limit = horizon if horizon is not None else config.horizon
    if not 1 <= L <= limit:
        raise ConfigError(f"steps_per_segment must be in 1..{limit} (the network horizon), got {L}")
    obs_raw = as_list(obstacles if obstacles is not None else [], "obstacles")
    if len(obs_raw) > MAX_OBSTACLES:
        raise ConfigError(f"{len(obs_raw)} obstacles exceed the limit of {MAX_OBSTACLES}")
    if len(ctrl) * len(obs_raw) > MAX_SEGMENT_OBSTACLES:
        raise ConfigError(f"{len(ctrl)} segments x {len(obs_raw)} obstacles exceed the limit of "
                          f"{MAX_SEGMENT_OBSTACLES} segment-obstacle pairs")
    obs = check_obstacles([o if isinstance(o, Obstacle) else Obstacle.from_dict(o)
                           for o in obs_raw], config.position_dim)
    for i, o in enumerate(obs):
        _check_magnitude(f"obstacle {i}", np.append(o.center, o.radius))
    std = config.initial_std_of(initial_std)
    bounds = tuple(config.disturbance_bounds) if disturbance_bounds is None else validated_vector(
        "disturbance_bounds", as_list(disturbance_bounds, "disturbance_bounds"),
        config.disturbance_dim, nonnegative=True)
    mean = () if initial_mean is None else validated_vector(
        "initial_mean", as_list(initial_mean, "initial_mean"), config.error_dim)
    radius = checked_grid(config, occupancy, footprint_radius)
    return RiskScenario(config, start_v, ctrl_v, L, obs,
                        InitialUncertainty(std, bounds, mean, config.truncation_sigma,
                                           config.disturbance_model),
                        validated_probability("threshold", threshold), dict(extra or {}),
                        occupancy, radius, path)


def checked_grid(config: SystemConfig, occupancy: Any, footprint_radius: Any) -> float:
    """The checks of a grid and its footprint radius (scenarios and worlds): an
    OccupancyMap or None, for the car only, a radius in [0, MAX_FOOTPRINT_RADIUS] m."""
    if occupancy is not None and not config.planar:
        raise ConfigError(f"occupancy grids are 2-D: the {config.system} is not checked "
                          f"against one")
    if occupancy is not None and not isinstance(occupancy, OccupancyMap):
        raise ConfigError("occupancy must be an OccupancyMap")
    if isinstance(footprint_radius, bool) or not isinstance(footprint_radius, (int, float)) \
            or not 0 <= footprint_radius <= MAX_FOOTPRINT_RADIUS:
        raise ConfigError(f"footprint_radius must be a number of metres in [0, "
                          f"{MAX_FOOTPRINT_RADIUS:g}], got {short_repr(footprint_radius)}")
    return float(footprint_radius)


def _check_magnitude(name: str, values: np.ndarray) -> None:
    big = float(np.max(np.abs(values), initial=0.0))
    if not big <= MAX_ABS_COORDINATE:
        raise ConfigError(f"{name} has a value of magnitude {big:.3g}, beyond the limit of "
                          f"{MAX_ABS_COORDINATE:g}")


def scenario_from_dict(data: Any, horizon: int | None = None,
                       base_dir: str | Path | None = None,
                       robot: SystemConfig | None = None) -> RiskScenario:
    """A scenario from its YAML mapping; ``map`` is resolved relative to ``base_dir`` (the
    scenario file's directory). ``robot`` checks it for another robot than the one it
    names (of the same kinematics: the plan and the obstacles are the same)."""
    has_path = isinstance(data, Mapping) and "path" in data
    system = check_document(data, "scenario", _KNOWN_KEYS,
                            () if has_path else ("start", "controls", "steps_per_segment"))
    config = load_system_config(system) if robot is None else robot
    if robot is not None and robot.system != system and (
            load_system_config(system).kinematics != robot.kinematics):
        raise ConfigError(f"the scenario is for {system!r}, whose kinematics differ from "
                          f"the {robot.system}'s ({robot.kinematics})")
    extra = {k: data[k] for k in ("description", "ground_truth", "goal", "goal_tolerance")
             if k in data}
    # the optional goal is numbers like the rest (a boolean is not one)
    if "goal" in extra:
        goal = as_list(extra["goal"], "goal")
        if len(goal) not in (config.position_dim, config.state_dim):
            raise ConfigError(f"goal must have {config.position_dim} (position) or "
                              f"{config.state_dim} (state) numbers, got {len(goal)}")
        extra["goal"] = list(validated_vector("goal", goal, len(goal)))
    if "goal_tolerance" in extra:
        tol = extra["goal_tolerance"]
        if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not (
                0 < tol <= MAX_ABS_COORDINATE):
            raise ConfigError(f"goal_tolerance must be a number in (0, "
                              f"{MAX_ABS_COORDINATE:g}], got {short_repr(tol)}")
        extra["goal_tolerance"] = float(tol)
    occupancy = document_map(data, base_dir)
    path_ref = _scenario_path(data, config, horizon) if has_path else None
    if path_ref is not None:
        start, controls, L = path_ref.start, path_ref.controls, path_ref.steps_per_segment
    else:
        for key in ("stamps", "speed_profile"):
            if key in data:
                raise ConfigError(f"{key} needs a path")
        start, controls, L = data["start"], data["controls"], data["steps_per_segment"]
    return build_scenario(config, start, controls, L,
                          data.get("obstacles", []), initial_std=data.get("initial_std"),
                          disturbance_bounds=data.get("disturbance_bounds"),
                          threshold=data.get("threshold", DEFAULT_THRESHOLD), horizon=horizon,
                          extra=extra, occupancy=occupancy,
                          footprint_radius=data.get("footprint_radius",
                                                    config.footprint_radius), path=path_ref)


def document_map(data: Mapping[str, Any], base_dir: str | Path | None) -> OccupancyMap | None:
    """The ``map`` of a scenario or world document (map_server YAML, relative to
    ``base_dir``) with its ``occupied_threshold`` and ``unknown``, or None without one."""
    if "map" not in data:
        for key in ("occupied_threshold", "unknown"):
            if key in data:
                raise ConfigError(f"{key} needs a map")
        return None
    name = data["map"]
    if not isinstance(name, str) or not name:
        raise ConfigError(f"map must be the path of a map_server YAML file, got "
                          f"{short_repr(name)}")
    file = Path(name)
    if not file.is_absolute() and base_dir is not None:
        file = Path(base_dir) / file
    kw = {k: data[k] for k in ("occupied_threshold", "unknown") if k in data}
    return load_map_yaml(file, **kw)


def _scenario_path(data: Mapping[str, Any], config: SystemConfig,
                   horizon: int | None) -> PathReference:
    """The reference of a scenario's ``path`` (with its ``stamps``, ``speed_profile``)."""
    for key in ("start", "controls"):
        if key in data:
            raise ConfigError(f"a scenario gives either path or start and controls, not both "
                              f"({key} beside path)")
    poses = as_list(data["path"], "path")
    stamps = data.get("stamps")
    if stamps is not None:
        stamps = as_list(stamps, "stamps")
    prof = data.get("speed_profile", {})
    if not isinstance(prof, Mapping):
        raise ConfigError(f"speed_profile must be a mapping, got {short_repr(prof)}")
    known = {f.name for f in settings_fields(SpeedProfile())}
    if set(prof) - known:
        raise ConfigError(f"speed_profile has unknown keys {sorted(map(str, set(prof) - known))}"
                          f" (known: {sorted(known)})")
    profile = settings_from_values(SpeedProfile(), dict(prof))
    L = data.get("steps_per_segment", config.horizon)
    if isinstance(L, bool) or not isinstance(L, int) or not 1 <= L <= (horizon or config.horizon):
        raise ConfigError(f"steps_per_segment must be an integer in 1..{horizon or config.horizon}"
                          f", got {short_repr(L)}")
    return reference_from_path(config, poses, stamps, profile, steps_per_segment=L,
                               max_segments=MAX_SEGMENTS)


def load_scenario(path: str | Path, horizon: int | None = None,
                  robot: SystemConfig | None = None) -> RiskScenario:
    """Read and validate a scenario YAML file (a ``map`` relative to its directory), for
    the robot it names or ``robot``."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"scenario file {path} does not exist")
    return scenario_from_dict(read_yaml_file(path, "scenario"), horizon, path.parent, robot)
