"""The estimator interface and the chained push that every estimator shares.

A plan is N segments of L steps with constant reference controls. Samples of the
initial support are pushed through segment 0 by a flow model; the samples at its end
(with their log densities) start segment 1, and so on (docs/design.md). Steps counted are
t = 1..L of every segment.

Every estimator:

* inflates each obstacle at step t by the flow model's calibrated position error at t
  (``model_margin="auto"``: the split-conformal quantile stored in the network's
  checkpoint, 0 for the exact flow; a number overrides it), so a collision of the true
  system within the model's error is counted;
* reports the Gaussian mass the truncated support leaves out and adds it to its bounds;
* accepts a :class:`PrefixCache`: estimators that chain segment by segment
  (:class:`~density_planner_ros.core.risk.stepwise.StepwiseEstimator`) resume from the
  longest cached prefix of a plan they have seen, with bit-identical results; the others
  ignore it.
"""
from __future__ import annotations

import hashlib
import math
from abc import ABC, abstractmethod
from collections import OrderedDict
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Iterator, Sequence

import numpy as np

from density_planner_ros.core.density.margins import segment_rows
from density_planner_ros.core.world.geometry import center_distances, obstacle_arrays
from density_planner_ros.core.model.defaults import DEFAULT_SAMPLES, MIN_SAMPLES
from density_planner_ros.core.risk.result import (DEFAULT_CONFIDENCE, EstimateInvalid,
                                                  RiskResult, guarded_estimate)
from density_planner_ros.core.world.scenario import RiskScenario
from density_planner_ros.core.model.systems import TrackingSystem

if TYPE_CHECKING:  # flow.py loads torch; the replanner and nodes import this module without it
    from density_planner_ros.core.density.flow import FlowModel

#: ``model_margin`` value that takes the flow model's own calibrated error
AUTO = "auto"


@dataclass
class SampleSet:
    """Augmented samples at a segment boundary: errors, disturbances, log joint density."""

    e: np.ndarray
    d: np.ndarray
    log_rho: np.ndarray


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
    #: with ``drop_outside``: which of the samples entering the segment were dropped
    #: because their errors left the flow model's domain (None: none were)
    dropped: np.ndarray | None = None


def reference_states(scenario: RiskScenario) -> np.ndarray:
    """The plan's reference states, (N*L+1, n)."""
    return TrackingSystem(scenario.config).reference_rollout(
        scenario.start, scenario.controls, scenario.steps_per_segment)


def propagate(scenario: RiskScenario, flow: FlowModel, samples: SampleSet,
              q_ref_all: np.ndarray | None = None,
              at: Sequence[np.ndarray] | None = None, first: int = 0,
              drop_outside: bool = False) -> Iterator[SegmentPush]:
    """Chain the segments: the pushed samples at the end of segment j start segment j+1.

    ``q_ref_all`` (from :func:`reference_states`) saves recomputing the reference when the
    same plan is pushed several times. ``at`` (one array of steps in 1..L per segment)
    asks only for the errors at those steps (and the segment end, for chaining), without
    densities: for a caller that needs a few steps of many samples this is the cheap path
    (:meth:`FlowModel.push_at`); the pushes then carry ``log_rho=None``. ``first`` starts
    at that segment with ``samples`` at its start (a resumed prefix). With
    ``drop_outside`` the samples whose errors leave the flow model's domain at a later
    segment's start are dropped there (``SegmentPush.dropped``; the caller bounds their
    mass) instead of making the whole push invalid; the samples entering the first segment
    must be inside it either way.
    """
    L = scenario.steps_per_segment
    if L > flow.horizon:
        raise EstimateInvalid(f"steps_per_segment {L} exceeds the flow horizon {flow.horizon}",
                              kind="input")
    if q_ref_all is None:
        q_ref_all = reference_states(scenario)
    system = TrackingSystem(scenario.config)
    for j in range(first, scenario.segments):
        u = scenario.controls[j]
        dropped = None
        if drop_outside and j > 0:
            out = flow.outside_errors(samples.e)
            if out.all():
                raise EstimateInvalid("every sample left the flow model's domain", segment=j,
                                      kind="domain_start")
            if out.any():
                dropped = out
                samples = SampleSet(samples.e[~out], samples.d[~out], samples.log_rho[~out])
        why = flow.domain_violation(samples.e, samples.d, u)
        if why:
            kind, text = why
            raise EstimateInvalid(text, segment=j,
                                  kind="domain_start" if kind == "initial_errors" else "domain")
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
            raise EstimateInvalid("the flow model produced non-finite values", segment=j,
                                  kind="non_finite")
        yield SegmentPush(j, e, samples.d, log_rho, q_ref_all[j * L + steps], steps, dropped)
        nxt = scenario.controls[min(j + 1, scenario.segments - 1)]
        samples = SampleSet(system.next_segment_errors(e[-1], u, nxt), samples.d,
                            samples.log_rho if log_rho is None else log_rho[-1])


def reachable_points(scenario: RiskScenario, flow: FlowModel, samples: int, stride: int,
                     seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Samples of the learned reachable set, for pictures: ``samples`` seeded draws of the
    initial support pushed through ``flow`` (one batched push per segment; draws leaving
    the model's domain are dropped), every ``stride``-th step. Per segment: world
    positions (k, n, p) and their log densities (k, n)."""
    unc = scenario.uncertainty
    e0, d = unc.split(unc.sample_support(samples, np.random.default_rng(seed)))
    system = TrackingSystem(scenario.config)
    out = []
    for seg in propagate(scenario, flow, SampleSet(e0, d, unc.log_density(e0, d)),
                         drop_outside=True):
        k = np.arange(0, seg.e.shape[0], stride)
        out.append((system.position_from_error(seg.e[k], seg.q_ref[k][:, None, :]),
                    seg.log_rho[k]))
    return out


def reach_radius(e_pos: np.ndarray) -> np.ndarray:
    """(steps,) largest distance of the pushed samples from the reference position.

    e_pos: (steps, n, p) positional errors. The distance to the reference is ||e_pos||, a
    convex function, so its maximum over the samples' hull sits at a sample."""
    return np.sqrt(np.max(np.einsum("tnk,tnk->tn", e_pos, e_pos), axis=1))


def relevant_obstacles(e_pos: np.ndarray, p_ref: np.ndarray, centers: np.ndarray,
                       radii: np.ndarray, widen: float = 1.0) -> np.ndarray:
    """(steps, M) mask of obstacles the hull of the pushed samples may reach at each step.

    e_pos: (steps, n, p) positional errors; p_ref: (steps, p) reference positions; radii
    (M,) or (steps, M) (inflated per step); ``widen`` scales the reach radius.
    """
    reach = widen * reach_radius(e_pos)
    gap = center_distances(p_ref, centers) - radii
    return gap < reach[:, None]


class PrefixCache:
    """Samples and partial results of plan prefixes, for estimators that chain segments.

    Algorithm 1 checks many plans that share a prefix (every candidate for segment j
    shares segments 0..j-1 with the plan it repairs). After each segment a chained
    estimator stores here what it needs to continue (its samples at the segment's end, its
    random state, the segments so far), keyed by everything the numbers depend on and the
    controls so far; a later check with the same prefix continues from there. LRU with
    ``max_entries`` entries.
    """

    def __init__(self, max_entries: int = 256):
        self.max_entries = int(max_entries)
        self._entries: OrderedDict[bytes, Any] = OrderedDict()
        self.segments_computed = 0
        self.segments_reused = 0

    @staticmethod
    def key(base: bytes, controls: np.ndarray, k: int) -> bytes:
        return hashlib.sha1(base + np.ascontiguousarray(controls[:k], dtype=float).tobytes()
                            ).digest()

    def longest(self, base: bytes, controls: np.ndarray) -> tuple[int, Any]:
        """(k, entry) of the longest cached prefix of ``controls`` (0, None if none)."""
        for k in range(controls.shape[0], 0, -1):
            key = self.key(base, controls, k)
            entry = self._entries.get(key)
            if entry is not None:
                self._entries.move_to_end(key)
                return k, entry
        return 0, None

    def store(self, base: bytes, controls: np.ndarray, k: int, entry: Any) -> None:
        self._entries[self.key(base, controls, k)] = entry
        while len(self._entries) > self.max_entries:
            self._entries.popitem(last=False)


class Estimator(ABC):
    """One risk estimator: ``samples`` initial samples, seeded, selected by ``name``."""

    name: str = ""
    #: how the upper bounds of this estimator are obtained (RiskResult.bound)
    bound_method: str = ""
    #: whether it checks against an occupancy grid (the trajectory estimators do; the
    #: stepwise ones integrate over discs and refuse a grid as invalid)
    grid_capable: bool = False
    #: whether it follows each sample on its own, so that the samples of an initial
    #: support beyond the network's box can be followed on the closed loop
    #: (:func:`check_support`); the stepwise ones interpolate over the whole support
    follows_outside: bool = False

    def __init__(self, samples: int = DEFAULT_SAMPLES, seed: int = 0,
                 model_margin: float | str = AUTO, confidence: float = DEFAULT_CONFIDENCE):
        if isinstance(samples, bool) or not (isinstance(samples, int) and samples >= MIN_SAMPLES):
            raise ValueError(f"samples must be an integer >= {MIN_SAMPLES}, got {samples!r}")
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise ValueError(f"seed must be an integer, got {seed!r}")
        if model_margin != AUTO and (isinstance(model_margin, bool) or not isinstance(
                model_margin, (int, float)) or not (math.isfinite(model_margin)
                                                    and 0 <= model_margin <= 1)):
            raise ValueError(f"model_margin must be 'auto' or a number of metres in [0, 1], "
                             f"got {model_margin!r}")
        if isinstance(confidence, bool) or not (isinstance(confidence, float)
                                                and 0.5 <= confidence < 1):
            raise ValueError(f"confidence must be a number in [0.5, 1), got {confidence!r}")
        self.samples = samples
        self.seed = seed
        self.model_margin = model_margin
        self.confidence = confidence

    def margins(self, flow: FlowModel, steps: int, controls: np.ndarray | None = None
                ) -> np.ndarray:
        """(2, steps) obstacle inflation [m] per step t = 1..steps of a plan's first segment
        (row 0) and of its later segments (row 1), or (N, steps) per segment;
        ``controls``: the plan's (the flow's bound may depend on them)."""
        if self.model_margin != AUTO:
            return np.full((2, steps), float(self.model_margin))
        m = flow.margin(steps, controls)
        if m is None:
            raise EstimateInvalid(
                f"model_margin is 'auto' but the {flow.name} flow model carries no calibrated "
                f"error margin valid for its weights and training box (run density-planner "
                f"calibrate, or give a margin in metres)",
                kind="no_margin")
        return np.asarray(m, dtype=float)

    def estimate(self, scenario: RiskScenario, flow: FlowModel,
                 cache: PrefixCache | None = None) -> RiskResult:
        """Risk of every segment of ``scenario`` (never raises for numerical trouble)."""
        result = RiskResult(self.name, flow.name, self.samples, scenario.threshold,
                            confidence=self.confidence,
                            excluded_mass=scenario.uncertainty.excluded_mass,
                            bound=self.bound_method)

        def run(res: RiskResult) -> None:
            if scenario.occupancy is not None and not self.grid_capable:
                raise EstimateInvalid(f"the {self.name} estimator checks circular obstacles "
                                      f"only; use importance or monte_carlo with an occupancy "
                                      f"grid", kind="input")
            followed = check_support(scenario, flow, self.follows_outside)
            margins = self.margins(followed, scenario.steps_per_segment, scenario.controls)
            res.model_margin = float(margins.max(initial=0.0))
            self._run(scenario, followed, res, margins, cache)

        return guarded_estimate(result, run)

    @abstractmethod
    def _run(self, scenario: RiskScenario, flow: FlowModel, result: RiskResult,
             margins: np.ndarray, cache: PrefixCache | None) -> None:
        """Fill ``result`` (segments, plan figures); raise :class:`EstimateInvalid` on trouble."""

    def identity(self) -> tuple:
        """Everything of the estimator's own settings its numbers depend on (cache keys)."""
        return (self.name, self.samples, self.seed, self.model_margin, self.confidence)


def check_support(scenario: RiskScenario, flow: FlowModel,
                  follows_outside: bool = False) -> FlowModel:
    """The flow model that follows every sample of the initial support, or
    :class:`EstimateInvalid` (``domain_start``) with the reason none can.

    ``flow`` itself where the whole support (its box, not only the samples drawn from it)
    lies in its domain. Where it reaches beyond the network's training box: refused for a
    robot without ``max_initial_std`` and for an estimator that needs the support inside
    (the stepwise ones), never estimated from the part that fits; for an estimator that
    follows single samples (``follows_outside``: importance, monte_carlo) the network wrapped
    in :class:`~density_planner_ros.core.density.flow.ClosedLoopBeyond`, which follows the
    samples outside the box on the robot's closed loop. A spread beyond the robot's
    ``max_initial_std`` is refused."""
    unc, cfg = scenario.uncertainty, scenario.config
    if cfg.max_initial_std is not None:
        for name, s, top in zip(cfg.error_names, unc.std, cfg.max_initial_std):
            if s > top + 1e-12:
                raise EstimateInvalid(
                    f"initial_std {name} {s:g} exceeds the {cfg.system}'s max_initial_std "
                    f"{top:g} (the widest spread its checks support; the network's training "
                    f"box holds 5 sigma of the default)", segment=0, kind="domain_start")
    lo, hi = unc.error_box()
    if not np.any(flow.outside_errors(np.array([lo, hi]))):
        return flow
    why = (f"the initial support +-{unc.cut:g} sigma ({lo.round(3).tolist()} .. "
           f"{hi.round(3).tolist()}) reaches outside the flow model's domain (the initial "
           f"errors lie outside the network's training box)")
    if cfg.max_initial_std is None:
        raise EstimateInvalid(f"{why}; the {cfg.system} robot file sets no max_initial_std",
                              segment=0, kind="domain_start")
    if not follows_outside:
        raise EstimateInvalid(f"{why}; this estimator needs it inside (importance and "
                              f"monte_carlo follow the rest on the closed-loop model)",
                              segment=0, kind="domain_start")
    # flow.py imports torch: only a network has a training box, so it is loaded already
    from density_planner_ros.core.density.flow import ClosedLoopBeyond
    return ClosedLoopBeyond(flow)


def inflated_radii(radii: np.ndarray, margins: np.ndarray, segments: int) -> np.ndarray:
    """(N, L, M) radius of each obstacle at each step t = 1..L of each segment: margins
    (2, L) -- the first segment's for segment 0, the chained ones after it -- or (N, L),
    one row per segment."""
    return radii[None, None, :] + segment_rows(margins, segments)[:, :, None]


def scenario_key(scenario: RiskScenario, flow: Any, estimator: Estimator) -> bytes:
    """Cache key of everything but the controls: system, steps, estimator, flow (identity),
    uncertainty, obstacles, threshold and start."""
    unc = scenario.uncertainty
    centers, radii = obstacle_arrays(scenario.obstacles)
    head = repr((scenario.config.system, scenario.steps_per_segment, estimator.identity(),
                 flow.name, id(flow), unc.std, unc.disturbance_bounds, unc.mean, unc.cut,
                 scenario.threshold))
    grid = scenario.occupancy
    grid_key = b"" if grid is None else (
        repr((grid.resolution, grid.origin, grid.outside_occupied, grid.occupied.shape,
              scenario.footprint_radius)).encode() + np.packbits(grid.occupied).tobytes())
    return (head.encode() + np.ascontiguousarray(centers, float).tobytes()
            + np.ascontiguousarray(radii, float).tobytes()
            + np.ascontiguousarray(scenario.start, float).tobytes() + grid_key)
