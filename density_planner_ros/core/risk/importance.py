"""Estimators whose samples are whole trajectories: importance sampling and Monte Carlo.

P_t(O) = integral over the initial support of 1{Phi_t(z) in O} rho_0(z) dz: a collision
probability is an integral in the *initial* coordinates, carried there by the learned flow
map Phi. By Liouville's equation the learned density of the pushed states is rho_0 of
their origins divided by the flow's volume change, so weighting each trajectory by
rho_0 / q at its origin (q: the density it was drawn from) is the same density risk the
paper integrates over the reachable set (Eq. 4), without interpolating it. Each sample
is a trajectory, so the same weighted draws give the Eq. 3 risk, the probability of
touching an obstacle at some step, and their standard errors
(:class:`~density_planner_ros.core.risk.result.WeightedTally`).

Both work in the unit cube of the support box, and both evaluate only the (segment,
step, obstacle) triples the samples can reach (a pre-filter on each step's reach
radius), so an obstacle out of reach costs next to nothing.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from itertools import product
from typing import TYPE_CHECKING, Iterator

import numpy as np
from scipy.special import ndtr, ndtri

from density_planner_ros.core.geometry import obstacle_arrays
from density_planner_ros.core.risk.base import (Estimator, PrefixCache, SampleSet,
                                                inflated_radii, propagate, reach_radius,
                                                reference_states)
from density_planner_ros.core.risk.result import (EstimateInvalid, RiskResult, WeightedTally,
                                                  upper_bound)
from density_planner_ros.core.scenario import RiskScenario
from density_planner_ros.core.systems import TrackingSystem

if TYPE_CHECKING:
    from density_planner_ros.core.flow import FlowModel


class PlanGeometry:
    """One plan, its obstacles (inflated per step by the model margin) and a flow model:
    pushes unit-cube samples through the plan and tests them against the obstacles.

    ``active`` (N, L, M) marks the (segment, step, obstacle) triples that are evaluated;
    :meth:`set_reach` sets it from samples, and segments past the last active one are not
    pushed.
    """

    def __init__(self, scenario: RiskScenario, flow: FlowModel, margins: np.ndarray):
        self.sc, self.flow = scenario, flow
        self.unc = scenario.uncertainty
        self.N, self.L = scenario.segments, scenario.steps_per_segment
        self.centers, radii = obstacle_arrays(scenario.obstacles)
        self.r = inflated_radii(radii, margins, self.N)          # (N, L, M)
        self.r2 = (self.r**2).astype(np.float32)
        self.M = radii.size
        self.pdim = scenario.config.position_dim
        self.system = TrackingSystem(scenario.config)
        self.q_ref = reference_states(scenario)
        self.active = np.ones((self.N, self.L, self.M), dtype=bool)

    def _pushes(self, u: np.ndarray, all_steps: bool = False):
        """(segment index, steps (1-based, sorted), positions (S, n, p) float32) per pushed
        segment: all steps with ``all_steps``, else the active ones."""
        e0, d = self.unc.from_unit(u)
        if all_steps:
            wanted = [np.arange(1, self.L + 1)] * self.N
            last = self.N - 1
        else:
            any_t = self.active.any(axis=2)                      # (N, L)
            wanted = [1 + np.flatnonzero(a) for a in any_t]
            last = max((j for j in range(self.N) if any_t[j].any()), default=-1)
            if last < 0:
                return
        for seg in propagate(self.sc, self.flow, SampleSet(e0, d, np.zeros(u.shape[0])),
                             self.q_ref, at=wanted):
            steps = wanted[seg.index]
            rows = np.searchsorted(seg.steps, steps)
            pos = self.system.position_from_error(
                seg.e[rows].astype(np.float32), seg.q_ref[rows, None, :].astype(np.float32)
            )[..., :self.pdim]
            yield seg, steps, pos
            if seg.index == last:
                return

    def set_reach(self, u: np.ndarray, widen: float) -> None:
        """Activate the triples the hull of these samples' pushes, its reach radius widened
        by ``widen``, may touch (the others have probability 0 for these samples)."""
        self.active[:] = False
        if self.M == 0:
            return
        for seg, steps, _ in self._pushes(u, all_steps=True):
            rows = np.searchsorted(seg.steps, steps)
            reach = widen * reach_radius(seg.e[rows, :, :self.pdim].astype(np.float64))
            gap = np.linalg.norm(seg.q_ref[rows, None, :self.pdim] - self.centers[None],
                                 axis=-1) - self.r[seg.index]
            self.active[seg.index] = gap < reach[:, None]

    def _distances(self, seg_index: int, steps: np.ndarray, pos: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
        """(obstacle indices, squared distances (S, n, m) to them) for the active ones."""
        act = self.active[seg_index][steps - 1]                   # (S, M)
        cols = np.flatnonzero(act.any(axis=0))
        diff = pos[:, :, None, :] - self.centers[cols].astype(np.float32)
        return cols, np.einsum("tnmk,tnmk->tnm", diff, diff)

    def clearances(self, u: np.ndarray) -> np.ndarray:
        """(n, N, M) least signed distance of each sample to each (inflated) obstacle per
        segment over the active steps; +inf where no step of the pair is active."""
        out = np.full((u.shape[0], self.N, self.M), np.inf)
        if self.M == 0 or u.shape[0] == 0:
            return out
        for seg, steps, pos in self._pushes(u):
            cols, d2 = self._distances(seg.index, steps, pos)
            if cols.size == 0:
                continue
            act = self.active[seg.index][steps - 1][:, cols]      # (S, m)
            dist = np.sqrt(d2) - self.r[seg.index][steps - 1][:, cols][:, None, :]
            dist = np.where(act[:, None, :], dist, np.inf)
            out[:, seg.index, cols] = dist.min(axis=0)
        return out

    def hits(self, u: np.ndarray) -> np.ndarray:
        """(n, N, L) number of (inflated) obstacles each sample is inside, per step."""
        out = np.zeros((u.shape[0], self.N, self.L), dtype=np.float32)
        if self.M == 0:
            return out
        for seg, steps, pos in self._pushes(u):
            cols, d2 = self._distances(seg.index, steps, pos)
            if cols.size == 0:
                continue
            act = self.active[seg.index][steps - 1][:, cols]
            inside = (d2 < self.r2[seg.index][steps - 1][:, cols][:, None, :]) & act[:, None, :]
            out[:, seg.index, steps - 1] = inside.sum(axis=2).T
        return out


class TrajectoryEstimator(Estimator):
    """Shared end of the trajectory estimators: tally weighted hits, fill the result."""

    #: samples per batch of the estimate (a chunk's pushed states stay in cache)
    CHUNK = 16_384

    def _tally(self, geo: PlanGeometry, draws: Iterator[tuple[np.ndarray, np.ndarray]],
               tally: WeightedTally) -> None:
        for u, w in draws:
            for s in range(0, u.shape[0], self.CHUNK):
                tally.add(w[s:s + self.CHUNK].astype(np.float64),
                          geo.hits(u[s:s + self.CHUNK]).astype(np.float64))

    def _fill(self, sc: RiskScenario, result: RiskResult, tally: WeightedTally,
              t0: float) -> None:
        elapsed = (time.perf_counter() - t0) / max(sc.segments, 1)
        segments, plan = tally.segments_out(sc.threshold, self.confidence,
                                            result.excluded_mass, [elapsed] * sc.segments)
        for s in segments:
            if not (math.isfinite(s.risk) and math.isfinite(s.prefix_upper)):
                raise EstimateInvalid("non-finite probability", segment=s.index,
                                      kind="non_finite")
        result.segments = segments
        result.std_error = plan["std_error"]
        result.total_risk_upper_value = plan["total_risk_upper"]
        result.collision_probability = plan["collision_probability"]
        result.collision_probability_upper_value = plan["collision_probability_upper"]
        result.samples_used = tally.n


class MonteCarloEstimator(TrajectoryEstimator):
    """Samples of the initial distribution itself through the flow model: the fraction
    inside each obstacle (weights 1)."""

    name = "monte_carlo"
    bound_method = ("one-sided normal bound on the sample mean (at least the Poisson bound "
                    "of the colliding samples) + the excluded tail mass; obstacles inflated "
                    "by the flow model's calibrated error")

    def _run(self, sc: RiskScenario, flow: FlowModel, result: RiskResult,
             margins: np.ndarray, cache: PrefixCache | None) -> None:
        t0 = time.perf_counter()
        rng = np.random.default_rng(self.seed)
        geo = PlanGeometry(sc, flow, margins)
        u = sc.uncertainty.sample_unit(self.samples, rng)
        geo.set_reach(u, 1.0)     # exact for these samples: only they are counted
        tally = WeightedTally(sc.segments, sc.steps_per_segment)
        self._tally(geo, iter([(u, np.ones(u.shape[0]))]), tally)
        self._fill(sc, result, tally, t0)


class ImportanceEstimator(TrajectoryEstimator):
    """Adaptive importance sampling over the bounded initial support (the fast default).

    Rare collisions come from a small corner of the support, which uniform or plain Monte
    Carlo samples rarely visit, so the samples are sent there (cross-entropy style):

    1. pilot: uniform samples of the support plus its 2^D corners (the hull of random
       samples misses the support's faces), pushed through the whole plan; it fixes the
       (segment, step, obstacle) triples in reach (the reach radius widened by 20 %);
    2. refinement rounds: in the first, for each reachable (segment, obstacle) pair the
       hits (or, while there are too few, the samples that came closest) span a box,
       widened by a margin, from which the round draws; the second draws from the
       components fitted to everything seen so far (a cross-entropy step, below), so the
       final fit rests on more hits where the density is;
    3. estimate: fresh samples from a mixture of a defensive share (half the initial
       distribution itself, half uniform over the support) and, per pair, a product of
       truncated normals fitted to its hits weighted by rho_0 / q (a cross-entropy step
       towards the zero-variance proposal rho_0 1{hit} / P; pairs with too few hits keep
       boxes around their closest samples). Each component contributes a fixed share of
       the draws (a deterministic mixture: unbiased with the mixture density in the
       weights, and its variance is at most the i.i.d. one the error bar assumes). The
       defensive share bounds every weight by 2 / DEFENSIVE;
    4. adaptive size: while the plan's relative standard error exceeds
       ``target_rel_error`` and the verdict is open (the upper bound above a tenth of the
       threshold, the lower bound below the threshold), the estimate draws as many samples
       again from the same proposal, up to ``max_samples`` in all.

    The proposal depends only on earlier rounds, so the estimate is unbiased for the flow
    model. An obstacle no sample can reach gets exactly zero.
    """

    name = "importance"
    bound_method = ("one-sided normal bound on the importance-weighted mean (at least the "
                    "Poisson bound of the colliding samples) + the excluded tail mass; "
                    "obstacles inflated by the flow model's calibrated error")
    #: budget shares: pilot (uniform), refinement rounds; the rest is the estimate
    PILOT, ROUNDS = 0.2, (0.15, 0.15)
    #: defensive share of the final proposal, half the distribution, half uniform
    DEFENSIVE = 0.1
    #: widenings of the elite boxes, in units of the pilot spacing N^(-1/D): the refinement
    #: rounds use the first; the final proposal mixes all (a wider box catches the hits
    #: just outside the tight one, which would otherwise carry large weights)
    MARGINS = (0.25, 0.75)
    #: the pilot and each refinement round use at most this many samples; a larger
    #: budget goes to the estimate itself
    MAX_PROPOSAL_SAMPLES = 20_000
    #: spread of a fitted component, in units of its weighted hits' standard deviation
    INFLATE = 2.0
    #: the pilot's reach radius is widened by this factor for the pre-filter
    REACH_WIDEN = 1.2

    def __init__(self, samples: int = 1000, seed: int = 0, elite: int = 10,
                 max_samples: int | None = None, target_rel_error: float = 0.25, **kwargs):
        super().__init__(samples, seed, **kwargs)
        if isinstance(elite, bool) or not (isinstance(elite, int) and elite >= 1):
            raise ValueError("elite must be a positive integer")
        cap = 8 * samples if max_samples is None else max_samples
        if isinstance(cap, bool) or not (isinstance(cap, int) and cap >= samples):
            raise ValueError(f"max_samples must be an integer >= samples, got {max_samples!r}")
        if isinstance(target_rel_error, bool) or not (
                isinstance(target_rel_error, (int, float)) and target_rel_error > 0):
            raise ValueError(f"target_rel_error must be a number > 0, got {target_rel_error!r}")
        self.elite = elite
        self.max_samples = cap
        self.target_rel_error = float(target_rel_error)

    def identity(self) -> tuple:
        return super().identity() + (self.elite, self.max_samples, self.target_rel_error)

    def _run(self, sc: RiskScenario, flow: FlowModel, result: RiskResult,
             margins: np.ndarray, cache: PrefixCache | None) -> None:
        t0 = time.perf_counter()
        rng = np.random.default_rng(self.seed)
        unc = sc.uncertainty
        geo = PlanGeometry(sc, flow, margins)
        D = unc.support_box()[0].size
        n_pilot = min(int(round(self.PILOT * self.samples)), self.MAX_PROPOSAL_SAMPLES)
        n_rounds = [min(int(round(f * self.samples)), self.MAX_PROPOSAL_SAMPLES)
                    for f in self.ROUNDS]
        n_final = self.samples - n_pilot - sum(n_rounds)
        spacing = max(n_pilot, 1) ** (-1.0 / D)
        corners = np.array(list(product((0.0, 1.0), repeat=D))) if D <= 12 else np.zeros((0, D))
        seen_u = np.concatenate([rng.uniform(size=(n_pilot, D)), corners])
        geo.set_reach(seen_u, self.REACH_WIDEN)
        tally = WeightedTally(sc.segments, sc.steps_per_segment)
        if not geo.active.any():              # nothing in reach: exactly zero
            tally.n = seen_u.shape[0]
            self._fill(sc, result, tally, t0)
            return
        seen_c = geo.clearances(seen_u)                                    # (n, N, M)
        no_boxes = np.zeros((0, D))                      # a box mixture without boxes: uniform
        stages = [(seen_u.shape[0], _BoxMixture(no_boxes, no_boxes))]
        for r, n_r in enumerate(n_rounds):
            if r == 0:
                stage = _BoxMixture(*self._elite_boxes(seen_u, seen_c, self.MARGINS[0] * spacing))
            else:   # a cross-entropy step: the components fitted to what was seen so far
                q_seen = sum(n * b.pdf(seen_u) for n, b in stages) / sum(n for n, _ in stages)
                comps = self._final_components(seen_u, seen_c, unc.unit_density(seen_u) / q_seen,
                                               spacing)
                stage = _Proposal(unc, comps, self.DEFENSIVE)
            u = stage.draw(n_r, rng)
            if isinstance(u, tuple):
                u = u[0]
            stages.append((n_r, stage))
            seen_u = np.concatenate([seen_u, u])
            seen_c = np.concatenate([seen_c, geo.clearances(u)])
        # the seen samples as draws of the deterministic mixture of all stages' proposals
        q_seen = sum(n * b.pdf(seen_u) for n, b in stages) / sum(n for n, _ in stages)
        seen_w = unc.unit_density(seen_u) / q_seen
        fitted = self._final_components(seen_u, seen_c, seen_w, spacing)
        proposal = _Proposal(unc, fitted, self.DEFENSIVE)
        drawn = 0
        batch = max(n_final, 1)
        while True:
            u, w = proposal.draw(batch, rng)
            self._tally(geo, iter([(u, w)]), tally)
            drawn += batch
            if not self._keep_going(tally, sc.threshold, result.excluded_mass,
                                    seen_u.shape[0] + drawn):
                break
            batch = min(drawn, self.max_samples - seen_u.shape[0] - drawn)
            if batch <= 0:
                break
        self._fill(sc, result, tally, t0)
        result.samples_used = seen_u.shape[0] + drawn

    def _keep_going(self, tally: WeightedTally, threshold: float, excluded: float,
                    used: int) -> bool:
        """Whether the adaptive estimate needs more samples (see the class docstring)."""
        if used >= self.max_samples or tally.relative_error() <= self.target_rel_error:
            return False
        mean, se, count = tally._stats("H")
        up = upper_bound(mean[-1], se[-1], int(count[-1]), self.confidence, excluded)
        from density_planner_ros.core.risk.result import z_value
        low = mean[-1] - z_value(self.confidence) * se[-1]
        return up > 0.1 * threshold and low < threshold

    def _final_components(self, u: np.ndarray, clear: np.ndarray, weight: np.ndarray,
                          spacing: float) -> list["_BoxMixture | _TruncatedNormal"]:
        """The final proposal's components besides the defensive share.

        A (segment, obstacle) pair with at least ``elite`` hits gets a product of truncated
        normals with the mean and ``INFLATE`` x the spread of its hits weighted by rho_0 / q
        (it puts the samples where the density is, inside the hit region, so the weights
        of the hits vary little); the pairs with fewer hits share the box mixtures around
        their closest samples at each widening of ``MARGINS``.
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
        return fitted + [b for b in boxes if b.lo.shape[0]]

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


class _Proposal:
    """The final proposal: the defensive share (the distribution itself and uniform, half
    each) and equal shares of the fitted components; draws with their weights rho_0 / q."""

    def __init__(self, unc, components: list, defensive: float):
        self.unc = unc
        self.components = components
        share = defensive if components else 1.0
        self.shares = np.array([share / 2, share / 2]
                               + [(1 - share) / max(len(components), 1)] * len(components))

    def pdf(self, u: np.ndarray) -> np.ndarray:
        q = self.shares[0] * self.unc.unit_density(u) + self.shares[1]
        for sh, comp in zip(self.shares[2:], self.components):
            q = q + sh * comp.pdf(u)
        return q

    def draw(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        counts = np.floor(self.shares * n).astype(int)
        counts[np.argmax(self.shares)] += n - counts.sum()        # exactly n in all
        D = self.unc.support_box()[0].size
        parts = [self.unc.sample_unit(counts[0], rng), rng.uniform(size=(counts[1], D))]
        for k, comp in zip(counts[2:], self.components):
            parts.append(comp.place(rng.uniform(size=k), rng.uniform(size=(k, D))))
        u = np.concatenate(parts)
        return u, self.unc.unit_density(u) / self.pdf(u)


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
