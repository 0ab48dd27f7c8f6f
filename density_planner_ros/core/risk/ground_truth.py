"""Ground truth: Monte Carlo of the true closed loop in the world frame.

Rollouts start from the initial distribution, track the reference with the robot's
tracking controller under their constant disturbance, and are simulated with forward Euler
in world coordinates -- never through the network or the error-frame model.
Chunked and accumulated per step, so 10^7 rollouts fit in memory. An occupancy grid is
checked with the estimators' own exact predicate (:meth:`OccupancyMap.collides` at the
footprint radius), one more obstacle after the circles.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator, Sequence

import numpy as np
from tqdm import tqdm

from density_planner_ros.core.world.geometry import obstacle_arrays
from density_planner_ros.core.world.scenario import RiskScenario
from density_planner_ros.core.model.systems import TrackingSystem
from density_planner_ros.core.risk.result import clopper_pearson, z_value


@dataclass
class GroundTruth:
    """Per-step collision probabilities P_t(O_i) (steps t = 1..T), the touch rates per
    segment and for the plan, and what their error bars need."""

    rollouts: int
    per_step_obstacle: np.ndarray   # (T, M)
    collision_probability: float    # fraction of rollouts touching any obstacle at any step
    count_sq_mean: float            # mean over rollouts of (steps x obstacles inside)^2
    steps_per_segment: int
    threshold: float
    compute_time_s: float
    segment_touches: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (N,) counts
    segment_count_sq: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (N,) means
    confidence: float = 0.95

    @property
    def collisions(self) -> int:
        """Rollouts that touched an obstacle at some step."""
        return int(round(self.collision_probability * self.rollouts))

    def collision_interval(self) -> tuple[float, float]:
        """Clopper-Pearson interval of the touch probability at ``confidence``."""
        return clopper_pearson(self.collisions, self.rollouts, self.confidence)

    def total_risk_upper(self) -> float:
        """One-sided upper bound of the Eq. 3 risk (normal, with the count's own variance)."""
        return self.total_risk + z_value(self.confidence) * self.standard_error()

    @property
    def per_step(self) -> np.ndarray:
        return self.per_step_obstacle.sum(axis=1)

    @property
    def total_risk(self) -> float:
        return float(self.per_step.sum())

    def segment_risks(self) -> np.ndarray:
        return self.per_step.reshape(-1, self.steps_per_segment).sum(axis=1)

    def standard_error(self) -> float:
        """Standard error of the total risk: the total is the mean over rollouts of how many
        (step, obstacle) pairs each one spends inside, so a colliding rollout counts many
        times and the error is larger than a binomial one."""
        var = max(self.count_sq_mean - self.total_risk**2, 0.0)
        return math.sqrt(var / self.rollouts) if self.rollouts else math.inf

    def to_dict(self) -> dict[str, Any]:
        """The keys of a risk result, for the truth: point values, standard errors, upper
        bounds (normal for the Eq. 3 risk, Clopper-Pearson for the touch probabilities)."""
        L, n, z = self.steps_per_segment, self.rollouts, z_value(self.confidence)
        # a two-sided interval at 1 - 2 alpha has the one-sided bound at 1 - alpha on top
        two_sided = 2 * self.confidence - 1
        segs = []
        cum = 0.0
        for j, r in enumerate(self.segment_risks()):
            se = math.sqrt(max(self.segment_count_sq[j] - r**2, 0.0) / n) if len(
                self.segment_count_sq) else math.nan
            k = int(self.segment_touches[j]) if len(self.segment_touches) else 0
            cum += float(r)
            segs.append({"index": j, "risk": float(r), "std_error": se,
                         "risk_upper": float(r) + z * se,
                         "per_step": self.per_step[j * L:(j + 1) * L].tolist(),
                         "collision_probability": k / n,
                         "collision_probability_upper": clopper_pearson(k, n, two_sided)[1],
                         "safe": bool(cum <= self.threshold)})
        up = self.total_risk_upper()
        return {"total_risk": self.total_risk, "safe": up <= self.threshold,
                "valid": True, "reason": "", "threshold": self.threshold,
                "estimator": "ground_truth", "flow": "true_system", "samples": n,
                "segments": segs, "collision_probability": self.collision_probability,
                "collision_probability_upper": clopper_pearson(self.collisions, n, two_sided)[1],
                "collisions": self.collisions,
                "std_error": self.standard_error(), "standard_error": self.standard_error(),
                "total_risk_upper": up, "confidence": self.confidence,
                "model_margin": 0.0, "excluded_mass": 0.0,
                "compute_time_s": self.compute_time_s}


def closed_loop_states(scenario: RiskScenario, n: int, rng: np.random.Generator
                       ) -> Iterator[np.ndarray]:
    """World states (n, state_dim) of ``n`` true-system rollouts at steps t = 0..T."""
    return closed_loop_states_from(scenario, *scenario.uncertainty.sample(n, rng))


def closed_loop_states_from(scenario: RiskScenario, e0: np.ndarray, d: np.ndarray
                            ) -> Iterator[np.ndarray]:
    """World states of the rollouts that start at errors ``e0`` under disturbances ``d``
    (one row each) at steps t = 0..T. Every row is simulated on its own, so a slice of the
    draws gives the same rollouts as the whole (the sequential truth's looks)."""
    system = TrackingSystem(scenario.config)
    L = scenario.steps_per_segment
    q_ref = system.reference_rollout(scenario.start, scenario.controls, L)
    u_ref = np.repeat(scenario.controls, L, axis=0)
    q = system.state_from_error(e0, q_ref[0])
    c = system.controller_state(e0, u_ref[0])
    yield q
    for k in range(q_ref.shape[0] - 1):
        q, c, _ = system.closed_loop_step(q, c, q_ref[k], u_ref[k], d)
        yield q


def sample_trajectories(scenario: RiskScenario, n: int, seed: int = 0) -> np.ndarray:
    """(T+1, n, state_dim) true-system rollouts, for plots."""
    return np.asarray(list(closed_loop_states(scenario, n, np.random.default_rng(seed))))


def ground_truth(scenario: RiskScenario, rollouts: int, seed: int = 0, *,
                 chunk: int = 250_000, progress: bool = False) -> GroundTruth:
    """True-system Monte Carlo estimate of every P_t(O_i) of ``scenario``."""
    if rollouts < 1:
        raise ValueError("rollouts must be >= 1")
    t0 = time.perf_counter()
    centers, radii = obstacle_arrays(scenario.obstacles)
    grid = scenario.occupancy               # one more obstacle, the last column
    Mc = radii.size
    T, M = scenario.total_steps, Mc + (grid is not None)
    N, L = scenario.segments, scenario.steps_per_segment
    counts = np.zeros((T, M), dtype=np.int64)
    collided = 0
    count_sq = 0.0
    seg_touch = np.zeros(N, dtype=np.int64)
    seg_sq = np.zeros(N)
    rng = np.random.default_rng(seed)
    pdim = scenario.config.position_dim
    r2 = radii**2
    with tqdm(total=rollouts, desc="ground truth", unit="rollout", disable=not progress) as bar:
        for start in range(0, rollouts, chunk):
            n = min(chunk, rollouts - start)
            inside_steps = np.zeros((n, M), dtype=np.int32)    # steps inside, per obstacle
            seg_steps = np.zeros((n, N), dtype=np.int32)       # (step, obstacle) pairs, per segment
            states = closed_loop_states(scenario, n, rng)
            next(states)  # t = 0 is not counted
            for k, q in enumerate(states):
                if not M:
                    continue
                for i, ins in _step_hits(q[:, :pdim], centers, r2, scenario):
                    counts[k, i] += np.count_nonzero(ins)
                    inside_steps[:, i] += ins
                    seg_steps[:, k // L] += ins
            per_rollout = inside_steps.sum(axis=1, dtype=np.float64)
            collided += int(np.count_nonzero(per_rollout))
            count_sq += float(np.sum(per_rollout**2))
            seg_touch += np.count_nonzero(seg_steps, axis=0)
            seg_sq += np.sum(seg_steps.astype(np.float64) ** 2, axis=0)
            bar.update(n)
    return GroundTruth(rollouts, counts / rollouts, collided / rollouts, count_sq / rollouts,
                       scenario.steps_per_segment, scenario.threshold, time.perf_counter() - t0,
                       seg_touch, seg_sq / rollouts)


def _step_hits(pos: np.ndarray, centers: np.ndarray, r2: np.ndarray, scenario: RiskScenario
               ) -> list[tuple[int, np.ndarray]]:
    """(obstacle index, which rollouts are inside it) at one step, for the obstacles any
    rollout reaches: the circles (an exact pre-filter skips those the box around the
    states misses), then the occupancy grid, if any, as index ``len(r2)``."""
    hits = []
    if r2.size:
        # per column: numpy reduces an (n, 2) array along axis 0 two values at a time,
        # ~50x slower than the two 1-D reductions (same values)
        lo = np.array([pos[:, j].min() for j in range(pos.shape[1])])
        hi = np.array([pos[:, j].max() for j in range(pos.shape[1])])
        gap = np.maximum(np.maximum(lo - centers, centers - hi), 0.0)
        for i in np.flatnonzero(np.einsum("mk,mk->m", gap, gap) < r2):
            diff = pos - centers[i]
            hits.append((int(i), np.einsum("nk,nk->n", diff, diff) < r2[i]))
    if scenario.occupancy is not None:
        hits.append((r2.size, scenario.occupancy.collides(pos, scenario.footprint_radius)))
    return hits


def count_collisions(scenario: RiskScenario, e0: np.ndarray, d: np.ndarray) -> int:
    """How many of the rollouts from (``e0``, ``d``) touch an obstacle at some step t >= 1
    (what :func:`ground_truth` counts as collided)."""
    centers, radii = obstacle_arrays(scenario.obstacles)
    if not radii.size and scenario.occupancy is None:
        return 0
    r2 = radii**2
    pdim = scenario.config.position_dim
    collided = np.zeros(e0.shape[0], dtype=bool)
    states = closed_loop_states_from(scenario, e0, d)
    next(states)  # t = 0 is not counted
    for q in states:
        for _, ins in _step_hits(q[:, :pdim], centers, r2, scenario):
            collided |= ins
    return int(np.count_nonzero(collided))


#: The decisions of a sequential truth against the threshold gamma.
DECISIONS = ("above", "below", "undecided")


def decide(collisions: int, rollouts: int, threshold: float, confidence: float
           ) -> tuple[str, tuple[float, float]]:
    """The Clopper-Pearson interval of ``collisions / rollouts`` at ``confidence`` and what
    it says about the threshold: wholly above it, wholly below it, or undecided."""
    lo, hi = clopper_pearson(collisions, rollouts, confidence)
    return ("above" if lo > threshold else "below" if hi < threshold else "undecided"), (lo, hi)


@dataclass(frozen=True)
class SequentialTruth:
    """A true-system collision probability measured until its interval is decided against
    the threshold (:func:`sequential_truth`)."""

    collisions: int
    rollouts: int                   #: rollouts simulated (the look it stopped at)
    decision: str                   #: one of DECISIONS
    interval: tuple[float, float]   #: Clopper-Pearson at the looks' simultaneous level
    level: float                    #: that level: 1 - (1 - confidence) / len(looks)
    compute_time_s: float

    @property
    def collision_probability(self) -> float:
        return self.collisions / self.rollouts


#: Rollouts per seeded block of draws of :func:`sequential_truth`.
DRAW_BLOCK = 1000
#: Rollouts simulated at once (memory: a few arrays of this many states).
SIM_CHUNK = 250_000


def seeded_draws(scenario: RiskScenario, seed: int, start: int, stop: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Initial errors and disturbances of rollouts ``start..stop-1`` of the stream
    ``seed``: rollout i is row ``i % DRAW_BLOCK`` of ``sample(DRAW_BLOCK)`` from
    ``default_rng([seed, i // DRAW_BLOCK])``, so any range is drawn without the ones
    before it and every run on the same seed sees the same rollouts."""
    parts_e, parts_d = [], []
    for b in range(start // DRAW_BLOCK, -(-stop // DRAW_BLOCK)):
        e0, d = scenario.uncertainty.sample(DRAW_BLOCK, np.random.default_rng([seed, b]))
        lo, hi = max(start - b * DRAW_BLOCK, 0), min(stop - b * DRAW_BLOCK, DRAW_BLOCK)
        parts_e.append(e0[lo:hi])
        parts_d.append(d[lo:hi])
    return np.concatenate(parts_e), np.concatenate(parts_d)


def sequential_decision(count: Callable[[int, int], int], looks: Sequence[int],
                        threshold: float, confidence: float = 0.95, min_events: int = 0
                        ) -> tuple[int, int, str, tuple[float, float], float]:
    """Stop at the first look whose interval is decided against ``threshold``.

    ``count(a, b)`` is the number of events among trials ``a..b-1`` of one fixed stream;
    ``looks`` are increasing trial counts, the last the most that are run. Every look's
    interval is a Clopper-Pearson interval at ``level = 1 - (1 - confidence) / len(looks)``
    (Bonferroni over the looks): all of them cover the true rate at once with probability
    >= ``confidence``, so a decision (above or below) is wrong with probability at most
    ``1 - confidence`` whatever look it stops at, and the interval at the stop is a valid
    ``confidence`` interval despite the data-dependent stop. One look is the fixed-size
    test at ``confidence``. A decision above stops only once ``min_events`` events were
    seen (a rate decided above gamma after a handful of events is known to within a
    factor of a few, and a mean over plans is dominated by its largest rates); stopping
    later keeps the coverage, which holds at every look. Returns (events, trials,
    decision, interval, level) at the stop."""
    looks = tuple(int(n) for n in looks)
    if not looks or looks[0] < 1 or any(b <= a for a, b in zip(looks, looks[1:])):
        raise ValueError(f"looks must be increasing counts >= 1, got {list(looks)}")
    if not 0 < threshold < 1:
        raise ValueError(f"threshold must be in (0, 1), got {threshold!r}")
    level = 1.0 - (1.0 - confidence) / len(looks)
    events, done = 0, 0
    decision, interval = "undecided", (0.0, 1.0)
    for n in looks:
        events += count(done, n)
        done = n
        decision, interval = decide(events, n, threshold, level)
        if decision == "below" or (decision == "above" and events >= min_events):
            break
    return events, done, decision, interval, level


def sequential_truth(scenario: RiskScenario, threshold: float, looks: Sequence[int],
                     seed: int = 0, confidence: float = 0.95, min_events: int = 0
                     ) -> SequentialTruth:
    """True-system collision probability of ``scenario``'s plan, stopped at the first look
    whose interval lies wholly above or wholly below ``threshold``
    (:func:`sequential_decision`). The rollouts are the seeded stream of
    :func:`seeded_draws`, so a look's count is exactly the count of the first rollouts of
    the fixed-size run (one look) on the same seed."""
    t0 = time.perf_counter()

    def count(a: int, b: int) -> int:
        return sum(count_collisions(scenario, *seeded_draws(scenario, seed, lo,
                                                            min(lo + SIM_CHUNK, b)))
                   for lo in range(a, b, SIM_CHUNK))

    collisions, rollouts, decision, interval, level = sequential_decision(
        count, looks, threshold, confidence, min_events)
    return SequentialTruth(collisions, rollouts, decision, interval, level,
                           time.perf_counter() - t0)
