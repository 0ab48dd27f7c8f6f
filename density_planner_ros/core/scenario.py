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
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from density_planner_ros.core.config import (ConfigError, SystemConfig, check_document,
                                             load_system_config, read_yaml_file, short_repr,
                                             validated_probability, validated_vector)
from density_planner_ros.core.geometry import Obstacle, check_obstacles
from density_planner_ros.core.uncertainty import InitialUncertainty

DEFAULT_THRESHOLD = 1e-4
#: Documented size limits (README, "Limits of the inputs"): larger inputs are refused with a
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

_KNOWN_KEYS = {"system", "start", "controls", "steps_per_segment", "initial_std",
               "disturbance_bounds", "obstacles", "threshold", "description", "ground_truth",
               "goal", "goal_tolerance"}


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
                   horizon: int | None = None, extra: Mapping[str, Any] | None = None
                   ) -> RiskScenario:
    """Validate raw values into a :class:`RiskScenario` (one-line :class:`ConfigError` otherwise).

    ``horizon`` is the flow model's longest segment (the network's training horizon).
    Refused before anything that size is built: more than :data:`MAX_SEGMENTS` segments,
    :data:`MAX_OBSTACLES` obstacles or :data:`MAX_SEGMENT_OBSTACLES` segment-obstacle pairs,
    and start values, controls, obstacle centres or radii beyond :data:`MAX_ABS_COORDINATE`.
    """
    n, m = config.state_dim, config.control_dim
    start_v = np.array(validated_vector("start", _as_list(start, "start"), n))
    _check_magnitude("start", start_v)
    ctrl = _as_list(controls, "controls")
    if len(ctrl) == 0:
        raise ConfigError("controls must hold at least one segment")
    if len(ctrl) > MAX_SEGMENTS:
        raise ConfigError(f"{len(ctrl)} segments exceed the limit of {MAX_SEGMENTS}")
    ctrl_v = np.array([validated_vector(f"controls[{i}]", _as_list(c, f"controls[{i}]"), m)
                       for i, c in enumerate(ctrl)])
    _check_magnitude("controls", ctrl_v)
    if isinstance(steps_per_segment, bool) or not isinstance(steps_per_segment, (int, np.integer)):
        raise ConfigError(f"steps_per_segment must be an integer, got "
                          f"{short_repr(steps_per_segment)}")
    L = int(steps_per_segment)
    limit = horizon if horizon is not None else config.horizon
    if not 1 <= L <= limit:
        raise ConfigError(f"steps_per_segment must be in 1..{limit} (the network horizon), got {L}")
    obs_raw = _as_list(obstacles if obstacles is not None else [], "obstacles")
    if len(obs_raw) > MAX_OBSTACLES:
        raise ConfigError(f"{len(obs_raw)} obstacles exceed the limit of {MAX_OBSTACLES}")
    if len(ctrl) * len(obs_raw) > MAX_SEGMENT_OBSTACLES:
        raise ConfigError(f"{len(ctrl)} segments x {len(obs_raw)} obstacles exceed the limit of "
                          f"{MAX_SEGMENT_OBSTACLES} segment-obstacle pairs")
    obs = check_obstacles([o if isinstance(o, Obstacle) else Obstacle.from_dict(o)
                           for o in obs_raw], config.position_dim)
    for i, o in enumerate(obs):
        _check_magnitude(f"obstacle {i}", np.append(o.center, o.radius))
    std = tuple(config.initial_std) if initial_std is None else validated_vector(
        "initial_std", _as_list(initial_std, "initial_std"), config.error_dim, positive=True)
    bounds = tuple(config.disturbance_bounds) if disturbance_bounds is None else validated_vector(
        "disturbance_bounds", _as_list(disturbance_bounds, "disturbance_bounds"),
        config.disturbance_dim, nonnegative=True)
    mean = () if initial_mean is None else validated_vector(
        "initial_mean", _as_list(initial_mean, "initial_mean"), config.error_dim)
    return RiskScenario(config, start_v, ctrl_v, L, obs,
                        InitialUncertainty(std, bounds, mean, config.truncation_sigma),
                        validated_probability("threshold", threshold), dict(extra or {}))


def _check_magnitude(name: str, values: np.ndarray) -> None:
    big = float(np.max(np.abs(values), initial=0.0))
    if not big <= MAX_ABS_COORDINATE:
        raise ConfigError(f"{name} has a value of magnitude {big:.3g}, beyond the limit of "
                          f"{MAX_ABS_COORDINATE:g}")


def _as_list(value: Any, name: str) -> list:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if not isinstance(value, (list, tuple)):
        raise ConfigError(f"{name} must be a list, got {short_repr(value)}")
    return list(value)


def scenario_from_dict(data: Any, horizon: int | None = None) -> RiskScenario:
    system = check_document(data, "scenario", _KNOWN_KEYS,
                            ("start", "controls", "steps_per_segment"))
    config = load_system_config(system)
    extra = {k: data[k] for k in ("description", "ground_truth", "goal", "goal_tolerance")
             if k in data}
    # the optional goal is numbers like the rest (a boolean is not one)
    if "goal" in extra:
        goal = _as_list(extra["goal"], "goal")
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
    return build_scenario(config, data["start"], data["controls"], data["steps_per_segment"],
                          data.get("obstacles", []), initial_std=data.get("initial_std"),
                          disturbance_bounds=data.get("disturbance_bounds"),
                          threshold=data.get("threshold", DEFAULT_THRESHOLD), horizon=horizon,
                          extra=extra)


def load_scenario(path: str | Path, horizon: int | None = None) -> RiskScenario:
    """Read and validate a scenario YAML file."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"scenario file {path} does not exist")
    return scenario_from_dict(read_yaml_file(path, "scenario"), horizon)
