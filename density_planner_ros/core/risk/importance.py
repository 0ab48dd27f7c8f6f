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
radius), so an obstacle out of reach costs next to nothing. The flow model screens and
the true closed loop decides: the samples inside an obstacle inflated by the model's
calibrated error are re-simulated exactly for the point estimates
(:meth:`PlanGeometry._resimulate`), the few hundred whose counts the network's error
could change. The pushes and obstacle tests are :mod:`.plan_geometry`'s, the proposal
densities :mod:`.proposals`'.
"""
from __future__ import annotations

import math
import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Any, Callable, Iterator, Sequence

import numpy as np

from density_planner_ros.core.density.flow import ClosedLoopBeyond
from density_planner_ros.core.model.defaults import DEFAULT_SAMPLES
from density_planner_ros.core.risk.base import Estimator, PrefixCache
from density_planner_ros.core.risk.plan_geometry import PlanGeometry, support_corners
from density_planner_ros.core.risk.proposals import (Blend, BoxMixture, Proposal,
                                                     TruncatedNormal, Uniform)
from density_planner_ros.core.risk.result import (EstimateInvalid, RiskResult, WeightedTally,
                                                  with_point_estimates, z_value,
                                                  zero_count_bound)
from density_planner_ros.core.world.scenario import RiskScenario

if TYPE_CHECKING:
    from density_planner_ros.core.density.flow import FlowModel
    from density_planner_ros.core.model.uncertainty import InitialUncertainty


def tally_workers(chunks: int) -> int:
    """Threads that count ``chunks`` chunks of samples: the cores this process may run
    on (its CPU affinity where the platform has one), at most one per chunk."""
    affinity = getattr(os, "sched_getaffinity", None)
    cores = len(affinity(0)) if affinity is not None else (os.cpu_count() or 1)
    return max(1, min(chunks, cores))


class Tallies:
    """The two tallies of one estimate, over the same weighted samples: ``bound`` counts
    the obstacles inflated by the flow model's calibrated error (the upper bounds and the
    verdict), ``nominal`` the obstacles as given (the point estimates, not biased upwards
    by the margin; with re-simulation the true loop's counts for the screened samples).
    Every nominal count is at most its bound count, so every estimate is at most its
    bound."""

    def __init__(self, segments: int, steps: int, margin: bool):
        self.bound = WeightedTally(segments, steps)
        self.nominal = WeightedTally(segments, steps) if margin else self.bound

    def add(self, w: np.ndarray, hits: tuple[np.ndarray, np.ndarray],
            unknown_from: np.ndarray) -> None:
        self.merge(self.partial(w, hits, unknown_from))

    def partial(self, w: np.ndarray, hits: tuple[np.ndarray, np.ndarray],
                unknown_from: np.ndarray, segments: int | None = None) -> tuple:
        """One batch's sums of both tallies (:meth:`WeightedTally.partial`); ``segments``:
        only the first ones can count anything (the pushed ones, :meth:`PlanGeometry.pushed`),
        so only they are summed step by step."""
        J = slice(None) if segments is None else slice(0, segments)
        bound = self.bound.partial(w, hits[0][:, J].astype(np.float64), unknown_from)
        if self.nominal is self.bound:
            return bound, None
        return bound, self.nominal.partial(w, hits[1][:, J].astype(np.float64), unknown_from)

    def merge(self, part: tuple) -> None:
        self.bound.merge(part[0])
        if part[1] is not None:
            self.nominal.merge(part[1])

    def set_count(self, n: int) -> None:
        self.bound.n = self.nominal.n = n


class TrajectoryEstimator(Estimator):
    """Shared end of the trajectory estimators: tally weighted hits, fill the result."""

    #: samples per batch of the estimate (a chunk's pushed states stay in cache)
    CHUNK = 16_384
    #: the reach radius of the pushed support samples is widened by this factor for the
    #: pre-filter of the (segment, step, obstacle) triples in reach
    REACH_WIDEN = 1.2
    grid_capable = True
    follows_outside = True

    def __init__(self, samples: int = DEFAULT_SAMPLES, seed: int = 0, resimulate: bool = True,
                 **kwargs):
        super().__init__(samples, seed, **kwargs)
        if not isinstance(resimulate, bool):
            raise ValueError(f"resimulate must be true or false, got {resimulate!r}")
        #: point estimates of the samples inside an inflated obstacle from the true closed
        #: loop (:meth:`PlanGeometry._resimulate`); the bounds can only rise with it
        self.resimulate = resimulate

    def identity(self) -> tuple:
        return super().identity() + (self.resimulate,)

    def _geometry(self, sc: RiskScenario, flow: FlowModel, margins: np.ndarray
                  ) -> PlanGeometry:
        return PlanGeometry(sc, flow, margins, resimulate=self.resimulate)

    def _tally(self, geo: PlanGeometry,
               draws: Iterator[tuple[np.ndarray, Callable[[np.ndarray], np.ndarray]]],
               tally: Tallies) -> None:
        """Count the draws (samples, and the function that weighs a chunk of them) chunk
        by chunk. More than one chunk is counted on every core the process may use
        (:func:`tally_workers`): each thread weighs, pushes and sums its chunks with its
        own :meth:`PlanGeometry.worker_copy`, and the sums are added in the chunks' order,
        the same, bitwise, as one thread's (the network and numpy release the GIL for a
        chunk's arrays). A default check of 1,000 samples is one chunk and one thread."""
        for u, weigh in draws:
            if isinstance(geo.flow, ClosedLoopBeyond):
                geo.closed_loop += int(np.count_nonzero(geo.flow.routed(
                    geo.unc.from_unit(u)[0])))
            starts = range(0, u.shape[0], self.CHUNK)
            workers = tally_workers(len(starts))
            local = threading.local()
            copies: list[PlanGeometry] = []

            def count(s: int, g: PlanGeometry | None = None) -> tuple:
                if g is None:                            # a worker thread's own copy
                    g = getattr(local, "geo", None)
                    if g is None:
                        g = local.geo = geo.worker_copy()
                        copies.append(g)
                chunk = u[s:s + self.CHUNK]
                hits = g.hits(chunk)
                return tally.partial(weigh(chunk).astype(np.float64), hits, g.unknown_from,
                                     g.pushed())

            if workers == 1:
                for s in starts:
                    tally.merge(count(s, geo))
                continue
            with ThreadPoolExecutor(workers, thread_name_prefix="risk-tally") as pool:
                for done in [pool.submit(count, s) for s in starts]:
                    tally.merge(done.result())
            geo.resimulated += sum(c.resimulated for c in copies)

    def _fill(self, sc: RiskScenario, geo: PlanGeometry, result: RiskResult, tally: Tallies,
              t0: float, floors: np.ndarray | None = None) -> None:
        """Bounds and verdicts from the inflated tally, estimates from the nominal one;
        ``floors``: see :meth:`WeightedTally.segments_out`."""
        elapsed = (time.perf_counter() - t0) / max(sc.segments, 1)
        args = (sc.threshold, self.confidence, result.excluded_mass, [elapsed] * sc.segments)
        segments, plan = tally.bound.segments_out(*args, floors=floors)
        if tally.nominal is not tally.bound:
            segments, plan = with_point_estimates((segments, plan),
                                                  tally.nominal.segments_out(*args))
        for s in segments:
            if not (math.isfinite(s.risk) and math.isfinite(s.prefix_upper)):
                raise EstimateInvalid("non-finite probability", segment=s.index,
                                      kind="non_finite")
        result.segments = segments
        result.std_error = plan["std_error"]
        result.total_risk_upper_value = plan["total_risk_upper"]
        result.collision_probability = plan["collision_probability"]
        result.collision_probability_upper_value = plan["collision_probability_upper"]
        result.unknown_mass = plan["unknown_mass"]
        result.samples_used = tally.bound.n
        result.resimulated = geo.resimulated
        result.closed_loop_samples = geo.closed_loop
        if geo.closed_loop:
            result.reason = (f"{geo.closed_loop} of the estimate's {tally.bound.n} samples "
                             f"followed on the closed loop (their initial errors lie outside "
                             f"the region the network was calibrated on)")


class MonteCarloEstimator(TrajectoryEstimator):
    """Samples of the initial distribution itself through the flow model: the fraction
    inside each obstacle (weights 1).

    No sample inside an obstacle the support can reach is not evidence of safety: it bounds
    the probability by -ln(1 - confidence) / n only (the rule of three: 3e-3 at 1,000
    samples at 95 %), so a segment with an obstacle in reach and no hit gets that bound, and
    plain Monte Carlo certifies such a plan against gamma = 1e-4 only from 30,000 samples.
    In reach: within the reach radius (widened by ``REACH_WIDEN``) of the pushes of the
    samples and of the support's corners, as the importance estimator's pre-filter."""

    name = "monte_carlo"
    bound_method = ("one-sided normal bound on the sample mean (at least the Poisson bound "
                    "of the colliding samples; -ln(1 - confidence) / n where an obstacle is "
                    "in reach and no sample hit) + the excluded tail mass; obstacles "
                    "inflated by the flow model's calibrated error")

    def _run(self, sc: RiskScenario, flow: FlowModel, result: RiskResult,
             margins: np.ndarray, cache: PrefixCache | None) -> None:
        t0 = time.perf_counter()
        rng = np.random.default_rng(self.seed)
        geo = self._geometry(sc, flow, margins)
        u = sc.uncertainty.sample_unit(self.samples, rng)
        # a wider pre-filter than the samples need: counting stays exact for them
        geo.set_reach(np.concatenate([u, support_corners(u.shape[1])]), self.REACH_WIDEN)
        in_reach = geo.active.reshape(sc.segments, -1).any(axis=1)
        tally = Tallies(sc.segments, sc.steps_per_segment, geo.r2_nominal is not None)
        self._tally(geo, iter([(u, lambda chunk: np.ones(chunk.shape[0]))]), tally)
        self._fill(sc, geo, result, tally, t0,
                   floors=np.where(in_reach, zero_count_bound(u.shape[0], self.confidence),
                                   0.0))


class ImportanceEstimator(TrajectoryEstimator):
    """Adaptive importance sampling over the bounded initial support (the fast default).

    Rare collisions come from a small corner of the support, which uniform or plain Monte
    Carlo samples rarely visit, so the samples are sent there (cross-entropy style). The
    unit of the search is a (segment, obstacle) *pair*:

    1. pilot: uniform samples of the support plus its 2^D corners (the hull of random
       samples misses the support's faces), pushed through the whole plan; it fixes the
       (segment, step, obstacle) triples in reach (the reach radius widened by 20 %);
    2. two refinement rounds. Pairs some sample hit get components (a box around the
       hits in the first round; from the second on a product of truncated normals fitted to the hits
       weighted by rho_0 / q, a cross-entropy step towards the zero-variance proposal
       rho_0 1{hit} / P, or boxes while there are fewer than ``elite`` hits), sharing the
       draws in proportion to the square root of their estimated probability (at least a
       tenth of the largest's). In the coordinates a pair's collisions do not depend on
       (:meth:`_coordinate_search`) its components follow the distribution itself, and
       its first boxes reach as far towards the mode as its collisions do (and as far as
       a joint move takes them: the disturbances to their bounds, the errors towards the
       mode together). A box spans only the colliding points within ``KEEP`` of the most
       likely one (:meth:`_dense`); a fitted normal keeps ``WIDE`` of its draws at the
       distribution's own spread (:meth:`_wide`). Pairs
       nobody hit yet are near misses: the ``NEAR_MISSES`` closest (by clearance) share
       ``NEAR_SHARE`` of the draws, boxes around their closest samples; pairs farther off
       get nothing, so a world of far obstacles does not dilute the search;
    3. estimate: fresh samples from the same construction over everything seen, mixed
       with a defensive share (half the initial distribution itself, half uniform over
       the support), each component contributing a fixed share of the draws (a
       deterministic mixture: unbiased with the mixture density in the weights, and its
       variance is at most the i.i.d. one the error bar assumes). The defensive share
       bounds every weight by 2 / DEFENSIVE;
    4. adaptive size, fixed before the estimate draws: from the pilot's and the rounds'
       weighted samples, the plan risk's relative standard error is predicted at
       the budget's estimate size; where it exceeds ``target_rel_error`` and the risk is
       neither clearly above the threshold nor clearly negligible (the upper bound above
       ``OPEN_BELOW`` times the threshold, the lower bound below the threshold), the
       estimate draws (predicted / target)^2 times as many, up to ``max_samples`` in all.
       The estimate's own samples never decide its size, so it stays unbiased (a stopping
       rule on them would not).

    Every proposal depends only on earlier rounds, so the estimate is unbiased for the
    flow model. A pair no sample can reach gets exactly zero.
    """

    name = "importance"
    bound_method = ("one-sided normal bound on the importance-weighted mean (at least the "
                    "Poisson bound of the colliding samples) + the excluded tail mass + the "
                    "bounded mass of states the flow model could not follow; obstacles "
                    "inflated by the flow model's calibrated error")
    #: budget shares: pilot (uniform), refinement rounds; the rest is the estimate
    PILOT, ROUNDS = 0.2, (0.15, 0.15)
    #: defensive share of the final proposal, half the distribution, half uniform
    DEFENSIVE = 0.1
    #: widenings of the boxes, in units of the pilot spacing N^(-1/D): the refinement
    #: rounds use the first; the later proposals mix all (a wider box catches the hits
    #: just outside the tight one, which would otherwise carry large weights)
    MARGINS = (0.25, 0.75)
    #: near-miss pairs searched per round and their share of its draws (the first round, the later ones)
    NEAR_MISSES = 4
    NEAR_SHARE = (0.2, 0.1)
    #: a hit pair's share is at least this fraction of the largest one's
    FLOOR = 0.1
    #: the pilot and each refinement round use at most this many samples (a few thousand
    #: place the proposal as well as more would); a larger budget goes to the estimate
    MAX_PROPOSAL_SAMPLES = 5_000
    #: the adaptive size holds the relative error for risks whose pre-estimate's upper
    #: bound reaches this fraction of the threshold. Where the rounds missed part of a
    #: rare collision their bound is low too: with a tenth (the first choice) the 2e-5
    #: case hovercraft_late_rare stopped at the budget on the draws that read 0.2-0.4x of
    #: its truth, 0.94x on average over the tuning seeds 100-129; 0.98x with a hundredth
    OPEN_BELOW = 0.01
    #: spread of a fitted component, in units of its weighted hits' standard deviation
    INFLATE = 2.0
    #: a free coordinate's proposal is the distribution's own spread times this
    FREE_INFLATE = 1.5
    #: a box spans the colliding points at most this many times less likely than the
    #: most likely one (:meth:`_dense`)
    KEEP = 1000.0
    #: share of a fitted component drawn at the distribution's spread (:meth:`_wide`):
    #: a fit to a few heavy hits can be narrow where the collisions are not
    WIDE = 0.3
    #: fractions of the way to the mode the search tries (:meth:`_coordinate_search`)
    SEARCH_LEVELS = 4

    def __init__(self, samples: int = DEFAULT_SAMPLES, seed: int = 0, elite: int = 10,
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
        geo = self._geometry(sc, flow, margins)
        D = unc.support_box()[0].size
        n_pilot = min(int(round(self.PILOT * self.samples)), self.MAX_PROPOSAL_SAMPLES)
        n_rounds = [min(int(round(f * self.samples)), self.MAX_PROPOSAL_SAMPLES)
                    for f in self.ROUNDS]
        n_final = self.samples - n_pilot - sum(n_rounds)
        spacing = max(n_pilot, 1) ** (-1.0 / D)
        corners = support_corners(D)
        seen_u = np.concatenate([rng.uniform(size=(n_pilot, D)), corners])
        # clearances (n, P) and the plan risk's step counts (n,) of the samples seen
        seen_c, seen_k = geo.set_reach(seen_u, self.REACH_WIDEN, clearances=True)
        tally = Tallies(sc.segments, sc.steps_per_segment, geo.r2_nominal is not None)
        if not geo.active.any():              # nothing in reach: exactly zero
            tally.set_count(seen_u.shape[0])
            self._fill(sc, geo, result, tally, t0)
            return
        stages: list[tuple[int, Any]] = [(seen_u.shape[0], Uniform())]
        # rho_0 and every stage's density at the seen samples, extended as samples come
        dens, pdfs = unc.unit_density(seen_u), [np.ones(seen_u.shape[0])]
        found: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        for r, n_r in enumerate(n_rounds):
            # the seen samples as draws of the deterministic mixture of all stages so far
            weight = dens / _mixture(stages, pdfs)
            self._coordinate_search(geo, seen_u, seen_c, weight, found)
            comps = self._components(seen_u, seen_c, geo.pairs, weight, spacing, fitted=r > 0,
                                     near_share=self.NEAR_SHARE[min(r, 1)], found=found,
                                     unc=unc)
            stage = Proposal(unc, comps, self.DEFENSIVE)
            u = stage.draw(n_r, rng)
            rho = unc.unit_density(u)              # once: every stage's pdf needs it
            pdfs = [np.concatenate([p, b.pdf(u, rho)]) for p, (_, b) in zip(pdfs, stages)]
            stages.append((n_r, stage))
            seen_u = np.concatenate([seen_u, u])
            dens = np.concatenate([dens, rho])
            pdfs.append(stage.pdf(seen_u, dens))
            c, k = geo.clearances(u, steps=True)
            seen_c, seen_k = np.concatenate([seen_c, c]), np.concatenate([seen_k, k])
        weight = dens / _mixture(stages, pdfs)
        self._coordinate_search(geo, seen_u, seen_c, weight, found)
        comps = self._components(seen_u, seen_c, geo.pairs, weight, spacing, fitted=True,
                                 near_share=self.NEAR_SHARE[1], found=found, unc=unc)
        proposal = Proposal(unc, comps, self.DEFENSIVE)
        n_final = self._final_size(seen_u.shape[0], seen_k, weight, max(n_final, 1),
                                   sc.threshold)
        self._tally(geo, iter([(proposal.draw(n_final, rng), proposal.weights)]), tally)
        self._fill(sc, geo, result, tally, t0)
        result.samples_used = seen_u.shape[0] + n_final

    def _final_size(self, seen: int, steps: np.ndarray, weight: np.ndarray, n: int,
                    threshold: float) -> int:
        """The estimate's sample count, decided before it draws (see the class docstring).

        ``seen``: the pilot's and the refinement rounds' samples; ``steps``, ``weight``:
        their plan-risk step counts (inside the inflated obstacles, what the verdict bounds;
        :meth:`PlanGeometry.clearances`) and weights rho_0 / q; ``n``: the budget's share.
        Deciding from the estimate's own samples instead (draw more while they look
        uncertain) would stop early on the draws that happen to look precise -- mostly
        those that missed the heavy weights -- and bias it low."""
        f = weight * steps
        p = float(f.mean())
        if not p > 0:
            return n
        se = float(f.std(ddof=1)) / math.sqrt(len(f))
        z = z_value(self.confidence)
        if not (p + z * se > self.OPEN_BELOW * threshold and p - z * se < threshold):
            return n                         # clearly unsafe, or clearly negligible
        rel = se / p * math.sqrt(len(f) / n)          # predicted at n final samples
        if rel <= self.target_rel_error:
            return n
        cap = self.max_samples - seen
        return int(max(n, min(cap, math.ceil(n * (rel / self.target_rel_error) ** 2))))

    def _coordinate_search(self, geo: PlanGeometry, u: np.ndarray, clear: np.ndarray,
                           weight: np.ndarray,
                           found: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]]
                           ) -> None:
        """Add to ``found``, for every pair hit for the first time: the coordinates its
        collisions do not depend on (a bool mask (D,)) and colliding states nearer the
        distribution's mode (k, D).

        The first hits of a rare collision are few and lie where the pilot happened to
        land: clustered by chance in the coordinates that do not matter to it (a heading
        error, a disturbance, for an obstacle beside the route), and far out on the rim in
        those that do, where the density is orders of magnitude below that of the colliding
        states nearer the mode, which hold the probability. A proposal spanned or fitted by
        those hits alone leaves that mass unsampled: its estimate is low on most draws and
        rarely much too high. So each of the ``elite`` heaviest hits is moved towards the
        mode one coordinate at a time, to ``SEARCH_LEVELS`` fractions of the way, and once
        jointly (its disturbances to the bound on their side, its errors towards the mode
        together: where a collision trades an error against a disturbance, the likely
        collisions have the disturbance at its bound, no less likely there), all in one
        clearance evaluation for all new pairs: a coordinate is free when moving it all
        the way keeps at least half of them inside (the proposal then follows the
        distribution there, :meth:`_free`); the farthest colliding moves widen the pair's
        boxes (structural reliability's design point, searched
        coordinate by coordinate, without a gradient). Where the search errs the proposal
        loses efficiency, never unbiasedness."""
        pairs = []
        for j, i, col, c in _reached_pairs(geo.pairs, clear):
            idx = np.flatnonzero(c < 0)
            if idx.size and (j, i) not in found:
                pairs.append((j, i, col,
                              u[idx[np.argsort(-weight[idx], kind="stable")[:self.elite]]]))
        if not pairs:
            return
        D = u.shape[1]
        levels = np.arange(1, self.SEARCH_LEVELS + 1) / self.SEARCH_LEVELS     # (T,)
        T = levels.size
        de = geo.unc.error_dim
        xs = []
        for *_, base in pairs:            # (T, D + 1, k, D): level, moved coordinate, hit
            x = np.broadcast_to(base, (T, D + 1) + base.shape).copy()
            for d in range(D):
                x[:, d, :, d] = base[:, d] + levels[:, None] * (0.5 - base[:, d])
            # the joint move: the disturbances (uniform: their density is flat) pushed to
            # the bound on their side, the errors towards the mode together
            x[:, D, :, de:] = np.round(base[:, de:])
            x[:, D, :, :de] = base[:, :de] + levels[:, None, None] * (0.5 - base[:, :de])
            xs.append(x)
        c = geo.clearances(np.concatenate([x.reshape(-1, D) for x in xs]))
        ends = np.cumsum([0] + [x.size // D for x in xs])
        for (j, i, col, base), x, a, b in zip(pairs, xs, ends[:-1], ends[1:]):
            inside = c[a:b, col].reshape(T, D + 1, -1) < 0
            free = inside[-1, :D].mean(axis=1) >= 0.5
            # the farthest colliding level per (move, hit); the hit itself if none
            far = np.where(inside.any(axis=0), T - 1 - np.argmax(inside[::-1], axis=0), -1)
            pts = [x[far[d, k], d, k] if far[d, k] >= 0 else base[k]
                   for d in range(D + 1) for k in range(base.shape[0])]
            found[(j, i)] = (free, np.array(pts))

    def _free(self, comp: Any, free: np.ndarray | None, unc: InitialUncertainty) -> Any:
        """``comp`` following the distribution in the ``free`` coordinates: a box spans
        them whole; a fitted normal is centred on the mode there with ``FREE_INFLATE``
        times the distribution's spread (a truncated normal's in unit coordinates, 1 / (2
        cut); a uniform disturbance's becomes nearly flat), so the weights stay bounded."""
        if free is None or not free.any():
            return comp
        if isinstance(comp, BoxMixture):
            lo, hi = comp.lo.copy(), comp.hi.copy()
            lo[:, free], hi[:, free] = 0.0, 1.0
            return BoxMixture(lo, hi)
        if isinstance(comp, Blend):
            return Blend(*((sh, self._free(c, free, unc)) for sh, c in comp.parts))
        spread = _unit_spread(unc, free.size)
        mean, sd = comp.mean.copy(), comp.sd.copy()
        mean[free] = 0.5
        sd[free] = np.maximum(sd[free], self.FREE_INFLATE * spread[free])
        return TruncatedNormal(mean, sd)

    def _dense(self, points: np.ndarray, unc: InitialUncertainty) -> np.ndarray:
        """The colliding ``points`` whose density is within ``KEEP`` of the densest one's:
        the boxes span the states that hold the probability, not the support's corners or
        the rim the pilot happened to hit first (which would spread the box over the whole
        support and leave the mass near the mode to the defensive share)."""
        log_d = np.log(np.maximum(unc.unit_density(points), 1e-300))
        return points[log_d >= log_d.max() - math.log(self.KEEP)]

    def _wide(self, comp: "TruncatedNormal", unc: InitialUncertainty) -> "TruncatedNormal":
        """``comp`` with at least ``FREE_INFLATE`` times the distribution's spread in every
        coordinate (same centre)."""
        return TruncatedNormal(comp.mean, np.maximum(comp.sd, self.FREE_INFLATE
                                                     * _unit_spread(unc, comp.mean.size)))

    def _components(self, u: np.ndarray, clear: np.ndarray, pairs: np.ndarray,
                    weight: np.ndarray, spacing: float, *, fitted: bool, near_share: float,
                    found: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]],
                    unc: InitialUncertainty) -> list[tuple[float, Any]]:
        """(share, component) of a proposal built from the samples seen so far (see the
        class docstring); shares sum to 1 over the returned components."""
        hit_comps: list[tuple[float, Any]] = []
        near: list[tuple[float, np.ndarray]] = []          # (closest clearance, clearances)
        n = u.shape[0]
        for j, i, _, c in _reached_pairs(pairs, clear):
            hit = c < 0
            k = int(hit.sum())
            if k == 0:
                near.append((float(c.min()), c))
                continue
            value = float(weight[hit].sum()) / n          # estimated hit probability
            if fitted and k >= self.elite and weight[hit].sum() > 0:
                wts = weight[hit] / weight[hit].sum()
                mean = wts @ u[hit]
                sd = np.sqrt(wts @ (u[hit] - mean) ** 2)
                comp: Any = TruncatedNormal(mean, np.maximum(self.INFLATE * sd,
                                                             self.MARGINS[0] * spacing))
                comp = Blend(((1.0 - self.WIDE), comp), (self.WIDE, self._wide(comp, unc)))
            else:
                margins = self.MARGINS if fitted else self.MARGINS[:1]
                comp = BoxMixture(*_boxes(self._dense(np.concatenate(
                    [u[hit], found[(j, i)][1]]), unc), [f * spacing for f in margins]))
            comp = self._free(comp, found[(j, i)][0], unc)
            hit_comps.append((value, comp))
        near.sort(key=lambda x: x[0])
        near_comps = []
        for _, c in near[:self.NEAR_MISSES]:
            closest = u[np.argsort(c)[:self.elite]]
            near_comps.append(BoxMixture(*_boxes(closest, [f * spacing for f in self.MARGINS])))
        out: list[tuple[float, Any]] = []
        hit_total = 1.0 - (near_share if near_comps else 0.0)
        if hit_comps:
            top = max(v for v, _ in hit_comps)
            # shares grow with the square root of the estimated probability: in proportion
            # it starves a pair whose early estimate came out low (few, light hits), and
            # that pair's own estimate then rests on too few samples
            vals = np.sqrt([max(v, self.FLOOR * top) for v, _ in hit_comps])
            if not vals.sum() > 0:
                vals = np.ones(len(hit_comps))
            out += [(hit_total * v / vals.sum(), comp) for v, (_, comp) in zip(vals, hit_comps)]
        else:
            hit_total = 0.0
        out += [((1.0 - hit_total) / len(near_comps), comp) for comp in near_comps]
        return out


def _unit_spread(unc: InitialUncertainty, D: int) -> np.ndarray:
    """(D,) the distribution's spread per unit-cube coordinate: a truncated normal's
    standard deviation, 1 / (2 cut); a uniform disturbance's is taken as 10 (a normal that
    wide is nearly flat over [0, 1])."""
    spread = np.full(D, 10.0)
    spread[:unc.error_dim] = 1.0 / (2.0 * unc.cut)
    return spread


def _mixture(stages: list[tuple[int, Any]], pdfs: list[np.ndarray]) -> np.ndarray:
    """Density of the deterministic mixture of the stages (draw counts, proposals) at the
    samples where ``pdfs`` holds each stage's density."""
    return sum(n * p for (n, _), p in zip(stages, pdfs)) / sum(n for n, _ in stages)


def _boxes(points: np.ndarray, margins: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """The bounding box of ``points`` widened by each margin, clipped to the unit cube."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    return (np.array([np.clip(lo - m, 0, 1) for m in margins]),
            np.array([np.clip(hi + m, 0, 1) for m in margins]))


def _reached_pairs(pairs: np.ndarray, clear: np.ndarray
                   ) -> Iterator[tuple[int, int, int, np.ndarray]]:
    """(segment j, obstacle i, column, clearances of every sample) of the active pairs
    (``pairs`` (P, 2), ``clear`` (n, P)) some sample is followed in."""
    for col in np.flatnonzero(np.isfinite(clear).any(axis=0)):
        yield int(pairs[col, 0]), int(pairs[col, 1]), int(col), clear[:, col]


