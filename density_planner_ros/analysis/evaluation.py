"""The 20-environment planning evaluation of the paper's Sec. 5.2 (its Fig. 8), ROS-free.

Seeded random environments (``config/evaluation.yaml``) of one family -- ``passages``, the
default, with discs beside the route near the start where the worst-case tube is wide and
the likely one narrow, or ``paper``, the route discs only -- every method on every
environment, and per method:

* feasibility -- the fraction of environments where the method returns a plan that
  reaches the goal region (and satisfies the method's own acceptance rule, below);
* safety -- the mean true-system collision probability of its feasible plans, each
  measured by ``rollouts`` (>= 10^5 by default) world-frame Monte Carlo rollouts
  (:func:`ground_truth.ground_truth`): a rollout collides if it touches any obstacle
  at any step;
* the median planning time, and for the Algorithm 1 methods the median time from
  detecting an unsafe segment to having it verified safe.

Methods (the same NLP, :class:`ReferencePlanner`, on the same environments):

* ``original`` -- the NLP plan as it is. An environment is kept only if this plan
  is feasible (converged, in the goal region, zero slack w.r.t. the real obstacles),
  so its feasibility is 1 by construction, as in the paper.
* ``d=<m>`` -- the NLP with every obstacle inflated by ``d``. Decision: the plan is
  feasible only if it converges into the goal region *and* keeps the safety distance,
  i.e. has no slack w.r.t. the inflated obstacles; a distance-based planner that has
  to cut into its own margin has failed its specification (its slack-relaxed plan
  would often still be collision-free w.r.t. the real obstacles, but it is not the
  plan the method promises).
* ``reach`` -- Algorithm 1 (:class:`replanner.Replanner`) with threshold 0 and the
  :class:`~density_planner_ros.core.risk.ReachEstimator`: a segment is unsafe if the
  sampled reachable set (the convex hull of the pushed samples, through the same learned
  flow map) touches an obstacle at all -- the paper's "traditional reachability-based
  planning is just a special case when we set this threshold to 0", decided on the hull
  itself rather than on a density estimate.
* ``dr=<m>`` -- distance-based re-planning: Algorithm 1 with threshold 0 and
  :class:`DistanceTest` in place of the risk (a segment is unsafe when its reference comes
  within ``m`` of an obstacle's surface; no uncertainty), its NLP re-plans inflating the
  obstacles by ``m``. Where ``d=<m>`` asks one NLP for the whole plan with the distance,
  this repairs the original plan segment by segment as ``reach`` and ``ours`` do, so the
  three differ only in the test.
* ``ours`` -- Algorithm 1 with the default estimator's risk (initial-density weights
  through the flow map: the density risk by Liouville) and threshold gamma (1e-4).

Both Algorithm 1 methods start from the environment's ``original`` plan (so they pay
its NLP time once, counted in their planning time) and use the same estimator.
"""
from __future__ import annotations

import hashlib
import math
import re
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np

from density_planner_ros.analysis.figures import save_figure
from density_planner_ros.core.model.config import (ConfigError, SystemConfig, load_system_config,
                                             read_yaml_file, validated_vector)
from density_planner_ros.core.world.geometry import Obstacle, surface_distances
from density_planner_ros.core.planning.nlp_planner import PlannerSettings, PlanResult, ReferencePlanner
from density_planner_ros.core.planning.algorithm1 import (BUDGETS, CachedChecker, PerturbationSearch,
                                                Replanner, ReplannerSettings, direct_replanner)
from density_planner_ros.core.risk.base import Estimator, PrefixCache, reference_states
from density_planner_ros.core.risk.result import RiskResult, clopper_pearson, stepwise_segments
from density_planner_ros.core.world.scenario import RiskScenario, build_scenario
from density_planner_ros.core.model.uncertainty import InitialUncertainty

#: The six methods of the paper's Fig. 8, in its order.
METHODS = ("original", "d=0.1", "d=0.2", "d=1.0", "reach", "ours")
#: the environment family of config/evaluation.yaml's system sections as written
DEFAULT_FAMILY = "passages"
_INFLATE = re.compile(r"^d=(\d+(\.\d*)?|\.\d+)$")
_DISTANCE_REPLAN = re.compile(r"^dr=(\d+(\.\d*)?|\.\d+)$")
#: A collision probability at or below this counts as "safe" in the summary.
SAFE_COLLISION = 1e-4


def parse_methods(names: Sequence[str]) -> tuple[str, ...]:
    """Validated method names (``original``, ``d=<metres>``, ``dr=<metres>``, ``reach``,
    ``ours``)."""
    out: list[str] = []
    for raw in names:
        for name in str(raw).split(","):
            name = name.strip()
            if not name:
                continue
            if (name not in ("original", "reach", "ours") and not _INFLATE.match(name)
                    and not _DISTANCE_REPLAN.match(name)):
                raise ConfigError(f"unknown method {name!r}; expected original, d=<metres>, "
                                  f"dr=<metres>, reach or ours")
            if name not in out:
                out.append(name)
    if not out:
        raise ConfigError("no methods given")
    return tuple(out)


def runs_algorithm_1(method: str) -> bool:
    """Whether ``method`` repairs the original plan with Algorithm 1 (reach, dr=, ours)."""
    return method in ("reach", "ours") or bool(_DISTANCE_REPLAN.match(method))


class DistanceTest(Estimator):
    """The test of distance-based re-planning (``dr=<m>``): each step counts the obstacles
    whose surface the reference itself comes within ``distance`` of -- no uncertainty, no
    flow. With threshold 0 a segment is unsafe exactly when it breaks the safety distance,
    so Algorithm 1 repairs the plan until every segment keeps it."""

    name = "distance"
    bound_method = "deterministic: the reference's own distance to the obstacles"

    def __init__(self, distance: float):
        super().__init__(samples=10, seed=0, model_margin=0.0)
        if not (isinstance(distance, (int, float)) and math.isfinite(distance)
                and distance >= 0):
            raise ConfigError(f"distance must be a number of metres >= 0, got {distance!r}")
        self.distance = float(distance)

    def identity(self) -> tuple:
        return super().identity() + (self.distance,)

    def _run(self, sc: RiskScenario, flow: Any, result: RiskResult, margins: np.ndarray,
             cache: PrefixCache | None) -> None:
        t0 = time.perf_counter()
        N, L, pdim = sc.segments, sc.steps_per_segment, sc.config.position_dim
        pos = reference_states(sc)[1:, :pdim].reshape(N, L, pdim)
        count = (surface_distances(pos, sc.obstacles) < self.distance).sum(axis=-1)
        count = count.astype(float)
        per_segment = (time.perf_counter() - t0) / max(N, 1)
        segments, plan = stepwise_segments(list(count), [np.zeros(L)] * N, sc.threshold,
                                           self.confidence, 0.0, [per_segment] * N)
        result.segments = segments
        result.excluded_mass = 0.0
        result.std_error = 0.0
        result.total_risk_upper_value = plan["total_risk_upper"]
        result.collision_probability_upper_value = plan["collision_probability_upper"]
        result.samples_used = 0


# ----------------------------------------------------------------- configuration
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
    threshold: float = 1e-4
    budget: str = "total"
    estimator: str = "default"    #: a risk.ESTIMATORS name; "default": risk.DEFAULT_ESTIMATOR
    samples: int = 1000
    flow: str = "network"
    search: PerturbationSearch = field(default_factory=PerturbationSearch)
    replan_inflate: float = 0.0   #: m, see ReplannerSettings.replan_inflate (reach and ours)
    max_nlp_calls: int = 40       #: NLP solves per Algorithm 1 run (reach and ours)
    #: seeds whose environments the settings were chosen on: a run on one is not held out
    tuning_seeds: tuple[int, ...] = (0,)
    #: the seed of the reported figures (``evaluate`` without ``--seed``); never tuned on
    report_seed: int = 1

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
        from density_planner_ros.core.risk import DEFAULT_ESTIMATOR, ESTIMATORS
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
        if self.report_seed in seeds:
            raise ConfigError(f"report_seed {self.report_seed} is one of the tuning_seeds "
                              f"{list(seeds)}: the reported figures must come from "
                              f"environments no setting was chosen on")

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
    from density_planner_ros.resources import share_path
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
             "report_seed"}
    unknown = set(ev) - known
    if unknown:
        raise ConfigError(f"{file}: unknown evaluation keys {sorted(unknown)}")
    if "search" in ev:
        ev["search"] = PerturbationSearch(**dict(ev["search"]))
    if "methods" in ev:
        ev["methods"] = tuple(ev["methods"])
    ev.update({k: v for k, v in overrides.items() if v is not None})
    try:
        settings = EvaluationSettings(**ev)
    except TypeError as exc:
        raise ConfigError(f"{file}: {exc}") from exc
    return config, spec, settings


# ----------------------------------------------------------------- environments
@dataclass
class Environment:
    """One kept environment: where the robot starts, where it goes, what is in the way."""

    index: int
    attempt: int
    start: np.ndarray
    goal: np.ndarray
    obstacles: tuple[Obstacle, ...]

    def to_dict(self) -> dict[str, Any]:
        return {"index": self.index, "attempt": self.attempt, "start": self.start.tolist(),
                "goal": self.goal.tolist(), "obstacles": [o.to_dict() for o in self.obstacles]}


def sample_environment(spec: EnvironmentSpec, rng: np.random.Generator
                       ) -> tuple[np.ndarray, tuple[Obstacle, ...]] | None:
    """Draw a goal and obstacles (None if the gaps cannot be kept); see the YAML."""
    start = np.asarray(spec.start)
    p = len(spec.goal_box)
    goal = np.array([rng.uniform(lo, hi) for lo, hi in spec.goal_box])
    s0 = start[:p]
    route = goal - s0
    length = float(np.linalg.norm(route[:2]))
    ux = route[:2] / length
    normal = np.array([-ux[1], ux[0]])
    count = int(rng.integers(spec.count[0], spec.count[1] + 1))
    obstacles = []
    n_near = int(rng.integers(spec.near_count[0], spec.near_count[1] + 1))
    for _ in range(n_near):
        r = rng.uniform(*spec.radius)
        side = 1.0 if rng.uniform() < 0.5 else -1.0
        c = s0 + rng.uniform(*spec.near_along) / length * route   # at the route's height
        c[:2] = c[:2] + side * (r + rng.uniform(*spec.near_gap)) * normal
        if np.linalg.norm(c - s0) - r < spec.min_start_gap:
            return None
        obstacles.append(Obstacle(tuple(float(v) for v in c), float(r)))
    for _ in range(count):
        for _try in range(100):
            r = rng.uniform(*spec.radius)
            f = rng.uniform(*spec.along)
            c = s0 + f * route
            c[:2] = c[:2] + rng.uniform(*spec.lateral) * normal
            if p == 3:
                c[2] = c[2] + rng.uniform(*spec.vertical)
            if (np.linalg.norm(c - s0) - r >= spec.min_start_gap
                    and np.linalg.norm(c - goal) - r >= spec.min_goal_gap):
                obstacles.append(Obstacle(tuple(float(v) for v in c), float(r)))
                break
        else:
            return None
    return goal, tuple(obstacles)


def environments(spec: EnvironmentSpec, planner: ReferencePlanner, settings: EvaluationSettings,
                 seed: int) -> Iterator[tuple[Environment, PlanResult]]:
    """Kept environments with their ``original`` NLP plan, in order, until ``envs`` or
    ``max_attempts`` is reached. Attempt ``a`` draws from ``default_rng([seed, a])``."""
    start = np.asarray(spec.start, dtype=float)
    kept = 0
    for attempt in range(settings.max_attempts):
        if kept >= settings.envs:
            return
        drawn = sample_environment(spec, np.random.default_rng([seed, attempt]))
        if drawn is None:
            continue
        goal, obstacles = drawn
        plan = planner.plan(start, goal, obstacles, segments=spec.segments)
        if plan.success and plan.collision_free:
            yield Environment(kept, attempt, start, goal, obstacles), plan
            kept += 1


# ----------------------------------------------------------------- outcomes
@dataclass
class MethodOutcome:
    """One method on one environment."""

    method: str
    feasible: bool
    reason: str
    plan_time_s: float
    controls: np.ndarray | None = None
    collision_probability: float | None = None
    estimated_risk: float | None = None
    time_to_first_safe_s: float | None = None
    perturbed: list[int] = field(default_factory=list)
    nlp_calls: int = 0
    risk_calls: int = 0
    ground_truth_time_s: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return {"method": self.method, "feasible": self.feasible, "reason": self.reason,
                "plan_time_s": self.plan_time_s,
                "controls": None if self.controls is None else self.controls.tolist(),
                "collision_probability": self.collision_probability,
                "estimated_risk": self.estimated_risk,
                "time_to_first_safe_s": self.time_to_first_safe_s,
                "perturbed": list(self.perturbed), "nlp_calls": self.nlp_calls,
                "risk_calls": self.risk_calls, "ground_truth_time_s": self.ground_truth_time_s}


def _median(values: Sequence[float]) -> float | None:
    vals = [v for v in values if v is not None]
    return float(statistics.median(vals)) if vals else None


@dataclass
class EvaluationReport:
    """All outcomes of one evaluation run and their per-method summary."""

    system: str
    seed: int
    settings: EvaluationSettings
    spec: EnvironmentSpec
    environments: list[Environment]
    outcomes: list[dict[str, MethodOutcome]]
    attempts: int
    wall_time_s: float

    def summary(self, method: str) -> dict[str, Any]:
        rows = [o[method] for o in self.outcomes]
        feas = [r for r in rows if r.feasible]
        probs = [r.collision_probability for r in feas if r.collision_probability is not None]
        n = len(rows)
        # every feasible plan gets the same number of rollouts, so the mean of the plans'
        # rates is the pooled rate: collisions over all their rollouts, with its exact
        # (Clopper-Pearson) interval; a handful of collisions gives a wide one
        collisions = int(sum(round(p * self.settings.rollouts) for p in probs))
        trials = len(probs) * self.settings.rollouts
        out: dict[str, Any] = {
            "feasibility": (len(feas) / n) if n else 0.0,
            "collision_probability": float(np.mean(probs)) if probs else None,
            "collisions": collisions, "rollouts_pooled": trials,
            "collision_interval_95": list(clopper_pearson(collisions, trials)) if trials
            else None,
            "median_plan_time_s": _median([r.plan_time_s for r in rows]),
            "feasible_envs": len(feas),
            "max_collision_probability": float(np.max(probs)) if probs else None,
            "safe_plans": int(sum(p <= SAFE_COLLISION for p in probs)),
        }
        if runs_algorithm_1(method):
            out["median_time_to_first_safe_s"] = _median(
                [r.time_to_first_safe_s for r in rows])
            out["repaired_envs"] = int(sum(r.feasible and bool(r.perturbed) for r in rows))
            out["median_risk_calls"] = _median([float(r.risk_calls) for r in rows])
            out["median_nlp_calls"] = _median([float(r.nlp_calls) for r in rows])
        return out

    def to_dict(self, details: bool = True) -> dict[str, Any]:
        s = self.settings
        out: dict[str, Any] = {
            "system": self.system, "family": self.spec.family,
            "envs": len(self.environments), "seed": self.seed,
            "held_out": s.held_out(self.seed), "tuning_seeds": list(s.tuning_seeds),
            "report_seed": s.report_seed,
            "methods": {m: self.summary(m) for m in s.methods},
            "rollouts": s.rollouts, "threshold": s.threshold, "budget": s.budget,
            "estimator": s.estimator, "samples": s.samples, "flow": s.flow,
            "search": s.search.to_dict(),
            "replan_inflate": s.replan_inflate, "max_nlp_calls": s.max_nlp_calls,
            "attempts": self.attempts,
            "requested_envs": s.envs, "wall_time_s": self.wall_time_s,
        }
        if details:
            out["environments"] = [
                {**env.to_dict(), "outcomes": {m: o.to_dict() for m, o in outs.items()}}
                for env, outs in zip(self.environments, self.outcomes)]
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], config_path: str | Path | None = None
                  ) -> "EvaluationReport":
        """A report written by :meth:`to_dict` (``details=True``), to render its table and
        plot again without re-running it; the settings it was run with come from the file,
        the environment spec from the evaluation config."""
        try:
            system = str(data["system"])
            _, spec, settings = load_evaluation_config(
                system, config_path, family=str(data.get("family", DEFAULT_FAMILY)),
                envs=int(data["requested_envs"]),
                rollouts=int(data["rollouts"]), methods=tuple(data["methods"]),
                threshold=float(data["threshold"]), budget=str(data["budget"]),
                estimator=str(data["estimator"]), samples=int(data["samples"]),
                flow=str(data["flow"]), search=PerturbationSearch(**data["search"]),
                replan_inflate=float(data["replan_inflate"]),
                max_nlp_calls=int(data["max_nlp_calls"]),
                # reports written before the seed split carry neither: the config's apply
                tuning_seeds=(tuple(int(x) for x in data["tuning_seeds"])
                              if "tuning_seeds" in data else None),
                report_seed=int(data["report_seed"]) if "report_seed" in data else None)
            envs, outcomes = [], []
            for e in data["environments"]:
                envs.append(Environment(int(e["index"]), int(e["attempt"]),
                                        np.asarray(e["start"], float),
                                        np.asarray(e["goal"], float),
                                        tuple(Obstacle.from_dict(o) for o in e["obstacles"])))
                outs = {m: MethodOutcome(**{
                    **o, "controls": None if o["controls"] is None
                    else np.asarray(o["controls"], float)}) for m, o in e["outcomes"].items()}
                for o in outs.values():
                    for name in ("plan_time_s", "collision_probability", "time_to_first_safe_s"):
                        v = getattr(o, name)
                        if v is not None and (isinstance(v, bool)
                                              or not isinstance(v, (int, float))):
                            raise ValueError(f"{o.method}: {name} is not a number: {v!r}")
                outcomes.append(outs)
            return cls(system, int(data["seed"]), settings, spec, envs, outcomes,
                       int(data["attempts"]), float(data["wall_time_s"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"not an evaluation report written with details: "
                              f"{type(exc).__name__}: {exc}") from exc

    def table(self) -> str:
        """The per-method table (Markdown)."""
        held = ("held out: no setting was chosen on these environments"
                if self.settings.held_out(self.seed) else
                "a tuning seed: the settings were chosen on these environments, not held out")
        lines = [f"{self.system}, {self.spec.family} family: {len(self.environments)} "
                 f"environments (seed {self.seed}, {held}), {self.settings.rollouts} "
                 f"true-system rollouts per feasible plan",
                 "",
                 "| method | feasibility | mean collision probability [95 % CP] "
                 "| collisions / rollouts | max | median plan time [s] |",
                 "|---|---|---|---|---|---|"]
        for m in self.settings.methods:
            s = self.summary(m)
            cp = s["collision_probability"]
            mx = s["max_collision_probability"]
            ci = s["collision_interval_95"]
            lines.append(f"| {m} | {s['feasibility']:.2f} | "
                         f"{'n/a' if cp is None else f'{cp:.2e} [{ci[0]:.1e}, {ci[1]:.1e}]'} | "
                         f"{s['collisions']} / {s['rollouts_pooled']:.1e} | "
                         f"{'n/a' if mx is None else f'{mx:.2e}'} | "
                         f"{s['median_plan_time_s']:.2f} |")
        for m in ("ours", "reach"):
            if m in self.settings.methods:
                t = self.summary(m).get("median_time_to_first_safe_s")
                if t is not None:
                    lines.append(f"\n{m}: median time from an unsafe plan to a verified "
                                 f"segment {t:.2f} s")
        return "\n".join(lines)

    def plot(self, path: str | Path) -> Path:
        """Fig. 8 style: feasibility and collision probability per method (PNG)."""
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        methods = list(self.settings.methods)
        sums = [self.summary(m) for m in methods]
        fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
        x = np.arange(len(methods))
        feas = [s["feasibility"] for s in sums]
        a.bar(x, feas, color="tab:blue")
        for xi, v in zip(x, feas):
            a.text(xi, v + 0.01, f"{v:.2f}", ha="center", va="bottom", fontsize=8)
        a.set_xticks(x, methods)
        a.set_ylim(0, 1.12)
        a.set_ylabel("feasibility")
        a.set_title(f"{self.system} ({self.spec.family}): feasibility")
        cps = [s["collision_probability"] for s in sums]
        positive = [c for c in cps if c]
        # a mean of zero has no bar on the log axis; it is labelled "0" at the bottom
        floor = min([0.3 / self.settings.rollouts] + [c / 3 for c in positive])
        b.bar(x, [c or 0.0 for c in cps], color="tab:red")
        # the pooled rate's 95 % Clopper-Pearson interval (from the floor when it starts at 0)
        for xi, s, c in zip(x, sums, cps):
            if s["collision_interval_95"] is not None:
                lo, hi = s["collision_interval_95"]
                b.plot([xi, xi], [max(lo, floor), hi], color="k", lw=1.2)
                b.plot([xi - 0.12, xi + 0.12], [hi, hi], color="k", lw=1.2)
        b.set_yscale("log")
        b.set_ylim(floor, 2.0)
        b.axhline(self.settings.threshold, color="k", ls="--", lw=0.8)
        b.text(len(methods) - 0.5, self.settings.threshold * 1.15,
               f"gamma {self.settings.threshold:g}", ha="right", va="bottom", fontsize=7)
        for xi, c in zip(x, cps):
            label = "n/a" if c is None else ("0" if c == 0 else f"{c:.1e}")
            b.text(xi, (c if c else floor) * 1.3, label, ha="center", va="bottom", fontsize=8)
        b.set_xticks(x, methods)
        b.set_ylabel("mean collision probability (95 % CP interval)")
        b.set_title(f"{self.system}: safety ({self.settings.rollouts} rollouts per plan)")
        fig.tight_layout()
        return save_figure(fig, path, dpi=120)


# ----------------------------------------------------------------- the evaluation
class Evaluator:
    """Runs every method on every environment of one system."""

    def __init__(self, system: str, spec: EnvironmentSpec, settings: EvaluationSettings,
                 config: SystemConfig | None = None):
        self.system = system
        self.config = config or load_system_config(system)
        self.spec = spec
        self.settings = settings
        self.planner = ReferencePlanner(self.config, PlannerSettings(
            segments=spec.segments, steps_per_segment=spec.steps_per_segment,
            goal_tolerance=spec.goal_tolerance))
        self.uncertainty = InitialUncertainty.from_config(self.config)
        self._replanners: dict[str, Replanner] = {}
        self._flow = None
        self._gt_cache: dict[str, tuple[float, float]] = {}

    def replanner(self, method: str, seed: int) -> Replanner:
        if method not in self._replanners:
            from density_planner_ros.core.density.flow import make_flow
            if self._flow is None:
                self._flow = make_flow(self.settings.flow, self.config)
            distance = _DISTANCE_REPLAN.match(method)
            safety = float(method[3:]) if distance else 0.0
            st = ReplannerSettings(
                threshold=(0.0 if method == "reach" or distance
                           else float(self.settings.threshold)),
                budget=self.settings.budget, search=self.settings.search,
                goal_tolerance=self.spec.goal_tolerance,
                replan_inflate=max(float(self.settings.replan_inflate), safety),
                max_nlp_calls=int(self.settings.max_nlp_calls))
            def plan(s, g, o, n, w):  # one NLP (and its cache of built problems) for all
                return self.planner.plan(s, g, o, segments=n, warm_start=w)

            if distance:
                rp = Replanner(self.config, CachedChecker(DistanceTest(safety), self._flow),
                               plan, st)
            elif method == "reach":
                from density_planner_ros.core.risk import ReachEstimator
                rp = Replanner(self.config, CachedChecker(ReachEstimator(
                    samples=self.settings.samples, seed=seed), self._flow), plan, st)
            else:
                rp = direct_replanner(self.config, st, estimator=self.settings.estimator,
                                      samples=self.settings.samples, seed=seed,
                                      flow=self._flow, planner_settings=self.planner.settings)
                rp.plan = plan
            self._replanners[method] = rp
        return self._replanners[method]

    def run_method(self, method: str, env: Environment, original: PlanResult,
                   seed: int) -> MethodOutcome:
        spec = self.spec
        if method == "original":
            return MethodOutcome(method, True, "NLP plan", original.solve_time_s,
                                 original.controls.copy())
        m = _INFLATE.match(method)
        if m:
            d = float(method[2:])
            # the same NLP call as ``original`` (cold start), only the obstacles inflated
            plan = self.planner.plan(env.start, env.goal, env.obstacles, segments=spec.segments,
                                     inflate=d)
            ok = plan.success and plan.collision_free
            reason = "NLP plan keeps the safety distance" if ok else plan.message
            return MethodOutcome(method, ok, reason, plan.solve_time_s,
                                 plan.controls.copy() if ok else None)
        rp = self.replanner(method, seed)
        res = rp.run(env.start, env.goal, env.obstacles, self.uncertainty, spec.segments,
                     spec.steps_per_segment, initial_plan=original)
        return MethodOutcome(method, res.feasible, res.reason,
                             original.solve_time_s + res.time_s,
                             res.controls.copy() if res.feasible else None,
                             estimated_risk=res.total_risk if res.feasible else None,
                             time_to_first_safe_s=res.time_to_first_safe_s,
                             perturbed=list(res.perturbed), nlp_calls=res.nlp_calls,
                             risk_calls=res.risk_calls)

    def collision_probability(self, env: Environment, controls: np.ndarray, seed: int
                              ) -> tuple[float, float]:
        """True-system MC collision probability of a plan (cached per plan)."""
        from density_planner_ros.core.risk.ground_truth import ground_truth
        key = hashlib.sha1(np.ascontiguousarray(controls).tobytes()
                           + env.goal.tobytes() + str(env.index).encode()).hexdigest()
        if key not in self._gt_cache:
            sc = build_scenario(self.config, env.start, controls, self.spec.steps_per_segment,
                                list(env.obstacles), horizon=10**6)
            gt = ground_truth(sc, self.settings.rollouts, seed)
            self._gt_cache[key] = (gt.collision_probability, gt.compute_time_s)
        return self._gt_cache[key]

    def run_environment(self, env: Environment, original: PlanResult, seed: int
                        ) -> dict[str, MethodOutcome]:
        """Every method on one environment. Its numbers depend only on the environment,
        its original plan and ``seed`` (the estimators reseed per check, the ground truth
        per environment, the caches return what a fresh computation would), so the
        environments may run in any order and in any process."""
        outs: dict[str, MethodOutcome] = {}
        gt_seed = int(np.random.default_rng([seed, env.attempt, 1]).integers(2**31))
        for method in self.settings.methods:
            o = self.run_method(method, env, original, seed)
            if o.feasible and o.controls is not None:
                o.collision_probability, o.ground_truth_time_s = \
                    self.collision_probability(env, o.controls, gt_seed)
            outs[method] = o
        return outs

    def run(self, seed: int = 0, progress: bool = False,
            on_env: Callable[[Environment, dict[str, MethodOutcome]], None] | None = None,
            jobs: int = 1, scheduler: str | None = None) -> EvaluationReport:
        """Every method on every environment. ``jobs`` > 1: the environments are drawn
        here (in order: which attempts are kept depends on the NLP), then evaluated by
        that many worker processes (:func:`_evaluate_in_worker`); ``scheduler``: the same
        on a Dask cluster (:meth:`_on_cluster`). The report is the same as with one job,
        whatever the number of workers or machines."""
        from tqdm import tqdm
        if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
            raise ConfigError(f"jobs must be an integer >= 1, got {jobs!r}")
        if scheduler is not None and jobs > 1:
            raise ConfigError("jobs and scheduler exclude each other: the cluster's workers "
                              "are the jobs")
        if scheduler is not None:
            _parse_scheduler(scheduler)          # a bad address fails before any NLP
        t0 = time.perf_counter()
        envs: list[Environment] = []
        outcomes: list[dict[str, MethodOutcome]] = []
        with tqdm(total=self.settings.envs, desc=f"evaluate {self.system}", unit="env",
                  disable=not progress) as bar:
            drawn = environments(self.spec, self.planner, self.settings, seed)
            if scheduler is not None:
                results = self._on_cluster(list(drawn), seed, scheduler)
            elif jobs == 1:
                results = ((env, self.run_environment(env, original, seed))
                           for env, original in drawn)
            else:
                results = self._in_workers(list(drawn), seed, jobs)
            for env, outs in results:
                envs.append(env)
                outcomes.append(outs)
                if on_env is not None:
                    on_env(env, outs)
                bar.update(1)
        last_attempt = envs[-1].attempt if envs else -1
        attempts = last_attempt + 1 if len(envs) >= self.settings.envs else \
            self.settings.max_attempts
        return EvaluationReport(self.system, seed, self.settings, self.spec, envs, outcomes,
                                attempts, time.perf_counter() - t0)

    def _in_workers(self, drawn: list[tuple[Environment, PlanResult]], seed: int, jobs: int
                    ) -> Iterator[tuple[Environment, dict[str, MethodOutcome]]]:
        """(environment, outcomes) in environment order, computed by ``jobs`` spawned
        processes (spawn, not fork: torch and the NLP are not fork-safe), each with an
        Evaluator of its own."""
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=_worker_init,
                                 initargs=(self.system, self.spec, self.settings)) as pool:
            futures = [pool.submit(_evaluate_in_worker, env, original, seed)
                       for env, original in drawn]
            for (env, _), fut in zip(drawn, futures):
                yield env, fut.result()


    def _on_cluster(self, drawn: list[tuple[Environment, PlanResult]], seed: int,
                    scheduler: str) -> Iterator[tuple[Environment, dict[str, MethodOutcome]]]:
        """(environment, outcomes) in environment order from a Dask cluster.

        Dask distributed rather than Ray: pure-Python wheels (Ray's runtime is a large
        binary with its own object store and dashboard), and its futures are those of
        ``concurrent.futures``, so this is the local pool's loop with another executor.
        ``scheduler`` is ``local:N`` (N worker processes on this machine, on 127.0.0.1) or
        the address of a running scheduler (``tcp://host:8786``; its workers need this
        package, its models and ``OMP_NUM_THREADS=1``). Each worker builds one Evaluator
        per configuration and keeps it (:func:`_evaluate_on_cluster`)."""
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError as exc:        # pragma: no cover - pinned in requirements.lock
            raise ConfigError("scheduler needs the 'distributed' package") from exc
        local = _parse_scheduler(scheduler)
        cluster = None
        if local is not None:
            import logging
            cluster = LocalCluster(n_workers=local, threads_per_worker=1, processes=True,
                                   host="127.0.0.1", dashboard_address=None,
                                   silence_logs=logging.ERROR)
        try:
            with Client(cluster if cluster is not None else scheduler, timeout=30) as client:
                futures = [client.submit(_evaluate_on_cluster, self.system, self.spec,
                                         self.settings, env, original, seed, pure=False)
                           for env, original in drawn]
                for (env, _), fut in zip(drawn, futures):
                    yield env, fut.result()
        except OSError as exc:
            raise ConfigError(f"scheduler {scheduler}: {exc}") from exc
        finally:
            if cluster is not None:
                cluster.close()


def _parse_scheduler(scheduler: str) -> int | None:
    """N of ``local:N`` (None for a scheduler address); a one-line error otherwise."""
    if not isinstance(scheduler, str) or not scheduler:
        raise ConfigError(f"scheduler must be 'local:N' or an address, got {scheduler!r}")
    if scheduler.startswith("local:"):
        n = scheduler[len("local:"):]
        if not (n.isdigit() and int(n) >= 1):
            raise ConfigError(f"scheduler {scheduler!r}: local:N needs N >= 1 workers")
        return int(n)
    if "://" not in scheduler:
        raise ConfigError(f"scheduler {scheduler!r}: expected local:N or an address such as "
                          f"tcp://host:8786")
    return None


def without_times(d: Any) -> Any:
    """A report's ``to_dict()`` without its timing fields: what must not depend on how the
    evaluation was run (the number of workers, the machine's load)."""
    if isinstance(d, dict):
        return {k: without_times(v) for k, v in d.items() if "time" not in k}
    if isinstance(d, list):
        return [without_times(v) for v in d]
    return d


_WORKER: dict[str, Evaluator] = {}


def _worker_init(system: str, spec: EnvironmentSpec, settings: EvaluationSettings) -> None:
    """A worker process's own Evaluator (its NLP, flow model and caches)."""
    _WORKER["evaluator"] = Evaluator(system, spec, settings)


def _evaluate_in_worker(env: Environment, original: PlanResult, seed: int
                        ) -> dict[str, MethodOutcome]:
    return _WORKER["evaluator"].run_environment(env, original, seed)


def _evaluate_on_cluster(system: str, spec: EnvironmentSpec, settings: EvaluationSettings,
                         env: Environment, original: PlanResult, seed: int
                         ) -> dict[str, MethodOutcome]:
    """One environment in a Dask worker, with the worker's Evaluator of this configuration
    (built on its first task: the NLP, flow model and caches)."""
    import pickle
    key = hashlib.sha256(pickle.dumps((system, spec, settings))).hexdigest()
    if key not in _WORKER:
        _WORKER[key] = Evaluator(system, spec, settings)
    return _WORKER[key].run_environment(env, original, seed)


def evaluate(system: str, *, seed: int | None = None, config_path: str | Path | None = None,
             family: str | None = None, progress: bool = False, jobs: int = 1,
             scheduler: str | None = None, **overrides: Any) -> EvaluationReport:
    """Load the configuration, apply ``overrides`` and run the evaluation (``jobs``
    worker processes or a Dask ``scheduler``, :meth:`Evaluator.run`) on the environments
    of ``family`` (default: the default family) drawn with ``seed``, by default the
    configuration's ``report_seed``."""
    config, spec, settings = load_evaluation_config(system, config_path, family, **overrides)
    run_seed = settings.report_seed if seed is None else seed
    return Evaluator(system, spec, settings, config).run(run_seed, progress=progress, jobs=jobs,
                                                         scheduler=scheduler)


def write_outputs(report: EvaluationReport, out_dir: str | Path) -> dict[str, str]:
    """``<system>_evaluation.json`` (every environment and outcome), ``<system>_table.md``
    and ``<system>_fig8.png`` in ``out_dir``; returns their paths."""
    import json
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = {"json": out / f"{report.system}_evaluation.json",
             "table": out / f"{report.system}_table.md",
             "plot": out / f"{report.system}_fig8.png"}
    files["json"].write_text(json.dumps(report.to_dict(details=True), indent=1) + "\n",
                             encoding="utf-8")
    files["table"].write_text(report.table() + "\n", encoding="utf-8")
    report.plot(files["plot"])
    return {k: str(v) for k, v in files.items()}
