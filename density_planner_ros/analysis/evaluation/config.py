"""The evaluation's configuration (``config/evaluation.yaml``): the methods, how the
environments of one system and family are drawn (:class:`EnvironmentSpec`) and what is run
(:class:`EvaluationSettings`), validated with one-line errors.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

from density_planner_ros.core.model.config import (ConfigError, SystemConfig, load_system_config,
                                                   read_yaml_file, validated_vector)
from density_planner_ros.core.planning.replan_settings import BUDGETS, PerturbationSearch
from density_planner_ros.core.model.defaults import DEFAULT_SAMPLES, DEFAULT_THRESHOLD
from density_planner_ros.core.risk import DEFAULT_ESTIMATOR, ESTIMATORS
from density_planner_ros.resources import share_path

#: The six methods of the paper's Fig. 8, in its order.
METHODS = ("original", "d=0.1", "d=0.2", "d=1.0", "reach", "ours")
#: the environment family of config/evaluation.yaml's system sections as written
DEFAULT_FAMILY = "passages"
#: ``d=<m>``: the NLP with every obstacle inflated by m
INFLATE = re.compile(r"^d=(\d+(\.\d*)?|\.\d+)$")
#: ``dr=<m>``: Algorithm 1 with the distance test of m
DISTANCE_REPLAN = re.compile(r"^dr=(\d+(\.\d*)?|\.\d+)$")


def parse_methods(names: Sequence[str]) -> tuple[str, ...]:
    """Validated method names (``original``, ``d=<metres>``, ``dr=<metres>``, ``reach``,
    ``ours``)."""
    out: list[str] = []
    for raw in names:
        for name in str(raw).split(","):
            name = name.strip()
            if not name:
                continue
            if (name not in ("original", "reach", "ours") and not INFLATE.match(name)
                    and not DISTANCE_REPLAN.match(name)):
                raise ConfigError(f"unknown method {name!r}; expected original, d=<metres>, "
                                  f"dr=<metres>, reach or ours")
            if name not in out:
                out.append(name)
    if not out:
        raise ConfigError("no methods given")
    return tuple(out)


def runs_algorithm_1(method: str) -> bool:
    """Whether ``method`` repairs the original plan with Algorithm 1 (reach, dr=, ours)."""
    return method in ("reach", "ours") or bool(DISTANCE_REPLAN.match(method))


def _range(data: Mapping[str, Any], key: str, *, lo: float = -math.inf) -> tuple[float, float]:
    if key not in data:
        raise ConfigError(f"evaluation config: missing {key!r}")
    a, b = validated_vector(key, data[key], 2)
    if not (lo <= a <= b):
        raise ConfigError(f"evaluation config: {key} must be [low, high] with {lo} <= low <= "
                          f"high, got {[a, b]}")
    return a, b


@dataclass(frozen=True)
class EnvironmentSpec:
    """How environments of one system are drawn (documented in config/evaluation.yaml)."""

    system: str
    start: tuple[float, ...]
    goal_box: tuple[tuple[float, float], ...]   #: per position coordinate
    segments: int
    steps_per_segment: int
    goal_tolerance: float
    count: tuple[int, int]
    radius: tuple[float, float]
    along: tuple[float, float]
    lateral: tuple[float, float]
    vertical: tuple[float, float]
    min_start_gap: float
    min_goal_gap: float
    #: extra obstacles beside the route near the start: count range, distance along the
    #: route (m), gap between the obstacle surface and the straight route line (m)
    near_count: tuple[int, int] = (0, 0)
    near_along: tuple[float, float] = (0.0, 0.0)
    near_gap: tuple[float, float] = (0.0, 0.0)
    #: the environment family (config/evaluation.yaml ``families``) this spec was built for
    family: str = DEFAULT_FAMILY

    @classmethod
    def from_dict(cls, system: str, config: SystemConfig, data: Mapping[str, Any],
                  family: str = DEFAULT_FAMILY) -> "EnvironmentSpec":
        if not isinstance(data, Mapping):
            raise ConfigError(f"evaluation config: {system} must be a mapping")
        start = validated_vector(f"{system}.start", data.get("start"), config.state_dim)
        goal = data.get("goal")
        axes = ("x", "y", "z")[:config.position_dim]
        if not isinstance(goal, Mapping) or set(goal) != set(axes):
            raise ConfigError(f"evaluation config: {system}.goal must give ranges for {axes}")
        goal_box = tuple(_range(goal, a) for a in axes)
        obs = data.get("obstacles")
        if not isinstance(obs, Mapping):
            raise ConfigError(f"evaluation config: {system}.obstacles must be a mapping")
        c = obs.get("count")
        if not (isinstance(c, list) and len(c) == 2 and all(isinstance(v, int) for v in c)
                and 0 <= c[0] <= c[1]):
            raise ConfigError(f"evaluation config: obstacles.count must be [min, max] "
                              f"integers, got {c!r}")
        seg, L = data.get("segments"), data.get("steps_per_segment")
        if not (isinstance(seg, int) and seg >= 1 and isinstance(L, int)
                and 1 <= L <= config.horizon):
            raise ConfigError(f"evaluation config: segments >= 1 and steps_per_segment in "
                              f"1..{config.horizon} required")
        tol = data.get("goal_tolerance", 0.3)
        vertical = _range(obs, "vertical") if config.position_dim == 3 else (0.0, 0.0)
        gaps = validated_vector("min gaps", [obs.get("min_start_gap", 0.0),
                                             obs.get("min_goal_gap", 0.0)], 2, nonnegative=True)
        near = data.get("near_start") or {}
        if not isinstance(near, Mapping):
            raise ConfigError(f"evaluation config: {system}.near_start must be a mapping")
        nc = near.get("count", [0, 0])
        if not (isinstance(nc, list) and len(nc) == 2 and all(isinstance(v, int) for v in nc)
                and 0 <= nc[0] <= nc[1]):
            raise ConfigError(f"evaluation config: near_start.count must be [min, max] "
                              f"integers, got {nc!r}")
        near_along = _range(near, "along", lo=0.0) if nc[1] else (0.0, 0.0)
        near_gap = _range(near, "gap") if nc[1] else (0.0, 0.0)
        return cls(system, start, goal_box, seg, L,
                   validated_vector("goal_tolerance", [tol], 1, positive=True)[0],
                   (int(c[0]), int(c[1])), _range(obs, "radius", lo=1e-6),
                   _range(obs, "along"), _range(obs, "lateral"), vertical, gaps[0], gaps[1],
                   (int(nc[0]), int(nc[1])), near_along, near_gap, family)


@dataclass(frozen=True)
class EvaluationSettings:
    """What is run: number of environments, methods, ground truth, estimator."""

    envs: int = 20
    max_attempts: int = 200
    rollouts: int = 100_000
    methods: tuple[str, ...] = METHODS
    threshold: float = DEFAULT_THRESHOLD
    budget: str = "total"
    estimator: str = "default"    #: a risk.ESTIMATORS name; "default": risk.DEFAULT_ESTIMATOR
    samples: int = DEFAULT_SAMPLES
    flow: str = "network"
    search: PerturbationSearch = field(default_factory=PerturbationSearch)
    replan_inflate: float = 0.0   #: m, see ReplannerSettings.replan_inflate (reach and ours)
    max_nlp_calls: int = 40       #: NLP solves per Algorithm 1 run (reach and ours)
    #: seeds whose environments the settings were chosen on: a run on one is not held out
    tuning_seeds: tuple[int, ...] = (0,)
    #: the seed of the reported figures (``evaluate`` without ``--seed``); never tuned on
    report_seed: int = 1
    #: rollout counts below ``rollouts`` at which the true-system Monte Carlo of a plan
    #: stops once its interval is decided against ``threshold`` (:meth:`looks`); empty:
    #: every plan gets ``rollouts``
    truth_looks: tuple[int, ...] = ()
    #: collisions a plan's truth must have seen before it stops decided above threshold
    truth_min_collisions: int = 0

    def __post_init__(self) -> None:
        if not (isinstance(self.envs, int) and self.envs >= 1):
            raise ConfigError(f"envs must be an integer >= 1, got {self.envs!r}")
        if not (isinstance(self.max_attempts, int) and self.max_attempts >= self.envs):
            raise ConfigError(f"max_attempts must be an integer >= envs, got {self.max_attempts!r}")
        if not (isinstance(self.rollouts, int) and self.rollouts >= 1):
            raise ConfigError(f"rollouts must be an integer >= 1, got {self.rollouts!r}")
        object.__setattr__(self, "methods", parse_methods(self.methods))
        if not (isinstance(self.threshold, (int, float)) and 0 < self.threshold <= 1):
            raise ConfigError(f"threshold must be in (0, 1], got {self.threshold!r}")
        if self.budget not in BUDGETS:
            raise ConfigError(f"budget must be one of {BUDGETS}, got {self.budget!r}")
        if not (isinstance(self.samples, int) and self.samples >= 10):
            raise ConfigError(f"samples must be an integer >= 10, got {self.samples!r}")
        if self.flow not in ("network", "exact"):
            raise ConfigError(f"flow must be 'network' or 'exact', got {self.flow!r}")
        if self.estimator == "default":
            object.__setattr__(self, "estimator", DEFAULT_ESTIMATOR)
        if self.estimator not in ESTIMATORS:
            raise ConfigError(f"unknown estimator {self.estimator!r}; expected one of "
                              f"{sorted(ESTIMATORS)}")
        if not isinstance(self.search, PerturbationSearch):
            raise ConfigError("search must be a PerturbationSearch")
        if not (isinstance(self.max_nlp_calls, int) and self.max_nlp_calls >= 1):
            raise ConfigError(f"max_nlp_calls must be an integer >= 1, got {self.max_nlp_calls!r}")
        if not (isinstance(self.replan_inflate, (int, float)) and 0 <= self.replan_inflate < 2):
            raise ConfigError(f"replan_inflate must be in [0, 2) m, got {self.replan_inflate!r}")
        if not (isinstance(self.tuning_seeds, (list, tuple)) and all(
                isinstance(x, int) and not isinstance(x, bool) for x in self.tuning_seeds)):
            raise ConfigError(f"tuning_seeds must be a list of integers, got {self.tuning_seeds!r}")
        seeds = tuple(self.tuning_seeds)
        object.__setattr__(self, "tuning_seeds", seeds)
        if isinstance(self.report_seed, bool) or not isinstance(self.report_seed, int):
            raise ConfigError(f"report_seed must be an integer, got {self.report_seed!r}")
        looks = self.truth_looks
        if not (isinstance(looks, (list, tuple)) and all(
                isinstance(x, int) and not isinstance(x, bool) and x >= 1 for x in looks)
                and all(b > a for a, b in zip(looks, looks[1:]))):
            raise ConfigError(f"truth_looks must be increasing rollout counts >= 1, got "
                              f"{looks!r}")
        object.__setattr__(self, "truth_looks", tuple(looks))
        if (isinstance(self.truth_min_collisions, bool)
                or not isinstance(self.truth_min_collisions, int)
                or self.truth_min_collisions < 0):
            raise ConfigError(f"truth_min_collisions must be an integer >= 0, got "
                              f"{self.truth_min_collisions!r}")
        if self.report_seed in seeds:
            raise ConfigError(f"report_seed {self.report_seed} is one of the tuning_seeds "
                              f"{list(seeds)}: the reported figures must come from "
                              f"environments no setting was chosen on")

    def looks(self) -> tuple[int, ...]:
        """The rollout counts at which the truth of a plan is looked at: the
        ``truth_looks`` below ``rollouts``, then ``rollouts`` itself (the most simulated)."""
        return tuple(n for n in self.truth_looks if n < self.rollouts) + (self.rollouts,)

    def held_out(self, seed: int) -> bool:
        """Whether a run on ``seed`` is held out (no setting was chosen on its environments)."""
        return seed not in self.tuning_seeds


def _merged(base: Mapping[str, Any], changes: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``changes`` applied key by key, mappings merged recursively."""
    out = dict(base)
    for k, v in changes.items():
        out[k] = (_merged(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k), Mapping)
                  else v)
    return out


def family_section(data: Mapping[str, Any], system: str, family: str, file: Path) -> Any:
    """The system's section of the evaluation config with the family's changes applied.

    A family is a mapping of changes to every system's section (``families`` in
    config/evaluation.yaml); the sections themselves are the default family's. A section
    that is not a mapping is returned as it is, for :meth:`EnvironmentSpec.from_dict` to
    refuse."""
    families = data.get("families") or {DEFAULT_FAMILY: {}}
    if not isinstance(families, Mapping) or not all(
            isinstance(v, Mapping) or v is None for v in families.values()):
        raise ConfigError(f"{file}: families must map names to mappings of changes")
    if family not in families:
        raise ConfigError(f"{file}: unknown environment family {family!r}; expected one of "
                          f"{sorted(families)}")
    section = data[system]
    return _merged(section, families[family] or {}) if isinstance(section, Mapping) else section


def load_evaluation_config(system: str, path: str | Path | None = None,
                           family: str | None = None, **overrides: Any
                           ) -> tuple[SystemConfig, EnvironmentSpec, EvaluationSettings]:
    """The system config, its environment spec (of ``family``, by default the default
    family) and the evaluation settings.

    ``overrides`` (not None) replace fields of :class:`EvaluationSettings`.
    """
    file = Path(path) if path is not None else share_path("config", "evaluation.yaml")
    data = read_yaml_file(file, "evaluation config")
    if not isinstance(data, Mapping) or system not in data:
        raise ConfigError(f"{file} has no section for the {system}")
    config = load_system_config(system)
    family = DEFAULT_FAMILY if family is None else family
    spec = EnvironmentSpec.from_dict(system, config, family_section(data, system, family, file),
                                     family)
    ev = dict(data.get("evaluation") or {})
    known = {"envs", "max_attempts", "rollouts", "methods", "threshold", "budget", "estimator",
             "samples", "flow", "search", "replan_inflate", "max_nlp_calls", "tuning_seeds",
             "report_seed", "truth_looks", "truth_min_collisions"}
    unknown = set(ev) - known
    if unknown:
        raise ConfigError(f"{file}: unknown evaluation keys {sorted(unknown)}")
    if "search" in ev:
        ev["search"] = PerturbationSearch(**dict(ev["search"]))
    for key in ("methods", "truth_looks"):
        if isinstance(ev.get(key), list):
            ev[key] = tuple(ev[key])
    ev.update({k: v for k, v in overrides.items() if v is not None})
    try:
        settings = EvaluationSettings(**ev)
    except TypeError as exc:
        raise ConfigError(f"{file}: {exc}") from exc
    return config, spec, settings
