"""The evaluation's environments: seeded random goals and obstacles of one
:class:`~.config.EnvironmentSpec`, kept where the ``original`` NLP plan is feasible.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterator

import numpy as np

from density_planner_ros.analysis.evaluation.config import EnvironmentSpec, EvaluationSettings
from density_planner_ros.core.planning.nlp_planner import PlanResult, ReferencePlanner
from density_planner_ros.core.world.geometry import Obstacle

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
