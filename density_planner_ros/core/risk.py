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
from itertools import product
from typing import TYPE_CHECKING, Any, Callable, Iterator, Sequence

import numpy as np
from scipy.special import ndtr, ndtri
from scipy.stats import qmc
from scipy.spatial import ConvexHull, Delaunay, QhullError, cKDTree

from density_planner_ros.core.geometry import Obstacle, obstacle_arrays
from density_planner_ros.core.scenario import RiskScenario
from density_planner_ros.core.systems import TrackingSystem
from density_planner_ros.core.uncertainty import InitialUncertainty

if TYPE_CHECKING:  # flow.py loads torch; the replanner and nodes import this module without it
    from density_planner_ros.core.flow import FlowModel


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
    """One risk estimator: ``samples`` initial samples, seeded, selected by ``name``."""

    name: str = ""

    def __init__(self, samples: int = 1000, seed: int = 0):
        if not (isinstance(samples, int) and samples >= 10):
            raise ValueError(f"samples must be an integer >= 10, got {samples!r}")
        self.samples = samples
        self.seed = seed

    def estimate(self, scenario: RiskScenario, flow: FlowModel) -> RiskResult:
        """Risk of every segment of ``scenario`` (never raises for numerical trouble)."""
        return guarded_estimate(RiskResult(self.name, flow.name, self.samples,
                                           scenario.threshold),
                                lambda result: self._run(scenario, flow, result))

    @abstractmethod
    def _run(self, scenario: RiskScenario, flow: FlowModel, result: RiskResult) -> None:
        """Append one :class:`SegmentRisk` per segment to ``result``; raise on trouble."""


def guarded_estimate(result: RiskResult, run: Callable[[RiskResult], None]) -> RiskResult:
    """Fill ``result`` with ``run`` and time it; numerical trouble (an invalid estimate, a
    degenerate hull, overflow) makes it invalid with a one-line reason instead of raising."""
    t_start = time.perf_counter()
    try:
        run(result)
    except (EstimateInvalid, QhullError, FloatingPointError, ValueError) as exc:
        result.valid = False
        result.reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    result.compute_time_s = time.perf_counter() - t_start
    return result


class StepwiseEstimator(Estimator):
    """Shared chaining loop; subclasses turn one step's pushed samples into hull points."""

    def __init__(self, samples: int = 1000, seed: int = 0, hull_samples: int = 20_000):
        super().__init__(samples, seed)
        if not (isinstance(hull_samples, int) and hull_samples >= 100):
            raise ValueError(f"hull_samples must be an integer >= 100, got {hull_samples!r}")
        self.hull_samples = hull_samples

    def initial(self, unc: InitialUncertainty, rng: np.random.Generator) -> SampleSet:
        """Uniform samples of the bounded initial support with their densities."""
        z = unc.sample_support(self.samples, rng)
        e0, d = unc.split(z)
        return SampleSet(e0, d, unc.log_density(e0, d))

    @abstractmethod
    def hull_points(self, e: np.ndarray, log_rho: np.ndarray, rng: np.random.Generator
                    ) -> tuple[np.ndarray, np.ndarray]:
        """Points q_s of one step's reachable set (error space) with their density weights."""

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
    """Samples pushed through one segment: e (K, n, de), log_rho (K, n), q_ref (K, n_state)
    at the steps ``steps`` (K = L+1 rows for steps 0..L unless fewer were asked for)."""

    index: int
    e: np.ndarray
    d: np.ndarray
    log_rho: np.ndarray | None
    q_ref: np.ndarray
    steps: np.ndarray


def reference_states(scenario: RiskScenario) -> np.ndarray:
    """The plan's reference states, (N*L+1, n)."""
    return TrackingSystem(scenario.config).reference_rollout(
        scenario.start, scenario.controls, scenario.steps_per_segment)


def propagate(scenario: RiskScenario, flow: FlowModel, samples: SampleSet,
              q_ref_all: np.ndarray | None = None,
              at: Sequence[np.ndarray] | None = None) -> Iterator[SegmentPush]:
    """Chain the segments: the pushed samples at the end of segment j start segment j+1.

    ``q_ref_all`` (from :func:`reference_states`) saves recomputing the reference when the
    same plan is pushed several times. ``at`` (one array of steps in 1..L per segment)
    asks only for the errors at those steps (and the segment end, for chaining), without
    densities: for a caller that needs a few steps of many samples this is the cheap path
    (:meth:`FlowModel.push_at`); the pushes then carry ``log_rho=None``.
    """
    L = scenario.steps_per_segment
    if L > flow.horizon:
        raise EstimateInvalid(f"steps_per_segment {L} exceeds the flow horizon {flow.horizon}")
    if q_ref_all is None:
        q_ref_all = reference_states(scenario)
    for j, u in enumerate(scenario.controls):
        why = flow.domain_violation(samples.e, samples.d, u)
        if why:
            raise EstimateInvalid(f"segment {j}: {why}")
        if at is None:
            steps = np.arange(L + 1)
            push = flow.push(samples.e, samples.d, u, L)
            e, log_rho = push.e, samples.log_rho[None] + push.log_ratio
            finite = np.all(np.isfinite(e)) and np.all(np.isfinite(log_rho))
        else:
            steps = np.union1d(np.asarray(at[j], dtype=np.int64), [L])
            e, log_rho = flow.push_at(samples.e, samples.d, u, steps), None
            finite = np.all(np.isfinite(e))
        if not finite:
            raise EstimateInvalid(f"segment {j}: the flow model produced non-finite values")
        yield SegmentPush(j, e, samples.d, log_rho, q_ref_all[j * L + steps], steps)
        samples = SampleSet(e[-1], samples.d,
                            samples.log_rho if log_rho is None else log_rho[-1])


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


class BarycentricEstimator(StepwiseEstimator):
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


class NearestEstimator(StepwiseEstimator):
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


class MonteCarloEstimator(StepwiseEstimator):
    """Samples from the initial distribution, pushed through the same flow model."""

    name = "monte_carlo"

    def initial(self, unc, rng):
        e0, d = unc.sample(self.samples, rng)
        return SampleSet(e0, d, np.zeros(self.samples))

    def hull_points(self, e, log_rho, rng):
        return e, np.ones(e.shape[0])


class ImportanceEstimator(Estimator):
    """Adaptive importance sampling over the bounded initial support (the fast default).

    P_t(O) = integral over the initial support of 1{Phi_t(z) in O} rho_0(z) dz: the
    collision probability is an integral in the *initial* coordinates, carried there
    by the learned flow map (Liouville's mass conservation makes the learned density
    of the pushed states and rho_0 of their origins agree). Rare collisions come from
    a small corner of the support, which uniform or plain Monte Carlo samples rarely
    visit, so the samples are sent there (cross-entropy style):

    1. pilot: uniform samples of the support plus its 2^D corners (the hull of random
       samples misses the support's faces, where rare-event mass sits), pushed through
       the whole plan;
    2. refinement rounds: for each (segment, obstacle) pair the hits (or, while there
       are too few, the samples that came closest) span a box, widened by a margin, from
       which the next round draws;
    3. estimate: fresh samples from a mixture of a defensive uniform share and, per
       pair, a product of truncated normals fitted to its hits weighted by rho_0 / q (a
       cross-entropy step towards the zero-variance proposal rho_0 1{hit} / P; pairs with
       too few hits keep boxes around their closest samples), weighted by rho_0 / q. The
       hit region of a rare collision sits in a corner of the support, where a box of the
       hits is mostly empty and rho_0 varies by orders of magnitude inside it; the fitted
       product follows rho_0 there, so the hits' weights vary little. The proposal depends only on earlier rounds, so the
       estimate is unbiased for the flow model; the uniform share bounds every weight.
       An obstacle no sample can reach gets exactly zero.

    Cost: a few batched pushes of ``samples`` rows in all through the all-steps network
    and vectorised collision tests; no triangulation, so any dimension works.
    """

    name = "importance"
    #: budget shares: pilot (uniform), refinement rounds; the rest is the estimate
    PILOT, ROUNDS = 0.2, (0.15, 0.15)
    #: uniform share of the final proposal (bounds every weight by 1 / DEFENSIVE)
    DEFENSIVE = 0.1
    #: widenings of the elite boxes, in units of the pilot spacing N^(-1/D): the refinement
    #: rounds use the first; the final proposal mixes all (a wider box catches the hits
    #: just outside the tight one, which would otherwise carry the large uniform weights)
    MARGINS = (0.25, 0.75)
    #: the pilot and each refinement round use at most this many samples; a larger
    #: budget goes to the estimate itself
    MAX_PROPOSAL_SAMPLES = 20_000
    #: samples per batch of the final estimate
    CHUNK = 16_384
    #: spread of a fitted component, in units of its weighted hits' standard deviation
    INFLATE = 1.5

    def __init__(self, samples: int = 1000, seed: int = 0, elite: int = 10):
        super().__init__(samples, seed)
        if not (isinstance(elite, int) and elite >= 1):
            raise ValueError("elite must be a positive integer")
        self.elite = elite

    def _run(self, scenario: RiskScenario, flow: FlowModel, result: RiskResult) -> None:
        rng = np.random.default_rng(self.seed)
        unc = scenario.uncertainty
        lo, hi = unc.support_box()
        D = lo.size
        width = hi - lo
        L, N = scenario.steps_per_segment, scenario.segments
        centers, radii = obstacle_arrays(scenario.obstacles)
        pdim = scenario.config.position_dim
        system = TrackingSystem(scenario.config)
        t0 = time.perf_counter()
        q_ref_all = reference_states(scenario)

        # (segment, step, obstacle) triples the samples may reach; set by the pilot with the
        # prefilter of the other estimators widened by 20%, then only these are evaluated
        active = np.ones((N, L, radii.size), dtype=bool)

        def segment_pushes(u: np.ndarray, pilot: bool = False):
            """(push, active steps k (step k+1), positions (K, n, p) there) per segment."""
            e0, d = unc.split(lo + width * u)
            wanted = None if pilot else [1 + np.flatnonzero(a.any(axis=1)) for a in active]
            # after the pilot, segments past the last reachable obstacle are not pushed
            last = N - 1 if pilot else max((j for j in range(N) if active[j].any()), default=-1)
            if last < 0:
                return
            for seg in propagate(scenario, flow, SampleSet(e0, d, np.zeros(u.shape[0])),
                                 q_ref_all, at=wanted):
                steps = np.flatnonzero(active[seg.index].any(axis=1))
                rows = np.searchsorted(seg.steps, 1 + steps)
                pos = system.position_from_error(
                    seg.e[rows].astype(np.float32),
                    seg.q_ref[rows, None, :].astype(np.float32))[..., :pdim]
                yield seg, steps, pos
                if seg.index == last:
                    return

        def clearances(u: np.ndarray, pilot: bool = False) -> np.ndarray:
            """(n, N, M) least signed distance of each sample to each obstacle per segment."""
            out = np.full((u.shape[0], N, radii.size), np.inf)
            if radii.size == 0 or u.shape[0] == 0:
                return out
            for seg, steps, pos in segment_pushes(u, pilot):
                diff = pos[:, :, None, :] - centers                       # (S, n, M, p)
                dist = np.sqrt(np.einsum("tnmk,tnmk->tnm", diff, diff)) - radii
                dist = np.where(active[seg.index, steps][:, None, :], dist, np.inf)
                out[:, seg.index] = dist.min(axis=0, initial=np.inf)
                if pilot:
                    active[seg.index] = relevant_obstacles(
                        1.2 * seg.e[1:, :, :pdim], seg.q_ref[1:, :pdim], centers, radii)
            return out

        n_pilot = min(int(round(self.PILOT * self.samples)), self.MAX_PROPOSAL_SAMPLES)
        n_rounds = [min(int(round(f * self.samples)), self.MAX_PROPOSAL_SAMPLES)
                    for f in self.ROUNDS]
        n_final = self.samples - n_pilot - sum(n_rounds)
        spacing = max(n_pilot, 1) ** (-1.0 / D)
        margin = self.MARGINS[0] * spacing
        corners = np.array(list(product((0.0, 1.0), repeat=D))) if D <= 12 else np.zeros((0, D))
        seen_u = np.concatenate([rng.uniform(size=(n_pilot, D)), corners])
        seen_c = clearances(seen_u, pilot=True)                                # (n, N, M)
        no_boxes = np.zeros((0, D))                      # a box mixture without boxes: uniform
        stages = [(seen_u.shape[0], _BoxMixture(no_boxes, no_boxes))]
        for n_r in n_rounds:
            boxes = _BoxMixture(*self._elite_boxes(seen_u, seen_c, margin))
            u = boxes.draw(n_r, rng)
            stages.append((n_r, boxes))
            seen_u = np.concatenate([seen_u, u])
            seen_c = np.concatenate([seen_c, clearances(u)])

        def p_unit(u: np.ndarray) -> np.ndarray:
            """rho_0 in the unit-cube coordinates u of the support."""
            e0, d = unc.split(lo + width * u)
            return np.exp(unc.log_density(e0, d)) * np.prod(width)

        # the seen samples as draws of the deterministic mixture of all stages' proposals
        q_seen = sum(n * b.pdf(seen_u) for n, b in stages) / sum(n for n, _ in stages)
        seen_w = p_unit(seen_u) / q_seen
        components = self._final_components(seen_u, seen_c, seen_w, spacing)
        share = self.DEFENSIVE if components else 1.0
        shares = np.array([share] + [(1 - share) / max(len(components), 1)] * len(components))
        # randomised quasi-Monte Carlo: a scrambled Sobol point picks the component (first
        # coordinate, stratified by share), a box of a box mixture (second) and the position
        # inside it (the others)
        m = max(int(np.ceil(np.log2(max(n_final, 2)))), 1)
        sob = qmc.Sobol(D + 2, scramble=True, seed=rng).random_base2(m)[:n_final]
        which = np.searchsorted(np.cumsum(shares)[:-1], sob[:, 0], side="right")
        u_all = sob[:, 2:].copy()
        for k, comp in enumerate(components, start=1):
            sel = which == k
            u_all[sel] = comp.place(sob[sel, 1], sob[sel, 2:])
        q = np.full(n_final, share)
        for sh, comp in zip(shares[1:], components):
            q += sh * comp.pdf(u_all)
        w = p_unit(u_all) / q
        per_step = np.zeros((N, L))
        if radii.size:
            r2 = (radii**2).astype(np.float32)
            w32 = w.astype(np.float32)
            c32 = centers.astype(np.float32)
            # in chunks: a chunk's pushed states stay in cache instead of streaming
            # (n, L, de) arrays of 10^5+ samples through memory several times
            for s in range(0, u_all.shape[0], self.CHUNK):
                for seg, steps, pos in segment_pushes(u_all[s:s + self.CHUNK]):
                    diff = pos[:, :, None, :] - c32                        # (S, n, M, p)
                    hit = ((np.einsum("tnmk,tnmk->tnm", diff, diff) < r2)
                           & active[seg.index, steps][:, None, :])
                    per_step[seg.index, steps] += np.einsum(
                        "n,tnm->t", w32[s:s + self.CHUNK], hit.astype(np.float32))
            per_step /= n_final
        now = time.perf_counter()
        for j in range(N):
            risk = float(per_step[j].sum())
            if not np.isfinite(risk):
                raise EstimateInvalid(f"segment {j}: non-finite probability")
            result.segments.append(SegmentRisk(j, risk, per_step[j].copy(),
                                               risk <= scenario.threshold, (now - t0) / N))

    def _final_components(self, u: np.ndarray, clear: np.ndarray, weight: np.ndarray,
                          spacing: float) -> list["_BoxMixture | _TruncatedNormal"]:
        """The final proposal's components besides the defensive uniform share.

        A (segment, obstacle) pair with at least ``elite`` hits gets a product of truncated
        normals with the mean and ``INFLATE`` x the spread of its hits weighted by rho_0 / q
        (a cross-entropy step towards the zero-variance proposal rho_0 1{hit} / P: it puts
        the samples where the density is, inside the hit region, so the weights of the hits
        vary little); the pairs with fewer hits share the box mixtures around their closest
        samples at each widening of ``MARGINS``.
        """
        fitted, weak = [], np.zeros(clear.shape[1:], dtype=bool)
        for j, i, c in _reached_pairs(clear):
            hit = c < 0
            if hit.sum() < self.elite or not weight[hit].sum() > 0:
                weak[j, i] = True
                continue
            wts = weight[hit] / weight[hit].sum()
            mean = wts @ u[hit]
            dev = u[hit] - mean
            sd = np.sqrt(wts @ dev**2)
            fitted.append(_TruncatedNormal(mean, np.maximum(self.INFLATE * sd,
                                                            self.MARGINS[0] * spacing)))
        boxes = []
        if weak.any():
            masked = np.where(weak[None], clear, np.inf)
            boxes = [_BoxMixture(*self._elite_boxes(u, masked, f * spacing)) for f in self.MARGINS]
        return fitted + boxes

    def _elite_boxes(self, u: np.ndarray, clear: np.ndarray, margin: float
                     ) -> tuple[np.ndarray, np.ndarray]:
        """One box per (segment, obstacle) the samples may reach: the bounding box of its
        hits, or of the ``elite`` closest samples while there are fewer hits, widened."""
        los, his = [], []
        for _, _, c in _reached_pairs(clear):
            hit = c < 0
            elite = u[hit] if hit.sum() >= self.elite else u[np.argsort(c)[:self.elite]]
            los.append(np.clip(elite.min(axis=0) - margin, 0, 1))
            his.append(np.clip(elite.max(axis=0) + margin, 0, 1))
        if not los:
            return np.zeros((0, u.shape[1])), np.zeros((0, u.shape[1]))
        return np.array(los), np.array(his)


def _reached_pairs(clear: np.ndarray) -> Iterator[tuple[int, int, np.ndarray]]:
    """(segment j, obstacle i, clearances of every sample) of the pairs some sample may
    reach: ``clear`` (n, N, M) is +inf where the pair was filtered out as unreachable."""
    for j in range(clear.shape[1]):
        for i in range(clear.shape[2]):
            c = clear[:, j, i]
            if np.isfinite(c).any():
                yield j, i, c


@dataclass(frozen=True)
class _BoxMixture:
    """Equal-weight mixture of uniform boxes [lo_k, hi_k] in the unit cube."""

    lo: np.ndarray
    hi: np.ndarray

    def draw(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n random points (uniform over the cube when there are no boxes)."""
        if self.lo.shape[0] == 0:
            return rng.uniform(size=(n, self.lo.shape[1]))
        k = rng.integers(0, self.lo.shape[0], size=n)
        return rng.uniform(self.lo[k], self.hi[k])

    def place(self, pick: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Points from unit-cube points: ``pick`` in [0, 1) chooses the box, ``s`` the spot."""
        k = np.minimum((pick * self.lo.shape[0]).astype(int), self.lo.shape[0] - 1)
        return self.lo[k] + (self.hi[k] - self.lo[k]) * s

    def pdf(self, u: np.ndarray) -> np.ndarray:
        if self.lo.shape[0] == 0:
            return np.ones(u.shape[0])
        inb = np.all((u[:, None, :] >= self.lo) & (u[:, None, :] <= self.hi), axis=2)
        return (inb / np.prod(self.hi - self.lo, axis=1)).mean(axis=1)


@dataclass(frozen=True)
class _TruncatedNormal:
    """Product of normals N(mean_k, sd_k^2) truncated to [0, 1], one per coordinate."""

    mean: np.ndarray
    sd: np.ndarray

    def _cdf_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return ndtr(-self.mean / self.sd), ndtr((1 - self.mean) / self.sd)

    def place(self, pick: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Points from unit-cube points ``s`` by the inverse CDF (``pick`` unused)."""
        a, b = self._cdf_bounds()
        return np.clip(self.mean + self.sd * ndtri(a + (b - a) * s), 0.0, 1.0)

    def pdf(self, u: np.ndarray) -> np.ndarray:
        a, b = self._cdf_bounds()
        z = (u - self.mean) / self.sd
        return np.exp(np.sum(-0.5 * z**2 - np.log(self.sd * (b - a)), axis=1)
                      - 0.5 * self.mean.size * math.log(2 * math.pi))


ESTIMATORS: dict[str, type[Estimator]] = {
    cls.name: cls for cls in (BarycentricEstimator, NearestEstimator, MonteCarloEstimator,
                                ImportanceEstimator)}
DEFAULT_ESTIMATOR = "importance"


def make_estimator(name: str, **kwargs: Any) -> Estimator:
    """Estimator by name (``barycentric``, ``nearest``, ``monte_carlo``)."""
    try:
        cls = ESTIMATORS[name]
    except KeyError:
        raise ValueError(f"unknown estimator {name!r}; expected one of {sorted(ESTIMATORS)}") from None
    return cls(**kwargs)
