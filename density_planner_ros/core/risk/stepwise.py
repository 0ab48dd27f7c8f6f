"""Estimators that judge each step of the chained push on its own (paper Sec. 3.2).

One loop (:class:`StepwiseEstimator`) pushes samples of the initial support through the
segments, and for every step whose pushed samples may reach an obstacle asks a per-step
term for (estimate, variance) of sum over those obstacles of P_t(O_i). The loop resumes
from a :class:`~density_planner_ros.core.risk.base.PrefixCache` (Algorithm 1 checks many
plans that share a prefix). Terms:

* ``barycentric`` -- the paper's: Delaunay triangulation of the pushed errors, barycentric
  (linear) interpolation of the density, uniform points inside the convex hull,
  density-weighted ratio (Eq. 4);
* ``barycentric_joint`` -- the same over the joint (error, disturbance) samples: each
  sample's own disturbance is a coordinate of the triangulation, so no simplex mixes the
  densities of different disturbances (Delaunay in n + n_d dimensions: 5 for the car, 7 for
  the hovercraft, whose triangulation costs far more);
* ``nearest`` -- the same with nearest-neighbour interpolation (KD-tree) and rejection
  sampling inside the hull: no triangulation, usable in more dimensions;
* ``reach`` -- the worst-case baseline: 1 when the sampled reachable set (the hull of the
  pushed samples of the support and its corners) touches an obstacle at that step, else 0.

``barycentric`` and ``nearest`` interpolate in the error space. The disturbance is uniform
and constant, so a sample's joint density is proportional to its error density given its
own disturbance; mixing neighbours with different disturbances is the marginal in the
interior of the reachable set and may err at its rim. (Measured on the car's rare case,
docs/figures.md, Fig. 5: the joint variant errs higher at the sample counts it can afford, so the
error-space estimator's bias is mostly its linear interpolation's, not the mixing.)
``barycentric_joint`` interpolates in the joint space, where the hull points are uniform
in (error, disturbance) and Eq. 4's ratio integrates the joint density over both.

Their error bars cover the sampling of hull points only (the ratio estimator's delta-method
variance); the interpolation's own bias is not covered, and they follow no trajectories,
so the collision probability is bounded by the risk (a union bound over the steps).
Samples whose errors leave the flow model's domain at a segment's start are dropped
there; the estimated initial mass of the dropped ones (their share of the samples'
initial density) is added to the bounds from that segment on (``reach``, a worst case
over what it can follow, only reports it).
"""
from __future__ import annotations

import math
import time
from abc import abstractmethod
from typing import TYPE_CHECKING

import numpy as np

from density_planner_ros.core.world.geometry import obstacle_arrays
from density_planner_ros.core.model.defaults import DEFAULT_SAMPLES
from density_planner_ros.core.risk.base import (Estimator, PrefixCache, SampleSet,
                                                inflated_radii, propagate, reference_states,
                                                relevant_obstacles, scenario_key)
from density_planner_ros.core.risk.result import (EstimateInvalid, RiskResult, SegmentRisk,
                                                  stepwise_segments, with_point_estimates)
from density_planner_ros.core.world.scenario import RiskScenario
from density_planner_ros.core.model.systems import TrackingSystem
from density_planner_ros.core.model.uncertainty import InitialUncertainty

if TYPE_CHECKING:
    from density_planner_ros.core.density.flow import FlowModel


class StepwiseEstimator(Estimator):
    """The chained loop; subclasses give the initial samples and the per-step term."""

    #: whether the Gaussian tail beyond the support is added to the bounds
    counts_tail = True

    def __init__(self, samples: int = DEFAULT_SAMPLES, seed: int = 0, hull_samples: int = 20_000,
                 **kwargs):
        super().__init__(samples, seed, **kwargs)
        if isinstance(hull_samples, bool) or not (isinstance(hull_samples, int)
                                                  and hull_samples >= 100):
            raise ValueError(f"hull_samples must be an integer >= 100, got {hull_samples!r}")
        self.hull_samples = hull_samples

    def identity(self) -> tuple:
        return super().identity() + (self.hull_samples,)

    def initial(self, unc: InitialUncertainty, rng: np.random.Generator) -> SampleSet:
        """Uniform samples of the bounded initial support with their densities."""
        z = unc.sample_support(self.samples, rng)
        e0, d = unc.split(z)
        return SampleSet(e0, d, unc.log_density(e0, d))

    @abstractmethod
    def step_risk(self, e: np.ndarray, d: np.ndarray, log_rho: np.ndarray, q_ref: np.ndarray,
                  centers: np.ndarray, radii: np.ndarray, system: TrackingSystem,
                  rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(estimate, variance) of sum_i P_t(O_i) over the given obstacles at one step, one
        of each per row of ``radii`` (R, k): the obstacles inflated by the model margin and,
        when there is a margin, as given; all rows from the same samples. ``e`` (n, n_e)
        are the pushed errors, ``d`` (n, n_d) the samples' (constant) disturbances."""

    def _run(self, sc: RiskScenario, flow: FlowModel, result: RiskResult,
             margins: np.ndarray, cache: PrefixCache | None) -> None:
        N, L = sc.segments, sc.steps_per_segment
        base = scenario_key(sc, flow, self) + margins.tobytes() if cache is not None else b""
        k, entry = cache.longest(base, sc.controls) if cache is not None else (0, None)
        if entry is not None:
            samples, w0, rng_state, done = entry
            rng = np.random.default_rng()
            rng.bit_generator.state = rng_state
            done = list(done)
            cache.segments_reused += k
        else:
            rng = np.random.default_rng(self.seed)
            samples, done = self.initial(sc.uncertainty, rng), []
            # initial density of each sample (normalised), for the mass of dropped ones
            w0 = _relative_density(sc.uncertainty.log_density(samples.e, samples.d))
            w0 = w0 / w0.sum()
        system = TrackingSystem(sc.config)
        centers, radii = obstacle_arrays(sc.obstacles)
        radii_all = inflated_radii(radii, margins, N)
        # the bounds use the inflated obstacles, the estimates the obstacles as given
        rows = 2 if np.any(margins > 0) else 1
        pdim = sc.config.position_dim
        t0 = time.perf_counter()
        if k < N:
            for seg in propagate(sc, flow, samples, reference_states(sc), first=k,
                                 drop_outside=True):
                lost = 0.0
                if seg.dropped is not None:
                    lost, w0 = float(w0[seg.dropped].sum()), w0[~seg.dropped]
                per_step, var = np.zeros((rows, L)), np.zeros((rows, L))
                radii_t = radii_all[seg.index]
                if radii.size:
                    mask = relevant_obstacles(seg.e[1:, :, :pdim], seg.q_ref[1:, :pdim],
                                              centers, radii_t)
                    for t in np.flatnonzero(mask.any(axis=1)):
                        idx = np.flatnonzero(mask[t])
                        per_step[:, t], var[:, t] = self.step_risk(
                            seg.e[t + 1], seg.d, seg.log_rho[t + 1], seg.q_ref[t + 1],
                            centers[idx],
                            np.stack([radii_t[t, idx], radii[idx]])[:rows], system, rng)
                if not (np.all(np.isfinite(per_step)) and np.all(np.isfinite(var))):
                    raise EstimateInvalid("non-finite probability", segment=seg.index,
                                          kind="non_finite")
                now = time.perf_counter()
                done.append((per_step, var, now - t0, lost))
                t0 = now
                if cache is not None:
                    cache.segments_computed += 1
                    cache.store(base, sc.controls, seg.index + 1,
                                (SampleSet(seg.e[-1], seg.d, seg.log_rho[-1]), w0,
                                 rng.bit_generator.state, tuple(done)))
        excluded = result.excluded_mass if self.counts_tail else 0.0
        lost = np.cumsum([x[3] for x in done])
        def figures(row: int) -> tuple[list[SegmentRisk], dict[str, float]]:
            """Segments and plan from one radius row (0: inflated, 1: as given)."""
            return stepwise_segments([x[0][row] for x in done], [x[1][row] for x in done],
                                     sc.threshold, self.confidence, excluded,
                                     [x[2] for x in done], lost if self.counts_tail else ())

        segments, plan = figures(0)
        if done and done[0][0].shape[0] > 1:      # point estimates on the obstacles as given
            segments, plan = with_point_estimates((segments, plan), figures(1))
        result.segments = segments
        result.std_error = plan["std_error"]
        result.total_risk_upper_value = plan["total_risk_upper"]
        result.collision_probability = plan["collision_probability"]
        result.collision_probability_upper_value = plan["collision_probability_upper"]
        result.unknown_mass = float(lost[-1]) if len(lost) else 0.0
        result.samples_used = self.samples


def _relative_density(log_rho: np.ndarray) -> np.ndarray:
    finite = np.isfinite(log_rho)
    if not finite.any():
        raise EstimateInvalid("all sample densities are zero", kind="degenerate")
    return np.where(finite, np.exp(log_rho - np.max(log_rho[finite])), 0.0)


def ratio_estimate(pos: np.ndarray, weights: np.ndarray, centers: np.ndarray,
                   radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 4 summed over obstacles: sum_s w_s k_s / sum_s w_s, with k_s the number of
    obstacles containing hull point s, and the delta-method variance of that ratio; one
    of each per row of ``radii`` (R, k)."""
    diff = pos[:, None, :] - centers[None]
    d2 = np.einsum("nmk,nmk->nm", diff, diff)
    k = (d2[None] < np.atleast_2d(radii)[:, None, :] ** 2).sum(axis=2)      # (R, n)
    total = float(weights.sum())
    if not total > 0:
        raise EstimateInvalid("interpolated density vanished inside the hull", kind="degenerate")
    est = (k @ weights) / total
    var = np.sum((weights[None] * (k - est[:, None])) ** 2, axis=1) / total**2
    return est, var


class InterpolationEstimator(StepwiseEstimator):
    """Hull points with interpolated densities, then the Eq. 4 ratio."""

    bound_method = ("one-sided normal bound on the hull-point sampling of Eq. 4 (the "
                    "interpolation's bias is not covered) + the excluded tail mass; collision "
                    "probability bounded by the risk (union bound); obstacles inflated by the "
                    "flow model's calibrated error")

    @abstractmethod
    def hull_points(self, e: np.ndarray, log_rho: np.ndarray, rng: np.random.Generator
                    ) -> tuple[np.ndarray, np.ndarray]:
        """Points of the hull of ``e`` (uniform in its volume) with their interpolated
        density weights."""

    #: whether the hull is taken over (error, disturbance) rather than the errors alone
    joint = False

    def step_risk(self, e, d, log_rho, q_ref, centers, radii, system, rng):
        if not self.joint:
            x, w = self.hull_points(e, log_rho, rng)
            return ratio_estimate(system.position_from_error(x, q_ref), w, centers, radii)
        # a disturbance coordinate that does not vary would leave the hull without volume;
        # the rest is scaled to unit spread: Delaunay's empty-sphere rule is metric, and
        # errors of millimetres beside disturbances of tenths would give slivers
        d = d[:, np.ptp(d, axis=0) > 0]
        z = np.concatenate([e, d], axis=1)
        mean, scale = z.mean(axis=0), z.std(axis=0)
        scale[scale == 0] = 1.0
        x, w = self.hull_points((z - mean) / scale, log_rho, rng)
        x = x[:, :e.shape[1]] * scale[:e.shape[1]] + mean[:e.shape[1]]
        return ratio_estimate(system.position_from_error(x, q_ref), w, centers, radii)


class BarycentricEstimator(InterpolationEstimator):
    """The paper's estimator: Delaunay + barycentric interpolation + uniform hull samples."""

    name = "barycentric"

    def hull_points(self, e, log_rho, rng):
        # local: scipy.spatial (about 0.1 s of CPU; the default estimator does not need it)
        from scipy.spatial import Delaunay
        rho = _relative_density(log_rho)
        tri = Delaunay(e)
        simplices = tri.simplices
        verts = e[simplices]                                  # (S, k+1, k)
        k = e.shape[1]
        vol = np.abs(np.linalg.det(verts[:, 1:] - verts[:, :1])) / math.factorial(k)
        if not vol.sum() > 0:
            raise EstimateInvalid("the pushed samples span no volume (degenerate hull)",
                                  kind="degenerate")
        pick = rng.choice(simplices.shape[0], size=self.hull_samples, p=vol / vol.sum())
        lam = rng.dirichlet(np.ones(k + 1), size=self.hull_samples)
        x = np.einsum("nj,njk->nk", lam, verts[pick])
        return x, np.einsum("nj,nj->n", lam, rho[simplices[pick]])


class JointBarycentricEstimator(BarycentricEstimator):
    """The paper's estimator over the joint (error, disturbance) samples.

    The paper triangulates the pushed states; with a constant disturbance per sample the
    state alone is not Markov, and neighbours of different disturbances carry densities of
    different conditionals. Triangulating (error, disturbance) interpolates the joint density
    the samples carry, at the price of a Delaunay triangulation in n + n_d dimensions.
    """

    name = "barycentric_joint"
    joint = True


class NearestEstimator(InterpolationEstimator):
    """Nearest-neighbour density interpolation, uniform hull points by rejection."""

    name = "nearest"

    def hull_points(self, e, log_rho, rng):
        # local: scipy.spatial (about 0.1 s of CPU; the default estimator does not need it)
        from scipy.spatial import ConvexHull, cKDTree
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
            raise EstimateInvalid("could not sample the hull (degenerate reachable set)",
                                  kind="degenerate")
        x = np.concatenate(chunks)[: self.hull_samples]
        _, idx = cKDTree(local).query(x)
        return x @ axes + mean, rho[idx]


class ReachEstimator(StepwiseEstimator):
    """The worst-case ``reach`` baseline: density-free, a step counts 1 when touched.

    A step is unsafe if the sampled reachable set -- the convex hull of the world
    positions of the pushed samples (uniform samples of the bounded initial support plus
    its corners, through the same learned flow map) -- touches an (inflated) obstacle.
    Touching is decided exactly for that hull: a sample inside the obstacle, the centre
    inside the hull, or the distance from the centre to the hull (its projection, by
    non-negative least squares over the hull's vertices) below the radius. With threshold
    0 any contact is unsafe: the paper's "traditional reachability-based planning".
    """

    name = "reach"
    counts_tail = False
    bound_method = ("deterministic worst case over the truncated support: the count of steps "
                    "whose sampled hull touches an inflated obstacle (no tail, no density)")

    def initial(self, unc, rng):
        z = unc.sample_support(self.samples, rng, corners=True)
        e0, d = unc.split(z)
        return SampleSet(e0, d, np.zeros(len(e0)))

    @staticmethod
    def touches(points: np.ndarray, center: np.ndarray, radius: float) -> bool:
        """Whether conv(points) comes closer than ``radius`` to ``center``."""
        # local: scipy.optimize (only the NNLS fit needs it), scipy.spatial (as above)
        from scipy.optimize import nnls
        from scipy.spatial import ConvexHull
        if np.min(np.einsum("nk,nk->n", points - center, points - center)) < radius ** 2:
            return True
        hull = ConvexHull(points)
        if np.all(hull.equations[:, :-1] @ center + hull.equations[:, -1] <= 1e-12):
            return True
        v = points[hull.vertices]
        w = 1e3   # weight of the sum-to-one row: the projection is exact to ~1e-6
        lam, _ = nnls(np.vstack([v.T, np.full(len(v), w)]), np.concatenate([center, [w]]))
        return float(np.linalg.norm(v.T @ lam - center)) < radius

    def step_risk(self, e, d, log_rho, q_ref, centers, radii, system, rng):
        pos = system.position_from_error(e, q_ref)
        hit = [any(self.touches(pos, c, r) for c, r in zip(centers, row)) for row in radii]
        return np.asarray(hit, dtype=float), np.zeros(len(hit))
