"""What a risk check says: estimates, error bars, upper bounds and the verdict.

Two quantities per segment and per plan, from the same samples:

* the **risk** of the paper's Eq. 3, ``sum over steps and obstacles of P_t(O_i)``: the
  expected number of (step, obstacle) pairs the robot spends inside an obstacle. It is a
  sum of probabilities, not a probability, and can exceed 1; the paper's threshold rule
  (``risk <= gamma``) is applied to it;
* the **collision probability**: the probability that the robot touches an obstacle at
  some step (of the segment, or of the plan). It is at most the risk.

Each comes with a standard error and a one-sided upper confidence bound at level
``confidence``. The verdict is decided on the bound: a segment is ``safe`` when the upper
bound of the risk of the plan prefix through it (segments ``0..j``) is at most the
threshold, the plan when the bound of its whole risk is. How a bound was obtained is
stated in :attr:`RiskResult.bound`; every bound also carries the Gaussian mass the
truncated initial support leaves out (``excluded_mass``), counted once.
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Sequence

import numpy as np
from scipy.special import betaincinv, gammaincinv, ndtri

#: Kinds of :class:`EstimateInvalid` (``RiskResult.invalid_kind``).
#: ``stale``: a node refused the check for when its inputs arrived (a plan or estimate
#: stamped too long ago or in the future), not for what they hold; ``unavailable``: no
#: checker answered (none advertised, or not yet active; a busy one that timed out is not): nothing was judged
INVALID_KINDS = ("input", "domain_start", "domain", "non_finite", "degenerate", "no_margin",
                 "numerical", "stale", "unavailable")

#: Default confidence of the one-sided upper bounds.
DEFAULT_CONFIDENCE = 0.95


class EstimateInvalid(RuntimeError):
    """The risk could not be computed; the result is invalid and the plan unsafe.

    ``segment`` is the plan segment where the estimate broke down (None: not segment
    specific); ``kind`` one of :data:`INVALID_KINDS`. ``domain_start`` means the samples
    entering ``segment`` already lie outside the flow model's domain, so the cause is in
    the segments before it (a caller repairing segments uses this, never the text).
    """

    def __init__(self, message: str, *, segment: int | None = None, kind: str = "numerical"):
        super().__init__(message if segment is None else f"segment {segment}: {message}")
        if kind not in INVALID_KINDS:
            raise ValueError(f"unknown invalid kind {kind!r}")
        self.segment = segment
        self.kind = kind


@dataclass
class SegmentRisk:
    """One segment: its own risk and collision probability, and the bound of its prefix."""

    index: int
    risk: float                      #: Eq. 3 sum over the segment's steps and obstacles
    per_step: np.ndarray             #: sum over obstacles of P_t(O_i), t = 1..L
    safe: bool                       #: prefix_upper <= threshold
    compute_time_s: float
    # bounds default to NaN, "unknown": a consumer treats an unknown bound as unsafe
    std_error: float = math.nan      #: of ``risk``
    risk_upper: float = math.nan     #: upper bound of this segment's own risk
    prefix_upper: float = math.nan   #: upper bound of the risk of segments 0..index
    #: P(touching an obstacle during this segment); NaN where the estimator has no
    #: trajectories (interpolation estimators), then only the upper bound is given
    collision_probability: float = math.nan
    collision_probability_upper: float = 1.0

    def to_dict(self) -> dict[str, Any]:
        return {"index": self.index, "risk": self.risk, "per_step": self.per_step.tolist(),
                "safe": self.safe, "compute_time_s": self.compute_time_s,
                "std_error": _json_number(self.std_error),
                "risk_upper": _json_number(self.risk_upper),
                "prefix_upper": _json_number(self.prefix_upper),
                "collision_probability": _json_number(self.collision_probability),
                "collision_probability_upper": _json_number(self.collision_probability_upper)}


def _json_number(value: float) -> float | None:
    """A finite float, or None (JSON has no NaN or infinity)."""
    return float(value) if math.isfinite(value) else None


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
    confidence: float = DEFAULT_CONFIDENCE
    model_margin: float = 0.0        #: m, largest obstacle inflation for the flow's error
    excluded_mass: float = 0.0       #: Gaussian mass outside the truncated support
    std_error: float = 0.0           #: of ``total_risk``
    total_risk_upper_value: float = math.inf
    collision_probability: float = math.nan
    collision_probability_upper_value: float = 1.0
    bound: str = ""                  #: how the upper bounds were obtained
    invalid_segment: int | None = None
    invalid_kind: str = ""
    samples_used: int = 0            #: samples actually drawn (adaptive estimators)
    #: estimated mass of initial states the flow model could not follow (their errors left
    #: its domain); already in the bounds
    unknown_mass: float = 0.0
    #: samples whose point-estimate counts came from the true closed loop instead of the
    #: flow model (the ones inside an inflated obstacle; 0 without re-simulation)
    resimulated: int = 0
    #: samples of the estimate whose initial errors lie outside the region the network was
    #: calibrated on, followed on the robot's closed loop instead (a support wider than
    #: the training box)
    closed_loop_samples: int = 0

    @property
    def total_risk(self) -> float:
        if not self.valid:
            return math.inf
        return float(sum(s.risk for s in self.segments))

    @property
    def total_risk_upper(self) -> float:
        return self.total_risk_upper_value if self.valid else math.inf

    @property
    def collision_probability_upper(self) -> float:
        return self.collision_probability_upper_value if self.valid else 1.0

    @property
    def safe(self) -> bool:
        return self.valid and self.total_risk_upper <= self.threshold

    def to_dict(self) -> dict[str, Any]:
        ok = self.valid
        cp = self.collision_probability
        return {"total_risk": self.total_risk if ok else None, "safe": self.safe,
                "valid": ok, "reason": self.reason, "threshold": self.threshold,
                "estimator": self.estimator, "flow": self.flow, "samples": self.samples,
                "samples_used": self.samples_used,
                "total_risk_upper": self.total_risk_upper if ok else None,
                "std_error": self.std_error if ok else None,
                "collision_probability": None if (not ok or math.isnan(cp)) else cp,
                "collision_probability_upper": self.collision_probability_upper if ok else None,
                "confidence": self.confidence, "model_margin": self.model_margin,
                "excluded_mass": self.excluded_mass, "unknown_mass": self.unknown_mass,
                "resimulated": self.resimulated,
                "closed_loop_samples": self.closed_loop_samples,
                "bound": self.bound,
                "invalid_segment": self.invalid_segment, "invalid_kind": self.invalid_kind,
                "segments": [s.to_dict() for s in self.segments],
                "compute_time_s": self.compute_time_s}


def invalid_result(reason: str, threshold: float, estimator: str = "", samples: int = 0,
                   kind: str = "input") -> RiskResult:
    """An invalid result (never safe); ``kind`` one of :data:`INVALID_KINDS`."""
    return RiskResult(estimator, "", samples, threshold, valid=False, reason=reason,
                      invalid_kind=kind)


def _qhull_errors() -> tuple[type, ...]:
    """scipy.spatial's QhullError, once scipy.spatial is loaded: only the estimators that
    build hulls (stepwise.py, which imports it) raise it, and importing scipy.spatial for
    every other estimate would cost about 0.1 s of CPU per process."""
    spatial = sys.modules.get("scipy.spatial")
    return (spatial.QhullError,) if spatial is not None else ()


def guarded_estimate(result: RiskResult, run: Callable[[RiskResult], None]) -> RiskResult:
    """Fill ``result`` with ``run`` and time it; numerical trouble (an invalid estimate, a
    degenerate hull, overflow) makes it invalid with a one-line reason instead of raising."""
    t_start = time.perf_counter()
    try:
        run(result)
    except Exception as exc:
        qhull = _qhull_errors()             # loaded by now if ``run`` built a hull
        if not isinstance(exc, (EstimateInvalid, FloatingPointError, ValueError, *qhull)):
            raise
        result.valid = False
        result.reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        result.invalid_segment = getattr(exc, "segment", None)
        result.invalid_kind = getattr(exc, "kind", "numerical")
        if isinstance(exc, qhull):
            result.invalid_kind = "degenerate"
    result.compute_time_s = time.perf_counter() - t_start
    return result


# ----------------------------------------------------------------- bounds
def z_value(confidence: float) -> float:
    """Quantile of the standard normal for a one-sided bound at ``confidence``."""
    return float(ndtri(confidence))


def poisson_ratio(count: int, confidence: float) -> float:
    """Upper confidence bound of a Poisson mean over the observed ``count`` (>= 1).

    Where an estimate rests on a few contributing samples the normal bound is too short;
    if those samples had equal weights the estimate would scale with their count, whose
    exact (Garwood) upper bound is ``chi2_{2(k+1)}(confidence) / 2``, the inverse regularised
    lower incomplete gamma function of k + 1 at ``confidence`` (the same number as scipy's
    ``chi2.ppf`` to 1e-12, at a hundredth of its cost: a check calls it per segment).
    """
    return float(gammaincinv(count + 1, confidence) / count)


def zero_count_bound(n: int, confidence: float) -> float:
    """Upper confidence bound of a probability none of ``n`` plain (unweighted) samples hit:
    the Poisson (Garwood) bound of 0 events over n, -ln(1 - confidence) / n (the "rule of
    three" at 95 %)."""
    return -math.log(1.0 - confidence) / max(n, 1)


def clopper_pearson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided Clopper-Pearson interval of a binomial rate k / n at ``confidence``: beta
    quantiles by ``betaincinv``, what ``scipy.stats.beta.ppf`` computes (the same bits),
    without importing scipy.stats (about 0.6 s)."""
    a = 1.0 - confidence
    lo = 0.0 if k == 0 else float(betaincinv(k, n - k + 1, a / 2))
    hi = 1.0 if k == n else float(betaincinv(k + 1, n - k, 1 - a / 2))
    return lo, hi


def mean_rate_interval(counts: Sequence[int], trials: Sequence[int],
                       confidence: float = 0.95) -> tuple[float, float]:
    """Interval of the mean of several binomial rates ``counts[i] / trials[i]``.

    With equal ``trials`` the mean is the pooled rate and the interval its Clopper-Pearson
    one. Otherwise the mean is a weighted sum of counts (weight 1 / (m n_i)) and the
    interval is Fay and Feuer's gamma interval for such sums (Stat. Med. 16, 1997, the
    one for directly standardised rates): exact Poisson (Garwood) when the weights are
    equal, conservative for binomial counts, whose variance is below the Poisson one."""
    k = np.asarray(counts, dtype=float)
    n = np.asarray(trials, dtype=float)
    if k.size == 0 or k.shape != n.shape or np.any(n < 1) or np.any(k < 0) or np.any(k > n):
        raise ValueError("counts and trials must be equally long, 0 <= count <= trials")
    if np.all(n == n[0]):
        return clopper_pearson(int(k.sum()), int(n.sum()), confidence)
    a = 1.0 - confidence
    w = 1.0 / (k.size * n)
    y, v, wm = float(w @ k), float(w**2 @ k), float(w.max())
    lo = 0.0 if y == 0 else v / y * float(gammaincinv(y * y / v, a / 2))
    vu, yu = v + wm * wm, y + wm
    hi = vu / yu * float(gammaincinv(yu * yu / vu, 1 - a / 2))
    return lo, min(hi, 1.0)


def upper_bound(mean: float, se: float, contributing: int, confidence: float,
                extra: float) -> float:
    """One-sided bound: the larger of the normal bound and, on few contributing samples,
    the Poisson bound of their count; plus ``extra`` (the excluded tail mass)."""
    up = mean + z_value(confidence) * se
    if contributing > 0 and mean > 0:
        up = max(up, mean * poisson_ratio(contributing, confidence))
    return float(up + extra)


@dataclass
class WeightedTally:
    """Running sums of weighted per-trajectory counts, for estimators whose samples are
    whole trajectories (importance sampling, Monte Carlo): estimates, standard errors and
    bounds of every segment, every prefix and the plan from the same draws.

    Per sample k with weight w_k: h_kj = number of (step, obstacle) pairs of segment j
    inside an obstacle, H_kj = sum over segments <= j, c_kj = 1{h_kj > 0},
    a_kj = 1{H_kj > 0}. The estimates are means over the samples of w h, w H, w c, w a.

    A sample the flow model could not follow from segment f on (its errors left the
    model's domain) counts no hits from f on; o_kj = 1{f <= j} marks it, and the mean of
    w o (the mass of such initial states) is added, with its own bound, to every bound
    from segment f on: each such state counted as touching once.
    """

    segments: int
    steps: int
    n: int = 0
    per_step: np.ndarray = field(init=False)
    sums: dict[str, np.ndarray] = field(init=False)

    def __post_init__(self) -> None:
        N = self.segments
        self.per_step = np.zeros((N, self.steps))
        self.sums = {k: np.zeros(N) for k in ("h", "h2", "H", "H2", "c", "c2", "a", "a2",
                                              "o", "o2", "nh", "nH", "nc", "na", "no")}

    def add(self, w: np.ndarray, hits: np.ndarray, unknown_from: np.ndarray | None = None
            ) -> None:
        """w (n,), hits (n, J, L): number of obstacles each sample is inside per step of the
        first J <= N segments (none in the others); unknown_from (n,): the segment from
        which a sample was not followed (N: never)."""
        self.merge(self.partial(w, hits, unknown_from))

    def partial(self, w: np.ndarray, hits: np.ndarray, unknown_from: np.ndarray | None = None
                ) -> tuple[int, np.ndarray | None, dict[str, np.ndarray]]:
        """:meth:`add`'s sums of one batch, without adding them (another thread may compute
        them; :meth:`merge` adds them, batch by batch in order: the same sums, bitwise)."""
        if hits.size == 0:
            return w.shape[0], None, {}
        # hits may hold the first J <= N segments only (the rest count nothing): the
        # per-step sums of those, every per-segment sum over all N, the same bits
        J = hits.shape[1]
        per_step = np.zeros((self.segments, self.steps))
        per_step[:J] = np.einsum("n,njl->jl", w, hits)
        h = np.zeros((w.shape[0], self.segments))  # (n, N)
        h[:, :J] = hits.sum(axis=2)
        H = np.cumsum(h, axis=1)
        if unknown_from is None:
            unknown_from = np.full(w.shape[0], self.segments)
        o = unknown_from[:, None] <= np.arange(self.segments)[None, :]
        sums = {}
        for key, x in (("h", h), ("H", H), ("c", h > 0), ("a", H > 0), ("o", o)):
            wx = w[:, None] * x
            sums[key] = wx.sum(axis=0)
            sums[key + "2"] = (wx * wx).sum(axis=0)
            sums["n" + key] = (x > 0).sum(axis=0)
        return w.shape[0], per_step, sums

    def merge(self, part: tuple[int, np.ndarray | None, dict[str, np.ndarray]]) -> None:
        """Add one batch's :meth:`partial` sums."""
        n, per_step, sums = part
        self.n += n
        if per_step is None:
            return
        self.per_step += per_step
        for key, value in sums.items():
            self.sums[key] += value

    def _stats(self, key: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = max(self.n, 1)
        mean = self.sums[key] / n
        var = np.maximum(self.sums[key + "2"] / n - mean**2, 0.0) / max(n - 1, 1)
        return mean, np.sqrt(var), self.sums["n" + key]

    def unknown_mass(self) -> float:
        """Estimated probability of the initial states the flow model could not follow."""
        return float(self._stats("o")[0][-1])

    def segments_out(self, threshold: float, confidence: float, excluded: float,
                     times: list[float], floors: np.ndarray | None = None
                     ) -> tuple[list[SegmentRisk], dict[str, float]]:
        """The segments and the plan's figures (total std error, bounds, touch probability).

        ``floors`` (N,): per segment, the least upper bound a figure that no sample
        contributed to may claim (:func:`zero_count_bound` where plain samples could reach
        an obstacle but none did; 0 where nothing is in reach); a prefix and the plan take
        the largest floor of their segments."""
        h, h_se, h_n = self._stats("h")
        H, H_se, H_n = self._stats("H")
        c, c_se, c_n = self._stats("c")
        a, a_se, a_n = self._stats("a")
        o, o_se, o_n = self._stats("o")
        n = max(self.n, 1)
        # the unknown mass of states not followed by segment j, bounded like the rest
        extra = [excluded + (upper_bound(o[j], o_se[j], int(o_n[j]), confidence, 0.0)
                             if o_n[j] else 0.0) for j in range(self.segments)]
        floor = np.zeros(self.segments) if floors is None else np.asarray(floors, float)
        prefix_floor = np.maximum.accumulate(floor)

        def bound(mean: float, se: float, count: float, j: int, least: float) -> float:
            up = upper_bound(mean, se, int(count), confidence, extra[j])
            return max(up, least + extra[j]) if count == 0 else up

        out = []
        for j in range(self.segments):
            prefix_up = bound(H[j], H_se[j], H_n[j], j, prefix_floor[j])
            out.append(SegmentRisk(
                j, float(h[j]), self.per_step[j] / n, bool(prefix_up <= threshold), times[j],
                std_error=float(h_se[j]),
                risk_upper=bound(h[j], h_se[j], h_n[j], j, floor[j]),
                # an importance-weighted mean of an indicator can pass 1 when the event is
                # near certain; a probability is reported clipped to [0, 1]
                prefix_upper=prefix_up, collision_probability=min(1.0, float(c[j])),
                collision_probability_upper=min(1.0, bound(c[j], c_se[j], c_n[j], j,
                                                           floor[j]))))
        last = self.segments - 1
        plan = {"std_error": float(H_se[last]), "total_risk_upper": out[last].prefix_upper,
                "collision_probability": min(1.0, float(a[last])),
                "collision_probability_upper": min(1.0, bound(
                    a[last], a_se[last], a_n[last], last, prefix_floor[last])),
                "unknown_mass": float(o[last])}
        return out, plan


def with_point_estimates(bound: tuple[list[SegmentRisk], dict[str, float]],
                         point: tuple[list[SegmentRisk], dict[str, float]]
                         ) -> tuple[list[SegmentRisk], dict[str, float]]:
    """Segments and plan figures with the bounds and verdicts of ``bound`` (computed on the
    obstacles inflated by the model margin) and the point estimates of ``point`` (the same
    samples on the obstacles as given): the margin makes the check careful without biasing
    the numbers it reports."""
    segments = [replace(s, risk=p.risk, per_step=p.per_step, std_error=p.std_error,
                        collision_probability=p.collision_probability)
                for s, p in zip(bound[0], point[0])]
    plan = {**bound[1], "std_error": point[1]["std_error"],
            "collision_probability": point[1]["collision_probability"]}
    return segments, plan


def stepwise_segments(per_step: list[np.ndarray], variances: list[np.ndarray],
                      threshold: float, confidence: float, excluded: float,
                      times: list[float], lost: Sequence[float] = ()
                      ) -> tuple[list[SegmentRisk], dict[str, float]]:
    """Segments of an estimator that estimates each step on its own (interpolation over
    the reachable set, the reach baseline): the per-step estimates are independent given
    the pushed samples, so variances add. No trajectories: the collision probability is
    only bounded, by the risk (a union bound over the steps). ``lost[j]``: the initial
    mass of the samples no longer followed by segment j, added to the bounds from there."""
    z = z_value(confidence)
    out, total, total_var = [], 0.0, 0.0
    for j, (p, v) in enumerate(zip(per_step, variances)):
        risk, var = float(p.sum()), float(v.sum())
        total += risk
        total_var += var
        extra = excluded + (float(lost[j]) if len(lost) else 0.0)
        prefix_up = total + z * math.sqrt(total_var) + extra
        own_up = risk + z * math.sqrt(var) + extra
        out.append(SegmentRisk(j, risk, p, bool(prefix_up <= threshold), times[j],
                               std_error=math.sqrt(var), risk_upper=own_up,
                               prefix_upper=prefix_up,
                               collision_probability_upper=min(1.0, own_up)))
    plan = {"std_error": math.sqrt(total_var),
            "total_risk_upper": out[-1].prefix_upper if out else excluded,
            "collision_probability": math.nan,
            "collision_probability_upper": min(1.0, out[-1].prefix_upper) if out else excluded}
    return out, plan
