"""What a consumer re-checks before it moves or publishes a plan (ROS-free).

A :class:`Certificate` is the part of a risk report that certifies a plan: its plan id,
validity, safety flag, threshold, the upper bound of the whole plan's risk and, per
segment, its index, flag and the upper bound of the running total (``prefix_upper``). The
simulator (:mod:`core.executive.simulator`) and the replanner (:mod:`core.executive.replanner`)
decide on it with :func:`certificate_problem`; ``nodes/conversions.py`` builds one from a
``RiskReport`` message. Also here: the freshness rule of stamps (:func:`stamp_problem`)
and the frame rule (:func:`frame_problem`) every node applies.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from density_planner_ros.core.model.systems import wrap_angle


@dataclass(frozen=True)
class SegmentBound:
    """One segment of a certificate."""

    index: int
    safe: bool
    prefix_upper: float       #: upper bound of the risk of segments 0..index together
    risk_upper: float = math.nan


@dataclass(frozen=True)
class Certificate:
    """The certifying part of a risk report (module doc)."""

    plan_id: int
    valid: bool
    safe: bool
    threshold: float
    total_risk_upper: float
    segments: tuple[SegmentBound, ...] = ()
    frame_id: str = ""
    stamp_ns: int = 0         #: 0 = unstamped
    reason: str = ""
    #: why the report could not be read (a malformed report certifies nothing)
    malformed: str = ""
    total_risk: float = math.nan

    @classmethod
    def from_result(cls, result: Any, plan_id: int = 0, frame_id: str = "",
                    stamp_ns: int = 0) -> "Certificate":
        """The certificate of a core :class:`~density_planner_ros.core.risk.RiskResult`."""
        try:
            segs = tuple(SegmentBound(int(s.index), bool(s.safe), float(s.prefix_upper),
                                      float(s.risk_upper)) for s in result.segments)
            return cls(int(plan_id), bool(result.valid), bool(result.safe),
                       float(result.threshold), float(result.total_risk_upper), segs,
                       frame_id, int(stamp_ns), str(result.reason),
                       total_risk=float(result.total_risk))
        except (TypeError, ValueError, AttributeError) as exc:
            return cls(int(plan_id), False, False, math.nan, math.nan, (), frame_id,
                       int(stamp_ns), malformed=f"{type(exc).__name__}: {exc}")

    def with_plan_id(self, plan_id: int) -> "Certificate":
        return replace(self, plan_id=int(plan_id))


def verified_prefix(cert: Certificate, threshold: float | None = None) -> int:
    """Number of leading segments a certificate certifies (0 for an invalid one): in
    order, flagged safe, and the bound of their running risk at most its threshold (a
    consumer re-checks the numbers, never trusts the flag alone). With ``threshold`` (the
    consumer's own) the bound must meet the smaller of the two."""
    if cert.malformed or not cert.valid:
        return 0
    thr = float(cert.threshold)
    if not (math.isfinite(thr) and 0.0 <= thr <= 1.0):
        return 0
    if threshold is not None:
        thr = min(thr, float(threshold))
    n = 0
    for i, s in enumerate(cert.segments):
        up = float(s.prefix_upper)
        if s.index != i or not s.safe or not (math.isfinite(up) and 0.0 <= up <= thr):
            break
        n += 1
    return n


def certificate_problem(cert: Certificate, *, plan_id: int, segments: int,
                        threshold: float, frame_id: str | None = None) -> str | None:
    """What a consumer checks before it moves (or publishes) a plan: the certificate is
    for this plan (``plan_id``) and lists exactly its ``segments``, is valid and safe, its
    total bound and every running total (``prefix_upper``, in order) are at most the
    smaller of its threshold and the consumer's ``threshold``, and it is in ``frame_id``
    (empty = that frame). None when it certifies the whole plan, else a one-line reason;
    never raises."""
    try:
        if cert.malformed:
            return f"malformed report: {cert.malformed}"
        if int(cert.plan_id) != int(plan_id):
            return f"the report is for plan {cert.plan_id}, not plan {plan_id}"
        n = len(cert.segments)
        if n != int(segments):
            return f"the report lists {n} segments, the plan has {segments}"
        if not cert.valid:
            return f"the report is invalid: {' '.join(str(cert.reason).split())[:200]}"
        if not cert.safe:
            return "the report is not safe"
        if frame_id is not None:
            why = frame_problem({"report": cert.frame_id}, frame_id)
            if why:
                return why
        thr = min(float(cert.threshold), float(threshold))
        total = float(cert.total_risk_upper)
        if not (math.isfinite(thr) and 0.0 <= thr <= 1.0):
            return f"the report's threshold {cert.threshold} is not in [0, 1]"
        if not (math.isfinite(total) and 0.0 <= total <= thr):
            return f"total_risk_upper {total:.3g} exceeds the threshold {thr:g}"
        k = verified_prefix(cert, threshold)
        if k != n:
            s = cert.segments[k]
            return (f"segment {k} is not certified (index {s.index}, safe {bool(s.safe)}, "
                    f"prefix_upper {float(s.prefix_upper):.3g}, threshold {thr:g})")
    except (TypeError, ValueError, AttributeError, IndexError) as exc:
        return f"malformed report: {type(exc).__name__}: {exc}"
    return None


def stamp_problem_ns(what: str, stamp_ns: int, now_ns: int, max_age: float,
                     future_tolerance: float, received_ns: int | None = None) -> str | None:
    """The freshness rule (docs/nodes.md "Freshness"): a message stamped more than
    ``max_age`` s before ``now_ns`` is stale (a clock that was never set, 1970, is 1.7e9 s
    old), one stamped more than ``future_tolerance`` s after it is from the future (the
    allowance is for clock skew between machines). A zero stamp means "unstamped" (the ROS
    convention): such a message is as old as its arrival ``received_ns`` (None: it arrived
    now). None when fresh, else a one-line reason."""
    ns = int(stamp_ns)
    if ns == 0:
        if received_ns is None:
            return None
        age = (now_ns - int(received_ns)) * 1e-9
        if age > max_age:
            return (f"{what} is unstamped and arrived {age:.3g} s ago (max_age {max_age:g} s)")
        return None
    age = (now_ns - ns) * 1e-9
    if age > max_age:
        return f"{what} is stale: stamped {age:.3g} s ago (max_age {max_age:g} s)"
    if -age > future_tolerance:
        return (f"{what} is stamped {-age:.3g} s in the future (future_tolerance "
                f"{future_tolerance:g} s)")
    return None


def start_problem(what: str, start, estimate, position_dim: int, tolerance: float,
                  heading_tolerance: float, source: str) -> str | None:
    """The start rule of a check: ``what`` (a plan, a path) must start within ``tolerance``
    m and ``heading_tolerance`` rad (modulo 2 pi) of the state it is judged from
    (``source``: "state estimate", "localisation estimate"). None when it does, else a
    one-line reason."""
    d = np.asarray(estimate, dtype=float) - np.asarray(start, dtype=float)
    dist = float(np.linalg.norm(d[:position_dim]))
    turn = abs(float(wrap_angle(d[-1])))
    if dist <= tolerance and turn <= heading_tolerance:
        return None
    return (f"the {what} starts {dist:.3g} m and {turn:.3g} rad from the {source} "
            f"(start_tolerance {tolerance:g} m, start_heading_tolerance "
            f"{heading_tolerance:g} rad)")


def frame_problem(frames: dict[str, str], frame_id: str) -> str | None:
    """Every input of one check must be in the node's ``frame_id``; an empty frame_id is
    taken to be ``frame_id``. None when they agree, else a one-line reason."""
    wrong = [f"{name} in {frame!r}" for name, frame in frames.items()
             if (frame or frame_id) != frame_id]
    if not wrong:
        return None
    return f"frame mismatch: {', '.join(wrong)}, this node works in {frame_id!r} (frame_id)"


def one_line(text: Any) -> str:
    return " ".join(str(text).split())


__all__ = ["Certificate", "SegmentBound", "certificate_problem", "frame_problem",
           "one_line", "stamp_problem_ns", "start_problem", "verified_prefix"]
