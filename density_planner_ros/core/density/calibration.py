"""How far the learned flow's positions can be from the true closed loop's: a calibrated
per-step bound, stored in the checkpoint and used as an obstacle margin by every check.

A rare-event risk (1e-5 .. 1e-3) is decided by a thin set of initial states, so a few
millimetres of flow error can move it by 2x. The network's position error is therefore
measured against the exact closed loop on held-out draws from the *operating*
distribution, not the training box:

* initial errors uniform over the default support (``truncation_sigma`` x the default
  std, within the training box), which over-weights the support's rim where rare events
  are decided; disturbances uniform within the default bounds; reference controls
  uniform within the control limits, a new one per segment;
* ``segments`` chained segments (the network pushed on its own outputs, as the
  estimators do, against the exact chained rollout), so the error carried from one
  segment into the next is included. A draw whose errors leave the training box at a
  segment's end is not continued (the estimators refuse such a plan as invalid); how many
  were not is recorded.

Two scores per draw and step t (1..horizon): the world-frame position error at step t of
its first segment (which starts from the initial distribution itself, without model error)
and the largest at step t of its chained segments (which start from the network's own
earlier output). The stored bounds are the split conformal quantiles of each: the
ceil((n+1) * coverage)-th smallest of n draws, at least the score of a new draw from the
same distribution with probability ``coverage`` (for exchangeable draws). The checks
inflate each obstacle at step t of a plan's first segment by the first bound, at step t
of a later segment by the chained one.

**By reference speed.** A network's error is not the same across its controls: a robot
identified from runs at 0.3-1.2 m/s is an extrapolation near rest, and its network's
error there (10 cm and more) would inflate every obstacle of every check. So the record
also holds, for each speed floor of :data:`SPEED_FLOORS` above the lowest speed limit,
the same two quantiles over the draws whose reference speed is at least the floor on
every one of their segments (``by_min_speed``): the draws are independent, and those
selected by their own controls are independent draws of the plans with that property,
so each quantile has its coverage for them. A check's segment k takes the record of the
largest floor the lowest reference speed of segments 0..k reaches (a segment's error
depends on the controls up to it; :func:`~.margins.stored_margin`,
:meth:`~.flow.NetworkFlow.margin`); one slower than every floor takes the bound over all
draws.
"""
from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from density_planner_ros.core.density.flow import ExactFlow
from density_planner_ros.core.model.config import ConfigError, SystemConfig
from density_planner_ros.core.model.systems import TrackingSystem

#: Default coverage of the stored quantile and number of calibration draws.
DEFAULT_COVERAGE = 0.99
DEFAULT_DRAWS = 20_000
#: Calibration draws use seeds from this offset on, away from the training data's seeds.
SEED_OFFSET = 9_000
#: Reference speed floors [m/s] of the per-speed bounds (module doc), each kept where at
#: least :data:`MIN_FLOOR_DRAWS` draws reach it.
SPEED_FLOORS = (0.1, 0.3, 0.6, 1.0)
MIN_FLOOR_DRAWS = 1_000


def conformal_quantile(scores: np.ndarray, coverage: float) -> np.ndarray:
    """Split conformal quantile along axis 0: the ceil((n+1) coverage)-th smallest score
    (inf when n is too small for that coverage)."""
    n = scores.shape[0]
    k = math.ceil((n + 1) * coverage)
    if k > n:
        return np.full(scores.shape[1:], np.inf)
    return np.sort(scores, axis=0)[k - 1]


def position_error(config: SystemConfig | TrackingSystem, e_a: np.ndarray, e_b: np.ndarray
                   ) -> np.ndarray:
    """World-frame distance between the robots whose tracking errors to the same reference
    state are ``e_a`` and ``e_b`` (independent of the reference pose); ``config`` may be
    the closed loop itself (one being identified has no robot file yet)."""
    sys = config if isinstance(config, TrackingSystem) else TrackingSystem(config)
    ref = np.zeros(sys.n)
    return np.linalg.norm(sys.position_from_error(np.asarray(e_a, float), ref)
                          - sys.position_from_error(np.asarray(e_b, float), ref), axis=-1)


def _bound_rows(scores: np.ndarray, coverage: float, segments: int
                ) -> tuple[np.ndarray, np.ndarray]:
    """The first-segment and chained bounds of ``scores`` (2, draws, steps): their conformal
    quantiles (the first segment's for both when there is no chained one)."""
    first = conformal_quantile(scores[0], coverage)
    return first, conformal_quantile(scores[1], coverage) if segments > 1 else first


def by_min_speed(scores: np.ndarray, min_speed: np.ndarray, speed_limit: float,
                 coverage: float, segments: int) -> list[dict[str, Any]]:
    """The calibration's per-speed records (module doc): for each floor of
    :data:`SPEED_FLOORS` above ``speed_limit`` (the lowest reference speed) that at least
    :data:`MIN_FLOOR_DRAWS` draws reach on every segment (``min_speed``: each draw's
    lowest), the conformal quantiles of those draws' ``scores`` (2, draws, steps)."""
    out = []
    for floor in SPEED_FLOORS:
        sel = min_speed >= floor
        if floor <= speed_limit or sel.sum() < MIN_FLOOR_DRAWS:
            continue
        first, chained = _bound_rows(scores[:, sel], coverage, segments)
        out.append({"min_speed": float(floor), "draws": int(sel.sum()),
                    "first_segment": [float(v) for v in first],
                    "chained_segments": [float(v) for v in chained],
                    "max_bound": float(max(first.max(), chained.max()))})
    return out


def calibrate(flow: Any, config: SystemConfig, *, draws: int = DEFAULT_DRAWS,
              coverage: float = DEFAULT_COVERAGE, segments: int = 3, seed: int = 0,
              chunk: int = 5000) -> dict[str, Any]:
    """Measure ``flow`` against the exact closed loop; return the calibration record.

    The record (stored as ``metadata["calibration"]`` of a checkpoint) holds the per-step
    bound, its coverage, the draws and the operating distribution they came from, and for
    the record the median and maximum scores.
    """
    if not (isinstance(draws, int) and draws >= 100):
        raise ConfigError(f"calibration draws must be an integer >= 100, got {draws!r}")
    if not (0.5 <= coverage < 1):
        raise ConfigError(f"calibration coverage must be in [0.5, 1), got {coverage!r}")
    if not (isinstance(segments, int) and segments >= 1):
        raise ConfigError("calibration segments must be an integer >= 1")
    t0 = time.perf_counter()
    exact = ExactFlow(config)
    rng = np.random.default_rng([SEED_OFFSET, seed])
    box = np.asarray(flow.model.config["training"]["error_box"], dtype=float)
    half = np.minimum(config.truncation_sigma * np.asarray(config.initial_std), box)
    bounds = np.asarray(config.disturbance_bounds, dtype=float)
    lo, hi = np.asarray(config.control_low), np.asarray(config.control_high)
    T = flow.horizon
    tr = flow.model.config["training"]
    err_box = np.asarray(tr["error_box"], dtype=float)
    scores = np.zeros((2, draws, T))            # first segment, chained segments
    min_speed = np.full(draws, np.inf)          # each draw's lowest reference speed
    dropped = 0
    for s in range(0, draws, chunk):
        n = min(chunk, draws - s)
        e_net = rng.uniform(-half, half, size=(n, half.size))
        e_ex = e_net.copy()
        d = rng.uniform(-1.0, 1.0, size=(n, bounds.size)) * bounds
        worst = np.zeros((2, n, T))
        alive = np.arange(n)
        for k in range(segments):
            u_all = rng.uniform(lo, hi, size=(n, lo.size))
            min_speed[s:s + n] = np.minimum(min_speed[s:s + n], u_all[:, 0])
            u = u_all[alive]
            pe = flow.push(e_net, d[alive], u, T).e.astype(float)
            px = exact.push(e_ex, d[alive], u, T).e
            row = min(k, 1)
            worst[row, alive] = np.maximum(worst[row, alive],
                                           position_error(config, pe[1:], px[1:]).T)
            # the network goes on from its own output, as the estimators chain it; a draw
            # whose errors leave the training box could not be checked (the estimators
            # refuse it as invalid), so it is not continued
            keep = np.all(np.abs(pe[-1]) <= err_box, axis=1)
            dropped += int((~keep).sum())
            alive, e_net, e_ex = alive[keep], pe[-1][keep], px[-1][keep]
        scores[:, s:s + n] = worst
    q_first, q_chained = _bound_rows(scores, coverage, segments)
    by_speed = by_min_speed(scores, min_speed, float(lo[0]), coverage, segments)
    return {"coverage": float(coverage), "draws": int(draws), "segments": int(segments),
            "seed": int(seed), "fingerprint": flow.model.fingerprint,
            "first_segment": [float(v) for v in q_first],
            "chained_segments": [float(v) for v in q_chained],
            "max_bound": float(max(q_first.max(), q_chained.max())),
            "by_min_speed": by_speed,
            "median_score": float(np.median(scores)), "max_score": float(scores.max()),
            "not_continued": int(dropped),
            "operating_distribution": {
                "initial_error": f"uniform over +-{half.tolist()} (truncation_sigma "
                                 f"{config.truncation_sigma} x initial_std, within the "
                                 f"training box)",
                "disturbance": f"uniform over +-{bounds.tolist()}",
                "controls": "uniform within the control limits, one per segment; "
                            "by_min_speed: the draws whose reference speed is at least "
                            "min_speed on every segment"},
            "compute_time_s": time.perf_counter() - t0}
