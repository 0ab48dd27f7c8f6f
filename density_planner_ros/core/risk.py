"""Per-segment collision risk from the learned density (paper Sec. 3.2, Eq. 3 and 4).

All estimators share one loop: draw initial samples, push them through each segment
with a flow model, turn the pushed samples of every step into P_t(O_i), and hand
the samples at the end of a segment (with their log densities) to the next one.
Steps counted are t = 1..L of every segment. Segment risk = sum over its steps and
obstacles of P_t(O_i); plan risk = sum over segments (Eq. 3).

Estimators (selected by name, see :data:`ESTIMATORS`):

* ``barycentric`` -- the paper's: samples drawn uniformly from the initial support,
  Delaunay triangulation of the pushed errors, barycentric (linear) interpolation of
  the density, uniform points inside the convex hull, density-weighted ratio (Eq. 4).
* ``nearest`` -- the same with nearest-neighbour interpolation (KD-tree) and
  rejection sampling inside the hull: no triangulation, usable in more dimensions.
* ``monte_carlo`` -- samples from the initial distribution itself, pushed through the
  same flow model; the fraction inside each obstacle.

Interpolation happens in the error space. The disturbance is uniform and constant,
so a sample's joint density is proportional to its error density given its own
disturbance; mixing neighbours with different disturbances is the marginal in the
interior of the reachable set and errs high (towards "unsafe") at its rim.

An exact pre-filter skips (step, obstacle) pairs that the hull cannot reach: the
robot's distance to the reference position is ||e_pos||, a convex function whose
maximum over the hull sits at a pushed sample, so an obstacle farther than that from
the reference position has probability exactly zero at that step.
"""
from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, Iterator, Sequence

import numpy as np
from scipy.spatial import ConvexHull, Delaunay, QhullError, cKDTree

from density_planner_ros.core.flow import FlowModel
from density_planner_ros.core.geometry import Obstacle, obstacle_arrays
from density_planner_ros.core.scenario import RiskScenario
from density_planner_ros.core.systems import TrackingSystem
from density_planner_ros.core.uncertainty import InitialUncertainty


class EstimateInvalid(RuntimeError):
    """The risk could not be computed; the reason is reported and the plan is unsafe."""


@dataclass
class SegmentRisk:
    index: int
    risk: float
    per_step: np.ndarray
    safe: bool
    compute_time_s: float

    def to_dict(self) -> dict[str, Any]:
        return {"index": self.index, "risk": self.risk, "per_step": self.per_step.tolist(),
                "safe": self.safe, "compute_time_s": self.compute_time_s}


@dataclass
class RiskResult:
    """What an estimator says about a plan. ``safe`` is never true for an invalid result."""

    estimator: str
    flow: str
    samples: int
    threshold: float
    segments: list[SegmentRisk] = field(default_factory=list)
    valid: bool = True
    reason: str = ""
    compute_time_s: float = 0.0

    @property
    def total_risk(self) -> float:
        if not self.valid:
            return math.inf
        return float(sum(s.risk for s in self.segments))

    @property
    def safe(self) -> bool:
        return self.valid and self.total_risk <= self.threshold

    def to_dict(self) -> dict[str, Any]:
        return {"total_risk": self.total_risk if self.valid else None, "safe": self.safe,
                "valid": self.valid, "reason": self.reason, "threshold": self.threshold,
                "estimator": self.estimator, "flow": self.flow, "samples": self.samples,
                "segments": [s.to_dict() for s in self.segments],
                "compute_time_s": self.compute_time_s}


@dataclass
class SampleSet:
    """Augmented samples at a segment boundary: errors, disturbances, log joint density."""

    e: np.ndarray
    d: np.ndarray
    log_rho: np.ndarray


def relevant_obstacles(e_pos: np.ndarray, p_ref: np.ndarray, centers: np.ndarray,
                       radii: np.ndarray) -> np.ndarray:
    """(steps, M) mask of obstacles the hull of the pushed samples may reach at each step.

    e_pos: (steps, n, p) positional errors; p_ref: (steps, p) reference positions.
    """
    reach = np.sqrt(np.max(np.einsum("tnk,tnk->tn", e_pos, e_pos), axis=1))
    gap = np.linalg.norm(p_ref[:, None, :] - centers[None], axis=-1) - radii[None]
    return gap < reach[:, None]


class Estimator(ABC):
    """Shared chaining loop; subclasses turn one step's pushed samples into P_t(O_i)."""

    name: str = ""

    def __init__(self, samples: int = 1000, seed: int = 0, hull_samples: int = 20_000):
        if not (isinstance(samples, int) and samples >= 10):
            raise ValueError(f"samples must be an integer >= 10, got {samples!r}")
        if not (isinstance(hull_samples, int) and hull_samples >= 100):
            raise ValueError(f"hull_samples must be an integer >= 100, got {hull_samples!r}")
        self.samples = samples
        self.seed = seed
        self.hull_samples = hull_samples

    # -- hooks -------------------------------------------------------------
    def initial(self, unc: InitialUncertainty, rng: np.random.Generator) -> SampleSet:
        """Uniform samples of the bounded initial support with their densities."""
        z = unc.sample_support(self.samples, rng)
        e0, d = unc.split(z)
        return SampleSet(e0, d, unc.log_density(e0, d))

    @abstractmethod
    def hull_points(self, e: np.ndarray, log_rho: np.ndarray, rng: np.random.Generator
                    ) -> tuple[np.ndarray, np.ndarray]:
        """Points q_s of one step's reachable set (error space) with their density weights."""

    # -- shared loop -------------------------------------------------------
    def estimate(self, scenario: RiskScenario, flow: FlowModel) -> RiskResult:
        """Risk of every segment of ``scenario`` (never raises for numerical trouble)."""
        t_start = time.perf_counter()
        result = RiskResult(self.name, flow.name, self.samples, scenario.threshold)
        try:
            self._run(scenario, flow, result)
        except (EstimateInvalid, QhullError, FloatingPointError, ValueError) as exc:
            result.valid = False
            result.reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        result.compute_time_s = time.perf_counter() - t_start
        return result

    def _run(self, scenario: RiskScenario, flow: FlowModel, result: RiskResult) -> None:
        rng = np.random.default_rng(self.seed)
        system = TrackingSystem(scenario.config)
        centers, radii = obstacle_arrays(scenario.obstacles)
        pdim = scenario.config.position_dim
        t0 = time.perf_counter()
        for seg in propagate(scenario, flow, self.initial(scenario.uncertainty, rng)):
            L = scenario.steps_per_segment
            per_step = np.zeros(L)
            if radii.size:
                mask = relevant_obstacles(seg.e[1:, :, :pdim], seg.q_ref[1:, :pdim], centers, radii)
                for k in np.flatnonzero(mask.any(axis=1)):
                    obs = [scenario.obstacles[i] for i in np.flatnonzero(mask[k])]
                    x, w = self.hull_points(seg.e[k + 1], seg.log_rho[k + 1], rng)
                    per_step[k] = float(np.sum(weighted_ratio(x, w, seg.q_ref[k + 1], obs, system)))
            if not np.all(np.isfinite(per_step)):
                raise EstimateInvalid(f"segment {seg.index}: non-finite probability")
            risk = float(per_step.sum())
            now = time.perf_counter()
            result.segments.append(SegmentRisk(seg.index, risk, per_step,
                                               risk <= scenario.threshold, now - t0))
            t0 = now


@dataclass
class SegmentPush:
    """Samples pushed through one segment: e (L+1, n, de), log_rho (L+1, n), q_ref (L+1, n_state)."""

    index: int
    e: np.ndarray
    d: np.ndarray
    log_rho: np.ndarray
    q_ref: np.ndarray


def propagate(scenario: RiskScenario, flow: FlowModel, samples: SampleSet
              ) -> Iterator[SegmentPush]:
    """Chain the segments: the pushed samples at the end of segment j start segment j+1."""
    system = TrackingSystem(scenario.config)
    L = scenario.steps_per_segment
    if L > flow.horizon:
        raise EstimateInvalid(f"steps_per_segment {L} exceeds the flow horizon {flow.horizon}")
    q_ref_all = system.reference_rollout(scenario.start, scenario.controls, L)
    for j, u in enumerate(scenario.controls):
        why = flow.domain_violation(samples.e, samples.d, u)
        if why:
            raise EstimateInvalid(f"segment {j}: {why}")
        push = flow.push(samples.e, samples.d, u, L)
        if not (np.all(np.isfinite(push.e)) and np.all(np.isfinite(push.log_ratio))):
            raise EstimateInvalid(f"segment {j}: the flow model produced non-finite values")
        log_rho = samples.log_rho[None] + push.log_ratio
        yield SegmentPush(j, push.e, samples.d, log_rho, q_ref_all[j * L:(j + 1) * L + 1])
        samples = SampleSet(push.e[-1], samples.d, log_rho[-1])


def weighted_ratio(x: np.ndarray, weights: np.ndarray, q_ref: np.ndarray,
                    obstacles: Sequence[Obstacle], system: TrackingSystem) -> np.ndarray:
    """Eq. 4: sum 1{q_s in O} rho(q_s) / sum rho(q_s) for hull points x (error space)."""
    pos = system.position_from_error(x, q_ref)
    centers, radii = obstacle_arrays(obstacles)
    diff = pos[:, None, :] - centers[None]
    ins = np.einsum("nmk,nmk->nm", diff, diff) < radii**2
    total = weights.sum()
    if not total > 0:
        raise EstimateInvalid("interpolated density vanished inside the hull")
    return (weights @ ins) / total


def _relative_density(log_rho: np.ndarray) -> np.ndarray:
    finite = np.isfinite(log_rho)
    if not finite.any():
        raise EstimateInvalid("all sample densities are zero")
    return np.where(finite, np.exp(log_rho - np.max(log_rho[finite])), 0.0)


class BarycentricEstimator(Estimator):
    """The paper's estimator: Delaunay + barycentric interpolation + uniform hull samples."""

    name = "barycentric"

    def hull_points(self, e, log_rho, rng):
        rho = _relative_density(log_rho)
        tri = Delaunay(e)
        simplices = tri.simplices
        verts = e[simplices]                                  # (S, k+1, k)
        k = e.shape[1]
        vol = np.abs(np.linalg.det(verts[:, 1:] - verts[:, :1])) / math.factorial(k)
        if not vol.sum() > 0:
            raise EstimateInvalid("the pushed samples span no volume (degenerate hull)")
        pick = rng.choice(simplices.shape[0], size=self.hull_samples, p=vol / vol.sum())
        lam = rng.dirichlet(np.ones(k + 1), size=self.hull_samples)
        x = np.einsum("nj,njk->nk", lam, verts[pick])
        return x, np.einsum("nj,nj->n", lam, rho[simplices[pick]])


class NearestEstimator(Estimator):
    """Nearest-neighbour density interpolation, uniform hull points by rejection."""

    name = "nearest"

    def hull_points(self, e, log_rho, rng):
        rho = _relative_density(log_rho)
        # Rejection sampling in a box aligned with the principal axes of the samples: the
        # contracted reachable set is thin and tilted, so an axis-aligned box wastes most draws.
        mean = e.mean(axis=0)
        _, _, axes = np.linalg.svd(e - mean, full_matrices=False)
        local = (e - mean) @ axes.T
        hull = ConvexHull(local)
        a, b = hull.equations[:, :-1], hull.equations[:, -1]
        lo, hi = local.min(axis=0), local.max(axis=0)
        chunks, have = [], 0
        for _ in range(100):
            x = rng.uniform(lo, hi, size=(2 * self.hull_samples, e.shape[1]))
            x = x[np.all(x @ a.T + b <= 1e-12, axis=1)]
            chunks.append(x)
            have += x.shape[0]
            if have >= self.hull_samples:
                break
        else:
            raise EstimateInvalid("could not sample the hull (degenerate reachable set)")
        x = np.concatenate(chunks)[: self.hull_samples]
        _, idx = cKDTree(local).query(x)
        return x @ axes + mean, rho[idx]


class MonteCarloEstimator(Estimator):
    """Samples from the initial distribution, pushed through the same flow model."""

    name = "monte_carlo"

    def initial(self, unc, rng):
        e0, d = unc.sample(self.samples, rng)
        return SampleSet(e0, d, np.zeros(self.samples))

    def hull_points(self, e, log_rho, rng):
        return e, np.ones(e.shape[0])


ESTIMATORS: dict[str, type[Estimator]] = {
    cls.name: cls for cls in (BarycentricEstimator, NearestEstimator, MonteCarloEstimator)}
DEFAULT_ESTIMATOR = "barycentric"


def make_estimator(name: str, **kwargs: Any) -> Estimator:
    """Estimator by name (``barycentric``, ``nearest``, ``monte_carlo``)."""
    try:
        cls = ESTIMATORS[name]
    except KeyError:
        raise ValueError(f"unknown estimator {name!r}; expected one of {sorted(ESTIMATORS)}") from None
    return cls(**kwargs)
