"""One plan's geometry for the trajectory estimators: pushes unit-cube samples of the
initial support through the plan with a flow model and tests them against the plan's
obstacles (circles inflated per step by the model margin, and an occupancy grid).

Only the (segment, step, obstacle) triples the samples can reach are evaluated (a
pre-filter on each step's reach radius, :meth:`PlanGeometry.set_reach`). The flow model
screens and the true closed loop decides: the samples inside an obstacle inflated by the
model's calibrated error are re-simulated exactly for the point estimates
(:meth:`PlanGeometry._resimulate`), the few hundred whose counts the network's error could
change. The estimators that weight these samples are in
:mod:`~density_planner_ros.core.risk.importance`.
"""
from __future__ import annotations

import copy
import threading
import weakref
from itertools import product
from typing import TYPE_CHECKING, Iterator

import numpy as np

from density_planner_ros.core.density.flow import ExactFlow, NetworkFlow
from density_planner_ros.core.density.margins import segment_rows
from density_planner_ros.core.model.identified import identification_margin
from density_planner_ros.core.world.geometry import center_distances, obstacle_arrays
from density_planner_ros.core.risk.base import (PrefixCache, inflated_radii, reach_radius,
                                                reference_states)
from density_planner_ros.core.risk.result import EstimateInvalid
from density_planner_ros.core.world.scenario import RiskScenario
from density_planner_ros.core.model.systems import TrackingSystem

if TYPE_CHECKING:
    from density_planner_ros.core.density.flow import FlowModel


class PlanGeometry:
    """One plan, its obstacles (inflated per step by the model margin) and a flow model:
    pushes unit-cube samples through the plan and tests them against the obstacles.

    ``active`` (N, L, M) marks the (segment, step, obstacle) triples that are evaluated;
    :meth:`set_reach` sets it from samples, and segments past the last active one are not
    pushed. Distances are computed for the active triples only, so an obstacle out of
    reach costs next to nothing.

    A sample whose errors leave the flow model's domain at a segment's start (the network's
    training box) is not followed from there on: it is *unknown* from that segment, never
    counted as a hit, and its probability mass is bounded separately (``WeightedTally``).

    An occupancy grid (``scenario.occupancy``) is one more obstacle, the last column
    (index ``Mc``, after the circles): a sample is inside it when the disc of the footprint
    radius (plus the step's model margin, for the bounds) around its position touches an
    occupied cell (:meth:`OccupancyMap.collides`: a table lookup for most positions). Its
    reach pre-filter uses :meth:`OccupancyMap.distance_lower_bound`, never more than the
    true distance, so no reachable step is filtered out.
    """

    def __init__(self, scenario: RiskScenario, flow: FlowModel, margins: np.ndarray,
                 resimulate: bool = False):
        self.sc, self.flow = scenario, flow
        self.unc = scenario.uncertainty
        self.N, self.L = scenario.segments, scenario.steps_per_segment
        self.centers, radii = obstacle_arrays(scenario.obstacles)
        self.r = inflated_radii(radii, margins, self.N)          # (N, L, M)
        self.r2 = (self.r**2).astype(np.float32)
        #: the obstacles as given (no model margin), for the point estimate; None when
        #: the margin is zero and both counts are the same
        self.r2_nominal = ((radii**2).astype(np.float32) if np.any(margins > 0) else None)
        #: the band the flow model's own error can move a position across (:meth:`_band`):
        #: a position inside the obstacle shrunk by it is inside the obstacle as given on
        #: the closed loop too, as one outside the obstacle grown by it is outside; only a
        #: sample at some step between the two needs re-simulating
        band = self._band(margins)
        self._band_is_margin = bool(np.array_equal(band, margins))
        r_band = self.r if self._band_is_margin else inflated_radii(radii, band, scenario.segments)
        self.r2_band = self.r2 if self._band_is_margin else (r_band**2).astype(np.float32)
        self.r2_deflated = (np.maximum(2.0 * radii - r_band, 0.0)**2).astype(np.float32)
        self.c32 = self.centers.astype(np.float32)
        self.grid = scenario.occupancy
        self.Mc = radii.size                                     # circles; the grid after
        self.M = self.Mc + (self.grid is not None)
        # the grid's inflation per (segment, step) for the bounds, and as given
        self.r_grid = (inflated_radii(np.array([scenario.footprint_radius]), margins,
                                      self.N)[:, :, 0] if self.grid is not None else None)
        self.r_grid_band = (self.r_grid if self._band_is_margin or self.grid is None else
                            inflated_radii(np.array([scenario.footprint_radius]), band,
                                           self.N)[:, :, 0])
        self.pdim = scenario.config.position_dim
        self.system = TrackingSystem(scenario.config)
        self.q_ref = reference_states(scenario)
        self.q_ref_f32 = self.q_ref.astype(np.float32)
        self.active = np.ones((self.N, self.L, self.M), dtype=bool)
        self._index_pairs()
        #: samples re-simulated on the true closed loop so far (:meth:`hits`)
        self.resimulated = 0
        #: samples of the estimate whose initial errors the network could not follow,
        #: followed on the closed loop instead (flow.ClosedLoopBeyond)
        self.closed_loop = 0
        self._check_plan()
        #: whether the point estimates of the samples the inflated obstacles count come
        #: from the true closed loop (:meth:`hits`); only where a margin stands for the
        #: flow model's error
        self.resimulating = bool(resimulate and self.r2_nominal is not None
                                 and flow.name != ExactFlow.name)
        self._margins = margins
        self._exact: PlanGeometry | None = None

    def _band(self, margins: np.ndarray) -> np.ndarray:
        """The part of the margin (its rows) that stands for the flow model's own error: the
        margin less an identified robot's identification margin (its model's error to the
        robot, which re-simulating on that model cannot remove, so it decides no
        re-simulation; the bounds keep the whole margin). The whole margin where the robot
        has none."""
        ident = identification_margin(self.sc.config, margins.shape[1])
        if ident is None or not np.any(ident):
            return margins
        return np.maximum(margins - segment_rows(ident, margins.shape[0]), 0.0)

    def exact(self) -> "PlanGeometry":
        """The true closed loop over the same triples (``active`` is shared), made at the
        first re-simulation: a check with nothing to re-simulate (nothing in reach, or no
        sample near an obstacle's surface) does not pay for its plan arrays."""
        if self._exact is None:
            self._exact = PlanGeometry(self.sc, ExactFlow(self.sc.config),
                                       np.zeros_like(self._margins))
            self._exact.active = self.active
        return self._exact

    def pushed(self) -> int:
        """How many segments :meth:`hits` pushes (up to the last with an active triple):
        the samples count nothing in the others."""
        return 1 + max(np.flatnonzero(self.active.any(axis=(1, 2))), default=-1)

    def _index_pairs(self) -> None:
        """The (segment, obstacle) pairs with an active step, (P, 2) in row-major order,
        and each pair's column in :meth:`clearances` ((N, M), -1 where inactive)."""
        self.pairs = np.argwhere(self.active.any(axis=1))
        self._column = np.full((self.N, self.M), -1)
        self._column[self.pairs[:, 0], self.pairs[:, 1]] = np.arange(len(self.pairs))

    def column(self, j: int, i: int) -> int:
        """Column of the pair (segment j, obstacle i) in :meth:`clearances` (-1: inactive)."""
        return int(self._column[j, i])

    def _check_plan(self) -> None:
        """Whole-plan domain: every control and the disturbance support (the samples'
        errors are checked one by one as they are pushed)."""
        de = self.unc.error_dim
        d_edge = np.asarray(self.unc.disturbance_bounds, dtype=float)[None]
        if not self.flow.domain_violation(np.zeros((0, de)), d_edge,
                                          np.asarray(self.sc.controls, dtype=float)):
            return                      # all controls at once; segment by segment to name one
        for j, u in enumerate(self.sc.controls):
            why = self.flow.domain_violation(np.zeros((0, de)), d_edge, u)
            if why:
                raise EstimateInvalid(why[1], segment=j, kind="domain")

    def chain(self, u: np.ndarray, all_steps: bool = False, positions: bool = True,
              through: int | None = None,
              start: tuple[int, np.ndarray, np.ndarray] | None = None):
        """Per pushed segment: (index j, steps (1-based), positions (S, n, p) float32 (None
        without ``positions``: the caller needs the errors only), errors at those steps,
        followed (n,) = not unknown in segment j). All steps of the segments up to
        ``through`` (default: all) with ``all_steps``, else the active steps up to the last
        active segment; ``unknown_from`` (n,) is left in ``self.unknown_from`` (N: followed
        throughout the pushed segments). ``start`` = (k, errors, followed): the same
        samples' chain continued from segment k, whose initial errors (after
        ``next_segment_errors``) and followed mask an earlier chain left (``unknown_from``
        then counts from segment k on)."""
        e, d = self.unc.from_unit(u)
        n = u.shape[0]
        self.unknown_from = np.full(n, self.N)
        first, followed = 0, np.ones(n, dtype=bool)
        if start is not None:
            first, e, followed = start
        L = self.L
        every = np.arange(1, L + 1)
        if all_steps:
            wanted = [every] * self.N
            last = self.N - 1 if through is None else through
        else:
            any_t = self.active.any(axis=2)                      # (N, L)
            wanted = [1 + np.flatnonzero(a) for a in any_t]
            last = max((j for j in range(self.N) if any_t[j].any()), default=-1)
        for j in range(first, last + 1):
            out = self.flow.outside_errors(e) & followed
            if out.any():
                self.unknown_from[out] = j
                followed = followed & ~out
                e = np.where(followed[:, None], e, 0.0)     # keep the network's inputs sane
            steps = wanted[j]
            ends_at_l = steps.size > 0 and steps[-1] == L
            at = steps if ends_at_l else np.append(steps, L)
            E = self.flow.push_at(e, d, self.sc.controls[j], at)       # (K, n, de)
            # one reduction instead of a boolean array of every value: a sum over a
            # sample's errors is finite exactly when all of them are
            with np.errstate(invalid="ignore", over="ignore"):
                finite = np.isfinite(E.sum(axis=(0, 2)))
            if not finite[followed].all():
                raise EstimateInvalid("the flow model produced non-finite values", segment=j,
                                      kind="non_finite")
            E_steps = E if ends_at_l else E[:-1]
            yield j, steps, self._positions(j, steps, E_steps) if positions else None, \
                E_steps, followed
            e = self.system.next_segment_errors(E[-1], self.sc.controls[j],
                                                self.sc.controls[min(j + 1, self.N - 1)])

    def _positions(self, j: int, steps: np.ndarray, E: np.ndarray) -> np.ndarray:
        """(S, n, p) float32 world positions of errors E (S, n, de) at segment j's steps."""
        q = self.q_ref_f32[j * self.L + steps]
        return self.system.position_from_error(E, q[:, None, :])[..., :self.pdim]

    def set_reach(self, u: np.ndarray, widen: float, clearances: bool = False
                  ) -> tuple[np.ndarray, np.ndarray] | None:
        """Activate the triples the hull of these samples' pushes, its reach radius widened
        by ``widen``, may touch (the others have probability 0 for these samples). With
        ``clearances``, also return :meth:`clearances` of ``u`` with its step counts, from
        the same pushes (the pilot's: pushing it again to the last active segment cost a
        plan of 20 segments a tenth of its check)."""
        self.active[:] = False
        kept: list[tuple] = []        # chain()'s tuples at the active steps, for clearances
        if self.M:
            gap = self._reference_gaps()
            through = self._lookahead(gap, widen)
            for j, _, _, E, followed in self.chain(u, all_steps=True, positions=False,
                                                   through=through):
                if not followed.any():
                    continue
                self.active[j] = gap.within(j, self._reach(E, followed), widen)
                steps = 1 + np.flatnonzero(self.active[j].any(axis=1))
                if clearances and steps.size:  # only these steps: a segment's push is freed
                    E_steps = E[steps - 1]
                    kept.append((j, steps, self._positions(j, steps, E_steps), E_steps,
                                 followed))
        self._index_pairs()
        if not clearances:
            return None
        return self._clearances(u.shape[0], iter(kept), steps=True)

    #: the look-ahead's widening of the corners' reach (:meth:`_lookahead`)
    LOOKAHEAD_WIDEN = 3.0

    def _lookahead(self, gap: "ReferenceGaps", widen: float) -> int:
        """The last segment :meth:`set_reach` must push its samples through (-1: none).

        The support's 2^D corners, pushed through the whole plan first (32 rows for the
        car instead of 232), bound where the samples can reach: a segment past the last
        one whose obstacles come within ``LOOKAHEAD_WIDEN`` x the corners' reach is not
        pushed. Where every corner is followed the corners are the support's extremes (the
        samples' reach equals theirs, to the last bit, on every benchmark plan); where some
        left the flow model's domain (the car's 5-sigma heading corners do after its first
        second) interior samples reached up to 1.44x as far as the followed corners (27
        benchmark cases, 4 office routes, 3 pilots each); for a triple of a skipped segment
        to be active one would have to reach ``LOOKAHEAD_WIDEN / widen`` = 2.5x as far. On
        a long route beside walls or far obstacles only the first segment or two, before
        the initial error has contracted, can reach anything: the rest costs the corners'
        push. Where no corner is followed any more, every segment from there is pushed.

        The corners' reach per segment depends on the network, the support and the
        controls only, not on the obstacles or the start: it is kept per plan prefix for
        the network flow (:meth:`_corner_reach`), so a check of a plan whose first
        segments an earlier check pushed (a repeated check, the candidates of a repair that
        share a prefix) pushes the corners through the rest only, with the same bits."""
        corners = support_corners(self.unc.support_box()[0].size)
        if corners.shape[0] == 0 or self.N == 1:       # nothing to skip in one segment
            return self.N - 1
        last = -1
        factor = max(self.LOOKAHEAD_WIDEN, widen)
        for j, reach in enumerate(self._corner_reach(corners)):
            if reach is None:
                return self.N - 1
            if gap.within(j, reach, factor).any():
                last = j
        return last

    def _corner_reach(self, corners: np.ndarray) -> list[np.ndarray | None]:
        """Per segment, the followed corners' reach radius at each step ((L,) float64,
        :meth:`_reach`), up to the first segment none is followed in (None there).

        From the flow's :class:`PrefixCache` of corner pushes where it has one (the network
        flow, keyed by its weights' state, the support and the controls so far): the
        longest cached prefix's radii, and the chain continued from its end errors."""
        cache = _corner_cache(self.flow)
        controls = np.asarray(self.sc.controls, dtype=float)
        base = self._corner_key() if cache is not None else b""
        k, entry = (0, None)
        if cache is not None:
            with _CORNER_LOCK:
                k, entry = cache.longest(base, controls)
        reach: list[np.ndarray | None] = [] if entry is None else list(entry[0])
        if entry is not None and (k == self.N or reach[-1] is None):
            return reach
        start = None if entry is None else (
            k, self.system.next_segment_errors(entry[1], controls[k - 1], controls[k]),
            entry[2])
        for j, _, _, E, followed in self.chain(corners, all_steps=True, positions=False,
                                               start=start):
            reach.append(self._reach(E, followed) if followed.any() else None)
            if cache is not None:
                with _CORNER_LOCK:
                    cache.store(base, controls, j + 1,
                                (tuple(reach), E[-1].copy(), followed.copy()))
            if reach[-1] is None:
                break
        return reach

    def _corner_key(self) -> bytes:
        """Everything the corners' pushes depend on but the controls: the network's
        weights (their state, :meth:`DensityNet.state_key`), the system's segment chaining,
        the steps per segment, the position and error dimensions and the support box."""
        lo, hi = self.unc.support_box()
        return (repr((self.flow.model.net.state_key(), type(self.system).__name__, self.L,
                      self.pdim, self.unc.error_dim, self.unc.disturbance_dim,
                      np.asarray(self.unc.active_disturbances).tolist())).encode()
                + np.ascontiguousarray(lo, dtype=float).tobytes()
                + np.ascontiguousarray(hi, dtype=float).tobytes())

    def _reach(self, E: np.ndarray, followed: np.ndarray) -> np.ndarray:
        """(L,) float64 reach radius of the followed samples' errors E (L, n, de) at a
        segment's steps (the pre-filter's, :meth:`ReferenceGaps.within`)."""
        e_pos = E[:, :, :self.pdim] if followed.all() else E[:, followed, :self.pdim]
        return reach_radius(e_pos).astype(np.float64)

    def _reference_gaps(self) -> "ReferenceGaps":
        """The distances from the reference positions to the inflated obstacles, for the
        pre-filter (:class:`ReferenceGaps`)."""
        return ReferenceGaps(self)

    def _pairs(self, j: int, steps: np.ndarray, pos: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Active (step row, circle) pairs of segment j and their squared distances (P, n)."""
        if self.Mc == 0:
            none = np.zeros(0, dtype=np.int64)
            return none, none, np.zeros((0, pos.shape[1]), dtype=np.float32)
        t_idx, o_idx = np.nonzero(self.active[j][steps - 1, :self.Mc])
        if 0 < t_idx.size == pos.shape[0] and _one_value(o_idx):
            diff = pos - self.c32[o_idx[0]]        # one obstacle at every row: no gather
        else:
            diff = pos[t_idx] - self.c32[o_idx][:, None, :]
        return t_idx, o_idx, np.einsum("pnk,pnk->pn", diff, diff)

    def clearances(self, u: np.ndarray, steps: bool = False
                   ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """(n, P) least signed distance of each sample to the (inflated) obstacle of each
        active (segment, obstacle) pair (``pairs``, :meth:`column`) over the pair's active
        steps; +inf where the sample is not followed. Only the active pairs have columns:
        a world of far obstacles costs no memory or time here. With ``steps``, also the
        (n,) number of (step, obstacle) pairs each sample is inside the inflated obstacles,
        the plan risk's count (:meth:`hits`' first array summed), from the same pushes."""
        if len(self.pairs) == 0 or u.shape[0] == 0:
            out = np.full((u.shape[0], len(self.pairs)), np.inf)
            return (out, np.zeros(u.shape[0])) if steps else out
        return self._clearances(u.shape[0], self.chain(u), steps)

    def _clearances(self, n: int, pushes: Iterator[tuple], steps: bool = False
                    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """:meth:`clearances` of n samples from their pushes (:meth:`chain`'s tuples)."""
        out = np.full((n, len(self.pairs)), np.inf)
        inside = np.zeros(n)
        for j, at, pos, _, followed in pushes:
            if self.grid is not None and self._column[j, self.Mc] >= 0:
                out[:, self._column[j, self.Mc]] = self._grid_clearance(j, at, pos, followed,
                                                                        inside)
            t_idx, o_idx, d2 = self._pairs(j, at, pos)
            if t_idx.size == 0:
                continue
            step_col = at[t_idx] - 1                           # each pair's step column
            if steps:       # the predicate of hits(), on the same float32 distances
                hit = d2 < self.r2[j][step_col, o_idx][:, None]
                inside += np.where(followed, np.count_nonzero(hit, axis=0), 0)
            dist = np.sqrt(d2) - self.r[j][step_col, o_idx][:, None]
            dist[:, ~followed] = np.inf
            if _one_value(o_idx):                              # one obstacle: one minimum
                out[:, self._column[j, o_idx[0]]] = dist.min(axis=0)
                continue
            order = np.argsort(o_idx, kind="stable")           # group the pairs by obstacle
            cols, starts = np.unique(o_idx[order], return_index=True)
            out[:, self._column[j, cols]] = np.minimum.reduceat(dist[order], starts, axis=0).T
        return (out, inside) if steps else out

    def hits(self, u: np.ndarray, resimulate: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """(inflated, nominal): each (n, N, L), the number of obstacles each sample is
        inside per step, with the obstacles inflated by the model margin and as given (the
        same array when the margin is zero); 0 for samples not followed, which
        ``self.unknown_from`` tells. ``resimulate=False``: the flow model's counts only
        (no re-simulation of the inflated hits, :meth:`_resimulate`)."""
        out = np.zeros((u.shape[0], self.N, self.L), dtype=np.float32)
        nominal = out if self.r2_nominal is None else np.zeros_like(out)
        if self.M == 0:
            self.unknown_from = np.full(u.shape[0], self.N)
            return out, nominal
        # samples at some step between the shrunk and the inflated obstacle (re-simulated)
        between = np.zeros(u.shape[0], dtype=bool) if self.resimulating else None
        for j, steps, pos, _, followed in self.chain(u):
            if self.grid is not None:
                self._grid_hits(j, steps, pos, followed, out, nominal, between)
            t_idx, o_idx, d2 = self._pairs(j, steps, pos)
            if t_idx.size == 0:
                continue
            # the pairs come grouped by step (row-major nonzero): one sum per step
            rows, starts = np.unique(t_idx, return_index=True)
            step_col = steps[t_idx] - 1                        # each pair's step column
            r2 = self.r2[j][step_col, o_idx]

            one_each = rows.size == t_idx.size           # one obstacle per step: no sum

            def count(inside: np.ndarray) -> np.ndarray:
                inside[:, ~followed] = False
                inside = inside.astype(np.float32)
                return (inside if one_each else np.add.reduceat(inside, starts, axis=0)).T

            inflated = d2 < r2[:, None]
            if between is not None:
                grown = (inflated if self._band_is_margin
                         else d2 < self.r2_band[j][step_col, o_idx][:, None])
                between |= (grown & (d2 >= self.r2_deflated[j][step_col, o_idx][:, None])
                            ).any(axis=0) & followed
            out[:, j, steps[rows] - 1] += count(inflated)
            if self.r2_nominal is not None:
                nominal[:, j, steps[rows] - 1] += count(d2 < self.r2_nominal[o_idx][:, None])
        if between is not None and resimulate:
            self._resimulate(u, out, nominal, np.flatnonzero(between))
        return out, nominal

    def _resimulate(self, u: np.ndarray, out: np.ndarray, nominal: np.ndarray,
                    rows: np.ndarray) -> None:
        """Nominal counts from the true closed loop for the samples ``rows``, those at some
        step between an obstacle shrunk by the flow model's error band and the one grown by
        it (:meth:`_band`; multi-fidelity: the network screens, the model decides).

        The band bounds the flow model's position error to its closed loop (a calibrated
        quantile), so a position clear of the grown obstacle is clear of it on that loop
        too, and one inside the shrunk obstacle is inside it there: only a sample between
        the two at some step can change its nominal count. (An identified robot's model
        error to the robot is in the margin of the bounds, not in the band: re-simulating on
        the identified loop would not remove it.) Near a rare event the network's
        millimetres move the point estimate by tens of percent; the true loop does not.
        A trajectory's steps are centimetres apart, so most of the samples that enter an
        obstacle have no step in the few millimetres between (the same margin the bound
        already rests on decides them). These samples' bound counts become at least their
        true counts, so every point estimate stays at most its bound. Segments the flow
        model could not follow stay unknown (their mass is bounded apart)."""
        if rows.size == 0:
            return
        exact, _ = self.exact().hits(u[rows])
        unknown = np.arange(self.N)[None, :] >= self.unknown_from[rows][:, None]
        exact[unknown] = 0.0
        nominal[rows] = exact
        out[rows] = np.maximum(out[rows], exact)
        self.resimulated += rows.size

    def worker_copy(self) -> "PlanGeometry":
        """A copy for another thread: the arrays of the plan are shared (read only while
        samples are counted), the per-call state (``unknown_from``, ``resimulated``, the
        true loop's) is its own."""
        out = copy.copy(self)
        out.resimulated = 0
        if self.resimulating:                   # made once, here, not by every thread
            out._exact = copy.copy(self.exact())
        return out

    def _grid_rows(self, j: int, steps: np.ndarray) -> np.ndarray:
        """Rows of ``steps`` (segment j's pushed steps) at which the grid is active."""
        return np.flatnonzero(self.active[j, steps - 1, self.Mc])

    def _grid_hits(self, j: int, steps: np.ndarray, pos: np.ndarray, followed: np.ndarray,
                   out: np.ndarray, nominal: np.ndarray, between: np.ndarray | None) -> None:
        """Add the grid's 0/1 to ``out`` (inflated) and ``nominal`` at the active steps;
        mark in ``between`` the samples whose footprint, shrunk by the margin, is clear
        where the inflated one collides (:meth:`_resimulate`)."""
        rows = self._grid_rows(j, steps)
        if rows.size == 0:
            return
        p = pos[rows]                                                  # (S, n, pdim)
        cols = steps[rows] - 1
        r = self.r_grid[j, cols][:, None]
        at = self.grid.locate(p)                   # once for the three radii below
        hit = self.grid.collides(p, r, located=at) & followed
        out[:, j, cols] += hit.T
        if nominal is not out:
            nominal[:, j, cols] += (self.grid.collides(p, self.sc.footprint_radius,
                                                       located=at) & followed).T
        if between is not None and hit.any():
            rb = self.r_grid_band[j, cols][:, None]
            grown = hit if self._band_is_margin else (
                self.grid.collides(p, rb, located=at) & followed)
            shrunk = np.maximum(2.0 * self.sc.footprint_radius - rb, 0.0)
            between |= (grown & ~self.grid.collides(p, shrunk, located=at)).any(axis=0)

    def _grid_clearance(self, j: int, steps: np.ndarray, pos: np.ndarray,
                        followed: np.ndarray, inside: np.ndarray) -> np.ndarray:
        """(n,) least clearance to the inflated grid over segment j's active steps, negative
        exactly for the samples :meth:`collides` counts (the proposal's hits); +inf where
        the grid is not active or the sample not followed. Adds the steps each followed
        sample is inside to ``inside``."""
        rows = self._grid_rows(j, steps)
        if rows.size == 0:
            return np.full(pos.shape[1], np.inf)
        p = pos[rows]
        r = self.r_grid[j, steps[rows] - 1][:, None]
        at = self.grid.locate(p)
        c = self.grid.clearance(p, located=at) - r
        hit = self.grid.collides(p, r, located=at)
        inside += np.where(followed, np.count_nonzero(hit, axis=0), 0)
        c = np.where(hit, np.minimum(c, -1e-9), np.maximum(c, 1e-9)).min(axis=0)
        return np.where(followed, c, np.inf)


class ReferenceGaps:
    """The pre-filter's distances from the reference position at each step to each
    inflated obstacle: the circles' surfaces, and a lower bound for the grid (never more
    than the true distance, so the pre-filter never drops a reachable step).

    A spatial cull keeps a world of far circles from costing a distance per (segment,
    step, circle): per segment, each circle's distance to the bounding box of the
    segment's reference positions, less its largest inflated radius there, bounds its gap
    at every step from below; :meth:`within` computes the gaps at the steps only for the
    circles whose bound comes within the reach. The others' gaps exceed it too (the bound
    is below each step's gap, to rounding far inside :data:`CULL_SLACK`), so the answer is
    the one the gaps of every circle give, bitwise."""

    #: [m] added to the reach a circle's lower bound is compared with (rounding)
    CULL_SLACK = 1e-9

    def __init__(self, geo: PlanGeometry):
        self.geo = geo
        self.p_ref = geo.q_ref[1:, :geo.pdim].reshape(geo.N, geo.L, geo.pdim)
        self.grid_gap = (geo.grid.distance_lower_bound(self.p_ref) - geo.r_grid
                         if geo.grid is not None else None)               # (N, L)
        if geo.Mc:
            lo, hi = self.p_ref.min(axis=1), self.p_ref.max(axis=1)      # (N, p)
            c = geo.centers[None]
            outside = np.maximum(np.maximum(lo[:, None] - c, c - hi[:, None]), 0.0)
            box = np.sqrt(np.einsum("nmk,nmk->nm", outside, outside))
            self.lower = box - geo.r[..., :geo.Mc].max(axis=1)            # (N, Mc)

    def within(self, j: int, reach: np.ndarray, widen: float) -> np.ndarray:
        """(L, M) whether each obstacle's gap at segment j's steps is within the reach
        radius ``reach`` (L,) there, widened by ``widen``."""
        geo = self.geo
        limit = widen * reach[:, None]
        out = np.zeros((geo.L, geo.M), dtype=bool)
        if geo.Mc:
            near = np.flatnonzero(self.lower[j] < limit.max() + self.CULL_SLACK)
            if near.size:
                gap = center_distances(self.p_ref[j], geo.centers[near]) - geo.r[j][:, near]
                out[:, near] = gap < limit
        if self.grid_gap is not None:
            out[:, geo.Mc] = self.grid_gap[j] < limit[:, 0]
        return out


#: corner pushes kept per network flow (:meth:`PlanGeometry._corner_reach`): plan prefixes
#: of about a kilobyte each, while the flow lives
_CORNER_CACHES: "weakref.WeakKeyDictionary[NetworkFlow, PrefixCache]" = (
    weakref.WeakKeyDictionary())
_CORNER_LOCK = threading.Lock()
#: prefixes kept per flow
CORNER_CACHE_ENTRIES = 4096


def _corner_cache(flow: "FlowModel") -> PrefixCache | None:
    """The network flow's cache of corner pushes (made on first use); None for another
    flow (the exact loop, or the network beside the closed loop: made per check)."""
    if type(flow) is not NetworkFlow:
        return None
    with _CORNER_LOCK:
        cache = _CORNER_CACHES.get(flow)
        if cache is None:
            cache = _CORNER_CACHES[flow] = PrefixCache(CORNER_CACHE_ENTRIES)
    return cache


def clear_corner_cache(flow: "FlowModel") -> None:
    """Forget the flow's corner pushes: the next check pushes the corners through its whole
    plan, as a first check does (benchmarks time both)."""
    with _CORNER_LOCK:
        _CORNER_CACHES.pop(flow, None)


def _one_value(idx: np.ndarray) -> bool:
    """Whether a non-empty index array holds a single value (one obstacle's pairs)."""
    return bool(idx[0] == idx[-1] and (idx == idx[0]).all())


def support_corners(D: int) -> np.ndarray:
    """The 2^D corners of the unit cube of the support (none beyond 12 dimensions): random
    samples of the support miss its faces, where the farthest reach is."""
    return np.array(list(product((0.0, 1.0), repeat=D))) if D <= 12 else np.zeros((0, D))
